"""BagWriter and recover_bag without ROS: layout, readers, durability, recovery."""

import contextlib
import shutil
import struct
import threading
import zlib

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from paths import PATIENTS
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from exo_ros.cli import exo_record
from exo_ros.recording.bag import BackgroundWriter, BagError, BagWriter
from exo_ros.recording.metadata import TopicInfo, qos_dict, read_metadata
from exo_ros.recording.recover import mcap_is_complete, recover_bag
from exo_ros.recording.schemas import definition
from exo_ros.recording.synthetic import bool_msg, joint_state, write_bag

TS = get_typestore(Stores.ROS2_JAZZY)
T0 = 1_700_000_000 * 10**9
JS = "sensor_msgs/msg/JointState"


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def js_topic(name, qos=None):
    msgdef, type_hash = definition(JS)
    return TopicInfo(name, JS, msgdef, type_hash, qos if qos is not None else [qos_dict()])


def cdr(i):
    return TS.serialize_cdr(joint_state(T0 + i * 2_000_000, ["knee", "ankle"], [i, -i]), JS)


def fill(writer, clock, n, channels, start=0):
    """n messages per channel at 500 Hz, ticking the writer like the writer thread does."""
    for i in range(start, start + n):
        for cid in channels:
            writer.write(cid, T0 + i * 2_000_000, cdr(i))
        clock.now += 0.002
        writer.tick()


def read_positions(bag):
    with AnyReader([bag]) as reader:
        return {c.topic: c.msgcount for c in reader.connections}, [
            (c.topic, int(reader.deserialize(raw, c.msgtype).position[0]))
            for c, _, raw in reader.messages() if c.msgtype == JS]


