"""The robot in the physics world (sim/): the generated model against the leg's kinematics,
the servo model against the servo map, standing, each gait walking, and broken gaits that the
same walking check must catch."""

from __future__ import annotations

import math
from dataclasses import replace

import mujoco
import numpy as np
import pytest

from gait.planner import Command, Planner
from core.spec import JOINTS
from leg.node import LegDecider
from core.spec import DEFAULT_ROBOT, DescriptionError
from core.messages import LEGS
from gait.robot import Robot
from sim import walking
from sim.model import SimParams, build, leg_masses_kg, start_height_mm, to_mjcf
from sim.world import World

from tests.conftest import SIGNS_AND_OFFSETS, robot_variant

MEASURE_S = 5.0  # the gait tests' window; the benchmark measures 10 s


@pytest.fixture(scope="module")
def params(robot) -> SimParams:
    return SimParams.from_robot(robot)


@pytest.fixture(scope="module")
def other_robot(tmp_path_factory):
    """The seed with joint signs, a constant offset and a longer upper link: the model must
    follow the description, not the seed's numbers."""
    return robot_variant(tmp_path_factory.mktemp("robot"), SIGNS_AND_OFFSETS + (("a4_mm = 43.05", "a4_mm = 50.0"),))


# --- the model ----------------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["seed", "signs, offsets, other link"])
def test_model_feet_equal_the_leg_forward_kinematics(which, robot, other_robot):
    robot = robot if which == "seed" else other_robot
    model = build(robot)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(11)
    for _ in range(20):
        q = {n: rng.uniform(robot.legs[n].lo, robot.legs[n].hi) for n in LEGS}
        for n in LEGS:
            for i, j in enumerate(JOINTS):
                data.joint(f"{n}_{j}").qpos[0] = q[n][i]
        mujoco.mj_kinematics(model, data)
        R = data.body("body").xmat.reshape(3, 3)
        for n in LEGS:
            got = (data.site(f"{n}_foot").xpos - data.body("body").xpos) @ R * 1e3
            want = robot.mounts[n].to_body(robot.legs[n].forward(q[n]))
            assert np.abs(got - want).max() < 1e-6, (n, q[n])


def test_model_limits_masses_and_servos_come_from_the_description(robot, params):
    model = build(robot, params)
    for n in LEGS:
        k = robot.legs[n]
        for i, j in enumerate(JOINTS):
            jid = model.joint(f"{n}_{j}").id
            np.testing.assert_allclose(model.jnt_range[jid], [k.lo[i], k.hi[i]], atol=1e-12)
            a = model.actuator(f"{n}_{j}")
            np.testing.assert_allclose(a.forcerange, [-params.servo.stall_torque_nm, params.servo.stall_torque_nm])
            assert a.gainprm[0] == pytest.approx(params.servo.kp_nm_per_rad)
            assert model.dof_damping[model.jnt_dofadr[jid]] == pytest.approx(params.servo.stall_torque_nm / k.rated_speed)
    assert model.body("body").subtreemass == pytest.approx(robot.body.mass_kg)
    assert leg_masses_kg(robot, params.servo) > 0
    assert model.opt.timestep == params.physics.timestep_s


def test_model_weighs_the_described_mass_with_a_link_before_the_first_joint(tmp_path):
    """A leg whose chain starts with a fixed link (a standoff under its first servo): that link
    is a capsule with mass too, and the body carries the rest, not more."""
    robot = robot_variant(tmp_path, (('["rot_z", "t1"], ["trans_z", "a1"]', '["trans_z", 10.0], ["rot_z", "t1"], ["trans_z", "a1"]'),))
    assert build(robot).body("body").subtreemass == pytest.approx(robot.body.mass_kg)


def test_model_refuses_a_body_lighter_than_its_legs(robot, params):
    heavy = replace(params, servo=replace(params.servo, servo_mass_kg=0.05))
    with pytest.raises(DescriptionError, match="must exceed the four legs"):
        to_mjcf(robot, heavy)


def test_servo_model_table_is_required(tmp_path):
    text = DEFAULT_ROBOT.read_text()
    start = text.index("[leg.servo_model]")
    end = text.index("[[leg.joints]]")
    path = tmp_path / "robot.toml"
    path.write_text(text[:start] + text[end:])
    with pytest.raises(DescriptionError, match=r"needs a \[leg.servo_model\]"):
        SimParams.from_robot(Robot.load(path))


@pytest.mark.parametrize("old,new,match", [
    ("friction = 0.8 ", "friction = -0.8 ", "friction must be positive"),
    ("timestep_s = 0.001 ", "", "missing number 'timestep_s'"),
    ("noslip_iterations = 3 ", "noslip_iterations = 2.5 ", "noslip_iterations must be a whole number"),
    ("kp_nm_per_rad = 2.0 ", "kp_nm_per_rad = 0.0 ", "kp_nm_per_rad must be positive"),
    ("armature_kg_m2 = 2e-4 ", "armature_kg_m2 = -2e-4 ", "armature_kg_m2 must not be negative"),
], ids=["negative friction", "no timestep", "fractional noslip", "zero kp", "negative armature"])
def test_bad_physics_values_are_refused_with_the_key(old, new, match, tmp_path):
    with pytest.raises(DescriptionError, match=match):  # on loading: every part refuses the description alike
        robot_variant(tmp_path, ((old, new),))


