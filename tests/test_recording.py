"""Recording the bus to MCAP (recordings.recorder), rescuing a cut-off recording (`quadarm
recover`) and playing a recording back onto the bus (recordings.playback, `quadarm replay
--to-bus`).

Reuses the bus tests' helpers (tests/test_bus.py): a fresh loopback endpoint per test, the
in-process robot, the console-script subprocesses (each terminated and waited for at
teardown) and the sessions fixture (each session closed at teardown). Nothing here asserts a
speed; the replay timing checks are behaviour checks with generous bounds (see there).
"""

from __future__ import annotations

import gc
import json
import os
import signal
import statistics
import subprocess
import threading
import time
import tomllib
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from gait.planner import Command
from leg.node import LegNode
from core import __version__
from core import messages as m
from core.bus import BusOptions
from quadarm.cli import main
from quadarm.launch import walk
from recordings.foxglove_scene import TOPICS as FOXGLOVE_TOPICS
from recordings.playback import replay_to_bus
from tests.conftest import _free_port
from tests.test_bus import QUADARM, InProcRobot, Procs, observe, procs, sessions, wait_until  # noqa: F401 (fixtures)

# make test (pytest-xdist): these tests share one recorded walk, so one worker runs them all
pytestmark = pytest.mark.xdist_group("recording")

TARGETS = m.GAIT_TARGETS.key
ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "recordings" / "sample.mcap"
EXPECTED_TOPICS = {TARGETS} | {
    t.of(n) for t in (m.LEG_SERVO, m.LEG_STATE, m.BRIDGE_TELEMETRY) for n in m.LEGS}


# --- helpers ------------------------------------------------------------------------------------


def read_all(path: Path, log_time_order: bool = False) -> list[tuple]:
    """(schema, channel, message) of every message of a valid MCAP file, in file order by default."""
    with open(path, "rb") as f:
        return list(make_reader(f).iter_messages(log_time_order=log_time_order))


def bus_records(recs: list[tuple]) -> list[tuple]:
    """The records of the bus's own channels (JSON), without the 3D channels the recorder
    derives from them for Foxglove (recordings.foxglove_scene, protobuf)."""
    return [r for r in recs if r[1].message_encoding == "json"]


def bus_count(summary) -> int:
    """How many of a recording's messages came from the bus."""
    return sum(n for cid, n in summary.statistics.channel_message_counts.items() if summary.channels[cid].message_encoding == "json")


def summary_of(path: Path):
    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def targets_seqs(path: Path) -> list[int]:
    return [json.loads(msg.data)["seq"] for _, ch, msg in read_all(path) if ch.topic == TARGETS]


def validate_all(recs: list[tuple]) -> None:
    """Every message validates against its channel's schema, which is the one core.messages
    generates for the key's message type."""
    validators = {}
    for schema, channel, msg in recs:
        assert channel.message_encoding == "json", channel
        assert schema is not None, f"{channel.topic} has no schema"
        if schema.id not in validators:
            assert schema.encoding == "jsonschema", schema.name
            topic = m.topic_for_key(channel.topic)
            assert topic is not None, f"a channel for a key that is no topic: {channel.topic}"
            assert schema.name == f"quadarm.{topic.type.__name__}"
            doc = json.loads(schema.data)
            assert doc == json.loads(json.dumps(m.schema(topic.type))), f"{schema.name} is not the generated schema"
            cls = jsonschema.validators.validator_for(doc)
            cls.check_schema(doc)
            # one validator per schema: what jsonschema.validate does per call, without
            # checking the schema again for each of thousands of messages
            validators[schema.id] = cls(doc)
        errors = list(validators[schema.id].iter_errors(json.loads(msg.data)))
        assert not errors, f"{channel.topic} seq {msg.sequence}: {errors[0].message}"


def run_cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONUNBUFFERED="1", CI="true")
    return subprocess.run([str(QUADARM), *args], capture_output=True, text=True, timeout=timeout, env=env,
                          stdin=subprocess.DEVNULL)


def wait_recording(procs, name: str, path: Path, min_bytes: int = 30_000) -> None:
    """Until `quadarm record` says it records and its file holds flushed chunks of messages."""
    assert procs.wait_log(name, "quadarm: recording", 20), procs.log(name)
    assert wait_until(lambda: path.exists() and path.stat().st_size >= min_bytes, 15), \
        (path.stat().st_size if path.exists() else "no file", procs.log(name))


def cut_off(path: Path) -> bool:
    """True when the file has no summary (no footer): what a SIGKILL leaves."""
    try:
        return summary_of(path) is None
    except Exception:
        return True


def listen_until_heard(node_session, other_session, timeout: float = 10.0) -> None:
    """Until other_session's puts reach node_session: then other_session knows every
    subscriber node_session declared before this call (declarations travel in order)."""
    heard = threading.Event()
    sub = node_session.declare_subscriber("probe/**", lambda s: heard.set())
    try:
        end = time.monotonic() + timeout
        while not heard.is_set() and time.monotonic() < end:
            other_session.put("probe/x", b"")
            heard.wait(0.05)
        assert heard.is_set(), "the two sessions never heard each other"
    finally:
        sub.undeclare()


