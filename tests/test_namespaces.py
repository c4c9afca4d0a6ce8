"""A class of robots on one network: each robot's keys under its namespace (a/quadarm/...,
b/quadarm/...). Two robots (planner, four legs, four bridges each, in this process) are clients
of one router; a test session watches every robot. What is checked: a command on one robot
moves only that one, each robot's legs answer only their own planner, losing a leg halts only
its robot, a recording of both holds both and replays as two robots, `quadarm robots` lists
both and drops a stopped one, the estop of one robot and of all, teleop on a namespace, and
the locked bus of a class (a's teleop cannot command b). Fresh loopback ports; every session
closed."""

from __future__ import annotations

import json
import os
import threading
import time
from collections import Counter

import pytest
import zenoh
from mcap.reader import make_reader

from bridge.node import BridgeNode
from core import messages as m
from core import secure
from core.bus import BusOptions, Node, NamespacedSession, open_session
from core.spec import DescriptionError
from gait.node import GaitNode
from gait.robot import Robot
from leg.node import LegNode
from quadarm.cli import main
from quadarm.roster import Roster
from recordings.playback import replay_to_bus
from recordings.recorder import Recorder as McapRecorder, finish
from tests.conftest import _free_port
from tests.test_bus import Recorder, sessions, wait_until  # noqa: F401 (sessions: a fixture)

TARGETS = m.GAIT_TARGETS.key
RATE_HZ = 50  # two robots in one process on a shared machine: half the planner's default rate


# --- keys --------------------------------------------------------------------------------------


def test_keys_of_a_namespace_and_of_none():
    assert m.key_in(None, TARGETS) == TARGETS  # no namespace: every key as it always was
    assert m.key_in("rex", TARGETS) == "rex/quadarm/gait/targets"
    assert m.key_in("rex", m.ALIVE.format(node="leg/fl")) == "rex/quadarm/alive/leg/fl"
    assert m.keys_in("rex", "quadarm/**") == ("rex/quadarm/**",)
    assert m.keys_in("rex", "quadarm/**", all_robots=True) == ("quadarm/**", "*/quadarm/**")
    for key, ns in (("rex/quadarm/leg/fr/state", "rex"), ("quadarm/leg/fr/state", None)):
        assert m.split_key(key) == (ns, "quadarm/leg/fr/state")
        assert m.topic_for_key(key) is m.LEG_STATE
    assert m.split_key("probe/x") == (None, "probe/x") and m.topic_for_key("a/b/quadarm/estop") is None
    for bad in ("a/b", "a*", "$x", "#", "a?", "", " a", "a b", "..", m.ROOT):
        with pytest.raises(ValueError):
            m.check_namespace(bad)
        with pytest.raises(ValueError):
            BusOptions(namespace=bad)
    # the topic list is the same whatever the robots are called
    assert [t.key for t in m.TOPICS][0] == "quadarm/cmd/velocity" and all(t.key.startswith("quadarm/") for t in m.TOPICS)


def test_the_cli_checks_the_namespace_and_the_description_may_give_it(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["estop", "--namespace", "a/b"])
    assert e.value.code == 2 and "one zenoh key chunk" in capsys.readouterr().err
    assert main(["record", "--namespace", "a", "--all-robots", "--duration", "0.1"]) == 2
    assert "not both" in capsys.readouterr().err
    from core.spec import DEFAULT_ROBOT

    text = DEFAULT_ROBOT.read_text().replace('name = "quadarm-seed"\n', 'name = "quadarm-seed"\nnamespace = "rex"\n', 1)
    (tmp_path / "rex.toml").write_text(text)
    assert Robot.load(tmp_path / "rex.toml").namespace == "rex" and Robot.load().namespace is None
    (tmp_path / "bad.toml").write_text(text.replace('namespace = "rex"', 'namespace = "rex/1"'))
    with pytest.raises(DescriptionError, match="bad.toml: namespace 'rex/1'"):
        Robot.load(tmp_path / "bad.toml")


# --- two robots on one router --------------------------------------------------------------------


class Robot9:
    """One robot's planner, four legs and four bridges on its own session, a client of the
    router, in namespace ``ns``."""

    def __init__(self, robot, endpoint: str, ns: str):
        self.ns = ns
        self.session = open_session(BusOptions(mode="client", connect=[endpoint], namespace=ns))
        assert isinstance(self.session, NamespacedSession) and self.session.namespace == ns
        self.legs = {n: LegNode(self.session, robot, n) for n in m.LEGS}
        self.bridges = {n: BridgeNode(self.session, robot, n) for n in m.LEGS}
        self.planner = GaitNode(self.session, robot, RATE_HZ)
        self.nodes = [*self.legs.values(), *self.bridges.values(), self.planner]
        self.planner.start()
        self.closed = False

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.planner.stop()
        for n in reversed(self.nodes):
            n.close()
        self.session.close()


