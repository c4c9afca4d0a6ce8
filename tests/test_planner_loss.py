"""Planner loss and partitions, driven tick by tick with the time passed in (no bus): a leg's
watch over its planner (leg.loss.PlannerWatch), the planner's watch over its legs and its
command gate (gait.link), the planner starting again from where the feet are (Planner.resync),
and the planner node's handling of them (its handlers called directly, between ticks)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core import messages as m
from bridge.node import BridgeNode
from core.bus import BusOptions, Node
from gait.link import CommandGate, LegLink
from gait.planner import Command, Planner
from leg.loss import MATCH_MM, PlannerWatch
from leg.node import LegNode, LegNodes
from tests.conftest import foot_targets
from tests.test_bus import observe, sessions, wait_until  # noqa: F401 (a fixture)

DT = 0.01  # the planner's tick
POLL = 0.02  # the leg's watch
TIMEOUT = 0.2
LIFT = np.array([10.0, 10.0, 15.0])  # fl lifted 15 mm from its stance (a leg move)


@pytest.fixture
def leg(robot):
    k = robot.legs["fl"]
    return k, PlannerWatch(k, "fl", robot.stance_foot_mm, TIMEOUT)


def feet(robot, fl=None) -> dict:
    f = {n: robot.stance_foot_mm.copy() for n in m.LEGS}
    if fl is not None:
        f["fl"] = np.asarray(fl, dtype=float)
    return f


def follow(w, k, robot, t0: float, t1: float, fl=None, contact_fl=True, sync=0):
    """Targets every tick from t0 to t1 (fl at fl, others standing); returns the pose fl took."""
    foot = robot.stance_foot_mm if fl is None else np.asarray(fl, dtype=float)
    r = k.inverse(foot)
    assert r.ok and not r.clamped, "test setup: a pose the leg takes"
    q = r.angles
    contact = {n: True for n in m.LEGS}
    contact["fl"] = contact_fl
    for i, t in enumerate(np.arange(t0, t1, DT)):
        msg = foot_targets(feet(robot, fl), seq=i, contact=contact)
        msg.sync = sync
        ok, ev = w.targets(msg, t, q)
        assert ok and not ev
        assert not w.poll(t, q).events
    return q


def test_a_leg_that_hears_no_planner_never_acts(leg):
    k, w = leg
    q = k.home
    for t in np.arange(0.0, 5.0, POLL):
        step = w.poll(t, q)
        assert not step.events and step.q is None and not step.status
    assert not w.lost


def test_silence_loses_the_planner_once_and_the_lifted_foot_goes_down_within_servo_speed(robot, leg):
    k, w = leg
    up = robot.stance_foot_mm + LIFT
    follow(w, k, robot, 0.0, 0.5)  # standing: the ground under fl is the stance height
    q = follow(w, k, robot, 0.5, 2.0, fl=up, contact_fl=False)
    events, poses, t_lost, t = [], [], None, 2.0
    while t < 5.0:
        t += POLL
        step = w.poll(t, q)
        events += step.events
        if step.events and t_lost is None:
            t_lost = t
        if step.q is not None:
            poses.append((t, step.q.copy()))
            q = step.q
    said = [e for e in events if e[0] == "planner_lost"]
    assert len(said) == 1 and said[0][1] == "error" and said[0][3]["leg"] == "fl"
    assert 2.0 - DT + TIMEOUT < t_lost <= 2.0 + TIMEOUT + POLL + 1e-9
    p = np.array([k.forward(x) for _, x in poses])
    assert np.allclose(p[:, :2], up[:2], atol=1e-6), "straight down at its own x/y"
    assert np.all(np.diff(p[:, 2]) <= 1e-9), "only down"
    assert p[-1, 2] == pytest.approx(robot.stance_foot_mm[2], abs=1e-6), "to the stance height"
    ts = np.array([t for t, _ in poses])
    speed = np.abs(np.diff(np.array([x for _, x in poses]), axis=0)).max(axis=1) / np.diff(ts)
    assert speed.max() <= k.rated_speed * (1 + 1e-9)
    assert ts[-1] - t_lost < 1.0, "on the ground within a second of the loss"
    assert w.holding
    # then it holds, and says so every STATE_PERIOD_S, with no more events
    held = [w.poll(5.0 + i * POLL, q) for i in range(50)]
    assert all(s.q is None and not s.events for s in held)
    assert 8 <= sum(s.status == "planner_lost" for s in held) <= 11


@pytest.mark.parametrize("above_mm", [0.06, 0.2])
def test_a_foot_a_fraction_of_a_millimetre_up_is_put_down_at_once(robot, above_mm):
    """rr (not the first leg) loses the planner with its foot just above the ground (a swing's
    last tick): the descent is a line shorter than the path's sampling step, planned and done
    within a few polls, not a failed watch."""
    k = robot.legs["rr"]
    w = PlannerWatch(k, "rr", robot.stance_foot_mm, TIMEOUT)
    down = robot.stance_foot_mm
    up = down + np.array([0.0, 0.0, above_mm])
    contact = {n: True for n in m.LEGS}
    q_down, q_up = k.inverse(down).angles, k.inverse(up).angles
    for i, t in enumerate(np.arange(0.0, 1.0, DT)):  # standing, then rr lifted by above_mm
        f = {n: down.copy() for n in m.LEGS}
        if t >= 0.5:
            f["rr"], contact["rr"] = up, False
        assert w.targets(foot_targets(f, seq=i, contact=contact), t, q_up if t >= 0.5 else q_down)[0]
    q, events, t, moved = q_up, [], 1.0, []
    while t < 1.6:
        t += POLL
        step = w.poll(t, q)
        events += step.events
        if step.q is not None:
            q = step.q
            moved.append(t)
    assert [e[0] for e in events] == ["planner_lost"] and "putting the foot down" in events[0][2]
    assert k.forward(q)[2] == pytest.approx(down[2], abs=1e-6)
    assert moved and moved[-1] - moved[0] <= 3 * POLL


@settings(max_examples=150, deadline=None)
@given(leg_name=st.sampled_from(m.LEGS), frac=st.tuples(*[st.floats(0.0, 1.0)] * 3),
       drop=st.one_of(st.floats(0.0, 1.0), st.floats(0.0, 80.0)))
def test_whatever_the_pose_a_lost_leg_puts_its_foot_down_or_holds_and_says_why(robot, leg_name, frac, drop):
    """Any pose within the joint limits, of any leg, with the ground up to 80 mm under the foot
    (a fraction of a millimetre as often as not): the watch never fails. It says
    `planner_lost` once, and either puts the foot down on a line under the servo speed within
    a bounded time (straight down, ending on the ground or where the envelope stops it), or
    says why it cannot and holds."""
    k = robot.legs[leg_name]
    q = k.lo + np.array(frac) * (k.hi - k.lo)
    foot = k.forward(q)
    w = PlannerWatch(k, leg_name, (0.0, 0.0, float(foot[2]) - drop), TIMEOUT)
    f = {n: robot.stance_foot_mm.copy() for n in m.LEGS}
    f[leg_name] = foot
    contact = {n: n != leg_name for n in m.LEGS}
    assert w.targets(foot_targets(f, contact=contact), 0.0, q)[0]
    events, t, last = [], 0.0, q
    while t < 8.0:
        t += POLL
        step = w.poll(t, last)
        events += step.events
        if step.q is not None:
            assert np.abs(step.q - last).max() <= k.rated_speed * POLL * (1 + 1e-6) + 1e-9
            last = step.q
    kinds = [e[0] for e in events]
    assert kinds[0] == "planner_lost" and kinds.count("planner_lost") == 1 and set(kinds) <= {"planner_lost", "unreachable"}
    assert w.holding, "the descent ends"
    end = k.forward(last)
    np.testing.assert_allclose(end[:2], foot[:2], atol=1e-6)
    if "unreachable" in kinds:
        np.testing.assert_allclose(last, q, atol=0)
    else:
        assert foot[2] - drop - 1e-6 <= end[2] <= foot[2] + 1e-9


def test_a_foot_in_stance_stays_where_it_is(robot, leg):
    k, w = leg
    q = follow(w, k, robot, 0.0, 1.0)
    steps = [w.poll(1.0 + i * POLL, q) for i in range(1, 40)]
    assert [e[0] for s in steps for e in s.events] == ["planner_lost"]
    assert all(s.q is None for s in steps)
    assert w.holding


def test_the_planner_liveliness_going_loses_it_at_once(robot, leg):
    k, w = leg
    w.planner_alive(True, 0.0)
    q = follow(w, k, robot, 0.0, 1.0)
    w.planner_alive(False, 1.0)
    step = w.poll(1.0 + POLL, q)
    assert [e[0] for e in step.events] == ["planner_lost"] and "liveliness" in step.events[0][2]


def test_the_estop_holds_the_descent_where_it_is(robot, leg):
    k, w = leg
    up = robot.stance_foot_mm + LIFT
    follow(w, k, robot, 0.0, 0.3)
    q = follow(w, k, robot, 0.3, 1.0, fl=up, contact_fl=False)
    t, step = 1.0, None
    while not w.lost:  # the estop is engaged as the planner goes silent
        t += POLL
        step = w.poll(t, q, hold=True)
    assert step.events and step.q is None
    for _ in range(50):  # a second of estop: nothing moves
        t += POLL
        assert w.poll(t, q, hold=True).q is None
    z = []
    for _ in range(100):
        t += POLL
        s = w.poll(t, q)
        if s.q is not None:
            q = s.q
            z.append(k.forward(q)[2])
    assert z[0] > up[2] - 1.0, "the descent starts where it stopped, no jump"
    assert z[-1] == pytest.approx(robot.stance_foot_mm[2], abs=1e-6)


def test_only_fresh_targets_that_start_from_the_foot_bring_it_back(robot, leg):
    k, w = leg
    up = robot.stance_foot_mm + LIFT
    follow(w, k, robot, 0.0, 0.3, sync=7)
    q = follow(w, k, robot, 0.3, 1.0, fl=up, contact_fl=False, sync=7)
    t = 1.0
    while not w.holding:
        t += POLL
        s = w.poll(t, q)
        q = s.q if s.q is not None else q
    down = k.forward(q)

    def offer(fl, sync):
        msg = foot_targets(feet(robot, fl), seq=999)
        msg.sync = sync
        return w.targets(msg, t, q)

    assert offer(up, 7) == (False, []), "late targets from before the loss"
    assert offer(down, 7) == (False, []), "the lost planner's own sync, even where the foot is"
    assert offer(down + np.array([0.0, 0.0, MATCH_MM + 0.5]), 8) == (False, []), "a jump"
    w.planner_alive(False, t)
    assert offer(down, 8) == (False, []), "a planner that is gone"
    w.planner_alive(True, t)
    ok, events = offer(down + np.array([0.0, 0.0, MATCH_MM / 2]), 8)
    assert ok and [e[0] for e in events] == ["planner_back"]
    assert not w.lost
    assert w.targets(foot_targets(feet(robot, up), seq=1000), t + DT, q)[0], "then it follows again"


# --- the planner's side ------------------------------------------------------------------------


def state(leg, status="ok", seq=0, q=(0.0, 0.3, 1.1)) -> m.LegState:
    return m.LegState(leg=leg, status=status, targets_seq=seq, joint_rad=q)


def test_leg_link_silence_halts_and_answers_resume():
    link = LegLink(0.4)
    for n in m.LEGS:
        link.heard(n, state(n), 0.0)
    assert link.step(0.3, 30) == [] and link.mode == "ok"
    link.heard("fl", state("fl"), 0.35)
    ev = link.step(0.45, 45)
    assert [e[0] for e in ev] == ["leg_lost"] * 3 and link.mode == "silent" and link.silent == {"fr", "rl", "rr"}
    assert link.step(0.5, 50) == [], "said once"
    for n in m.LEGS:
        link.heard(n, state(n, seq=50), 0.55)
    assert link.step(0.56, 56) == [] and link.mode == "ok"


def test_leg_link_resync_waits_for_every_leg_then_for_a_fresh_command():
    link = LegLink(0.4)
    for n in m.LEGS:
        link.heard(n, state(n, seq=10), 1.0)
    link.heard("rl", state("rl", "planner_lost", seq=10), 1.0)
    ev = link.step(1.0, 100)
    assert [e[0] for e in ev] == ["resync"] and link.mode == "resync" and link.resync_seq == 100
    assert link.commanded() == [] and link.mode == "resync", "no command ends a resync"
    for n in m.LEGS:  # answers to old targets do not count
        link.heard(n, state(n, seq=99), 1.1)
    assert link.step(1.1, 110) == [] and link.mode == "resync"
    for n in ("fl", "fr", "rr"):
        link.heard(n, state(n, seq=105), 1.2)
    link.heard("rl", state("rl", "planner_lost", seq=10), 1.2)
    assert link.step(1.2, 120) == [] and link.mode == "resync"
    link.heard("rl", state("rl", seq=115), 1.25)
    assert [e[0] for e in link.step(1.25, 125)] == ["resynced"] and link.mode == "fresh"
    assert link.step(1.3, 130) == [] and link.mode == "fresh"
    assert [e[0] for e in link.commanded()] == ["resumed"] and link.mode == "ok"


def test_command_gate_takes_a_stream_from_its_second_message_never_from_a_burst():
    gate = CommandGate(0.5)
    k = "quadarm/cmd/velocity"
    assert not gate.arrived(k, 0.0), "the first of a stream waits"
    assert gate.arrived(k, 0.05) and gate.arrived(k, 0.10) and gate.arrived(k, 0.10), "then steady, jitter and all"
    # a partition: 3 s of nothing, then what was queued all at once, then nothing more
    burst = [3.1] * 50
    assert not any(gate.arrived(k, t) for t in burst)
    assert not gate.arrived(k, 3.105), "still the burst"
    # the commander is there: its next message, at its pace, is fresh
    assert gate.arrived(k, 3.15)
    other = "quadarm/cmd/pose"
    assert not gate.arrived(other, 3.15), "each key its own stream"


def test_resync_starts_from_where_the_feet_are_and_nothing_moves(robot):
    p = Planner(robot)
    st = p.initial_state("trot")
    walked = []
    for _ in range(150):  # walking ...
        st, tk = p.step(st, Command(vx=60.0, gait="trot"), DT)
        walked.append(tk)
    steady = max(np.abs(b.feet_leg[n] - a.feet_leg[n]).max() for a, b in zip(walked[80:], walked[81:]) for n in m.LEGS)
    while not st.swings:  # ... to mid-stride
        st, tk = p.step(st, Command(vx=60.0, gait="trot"), DT)
    said = {n: tk.feet_leg[n] + (np.array([0.0, 0.0, -tk.feet_leg[n][2] + robot.stance_foot_mm[2]])
                                 if not tk.contact[n] else 0.0) for n in m.LEGS}  # swing feet put down
    st2 = p.resync(st, said)
    st2, tk2 = p.step(st2, Command(gait="trot", freeze="test"), DT)
    for n in m.LEGS:
        np.testing.assert_allclose(tk2.feet_leg[n], said[n], atol=1e-9)
    assert tk2.mode == "halt" and all(tk2.contact.values()) and not tk2.velocity.any()
    ticks = []
    for _ in range(100):  # standing on, with no command: no foot and no body moves
        st2, t = p.step(st2, Command(gait="trot"), DT)
        ticks.append(t)
    for t in ticks:
        for n in m.LEGS:
            np.testing.assert_allclose(t.feet_leg[n], said[n], atol=1e-6)
        np.testing.assert_allclose(t.body_xyz, tk2.body_xyz, atol=1e-6)
    # a fresh command walks on from there, without a jump (no faster than in a steady walk)
    prev = ticks[-1]
    for _ in range(300):
        st2, t = p.step(st2, Command(vx=60.0, gait="trot"), DT)
        assert max(np.abs(t.feet_leg[n] - prev.feet_leg[n]).max() for n in m.LEGS) <= 1.5 * steady
        prev = t
    assert prev.mode == "walk" and prev.velocity[0] > 50.0


# --- the planner node: the same, with its handlers called between ticks -------------------------


def test_the_node_starts_again_from_the_legs_and_waits_for_a_fresh_command(planner_node, robot):
    node = planner_node
    vel = m.CMD_VELOCITY.key
    q_down = {n: robot.legs[n].inverse(robot.stance_foot_mm + np.array([3.0, -4.0, 0.0])).angles for n in m.LEGS}
    for _ in range(100):  # walking, the legs answering every tick
        if node.ticks % 5 == 0:
            time.sleep(0.02)  # a commander's pace in real time: the command gate runs on the arrival clock
            node._on_velocity(vel, m.VelocityCommand(vx=50.0, gait="trot"))
        tk = node.tick()
        for n in m.LEGS:
            node._on_state("k", m.LegState(leg=n, status="ok", targets_seq=tk.seq, joint_rad=(0.0, 0.3, 1.1)))
    assert tk.mode == "walk" and tk.sync == 0
    # the link comes back: the legs say they lost the planner and where their feet are
    for n in m.LEGS:
        node._on_state("k", m.LegState(leg=n, status="planner_lost", targets_seq=tk.seq, joint_rad=tuple(q_down[n])))
    t1 = node.tick()
    assert t1.mode == "halt" and t1.sync != 0 and t1.velocity == (0.0, 0.0, 0.0)
    for n in m.LEGS:
        np.testing.assert_allclose(getattr(t1.feet, n), robot.legs[n].forward(q_down[n]), atol=1e-6)
    # late commands (a burst) do not count; the legs follow the new targets
    for _ in range(20):
        node._on_velocity(vel, m.VelocityCommand(vx=50.0, gait="trot"))
    for n in m.LEGS:
        node._on_state("k", m.LegState(leg=n, status="ok", targets_seq=t1.seq, joint_rad=tuple(q_down[n])))
    def tick_answered():
        tk = node.tick()
        for n in m.LEGS:
            node._on_state("k", m.LegState(leg=n, status="ok", targets_seq=tk.seq, joint_rad=tuple(q_down[n])))
        return tk

    held = [tick_answered() for _ in range(100)]  # a second with no fresh command: nothing moves
    assert all(t.mode == "halt" and t.feet == t1.feet and t.body_xyz == t1.body_xyz for t in held)
    assert node.link.mode == "fresh"
    time.sleep(0.02)  # a commander's pace in real time: the command gate runs on the arrival clock
    node._on_velocity(vel, m.VelocityCommand(vx=50.0, gait="trot"))  # a fresh stream: its first ...
    for _ in range(5):
        tick_answered()
    time.sleep(0.02)  # a commander's pace in real time: the command gate runs on the arrival clock
    node._on_velocity(vel, m.VelocityCommand(vx=50.0, gait="trot"))  # ... and second message
    assert node.link.mode == "ok"
    moving = []
    for _ in range(100):
        if node.ticks % 5 == 0:
            time.sleep(0.02)  # a commander's pace in real time: the command gate runs on the arrival clock
            node._on_velocity(vel, m.VelocityCommand(vx=50.0, gait="trot"))
        moving.append(tick_answered())
    assert moving[-1].mode == "walk" and moving[-1].velocity[0] > 0


# --- the leg node and the bridge on a bus (one process) ----------------------------------------


def test_a_leg_node_that_loses_its_targets_puts_the_foot_down_and_says_where_it_is(robot, endpoint, sessions):

    s = sessions(BusOptions(listen=[endpoint]))
    _, rec = observe(sessions, endpoint, retry_s=5)
    node = LegNode(s, robot, "fl")
    try:
        up = robot.stance_foot_mm + LIFT
        contact = {n: n != "fl" for n in m.LEGS}
        node.handle_targets(foot_targets(feet(robot), seq=0))  # standing: the ground under fl
        for i in range(1, 6):
            node.handle_targets(foot_targets(feet(robot, up), seq=i, contact=contact))
        assert wait_until(lambda: rec.events("planner_lost"), 5), "no planner_lost"
        ev = rec.events("planner_lost")
        assert len(ev) == 1 and ev[0].source == "leg/fl" and ev[0].level == "error"
        k = robot.legs["fl"]
        ground = robot.stance_foot_mm[2]
        assert wait_until(lambda: any(abs(k.forward(np.asarray(c.joint_rad))[2] - ground) < 1e-3
                                      for c in rec.msgs(m.LEG_SERVO.of("fl"))), 5), "the foot never came down"
        down = [k.forward(np.asarray(c.joint_rad)) for c in rec.msgs(m.LEG_SERVO.of("fl"))[5:]]
        assert np.allclose(np.array(down)[:, :2], up[:2], atol=1e-3), "straight down"
        assert wait_until(lambda: [x for x in rec.msgs(m.LEG_STATE.of("fl")) if x.status == "planner_lost"
                                   and "holding" in x.reason], 5)
        # late targets (the lost sync) are not followed: no servo command answers them
        node.handle_targets(foot_targets(feet(robot, up), seq=60, contact=contact))
        time.sleep(0.3)
        assert not [c for c in rec.msgs(m.LEG_SERVO.of("fl")) if c.targets_seq == 60]
        assert node.watch.lost
    finally:
        node.close()


def test_the_legs_of_one_process_share_one_watch_and_each_puts_its_foot_down(robot, endpoint, sessions):  # noqa: F811
    # quadarm walk's four leg nodes (LegNodes): one thread polls all four planner watches
    s = sessions(BusOptions(listen=[endpoint]))
    _, rec = observe(sessions, endpoint, retry_s=5)
    before = set(threading.enumerate())
    legs = LegNodes(s, robot, m.LEGS)
    gait = Node(s, "gait-test")  # not the planner's name: the planner is lost by silence, not by its token
    try:
        watches = [t.name for t in set(threading.enumerate()) - before if "watch" in t.name]
        assert watches == ["legs watch"], watches
        up = robot.stance_foot_mm + LIFT
        contact = {n: n != "fl" for n in m.LEGS}
        gait.publish(m.GAIT_TARGETS.key, foot_targets(feet(robot)))  # standing: the ground under every foot
        for _ in range(5):
            gait.publish(m.GAIT_TARGETS.key, foot_targets(feet(robot, up), contact=contact))
        assert wait_until(lambda: len(rec.events("planner_lost")) == 4, 5), rec.events("planner_lost")
        assert sorted(e.source for e in rec.events("planner_lost")) == [f"leg/{n}" for n in m.LEGS]
        k, ground = robot.legs["fl"], robot.stance_foot_mm[2]
        assert wait_until(lambda: any(abs(k.forward(np.asarray(c.joint_rad))[2] - ground) < 1e-3
                                      for c in rec.msgs(m.LEG_SERVO.of("fl"))), 5), "fl never came down"
        assert all(legs[n].watch.lost for n in m.LEGS)
    finally:
        gait.close()
        legs.close()
    assert not [t for t in threading.enumerate() if t.name == "legs watch"], "the watch outlived its legs"


def test_a_bridge_keeps_the_servos_fed_while_its_leg_holds_and_says_when_the_leg_is_gone(robot, endpoint, sessions):

    s = sessions(BusOptions(listen=[endpoint]))
    _, rec = observe(sessions, endpoint, retry_s=5)
    leg = Node(s, "leg/fl")  # the leg node's liveliness token
    bridge = BridgeNode(s, robot, "fl")
    sent = []
    command = bridge.backend.command
    bridge.backend.command = lambda p, q: (sent.append((tuple(p), q)), command(p, q))[1]
    try:
        assert wait_until(lambda: bridge.leg_alive, 5)
        c = m.ServoCommand(seq=41, leg="fl", joint_rad=(0.0, 0.3, 1.1), servo_deg=(90.0, 100.0, 150.0),
                           pulse_us=(1500.0, 1600.0, 2100.0), targets_seq=7)
        s.put(m.LEG_SERVO.of("fl"), m.encode(c))
        # the leg holds (sends nothing): the bridge sends the last command again, well within hold_ms
        assert wait_until(lambda: bridge.fed >= 4, 5)
        assert set(sent) == {(c.pulse_us, 41)}
        assert bridge.feed_s < 0.5 * 0.5  # a quarter of the seed's hold_ms (500 ms)
        leg.close()
        assert wait_until(lambda: [e for e in rec.events("leg_lost") if e.source == "bridge/fl"], 5)
        assert rec.events("leg_lost")[0].level == "error" and rec.events("leg_lost")[0].detail["leg"] == "fl"
        fed = bridge.fed
        time.sleep(0.5)
        assert bridge.fed == fed, "a bridge whose leg node is gone lets the firmware time out"
    finally:
        bridge.close()


def test_a_stalled_process_is_not_a_lost_planner(robot, leg):
    """A loaded machine stalls every thread of a process at once (the planner's too): a poll a
    second late, with the targets coming again right after it, loses nothing."""
    k, w = leg
    q = follow(w, k, robot, 0.0, 1.0)
    assert not w.poll(2.0, q).events  # the watch itself ran a second late
    msg = foot_targets(feet(robot), seq=500)
    assert w.targets(msg, 2.01, q) == (True, [])
    assert not w.poll(2.02, q).events and not w.lost
    # and silence on time is still a loss
    steps = [w.poll(2.02 + i * POLL, q) for i in range(1, 20)]
    assert [e[0] for s in steps for e in s.events] == ["planner_lost"]