class Arrivals:
    """A subscriber callback keeping (time.monotonic_ns() at arrival, key, payload)."""

    def __init__(self):
        self.lock = threading.Lock()
        self.items: list[tuple[int, str, bytes]] = []

    def __call__(self, sample) -> None:
        t = time.monotonic_ns()
        with self.lock:
            self.items.append((t, str(sample.key_expr), sample.payload.to_bytes()))

    def on(self, key: str) -> list[tuple[int, m.Message]]:
        with self.lock:
            items = list(self.items)
        topic = m.topic_for_key(key)
        return [(t, m.decode(d, topic.type)) for t, k, d in items if k == key]


# --- a short simulated walk, recorded in process -----------------------------------------------


WALK_S = 3.0


@pytest.fixture(scope="module")
def walk_recording(robot, tmp_path_factory):
    path = tmp_path_factory.mktemp("walk") / "x.mcap"
    port = _free_port()
    while port == 7447:
        port = _free_port()
    summary = walk(robot, Command(vx=40), duration_s=WALK_S, bus=BusOptions(listen=[f"tcp/127.0.0.1:{port}"]),
                   progress=False, record=str(path))
    return path, summary


def test_walk_recording_has_every_topic_valid_and_stamped(walk_recording, robot):
    path, summary = walk_recording
    s = summary_of(path)
    assert s is not None and s.statistics is not None, "the walk's recording was not finalized"
    recs = read_all(path)
    assert s.statistics.message_count == len(recs)
    recs = bus_records(recs)  # the 3D channels are tests/test_foxglove.py's
    assert len(recs) == bus_count(s) and any(str(path) in n and f"recorded {len(recs)} messages" in n for n in summary.notes), summary.notes

    by_topic: dict[str, list] = {}
    for _, ch, msg in recs:
        by_topic.setdefault(ch.topic, []).append(msg)
    assert EXPECTED_TOPICS <= set(by_topic), f"missing: {sorted(EXPECTED_TOPICS - set(by_topic))}"
    assert len({ch.topic for ch in s.channels.values()}) == len(s.channels), "one channel per key"

    # rates over the recording's span (about WALK_S): generous bands, the machine may be busy
    span_s = (s.statistics.message_end_time - s.statistics.message_start_time) / 1e9
    assert WALK_S - 0.5 <= span_s <= WALK_S + 1.5, span_s
    rate = {k: len(v) / span_s for k, v in by_topic.items()}
    assert 60 <= rate[TARGETS] <= 110, rate
    for n in m.LEGS:
        assert 55 <= rate[m.LEG_SERVO.of(n)] <= 110, (n, rate)
        # a leg's state: on every change and on every STATE_EVERY-th targets (20 Hz at 100 Hz);
        # the bridges' telemetry at 10 Hz
        assert 12 <= rate[m.LEG_STATE.of(n)] <= 30, (n, rate)
        assert 5 <= rate[m.BRIDGE_TELEMETRY.of(n)] <= 13, (n, rate)
    # walk's own command is local (a bus command would lapse): the velocity in use is in the targets
    assert m.CMD_VELOCITY.key not in by_topic
    assert max(json.loads(msg.data)["velocity"][0] for msg in by_topic[TARGETS]) == pytest.approx(40.0)
    # the recorder shares the planner's session: every tick published is in the file, in order
    seqs = [json.loads(msg.data)["seq"] for msg in by_topic[TARGETS]]
    assert seqs == list(range(summary.ticks)), (len(seqs), summary.ticks, seqs[:3], seqs[-3:])

    validate_all(recs)

    # log time = arrival, in the order written; publish time = the message's own stamp
    log_times = [msg.log_time for _, _, msg in recs]
    assert all(b >= a for a, b in zip(log_times, log_times[1:])), "log times go backwards in file order"
    assert abs(log_times[0] - time.time_ns()) < 600e9, "log time is not unix ns"
    for _, ch, msg in recs:
        head = json.loads(msg.data)
        assert msg.publish_time == head["stamp_ns"], (ch.topic, msg.publish_time, head["stamp_ns"])
        assert msg.sequence == head["seq"], (ch.topic, msg.sequence, head["seq"])

    # self-contained: version, command line, the robot description and its calibrations
    with open(path, "rb") as f:
        reader = make_reader(f)
        meta = {r.name: r.metadata for r in reader.iter_metadata()}
        att = {a.name: a for a in reader.iter_attachments()}
    assert meta["quadarm"]["version"] == __version__
    assert isinstance(json.loads(meta["quadarm"]["command_line"]), list)
    assert att["robot.toml"].data == robot.spec.path.read_bytes()
    assert att["robot.toml"].media_type == "application/toml"
    legs = tomllib.loads(robot.spec.path.read_text())["legs"]
    cal_files = {f"calibration/{n}.toml": robot.spec.path.parent / leg["calibration"]
                 for n, leg in legs.items() if leg.get("calibration")}
    assert cal_files, "the default robot's legs have calibration files"
    assert {n for n in att if n.startswith("calibration/")} == set(cal_files)
    for name, f in cal_files.items():
        assert att[name].data == f.read_bytes(), name


