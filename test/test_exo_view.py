"""exo_view in a short simulated session (`exo_sim --view`), watched by a Foxglove-protocol
client written here with the `websockets` package (not the bridge's code): the SDK's
documented subprotocol, channels decoded from their CDR bytes with the advertised ``ros2msg``
schema by rosbags. One session for every check (the suite's time budget)."""

import asyncio
import json
import os
import re
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import websockets
from paths import ROOT
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosproc import fresh_domain, needs_netns
from websockets.exceptions import ConnectionClosed

pytestmark = [pytest.mark.netns, pytest.mark.ros, pytest.mark.slow, needs_netns]

URL = "ws://127.0.0.1:8765"  # exo_view's default address
SUBPROTOCOL = "foxglove.sdk.v1"  # foxglove-sdk's WebSocket protocol (ws-protocol's successor)
OP_MESSAGE_DATA = 0x01  # server → client binary opcode; client → server: its own message data
SESSION_S = 7.0
WATCH_S = 2.5  # of /slave/joint_states, while the session follows


def schema_store(channel):
    """A typestore holding the channel's type, built only from its advertised schema text."""
    store = get_typestore(Stores.EMPTY)
    parts = re.split(r"^=+\s*$", channel["schema"], flags=re.M)
    types = {}
    for i, part in enumerate(parts):
        if i == 0:
            name = channel["schemaName"]
        else:
            header, _, part = part.strip().partition("\n")
            name = header.removeprefix("MSG: ").strip()
        pkg, _, msg = name.rpartition("/")
        types.update(get_types_from_msg(part, f"{pkg.split('/')[0]}/msg/{msg}"))
    store.register(types)
    return store


async def watch(log):
    """Connect (retrying while the session starts), subscribe to everything, try to publish
    to /slave/joint_commands, and collect (topic, log_ns, payload) for WATCH_S of slave
    states."""
    deadline = time.monotonic() + 40.0
    while True:
        try:
            ws = await websockets.connect(URL, subprotocols=[SUBPROTOCOL], max_size=None)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)
    out = {"info": None, "channels": {}, "statuses": [], "messages": [], "watched_s": 0.0}
    async with ws:
        subs = {}
        first_slave = None
        while True:
            try:
                raw = await asyncio.wait_for(ws.recv(), 10.0)
            except ConnectionClosed:  # the session ended (exo_view stopped) first
                break
            if isinstance(raw, str):
                msg = json.loads(raw)
                log.append(msg.get("op"))
                if msg["op"] == "serverInfo":
                    out["info"] = msg
                    # The listening sockets while the server surely runs (this netns's).
                    out["listening"] = (Path("/proc/net/tcp").read_text()
                                        + Path("/proc/net/tcp6").read_text())
                elif msg["op"] == "advertise":
                    for ch in msg["channels"]:
                        out["channels"][ch["id"]] = ch
                        subs[len(subs) + 1] = ch["id"]
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": sid, "channelId": cid} for sid, cid in subs.items()]}))
                    # A client publish: advertise a client channel, then send on it.
                    await ws.send(json.dumps({"op": "advertise", "channels": [{
                        "id": 7, "topic": "/slave/joint_commands", "encoding": "cdr",
                        "schemaName": "sensor_msgs/msg/JointState"}]}))
                    await ws.send(struct.pack("<BI", OP_MESSAGE_DATA, 7) + b"\x00\x01\x00\x00")
                elif msg["op"] == "status":
                    out["statuses"].append(msg)
                continue
            if raw[0] != OP_MESSAGE_DATA:
                continue
            sub_id, log_ns = struct.unpack_from("<IQ", raw, 1)
            topic = out["channels"][subs[sub_id]]["topic"]
            out["messages"].append((topic, log_ns, bytes(raw[13:])))
            if topic == "/slave/joint_states":
                now = time.monotonic()
                first_slave = first_slave or now
                out["watched_s"] = now - first_slave
                if now - first_slave > WATCH_S:
                    break
    return out


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out_dir = tmp_path_factory.mktemp("view")
    env = {**os.environ, "ROS_DOMAIN_ID": str(fresh_domain()), "OPENBLAS_NUM_THREADS": "1",
           "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "exo_ros.cli.exo_sim", "--view", "--quiet",
                             "--duration", str(SESSION_S), "--out", str(out_dir)],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        ops = []
        seen = asyncio.run(watch(ops))
        output, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, output
    assert seen["watched_s"] > 1.0, (seen["watched_s"], output)
    return {"seen": seen, "listening": seen["listening"], "output": output,
            "bag": out_dir / "bag"}


