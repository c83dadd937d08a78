"""Joint <-> motor mapping: one pair of functions, exact inverses, sign right on every frame."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from exo_ros.canbus.ak_mit import (
    MitCommand,
    MitReply,
    decode_command,
    decode_reply,
    encode_command,
    encode_reply,
)
from exo_ros.canbus.joint_map import (
    JointMotorMap,
    clamp_effort,
    joint_to_motor_command,
    joint_to_motor_damping,
    motor_to_joint_state,
)
from exo_ros.canbus.protocol import AkMitProtocol
from exo_ros.canbus.specs import motor_spec

AK80_9 = motor_spec("AK80-9")


def _map(**kw: object) -> JointMotorMap:
    fields: dict[str, object] = dict(joint="knee", can_id=1, spec=AK80_9, torque_limit=15.0)
    fields.update(kw)
    return JointMotorMap(**fields)  # type: ignore[arg-type]


def test_formula_values_direction_minus_one() -> None:
    """theta = zero + d G q; omega = d G dq; t_ff = d tau / (G s); gains / (G**2 s)."""
    m = _map(direction=-1, zero_offset=0.3, joint_gear=2.0, torque_scale=1.25, torque_limit=20.0)
    cmd = joint_to_motor_command(m, 0.5, 1.0, 4.0, 40.0, 2.0)
    assert cmd.p_des == pytest.approx(0.3 - 2.0 * 0.5)
    assert cmd.v_des == pytest.approx(-2.0)
    assert cmd.t_ff == pytest.approx(-4.0 / (2.0 * 1.25))
    assert cmd.kp == pytest.approx(40.0 / (4.0 * 1.25))
    assert cmd.kd == pytest.approx(2.0 / (4.0 * 1.25))
    q, dq, tau = motor_to_joint_state(m, MitReply(1, -0.7, -2.0, -1.6))
    assert (q, dq, tau) == pytest.approx((0.5, 1.0, 4.0))


def test_identity_map_is_identity() -> None:
    """With no gear, offset or scale the motor values pass through."""
    m = _map()
    assert joint_to_motor_command(m, 0.1, -0.2, 3.0, 5.0, 0.5) == MitCommand(0.1, -0.2, 5.0, 0.5,
                                                                             3.0)
    assert motor_to_joint_state(m, MitReply(1, 0.1, -0.2, 3.0)) == (0.1, -0.2, 3.0)


def test_direction_flips_sign_but_not_gains() -> None:
    """Negative gains would be unstable: the sign applies to p, v, t only."""
    plus = joint_to_motor_command(_map(direction=1), 0.4, 0.3, 2.0, 30.0, 1.0)
    minus = joint_to_motor_command(_map(direction=-1), 0.4, 0.3, 2.0, 30.0, 1.0)
    assert (minus.p_des, minus.v_des, minus.t_ff) == (-plus.p_des, -plus.v_des, -plus.t_ff)
    assert (minus.kp, minus.kd) == (plus.kp, plus.kd) == (30.0, 1.0)


def test_effort_clamped_to_torque_limit() -> None:
    """The joint limit is applied before encoding, in joint units, both directions."""
    m = _map(direction=-1, joint_gear=2.0, torque_limit=10.0)
    assert joint_to_motor_command(m, 0, 0, 1000.0).t_ff == pytest.approx(-5.0)
    assert joint_to_motor_command(m, 0, 0, -math.inf).t_ff == pytest.approx(5.0)
    assert clamp_effort(m, 9.0) == (9.0, False)
    assert clamp_effort(m, -11.0) == (-10.0, True)
    for bad in ("position", "velocity", "effort", "kp", "kd"):
        args = dict(position=0.0, velocity=0.0, effort=0.0, kp=0.0, kd=0.0)
        args[bad] = math.nan
        with pytest.raises(ValueError, match=bad):
            joint_to_motor_command(m, **args)


def test_torque_limit_validated_against_motor_and_gear() -> None:
    """A limit the motor cannot produce at the joint is a configuration error."""
    _map(torque_limit=18.0)
    with pytest.raises(ValueError, match="torque_limit"):
        _map(torque_limit=18.01)
    assert _map(joint_gear=2.0, torque_limit=36.0).max_joint_torque == 36.0
    with pytest.raises(ValueError, match="torque_limit"):
        _map(joint_gear=2.0, torque_scale=0.5, torque_limit=18.5)
    with pytest.raises(ValueError, match="torque_limit"):
        _map(torque_limit=0.0)


@pytest.mark.parametrize(("field", "value"), [
    ("direction", 0), ("direction", 2), ("direction", True), ("direction", -1.0001),
    ("can_id", 0), ("can_id", 0x800), ("can_id", 1.0), ("joint", ""),
    ("joint_gear", 0.0), ("joint_gear", -2.0), ("torque_scale", 0.0),
    ("zero_offset", math.nan), ("joint_gear", math.inf), ("torque_limit", math.nan),
])
def test_invalid_maps_rejected_by_name(field: str, value: object) -> None:
    """Each bad field fails with its own name in the message."""
    with pytest.raises(ValueError, match=field):
        _map(**{field: value})


def test_map_is_frozen_and_from_model() -> None:
    """Built from a model name; immutable once built."""
    m = JointMotorMap.from_model("ak80-9", joint="ankle", can_id=2, torque_limit=5.0)
    assert m.spec is AK80_9
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.direction = -1  # type: ignore[misc]
    with pytest.raises(TypeError):
        _map(spec="AK80-9")


MAPS = st.builds(
    lambda d, z, g, s, frac: _map(direction=d, zero_offset=z, joint_gear=g, torque_scale=s,
                                  torque_limit=frac * 18.0 * g * s),
    st.sampled_from([1, -1]), st.floats(-3.0, 3.0), st.floats(0.5, 4.0), st.floats(0.5, 1.5),
    st.floats(0.05, 1.0),
)


@given(m=MAPS, q=st.floats(-2.0, 2.0), dq=st.floats(-5.0, 5.0), tau=st.floats(-1.0, 1.0))
def test_inverse_property(m: JointMotorMap, q: float, dq: float, tau: float) -> None:
    """motor_to_joint_state undoes joint_to_motor_command (no codec in between)."""
    effort = tau * m.torque_limit
    cmd = joint_to_motor_command(m, q, dq, effort, 10.0, 0.1)
    back = motor_to_joint_state(m, MitReply(1, cmd.p_des, cmd.v_des, cmd.t_ff))
    assert back == pytest.approx((q, dq, effort), rel=1e-12, abs=1e-12)


def _through_frames(m: JointMotorMap, q: float, dq: float, effort: float,
                    frame: str) -> tuple[float, float, float]:
    """Send a joint target as a command frame; echo its values back as a reply of one type."""
    cmd = decode_command(encode_command(joint_to_motor_command(m, q, dq, effort), m.spec).data,
                         m.spec)
    reply = MitReply(m.can_id, cmd.p_des, cmd.v_des, cmd.t_ff, 30.0, 0)
    if frame == "feedback":
        proto = AkMitProtocol({m.can_id: m.spec})
        fb = proto.parse_feedback(0, encode_reply(reply, m.spec))
        assert fb is not None
        return motor_to_joint_state(m, fb)
    data = encode_reply(reply, m.spec, dlc=6 if frame == "reply6" else 8)
    return motor_to_joint_state(m, decode_reply(data, m.spec))


@pytest.mark.parametrize("frame", ["reply6", "reply8", "feedback"])
@pytest.mark.parametrize("direction", [1, -1])
def test_inverse_through_every_frame_type(frame: str, direction: int) -> None:
    """Command bytes out, reply bytes back: within quantisation, same sign, per frame type."""
    m = _map(direction=direction, zero_offset=0.7, joint_gear=1.5, torque_scale=0.9,
             torque_limit=20.0)
    s = m.spec
    q, dq, effort = 0.8, -1.2, 6.0
    got = _through_frames(m, q, dq, effort, frame)
    # Two quantisations (command then reply), divided back by the gear.
    assert got[0] == pytest.approx(q, abs=s.p_lsb / 1.5 + 1e-12)
    assert got[1] == pytest.approx(dq, abs=s.v_lsb / 1.5 + 1e-12)
    assert got[2] == pytest.approx(effort, abs=s.t_lsb * 1.5 * 0.9 + 1e-12)


def test_sign_on_the_wire_with_direction_minus_one() -> None:
    """Positive joint effort is a negative motor torque in the bytes, and back."""
    m = _map(direction=-1)
    data = encode_command(joint_to_motor_command(m, 0.0, 0.0, 5.0), AK80_9).data
    t_code = ((data[6] & 0xF) << 8) | data[7]
    assert t_code < 0x800
    reply = encode_reply(MitReply(1, 1.0, 2.0, 3.0, 25.0, 0), AK80_9)
    q, dq, tau = motor_to_joint_state(m, decode_reply(reply, AK80_9))
    assert q < 0 and dq < 0 and tau < 0


@pytest.mark.parametrize("direction", [1, -1])
def test_a_damping_command_has_no_spring_and_the_joints_damping_and_torque(direction) -> None:
    """The controlled stop's frame: kp = 0 and p_des = v_des = 0 in motor units (not the
    joint's zero through the offset), kd and t_ff exactly as the full mapping gives them, the
    effort clamped to the torque limit; a NaN damping is refused."""
    m = _map(direction=direction, zero_offset=0.3, joint_gear=2.0, torque_scale=1.25,
             torque_limit=20.0)
    full = joint_to_motor_command(m, 0.0, 0.0, 6.0, 0.0, 4.0)
    assert joint_to_motor_damping(m, 6.0, 4.0) == MitCommand(0.0, 0.0, 0.0, full.kd, full.t_ff)
    assert full.p_des == pytest.approx(0.3)  # what the stop must not send as a target
    assert joint_to_motor_damping(m, 50.0, 0.0).t_ff == pytest.approx(direction * 20.0 / 2.5)
    assert joint_to_motor_damping(m, -50.0, 0.0).t_ff == pytest.approx(-direction * 20.0 / 2.5)
    with pytest.raises(ValueError, match="kd for joint knee is NaN"):
        joint_to_motor_damping(m, 1.0, math.nan)