def test_walk_recording_keeps_every_message_type_the_replays_and_views_read(walk_recording, robot, tmp_path):
    """Fewer messages per tick (a leg's state on changes and every STATE_EVERY-th tick,
    telemetry at 10 Hz) must not lose a message type: the recording holds every bus topic a
    walk publishes, each leg's state at least every STATE_EVERY targets, what `replay --to-bus`
    replays, the Foxglove 3D channels, and the rerun replay reads each leg's servo commands,
    states and telemetry from it."""
    from leg.node import STATE_EVERY
    from recordings import foxglove_scene
    from recordings.playback import DEFAULT_TOPICS
    from recordings.rerun_view import replay_to_rerun

    path, summary = walk_recording
    by_topic: dict[str, list] = {}
    for _, ch, msg in read_all(path):
        by_topic.setdefault(ch.topic, []).append(msg)
    published_by_a_walk = {t.of(n) if "{leg}" in t.key else t.key for t in m.TOPICS for n in m.LEGS
                           if t not in (m.CMD_VELOCITY, m.CMD_POSE, m.CMD_LEG, m.ESTOP_ENGAGE, m.ESTOP_RELEASE, m.EVENTS, m.SIM_STATE, m.SIM_PUSH,
                                        m.IMU, m.ATTITUDE, m.RELAX)}  # a person, a world, a body IMU (walk's own command is local)
    assert published_by_a_walk == EXPECTED_TOPICS
    assert published_by_a_walk <= set(by_topic), sorted(published_by_a_walk - set(by_topic))
    assert {TARGETS} == {t for t in DEFAULT_TOPICS if t in by_topic}  # what --to-bus replays (the estop: none here)
    assert {foxglove_scene.TRANSFORMS, foxglove_scene.ROBOT, foxglove_scene.SCENE} <= set(by_topic)
    for n in m.LEGS:
        states = [m.decode(x.data, m.LegState) for x in by_topic[m.LEG_STATE.of(n)]]
        seqs = [st.targets_seq for st in states]
        assert seqs[0] <= STATE_EVERY and all(0 < b - a <= STATE_EVERY for a, b in zip(seqs, seqs[1:])), (n, seqs[:20])
        assert seqs[-1] >= summary.ticks - STATE_EVERY
        assert all(st.status == "ok" and st.joint_rad is not None for st in states)
    counts = replay_to_rerun(path, robot, rrd=str(tmp_path / "walk.rrd"), progress=False)
    assert not counts["malformed"] and not counts["unknown"], counts
    for key in published_by_a_walk:
        assert counts["per_topic"].get(key) == len(by_topic[key]), (key, counts["per_topic"].get(key))


def test_walk_cli_records_by_default_to_the_given_file_and_not_with_no_record(endpoint, procs, tmp_path):
    """`quadarm walk` records to recordings/walk-DATE-TIME.mcap (in its working directory),
    to --record FILE, and nowhere with --no-record. Three walks at once, each on its own port."""
    explicit = tmp_path / "explicit.mcap"
    norec = Procs(tmp_path / "norec")
    norec.tmp.mkdir()
    ports = [endpoint]
    while len(ports) < 3:
        p = _free_port()
        if p != 7447 and f"tcp/127.0.0.1:{p}" not in ports:
            ports.append(f"tcp/127.0.0.1:{p}")
    common = ("walk", "--vx", "40", "--duration", "1.5", "--quiet")
    try:
        procs.start("default", *common, "--listen", ports[0])
        procs.start("explicit", *common, "--listen", ports[1], "--record", str(explicit))
        norec.start("norec", *common, "--listen", ports[2], "--no-record")
        codes = {n: procs.procs[n].wait(30) for n in ("default", "explicit")}
        codes["norec"] = norec.procs["norec"].wait(30)
    finally:
        norec.cleanup()
    logs = {"default": procs.log("default"), "explicit": procs.log("explicit"), "norec": norec.log("norec")}
    assert codes == {"default": 0, "explicit": 0, "norec": 0}, {n: v[-800:] for n, v in logs.items()}

    defaults = sorted((tmp_path / "recordings").glob("walk-*.mcap"))
    assert len(defaults) == 1, defaults
    assert not list(norec.tmp.rglob("*.mcap")), "--no-record wrote a recording"
    assert "recorded" not in logs["norec"]
    for name, f in (("default", defaults[0]), ("explicit", explicit)):
        s = summary_of(f)
        assert s is not None and s.statistics is not None, name
        said = [ln for ln in logs[name].splitlines() if ln.startswith("recorded ")]
        assert said and said[-1].startswith(f"recorded {bus_count(s)} messages to "), (name, said)
        assert said[-1].endswith(str(f)) or said[-1].endswith(str(f.relative_to(tmp_path))), said
        assert EXPECTED_TOPICS <= {ch.topic for ch in s.channels.values()}, name
        with open(f, "rb") as fh:
            argv = json.loads(next(md for md in make_reader(fh).iter_metadata() if md.name == "quadarm").metadata["command_line"])
        assert "walk" in argv and ("--record" in argv) == (name == "explicit"), argv


# --- `quadarm record` in its own process ----------------------------------------------------------


