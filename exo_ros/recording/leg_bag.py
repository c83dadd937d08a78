"""The leg in a session bag: /robot_description, /master/robot_description and /tf_static
(transient local, written once at the start) and /tf from the joint states as they are
recorded (at most `BAG_TF_RATE_HZ`), so a bag dropped on Foxglove shows the leg in 3D.

They are ordinary messages of the bag, so `exo_record --recover` keeps them with the rest. The
recorder node calls `BagLeg.on_message` after writing each message; the rate limit comes
first, so the cost is one decode and one encode per /tf written (20 Hz), none for the rest.

Example:
    >>> leg = BagLeg(LegTopics(leg_urdf(patient), tf_rate_hz=BAG_TF_RATE_HZ), background)
    >>> leg.start(time.time_ns())
    >>> leg.on_message("/slave/joint_states", log_ns, cdr)   # may write one /tf
"""

from __future__ import annotations

from typing import Protocol

from exo_ros.patient import Patient
from exo_ros.recording.metadata import TopicInfo, qos_dict
from exo_ros.recording.schemas import definition
from exo_ros.urdf import leg_urdf
from exo_ros.view.leg_topics import LATCHED_LEG_TOPICS, TF, LegTopics

#: /tf in a bag: enough for a smooth 3D replay, small beside the 500 Hz joint states.
BAG_TF_RATE_HZ = 20.0


class _Writer(Protocol):
    def add_topic(self, info: TopicInfo) -> object: ...

    def write(self, topic: str, log_time: int, data: bytes, publish_time: int = 0,
              sequence: int = 0) -> None: ...


class BagLeg:
    """Writes the leg's derived topics through `writer` (a `BackgroundWriter`)."""

    def __init__(self, leg: LegTopics, writer: _Writer) -> None:
        self.leg = leg
        self.writer = writer
        self.written: dict[str, int] = {name: 0 for name in leg.topics}

    @property
    def topics(self) -> dict[str, str]:
        """The derived topics (name → type): the recorder must not subscribe to these."""
        return self.leg.topics

    @property
    def sources(self) -> frozenset[str]:
        """The recorded topics /tf is made from."""
        return frozenset(self.leg.sources)

    def start(self, now_ns: int) -> None:
        """Register every derived topic and write the latched ones, stamped `now_ns`."""
        for name, msgtype in self.leg.topics.items():
            msgdef, type_hash = definition(msgtype)
            latched = name in LATCHED_LEG_TOPICS
            self.writer.add_topic(TopicInfo(
                name=name, msgtype=msgtype, msgdef=msgdef, type_hash=type_hash,
                qos=[qos_dict(depth=1 if latched else 100,
                              durability="transient_local" if latched else "volatile")]))
        for name, data in self.leg.latched(now_ns):
            self.writer.write(name, now_ns, data)
            self.written[name] += 1

    def on_message(self, topic: str, log_ns: int, data: bytes) -> None:
        """After a recorded message: one /tf if `topic` is a source and one is due."""
        tf = self.leg.on_joint_states(topic, log_ns, data)
        if tf is not None:
            self.writer.write(TF, log_ns, tf)
            self.written[TF] += 1


def patient_bag_leg(patient: Patient, writer: _Writer,
                    motor_torque: tuple[float, float] | None = None) -> BagLeg:
    """The `BagLeg` of the patient's generated URDF (`exo_ros.urdf.leg_urdf`)."""
    return BagLeg(LegTopics(leg_urdf(patient, motor_torque), tf_rate_hz=BAG_TF_RATE_HZ), writer)
