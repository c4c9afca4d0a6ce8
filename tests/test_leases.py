"""Command leases (gait.planner, gait.node): a velocity, pose or leg command from the bus holds
for the robot description's ``command_lease_s`` after it arrives, unless repeated; then the
planner comes to a stand within its normal ramp and says so once. Driven tick by tick on the
planner's own clock: the pure planner with arrival times in its commands, and the planner
node with bus messages handed to its handlers between ticks (no bus timing involved)."""

from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest

from core import messages as m
from gait.planner import Command, Planner
from gait.robot import Robot
from tests.test_bus import QUADARM, InProcRobot, observe, sessions, wait_until  # noqa: F401 (a fixture)

FL_UP = (100.0, 10.0, -55.0)  # fl's foot lifted (its base frame, mm): reachable


@pytest.fixture(scope="module")
def planner() -> Planner:
    return Planner(Robot.load())


def run(p: Planner, cmd_at, ticks: int, st=None):
    """Step ticks times; cmd_at(t) is the command at planner time t (after the tick's step)."""
    st = st or p.initial_state("trot")
    dt = 1.0 / p.rate_hz
    out = []
    for _ in range(ticks):
        st, tk = p.step(st, cmd_at(st.t), dt)
        out.append((st, tk))
    return st, out


def expired(out) -> list[tuple[float, dict]]:
    return [(st.t, d) for st, tk in out for kind, _, _, d in tk.events if kind == "command_expired"]


def test_lease_is_read_from_the_description(planner, tmp_path):
    assert planner.command_lease_s == 0.5
    from tests.conftest import robot_variant

    r = robot_variant(tmp_path, [("command_lease_s = 0.5", "command_lease_s = 0.2")])
    assert Planner(r).command_lease_s == 0.2
    with pytest.raises(ValueError, match=r"\[gait\]: command_lease_s must be positive"):
        robot_variant(tmp_path, [("command_lease_s = 0.5", "command_lease_s = 0")])


def test_a_repeated_velocity_holds_and_a_silent_one_lapses_to_a_stand(planner):
    lease, dt = planner.command_lease_s, 1.0 / planner.rate_hz
    stop_repeating = 3.0  # s: the commander goes away
    arrivals = np.arange(0.0, stop_repeating, 0.1)  # repeated at 10 Hz

    def cmd(t):
        last = arrivals[arrivals <= t + 1e-9].max()
        return Command(vx=60.0, gait="trot", velocity_at=float(last))

    st, out = run(planner, cmd, int(8.0 / dt))
    v = np.array([tk.velocity[0] for _, tk in out])
    t = np.array([s.t for s, _ in out])
    assert v[(t > 1.5) & (t < stop_repeating)].min() > 59.0, "a repeated command must hold"
    said = expired(out)
    assert len(said) == 1, said  # said once
    t_said, detail = said[0]
    last = arrivals[-1]
    assert last + lease < t_said <= last + lease + 2 * dt and detail["commands"] == ["velocity"]
    # the normal ramp down (never a jump), to zero within the ramp's time
    assert np.all(np.abs(np.diff(v)) <= planner.max_accel * dt + 1e-9)
    ramp_s = 60.0 / planner.accel_for(planner.gaits["trot"], np.zeros(3), np.array([60.0, 0, 0]))[0]
    assert np.all(v[t > t_said + ramp_s + 2 * dt] == 0.0)
    assert np.all(v[(t > 1.5) & (t < t_said)] > 59.0)  # walking on until the lapse
    # and it comes to a stand: every foot down, the cycle paused
    _, tk = out[-1]
    assert tk.mode == "stand" and all(tk.contact.values())


def test_a_local_command_does_not_lapse(planner):
    _, out = run(planner, lambda t: Command(vx=60.0, gait="trot"), int(4.0 * planner.rate_hz))
    assert not expired(out)
    assert out[-1][1].velocity[0] > 59.0


