"""The safety paths, exact (issue 19): each leg publishes only its own decision, a halt sets every
foot down (a single-leg move too), a bridge sends nothing stale after its leg node's loss, an
estop's release starts again from where the feet are and waits for a fresh command, a refused
command is no command, and what a long run keeps is bounded. Through the real classes
(`LegNodes`, `GaitNode`, `BridgeNode`, `Planner`) on a loopback bus, the planner ticked by hand."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
import zenoh

from bridge.node import BridgeNode
from core import messages as m
from core.bus import BusOptions, Node
from gait.node import GaitNode
from gait.planner import Command, Planner
from leg.node import LegNodes
from tests.conftest import foot_targets
from tests.test_bus import observe, sessions, wait_until  # noqa: F401 (a fixture)

DT = 0.01
LIFT = np.array([10.0, 10.0, 15.0])


def stance(robot, **lifted) -> dict:
    f = {n: robot.stance_foot_mm.copy() for n in m.LEGS}
    f.update({n: np.asarray(v, dtype=float) for n, v in lifted.items()})
    return f


class Servos:
    """Every servo command of the legs, in the order they went out (a subscriber in the
    publishers' own session and thread: nothing is reordered on the way)."""

    def __init__(self, session):
        self.lock = threading.Lock()
        self.by_leg: dict[str, list[m.ServoCommand]] = {n: [] for n in m.LEGS}
        self.sub = session.declare_subscriber("quadarm/leg/*/servo",
                                              zenoh.handlers.Callback(self._on, indirect=False))

    def _on(self, sample) -> None:
        msg = m.decode(sample.payload.to_bytes(), m.ServoCommand)
        with self.lock:
            self.by_leg[msg.leg].append(msg)

    def of(self, leg: str) -> list[m.ServoCommand]:
        with self.lock:
            return list(self.by_leg[leg])


# --- 1. a leg publishes only its own decision --------------------------------------------------


def test_a_leg_that_is_not_the_first_puts_its_own_foot_down_and_follows_with_its_own_pose(robot, endpoint, sessions):
    """LegNodes decides with one decider made for its first leg (fl): fr, lifted, loses the
    planner and goes down on its own, then follows fresh targets while rr still waits. Each of
    fr's commands is fr's own pose, never fl's."""
    s = sessions(BusOptions(listen=[endpoint]))
    servos = Servos(s)
    legs = LegNodes(s, robot, m.LEGS)
    gait = Node(s, "gait-test")  # not the planner's name: the planner is lost by silence, not by its token
    try:
        k = robot.legs["fr"]
        up = robot.stance_foot_mm + LIFT
        contact = {n: n != "fr" for n in m.LEGS}
        gait.publish(m.GAIT_TARGETS.key, foot_targets(stance(robot)))  # the ground under every foot
        for _ in range(5):
            gait.publish(m.GAIT_TARGETS.key, foot_targets(stance(robot, fr=up), contact=contact))
        lifted = len(servos.of("fr"))
        np.testing.assert_allclose(k.forward(np.asarray(servos.of("fr")[-1].joint_rad)), up, atol=1e-6)
        # the planner goes silent: fr goes straight down where it is, every leg holds
        assert wait_until(lambda: all(legs[n].watch.holding for n in m.LEGS), 5), "the legs never held"
        own = servos.of("fr")[lifted:]
        assert own, "fr never put its foot down"
        feet = np.array([k.forward(np.asarray(c.joint_rad)) for c in own])
        np.testing.assert_allclose(feet[:, :2], np.tile(up[:2], (len(feet), 1)), atol=0.01,
                                   err_msg="fr's commands on its own must be fr's own pose (straight down), not fl's")
        assert feet[-1][2] == pytest.approx(robot.stance_foot_mm[2], abs=1e-3)
        # fresh targets (a new sync) that start from where fl, fr and rl are, rr 5 mm off: the
        # three follow, rr stays on its own
        where = {n: robot.legs[n].forward(legs[n].decider.q[n]) for n in m.LEGS}
        rr_before = legs["rr"].decider.q["rr"].copy()
        n_before = {n: len(servos.of(n)) for n in m.LEGS}
        msg = foot_targets(dict(where, rr=where["rr"] + np.array([5.0, 0.0, 0.0])))
        msg.sync = 5
        seq = gait.publish(m.GAIT_TARGETS.key, msg).seq
        assert all(not legs[n].watch.lost for n in ("fl", "fr", "rl")) and legs["rr"].watch.lost
        for n in ("fl", "fr", "rl"):
            new = servos.of(n)[n_before[n]:]
            assert [c.targets_seq for c in new] == [seq], n
            np.testing.assert_allclose(robot.legs[n].forward(np.asarray(new[0].joint_rad)), where[n], atol=1e-6,
                                       err_msg=f"{n} must command its own pose")
        assert len(servos.of("rr")) == n_before["rr"], "rr is on its own: it follows nothing"
        np.testing.assert_allclose(legs["rr"].decider.q["rr"], rr_before, atol=0,
                                   err_msg="the model of a leg on its own stays where that leg is")
    finally:
        gait.close()
        legs.close()


# --- 3. a bridge sends nothing stale after its leg node's loss ----------------------------------


def test_a_bridge_sends_nothing_after_its_leg_node_is_lost_until_the_new_node_commands(robot, endpoint, sessions):
    s = sessions(BusOptions(listen=[endpoint]))
    leg = Node(s, "leg/fl")  # the leg node's liveliness token
    bridge = BridgeNode(s, robot, "fl")
    sent = []
    command = bridge.backend.command
    bridge.backend.command = lambda p, q: (sent.append((tuple(p), q)), command(p, q))[1]
    new = None
    try:
        assert wait_until(lambda: bridge.leg_alive, 5)
        old = m.ServoCommand(seq=41, leg="fl", joint_rad=(0.0, 0.3, 1.1), servo_deg=(90.0, 100.0, 150.0),
                             pulse_us=(1500.0, 1600.0, 2100.0), targets_seq=7)
        s.put(m.LEG_SERVO.of("fl"), m.encode(old))
        assert wait_until(lambda: bridge.fed >= 2, 5), "the bridge does not feed a holding leg"
        leg.close()
        assert wait_until(lambda: bridge.leg_alive is False, 5)
        late = m.ServoCommand(seq=42, leg="fl", joint_rad=(0.0, 0.3, 1.1), servo_deg=(90.0, 100.0, 150.0),
                              pulse_us=(1510.0, 1600.0, 2100.0), targets_seq=8)
        n_lost = len(sent)
        s.put(m.LEG_SERVO.of("fl"), m.encode(late))  # from the node that is gone, delivered late (handled in this put)
        assert sent[n_lost:] == [], "a command that came while the leg node was gone was sent"
        new = Node(s, "leg/fl")  # a new leg node: it has said nothing yet
        assert wait_until(lambda: bridge.leg_alive, 5)
        time.sleep(4 * bridge.feed_s + 0.3)  # several feed periods
        assert sent[n_lost:] == [], f"the bridge sent {sent[n_lost:][:3]} before the new leg node said anything"
        first = m.ServoCommand(seq=0, leg="fl", joint_rad=(0.0, 0.3, 1.0), servo_deg=(90.0, 100.0, 140.0),
                               pulse_us=(1500.0, 1600.0, 2000.0), targets_seq=0)
        s.put(m.LEG_SERVO.of("fl"), m.encode(first))
        assert wait_until(lambda: len(sent) > n_lost + 1, 5), "the new node's command is sent, then fed"
        assert set(sent[n_lost:]) == {(first.pulse_us, 0)}
        assert bridge.stale == 1
    finally:
        if new is not None:
            new.close()
        bridge.close()


# --- 7. what a long run keeps is bounded --------------------------------------------------------


def sizes(obj, path: str = "", depth: int = 3, seen=None) -> dict[str, int]:
    """The length of every container an object of ours holds (its attributes, theirs, ... to
    depth), by attribute path: what would grow with the run."""
    seen = set() if seen is None else seen
    out: dict[str, int] = {}
    if depth < 0 or id(obj) in seen:
        return out
    seen.add(id(obj))
    if isinstance(obj, (list, dict, set, tuple, bytearray)) or hasattr(obj, "maxlen"):
        out[path] = len(obj)
        items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, (list, tuple)) else ()
        for k, v in list(items)[:64]:
            out.update(sizes(v, f"{path}[{k!r}]", depth - 1, seen))
        return out
    mod = type(obj).__module__.split(".")[0]
    if mod in ("core", "gait", "leg", "bridge") and hasattr(obj, "__dict__"):
        for k, v in vars(obj).items():
            out.update(sizes(v, f"{path}.{k}", depth - 1, seen))
    return out


