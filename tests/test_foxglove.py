"""The robot in Foxglove: the one scene computation (recordings/scene.py), the live WebSocket server
watched by a real Foxglove client (tests/foxglove/client.mjs: @foxglove/ws-protocol over ws) while
the robot walks, the 3D channels of a recording read back with the mcap reader and checked against
Foxglove's own JSON schemas (@foxglove/schemas), and the shipped layout.

The node client is installed by ./scripts/setup (npm ci in tests/foxglove). Without node or its
packages these tests skip, except under CI (CI=true), where they fail and say what is missing.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import threading
from collections import Counter
from functools import lru_cache
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader

import foxglove.messages as fm
from gait.planner import Command
from leg.geometry import chain_frames
from core import messages as m
from core.bus import BusOptions, Node
from core.messages import LEGS
from core.transforms import matrix_quaternions, rpy_quaternions, rpy_rotations
from quadarm.launch import walk
from recordings import foxglove_scene as fs
from recordings.foxglove_scene import MM
from recordings.foxglove_view import LAYOUT_FILE, FoxgloveView, bus_keys, layout_json
from recordings.recorder import McapLog, finish, is_3d_channel, recover
from recordings.rerun_view import replay_to_rerun
from recordings.scene import LEG_FRAMES, LegLinks, frame_name
from tests.conftest import SIGNS_AND_OFFSETS, robot_variant

# make test (pytest-xdist): these tests share one recorded walk, so one worker runs them all
pytestmark = pytest.mark.xdist_group("foxglove")

ROOT = Path(__file__).resolve().parents[1]
CLIENT_DIR = ROOT / "tests" / "foxglove"
CLIENT = CLIENT_DIR / "client.mjs"
FOXGLOVE_TYPES = {"foxglove.FrameTransforms": "FrameTransforms", "foxglove.SceneUpdate": "SceneUpdate", "foxglove.Log": "Log"}


def node_or_skip() -> str:
    """The node binary, with the client's packages installed; under CI a missing one fails."""
    node = shutil.which("node")
    why = None
    if node is None:
        why = "node is not installed (Debian: apt-get install nodejs npm), so the Foxglove client cannot run"
    elif not (CLIENT_DIR / "node_modules" / "@foxglove" / "ws-protocol").is_dir():
        why = f"the Foxglove client's packages are not installed: run ./scripts/setup (npm ci in {CLIENT_DIR})"
    if why is not None:
        if os.environ.get("CI"):
            pytest.fail(why)
        pytest.skip(why)
    return node