def test_a_fresh_command_after_a_lapse_is_obeyed_and_its_lapse_said_again(planner):
    dt = 1.0 / planner.rate_hz

    def cmd(t):  # once at 0, then once at 3 s (each lapses)
        return Command(vx=40.0, gait="trot", velocity_at=0.0 if t < 3.0 else 3.0)

    _, out = run(planner, cmd, int(6.0 / dt))
    said = [t for t, _ in expired(out)]
    assert len(said) == 2 and said[0] < 0.6 and 3.5 < said[1] < 3.6, said
    v = {round(s.t, 2): tk.velocity[0] for s, tk in out}
    assert v[3.0] == 0.0 and max(x for t, x in v.items() if 3.0 < t < 3.5) > 0.0  # moving again


def test_a_pose_lapses_back_to_level(planner):
    dt = 1.0 / planner.rate_hz
    hold_until = 1.5

    def cmd(t):  # repeated at 10 Hz until hold_until (pose and stand, as `quadarm pose` sends them)
        at = min(round(t, 1), hold_until)
        return Command(gait="stand", roll=0.1, pitch=-0.1, yaw=0.1, height=60.0, pose_at=at, velocity_at=at)

    _, out = run(planner, cmd, int(4.0 / dt))
    rpy = np.array([tk.body_rpy for _, tk in out])
    t = np.array([s.t for s, _ in out])
    held = (t > 1.0) & (t < hold_until + 0.5)
    k = out[int(1.0 / dt)][0].pose_scale  # the planner scales the pose to what the feet reach
    assert k > 0 and np.allclose(rpy[held, 0], 0.1 * k)  # tilted while the pose held
    assert np.allclose(rpy[-1], 0.0, atol=1e-9)  # then back to level
    assert np.all(np.abs(np.diff(rpy, axis=0)) <= 0.5 * dt + 1e-9)  # at the normal attitude rate
    said = expired(out)
    # the pose's lapse is said; the stand's zero velocity lapsing changes nothing and is not
    assert [d["commands"] for _, d in said] == [["pose"]] and said[0][0] > hold_until + 0.5


def test_a_stop_that_lapses_says_nothing(planner):
    """A commander that goes quiet after its stop (quadarm.teleop.QUIET_AFTER_S): the lapse of a
    command asking for no velocity changes nothing, so no command_expired; a moving one's does."""
    dt = 1.0 / planner.rate_hz
    _, out = run(planner, lambda t: Command(gait="trot", velocity_at=min(round(t, 1), 1.0)), int(3.0 / dt))
    assert expired(out) == []
    _, out = run(planner, lambda t: Command(vx=30.0, gait="trot", velocity_at=min(round(t, 1), 1.0)), int(3.0 / dt))
    assert [d["commands"] for _, d in expired(out)] == [["velocity"]]


def test_a_lifted_leg_whose_command_lapses_goes_back_down(planner):
    dt = 1.0 / planner.rate_hz
    hold_until = 3.0

    def cmd(t):  # repeated at 10 Hz until hold_until
        return Command(gait="stand", leg_target=("fl", FL_UP), leg_at=min(round(t, 1), hold_until))

    st, out = run(planner, cmd, int(7.0 / dt))
    t = np.array([s.t for s, _ in out])
    up = np.array([not tk.contact["fl"] for _, tk in out])
    assert up[(t > 2.0) & (t < hold_until)].all(), "the foot must stay up while the command is repeated"
    assert not up[-1] and st.leg_move is None, "the foot must be back down, the body back over the centre"
    said = expired(out)
    assert len(said) == 1 and hold_until + 0.5 < said[0][0] < hold_until + 0.5 + 2 * dt
    assert said[0][1]["commands"] == ["leg"]
    assert np.all(up[t < said[0][0]][t[t < said[0][0]] > 2.0])  # it went down only after the lapse
    feet = np.array([tk.feet_leg["fl"] for _, tk in out])
    assert np.abs(np.diff(feet, axis=0)).max() < 3.0, "no jump on the way down"