def test_what_the_nodes_keep_does_not_grow_with_the_ticks(robot, endpoint, sessions):
    """The planner, the legs of one process and the bridges, walking (as quadarm walk composes
    them, ticked here by hand): after 1500 ticks nothing they hold is longer than after 500."""
    s = sessions(BusOptions(listen=[endpoint]))
    legs = LegNodes(s, robot, m.LEGS)
    bridges = [BridgeNode(s, robot, n) for n in m.LEGS]
    gait = GaitNode(s, robot, command=Command(vx=60.0, gait="trot"))
    try:
        assert wait_until(lambda: len(gait.alive) == 4, 5)
        nodes = {"planner": gait, **{f"leg {n}": legs[n] for n in m.LEGS}, "legs": legs,
                 **{f"bridge {b.leg}": b for b in bridges}}
        for _ in range(500):
            gait.tick()
        before = {k: sizes(v) for k, v in nodes.items()}
        for _ in range(1000):
            gait.tick()
        after = {k: sizes(v) for k, v in nodes.items()}
        assert gait.last.mode == "walk" and all(b.received >= 1500 for b in bridges)
        grown = {f"{k}{p}": (before[k].get(p), n) for k in nodes for p, n in after[k].items() if n > before[k].get(p, 0)}
        assert not grown, f"grows with the ticks (after 500, after 1500): {grown}"
        assert all(b.latency.n == b.received for b in bridges), "the latency summary counts every command"
    finally:
        gait.close()
        for b in bridges:
            b.close()
        legs.close()