def test_pulses_become_joint_angles_through_the_servo_map_at_the_rated_speed(robot):
    w = World(robot)
    k = robot.legs["fl"]
    q_goal = w.q0["fl"] + np.radians([20.0, -15.0, 10.0])
    assert w.servos["fl"].command(k.pulse_us(q_goal), 0)
    ahead = np.array([0.0, 0.01, 1.0])
    q = w.servos["fl"].joint_targets(ahead)
    np.testing.assert_allclose(q[0], w.q0["fl"], atol=1e-9)  # no time, no motion
    step = k.rated_speed * 0.01
    np.testing.assert_allclose(q[1], w.q0["fl"] + np.clip(q_goal - w.q0["fl"], -step, step), atol=1e-9)
    np.testing.assert_allclose(q[2], q_goal, atol=1e-9)  # reached within a second
    # a pulse beyond the servo's range is clamped as the bridge clamps it; garbage is refused
    assert w.servos["fl"].command([3000.0, 1500.0, 1500.0], 1)
    assert w.servos["fl"].joint_targets(np.array([5.0]))[0, 0] == pytest.approx(k.hi[0])
    assert not w.servos["fl"].command([math.nan, 1500.0, 1500.0], 2)
    assert w.servos["fl"].acked_seq == 1


def test_the_world_steps_whole_physics_steps_on_the_planners_clock(robot, params):
    """A tick that is not a whole number of physics steps is refused, not rounded: at 1.5 ms a
    10 ms tick would run 10.5 ms of simulated time (at 0.7 ms, 9.8 ms)."""
    from quadarm import launch

    w = World(robot, replace(params, physics=replace(params.physics, timestep_s=0.0015)))
    with pytest.raises(ValueError, match="not a whole number"):
        w.step(0.01)
    assert w.time_s == 0.0 and w.steps == 0
    w.step(0.003)
    assert w.steps == 2 and w.time_s == pytest.approx(0.003)
    # and a walk in the world at a planner rate the physics step does not divide is refused
    # before anything starts
    with pytest.raises(ValueError, match="not a whole number"):
        launch.walk(robot, Command(gait="trot", vx=40.0), 1.0, rate_hz=70.0, world="mujoco", progress=False)


def test_a_png_is_the_end_of_the_walk_and_a_long_gif_says_it_was_cut(robot, params, tmp_path):
    """The frame recorder stops keeping frames at max_frames (the GIF's first seconds); the PNG
    is still the world's last state, not the last kept frame."""
    from sim.video import FrameRecorder

    w = World(robot, params)
    frames = FrameRecorder(fps=100.0, max_frames=2)
    for _ in range(30):
        w.step(0.01)
        frames.capture(w)
    assert len(frames.frames) == 2 and frames.cut_at_s == pytest.approx(0.02)
    frames.write(tmp_path / "end.png", width=64, height=48)
    assert len(frames.frames) == 1 and frames.frames[0][0] == pytest.approx(w.time_s)
    np.testing.assert_array_equal(frames.frames[0][1], w.data.qpos)
    short = FrameRecorder(fps=100.0)
    short.capture(w)
    assert short.cut_at_s is None


# --- standing -----------------------------------------------------------------------------------


def test_standing_settles_and_stays(robot, params):
    """5 s in the world under the planner's stand command: after 0.5 s the body's height moves
    less than 2 mm and it drifts less than 1 mm; it stands at the planned height."""
    planner = Planner(robot)
    world = World(robot, params)
    deciders = {n: LegDecider(robot, n) for n in LEGS}
    st = planner.initial_state("trot")
    from gait.node import targets_message

    xyz = []
    dt = 1.0 / planner.rate_hz
    for i in range(int(round(5.0 / dt))):
        st, tk = planner.step(st, Command(gait="stand"), dt)
        msg = targets_message(tk)
        msg.seq = i
        walking.drive_tick(world, deciders, msg)
        world.step(dt)
        xyz.append(world.state().body_xyz_mm)
    xyz = np.array(xyz)[int(0.5 / dt):]
    assert np.ptp(xyz[:, 2]) < 2.0
    assert np.linalg.norm(xyz[:, :2] - xyz[0, :2], axis=1).max() < 1.0
    assert abs(xyz[-1, 2] - start_height_mm(robot, params)) < 3.0
    truth = world.state()
    assert all(f.contact for f in truth.feet.values())
    assert not truth.other_contact


# --- walking ------------------------------------------------------------------------------------

GAITS = {
    "crawl": Command(gait="crawl", vx=40.0),
    "trot": Command(gait="trot", vx=80.0),
    "turn in place": Command(gait="trot", yaw_rate=0.2),
    "sideways": Command(gait="trot", vy=20.0),
}


