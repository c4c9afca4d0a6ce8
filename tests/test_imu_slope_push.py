"""The physics world's slope and push (sim/): the floor tilted with the robot standing on it
facing uphill, and `quadarm sim push`, which only a world node hears."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core import messages as m
from core.bus import BusOptions, Node, open_session
from quadarm.cli import main
from sim.node import WorldNode
from sim.world import World
from tests.test_bus import wait_until


def _stand(world: World, seconds: float) -> None:
    for _ in range(int(round(seconds * 100))):
        world.step(0.01)


@pytest.mark.parametrize("slope_yaw_deg, axis, sign", [(0.0, 1, -1.0), (90.0, 0, 1.0)])
def test_on_a_tilted_floor_the_robot_stands_on_its_four_feet_tilted_with_it(robot, slope_yaw_deg, axis, sign):
    w = World(robot, slope_rad=math.radians(10), slope_yaw_rad=math.radians(slope_yaw_deg))
    _stand(w, 1.0)
    tr = w.state()
    rpy = np.degrees(tr.body_rpy_rad)
    # uphill ahead: the nose up (a negative pitch); uphill to the left: rolled right (a positive roll)
    assert rpy[axis] == pytest.approx(sign * 10.0, abs=0.5), rpy
    assert abs(rpy[1 - axis]) < 0.5 and all(f.contact for f in tr.feet.values()) and not tr.other_contact


def test_a_slope_steeper_than_45_degrees_is_refused(robot):
    with pytest.raises(ValueError, match="under 45 degrees"):
        World(robot, slope_rad=math.radians(50))


def test_sim_push_reaches_the_world_node_which_pushes_the_body_and_says_so(robot, endpoint, capsys):
    session = open_session(BusOptions(listen=[endpoint]))
    world = World(robot)
    node = WorldNode(session, robot, world)
    events: list[m.Event] = []
    watcher = Node(session, "watcher")
    watcher.subscribe(m.EVENTS, lambda k, e: events.append(e), direct=True)
    try:
        assert main(["sim", "push", "--force", "0,3,0", "--duration", "0.2", "--mode", "client", "--connect", endpoint]) == 0
        assert "pushed the body" in capsys.readouterr().out
        wait_until(lambda: any(e.kind == "push" for e in events), 2.0)
        for _ in range(20):  # the world's node steps on targets; here the test steps it
            world.step(0.01)
        assert world.state().body_vel_mm_s[1] > 5.0  # pushed to the left
    finally:
        watcher.close()
        node.close()
        session.close()


def test_sim_push_with_no_world_on_the_bus_says_nothing_heard_it_and_fails(endpoint, capsys):
    session = open_session(BusOptions(listen=[endpoint]))  # a bus with a robot's other nodes, but no world
    other = Node(session, "planner")
    try:
        assert main(["sim", "push", "--force", "1,0,0", "--mode", "client", "--connect", endpoint]) == 2
        assert "nothing heard the push" in capsys.readouterr().err
    finally:
        other.close()
        session.close()


def test_standing_on_a_slope_the_imu_levels_the_body_on_the_stance_the_planner_plans_for_it(tmp_path):
    """Standing on 10 degrees uphill: the planner steps to the slope's stance (the rear feet
    forward, the front ones out, the body lower and uphill) and the level body takes the slope
    off to within 2 degrees after 2 s; every target passes the leg nodes' checks (no refusal,
    no clamp) and nothing but a foot touches the floor."""
    from gait.planner import Command, Planner
    from gait.node import targets_message
    from leg.node import LegDecider
    from sim.walking import BodyImu, drive_tick
    from tests.test_imu_physics import robot_with

    robot = robot_with(tmp_path, 'leg = "rr"\n')
    pitch, height = {}, {}
    for imu in (False, True):
        planner = Planner(robot)
        world = World(robot, slope_rad=math.radians(10))
        deciders = {n: LegDecider(robot, n) for n in m.LEGS}
        body = BodyImu(robot.spec.imu, planner)
        st, statuses, other = planner.initial_state("trot"), set(), False
        for i in range(200):  # 2 s
            cmd = body.command(Command(gait="stand")) if imu else Command(gait="stand")
            st, tk = planner.step(st, cmd, 0.01)
            msg = targets_message(tk)
            msg.seq, msg.stamp_ns = i, i + 1
            statuses |= set(drive_tick(world, deciders, msg).values())
            world.step(0.01)
            body.tick(world.take_imu(), st, 0.01)
            other |= bool(world.state().other_contact)
        rpy = np.degrees(world.state().body_rpy_rad)
        pitch[imu], height[imu], roll = rpy[1], st.height, rpy[0]
        assert statuses == {"ok"} and not other, (imu, statuses, other)
    assert pitch[False] == pytest.approx(-10.0, abs=0.3)
    assert st.stance is not None and st.stance.level[1] > math.radians(7) and height[True] < height[False]
    assert abs(pitch[True]) < 2.0 and abs(roll) < 2.0, (pitch, roll)  # was 8.7: as far as the flat stance reached


def test_crawling_up_a_slope_the_mass_centre_is_kept_over_the_support_gravity_projects_it_to(tmp_path):
    """Crawling up 10 degrees at half the flat ground's speed: with the IMU the planner moves the
    body uphill by as much as gravity projects the mass centre downhill, and the crawl keeps its
    static margin and makes its speed (without it, it slips back); no target refused."""
    from gait.planner import Command, Planner
    from sim import walking
    from tests.test_imu_physics import robot_with

    robot = robot_with(tmp_path, 'leg = "rr"\n')
    planner = Planner(robot)
    half = 0.5 * 500 * planner.scale_for(planner.gaits["crawl"], np.array([500.0, 0, 0]), robot.stance_height_mm)
    runs = {imu: walking.walk(robot, Command(gait="crawl", vx=half), settle_s=2.0, measure_s=3.0, imu=imu,
                              slope_rad=math.radians(10)) for imu in (False, True)}
    mt = {imu: walking.metrics(run) for imu, run in runs.items()}
    assert set(runs[True].statuses) == {"ok"}, runs[True].statuses
    assert mt[True]["margin_ok"] == 1.0 and mt[False]["margin_ok"] < 0.9, (mt[True]["margin_ok"], mt[False]["margin_ok"])
    assert mt[True]["speed_ratio"] > mt[False]["speed_ratio"] + 0.15, (mt[True]["speed_ratio"], mt[False]["speed_ratio"])



def test_a_walk_started_before_the_body_was_level_goes_on_levelling_as_far_as_its_stance_allows(tmp_path):
    """Crawling up 10 degrees at half speed, the command 1.5 s after the start (the level body
    had taken about 2 of the 10 degrees off by then): walking, the level goes on integrating
    (more slowly), so over the last 3 s the body is as level as the walking stance is planned
    for (its level, from `Planner.stance_for`), give or take the steps' sway; no target refused
    or clamped. (It kept the level it stood with: about 9 degrees of pitch all the way.)"""
    from gait.planner import Command, Planner
    from sim import walking
    from tests.test_imu_physics import robot_with

    robot = robot_with(tmp_path, 'leg = "rr"\n')
    p = Planner(robot)
    half = 0.5 * 500 * p.scale_for(p.gaits["crawl"], np.array([500.0, 0, 0]), robot.stance_height_mm)
    level = p.stance_for((0.0, -math.radians(10)), p.gaits["crawl"], p.stance_velocity(half, 0.0)).level
    assert math.radians(3) < level[1] < math.radians(10), level
    run = walking.walk(robot, Command(gait="crawl", vx=half), settle_s=1.5, measure_s=4.0, imu=True,
                       slope_rad=math.radians(10), max_ramp_s=3.0, require_steady=False)
    assert set(run.statuses) == {"ok"}, run.statuses
    pitch = np.degrees(np.abs(run.body_rpy[-300:, 1])).mean()
    assert pitch < 10.0 - math.degrees(level[1]) + 1.0, (pitch, math.degrees(level[1]))

def test_walk_on_a_slope_in_the_physics_world_stands_on_it_and_levels_through_the_bus(tmp_path, free_port):
    """`quadarm walk --world mujoco --slope-deg 10` with an [imu]: the world's floor is tilted and
    the planner node, hearing quadarm/attitude, steps to the slope's stance and levels the body."""
    from gait.planner import Command
    from quadarm.launch import walk
    from tests.test_imu_physics import robot_with

    robot = robot_with(tmp_path, 'leg = "rr"\n')
    states: list[m.SimState] = []

    def on_start(session):
        node = Node(session, "test-listener")
        node.subscribe(m.SIM_STATE, lambda k, s: states.append(s), direct=True)

    summary = walk(robot, Command(gait="stand"), duration_s=8.0, bus=BusOptions(listen=[f"tcp/127.0.0.1:{free_port}"]),
                   progress=False, world="mujoco", slope_rad=math.radians(10), on_start=on_start)
    assert len(states) > 100 and summary is not None
    pitch = math.degrees(states[-1].body_rpy_rad[1])
    assert -5.0 < pitch < 1.0, pitch  # -10 on the slope; the flat stance levelled it by about 1.4 (the figure: the test above)
    assert all(getattr(s.foot_contact, n) for s in states[-20:] for n in m.LEGS) and not states[-1].other_contact


