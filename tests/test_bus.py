"""The robot on the bus: nodes in one process on one session (quadarm.launch.walk, or built
by hand), and spread over processes (`quadarm router`, `quadarm node ...`) with a test session
watching quadarm/**. Every test has its own loopback port; every session is closed and every
subprocess terminated and waited for, whatever happens (measured: a process left with an open
session and Python callback subscribers hangs at exit)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zenoh

from bridge.node import BridgeNode
from gait.node import GaitNode
from gait.planner import Command
from leg.node import LegNode
from core import messages as m
from core.bus import BusOptions, Node, Repeater, open_session
from quadarm.launch import walk

QUADARM = Path(sys.executable).parent / "quadarm"
TARGETS = m.GAIT_TARGETS.key


# --- helpers ------------------------------------------------------------------------------------


def wait_until(cond, timeout: float, interval: float = 0.02):
    """Poll cond() until it is truthy or timeout seconds pass; return its last value."""
    end = time.monotonic() + timeout
    while True:
        v = cond()
        if v or time.monotonic() >= end:
            return v
        time.sleep(interval)


@dataclass
class Rec:
    t: float  # time.monotonic() at arrival
    key: str
    data: bytes
    msg: m.Message | None  # None: no topic for the key, or not a valid message of its type
    error: str | None


class Recorder:
    """A subscriber callback that keeps every sample, decoded against its topic's type."""

    def __init__(self):
        self._lock = threading.Lock()
        self.all: list[Rec] = []
        self._by_key: dict[str, list[Rec]] = defaultdict(list)

    def __call__(self, sample) -> None:
        t = time.monotonic()
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        topic = m.topic_for_key(key)
        msg, err = None, None
        if topic is None:
            err = f"no topic for key {key}"
        else:
            try:
                msg = m.decode(data, topic.type)
            except m.DecodeError as e:
                err = str(e)
        r = Rec(t, key, data, msg, err)
        with self._lock:
            self.all.append(r)
            self._by_key[key].append(r)

    def get(self, key: str, since: float | None = None) -> list[Rec]:
        """Valid messages on key (arrival order), those arriving at or after since."""
        with self._lock:
            recs = list(self._by_key.get(key, ()))
        return [r for r in recs if r.msg is not None and (since is None or r.t >= since)]

    def msgs(self, key: str, since: float | None = None) -> list:
        return [r.msg for r in self.get(key, since)]

    def events(self, kind: str | None = None, since: float | None = None) -> list[m.Event]:
        return [e for e in self.msgs(m.EVENTS.key, since) if kind is None or e.kind == kind]

    def snapshot(self) -> list[Rec]:
        with self._lock:
            return list(self.all)


@pytest.fixture
def sessions():
    """open(opts) -> a zenoh session, closed at teardown."""
    opened: list[zenoh.Session] = []

    def open_(opts: BusOptions, retry_s: float = 0.0) -> zenoh.Session:
        end = time.monotonic() + retry_s
        while True:
            try:
                s = open_session(opts)
                break
            except zenoh.ZError:
                if time.monotonic() >= end:
                    raise
                time.sleep(0.2)
        opened.append(s)
        return s

    yield open_
    for s in reversed(opened):
        try:
            s.close()
        except Exception:
            pass


@pytest.fixture
def commander(sessions):
    """command(session, key, message): repeat message on key from that session until teardown
    (a command from the bus lapses after command_lease_s unless repeated)."""
    reps: dict[int, Repeater] = {}
    nodes: list[Node] = []

    def command(session, key: str, msg) -> Repeater:
        if id(session) not in reps:
            nodes.append(Node(session, f"test-commander-{len(nodes)}"))
            reps[id(session)] = Repeater(nodes[-1])
        reps[id(session)].set(key, msg)
        return reps[id(session)]

    yield command
    for r in reps.values():
        r.close()
    for n in nodes:
        n.close()


def observe(sessions, endpoint: str, retry_s: float = 0.0):
    """A client session on endpoint recording everything under quadarm/**."""
    s = sessions(BusOptions(mode="client", connect=[endpoint]), retry_s)
    rec = Recorder()
    s.declare_subscriber("quadarm/**", rec)
    return s, rec


def put(session, key: str, msg) -> None:
    session.put(key, msg if isinstance(msg, (bytes, bytearray)) else m.encode(msg))


