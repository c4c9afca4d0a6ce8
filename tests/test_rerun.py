"""Bus messages into rerun: a recording written here with the mcap Writer (known content, a
malformed payload, an unknown key), and a short walk recorded and watched live, replayed into
.rrd files headless and read back with rerun's own reader."""

from __future__ import annotations

import json
import threading
import time
from collections import Counter, defaultdict

import numpy as np
import pytest
import rerun as rr
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from gait.planner import Command
from leg.geometry import chain_frames
from core import messages as m
from core.bus import BusOptions
from core.spec import DEFAULT_ROBOT
from core.transforms import rpy_rotations
from quadarm.launch import walk
from core.messages import LEGS
from recordings.rerun_view import LiveView, messages_in_log_time_order, replay_to_rerun

T0 = 1_700_000_000_000_000_000  # ns, the first message's log time
# make test (pytest-xdist): these tests share one replayed recording, so one worker runs them all
pytestmark = pytest.mark.xdist_group("rerun")

DT = 10_000_000  # 100 Hz
TICKS = 60
REFUSED = range(20, 25)  # ticks where leg fl answers "unreachable"


class McapOut:
    """An MCAP file written the way the recorder writes one: a channel per key, the message
    type's JSON Schema, payloads unchanged."""

    def __init__(self, path, chunk_size: int = 8 * 1024):
        self.f = open(path, "wb")
        self.w = Writer(self.f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self.w.start(profile="quadarm", library="tests")
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.lock = threading.Lock()

    def put(self, key: str, payload: bytes, log_time: int, stamp_ns: int | None = None) -> None:
        with self.lock:
            ch = self.channels.get(key)
            if ch is None:
                topic = m.topic_for_key(key)
                sid = 0
                if topic is not None:
                    name = topic.type.__name__
                    if name not in self.schemas:
                        self.schemas[name] = self.w.register_schema(name, "jsonschema", json.dumps(m.schema(topic.type)).encode())
                    sid = self.schemas[name]
                ch = self.channels[key] = self.w.register_channel(key, "json", sid)
            self.w.add_message(ch, log_time=log_time, publish_time=stamp_ns or log_time, data=payload)

    def msg(self, key: str, msg: m.Message, log_time: int) -> None:
        msg.stamp_ns = log_time - T0 + 1
        self.put(key, m.encode(msg), log_time, msg.stamp_ns)

    def close(self) -> None:
        with self.lock:
            self.w.finish()
            self.f.close()


def joints(robot, leg: str, i: int) -> np.ndarray:
    return robot.legs[leg].home + 0.01 * i * np.array([1.0, -0.5, 0.3]) * (1 if leg in ("fl", "rr") else -1)


def contact(i: int) -> dict[str, bool]:
    swing = ("fl", "rr") if i % 20 < 8 else ()
    return {n: n not in swing for n in LEGS}


def body(i: int):
    return (0.5 * i, 0.2 * i, 70.0), (0.0, 0.01, 0.005 * i)


def write_synthetic(path, robot, attach: bytes | None = None) -> None:
    out = McapOut(path)
    if attach is not None:
        out.w.add_attachment(T0, T0, "robot.toml", "application/toml", attach)
    for i in range(TICKS):
        t = T0 + i * DT
        xyz, rpy = body(i)
        feet = {n: robot.stance_foot_mm + [0.2 * i, 0.0, 0.0] for n in LEGS}
        out.msg(m.GAIT_TARGETS.key, m.FootTargets(
            gait="trot", mode="walk", feet=m.PerLeg3(*(tuple(map(float, feet[n])) for n in LEGS)),
            contact=m.PerLegBool(*(contact(i)[n] for n in LEGS)), phase=(i % 60) / 60, leg_phase=m.PerLegFloat(0, 0, 0, 0),
            margin_mm=5.0 + i, com_xy=(xyz[0], xyz[1]), body_xyz=xyz, body_rpy=rpy, velocity=(50.0, 0.0, 0.0)), t)
        for k, n in enumerate(LEGS):
            q = joints(robot, n, i)
            kin = robot.legs[n]
            out.msg(m.LEG_SERVO.of(n), m.ServoCommand(leg=n, joint_rad=tuple(map(float, q)), servo_deg=tuple(map(float, kin.servo_deg(q))),
                                                      pulse_us=tuple(map(float, kin.pulse_us(q))), targets_seq=i), t + 1_000_000 + k)
            status = "unreachable" if n == "fl" and i in REFUSED else "ok"
            out.msg(m.LEG_STATE.of(n), m.LegState(leg=n, status=status, reason="out of reach" if status != "ok" else "",
                                                  targets_seq=i), t + 2_000_000 + k)
            if i % 5 == 0:  # the bridge measures a round trip every other telemetry message
                out.msg(m.BRIDGE_TELEMETRY.of(n), m.BridgeTelemetry(leg=n, backend="test", acked_seq=i, pulse_us=(1500.0,) * 3,
                                                                    rtt_ms=1.0 + 0.01 * i if i % 10 == 0 else None), t + 3_000_000 + k)
        if i in (10, 30, 40):
            level = {10: "info", 30: "warning", 40: "error"}[i]
            out.msg(m.EVENTS.key, m.Event(source="planner", kind="scaled", level=level, message=f"tick {i}"), t + 4_000_000)
        if i in (0, 1, 30):  # the same command twice, then another one
            out.msg(m.CMD_VELOCITY.key, m.VelocityCommand(vx=50.0 if i < 30 else 20.0), t + 5_000_000)
        if i == 50:
            out.msg(m.ESTOP_ENGAGE.key, m.Estop(source="test", reason="a test"), t + 5_000_000)
        if i == 15:  # a servo command that does not decode, and targets that are not JSON
            out.put(m.LEG_SERVO.of("fl"), b'{"leg": "fl", "joint_rad": [1.0, 2.0]}', t + 6_000_000)
            out.put(m.GAIT_TARGETS.key, b"not json at all", t + 6_000_001)
        if i == 3:
            out.put("quadarm/debug/whatever", b"{}", t + 7_000_000)
    out.close()


# --- reading an .rrd back -------------------------------------------------------------------------


def read_rrd(path) -> dict[str, list]:
    """Per entity path: its temporal chunks (static ones under 'static:' + path)."""
    out: dict[str, list] = defaultdict(list)
    for c in rr.chunk.RrdReader(path).stream().to_chunks():
        out[("static:" if c.is_static else "") + c.entity_path].append(c)
    return out


def rows(chunks, entity: str) -> int:
    return sum(c.num_rows for c in chunks.get(entity, []))


def column(chunks, entity: str, component: str) -> tuple[np.ndarray, list]:
    """(times in s on the 'time' timeline, values) of one component of an entity, in time order."""
    times, values = [], []
    for c in chunks[entity]:
        b = c.to_record_batch()
        names = b.schema.names
        times += [v / 1e9 for v in b.column(names.index("time")).cast("int64").to_pylist()]
        values += b.column(names.index(component)).to_pylist()
    order = np.argsort(times, kind="stable")
    return np.asarray(times)[order], [values[i] for i in order]


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory, robot):
    d = tmp_path_factory.mktemp("rerun")
    path = d / "synthetic.mcap"
    write_synthetic(path, robot)
    result = replay_to_rerun(path, robot, rrd=str(d / "synthetic.rrd"), progress=False)
    return path, result, read_rrd(d / "synthetic.rrd")