@pytest.fixture
def classroom(robot):
    """A router, robots a and b, and a session watching every robot (rec)."""
    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = open_session(BusOptions("router", [ep]))
    robots: dict[str, Robot9] = {}
    watcher = None
    try:
        watcher = open_session(BusOptions(mode="client", connect=[ep]))
        rec = Recorder()
        for k in m.keys_in(None, "quadarm/**", all_robots=True):
            watcher.declare_subscriber(k, rec)
        for ns in ("a", "b"):
            robots[ns] = Robot9(robot, ep, ns)
        assert wait_until(lambda: all(rec.msgs(m.key_in(ns, TARGETS)) for ns in robots), 10), "no targets from a robot"
        yield {"endpoint": ep, "robots": robots, "rec": rec, "watcher": watcher}
    finally:
        for r in robots.values():
            r.close()
        if watcher is not None:
            watcher.close()
        router.close()


def command(session, ns: str, vx: float) -> None:
    session.put(m.key_in(ns, m.CMD_VELOCITY.key), m.encode(m.VelocityCommand(vx=vx, gait="trot")))


class Driving:
    """Robot ns driven at vx: the command said again at 10 Hz, as a teleop does (so that a
    planner that lets a command go after a while keeps it), until the with block ends."""

    def __init__(self, session, ns: str, vx: float):
        self.args, self._stop = (session, ns, vx), threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            command(*self.args)
            self._stop.wait(0.1)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(2)


def walking(rec: Recorder, ns: str, since: float) -> bool:
    return any(t.mode == "walk" and t.velocity[0] > 0 for t in rec.msgs(m.key_in(ns, TARGETS), since))


def test_two_robots_each_answer_only_their_own(classroom):
    rec, watcher, robots = classroom["rec"], classroom["watcher"], classroom["robots"]
    t0 = time.monotonic()
    with Driving(watcher, "a", 40.0):
        assert wait_until(lambda: walking(rec, "a", t0), 10), "robot a never walked"
        time.sleep(0.3)
        t1 = time.monotonic()
        time.sleep(0.5)
        # a walks, b keeps standing: a command on a is a's only
        b_targets = rec.msgs(m.key_in("b", TARGETS), t0)
        assert b_targets and all(t.velocity == (0.0, 0.0, 0.0) for t in b_targets)
        assert robots["b"].planner.cmd.vx == 0.0 and robots["a"].planner.cmd.vx == 40.0
        assert all(t.velocity[0] > 0 for t in rec.msgs(m.key_in("a", TARGETS), t1))
        assert not rec.msgs(TARGETS)  # nothing without a namespace
        # each robot's legs answer their own planner's targets (the stamp names the message), no one else's
        stamps = {ns: {t.stamp_ns for t in rec.msgs(m.key_in(ns, TARGETS))} for ns in robots}
        for ns, other in (("a", "b"), ("b", "a")):
            for n in m.LEGS:
                servo = rec.msgs(m.key_in(ns, m.LEG_SERVO.of(n)), t1)
                assert len(servo) >= 5, (ns, n)
                assert all(s.targets_stamp_ns not in stamps[other] for s in servo)
                # (the watching session may miss some of the targets on a loaded machine: most are its robot's)
                assert sum(s.targets_stamp_ns in stamps[ns] for s in servo) >= len(servo) // 2
                assert all(s.leg == n for s in servo)
                assert {s.status for s in rec.msgs(m.key_in(ns, m.LEG_STATE.of(n)), t1)} == {"ok"}
        # a's leg fl dies: a halts, b does not notice
        robots["a"].legs["fl"].close()  # (while a is still being driven)
        t2 = time.monotonic()
        assert wait_until(lambda: any(t.mode == "halt" for t in rec.msgs(m.key_in("a", TARGETS), t2)), 5), "a did not halt"
        assert any(e.kind == "leg_lost" for e in rec.msgs(m.key_in("a", m.EVENTS.key), t2))
        time.sleep(0.3)
        t3 = time.monotonic()
        time.sleep(0.3)
        assert all(t.mode == "halt" for t in rec.msgs(m.key_in("a", TARGETS), t3))
        b_late = rec.msgs(m.key_in("b", TARGETS), t2)
        assert b_late and all(t.mode != "halt" for t in b_late)
        assert not [e for e in rec.msgs(m.key_in("b", m.EVENTS.key), t0) if e.kind == "leg_lost"]
        assert all(rec.msgs(m.key_in("b", m.LEG_SERVO.of(n)), t3) for n in m.LEGS)  # b's legs go on answering