def test_sigkill_loses_at_most_a_second_and_recover_rescues_the_rest(robot, endpoint, sessions, procs, tmp_path):
    bad, fixed = tmp_path / "killed.mcap", tmp_path / "fixed.mcap"
    with InProcRobot(robot, endpoint, Command(vx=40)):
        _, seen = observe(sessions, endpoint, retry_s=5)
        p = procs.start("record", "record", "--out", str(bad), "--connect", endpoint)
        wait_recording(procs, "record", bad)
        time.sleep(3.0)
        kill_t = time.monotonic()
        os.kill(p.pid, signal.SIGKILL)
        assert p.wait(10) == -signal.SIGKILL
    assert cut_off(bad), "a SIGKILLed recording should have no footer"

    r = run_cli("recover", str(bad), str(fixed))
    assert r.returncode == 0, r.stderr
    assert "cut off" in r.stdout, r.stdout
    s = summary_of(fixed)
    assert s is not None and s.statistics is not None, "the recovered file is not a valid, indexed MCAP"
    recs = read_all(fixed)
    assert s.statistics.message_count == len(recs) > 0
    validate_all(bus_records(recs))
    assert {ch.topic for _, ch, _ in recs if ch.message_encoding == "protobuf"} >= set(FOXGLOVE_TOPICS) - {"foxglove/events"}, \
        "recover made no 3D channels from what survived"
    got = targets_seqs(fixed)
    assert got == list(range(got[0], got[-1] + 1)), "recovered targets are not contiguous"
    assert len(got) >= 150, f"only {len(got)} targets recovered out of ~3 s of recording"

    # every targets message this test saw up to a second before the kill is in the file
    # (from the first one the recorder had: it subscribed after this test did)
    seen_t = {r_.msg.seq: r_.t for r_ in seen.get(TARGETS)}
    expected = {q for q, t in seen_t.items() if t <= kill_t - 1.0 and q >= got[0]}
    assert len(expected) >= 100
    missing = sorted(expected - set(got))
    lost_s = kill_t - seen_t.get(got[-1], kill_t)
    assert not missing, f"{len(missing)} targets seen >= 1 s before the kill are not in the recovered file " \
                        f"(first {missing[:5]}); the last one kept arrived {lost_s:.2f} s before the kill"
    with open(fixed, "rb") as f:
        reader = make_reader(f)
        assert any(md.name == "quadarm" for md in reader.iter_metadata())
        assert [a.data for a in reader.iter_attachments() if a.name == "robot.toml"] == [robot.spec.path.read_bytes()]


def test_sigterm_and_sigint_finalize_the_file(robot, endpoint, sessions, procs, tmp_path):
    files = {"term": tmp_path / "term.mcap", "int": tmp_path / "int.mcap"}
    with InProcRobot(robot, endpoint, Command(vx=40)):
        for name, f in files.items():  # the 3D channels when the recording closes (term) and live (int)
            procs.start(name, "record", "--out", str(f), "--connect", endpoint, *(["--live-3d"] if name == "int" else []))
        for name, f in files.items():
            wait_recording(procs, name, f)
        time.sleep(0.5)
        procs.procs["term"].send_signal(signal.SIGTERM)
        procs.procs["int"].send_signal(signal.SIGINT)
        codes = {n: procs.procs[n].wait(30) for n in files}
    assert codes == {"term": 0, "int": 0}, {n: procs.log(n)[-1000:] for n in files}
    for name, f in files.items():
        s = summary_of(f)
        assert s is not None and s.statistics is not None, f"{name}: no summary after the signal"
        recs = read_all(f)
        assert s.statistics.message_count == len(recs)
        said = [ln for ln in procs.log(name).splitlines() if ln.startswith("quadarm: recorded")]
        assert said and said[-1].startswith(f"quadarm: recorded {bus_count(s)} messages"), (said, bus_count(s))
        seqs = targets_seqs(f)
        assert len(seqs) >= 50 and seqs == list(range(seqs[0], seqs[-1] + 1)), name
        with open(f, "rb") as fh:
            argv = json.loads(next(md for md in make_reader(fh).iter_metadata() if md.name == "quadarm").metadata["command_line"])
        assert "record" in argv and argv[argv.index("--out") + 1] == str(f), argv
        assert {ch.topic for ch in s.channels.values() if ch.message_encoding == "protobuf"} >= {"foxglove/transforms", "foxglove/robot"}
        with open(f, "rb") as fh:
            made = next(md for md in make_reader(fh).iter_metadata() if md.name == "quadarm").metadata["foxglove_3d"]
        assert made == ("live" if name == "int" else "at finish"), (name, made)