# --- tests ----------------------------------------------------------------------------------------


def test_replay_counts_and_entities(synthetic):
    path, result, chunks = synthetic
    with open(path, "rb") as f:
        stats = make_reader(f).get_summary().statistics
    assert result["messages"] == stats.message_count
    assert result["malformed"] == {"quadarm/leg/fl/servo": 1, "quadarm/gait/targets": 1}
    assert result["unknown"] == {"quadarm/debug/whatever": 1}
    assert result["per_topic"]["quadarm/leg/rr/servo"] == TICKS
    assert result["seconds"] == pytest.approx((stats.message_end_time - stats.message_start_time) / 1e9)
    for n in LEGS:
        for e in (f"/world/robot/legs/{n}", f"/world/robot/feet/{n}",
                  *(f"/plots/{n}/{q}/{j}" for q in ("joint_rad", "servo_deg") for j in ("t1", "t2", "t3"))):
            assert rows(chunks, e) == TICKS, e  # one row per (valid) servo message
        assert rows(chunks, f"/plots/{n}/rtt_ms") == TICKS // 10  # only when the bridge measured one
    for e in ("/world/robot", "/world/robot/targets", "/world/support", "/world/com", "/plots/body/margin_mm"):
        assert rows(chunks, e) == TICKS, e  # one row per valid targets message
    assert rows(chunks, "static:/world/robot/body") == 1
    # the text log: 3 events + 2 malformed payloads; fl refused then ok again; 2 distinct commands + the estop
    _, text = column(chunks, "/log/events", "TextLog:text")
    assert len(text) == 5 and sum("malformed" in s[0] for s in text) == 2
    _, levels = column(chunks, "/log/events", "TextLog:level")
    assert sorted(l[0] for l in levels) == sorted(["INFO", "WARN", "ERROR", "WARN", "WARN"])
    times, legtext = column(chunks, "/log/legs/fl", "TextLog:text")
    assert len(legtext) == 2 and "unreachable" in legtext[0][0] and "out of reach" in legtext[0][0]
    assert times[0] == pytest.approx(REFUSED[0] * DT / 1e9, abs=0.005) and times[1] == pytest.approx(REFUSED[-1] * DT / 1e9 + 0.01, abs=0.005)
    assert all(e not in chunks for e in ("/log/legs/fr", "/log/legs/rl", "/log/legs/rr"))
    _, cmds = column(chunks, "/log/commands", "TextLog:text")
    assert len(cmds) == 3 and "estop engaged" in cmds[-1][0]
    # the layout travels with the recording: 3D view, margin, attitude, text log and 3 plots per leg
    store = rr.chunk.RrdReader(result["rrd"]).blueprints()[0]
    paths = {c.entity_path for c in rr.chunk.RrdReader(result["rrd"]).stream(store=store).to_chunks()}
    assert len([p for p in paths if p.startswith("/view/") and p.count("/") == 2]) == 4 + 3 * len(LEGS)