class Procs:
    """Subprocesses of the console script, each logging to its own file."""

    def __init__(self, tmp_path: Path):
        self.tmp = tmp_path
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}

    def start(self, name: str, *args: str) -> subprocess.Popen:
        assert QUADARM.exists(), f"console script {QUADARM} is not installed"
        log = self.tmp / f"{name}.log"
        env = dict(os.environ, PYTHONUNBUFFERED="1", CI="true")
        with open(log, "wb") as f:
            p = subprocess.Popen([str(QUADARM), *args], stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 env=env, cwd=self.tmp)
        self.procs[name], self.logs[name] = p, log
        return p

    def log(self, name: str) -> str:
        return self.logs[name].read_text(errors="replace")

    def wait_log(self, name: str, text: str, timeout: float) -> bool:
        return bool(wait_until(lambda: text in self.log(name) or self.procs[name].poll() is not None, timeout)) and text in self.log(name)

    def alive(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is None]

    def terminate(self, names=None, timeout: float = 5.0) -> dict[str, int | None]:
        """SIGTERM to every one of names (default: all running) at once; exit codes, None for
        any that did not exit within timeout (those are then killed)."""
        names = [n for n in (names or list(self.procs)) if self.procs[n].poll() is None]
        for n in names:
            try:
                self.procs[n].send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass
        end = time.monotonic() + timeout
        out: dict[str, int | None] = {}
        for n in names:
            try:
                out[n] = self.procs[n].wait(max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                out[n] = None
        for n, rc in out.items():
            if rc is None:
                self.procs[n].kill()
                self.procs[n].wait(10)
        return out

    def cleanup(self) -> None:
        for n in self.alive():
            self.procs[n].send_signal(signal.SIGTERM)
        end = time.monotonic() + 3.0
        for p in self.procs.values():
            try:
                p.wait(max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.wait(10)


@pytest.fixture
def procs(tmp_path):
    ps = Procs(tmp_path)
    try:
        yield ps
    finally:
        ps.cleanup()


class InProcRobot:
    """Planner, four leg nodes and four bridges on one session in this process (as
    quadarm.launch.walk builds them), listening on endpoint. ``world``: a `sim.world.World`
    whose servos the bridges drive, stepped by a `sim.node.WorldNode` (``world_node``).
    ``backends``: the bridges' backends from `quadarm.launch.leg_backends` instead (with a
    ``clock``: simulated boards driving its world, which the world node then follows)."""

    def __init__(self, robot, endpoint: str, command: Command | None = None, world=None, backends=None):
        self.session = open_session(BusOptions(listen=[endpoint]))
        self.nodes = []
        self.planner = None
        clock = getattr(backends, "clock", None)
        world = clock.world if clock is not None else world
        self.world, self.world_node = world, None
        try:
            self.legs = {n: LegNode(self.session, robot, n) for n in m.LEGS}
            self.bridges = {n: BridgeNode(self.session, robot, n, backends[n] if backends else world.servos[n] if world else None)
                            for n in m.LEGS}
            self.nodes += [*self.legs.values(), *self.bridges.values()]
            if world is not None:
                from sim.node import WorldNode

                self.world_node = WorldNode(self.session, robot, world, clock=clock)
                self.nodes.append(self.world_node)
            self.planner = GaitNode(self.session, robot, command=command)
            self.nodes.append(self.planner)
            self.planner.start()
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        if self.planner is not None:
            self.planner.stop()
        for n in [*getattr(self, "legs", {}).values(), *getattr(self, "bridges", {}).values()]:
            n.stop()  # as walk does: shutting down, the planner and the legs going away is no news
        for n in reversed(self.nodes):
            try:
                n.close()
            except Exception:
                pass
        self.session.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def servo_key(n: str) -> str:
    return m.LEG_SERVO.of(n)


def state_key(n: str) -> str:
    return m.LEG_STATE.of(n)


def assert_servo_answers_targets(rec: Recorder, legs=m.LEGS, since: float | None = None) -> None:
    """Each leg's servo commands answer targets messages that were published, in order."""
    tseqs = [t.seq for t in rec.msgs(TARGETS, since)]
    assert tseqs, "no targets recorded"
    # The planner numbers its targets without gaps, so every seq up to the last one recorded
    # was published. The recording session itself may miss a message on a loaded machine
    # (zenoh drops rather than blocks a publisher by default): allow it a few.
    for n in legs:
        servo = rec.msgs(servo_key(n), since)
        assert servo, f"no servo commands from {n}"
        ts = [s.targets_seq for s in servo]
        assert all(b > a for a, b in zip(ts, ts[1:])), f"{n}: targets_seq not increasing"
        seqs = [s.seq for s in servo]
        assert all(b > a for a, b in zip(seqs, seqs[1:])), f"{n}: servo seq not increasing"
        missed = (seqs[-1] - seqs[0] + 1) - len(seqs)
        assert missed <= max(2, len(seqs) // 100), f"{n}: {missed} servo commands missing from the recording"
        stray = [s for s in ts if s > tseqs[-1] + 1]
        assert not stray, f"{n}: servo commands answer targets never published: {stray[:5]}"
        assert all(s.leg == n for s in servo)


# --- one process, one session -------------------------------------------------------------------


def test_walk_in_one_process(robot, endpoint):
    rec = Recorder()
    probe = threading.Event()
    opened: list[zenoh.Session] = []

    def on_start(walk_session):
        s = open_session(BusOptions(mode="client", connect=[endpoint]))
        opened.append(s)
        s.declare_subscriber("quadarm/**", rec)
        s.declare_subscriber("probe/**", lambda sample: probe.set())
        # until the walk's session knows our subscriptions (declared in order: probe last)
        end = time.monotonic() + 10
        while not probe.is_set() and time.monotonic() < end:
            walk_session.put("probe/x", b"")
            probe.wait(0.05)
        assert probe.is_set(), "the test session never heard the walk's session"

    try:
        summary = walk(robot, Command(vx=40), duration_s=2, bus=BusOptions(listen=[endpoint]), progress=False, on_start=on_start)
    finally:
        for s in opened:
            s.close()

    # the summary: 2 s at 100 Hz, four commands per tick, every leg state ok
    # ticks plus deadlines missed account for the 2 s (a loaded machine misses some)
    assert 170 <= summary.ticks + summary.missed <= 202, summary
    assert summary.ticks >= 100, summary
    assert 4 * summary.ticks - max(8, summary.ticks // 12) <= summary.commands <= 4 * summary.ticks, summary
    assert set(summary.states) == {"ok"}, summary.states
    assert 4 * summary.ticks - max(8, summary.ticks // 12) <= summary.states["ok"] <= 4 * summary.ticks
    assert summary.states.get("collision", 0) == 0
    for bad in ("collision", "unreachable", "invalid", "malformed", "error", "estop", "leg_lost", "halt"):
        assert bad not in summary.events, summary.events
    assert summary.latency_ms["n"] == summary.commands
    assert summary.distance_mm > 10, "it should have walked forward"
    assert any("collisions refused: 0" in line for line in summary.lines())

    # what the test session saw: every message valid for its topic
    recs = rec.snapshot()
    assert len(recs) > 500
    bad = [(r.key, r.error) for r in recs if r.msg is None]
    assert not bad, bad[:5]
    for r in recs:
        assert isinstance(r.msg, m.topic_for_key(r.key).type)

    targets = rec.msgs(TARGETS)
    seqs = [t.seq for t in targets]
    assert len(seqs) >= 100
    assert all(b == a + 1 for a, b in zip(seqs, seqs[1:])), "targets seq must increase by exactly 1"
    assert any(t.mode == "walk" for t in targets)
    assert all(t.mode != "halt" for t in targets)
    assert_servo_answers_targets(rec)
    for n in m.LEGS:
        ts = [s.targets_seq for s in rec.msgs(servo_key(n))]
        # every leg answered the ticks we saw (the overlap of what was recorded), except the
        # few a busy leg node skips on purpose to stay on the newest targets (LegNode.superseded)
        lo, hi = max(ts[0], seqs[0]), min(ts[-1], seqs[-1])
        answered = [s for s in ts if lo <= s <= hi]
        seen = [s for s in seqs if lo <= s <= hi]
        assert set(answered) <= set(seen), n
        assert len(seen) - len(answered) <= max(2, len(seen) // 50), f"{n} answered {len(answered)} of {len(seen)} ticks"
        states = rec.msgs(state_key(n))
        assert states and all(s.status == "ok" for s in states)
        tel = rec.msgs(m.BRIDGE_TELEMETRY.of(n))
        assert tel, f"no telemetry from bridge {n}"
        assert all(t.leg == n and t.backend == "virtual" for t in tel)


def test_walk_checks_every_tick_an_injected_collision_and_unreachable_foot_are_refused_on_their_tick(robot, endpoint, monkeypatch):
    """Mid-walk the planner's targets carry, for one tick each, a foot of fl inside rl's links,
    an fl foot beyond its joint limits and one out of reach. The legs (one LegNodes, deciding in
    the planner's own thread) must refuse each on that very tick: the refusing legs' states for
    that targets seq say why, and no servo command answers it, while the legs not involved
    answer it; the tick after, everyone is back. Every tick is decided by every leg."""
    import gait.node

    k = robot.legs["rl"]
    stand = robot.mounts["rl"].to_body(k.points(k.inverse(robot.stance_foot_mm).angles))
    into_rl = tuple(robot.mounts["fl"].to_leg(stand[0] + 0.3 * (stand[1] - stand[0])).tolist())  # on rl's upper link
    bad = {60: ("collision", into_rl), 90: ("unreachable", (0.0, 110.0, 0.0)), 120: ("unreachable", (300.0, 0.0, -70.0))}
    made = [0]
    plain = gait.node.targets_message

    def injecting(tk, *args):
        msg = plain(tk, *args)
        i, made[0] = made[0], made[0] + 1  # the i-th targets message of the walk is seq i
        if i in bad:
            msg.feet = m.PerLeg3(bad[i][1], msg.feet.fr, msg.feet.rl, msg.feet.rr)
        return msg

    monkeypatch.setattr(gait.node, "targets_message", injecting)
    seen: dict[str, list] = defaultdict(list)

    def on_start(session):  # in the walk's own session, delivered in the publisher's thread: nothing is lost
        def keep(sample):
            topic = m.topic_for_key(str(sample.key_expr))
            seen[str(sample.key_expr)].append(m.decode(sample.payload.to_bytes(), topic.type))

        session.declare_subscriber("quadarm/leg/**", zenoh.handlers.Callback(keep, indirect=False))

    summary = walk(robot, Command(vx=40), duration_s=1.6, bus=BusOptions(listen=[endpoint]), progress=False, on_start=on_start)
    assert summary.ticks > max(bad) + 2, summary
    assert sum(summary.states.values()) == 4 * summary.ticks, "every leg decides every tick"
    assert summary.states.get("collision", 0) >= 1 and summary.states.get("unreachable", 0) >= 2, summary.states

    def answered(leg, seq):
        return [c for c in seen[m.LEG_SERVO.of(leg)] if c.targets_seq == seq]

    def state(leg, seq):
        st = [s for s in seen[m.LEG_STATE.of(leg)] if s.targets_seq == seq]
        assert st, f"{leg} published no state for targets {seq}: its status changed there"
        return st[0]

    for seq, (status, _) in bad.items():
        refusing = ("fl", "rl") if status == "collision" else ("fl",)
        for leg in refusing:
            st = state(leg, seq)
            assert st.status == status, (seq, leg, st.status, st.reason)
            assert not answered(leg, seq), f"{leg} commanded its servos for the refused targets {seq}"
            assert state(leg, seq + 1).status == "ok", f"{leg} did not take the next targets"
            assert answered(leg, seq + 1)
        if status == "collision":
            assert "fl" in st.reason and "rl" in st.reason, st.reason
        else:
            assert ("is out of reach" in st.reason) == (seq == 120), st.reason
            assert ("reachable only outside the joint limits" in st.reason) == (seq == 90), st.reason
        for leg in set(m.LEGS) - set(refusing):
            assert answered(leg, seq), f"{leg} should have answered targets {seq}"
    # every tick was answered by every leg but for the refusals
    for leg in m.LEGS:
        got = {c.targets_seq for c in seen[m.LEG_SERVO.of(leg)]}
        refused = {seq for seq, (status, _) in bad.items() if leg == "fl" or (leg == "rl" and status == "collision")}
        assert got == set(range(summary.ticks)) - refused, (leg, sorted(set(range(summary.ticks)) - refused - got)[:5])


def test_walk_interrupted_before_its_planner_exists_says_so(robot, endpoint, monkeypatch):
    import gait.node

    def interrupted(*a, **kw):
        raise KeyboardInterrupt  # Ctrl-C while the nodes are being made

    monkeypatch.setattr(gait.node, "GaitNode", interrupted)
    with pytest.raises(KeyboardInterrupt):  # the CLI's "interrupted before the robot started", exit 130
        walk(robot, Command(vx=40), duration_s=2, bus=BusOptions(listen=[endpoint]), progress=False)


def test_estop_holds_every_leg_and_halts_the_planner(robot, endpoint, sessions, commander):
    with InProcRobot(robot, endpoint, Command(vx=40)) as bot:
        s, rec = observe(sessions, endpoint)
        assert wait_until(lambda: all(rec.get(servo_key(n)) for n in m.LEGS), 10), "no servo commands"
        assert wait_until(lambda: any(t.mode == "walk" for t in rec.msgs(TARGETS)), 10), "the planner never walked"

        t0 = time.monotonic()
        put(s, m.ESTOP_ENGAGE.key, m.Estop(source="test", reason="pytest"))
        first_estop = {}

        def all_estop():
            for n in m.LEGS:
                st = [r for r in rec.get(state_key(n), t0) if r.msg.status == "estop"]
                if st:
                    first_estop.setdefault(n, st[0].t)
            return len(first_estop) == 4

        assert wait_until(all_estop, 5), f"estop states only from {sorted(first_estop)}"
        assert all(bot.legs[n].estop for n in m.LEGS)
        assert wait_until(lambda: any(t.mode == "halt" for t in rec.msgs(TARGETS, t0)), 5), "the planner did not halt"
        assert wait_until(lambda: {e.source for e in rec.events("estop", t0)} >= {f"leg/{n}" for n in m.LEGS}, 5)
        assert wait_until(lambda: any(e.source == "planner" for e in rec.events("halt", t0)), 5)

        grace = 0.3
        time.sleep(grace + 0.7)
        t_end = time.monotonic()
        held_seq = {}
        for n in m.LEGS:
            before = [r for r in rec.get(servo_key(n)) if r.t < first_estop[n] + grace]
            late = [r for r in rec.get(servo_key(n)) if r.t >= first_estop[n] + grace]
            assert not late, f"{n} kept publishing servo commands under estop: seqs {[r.msg.seq for r in late][:5]}"
            held_seq[n] = max(r.msg.seq for r in before)
            states = [r.msg for r in rec.get(state_key(n)) if first_estop[n] + grace <= r.t <= t_end]
            assert len(states) > 10, f"{n} stopped publishing its state under estop"
            assert all(st.status == "estop" for st in states), {st.status for st in states}
        halts = [r.msg for r in rec.get(TARGETS) if r.t >= max(first_estop.values()) + grace]
        assert halts and all(t.mode == "halt" for t in halts)
        assert all(t.velocity == (0.0, 0.0, 0.0) for t in halts)

        # release: servo commands again, with higher seqs; the planner starts again from where
        # the feet are and stands (walk's own command does not come back) until a fresh command
        t1 = time.monotonic()
        put(s, m.ESTOP_RELEASE.key, m.Estop(source="test", reason="pytest"))
        assert wait_until(lambda: all(rec.get(servo_key(n), t1) for n in m.LEGS), 5), "no servo commands after release"
        for n in m.LEGS:
            assert min(x.seq for x in rec.msgs(servo_key(n), t1)) > held_seq[n]
            assert not bot.legs[n].estop
        assert wait_until(lambda: all(any(st.status == "ok" for st in rec.msgs(state_key(n), t1)) for n in m.LEGS), 5)
        assert wait_until(lambda: any(e.source == "planner" for e in rec.events("resynced", t1)), 5)
        time.sleep(0.5)
        assert not [t for t in rec.msgs(TARGETS, t1) if t.mode == "walk"], "the planner walked on without a fresh command"
        assert bot.planner.estop is None
        t2 = time.monotonic()
        commander(s, m.CMD_VELOCITY.key, m.VelocityCommand(vx=40.0, gait="trot"))
        assert wait_until(lambda: any(t.mode == "walk" for t in rec.msgs(TARGETS, t2)), 5), "a fresh command did not walk it"


def test_estop_state_reports_the_held_pose(robot, endpoint, make_targets):
    """Under estop a leg holds its last commanded pose; its state's joint_rad says so
    (LegState: anything but ok/clamped means the leg holds its last safe pose, joint_rad)."""
    session = open_session(BusOptions(listen=[endpoint]))
    node = None
    try:
        rec = Recorder()
        session.declare_subscriber("quadarm/**", rec)
        node = LegNode(session, robot, "fl")
        stance = {n: robot.stance_foot_mm for n in m.LEGS}
        put(session, TARGETS, make_targets(stance, seq=0))
        assert wait_until(lambda: rec.msgs(servo_key("fl")), 5)
        q_held = np.array(rec.msgs(servo_key("fl"))[-1].joint_rad)

        put(session, m.ESTOP_ENGAGE.key, m.Estop(source="test"))
        assert wait_until(lambda: node.estop, 5)
        moved = dict(stance, fl=np.array([95.0, 5.0, -68.0]))
        put(session, TARGETS, make_targets(moved, seq=1))
        assert wait_until(lambda: [s for s in rec.msgs(state_key("fl")) if s.targets_seq == 1], 5)
        st = [s for s in rec.msgs(state_key("fl")) if s.targets_seq == 1][0]
        assert st.status == "estop"
        assert len(rec.msgs(servo_key("fl"))) == 1, "no servo command under estop"
        np.testing.assert_allclose(st.joint_rad, q_held, atol=1e-9,
                                   err_msg="the estop state must report the pose the leg holds, not the refused one")
        np.testing.assert_allclose(node.decider.q["fl"], q_held, atol=1e-9,
                                   err_msg="the decider's model must keep the held pose under estop")
    finally:
        if node is not None:
            node.close()
        session.close()


def test_a_leg_node_restarted_during_an_estop_holds(robot, endpoint, sessions):
    """The estop holds every leg while engaged: a leg node that (re)starts while it is engaged
    must hold too, not act on the planner's targets."""
    with InProcRobot(robot, endpoint, Command(vx=40)) as bot:
        s, rec = observe(sessions, endpoint)
        assert wait_until(lambda: all(rec.get(servo_key(n)) for n in m.LEGS), 10), "no servo commands"
        t0 = time.monotonic()
        put(s, m.ESTOP_ENGAGE.key, m.Estop(source="test", reason="pytest"))
        assert wait_until(lambda: all(any(st.status == "estop" for st in rec.msgs(state_key(n), t0)) for n in m.LEGS), 5)
        time.sleep(0.3)

        # fl's node restarts (a crash and a supervisor, say) while the estop is still engaged
        bot.legs["fl"].close()
        t1 = time.monotonic()
        new = LegNode(bot.session, robot, "fl")
        bot.nodes.append(new)
        assert wait_until(lambda: len(rec.get(state_key("fl"), t1)) >= 20, 5), "the restarted leg node is silent"
        statuses = {st.status for st in rec.msgs(state_key("fl"), t1)}
        moved = rec.get(servo_key("fl"), t1)
        assert not moved, (f"a leg node started during an estop published {len(moved)} servo commands "
                           f"(states {sorted(statuses)}); it must hold")
        assert statuses == {"estop"}


def _malformed_payloads(robot, make_targets):
    good_t = json.loads(m.encode(make_targets({n: robot.stance_foot_mm for n in m.LEGS}, seq=99_999)))
    unknown_t = dict(good_t, bogus=1)
    wrong_t = dict(good_t, phase="half")
    nan_t = m.encode(make_targets(dict({n: robot.stance_foot_mm for n in m.LEGS}, fl=(math.nan, 0.0, -70.0)), seq=99_998))
    assert b"null" in nan_t  # msgspec writes NaN as JSON null
    targets = [b"\x00\xff not json at all", json.dumps(unknown_t).encode(), json.dumps(wrong_t).encode(), nan_t]
    nan_v = m.encode(m.VelocityCommand(vx=math.nan))
    assert b"null" in nan_v
    velocity = [b"{vx: 1", json.dumps({"vx": 0.0, "bogus": 1}).encode(), json.dumps({"vx": "fast"}).encode(), nan_v]
    return targets, velocity


def test_malformed_payloads_are_dropped_counted_and_reported(robot, endpoint, sessions, make_targets):
    with InProcRobot(robot, endpoint, Command(vx=40)) as bot:
        s, rec = observe(sessions, endpoint)
        assert wait_until(lambda: all(rec.get(servo_key(n)) for n in m.LEGS), 10), "no servo commands"
        assert wait_until(lambda: any(t.velocity[0] > 30 for t in rec.msgs(TARGETS)), 10), "the planner never walked"
        before = {n: rec.msgs(servo_key(n))[-1].seq for n in m.LEGS}
        bad_targets, bad_velocity = _malformed_payloads(robot, make_targets)
        t0 = time.monotonic()
        for p in bad_targets:
            put(s, TARGETS, p)
        for p in bad_velocity:
            put(s, m.CMD_VELOCITY.key, p)

        assert wait_until(lambda: all(bot.legs[n].dropped[TARGETS] == 4 for n in m.LEGS), 5), \
            {n: dict(bot.legs[n].dropped) for n in m.LEGS}
        assert wait_until(lambda: bot.planner.dropped[m.CMD_VELOCITY.key] == 4, 5), dict(bot.planner.dropped)
        assert all(bot.legs[n].handler_errors == 0 for n in m.LEGS) and bot.planner.handler_errors == 0

        def reported(source, key):
            return [e for e in rec.events("malformed", t0) if e.source == source and e.detail.get("key") == key]

        for n in m.LEGS:
            assert wait_until(lambda: reported(f"leg/{n}", TARGETS), 5), f"no malformed event from leg/{n}"
            assert all(TARGETS in e.message and e.level == "warning" for e in reported(f"leg/{n}", TARGETS))
        assert wait_until(lambda: reported("planner", m.CMD_VELOCITY.key), 5), "no malformed event from the planner"
        assert m.CMD_VELOCITY.key in reported("planner", m.CMD_VELOCITY.key)[0].message

        # the nodes keep running: servo commands keep coming from the planner's targets
        t1 = time.monotonic()
        assert wait_until(lambda: all(len(rec.get(servo_key(n), t1)) >= 10 for n in m.LEGS), 5)
        for n in m.LEGS:
            assert rec.msgs(servo_key(n), t1)[0].seq > before[n]
            assert all(st.status == "ok" for st in rec.msgs(state_key(n), t0)), "a dropped payload must not be decided on"
        assert_servo_answers_targets(rec, since=t1)
        # none of the bad velocity commands was taken (one would have stopped the walk)
        assert bot.planner.cmd.vx == 40.0
        assert all(t.velocity[0] > 30 for t in rec.msgs(TARGETS, t1))
        # the drops are counted on the key they came on, nowhere else
        assert all(set(bot.legs[n].dropped) == {TARGETS} for n in m.LEGS)
        assert set(bot.planner.dropped) == {m.CMD_VELOCITY.key}


# --- across processes ----------------------------------------------------------------------------


def start_robot(procs: Procs, endpoint: str) -> None:
    procs.start("router", "router", "--listen", endpoint)
    assert procs.wait_log("router", "router listening", 20), procs.log("router")
    for n in m.LEGS:
        procs.start(f"leg-{n}", "node", "leg", n, "--connect", endpoint)
    for n in m.LEGS:
        procs.start(f"bridge-{n}", "node", "bridge", n, "--connect", endpoint)
    procs.start("gait", "node", "gait", "--connect", endpoint)


def walk_when_ready(s, rec: Recorder, commander, timeout: float = 30.0) -> None:
    """Command a walk from session s (repeated, as a commander does) and wait until the
    planner walks (it walks only once every leg node is alive)."""
    commander(s, m.CMD_VELOCITY.key, m.VelocityCommand(vx=40.0, gait="trot"))
    if not wait_until(lambda: any(t.mode == "walk" and t.velocity[0] > 0 for t in rec.msgs(TARGETS)[-20:]), timeout):
        raise AssertionError("the planner never started walking")


def test_four_leg_nodes_in_one_process_walk_the_robot_and_are_lost_together(endpoint, sessions, commander, procs):
    # quadarm node legs: the robot's four leg nodes in one process (LegNodes), each its own node on the bus
    procs.start("router", "router", "--listen", endpoint)
    assert procs.wait_log("router", "router listening", 20), procs.log("router")
    procs.start("legs", "node", "legs", "--connect", endpoint)
    for n in m.LEGS:
        procs.start(f"bridge-{n}", "node", "bridge", n, "--connect", endpoint)
    procs.start("gait", "node", "gait", "--connect", endpoint)
    assert procs.wait_log("legs", "node legs/fl,fr,rl,rr running", 20), procs.log("legs")
    s, rec = observe(sessions, endpoint, retry_s=10)
    walk_when_ready(s, rec, commander)  # the planner walks only once it has seen all four leg nodes alive
    t_walk = time.monotonic()
    assert wait_until(lambda: all(len(rec.get(servo_key(n), t_walk)) >= 30 for n in m.LEGS), 10), \
        {n: len(rec.get(servo_key(n), t_walk)) for n in m.LEGS}
    assert_servo_answers_targets(rec, since=t_walk)
    assert wait_until(lambda: all(rec.get(state_key(n), t_walk) for n in m.LEGS), 5), "a leg says no state"

    p = procs.procs["legs"]
    t_kill = time.monotonic()
    os.kill(p.pid, signal.SIGKILL)
    p.wait(10)
    assert wait_until(lambda: {e.detail.get("leg") for e in rec.events("leg_lost", t_kill) if e.source == "planner"}
                      == set(m.LEGS), 5), rec.events("leg_lost", t_kill)
    assert wait_until(lambda: [r for r in rec.get(TARGETS, t_kill) if r.msg.mode == "halt"], 5), "the planner did not halt"


def test_robot_across_processes_halts_when_a_leg_dies(endpoint, sessions, commander, procs, robot):
    start_robot(procs, endpoint)
    s, rec = observe(sessions, endpoint, retry_s=10)
    walk_when_ready(s, rec, commander)
    t_walk = time.monotonic()
    assert wait_until(lambda: all(len(rec.get(servo_key(n), t_walk)) >= 30 for n in m.LEGS), 10), \
        {n: len(rec.get(servo_key(n), t_walk)) for n in m.LEGS}
    assert_servo_answers_targets(rec, since=t_walk)
    assert wait_until(lambda: all(rec.get(m.BRIDGE_TELEMETRY.of(n), t_walk) for n in m.LEGS), 5), "no bridge telemetry"

    # a garbage targets message: every leg node (in its own process) reports it and goes on
    t_bad = time.monotonic()
    put(s, TARGETS, b"\x00 garbage")
    assert wait_until(lambda: {e.source for e in rec.events("malformed", t_bad) if e.detail.get("key") == TARGETS}
                      >= {f"leg/{n}" for n in m.LEGS}, 5)

    # kill -9 one leg node
    victim = "rl"
    p = procs.procs[f"leg-{victim}"]
    t_kill = time.monotonic()
    os.kill(p.pid, signal.SIGKILL)
    p.wait(10)
    assert wait_until(lambda: [e for e in rec.events("leg_lost", t_kill) if e.source == "planner"], 5), "no leg_lost event"
    lost = [r for r in rec.get(m.EVENTS.key, t_kill) if r.msg.kind == "leg_lost"]
    assert lost[0].msg.detail.get("leg") == victim and lost[0].msg.level == "error"
    assert {e.detail.get("leg") for e in rec.events("leg_lost", t_kill)} == {victim}
    assert lost[0].t - t_kill < 1.0, f"leg_lost after {lost[0].t - t_kill:.2f} s"
    assert wait_until(lambda: [r for r in rec.get(TARGETS, t_kill) if r.msg.mode == "halt"], 5), "the planner did not halt"
    first_halt = [r for r in rec.get(TARGETS, t_kill) if r.msg.mode == "halt"][0]
    assert first_halt.t - t_kill < 1.0, f"halt after {first_halt.t - t_kill:.2f} s"

    # the swinging feet land, then nothing moves; the other legs keep answering
    def all_down():
        return [r for r in rec.get(TARGETS, first_halt.t) if all(getattr(r.msg.contact, n) for n in m.LEGS)]

    assert wait_until(all_down, 5), "the feet never came down"
    down = all_down()[0]
    time.sleep(1.0)
    after = rec.get(TARGETS, down.t)
    assert len(after) > 30, "targets stopped after the halt"
    assert all(r.msg.mode == "halt" for r in after)
    rest = [n for n in m.LEGS if n != victim]
    for n in rest:
        feet = np.array([getattr(r.msg.feet, n) for r in after])
        assert np.abs(feet - feet[0]).max() < 1e-3, f"{n}'s foot still moves after the halt: {np.abs(feet - feet[0]).max():.3f} mm"
        servo = rec.get(servo_key(n), down.t + 0.1)
        assert len(servo) > 20, f"{n} stopped publishing after the halt"
        q = np.array([r.msg.joint_rad for r in servo])
        assert np.abs(q - q[0]).max() < 1e-6
    assert not rec.get(servo_key(victim), t_kill + 0.2), "the dead leg is still publishing?"
    assert_servo_answers_targets(rec, legs=rest, since=t_walk)

    # no process hangs at SIGTERM
    codes = procs.terminate(timeout=5.0)
    assert all(rc is not None for rc in codes.values()), f"hung at SIGTERM: {[n for n, rc in codes.items() if rc is None]}"
    assert all(rc == 0 for rc in codes.values()), {n: (rc, procs.log(n)[-400:]) for n, rc in codes.items() if rc != 0}


def test_estop_cli_against_a_running_robot(endpoint, sessions, procs, commander):
    procs.start("walk", "walk", "--vx", "40", "--quiet", "--listen", endpoint)
    s, rec = observe(sessions, endpoint, retry_s=20)
    assert wait_until(lambda: all(rec.get(servo_key(n)) for n in m.LEGS), 20), procs.log("walk")
    assert wait_until(lambda: any(t.mode == "walk" for t in rec.msgs(TARGETS)), 10), "the robot never walked"

    t0 = time.monotonic()
    r = subprocess.run([str(QUADARM), "estop", "--reason", "pytest", "--connect", endpoint], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    assert "estop engaged" in r.stdout
    assert wait_until(lambda: all(any(st.status == "estop" for st in rec.msgs(state_key(n), t0)) for n in m.LEGS), 5), \
        {n: {st.status for st in rec.msgs(state_key(n), t0)} for n in m.LEGS}
    assert wait_until(lambda: any(t.mode == "halt" for t in rec.msgs(TARGETS, t0)), 5)
    estops = rec.msgs(m.ESTOP_ENGAGE.key, t0)
    assert estops and all(e.source == "cli" and e.reason == "pytest" for e in estops)
    time.sleep(0.5)
    t_held = time.monotonic()
    time.sleep(0.5)
    assert not any(rec.get(servo_key(n), t_held) for n in m.LEGS), "servo commands under estop"
    assert all(st.status == "estop" for n in m.LEGS for st in rec.msgs(state_key(n), t_held))

    t1 = time.monotonic()
    r = subprocess.run([str(QUADARM), "estop", "--release", "--connect", endpoint], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    assert "estop released" in r.stdout
    assert rec.msgs(m.ESTOP_RELEASE.key, t1), "the release went out on its own key"
    assert wait_until(lambda: all(rec.get(servo_key(n), t1) for n in m.LEGS), 5), "no servo commands after --release"
    assert wait_until(lambda: all(any(st.status == "ok" for st in rec.msgs(state_key(n), t1)) for n in m.LEGS), 5)
    # the release is a new start: walk's own command does not come back, a fresh one walks it
    assert wait_until(lambda: rec.events("resynced", t1), 5), "the planner did not start again from where the feet are"
    time.sleep(0.5)
    assert not [t for t in rec.msgs(TARGETS, t1) if t.mode == "walk"], "walked on after the release without a fresh command"
    t2 = time.monotonic()
    commander(s, m.CMD_VELOCITY.key, m.VelocityCommand(vx=40.0, gait="trot"))
    assert wait_until(lambda: any(t.mode == "walk" for t in rec.msgs(TARGETS, t2)), 5), "a fresh command did not walk it"

    codes = procs.terminate(timeout=5.0)
    assert codes["walk"] == 0, procs.log("walk")[-1000:]
    out = procs.log("walk")
    assert "leg states:" in out and "estop" in out


def test_a_failing_handler_is_counted_logged_with_its_traceback_and_said_with_where(endpoint, sessions, caplog):
    """A node's callback that raises: the node runs on, and the error is seen (the log has the
    traceback, the first of a kind and then every 100th; quadarm/events says where)."""
    import logging

    s = sessions(BusOptions(mode="peer", listen=[endpoint]))
    watcher, rec = observe(sessions, endpoint, retry_s=5.0)
    node = Node(s, "flaky")
    got = []

    def handler(key, msg):
        got.append(msg)
        raise ZeroDivisionError("boom")

    node.subscribe(m.ESTOP_RELEASE, handler)
    time.sleep(0.3)
    with caplog.at_level(logging.ERROR, logger="core.bus"):
        for _ in range(150):
            put(watcher, m.ESTOP_RELEASE.key, m.Estop(source="test"))
        assert wait_until(lambda: node.handler_errors == 150, 10.0), node.handler_errors
    node.close()
    tracebacks = [r for r in caplog.records if r.exc_info and r.exc_info[0] is ZeroDivisionError]
    assert len(tracebacks) == 2  # the first and the 100th
    assert wait_until(lambda: len([e for e in rec.events("error") if e.source == "flaky"]) == 2, 5.0)
    ev = [e for e in rec.events("error") if e.source == "flaky"][0]
    assert "ZeroDivisionError: boom at " in ev.message and "test_bus.py:" in ev.message, ev.message