def test_a_recording_of_both_robots_replays_as_two(classroom, tmp_path, robot):
    from recordings import foxglove_scene as fs
    from recordings.rerun_view import replay_to_rerun
    from tests.test_foxglove import protobuf_class
    from tests.test_rerun import read_rrd, rows

    watcher, rec = classroom["watcher"], classroom["rec"]
    mcap = tmp_path / "class.mcap"
    recorder = McapRecorder(watcher, mcap, m.keys_in(None, "quadarm/**", all_robots=True), robot.spec)
    try:
        t0 = time.monotonic()
        with Driving(watcher, "b", 30.0):
            assert wait_until(lambda: walking(rec, "b", t0), 10)
            time.sleep(0.5)
    finally:
        recorder.close()
    finish(mcap)  # the 3D channels, made from the bus channels (as quadarm record does when it closes)
    with open(mcap, "rb") as f:
        recs = list(make_reader(f).iter_messages())
    channels = Counter(c.topic for _, c, _ in recs)
    for ns in ("a", "b"):  # both robots' channels, each under its full key
        for key in (TARGETS, *(m.LEG_SERVO.of(n) for n in m.LEGS), *(m.BRIDGE_TELEMETRY.of(n) for n in m.LEGS)):
            assert channels[m.key_in(ns, key)] > 0, (ns, key)
    assert all(k.split("/")[0] in ("a", "b") for k in channels)  # nothing without a namespace
    # each robot's 3D channels for Foxglove are its own, on its own frames (two robots' transforms do not mix)
    for ns in ("a", "b"):
        tfs = [r for r in recs if r[1].topic == f"{ns}/{fs.TRANSFORMS}"]
        assert tfs and channels[f"{ns}/{fs.ROBOT}"] and not channels[fs.TRANSFORMS]
        frames = {f for schema, _, msg in tfs for tf in protobuf_class(schema.name, schema.data).FromString(msg.data).transforms
                  for f in (tf.parent_frame_id, tf.child_frame_id)}
        assert f"{ns}/base_link" in frames and f"{ns}/fl_link3" in frames and all(f.startswith(f"{ns}/") for f in frames)

    stats = replay_to_rerun(mcap, rrd=str(tmp_path / "class.rrd"), progress=False)
    assert stats["robots"] == ["a", "b"] and not stats["malformed"] and not stats["unknown"]
    chunks = read_rrd(tmp_path / "class.rrd")
    for ns in ("a", "b"):  # two robots, each under its own name
        assert rows(chunks, f"/{ns}/world/robot") == channels[m.key_in(ns, TARGETS)]
        assert rows(chunks, f"/{ns}/plots/fl/joint_rad/t1") == channels[m.key_in(ns, m.LEG_SERVO.of("fl"))]
        assert rows(chunks, f"static:/{ns}/world/robot/body") == 1
    assert not any(e.startswith("/world") for e in chunks)

    # onto the bus: the recording holds two robots, so say which; it goes out as the session's robot
    heard: list[str] = []
    sub = watcher.declare_subscriber("c/quadarm/**", lambda s: heard.append(str(s.key_expr)))
    replayer = open_session(BusOptions(mode="client", connect=[classroom["endpoint"]], namespace="c"))
    try:
        with pytest.raises(ValueError, match="holds robots a, b"):
            replay_to_bus(mcap, replayer, progress=False)
        out = replay_to_bus(mcap, replayer, speed=50.0, progress=False, source="a")
    finally:
        replayer.close()
    assert set(out["per_topic"]) == {"c/quadarm/gait/targets"} and out["messages"] == channels[m.key_in("a", TARGETS)]
    assert wait_until(lambda: "c/quadarm/gait/targets" in heard, 2)
    sub.undeclare()