def test_the_geometry_is_the_robots(synthetic, robot):
    _, _, chunks = synthetic
    for n in LEGS:
        kin, mount = robot.legs[n], robot.mounts[n]
        t, strips = column(chunks, f"/world/robot/legs/{n}", "LineStrips3D:strips")
        q = np.array([joints(robot, n, i) for i in range(TICKS)])
        pts = np.array([s[0] for s in strips])  # one strip per row: (k, 3) in the body frame
        assert np.allclose(pts[:, -3:], mount.to_body(kin.points(q)), atol=1e-3)  # float32
        assert np.allclose(pts[:, 0], mount.xyz, atol=1e-3)  # from the leg's base
        frames = mount.to_body(np.stack([f[..., :3, 3] for f in chain_frames(kin.chain, q)], axis=1))
        gap = np.linalg.norm(pts[:, :, None] - frames[:, None], axis=-1).min(axis=-1)
        assert gap.max() < 1e-3  # every corner of the drawing is a frame of the description's chain
        _, tips = column(chunks, f"/world/robot/feet/{n}", "Points3D:positions")
        assert np.allclose(np.array(tips)[:, 0], mount.to_body(kin.forward(q)), atol=1e-3)
        _, j2 = column(chunks, f"/plots/{n}/joint_rad/t2", "Scalars:scalars")
        assert np.allclose(np.array(j2)[:, 0], q[:, 1])
        assert np.allclose(t, np.arange(TICKS) * DT / 1e9 + 0.001 + LEGS.index(n) * 1e-9, atol=1e-9)
    _, targets = column(chunks, "/world/robot/targets", "Points3D:positions")
    i = 7
    want = [robot.mounts[n].to_body(robot.stance_foot_mm + [0.2 * i, 0.0, 0.0]) for n in LEGS]
    assert np.allclose(targets[i], want, atol=1e-3)
    _, xyz = column(chunks, "/world/robot", "Transform3D:translation")
    assert np.allclose(np.array(xyz)[:, 0], [body(i)[0] for i in range(TICKS)])
    # the support polygon: the hull of the stance feet in the world, on the ground
    _, poly = column(chunks, "/world/support", "LineStrips3D:strips")
    for i in (0, 10):  # two feet swing at tick 0 (a diagonal: a segment), none at tick 10
        origin, rpy = body(i)
        R = rpy_rotations(rpy)
        feet_world = [robot.mounts[n].to_body(robot.stance_foot_mm + [0.2 * i, 0.0, 0.0]) @ R.T + origin
                      for n in LEGS if contact(i)[n]]
        p = np.array(poly[i][0])
        assert np.allclose(p[:, 2], 0.0)
        assert {tuple(np.round(v, 2)) for v in p[:, :2]} == {tuple(np.round(v, 2)) for v in np.array(feet_world)[:, :2]}
    _, com = column(chunks, "/world/com", "Points3D:positions")
    assert np.allclose(com[4][0], [body(4)[0][0], body(4)[0][1], 0.0])