@pytest.mark.parametrize("name", list(GAITS))
def test_each_gait_walks(name, robot, params):
    run = walking.walk(robot, GAITS[name], measure_s=MEASURE_S, params=params)
    mt = walking.metrics(run)
    assert walking.failures(mt, start_height_mm(robot, params)) == []
    assert 0.8 <= mt["speed_ratio"] <= 1.15
    assert run.statuses.get("ok", 0) == 4 * len(run.t)  # every command passed the leg nodes' checks
    if name == "crawl":
        # statically stable at every tick, measured: the real mass centre over the real feet
        assert mt["margin_ok"] == 1.0 and mt["margin_min_mm"] > 0
        # and the planner's margin is what the physics measures, within 5 mm
        assert mt["margin_err_mm"] < 5.0
    # the planner assumes no slip at all: the stance feet slip less than 5% of their travel
    assert mt["slip"] < 0.05


def _exact_run(command: Command, vel, n: int = 300, window=(100, 300)) -> walking.Run:
    """A made-up run whose body moves exactly at vel (body frame vx, vy mm/s, yaw rate rad/s)
    from its first tick on, as `walking.walk` records it: row i is the state after tick i."""
    dt = 0.01
    t = dt * np.arange(1, n + 1)
    yaw = vel[2] * t
    body = np.zeros((n, 3))
    if abs(vel[2]) < 1e-12:
        body[:, 0], body[:, 1] = vel[0] * t, vel[1] * t
    body[:, 2] = 75.0
    z = np.zeros((n, 4))
    return walking.Run(command, dt, 0.6, window, t, body, np.stack([0 * t, 0 * t, yaw], 1), np.zeros((n, 3)), body.copy(),
                       np.tile(np.asarray(vel, dtype=float), (n, 1)), np.ones((n, 4), bool), np.ones((n, 4), bool), z, z + 1.0,
                       np.zeros(n), np.zeros(n), np.zeros(n), np.zeros((n, 4, 3), bool), np.zeros(n, bool), wall_s=1.0)


@pytest.mark.parametrize("vel", [(50.0, 0.0, 0.0), (0.0, 20.0, 0.0), (0.0, 0.0, 0.2)], ids=["forward", "sideways", "turn"])
def test_a_body_moving_exactly_as_planned_has_speed_ratio_one(vel):
    """The window's ticks are measured from the state before its first tick to the state after
    its last (it measured one tick short: 0.1% low over 10 s, 0.2% over the tests' 5 s)."""
    cmd = Command(gait="trot", vx=vel[0], vy=vel[1], yaw_rate=vel[2])
    mt = walking.metrics(_exact_run(cmd, vel))
    assert mt["speed_ratio"] == pytest.approx(1.0, abs=1e-12)
    assert mt["window_s"] == pytest.approx(2.0)


def _broken_trot(robot, **changes) -> Planner:
    p = Planner(robot)
    gait_changes = {k: v for k, v in changes.items() if k != "step_height"}
    if gait_changes:
        p.gaits["trot"] = replace(p.gaits["trot"], **gait_changes)
    if "step_height" in changes:
        p.step_height = changes["step_height"]
    return p


@pytest.mark.parametrize("broken", ["no foot lift", "all legs in phase", "servos too weak"])
def test_broken_gaits_fail_the_same_check(broken, robot, params):
    cmd = GAITS["trot"]
    planner, p = None, params
    if broken == "no foot lift":
        planner = _broken_trot(robot, step_height=0.0)
    elif broken == "all legs in phase":
        planner = _broken_trot(robot, offsets={n: 0.0 for n in LEGS})
    else:
        p = replace(params, servo=replace(params.servo, stall_torque_nm=params.servo.stall_torque_nm / 5))
    run = walking.walk(robot, cmd, measure_s=MEASURE_S, params=p, planner=planner)
    mt = walking.metrics(run)
    assert mt["accepted"] > 0  # the planner did walk it: the physics is what catches it
    assert walking.failures(mt, start_height_mm(robot, params)) != []


def test_runs_are_deterministic(robot, params):
    a = walking.walk(robot, GAITS["trot"], settle_s=0.3, measure_s=0.5, params=params)
    b = walking.walk(robot, GAITS["trot"], settle_s=0.3, measure_s=0.5, params=params)
    np.testing.assert_array_equal(a.body_xyz, b.body_xyz)


def test_sideways_walks_the_accepted_speed(robot, params):
    """Walking sideways the stance feet creep in the walking direction: planned as commanded,
    the body went 1.05-1.06 of the way; the trot's calibrated ``sideways_stride`` (the
    description's) brings it within 5 %."""
    run = walking.walk(robot, GAITS["sideways"], measure_s=3.0, params=params)
    mt = walking.metrics(run)
    assert mt["accepted"] == pytest.approx(20.0)  # what the planner says it walks is the command
    assert 0.95 <= mt["speed_ratio"] <= 1.05