def decoded(seen, topic):
    channel = next(c for c in seen["channels"].values() if c["topic"] == topic)
    store = schema_store(channel)
    return [(log_ns, store.deserialize_cdr(data, channel["schemaName"]))
            for t, log_ns, data in seen["messages"] if t == topic]


def stamp(msg):
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def test_channels_carry_cdr_with_ros2msg_schemas(session):
    channels = {c["topic"]: c for c in session["seen"]["channels"].values()}
    for topic in ("/master/joint_states", "/slave/joint_states", "/slave/joint_commands",
                  "/sim/joint_states", "/slave/patient_effort", "/diagnostics", "/estop",
                  "/tf", "/tf_static", "/robot_description"):
        assert channels[topic]["encoding"] == "cdr", topic
        assert channels[topic]["schemaEncoding"] == "ros2msg", topic
    assert channels["/slave/joint_states"]["schemaName"] == "sensor_msgs/msg/JointState"


def test_knee_agrees_with_the_simulated_leg(session):
    """The measured knee (/slave/joint_states: the emulated motor's encoder, read by the
    driver) is the simulated leg's (/sim/joint_states), a little late: each sample lies
    within what the simulated knee went through in the 100 ms before its stamp (a busy host
    delays the reading; a wrong field or joint would be a tenth of a radian and more off)."""
    slave = decoded(session["seen"], "/slave/joint_states")
    sim = decoded(session["seen"], "/sim/joint_states")
    assert len(slave) > 20 and len(sim) > 20  # a busy host's session still runs at 10 Hz
    sim_t = np.array([stamp(m) for _, m in sim], dtype=float) / 1e9
    sim_knee = np.array([m.position[list(m.name).index("knee")] for _, m in sim])
    off = []
    for _, m in slave:
        t = stamp(m) / 1e9
        # A message holds only the motors that replied since the last one: no knee, no check.
        if "knee" not in m.name or not sim_t[0] + 0.1 < t < sim_t[-1]:
            continue
        inside = (sim_t >= t - 0.1) & (sim_t <= t + 0.005)
        span = [*sim_knee[inside], *np.interp([t - 0.1, t], sim_t, sim_knee)]
        knee = m.position[list(m.name).index("knee")]
        off.append(max(min(span) - knee, knee - max(span), 0.0))
    off = np.array(off)
    assert len(off) > 20
    assert np.mean(off < 0.003) > 0.95 and off.max() < 0.03, (np.mean(off < 0.003), off.max())


def test_slave_states_arrive_at_the_topics_rate(session):
    stamps = sorted({stamp(m) for _, m in decoded(session["seen"], "/slave/joint_states")})
    with AnyReader([session["bag"]]) as reader:
        conns = [c for c in reader.connections if c.topic == "/slave/joint_states"]
        recorded = [stamp(reader.deserialize(raw, c.msgtype))
                    for c, _, raw in reader.messages(connections=conns)]
    in_window = [s for s in recorded if stamps[0] <= s <= stamps[-1]]
    assert len(in_window) > 10 * WATCH_S  # the session ran (a busy host: ≥ 10 Hz)
    assert len(stamps) >= 0.9 * len(in_window), (len(stamps), len(in_window))


def test_transforms_and_description_arrive(session):
    tf = decoded(session["seen"], "/tf")
    children = {t.child_frame_id for _, m in tf for t in m.transforms}
    assert {"shank", "foot", "master/shank", "master/foot"} <= children
    static = decoded(session["seen"], "/tf_static")
    assert any(t.child_frame_id == "thigh" for _, m in static for t in m.transforms)
    urdf = decoded(session["seen"], "/robot_description")
    assert urdf and '<joint name="knee" type="revolute">' in urdf[0][1].data


def test_client_publish_is_refused(session):
    seen = session["seen"]
    assert seen["info"]["capabilities"] == []  # no clientPublish, parameters nor services
    refusals = [s["message"] for s in seen["statuses"] if s["level"] == 2]  # error
    assert any("clientPublish" in m for m in refusals), seen["statuses"]
    # Nothing reached the graph: every /slave/joint_commands the bag holds is the
    # controller's (a torque command per joint), none is the client's 4 bytes.
    with AnyReader([session["bag"]]) as reader:
        conns = [c for c in reader.connections if c.topic == "/slave/joint_commands"]
        sizes = {len(raw) for _, _, raw in reader.messages(connections=conns)}
    assert sizes and min(sizes) > 4


def test_server_listens_on_loopback_only(session):
    port = f":{8765:04X} "
    lines = [line.split() for line in session["listening"].splitlines() if port in line]
    listening = [f[1] for f in lines if f[3] == "0A"]  # TCP_LISTEN
    assert listening, session["listening"]
    assert all(addr.startswith("0100007F:") for addr in listening), listening