def test_start_and_end_restrict_the_rows(tmp_path, robot):
    path = tmp_path / "r.mcap"
    write_synthetic(path, robot)
    result = replay_to_rerun(path, robot, rrd=str(tmp_path / "part.rrd"), start_s=0.2, end_s=0.4, progress=False)
    chunks = read_rrd(tmp_path / "part.rrd")
    for n in LEGS:
        assert rows(chunks, f"/plots/{n}/joint_rad/t1") == 20
        t, _ = column(chunks, f"/plots/{n}/joint_rad/t1", "Scalars:scalars")
        assert 0.2 <= t.min() and t.max() < 0.4  # still seconds from the recording's start
    assert rows(chunks, "/world/robot/targets") == 20
    assert result["per_topic"]["quadarm/leg/fl/servo"] == 20
    assert result["malformed"] == {}  # the bad payloads are at tick 15, before the window
    _, text = column(chunks, "/log/events", "TextLog:text")
    assert text == [["planner: [scaled] tick 30"]]


def test_the_robot_comes_from_the_recording(tmp_path, robot):
    text = DEFAULT_ROBOT.read_text().replace('name = "quadarm-seed"', 'name = "attached-bot"')
    assert "attached-bot" in text
    path = tmp_path / "a.mcap"
    write_synthetic(path, robot, attach=text.encode())
    result = replay_to_rerun(path, None, rrd=str(tmp_path / "a.rrd"), progress=False)
    assert result["robot"] == "attached-bot"
    assert result["per_topic"]["quadarm/leg/fl/servo"] == TICKS + 1