def test_bag_layout_is_rosbag2_jazzy_mcap(tmp_path):
    clock = FakeClock()
    bag = tmp_path / "session"
    w = BagWriter(bag, custom_data={"exo_ros.patient_id": "subject1"}, clock=clock)
    qos = [qos_dict(history="unknown", depth=0, durability="transient_local",
                    deadline_ns=2**63 - 1)]
    a = w.add_topic(js_topic("/master/joint_states"))
    b = w.add_topic(js_topic("/estop_like", qos))
    fill(w, clock, 1000, [a, b])
    w.close()
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "session_0.mcap"]
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["session_0.mcap"]
    assert info["message_count"] == 2000
    assert info["duration"]["nanoseconds"] == 999 * 2_000_000
    assert info["starting_time"]["nanoseconds_since_epoch"] == T0
    assert info["files"][0]["message_count"] == 2000
    assert info["ros_distro"] == "jazzy"
    assert info["custom_data"] == {"exo_ros.patient_id": "subject1", "exo_ros.state": "closed"}
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    meta = topics["/estop_like"]["topic_metadata"]
    assert topics["/estop_like"]["message_count"] == 1000
    assert meta["type"] == JS and meta["serialization_format"] == "cdr"
    assert meta["type_description_hash"] == TS.hash_rihs01(JS)
    assert meta["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert meta["offered_qos_profiles"][0]["deadline"] == {"sec": 9223372036,
                                                            "nsec": 854775807}
    # The MCAP side as rosbag2's plugin writes it.
    with open(bag / "session_0.mcap", "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2"
        (schema,) = summary.schemas.values()
        assert (schema.name, schema.encoding) == (JS, "ros2msg")
        assert schema.data.decode().startswith("std_msgs/Header header\n")
        channel = summary.channels[b]
        assert channel.message_encoding == "cdr"
        assert yaml.safe_load(channel.metadata["offered_qos_profiles"]) == qos
        assert channel.metadata["topic_type_hash"] == TS.hash_rihs01(JS)
        assert summary.statistics.message_count == 2000
        assert len(summary.chunk_indexes) == 8  # one per 0.25 s of data
        (rosbag2,) = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
        assert yaml.safe_load(rosbag2.metadata["serialized_metadata"])["message_count"] == 2000
        assert sum(1 for _ in reader.iter_messages()) == 2000
    # Footer CRC as the MCAP spec defines it: summary section through the footer's offsets.
    raw = (bag / "session_0.mcap").read_bytes()
    footer = len(raw) - 8 - 29
    summary_start, _, crc = struct.unpack_from("<QQI", raw, footer + 9)
    assert crc == zlib.crc32(raw[summary_start:footer + 25])
    counts, positions = read_positions(bag)
    assert counts == {"/master/joint_states": 1000, "/estop_like": 1000}
    assert [p for t, p in positions if t == "/master/joint_states"] == list(range(1000))


def test_what_a_killed_writer_left_is_recoverable(tmp_path):
    """Snapshot the file while the writer is open, as SIGKILL would leave it."""
    clock = FakeClock()
    bag = tmp_path / "live"
    w = BagWriter(bag, clock=clock)
    cid = w.add_topic(js_topic("/master/joint_states"))
    fill(w, clock, 600, [cid])  # 1.2 s: chunks up to 1.0 s are on disk, 0.2 s open
    provisional = read_metadata(bag)
    assert provisional["custom_data"]["exo_ros.state"] == "recording"
    assert [t["topic_metadata"]["name"] for t in provisional["topics_with_message_count"]] == [
        "/master/joint_states"]
    killed = tmp_path / "killed"
    shutil.copytree(bag, killed)
    w.close()
    (killed / "live_0.mcap").rename(killed / "killed_0.mcap")
    meta = (killed / "metadata.yaml").read_text().replace("live_0.mcap", "killed_0.mcap")
    (killed / "metadata.yaml").write_text(meta)
    assert not mcap_is_complete(killed / "killed_0.mcap")
    with pytest.raises(Exception, match="magic"):
        read_positions(killed)
    report = recover_bag(killed)
    assert not report.files[0].was_complete
    counts, positions = read_positions(killed)
    # Everything older than one flush interval (0.25 s) before the "kill" is there.
    assert counts["/master/joint_states"] >= 600 - 0.25 * 500
    assert [p for _, p in positions] == list(range(len(positions)))
    assert read_metadata(killed)["custom_data"]["exo_ros.state"] == "recovered"


@pytest.mark.parametrize("where", ["summary", "chunk", "message_index", "header_only"])
def test_recover_a_truncated_file_at_any_point(tmp_path, where):
    clock = FakeClock()
    bag = tmp_path / "bag"
    w = BagWriter(bag, clock=clock)
    cid = w.add_topic(js_topic("/master/joint_states"))
    fill(w, clock, 1000, [cid])
    last_chunk = w.state.chunk_indexes[-1]
    w.close()
    mcap = bag / "bag_0.mcap"
    data = mcap.read_bytes()
    cut, expected = {
        "summary": (len(data) - 30, 1000),
        "chunk": (last_chunk.chunk_start_offset + 100, 1000 - 125),
        "message_index": (last_chunk.chunk_start_offset + last_chunk.chunk_length + 20, 1000),
        "header_only": (40, 0),
    }[where]
    mcap.write_bytes(data[:cut])
    (bag / "metadata.yaml").unlink()  # as a killed `ros2 bag record` leaves it
    report = recover_bag(bag)
    assert report.files[0].rebuilt_indexes == (where == "message_index")
    counts, positions = read_positions(bag)
    assert counts.get("/master/joint_states", 0) == expected
    assert [p for _, p in positions] == list(range(expected))
    with open(mcap, "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == expected
    again = recover_bag(bag)  # idempotent: a complete file is left as is
    assert again.files[0].was_complete


def test_recover_a_bag_of_another_writer(tmp_path):
    """rosbags' writer (1 MiB chunks, schemas in chunks) standing in for `ros2 bag record`."""
    entries = [("/master/joint_states", T0 + i * 2_000_000,
                joint_state(T0 + i * 2_000_000, ["knee"], [float(i)])) for i in range(20000)]
    entries.append(("/estop", T0, bool_msg(False)))
    bag = write_bag(tmp_path / "foreign", entries)
    mcap = next(bag.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * 0.8)])
    (bag / "metadata.yaml").unlink()
    recover_bag(bag)
    counts, positions = read_positions(bag)
    assert 0 < counts["/master/joint_states"] < 20000
    assert counts["/estop"] == 1
    assert sorted(p for t, p in positions if t != "/estop") == list(
        range(counts["/master/joint_states"]))


def test_complete_bag_is_left_untouched(tmp_path):
    bag = write_bag(tmp_path / "ok", [("/estop", T0, bool_msg(True))], writer="exo")
    before = (bag / "ok_0.mcap").read_bytes()
    report = recover_bag(bag)
    assert report.files[0].was_complete
    assert (bag / "ok_0.mcap").read_bytes() == before