def test_rotation_by_size_and_by_duration(robot, endpoint, sessions, procs, tmp_path):
    split = 40_000  # the bus channels of a 100 Hz walk: about a second of them
    runs = {"size": ["--split-size", str(split)], "dur": ["--split-duration", "1"]}
    with InProcRobot(robot, endpoint, Command(vx=40)):
        _, seen = observe(sessions, endpoint, retry_s=5)
        assert wait_until(lambda: seen.get(TARGETS), 10)
        for name, opts in runs.items():
            procs.start(name, "record", "--out", str(tmp_path / f"{name}.mcap"), "--connect", endpoint,
                        "--duration", "4.5", *opts)
        codes = {n: procs.procs[n].wait(30) for n in runs}
    assert codes == {n: 0 for n in runs}, {n: procs.log(n)[-1000:] for n in runs}
    for name in runs:
        parts = sorted(tmp_path.glob(f"{name}-*.mcap"))
        printed = [ln for ln in procs.log(name).splitlines() if ln.endswith(".mcap") and not ln.startswith("quadarm")]
        assert printed == [str(p) for p in parts], (printed, parts)
        assert not (tmp_path / f"{name}.mcap").exists(), "with a split option every file is numbered"
        assert len(parts) >= 3, f"{name}: {len(parts)} files in 4.5 s"
        all_seqs = []
        for i, part in enumerate(parts):
            s = summary_of(part)
            assert s is not None and s.statistics is not None, f"{part.name} was not finalized"
            assert s.statistics.message_count == len(read_all(part))
            with open(part, "rb") as f:
                reader = make_reader(f)
                assert any(md.name == "quadarm" for md in reader.iter_metadata()), f"{part.name}: no metadata"
                assert any(a.name == "robot.toml" for a in reader.iter_attachments()), f"{part.name}: no robot"
            seqs = targets_seqs(part)
            assert seqs, f"{part.name} holds no targets"
            if name == "size" and i < len(parts) - 1:
                assert part.stat().st_size >= split, (part.name, part.stat().st_size)
            all_seqs += seqs
        assert all_seqs == list(range(all_seqs[0], all_seqs[-1] + 1)), \
            f"{name}: targets lost or repeated across files: {sorted(set(range(all_seqs[0], all_seqs[-1] + 1)) - set(all_seqs))[:10]}"


# --- replay onto the bus -----------------------------------------------------------------------


@pytest.fixture
def estop_recording(tmp_path, robot, make_targets):
    """A recording of a robot that was stopped and let go: targets, an estop engage, targets, a
    release, targets."""
    from core.bus import Node, open_session
    from recordings.recorder import Recorder as McapRecorder

    path = tmp_path / "stopped.mcap"
    session = open_session(BusOptions(listen=[f"tcp/127.0.0.1:{_free_port()}"]))
    try:
        rec = McapRecorder(session, path, "quadarm/**", robot.spec)
        node = Node(session, "planner-was-here")
        feet = {n: robot.stance_foot_mm for n in m.LEGS}
        for i, what in enumerate(["t", "t", m.ESTOP_ENGAGE, "t", m.ESTOP_RELEASE, "t", "t"]):
            if what == "t":
                node.publish(TARGETS, make_targets(feet, seq=i))
            else:
                node.publish(what.key, m.Estop(source="someone", reason="recorded"))
            time.sleep(0.02)
        node.close()
        rec.close()
    finally:
        session.close()
    return path


def test_a_replay_never_lets_a_live_robots_estop_go_unless_told(estop_recording, robot, endpoint, capsys):
    """The live robot (a leg node here) is held by its estop; replaying a recording in which the
    estop was let go keeps it held, unless --release-estop says otherwise."""
    from core.bus import open_session

    session = open_session(BusOptions(listen=[endpoint]))
    leg = LegNode(session, robot, "rl")
    try:
        session.put(m.ESTOP_ENGAGE.key, m.encode(m.Estop(source="operator", reason="hold")))
        assert wait_until(lambda: leg.estop, 5)
        replay = ["replay", str(estop_recording), "--to-bus", "--quiet", "--speed", "5", "--connect", endpoint]
        assert main(replay) == 0
        out = capsys.readouterr().out
        assert "quadarm/estop/engage 1" in out and "quadarm/estop/release" not in out, out
        time.sleep(0.3)
        assert leg.estop, "a replay let the live robot's estop go"
        assert main([*replay, "--release-estop"]) == 0  # told to
        assert "quadarm/estop/release 1" in capsys.readouterr().out
        assert wait_until(lambda: not leg.estop, 5), "--release-estop did not release it"
    finally:
        leg.close()
        session.close()


def test_a_replay_of_servo_commands_is_refused_while_that_legs_node_runs_there(estop_recording, robot, endpoint, capsys):
    """Recorded servo commands go straight to the bridges: beside a live leg node they would be
    a second source for its bridge."""
    from core.bus import open_session

    session = open_session(BusOptions(listen=[endpoint]))
    leg = LegNode(session, robot, "rl")
    try:
        replay = ["replay", str(estop_recording), "--to-bus", "--quiet", "--speed", "5", "--connect", endpoint,
                  "--topics", "quadarm/leg/*/servo"]
        assert main(replay) == 2
        err = capsys.readouterr().err
        assert "leg/rl of the robot with no namespace is already alive" in err and "servo commands" in err, err
        assert main([*replay[:-1], m.LEG_SERVO.of("fl")]) == 0  # another leg's servos: nobody there to fight
    finally:
        leg.close()
        session.close()