def test_a_leg_command_that_lapses_before_the_foot_leaves_the_ground_does_not_lift_it(planner):
    dt = 1.0 / planner.rate_hz
    _, out = run(planner, lambda t: Command(gait="stand", leg_target=("fl", FL_UP), leg_at=0.0), int(4.0 / dt))
    # the lease (0.5 s) runs out during the body's shift: the foot never leaves the ground
    assert all(tk.contact["fl"] for _, tk in out)
    assert out[-1][0].leg_move is None


# --- the node: arrival times come from the planner's clock -----------------------------------


def test_the_node_stamps_bus_commands_with_the_planner_clock(planner_node):
    node = planner_node
    p = node.planner
    key = m.CMD_VELOCITY.key
    for _ in range(100):  # 1 s: repeated every 10 ticks (10 Hz)
        if node.ticks % 10 == 0:
            time.sleep(0.02)  # a commander's pace in real time: the command gate runs on the arrival clock
            node._on_velocity(key, m.VelocityCommand(vx=50.0, gait="trot"))
            # a stream is taken from its second message (gait.link.CommandGate)
            assert node.cmd.velocity_at == (None if node.ticks == 0 else node.state.t)
        node.tick()
    assert node.cmd.velocity_at == pytest.approx(0.9)
    assert node.last.velocity[0] > 0
    # silence: the lease runs out on the planner's clock, however fast the ticks are called
    ticks = [node.tick() for _ in range(int((p.command_lease_s + 1.5) * p.rate_hz))]
    assert ticks[-1].velocity == (0.0, 0.0, 0.0)


def test_the_node_leg_command_lapses_and_the_gait_comes_back(planner_node):
    node = planner_node
    for _ in range(300):
        if node.ticks % 10 == 0 and node.ticks < 200:
            time.sleep(0.02)  # a commander's pace in real time: the command gate runs on the arrival clock
            node._on_leg(m.CMD_LEG.key, m.LegCommand(leg="fl", target=FL_UP, request_id="x"))
        node.tick()
    assert not node.last.contact.fl
    for _ in range(600):
        node.tick()
    assert node.last.contact.fl and node.leg_target is None
    for _ in range(100):
        if node.ticks % 10 == 0:
            time.sleep(0.02)  # a commander's pace in real time: the command gate runs on the arrival clock
            node._on_velocity(m.CMD_VELOCITY.key, m.VelocityCommand(vx=40.0, gait="trot"))
        node.tick()
    assert node.last.mode == "walk", "after the lapse the planner takes velocity commands again"


def test_leg_move_holds_the_foot_while_it_runs_and_it_goes_down_after(robot, endpoint, sessions):
    """`quadarm leg move ... --leg fl --hold S` repeats its command: the foot stays up while it
    runs; after it exits the lease runs out and the planner puts the foot back down, saying so
    once."""
    with InProcRobot(robot, endpoint, Command(gait="stand")):
        _, rec = observe(sessions, endpoint, retry_s=5)
        r = subprocess.run([str(QUADARM), "leg", "move", *map(str, FL_UP), "--leg", "fl", "--hold", "1.5", "--connect", endpoint],
                           capture_output=True, text=True, timeout=60)
        t_exit = time.monotonic()
        assert r.returncode == 0, r.stderr
        assert "leg fl: ok" in r.stdout and "holding leg fl for 1.5 s" in r.stderr, (r.stdout, r.stderr)
        targets = rec.get(m.GAIT_TARGETS.key)
        up = [x for x in targets if not x.msg.contact.fl]
        assert up and up[-1].t > t_exit - 1.0, "the foot must stay up while the command runs"
        assert wait_until(lambda: any(x.msg.contact.fl and x.t > up[-1].t for x in rec.get(m.GAIT_TARGETS.key)), 10), \
            "the foot never came back down"
        assert wait_until(lambda: rec.events("command_expired"), 5)
        time.sleep(0.5)
        said = rec.events("command_expired")
        assert len(said) == 1 and said[0].detail["commands"] == ["leg"], said