def test_a_push_from_the_side_turns_a_trot_that_the_held_heading_turns_back(tmp_path):
    from gait.planner import Command
    from tests.test_imu_physics import robot_with

    robot = robot_with(tmp_path, 'leg = "rr"\n')
    cmd, push = Command(gait="trot", vx=70.0), ((0.0, 3.0, 0.0), 0.2, 2.0)
    blind, held = (walking_metrics(robot, cmd, push, imu) for imu in (False, True))
    assert blind["yaw_drift_mean_deg"] > 2.0  # the same run's baseline: the push turned it for good
    assert abs(held["yaw_drift_mean_deg"]) < 1.0, held["yaw_drift_mean_deg"]


def walking_metrics(robot, cmd, push, imu: bool) -> dict:
    from sim import walking

    return walking.metrics(walking.walk(robot, cmd, measure_s=4.0, imu=imu, push=push))


def _true_tilt_deg(run) -> np.ndarray:
    r, p = run.body_rpy[:, 0], run.body_rpy[:, 1]
    return np.degrees(np.arccos(np.cos(r) * np.cos(p)))


@pytest.mark.parametrize("force, duration", [((0.0, 20.0, 20.0), 0.1),  # thrown over
                                             ((0.0, 40.0, 0.0), 0.2)])  # rolled over, the IMU at both its rails