def test_log_time_order_matches_the_library(tmp_path, robot):
    path = tmp_path / "o.mcap"
    out = McapOut(path, chunk_size=512)  # many small chunks, written out of order: they overlap
    rng = np.random.default_rng(2)
    for k, t in enumerate(rng.integers(0, 10_000_000, 400)):
        out.put("quadarm/events", m.encode(m.Event(source="x", kind="k", message=str(k))), T0 + int(t) // 7 * 7)
    out.close()
    with open(path, "rb") as f:
        r = make_reader(f)
        want = [(c.topic, x.log_time, x.data) for _, c, x in r.iter_messages(log_time_order=True)]
        got = [(c.topic, x.log_time, x.data) for c, x in messages_in_log_time_order(r, f)]
        assert got == want
        lo, hi = T0 + 2_000_000, T0 + 6_000_000
        want = [(x.log_time, x.data) for _, c, x in r.iter_messages(log_time_order=True, starting_at=lo, ending_before=hi)]
        got = [(x.log_time, x.data) for c, x in messages_in_log_time_order(r, f, starting_at=lo, ending_before=hi)]
        assert got == want and 0 < len(got) < 400


def test_a_walk_recorded_and_watched_live(tmp_path, robot, free_port):
    """The real pipeline: a 1.5 s trot in one process; a test subscriber records it to MCAP and
    a LiveView watches it; both .rrd files have a row per servo command of each leg."""
    out = McapOut(tmp_path / "walk.mcap", chunk_size=64 * 1024)
    live_stream = rr.RecordingStream("quadarm-test-live")
    live_stream.save(str(tmp_path / "live.rrd"))
    views: list[LiveView] = []
    subs = []

    def on_start(session):
        def on_sample(sample):
            payload = sample.payload.to_bytes()
            try:
                stamp = json.loads(payload).get("stamp_ns", 0)
            except ValueError:
                stamp = 0
            out.put(str(sample.key_expr), payload, time.time_ns(), stamp)

        subs.append(session.declare_subscriber("quadarm/**", on_sample))
        views.append(LiveView(session, robot, live_stream))

    walk(robot, Command(vx=40), duration_s=1.5, bus=BusOptions(listen=[f"tcp/127.0.0.1:{free_port}"]), progress=False, on_start=on_start)
    views[0].close()
    live_stream.disconnect()
    out.close()
    live = views[0].logger
    assert views[0].handler_errors == 0 and not live.malformed

    result = replay_to_rerun(tmp_path / "walk.mcap", robot, rrd=str(tmp_path / "walk.rrd"), progress=False)
    with open(tmp_path / "walk.mcap", "rb") as f:
        recorded = Counter(c.topic for _, c, _ in make_reader(f).iter_messages())
    assert result["per_topic"] == dict(recorded) and not result["malformed"]
    replayed, watched = read_rrd(tmp_path / "walk.rrd"), read_rrd(tmp_path / "live.rrd")
    assert recorded[m.GAIT_TARGETS.key] >= 20  # ~150 ticks on an idle machine
    for n in LEGS:
        key = m.LEG_SERVO.of(n)
        assert recorded[key] >= 20
        for e in (f"/plots/{n}/joint_rad/t1", f"/plots/{n}/servo_deg/t3", f"/world/robot/legs/{n}"):
            assert rows(replayed, e) == recorded[key], e
            assert rows(watched, e) == live.counts[key], e
    for chunks, counts in ((replayed, recorded), (watched, live.counts)):
        assert rows(chunks, "/world/robot/targets") == counts[m.GAIT_TARGETS.key]
        assert rows(chunks, "/world/support") == counts[m.GAIT_TARGETS.key]
        t, margin = column(chunks, "/plots/body/margin_mm", "Scalars:scalars")
        assert len(margin) and np.all(np.diff(t) >= 0)


def test_the_live_view_says_when_showing_a_message_fails(tmp_path, robot, free_port):
    """It used to swallow every exception without a word: now each is counted and said on
    quadarm/events, with where it was raised."""
    from core.bus import open_session

    stream = rr.RecordingStream("quadarm-test-broken")
    stream.save(str(tmp_path / "broken.rrd"))
    session = open_session(BusOptions(listen=[f"tcp/127.0.0.1:{free_port}"]))
    events = []
    try:
        session.declare_subscriber(m.EVENTS.key, lambda s: events.append(m.decode(s.payload.to_bytes(), m.Event)))
        view = LiveView(session, robot, stream)

        def broken(key, payload, now):
            raise RuntimeError("rerun went away")

        view.logger.log = broken
        session.put(m.ESTOP_RELEASE.key, m.encode(m.Estop(source="test")))
        deadline = time.monotonic() + 5
        while not events and time.monotonic() < deadline:
            time.sleep(0.02)
        view.close()
    finally:
        session.close()
    assert view.handler_errors >= 1
    assert any(e.source == "viewer" and e.kind == "error" and "RuntimeError: rerun went away at " in e.message for e in events), events