def test_robots_lists_both_and_drops_a_stopped_one(classroom, capsys):
    watcher, robots, rec = classroom["watcher"], classroom["robots"], classroom["rec"]
    roster = Roster(watcher)
    try:
        t0 = time.monotonic()
        with Driving(watcher, "a", 40.0):
            assert wait_until(lambda: walking(rec, "a", t0), 10)

            def both():
                rs = roster.robots()
                return rs if len(rs) == 2 and rs[0].mode == "walk" and rs[1].gait else None

            listed = wait_until(both, 5)
            assert listed and [r.name for r in listed] == ["a", "b"], roster.robots()
            nodes = ["bridge/fl", "bridge/fr", "bridge/rl", "bridge/rr", "leg/fl", "leg/fr", "leg/rl", "leg/rr", "planner"]
            a, b = listed
            assert a.nodes == nodes and b.nodes == nodes
            assert (a.gait, a.mode) == ("trot", "walk") and b.mode != "walk"
            assert a.command_age_s is not None and a.command_age_s < 5 and b.command_age_s is None
            # the command line: the same, one JSON object per robot
            assert main(["robots", "--json", "--wait", "0.5", "--mode", "client", "--connect", classroom["endpoint"]]) == 0
            rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
            assert [(r["name"], r["nodes"]) for r in rows] == [("a", nodes), ("b", nodes)]
            # b stops: it goes from the list as its nodes' tokens go
            robots["b"].close()
            assert wait_until(lambda: [r.name for r in roster.robots()] == ["a"], 1.0), roster.robots()
    finally:
        roster.close()


def test_estop_of_one_robot_then_of_every_robot(classroom, capsys):
    rec, ep = classroom["rec"], classroom["endpoint"]
    bus = ["--mode", "client", "--connect", ep]

    def held(ns: str, since: float) -> bool:
        return all(any(s.status == "estop" for s in rec.msgs(m.key_in(ns, m.LEG_STATE.of(n)), since)) for n in m.LEGS)

    t0 = time.monotonic()
    assert main(["estop", "--namespace", "a", *bus]) == 0 and "estop engaged (robot a)" in capsys.readouterr().out
    assert wait_until(lambda: held("a", t0), 3), "a's legs did not hold"
    assert any(t.mode == "halt" for t in rec.msgs(m.key_in("a", TARGETS), t0))
    assert not held("b", t0) and all(t.mode != "halt" for t in rec.msgs(m.key_in("b", TARGETS), t0))
    t1 = time.monotonic()
    assert main(["estop", "--all-robots", *bus]) == 0
    heard = "heard by the planner and legs fl, fr, rl, rr"
    assert capsys.readouterr().out.strip() == f"estop engaged (every robot): robot a: {heard}; robot b: {heard}"
    assert wait_until(lambda: held("b", t1), 3), "b's legs did not hold"
    assert main(["estop", "--release", "--all-robots", *bus]) == 0
    assert capsys.readouterr().out.strip() == f"estop released (every robot): robot a: {heard}; robot b: {heard}"
    # a robot that is not in the class: nobody heard it
    assert main(["estop", "--namespace", "c", *bus]) == 2
    assert "nobody heard it: no planner or leg node of robot c" in capsys.readouterr().err
    t2 = time.monotonic()

    def released() -> bool:
        last = [rec.msgs(m.key_in(ns, m.LEG_STATE.of(n)), t2)[-1:] for ns in ("a", "b") for n in m.LEGS]
        return all(s and s[0].status == "ok" for s in last)

    assert wait_until(released, 3), "the legs still hold after the release"


def test_teleop_drives_its_own_robot_only(free_port):
    from quadarm import teleop

    ep = f"tcp/127.0.0.1:{free_port}"
    hub = open_session(BusOptions(listen=[ep]))
    got: dict[str, list] = {"a": [], "b": [], "": []}
    subs = [hub.declare_subscriber(m.key_in(ns or None, m.CMD_VELOCITY.key),
                                   lambda s, ns=ns: got[ns].append(m.decode(s.payload.to_bytes(), m.VelocityCommand)))
            for ns in got]
    session = open_session(BusOptions(mode="client", connect=[ep], namespace="a"))
    r, w = os.pipe()
    try:
        time.sleep(0.3)
        os.write(w, b"ww")
        threading.Timer(0.5, os.close, (w,)).start()  # then the end of input: teleop stops and quits
        with os.fdopen(r, "rb", buffering=0) as stream:
            last = teleop.run(session, stream=stream)
        assert last.quit
        assert wait_until(lambda: any(c.vx == 20.0 for c in got["a"]), 2), got["a"]
        assert wait_until(lambda: got["a"][-1].vx == 0.0, 2)  # it says stop as it goes
        assert not got["b"] and not got[""]
    finally:
        session.close()
        for s in subs:
            s.undeclare()
        hub.close()