@lru_cache(maxsize=None)
def foxglove_json_schemas() -> dict:
    """Foxglove's own JSON schemas (from @foxglove/schemas, through the node client) by schema name."""
    node = node_or_skip()
    r = subprocess.run([node, str(CLIENT), "schemas", *FOXGLOVE_TYPES.values()], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    by_short = json.loads(r.stdout)
    return {name: by_short[short] for name, short in FOXGLOVE_TYPES.items()}


@lru_cache(maxsize=None)
def protobuf_class(name: str, descriptor_set: bytes):
    """The message class of ``name`` from a serialized FileDescriptorSet (what an MCAP schema or a
    WebSocket advertisement of a protobuf channel carries)."""
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(descriptor_set).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def as_foxglove_json(msg) -> object:
    """A decoded protobuf message as Foxglove presents it (and as its JSON schemas describe it):
    every field present, enums as numbers, timestamps and durations as {sec, nsec}."""
    if msg.DESCRIPTOR.full_name in ("google.protobuf.Timestamp", "google.protobuf.Duration"):
        return {"sec": msg.seconds, "nsec": msg.nanos}
    out = {}
    for field in msg.DESCRIPTOR.fields:
        value = getattr(msg, field.name)
        if field.message_type is not None:
            out[field.name] = [as_foxglove_json(v) for v in value] if field.is_repeated else as_foxglove_json(value)
        elif field.type == field.TYPE_BYTES:
            out[field.name] = base64.b64encode(value).decode()
        else:
            out[field.name] = list(value) if field.is_repeated else value
    return out


def check_foxglove_message(schema_name: str, descriptor_set: bytes, data: bytes):
    """Decode one 3D channel's message with its own schema and validate it against Foxglove's JSON schema."""
    msg = protobuf_class(schema_name, descriptor_set).FromString(data)
    doc = as_foxglove_json(msg)
    errors = list(jsonschema.Draft7Validator(foxglove_json_schemas()[schema_name]).iter_errors(doc))
    assert not errors, f"{schema_name}: {errors[0].message} at {list(errors[0].path)}"
    return msg


def transform_matrix(tf) -> np.ndarray:
    """4x4 (mm) of a decoded foxglove.FrameTransform."""
    q = tf.rotation
    R = np.eye(4)
    x, y, z, w = q.x, q.y, q.z, q.w
    R[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    R[:3, 3] = np.array([tf.translation.x, tf.translation.y, tf.translation.z]) / MM
    return R


# --- the scene ------------------------------------------------------------------------------------


def test_rotations_and_quaternions_agree():
    rng = np.random.default_rng(4)
    rpy = rng.uniform(-np.pi, np.pi, (200, 3))
    R = rpy_rotations(rpy)
    q = rpy_quaternions(rpy)
    back = matrix_quaternions(R)
    assert np.allclose(np.abs(np.sum(q * back, axis=-1)), 1.0, atol=1e-9)  # the same rotation (q and -q)
    assert np.all(back[:, 3] >= 0) and np.allclose(np.linalg.norm(back, axis=-1), 1.0)
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-12)


@pytest.mark.parametrize("variant", ["seed", "signs and offsets"])
def test_leg_links_are_the_chain(robot, tmp_path, variant):
    """The link frames come from the description's chain cut at its joints: the foot is the leg's
    forward kinematics, every frame is one of the chain's frames, mounted on the body."""
    if variant != "seed":
        robot = robot_variant(tmp_path, SIGNS_AND_OFFSETS)
    rng = np.random.default_rng(7)
    for n in LEGS:
        kin, mount = robot.legs[n], robot.mounts[n]
        q = rng.uniform(kin.lo, kin.hi, (50, 3))
        links = LegLinks(kin, mount)
        T = links.in_body(q)
        assert T.shape == (50, len(LEG_FRAMES), 4, 4)
        assert np.allclose(T[:, -1, :3, 3], mount.to_body(kin.forward(q)), atol=1e-9)
        assert np.allclose(T[:, 0, :3, 3], mount.xyz)
        chain = mount.to_body(np.stack([f[..., :3, 3] for f in chain_frames(kin.chain, q)], axis=1))
        gap = np.linalg.norm(T[:, :, None, :3, 3] - chain[:, None], axis=-1).min(axis=-1)
        assert gap.max() < 1e-9, "a link frame that is not a frame of the chain"
        strips = links.strips(q)
        assert np.allclose(strips[:, -1], T[:, -1, :3, 3]) and np.allclose(strips[:, 0], mount.xyz)
        # the joints' frames without matrices (what the Foxglove channels send) are local's
        local = links.local(q)[:, 1:4]
        assert np.array_equal(np.broadcast_to(links.joint_xyz, local[..., :3, 3].shape), local[..., :3, 3])
        assert np.allclose(links.joint_quaternions(q), matrix_quaternions(local[..., :3, :3]), rtol=0, atol=1e-12)


def test_scene_encoder_transforms_compose_to_the_foot(robot):
    """FoxgloveScene's transforms of one servo command, chained with the fixed ones it sends with
    the robot, put the foot where the leg's forward kinematics does; bad payloads are counted."""
    scene = fs.FoxgloveScene(robot)
    schemas = scene.schemas()
    q = {n: robot.legs[n].home + [0.1, -0.2, 0.15] for n in LEGS}
    samples = [(m.LEG_SERVO.of(n), m.encode(m.ServoCommand(leg=n, joint_rad=tuple(q[n].tolist()), servo_deg=(0.0,) * 3, pulse_us=(0.0,) * 3,
                                                            targets_seq=1)), 10 + i) for i, n in enumerate(LEGS)]
    samples.append((m.LEG_SERVO.of("fl"), b'{"leg": "fl"}', 20))
    samples.append((m.LEG_STATE.of("fl"), b'{}', 21))  # not a source of the scene: ignored
    out = scene.robot_messages(5) + scene.encode(samples)
    assert scene.malformed == Counter({m.LEG_SERVO.of("fl"): 1})
    tree = {}
    for topic, data, t in out:
        if topic == fs.TRANSFORMS:
            for tf in protobuf_class(schemas[topic].name, schemas[topic].data).FromString(data).transforms:
                tree[tf.child_frame_id] = (tf.parent_frame_id, transform_matrix(tf))
    for n in LEGS:
        frame, T = frame_name(n, "foot"), np.eye(4)
        while frame != fs.BODY_FRAME:
            parent, local = tree[frame]
            T, frame = local @ T, parent
        assert np.allclose(T[:3, 3], robot.mounts[n].to_body(robot.legs[n].forward(q[n])), atol=1e-6), n


# --- live, with a real Foxglove client ----------------------------------------------------------------


def test_a_foxglove_client_watches_the_robot_walk(robot, free_port, tmp_path):
    """`FoxgloveView` on a free port while the robot trots; the node client (@foxglove/ws-protocol)
    connects, subscribes to everything it is offered and reports the channels and messages."""
    node = node_or_skip()
    # 12 messages each: on the transforms that is at least two rounds of the body and all four legs;
    # the robot's shapes come once a second (and to each new subscriber): one is enough
    wanted = [m.GAIT_TARGETS.key, *(m.LEG_SERVO.of(n) for n in LEGS), fs.TRANSFORMS, fs.SCENE, fs.LOG]
    views: list[FoxgloveView] = []
    client: dict = {}
    stop = threading.Event()

    def on_start(session):
        view = FoxgloveView(session, robot, port=0)  # the OS picks a free loopback port
        views.append(view)
        client["proc"] = subprocess.Popen([node, str(CLIENT), "listen", view.url, "60", "12", *wanted],
                                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        talker = Node(session, "test")

        def talk():  # events until the client has heard some (it subscribes when it connects)
            while not stop.wait(0.1):
                talker.event("test", "hello Foxglove")
            talker.close()

        threading.Thread(target=talk, daemon=True).start()

    def on_stop():
        try:
            client["out"], client["err"] = client["proc"].communicate(timeout=60)
        finally:
            stop.set()
            if client["proc"].poll() is None:
                client["proc"].kill()
                client["proc"].wait(10)
            views[0].close()

    try:
        walk(robot, Command(vx=40), duration_s=4.0, bus=BusOptions(listen=[f"tcp/127.0.0.1:{free_port}"]), progress=False,
             on_start=on_start, on_stop=on_stop)
    finally:
        stop.set()
        if "proc" in client and client["proc"].poll() is None:
            client["proc"].kill()
    assert client["proc"].returncode == 0, client.get("err")
    got = json.loads(client["out"])
    assert got["server"] == f"quadarm {robot.name}"
    assert got["complete"] and got["counts"].get(fs.ROBOT, 0) >= 1, got["counts"]
    assert views[0].handler_errors == 0 and not views[0].unknown

    channels = {c["topic"]: c for c in got["channels"]}
    assert set(channels) == {k for k, _ in bus_keys()} | set(fs.TOPICS), sorted(channels)
    for key, topic in bus_keys():
        c = channels[key]
        assert (c["encoding"], c["schemaName"], c["schemaEncoding"]) == ("json", f"quadarm.{topic.type.__name__}", "jsonschema"), c
        schema = json.loads(c["schema"])
        assert schema == json.loads(json.dumps(m.schema(topic.type)))
        for sample in got["samples"].get(key, []):
            jsonschema.validate(json.loads(base64.b64decode(sample["data"])), schema)
    for topic, type_ in fs.TOPICS.items():
        c = channels[topic]
        sdk = type_.get_schema()
        assert (c["encoding"], c["schemaName"], c["schemaEncoding"]) == ("protobuf", sdk.name, "protobuf"), c
        assert base64.b64decode(c["schema"]) == sdk.data
        for sample in got["samples"][topic]:
            check_foxglove_message(sdk.name, sdk.data, base64.b64decode(sample["data"]))

    # what the 3D channels say: the body and every link of every leg, the shapes in their frames
    frames = set()
    for sample in got["samples"][fs.TRANSFORMS]:
        msg = check_foxglove_message("foxglove.FrameTransforms", fm.FrameTransforms.get_schema().data, base64.b64decode(sample["data"]))
        frames |= {(tf.parent_frame_id, tf.child_frame_id) for tf in msg.transforms}
    chains = {(fs.WORLD_FRAME, fs.BODY_FRAME)} | {(fs.BODY_FRAME, frame_name(n, "base")) for n in LEGS} | {
        (frame_name(n, a), frame_name(n, b)) for n in LEGS for a, b in zip(LEG_FRAMES, LEG_FRAMES[1:])}
    assert chains <= frames, sorted(chains - frames)
    shapes = check_foxglove_message("foxglove.SceneUpdate", fm.SceneUpdate.get_schema().data,
                                    base64.b64decode(got["samples"][fs.ROBOT][0]["data"]))
    ids = {e.id: e for e in shapes.entities}
    assert ids["body"].frame_id == fs.BODY_FRAME and len(ids["body"].cubes) == 1
    assert np.allclose([ids["body"].cubes[0].size.x, ids["body"].cubes[0].size.y], robot.body.size_mm[:2] * MM)
    for n in LEGS:
        assert ids[f"{n}/foot"].frame_id == frame_name(n, "foot") and ids[f"{n}/link3"].frame_locked
    logs = [check_foxglove_message("foxglove.Log", fm.Log.get_schema().data, base64.b64decode(s["data"])) for s in got["samples"][fs.LOG]]
    assert any(log.name == "test" and "hello Foxglove" in log.message for log in logs), [(x.name, x.message) for x in logs]


def test_view_cli_serves_foxglove_on_the_given_port(free_port, tmp_path):
    """`quadarm view --foxglove --port P` with no robot on the bus: a client is offered every channel."""
    node = node_or_skip()
    port = free_port
    bus = f"tcp/127.0.0.1:{port + 1 if port < 65535 else port - 1}"
    env = dict(os.environ, PYTHONUNBUFFERED="1", CI="true")
    view = subprocess.Popen([str(ROOT / ".venv" / "bin" / "quadarm"), "view", "--foxglove", "--port", str(port), "--duration", "20",
                             "--listen", bus], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env)
    try:
        line = view.stderr.readline()
        assert f"ws://127.0.0.1:{port}" in line, line + view.stderr.read()
        r = subprocess.run([node, str(CLIENT), "listen", f"ws://127.0.0.1:{port}", "3", "1"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        got = json.loads(r.stdout)
        assert {c["topic"] for c in got["channels"]} == {k for k, _ in bus_keys()} | set(fs.TOPICS)
    finally:
        view.terminate()
        view.wait(20)
    assert view.returncode == 0, view.stderr.read()


# --- in a recording -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def walk_recording(robot, tmp_path_factory):
    path = tmp_path_factory.mktemp("foxglove") / "walk.mcap"
    port = 0
    from tests.conftest import _free_port

    while port in (0, 7447):
        port = _free_port()
    said = {}

    def on_start(session):
        said["node"] = Node(session, "test")
        said["node"].event("test", "a recorded event", level="warning")

    walk(robot, Command(vx=40), duration_s=2.5, bus=BusOptions(listen=[f"tcp/127.0.0.1:{port}"]), progress=False,
         record=str(path), on_start=on_start, on_stop=lambda: said["node"].close())
    return path


def test_a_recording_carries_the_robot_in_3d(walk_recording, robot):
    """Read back with the mcap reader: every 3D message decodes with its own schema (the SDK's) and
    validates against Foxglove's JSON schema; the transforms are the recorded servo commands through
    the leg's kinematics and the recorded body pose; the robot's shapes come first."""
    with open(walk_recording, "rb") as f:
        recs = list(make_reader(f).iter_messages(log_time_order=False))
    derived = [r for r in recs if r[1].message_encoding != "json"]
    assert {ch.topic for _, ch, _ in derived} == set(fs.TOPICS)
    servo: dict[str, dict[int, tuple]] = {n: {} for n in LEGS}
    targets = {}
    for _, ch, msg in recs:
        if ch.topic == m.GAIT_TARGETS.key:
            targets[msg.log_time] = m.decode(msg.data, m.FootTargets)
        elif ch.message_encoding == "json" and ch.topic.endswith("/servo"):
            c = m.decode(msg.data, m.ServoCommand)
            servo[c.leg][msg.log_time] = c.joint_rad
    assert targets and all(servo.values())

    decoded = []
    for schema, ch, msg in derived:
        assert schema.encoding == "protobuf" and ch.message_encoding == "protobuf"
        assert schema.name == fs.TOPICS[ch.topic].get_schema().name and schema.data == fs.TOPICS[ch.topic].get_schema().data
        decoded.append((ch.topic, msg.log_time, check_foxglove_message(schema.name, schema.data, msg.data)))
    by_topic = Counter(t for t, _, _ in decoded)
    robots = [t for topic, t, _ in decoded if topic == fs.ROBOT]
    assert min(robots) <= min(t for topic, t, _ in decoded if topic == fs.TRANSFORMS)  # the robot is there from the start
    assert 1 <= by_topic[fs.SCENE] <= len(targets)
    # one message per planner tick (a tick cut by a flush makes two), not one per servo command
    assert len(targets) <= by_topic[fs.TRANSFORMS] < 2 * len(targets)

    # every transform, by (parent, child, its stamp): each source message's exactly once
    tfs: dict[tuple[str, str, int], object] = {}
    for topic, t, msg in decoded:
        if topic == fs.TRANSFORMS:
            for tf in msg.transforms:
                stamp = tf.timestamp.seconds * 1_000_000_000 + tf.timestamp.nanos
                assert stamp <= t  # a message goes with the last of its transforms
                key = (tf.parent_frame_id, tf.child_frame_id, stamp)
                assert key not in tfs or key[0] == fs.BODY_FRAME or key[1].endswith("_foot"), key  # only the fixed ones repeat
                tfs[key] = tf
    fixed = {(p, c): tf for (p, c, _), tf in tfs.items() if p == fs.BODY_FRAME or c.endswith("_foot")}
    for t, want in targets.items():
        tf = tfs[(fs.WORLD_FRAME, fs.BODY_FRAME, t)]
        assert np.allclose([tf.translation.x, tf.translation.y, tf.translation.z], np.array(want.body_xyz) * MM)
        assert np.allclose(transform_matrix(tf)[:3, :3], rpy_rotations(np.array([want.body_rpy]))[0], atol=1e-9)
    for leg, answers in servo.items():
        for t, q in answers.items():
            T = transform_matrix(fixed[(fs.BODY_FRAME, frame_name(leg, "base"))])
            for a, b in zip(LEG_FRAMES[:3], LEG_FRAMES[1:4]):
                T = T @ transform_matrix(tfs[(frame_name(leg, a), frame_name(leg, b), t)])
            T = T @ transform_matrix(fixed[(frame_name(leg, "link3"), frame_name(leg, "foot"))])
            assert np.allclose(T[:3, 3], robot.mounts[leg].to_body(robot.legs[leg].forward(np.array(q))), atol=1e-6), (leg, t)
    n_moving = sum(1 for p, c, _ in tfs if not (p == fs.BODY_FRAME or c.endswith("_foot")))
    assert n_moving == len(targets) + 3 * sum(map(len, servo.values()))  # nothing else moves
    logs = [msg for topic, _, msg in decoded if topic == fs.LOG]
    assert any(x.name == "test" and x.message == "[test] a recorded event" and x.level == fm.LogLevel.Warning.value for x in logs)


def test_a_walk_records_the_bus_and_adds_the_3d_channels_when_it_closes(walk_recording):
    """The walk's recorder wrote the bus channels only; the 3D channels (checked above) were made
    from them after the walk, by the finish step."""
    with open(walk_recording, "rb") as f:
        reader = make_reader(f)
        meta = {md.name: md.metadata for md in reader.iter_metadata()}
        s = reader.get_summary()
    assert meta["quadarm"]["foxglove_3d"] == "at finish"
    assert {ch.topic for ch in s.channels.values() if ch.message_encoding == "protobuf"} == set(fs.TOPICS)


def _bus_messages():
    """(key, payload, log time) of the sample recording's bus channels, in the order recorded."""
    with open(ROOT / "recordings" / "sample.mcap", "rb") as f:
        return [(ch.topic, msg.data, msg.log_time) for _, ch, msg in make_reader(f).iter_messages(log_time_order=False)
                if not is_3d_channel(ch)]


def _by_topic(path) -> dict[str, list]:
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        for sc, ch, msg in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(ch.topic, []).append((ch.message_encoding, sc.name if sc else "", msg.log_time, msg.publish_time,
                                                 msg.sequence, msg.data))
    return out


@pytest.mark.parametrize("robots", [(None,), ("rex", "ada")], ids=["one robot", "two robots"])
def test_the_3d_channels_made_after_the_fact_equal_the_live_ones(robot, tmp_path, robots):
    """The same bus messages recorded twice: once with the 3D channels made live (written out at
    uneven moments, as a recorder's thread does), once with the bus channels only, completed by
    `finish`: topic for topic, message for message the same."""
    bus = [(m.key_in(ns, key), data, t + i) for i, ns in enumerate(robots) for key, data, t in _bus_messages()]
    bus.sort(key=lambda x: x[2])
    live = McapLog(tmp_path / "live.mcap", robot.spec, command_line=["test"], foxglove_3d=True, one_robot=len(robots) == 1)
    later = McapLog(tmp_path / "later.mcap", robot.spec, command_line=["test"], one_robot=len(robots) == 1)
    for i, (key, data, t) in enumerate(bus):
        live.add(key, data, t)
        later.add(key, data, t)
        if i % 37 == 0 or i % 101 == 0:
            live.write_3d()
    live.finish()
    later.finish()
    assert not any(t.endswith(tuple(fs.TOPICS)) for t in _by_topic(tmp_path / "later.mcap"))
    c = finish(tmp_path / "later.mcap")
    assert not c["truncated"] and c["derived"] > 0
    a, b = _by_topic(tmp_path / "live.mcap"), _by_topic(tmp_path / "later.mcap")
    three_d = {t for t in a if t.endswith(tuple(fs.TOPICS))}
    want = set(fs.TOPICS) if len(robots) == 1 else {f"{ns}/{t}" for ns in robots for t in fs.TOPICS}
    assert three_d == want
    assert a.keys() == b.keys()
    for topic in a:
        assert a[topic] == b[topic], topic


def test_replay_and_recover_read_a_recording_with_3d_channels(walk_recording, robot, tmp_path):
    """The rerun replay skips the 3D channels (they are not the bus's) and replays the rest; recover
    copies them like every other channel."""
    with open(walk_recording, "rb") as f:
        s = make_reader(f).get_summary()
    counts = {s.channels[cid].topic: n for cid, n in s.statistics.channel_message_counts.items()}
    result = replay_to_rerun(walk_recording, robot, rrd=str(tmp_path / "w.rrd"), progress=False)
    assert result["not_bus"] == {t: counts[t] for t in fs.TOPICS}
    assert not result["unknown"] and not result["malformed"]
    assert result["per_topic"] == {t: n for t, n in counts.items() if t not in fs.TOPICS}
    c = recover(walk_recording, tmp_path / "copy.mcap")
    assert not c["truncated"] and c["messages"] == s.statistics.message_count
    with open(tmp_path / "copy.mcap", "rb") as f:
        copied = make_reader(f).get_summary()
    assert {copied.channels[cid].topic: n for cid, n in copied.statistics.channel_message_counts.items()} == counts
    assert {sc.name for sc in copied.schemas.values()} >= {t.get_schema().name for t in fs.TOPICS.values()}


# --- the layout ---------------------------------------------------------------------------------------


def test_the_shipped_layout_is_the_generated_one_and_names_real_channels():
    shipped = (ROOT / LAYOUT_FILE).read_text()
    assert shipped == layout_json(), f"{LAYOUT_FILE} is stale: python -m recordings.foxglove_view writes it again"
    doc = json.loads(shipped)
    cfg = doc["configById"]
    kinds = Counter(k.split("!")[0] for k in cfg)
    assert kinds["3D"] == 1 and kinds["Plot"] == 2 + len(LEGS) and kinds["RosOut"] == 1  # margin, attitude, legs
    topics = dict(bus_keys())
    for key, panel in cfg.items():
        for path in panel.get("paths", []):
            topic_key, field = path["value"].split(".", 1)
            field = field.split("[")[0]
            assert field in topics[topic_key].type.__struct_fields__, path
    assert set(cfg["3D!robot"]["topics"]) <= set(fs.TOPICS) and cfg["3D!robot"]["followTf"] == fs.BODY_FRAME
    assert cfg["RosOut!events"]["topicToRender"] == fs.LOG and fs.TOPICS[fs.LOG] is fm.Log

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(doc["layout"])) == sorted(cfg)