def test_a_trot_thrown_over_says_fallen_and_drives_its_servos_no_more(tmp_path, force, duration):
    """In a walk with the IMU, as on the bus: an attitude past the fall limit halts the planner
    and relaxes the servos, near when the true tilt crosses the limit (the estimate may lead it).
    Rolling over, the body turns faster than the gyro's 500 deg/s and the shove is past the
    accelerometer's 4 g: the saturated samples are motion, believed, and the fall is seen."""
    from gait.planner import Command
    from sim import walking
    from tests.test_imu_physics import robot_with

    robot = robot_with(tmp_path, 'leg = "rr"\n')
    run = walking.walk(robot, Command(gait="trot", vx=70.0), measure_s=2.0, imu=True, push=(force, duration, 1.5))
    tilt = _true_tilt_deg(run)
    crossed = int(np.flatnonzero(tilt > robot.spec.imu.fall_tilt_deg)[0])
    assert run.fallen_tick is not None
    assert -0.03 <= run.t[run.fallen_tick] - run.t[crossed] <= 0.1, (run.t[run.fallen_tick], run.t[crossed])
    # every leg's command before the fall, none after it (the bridges ignore them while relaxed)
    assert sum(run.statuses.values()) == 4 * (run.fallen_tick + 1)


@pytest.mark.parametrize("held_heading", [True, False])
def test_a_shove_that_sends_the_trot_hopping_sideways_is_no_fall(tmp_path, held_heading):
    """25 N from the left for 0.2 s: the body hops and slides metres sideways, tilted 20 degrees
    at most. Off the floor the accelerometer measures less than gravity, on it the floor's
    friction as well: neither says which way is down, and the filter turns with the gyro alone
    then. No fall (without the held heading, the walk's path is the blind one's)."""
    from gait.planner import Command
    from sim import walking
    from tests.test_imu_physics import robot_with

    robot = robot_with(tmp_path, 'leg = "rr"\n' + ("" if held_heading else "heading_kp_per_s = 0\n"))
    run = walking.walk(robot, Command(gait="trot", vx=70.0), measure_s=3.0, imu=True, push=((0.0, 25.0, 0.0), 0.2, 2.0))
    pushed = run.walk_start + int(round(2.0 / run.dt_s))
    assert np.linalg.norm(run.body_xyz[-1, :2] - run.body_xyz[pushed, :2]) > 3000.0  # it went
    assert _true_tilt_deg(run).max() < 30.0 and run.t[-1] - run.t[pushed] > 1.5
    assert run.fallen_tick is None, run.t[run.fallen_tick] - run.t[pushed]