def test_the_foxglove_view_shows_its_robot_with_the_one_layout(free_port, robot, make_targets):
    from recordings.foxglove_view import FoxgloveView

    ep = f"tcp/127.0.0.1:{free_port}"
    hub = open_session(BusOptions(listen=[ep]))
    session = open_session(BusOptions(mode="client", connect=[ep], namespace="a"))
    view = FoxgloveView(session, robot, port=0)
    served: list[bytes] = []

    class Channel:  # stands in for the Foxglove channel of quadarm/gait/targets: what the view serves on it
        def log(self, payload, log_time=None):
            served.append(payload)

    view.channels[TARGETS] = Channel()
    feet = {n: robot.stance_foot_mm for n in m.LEGS}
    try:
        def put_both() -> bool:
            hub.put(m.key_in("b", TARGETS), m.encode(make_targets(feet, seq=1)))
            hub.put(m.key_in("a", TARGETS), m.encode(make_targets(feet, seq=2)))
            return bool(served)

        # robot a's targets, served on the key the layout names (quadarm/gait/targets); b's not at all
        assert wait_until(put_both, 5) and not view.unknown
        assert {m.decode(p, m.FootTargets).seq for p in served} == {2}
    finally:
        view.close()
        session.close()
        hub.close()


# --- the locked bus of a class -----------------------------------------------------------------


def test_locked_bus_of_two_robots_keeps_each_teleop_to_its_robot(tmp_path, robot, sessions):  # noqa: F811
    port = _free_port()
    d = tmp_path / "class"
    prof = secure.init(d, f"tls/127.0.0.1:{port}", robots=("a", "b"))
    assert prof.robots == ("a", "b") and "a/teleop" in prof.identities and "b/leg-fl" in prof.identities
    g = secure.grants(robots=prof.robots)
    assert {i for i, keys in g.publish.items() if "b/quadarm/cmd/velocity" in keys} == {"b/planner", "b/teleop", "b/ros2"}
    assert all("*/quadarm/estop/engage" in g.publish[i] for i in prof.identities)  # anyone may stop any robot
    assert g.subscribe["viewer"] == ["quadarm/**", "*/quadarm/**"]
    with pytest.raises(secure.SecureError, match="robot a's"):
        open_session(BusOptions(mode="client", secure=str(d), identity="a/teleop", namespace="b"))
    cfg, _, acl = secure.router_config(BusOptions(mode="client", secure=str(d)))
    assert acl
    router = zenoh.open(cfg)
    planner = None

    def ident(name: str):
        return sessions(BusOptions(mode="client", secure=str(d), identity=name), retry_s=10)

    try:
        b_planner = ident("b/planner")
        assert b_planner.namespace == "b"  # an identity of robot b is in b's namespace untold
        planner = GaitNode(b_planner, robot, RATE_HZ, require_legs=False)
        planner.start()
        viewer = ident("viewer")
        rec = Recorder()
        viewer.declare_subscriber("*/quadarm/**", rec)
        a_teleop, b_teleop = ident("a/teleop"), ident("b/teleop")
        assert wait_until(lambda: rec.msgs("b/quadarm/gait/targets"), 10), "the viewer sees nothing of b"
        t0 = time.monotonic()
        for _ in range(10):  # a's teleop tries to drive b, on b's key
            command(a_teleop, "b", 80.0)
            time.sleep(0.05)
        time.sleep(0.5)
        assert planner.cmd.vx == 0.0 and all(t.velocity[0] == 0.0 for t in rec.msgs("b/quadarm/gait/targets", t0))
        assert not rec.msgs("b/quadarm/cmd/velocity", t0)
        # the control: b's own teleop drives b
        t1 = time.monotonic()
        with Driving(b_teleop, "b", 30.0):
            assert wait_until(lambda: walking(rec, "b", t1), 10), "b's teleop could not drive b"
            assert planner.cmd.vx == 30.0
        # anyone may stop any robot: a's teleop engages b's estop
        stop = Node(a_teleop, "estop", namespace=None)
        t2 = time.monotonic()
        assert wait_until(lambda: stop.publish(m.key_in("b", m.ESTOP_ENGAGE.key), m.Estop(source="a/teleop")) and
                          any(t.mode == "halt" for t in rec.msgs("b/quadarm/gait/targets", t2)), 5)
        stop.close()
    finally:
        if planner is not None:
            planner.stop()
            planner.close()
        router.close()