def test_a_replay_of_targets_is_refused_while_a_planner_runs_there(estop_recording, planner_node, endpoint, capsys):
    """The planner listens on endpoint (conftest planner_node): targets replayed beside it would
    fight it for the legs; the estop alone may be replayed."""
    heard: list[str] = []
    sub = planner_node.session.declare_subscriber("quadarm/**", lambda s: heard.append(str(s.key_expr)))
    try:
        replay = ["replay", str(estop_recording), "--to-bus", "--quiet", "--speed", "5", "--connect", endpoint]
        assert main(replay) == 2
        err = capsys.readouterr().err
        assert "planner of the robot with no namespace is already alive on this bus" in err, err
        assert "would fight it" in err and "--namespace" in err and "Traceback" not in err, err
        time.sleep(0.3)
        assert TARGETS not in heard and m.ESTOP_ENGAGE.key not in heard, heard  # nothing went out
        assert main([*replay, "--topics", m.ESTOP_ENGAGE.key]) == 0
        assert wait_until(lambda: m.ESTOP_ENGAGE.key in heard, 5) and TARGETS not in heard
        # the same recording replayed to another robot is not refused
        assert main([*replay, "--namespace", "other"]) == 0
    finally:
        sub.undeclare()


@pytest.mark.alone  # measures the replay's timing against the wall clock
def test_replay_to_bus_drives_a_leg_node_with_the_recorded_timing(walk_recording, robot, endpoint, sessions):
    path, _ = walk_recording
    recorded = {}  # targets seq -> (log_time, payload)
    rec_servo = {}  # fl's recorded answers: targets_seq -> joint_rad
    for _, ch, msg in read_all(path):
        if ch.topic == TARGETS:
            recorded[json.loads(msg.data)["seq"]] = (msg.log_time, msg.data)
        elif ch.topic == m.LEG_SERVO.of("fl"):
            c = m.decode(msg.data, m.ServoCommand)
            rec_servo[c.targets_seq] = c.joint_rad

    node_s = sessions(BusOptions(listen=[endpoint]))
    replay_s = sessions(BusOptions(mode="client", connect=[endpoint]), retry_s=5)
    leg = LegNode(node_s, robot, "fl")
    try:
        got = Arrivals()
        node_s.declare_subscriber(TARGETS, got)
        node_s.declare_subscriber(m.LEG_SERVO.of("fl"), got)
        node_s.declare_subscriber(m.LEG_STATE.of("fl"), got)
        listen_until_heard(node_s, replay_s)
        stats = replay_to_bus(path, replay_s, progress=False)
        last = max(recorded)
        assert wait_until(lambda: any(c.targets_seq == last for _, c in got.on(m.LEG_SERVO.of("fl"))), 5), \
            f"no answer to the last replayed targets (superseded {leg.superseded})"
    finally:
        leg.close()

    assert stats["messages"] == len(recorded) and stats["per_topic"] == {TARGETS: len(recorded)}, stats
    arrived = {msg.seq: (t, msg) for t, msg in got.on(TARGETS)}
    assert set(arrived) == set(recorded), f"{len(set(recorded) - set(arrived))} replayed targets never arrived"

    # the payloads are the recorded ones, restamped by the replayer at publication
    for q, (t, msg) in arrived.items():
        orig = m.decode(recorded[q][1], m.FootTargets)
        assert 0 <= t - msg.stamp_ns < 100e6, "stamp_ns is not the moment of the replay"
        orig.stamp_ns = msg.stamp_ns
        assert orig == msg, q

    # the leg node answered the replayed targets messages (all but the few a busy node skips on
    # purpose to stay on the newest, which it counts), with the angles it chose live
    servo = [c for _, c in got.on(m.LEG_SERVO.of("fl"))]
    answered = [c.targets_seq for c in servo]
    missing = set(recorded) - set(answered)
    assert set(answered) <= set(recorded)
    assert len(missing) <= leg.superseded and len(missing) <= max(2, len(recorded) // 50), \
        f"unanswered {sorted(missing)[:10]}, superseded {leg.superseded}"
    assert all(b > a for a, b in zip(answered, answered[1:]))
    assert {st.status for _, st in got.on(m.LEG_STATE.of("fl"))} <= {"ok", "clamped"}
    for c in servo:
        if c.targets_seq in rec_servo:
            np.testing.assert_allclose(c.joint_rad, rec_servo[c.targets_seq], atol=1e-6)

    # Timing: each message's arrival, counted from the first one, against its recorded log
    # time counted from the first one. This checks behaviour (the replay keeps the recorded
    # spacing: a replay that ignored the log times would be off by up to the whole 3 s, one at
    # the wrong speed by hundreds of ms), not speed: the bounds are generous because this
    # runs on a shared 2-core machine where a thread can wake a few ms late, and the p95 bound
    # is looser still so a burst of scheduling delay does not fail it.
    seqs = sorted(recorded)
    t_arr0, t_log0 = arrived[seqs[0]][0], recorded[seqs[0]][0]
    err_ms = [abs((arrived[q][0] - t_arr0) - (recorded[q][0] - t_log0)) / 1e6 for q in seqs]
    p95 = float(np.percentile(err_ms, 95))
    assert statistics.median(err_ms) < 3.0, f"median timing error {statistics.median(err_ms):.2f} ms"
    assert p95 < 25.0, f"p95 timing error {p95:.2f} ms"


def test_sample_recording_has_both_gaits_and_replays_onto_the_bus_via_the_cli(robot, endpoint, sessions, procs):
    assert SAMPLE.exists(), "recordings/sample.mcap is missing (.venv/bin/python scripts/sample_recording.py makes it)"
    assert SAMPLE.stat().st_size < 2 * 1024 * 1024, SAMPLE.stat().st_size
    s = summary_of(SAMPLE)
    assert s is not None and s.statistics is not None
    recs = bus_records(read_all(SAMPLE))
    validate_all(recs)
    assert EXPECTED_TOPICS <= {ch.topic for _, ch, _ in recs}
    targets = {}
    for _, ch, msg in recs:
        if ch.topic == TARGETS:
            t = m.decode(msg.data, m.FootTargets)
            targets[t.seq] = (msg.log_time, t)
    gaits = {t.gait for _, t in targets.values()}
    assert {"trot", "crawl"} <= gaits, gaits
    span_s = (max(lt for lt, _ in targets.values()) - min(lt for lt, _ in targets.values())) / 1e9

    node_s = sessions(BusOptions(listen=[endpoint]))
    leg = LegNode(node_s, robot, "fl")
    try:
        got = Arrivals()
        node_s.declare_subscriber(TARGETS, got)
        node_s.declare_subscriber(m.LEG_SERVO.of("fl"), got)
        procs.start("replay", "replay", str(SAMPLE), "--to-bus", "--connect", endpoint, "--speed", "4", "--quiet")
        rc = procs.procs["replay"].wait(30)
        time.sleep(0.3)  # the last answers
    finally:
        leg.close()
    out = procs.log("replay")
    assert rc == 0, out[-1000:]
    assert f"replayed {len(targets)} messages" in out, out[-1000:]

    arrived = got.on(TARGETS)
    # the replayer's session starts publishing right after it opens: the first few messages
    # may go out before it knows this session's subscribers
    assert len(arrived) >= 0.95 * len(targets), (len(arrived), len(targets))
    assert {msg.seq for _, msg in arrived} <= set(targets)
    assert {msg.gait for _, msg in arrived} >= {"trot", "crawl"}
    answered = {c.targets_seq for _, c in got.on(m.LEG_SERVO.of("fl"))}
    assert answered <= {msg.seq for _, msg in arrived}
    assert len(answered) >= len(arrived) - leg.superseded - 2, (len(answered), len(arrived), leg.superseded)
    # --speed 4: the arrivals span a quarter of the recorded span (generous band; behaviour, not speed)
    ts = [t for t, _ in arrived]
    ratio = (max(ts) - min(ts)) / 1e9 / (span_s / 4)
    assert 0.8 <= ratio <= 1.3, f"replayed in {ratio:.2f} x a quarter of the recorded {span_s:.1f} s"


# --- the 3D channels' finish step ----------------------------------------------------------------


def test_a_killed_finish_leaves_the_bus_recording_and_a_second_one_completes_it(robot, tmp_path):
    """`quadarm record --finish` SIGKILLed while it writes: the recording is still the valid MCAP of
    the bus channels it was; `record --finish` again (or `recover`) makes the 3D channels."""
    from recordings.recorder import McapLog, finishing_path, is_3d_channel

    path = tmp_path / "bus.mcap"
    log = McapLog(path, robot.spec, command_line=["test"])
    with open(SAMPLE, "rb") as f:
        sample = [(ch.topic, msg.data, msg.log_time) for _, ch, msg in make_reader(f).iter_messages(log_time_order=False)
                  if not is_3d_channel(ch)]
    span = sample[-1][2] - sample[0][2] + 1
    for k in range(4):  # 4 x the sample: a finish long enough to be caught at work
        for key, data, t in sample:
            log.add(key, data, t + k * span)
    log.finish()
    before = path.read_bytes()
    tmp = finishing_path(path)
    p = subprocess.Popen([str(QUADARM), "record", "--finish", str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert wait_until(lambda: tmp.exists() and tmp.stat().st_size > 0 or p.poll() is not None, 60, interval=0.002)
        assert p.poll() is None, f"the finish ended before it could be killed: {p.communicate()}"
        os.kill(p.pid, signal.SIGKILL)
    finally:
        p.wait(10)
    assert path.read_bytes() == before, "a killed finish changed the recording"
    s = summary_of(path)
    assert s is not None and bus_count(s) == s.statistics.message_count == 4 * len(sample)
    assert not any(ch.message_encoding == "protobuf" for ch in s.channels.values())

    r = run_cli("record", "--finish", str(path))
    assert r.returncode == 0, r.stderr
    assert f"from its {4 * len(sample)} bus messages" in r.stdout, r.stdout
    s = summary_of(path)
    assert {ch.topic for ch in s.channels.values() if ch.message_encoding == "protobuf"} == set(FOXGLOVE_TOPICS)
    assert bus_count(s) == 4 * len(sample) and not tmp.exists()
    assert [r_[2].data for r_ in bus_records(read_all(path))] == [d for k in range(4) for _, d, _ in sample]


def test_record_finish_a_missing_file_or_recording_options_exit_2(tmp_path):
    r = run_cli("record", "--finish", str(tmp_path / "nope.mcap"))
    assert r.returncode == 2 and "nope.mcap does not exist" in r.stderr, (r.returncode, r.stderr)
    r = run_cli("record", "--finish", str(tmp_path / "nope.mcap"), "--out", str(tmp_path / "x.mcap"))
    assert r.returncode == 2 and "--finish records nothing: it takes no --out" in r.stderr, (r.returncode, r.stderr)
    junk = tmp_path / "junk.mcap"
    junk.write_text("not a recording\n")
    r = run_cli("record", "--finish", str(junk))
    assert r.returncode == 2 and "is not an MCAP file" in r.stderr, (r.returncode, r.stderr)
    assert junk.read_text() == "not a recording\n" and sorted(p.name for p in tmp_path.iterdir()) == ["junk.mcap"]


# --- quadarm recover -----------------------------------------------------------------------------


def test_recover_a_missing_file_exits_2(tmp_path):
    r = run_cli("recover", str(tmp_path / "nope.mcap"), str(tmp_path / "fixed.mcap"))
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "nope.mcap" in r.stderr and "does not exist" in r.stderr, r.stderr
    assert not (tmp_path / "fixed.mcap").exists()


def test_recover_a_complete_file_copies_everything(walk_recording, tmp_path):
    path, _ = walk_recording
    fixed = tmp_path / "copy.mcap"
    r = run_cli("recover", str(path), str(fixed))
    assert r.returncode == 0, r.stderr
    assert "complete" in r.stdout and "cut off" not in r.stdout, r.stdout

    def content(p):
        with open(p, "rb") as f:
            reader = make_reader(f)
            msgs = [(ch.topic, ch.message_encoding, sc.name, sc.encoding, sc.data, msg.log_time, msg.publish_time,
                     msg.sequence, msg.data) for sc, ch, msg in reader.iter_messages(log_time_order=False)]
            meta = [(md.name, md.metadata) for md in reader.iter_metadata()]
            att = [(a.name, a.media_type, a.data) for a in reader.iter_attachments()]
        return msgs, meta, att

    a, b = content(path), content(fixed)
    assert len(b[0]) == len(a[0]) and b[0] == a[0], "the messages differ"
    assert b[1] == a[1], "the metadata differ"
    assert b[2] == a[2], "the attachments differ"
    assert f"{len(a[0])} messages" in r.stdout, r.stdout
    assert summary_of(fixed).statistics.message_count == len(a[0])


def test_recover_refuses_to_overwrite_its_input_and_non_mcap(tmp_path, capsys):
    from quadarm.cli import main

    src = tmp_path / "s.mcap"
    src.write_bytes((Path(__file__).resolve().parents[1] / "recordings" / "sample.mcap").read_bytes())
    size = src.stat().st_size
    assert main(["recover", str(src), str(src)]) == 2
    assert "another file" in capsys.readouterr().err
    assert src.stat().st_size == size  # untouched
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(bytes(range(256)) * 20)
    assert main(["recover", str(junk), str(tmp_path / "out.mcap")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err


def test_a_long_recording_keeps_no_index_per_flush_in_memory(tmp_path, robot):
    """The writer holds its indexes until the file closes: a recording flushed twice a second for
    hours must not hold a growing index per flush (a chunk's message indexes, about 1 KB each)."""
    import tracemalloc

    from recordings.recorder import McapLog

    log = McapLog(tmp_path / "long.mcap", robot.spec)
    payload = m.encode(m.Event(source="test", kind="halt", message="x" * 40))
    keys = [m.EVENTS.key] + [m.LEG_STATE.of(n) for n in m.LEGS]
    for _ in range(50):  # the channels and the first chunks: what any recording holds
        for k in keys:
            log.add(k, payload)
        log.flush()
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    flushes = 2000  # 1000 s of a recording, at one flush every 0.5 s
    for _ in range(flushes):
        for k in keys:
            log.add(k, payload)
        log.flush()
    grown = sum(d.size_diff for d in tracemalloc.take_snapshot().compare_to(before, "filename"))
    tracemalloc.stop()
    log.finish()
    assert grown / flushes < 600, f"{grown / flushes:.0f} bytes kept per flush"
    with open(tmp_path / "long.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == 5 * (50 + flushes)


def test_a_walk_writes_its_recording_in_the_planners_thread_and_ticks_on_a_frozen_heap(robot, tmp_path):
    # one process: the recorder writes after each tick in the planner's thread (no thread of its
    # own to wake in the middle of a tick), one clock publishes the four bridges' telemetry, and
    # the heap start-up left is frozen before the first tick
    path = tmp_path / "w.mcap"
    threads: list[str] = []
    summary = walk(robot, Command(vx=40), duration_s=1.0, bus=BusOptions(listen=[f"tcp/127.0.0.1:{_free_port()}"]),
                   progress=False, record=str(path), on_start=lambda s: threads.extend(t.name for t in threading.enumerate()))
    assert "recorder-flush" not in threads and threads.count("bridge-telemetry") == 1, threads
    assert not [t for t in threads if t.startswith("bridge-telemetry ")], threads
    assert gc.get_freeze_count() > 0
    counts: dict[str, int] = {}
    for _, ch, _ in read_all(path):
        counts[ch.topic] = counts.get(ch.topic, 0) + 1
    assert counts[TARGETS] >= summary.ticks - 2, (counts, summary.ticks)  # every tick's, but the last's in flight
    assert all(counts.get(m.BRIDGE_TELEMETRY.of(n), 0) >= 5 for n in m.LEGS), counts