# --- 8. locks -------------------------------------------------------------------------------------


def test_a_nodes_messages_on_a_key_go_out_in_the_order_of_their_seqs(robot, endpoint, sessions):
    """Events come from several threads of a node: each must go out in the order of its seq
    (was: the seq taken under the lock, the put after it)."""
    import sys

    s = sessions(BusOptions(listen=[endpoint]))
    node = Node(s, "order-test")
    got, lock = [], threading.Lock()

    def on(sample) -> None:  # in the putting thread (same session, direct): the order they were put in
        msg = m.decode(sample.payload.to_bytes(), m.Event)
        with lock:
            got.append(msg.seq)

    sub = s.declare_subscriber(m.EVENTS.key, zenoh.handlers.Callback(on, indirect=False))
    start = threading.Barrier(8)

    def send() -> None:
        start.wait()
        for _ in range(800):
            node.publish_event("test", "ordering")

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # threads handed the interpreter as often as it can
    try:
        threads = [threading.Thread(target=send) for _ in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        sys.setswitchinterval(old)
        sub.undeclare()
        node.close()
    assert sorted(got) == list(range(6400))
    late = [(a, b) for a, b in zip(got, got[1:]) if b < a]
    assert not late, f"{len(late)} events went out after a later seq, e.g. {late[:3]}"


# --- 5. commands ------------------------------------------------------------------------------------


def answer(node: GaitNode, tk: m.FootTargets, status: str = "ok", q=(0.0, 0.3, 1.1)) -> None:
    """Every leg answers targets tk with its state, as the leg nodes do."""
    for n in m.LEGS:
        node._on_state("k", m.LegState(leg=n, status=status, targets_seq=tk.seq, joint_rad=tuple(q)))


def waiting_for_a_fresh_command(node: GaitNode) -> None:
    """Walk, lose the legs (they say planner_lost), start again from them: the node holds and
    waits for a fresh command."""
    vel = m.CMD_VELOCITY.key
    for _ in range(50):
        if node.ticks % 5 == 0:
            node._on_velocity(vel, m.VelocityCommand(vx=50.0, gait="trot"))
        answer(node, node.tick())
    answer(node, node.last, "planner_lost")
    answer(node, node.tick())
    for _ in range(5):
        answer(node, node.tick())
    assert node.link.mode == "fresh"


def test_a_refused_command_does_not_end_the_wait_for_a_fresh_one(planner_node):
    node = planner_node
    waiting_for_a_fresh_command(node)
    nan = math.nan
    for i in range(10):  # a steady stream, at a commander's pace on the planner's clock, of refused commands
        node._on_velocity(m.CMD_VELOCITY.key, m.VelocityCommand(vx=nan, gait="trot"))
        node._on_pose(m.CMD_POSE.key, m.PoseCommand(roll=nan))
        node._on_leg(m.CMD_LEG.key, m.LegCommand(leg="fl", target=(90.0, 0.0, -60.0), speed=nan))
        for _ in range(5):
            answer(node, node.tick())
            time.sleep(0.002)
    assert node.link.mode == "fresh", "a refused command ended the wait for a fresh one"
    assert node.last.mode == "halt" and node.last.velocity == (0.0, 0.0, 0.0)


def test_the_command_gate_runs_on_the_arrival_clock_not_the_planners(planner_node):
    """A planner that stalls (no tick) while a commander streams at its pace: the stream is a
    stream, not a burst."""
    node = planner_node
    vel = m.CMD_VELOCITY.key
    node._on_velocity(vel, m.VelocityCommand(vx=30.0, gait="trot"))  # a new stream: its first message waits
    time.sleep(0.05)  # the commander's pace, 20 Hz; no tick meanwhile (the planner stalls)
    node._on_velocity(vel, m.VelocityCommand(vx=30.0, gait="trot"))
    assert node.cmd.vx == 30.0, "the second message of a stream at 20 Hz was taken for a burst"


# --- 2. a halt sets every foot down, a single-leg move's too ----------------------------------------

FL_UP = (100.0, 10.0, -55.0)  # fl lifted 15 mm, in its leg frame (reachable)


def lifted(p: Planner, stage: str = "hold"):
    """Standing, fl moved up to FL_UP (a single-leg move) until its move reaches stage."""
    st = p.initial_state("trot")
    cmd = Command(gait="stand", leg_target=("fl", FL_UP))
    for _ in range(2000):
        st, tk = p.step(st, cmd, DT)
        if st.leg_move is not None and st.leg_move.stage == stage:
            return st, tk
    raise AssertionError(f"the leg move never reached {stage}")


def test_a_halt_sets_a_lifted_foot_down_at_servo_speed_and_starts_no_leg_move(robot):
    p = Planner(robot)
    st, tk = lifted(p)
    assert tk.feet_world["fl"][2] > 14.0 and not tk.contact["fl"]
    halt = Command(gait="stand", leg_target=("fl", FL_UP), halt="test: a lost leg node")
    k = robot.legs["fl"]
    prev, z, q_prev = tk, [], k.inverse(tk.feet_leg["fl"]).angles
    for _ in range(200):  # 2 s halted, the leg move still asked for
        st, tk = p.step(st, halt, DT)
        z.append(tk.feet_world["fl"][2])
        q = k.inverse(tk.feet_leg["fl"]).angles
        assert np.abs(q - q_prev).max() / DT <= 0.8 * k.rated_speed, "faster than the servos follow"
        np.testing.assert_allclose(tk.feet_world["fl"][:2], prev.feet_world["fl"][:2], atol=1e-9, err_msg="straight down")
        q_prev = q
        assert tk.mode == "halt"
    assert z[-1] == 0.0 and all(b <= a for a, b in zip(z, z[1:])), "the lifted foot must come down, and only down"
    assert tk.contact["fl"] and st.leg_move is None and not st.swings
    assert all(tk.feet_world[n][2] == 0.0 for n in m.LEGS)


def test_a_halt_during_the_body_shift_never_lifts_the_foot(robot):
    p = Planner(robot)
    st, tk = lifted(p, "shift")
    halt = Command(gait="stand", leg_target=("fl", FL_UP), halt="test: estop")
    for _ in range(300):
        st, tk = p.step(st, halt, DT)
        assert tk.contact["fl"] and tk.feet_world["fl"][2] == 0.0, "a halt lifted the foot"
    assert st.leg_move is None


def test_no_leg_move_starts_while_halted(robot):
    p = Planner(robot)
    st = p.initial_state("trot")
    halt = Command(gait="stand", leg_target=("fl", FL_UP), halt="test: estop")
    for _ in range(300):
        st, tk = p.step(st, halt, DT)
        assert st.leg_move is None and all(tk.contact.values())


# --- 4. an estop's release starts again from where the feet are ------------------------------------


def ticking_until(gait: GaitNode, cond, timeout: float = 5.0) -> bool:
    """Tick the planner (by hand) until cond(): the legs keep hearing it meanwhile."""
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            return False
        gait.tick()
        time.sleep(0.005)
    return True


def test_an_estop_release_starts_from_where_the_feet_are_and_waits_for_a_fresh_command(robot, endpoint, sessions):
    """quadarm walk's planner (its own command: trot at 40 mm/s) and the legs of one process,
    ticked by hand: an estop while a foot is in the air, 2 s held, the release. No servo command
    ever asks a joint for more than the servos follow, the lifted foot comes down, and the robot
    stands (walk's own command does not come back) until a fresh command."""
    s = sessions(BusOptions(listen=[endpoint]))
    servos = Servos(s)
    legs = LegNodes(s, robot, m.LEGS)
    gait = GaitNode(s, robot, command=Command(vx=40.0, gait="trot"))
    commander = Node(s, "test-commander")
    try:
        assert wait_until(lambda: len(gait.alive) == 4, 5)
        up = None
        for _ in range(400):  # walking, to a foot well up in its swing
            tk = gait.tick()
            up = next((n for n in m.LEGS if not getattr(tk.contact, n) and getattr(tk.feet, n)[2] > robot.stance_foot_mm[2] + 10), None)
            if up is not None and tk.mode == "walk":
                break
        assert up is not None, "never a foot in the air"
        commander.publish(m.ESTOP_ENGAGE.key, m.Estop(source="test", reason="pytest"))
        assert ticking_until(gait, lambda: gait.estop is not None and all(legs[n].estop for n in m.LEGS))
        held = np.asarray(servos.of(up)[-1].joint_rad)
        for _ in range(200):  # 2 s of estop
            tk = gait.tick()
        assert tk.mode == "halt" and tk.velocity == (0.0, 0.0, 0.0)
        assert not getattr(tk.contact, up), "a foot held in the air is not in contact"
        np.testing.assert_allclose(servos.of(up)[-1].joint_rad, held, err_msg="a leg moved under the estop")
        commander.publish(m.ESTOP_RELEASE.key, m.Estop(source="test", reason="pytest"))
        assert ticking_until(gait, lambda: gait.estop is None and not any(legs[n].estop for n in m.LEGS))
        after = {n: len(servos.of(n)) for n in m.LEGS}
        ticks = [gait.tick() for _ in range(200)]  # 2 s after the release, walk's own command standing
        k = robot.legs[up]
        for n in m.LEGS:
            q = np.array([c.joint_rad for c in servos.of(n)])
            speed = np.abs(np.diff(q, axis=0)).max(axis=1) / DT  # one command per tick
            assert speed.max() <= robot.legs[n].rated_speed, \
                f"{n}: {speed.max():.1f} rad/s at command {int(speed.argmax())} (of {len(q)}; the release at {after[n]})"
        assert servos.of(up)[after[up]:], f"{up} never moved after the release"
        first = k.forward(np.asarray(servos.of(up)[after[up]].joint_rad))
        np.testing.assert_allclose(first, k.forward(held), atol=0.5, err_msg="the first command after the release jumped")
        down = k.forward(np.asarray(servos.of(up)[-1].joint_rad))
        assert down[2] == pytest.approx(robot.stance_foot_mm[2], abs=0.05), f"{up} still up after the release: {down}"
        assert getattr(ticks[-1].contact, up)
        assert all(t.mode == "halt" and t.velocity == (0.0, 0.0, 0.0) for t in ticks), \
            "the robot walked again after the release without a fresh command"
        assert gait.link.mode == "fresh"
        # a fresh command: a stream at a commander's pace; it walks on
        for _ in range(40):
            commander.publish(m.CMD_VELOCITY.key, m.VelocityCommand(vx=40.0, gait="trot"))
            time.sleep(0.02)
            for _ in range(2):
                tk = gait.tick()
        assert gait.link.mode == "ok" and tk.mode == "walk" and tk.velocity[0] > 0
        assert not [e for n in m.LEGS for e in ("planner_lost",) if legs[n].counts.get(e)], \
            "a leg lost the planner (the test ticks by hand: was the machine stalled?)"
    finally:
        commander.close()
        gait.close()
        legs.close()


def test_a_release_that_comes_within_a_tick_does_not_let_that_tick_walk(robot, endpoint, sessions):
    """The release arrives between a tick's links (where a release starts again) and its
    command: that tick still holds still, the next starts again."""
    node = GaitNode(sessions(BusOptions(listen=[endpoint])), robot, command=Command(vx=40.0, gait="trot"), require_legs=False)
    for _ in range(100):
        node.tick()
    node._on_estop(True, m.Estop(source="test", reason="pytest"))
    for _ in range(50):
        assert node.tick().mode == "halt"
    node._links()  # this tick's links: no release yet
    node._on_estop(False, m.Estop(source="test", reason="pytest"))  # ... and now it comes
    assert node.command().freeze, "a tick between the release and the new start walked"
    ticks = [node.tick() for _ in range(100)]
    assert all(t.mode == "halt" and t.velocity == (0.0, 0.0, 0.0) for t in ticks)
    assert ticks[0].sync != 0 and node.link.mode == "fresh"
    node.close()