def test_background_writer_round_trip_and_error(tmp_path):
    bag = tmp_path / "bg"
    bw = BackgroundWriter(BagWriter(bag, chunk_interval=0.05))
    bw.add_topic(js_topic("/master/joint_states"))

    def produce(start):
        for i in range(start, start + 500):
            bw.write("/master/joint_states", T0 + i * 1000, cdr(i))

    threads = [threading.Thread(target=produce, args=(k * 500,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    bw.close()
    assert bw.stats.written == 1000 and bw.stats.dropped == 0
    counts, _ = read_positions(bag)
    assert counts == {"/master/joint_states": 1000}
    broken = BackgroundWriter(BagWriter(tmp_path / "broken"))
    broken.write("/never/added", T0, b"\x00\x01\x00\x00")  # unknown topic: writer thread fails
    with pytest.raises(BagError, match="failed"):
        broken.close()


@pytest.mark.parametrize("body_raises", [False, True])
def test_with_block_closes_the_bag(tmp_path, body_raises):
    """Leaving the block, also by an exception, writes the tail and the final metadata."""
    clock = FakeClock()
    with contextlib.suppress(RuntimeError), BagWriter(tmp_path / "w", clock=clock) as writer:
        fill(writer, clock, 10, [writer.add_topic(js_topic("/master/joint_states"))])
        if body_raises:
            raise RuntimeError("the caller failed mid-session")
    assert writer.closed and mcap_is_complete(writer.path)
    metadata = read_metadata(tmp_path / "w")
    assert metadata["message_count"] == 10 and metadata["custom_data"]["exo_ros.state"] == "closed"
    with contextlib.suppress(RuntimeError), BackgroundWriter(BagWriter(tmp_path / "bg")) as bw:
        bw.add_topic(js_topic("/master/joint_states"))
        bw.write("/master/joint_states", T0, cdr(0))
        if body_raises:
            raise RuntimeError("the caller failed mid-session")
    assert bw.writer.closed and mcap_is_complete(bw.writer.path)
    assert read_positions(tmp_path / "bg")[0] == {"/master/joint_states": 1}


def test_writer_refuses_an_existing_directory(tmp_path):
    with pytest.raises(BagError, match="exists"):
        BagWriter(tmp_path)


def test_message_record_matches_the_mcap_library(tmp_path):
    from mcap.data_stream import RecordBuilder
    from mcap.records import Message

    w = BagWriter(tmp_path / "m")
    w.write(1, 123, b"abc", 456, 7)
    builder = RecordBuilder()
    Message(channel_id=1, log_time=123, data=b"abc", publish_time=456, sequence=7).write(builder)
    assert bytes(w._chunk.buf) == builder.end()
    assert struct.unpack_from("<B", w._chunk.buf)[0] == 0x05
    w.abort()


def test_exo_record_cli_errors_are_one_line(tmp_path, capsys):
    assert exo_record.main(["--out", str(tmp_path)]) == 2
    assert "exists already" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    patient: {id: x, mass_kg: 900}\n")
    assert exo_record.main(["--out", str(tmp_path / "b"), "--patient", str(bad)]) == 2
    assert "mass_kg" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()
    assert exo_record.main(["--recover", str(tmp_path / "none")]) == 2
    assert "no such bag" in capsys.readouterr().err
    assert exo_record.main(["--out", str(tmp_path / "c"), "--duration", "-1"]) == 2


def test_exo_record_recover_command(tmp_path, capsys):
    entries = [("/master/joint_states", T0 + i * 2_000_000,
                joint_state(T0, ["knee"], [float(i)])) for i in range(3000)]
    bag = write_bag(tmp_path / "r", entries, writer="exo")
    mcap = bag / "r_0.mcap"
    mcap.write_bytes(mcap.read_bytes()[:-5000])
    assert exo_record.main(["--recover", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "recovered: cut" in out and "messages readable" in out
    counts, _ = read_positions(bag)
    assert 0 < counts["/master/joint_states"] < 3000
    assert np.isfinite(counts["/master/joint_states"])


def test_patient_file_is_validated_before_recording(tmp_path):
    text, patient_id = exo_record._patient(PATIENTS / "subject2_65kg_170cm.yaml")
    assert patient_id == "subject2" and "ros__parameters" in text


def test_recorder_qos_follows_the_publishers_like_rosbag2():
    from types import SimpleNamespace

    from rclpy.qos import DurabilityPolicy as D
    from rclpy.qos import ReliabilityPolicy as R

    from exo_ros.recording.recorder import adapted_qos, qos_to_dict

    def pub(rel, dur):
        return SimpleNamespace(qos_profile=SimpleNamespace(reliability=rel, durability=dur))

    assert adapted_qos("/estop", []) == (R.RELIABLE, D.TRANSIENT_LOCAL)
    assert adapted_qos("/diagnostics", []) == (R.RELIABLE, D.VOLATILE)
    assert adapted_qos("/estop", [pub(R.RELIABLE, D.TRANSIENT_LOCAL)]) == (
        R.RELIABLE, D.TRANSIENT_LOCAL)
    assert adapted_qos("/estop", [pub(R.RELIABLE, D.TRANSIENT_LOCAL),
                                  pub(R.BEST_EFFORT, D.VOLATILE)]) == (R.BEST_EFFORT, D.VOLATILE)
    from exo_ros.nodes.qos import ESTOP_QOS

    assert qos_to_dict(ESTOP_QOS) == qos_dict(depth=1, durability="transient_local",
                                          liveliness="system_default")
