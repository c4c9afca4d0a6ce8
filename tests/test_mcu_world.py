"""The leg firmware in simavr driving the physics world (`quadarm walk --world mujoco --mcu sim`,
sim/mcu.py): the boards' pulses are the world's servo commands, the world and the boards share
one clock, and the MPU-6050 of the board named in [imu] measures the MuJoCo body's motion, so
that the bridge's quadarm/imu and the estimator's quadarm/attitude follow the physics: on a slope,
and in a push that tips the robot over, after which the relax reaches the firmware (its pulses
stop) and the world's servos go limp."""

from __future__ import annotations

import bisect
import math

import numpy as np
import pytest

from core import messages as m
from gait.attitude import AttitudeNode
from gait.planner import Command
from quadarm.cli import main
from quadarm.launch import leg_backends
from sim.world import World
from tests.test_bus import InProcRobot, wait_until
from tests.test_imu_fall import Heard
from tests.test_imu_physics import robot_with

RATE_HZ = 100  # the [imu] default
GYRO_BIAS_Z = 0.02  # rad/s, the description's: it reaches the firmware's samples
ACCEL_NOISE = 0.033  # m/s^2, the [imu] default
PITCH_TOL_DEG = 1.0  # the estimate against the world's true pitch on the slope, the body at rest for 1 s
MOVING_TOL_DEG = 2.0  # and while the planner levels it
RUN_S = 120.0  # wall-clock patience: the combination may run well below real time on a loaded machine


@pytest.fixture
def combo(tmp_path, endpoint, request):
    """A standing robot: four simulated boards driving the world (the slope of the test's
    param, degrees), the estimator, a listener."""
    robot = robot_with(tmp_path, f'leg = "rr"\nfall_tilt_deg = 55\ngyro_bias_rad_s = [0.0, 0.0, {GYRO_BIAS_Z}]\n')
    world = World(robot, slope_rad=math.radians(request.param))
    with leg_backends(robot, "sim", world=world) as backends, \
            InProcRobot(robot, endpoint, Command(gait="stand"), backends=backends) as bot:
        heard = Heard(bot.session)
        est = AttitudeNode(bot.session, robot.spec.imu)
        try:
            yield bot, backends, heard, est
        finally:
            est.close()
            heard.node.close()
    assert backends.clock.error is None, backends.clock.error


def settled(bot, est, heard, sim_s: float) -> bool:
    """The estimator's start-up is over and the world's clock is past sim_s."""
    return (bot.world.time_s > sim_s and est.last is not None and not est.last.starting
            and bool(heard.copy("states")))


def truth_at(states: list[m.SimState], t_s: float) -> m.SimState:
    i = min(bisect.bisect_left([s.t_s for s in states], t_s), len(states) - 1)
    return states[i]


def at_rest(x: m.SimState) -> bool:
    return np.linalg.norm(x.body_rate_rad_s) < 0.02 and np.linalg.norm(x.body_vel_mm_s) < 2.0


def at_rest_for(states: list[m.SimState], s: float) -> bool:
    """The world's body has been at rest for the last s seconds (the planner done levelling it)."""
    moving = [x.t_s for x in states if not at_rest(x)]
    return bool(states) and states[-1].t_s - max(moving, default=states[0].t_s) >= s


@pytest.mark.parametrize("combo", [10.0], indirect=True)
def test_on_a_slope_the_firmwares_imu_and_the_attitude_follow_the_world(combo):
    bot, backends, heard, est = combo
    assert wait_until(lambda: settled(bot, est, heard, 5.0), RUN_S), f"simulated {bot.world.time_s:.2f} s only"
    assert wait_until(lambda: at_rest_for(heard.copy("states"), 2.0), RUN_S), "the body never stood still for 2 s"
    imu, att, states = heard.copy("imu"), heard.copy("attitude"), heard.copy("states")
    # quadarm/imu is the bridge's, from the firmware's frames: the world publishes none itself
    assert bot.world.take_imu() == [] and {s.leg for s in imu} == {"rr"}
    ok = [s for s in imu if s.status == "ok"]
    assert ok and imu.index(ok[0]) + len(ok) == len(imu), "a sample not ok after the first ok one"
    # the counts advance at the rate, in the boards' simulated time (the firmware's stamps)
    span_s = (ok[-1].sample_ms - ok[0].sample_ms) / 1e3
    assert span_s > 2.0 and (ok[-1].count - ok[0].count) / span_s == pytest.approx(RATE_HZ, rel=0.05)
    assert all(b.count > a.count for a, b in zip(ok, ok[1:]))
    # the description's bias and noise are in them, read while the body is at rest in the world
    # (the planner steps to its slope stance meanwhile): the noise is in the sample-to-sample
    # differences
    def still_at(t_s: float) -> bool:  # the body at rest in the world then
        return t_s > states[0].t_s and at_rest(truth_at(states, t_s))

    def still(s) -> bool:
        return still_at(s.sample_ms / 1e3)

    bias = [s.gyro[2] for s in ok if still(s)]
    assert len(bias) > 50 and np.mean(bias) == pytest.approx(GYRO_BIAS_Z, abs=0.002)
    steps = [b.accel[1] - a.accel[1] for a, b in zip(ok, ok[1:]) if b.count == a.count + 1 and still(a) and still(b)]
    assert len(steps) > 50 and np.std(steps) / math.sqrt(2) == pytest.approx(ACCEL_NOISE, rel=0.3)
    # the boards' clock is the world's: the last sample was taken within the world's last tick
    assert bot.world.time_s - ok[-1].sample_ms / 1e3 < 0.5
    # the attitude's pitch against the world's true pitch at the sample's time (standing on a
    # slope of 10 degrees, uphill ahead: nose up, a negative pitch, until the planner levels it)
    late = [a for a in att if not a.starting and a.sample_ms / 1e3 > states[0].t_s]
    assert len(late) > 50
    errors = [math.degrees(a.pitch - truth_at(states, a.sample_ms / 1e3).body_rpy_rad[1]) for a in late]
    true_pitch = [math.degrees(truth_at(states, a.sample_ms / 1e3).body_rpy_rad[1]) for a in late]
    # the slope tilted the body (before the planner's slope stance levelled it) and nothing tilts
    # it further or the other way
    assert min(math.degrees(x.body_rpy_rad[1]) for x in states) < -7.0 and max(true_pitch) < 0.0
    def settled_at(t_s: float) -> bool:  # at rest for the last second: the estimate has caught up
        return all(still_at(x.t_s) for x in states if t_s - 1.0 <= x.t_s <= t_s) and t_s - 1.0 > states[0].t_s

    rest_errors = [e for a, e in zip(late, errors) if settled_at(a.sample_ms / 1e3)]
    assert len(rest_errors) > 50 and max(map(abs, rest_errors)) < PITCH_TOL_DEG, (max(rest_errors), min(rest_errors))
    assert max(map(abs, errors)) < MOVING_TOL_DEG, (max(errors), min(errors))  # the estimate lags a moving body


@pytest.mark.parametrize("combo", [0.0], indirect=True)
def test_a_push_that_tips_it_over_is_fallen_and_the_relax_stops_the_firmwares_pulses(combo, endpoint, capsys):
    bot, backends, heard, est = combo
    sims, world = backends.sims, bot.world
    assert wait_until(lambda: settled(bot, est, heard, 3.5), RUN_S), f"simulated {world.time_s:.2f} s only"
    assert all(s.pulses(p) for s in sims.values() for p in (5, 6, 3)), "a board is not pulsing"
    assert not any(s.limp for s in world.servos.values()) and bot.planner.fallen is None
    t_push_ms = world.time_s * 1e3
    assert main(["sim", "push", "--force", "0,20,10", "--duration", "0.1", "--mode", "client", "--connect", endpoint]) == 0
    assert "pushed the body" in capsys.readouterr().out
    # the firmware's own samples see it fall: the estimator's tilt, the planner's fallen and relax
    assert wait_until(lambda: any(e.kind == "fallen" for e in heard.copy("events")), RUN_S), "never fallen"
    assert wait_until(lambda: heard.copy("relax"), RUN_S) and [r.relax for r in heard.copy("relax")] == [True]
    # the relax reaches each firmware: every pin stops pulsing (the harness says so) ...
    assert wait_until(lambda: all(len(s.events("stopped", t_push_ms)) == 3 for s in sims.values()), RUN_S), \
        {n: s.events("stopped", t_push_ms) for n, s in sims.items()}
    t_stop_ms = max(e["t_ms"] for s in sims.values() for e in s.events("stopped", t_push_ms))
    # ... and the world's servos, which follow the pulses, go limp
    assert wait_until(lambda: all(s.limp for s in world.servos.values()), RUN_S)
    assert wait_until(lambda: world.time_s * 1e3 > t_stop_ms + 500, RUN_S)
    assert not any(s.pulses(p, t_stop_ms) for s in sims.values() for p in (5, 6, 3)), "pulses after the relax"
    assert all(s.limp for s in world.servos.values())
    tilt = max(s.body_rpy_rad[0] for s in heard.copy("states"))
    assert math.degrees(tilt) > 55.0


def test_the_world_with_real_boards_is_refused(robot):
    with pytest.raises(ValueError, match="not by"):
        with leg_backends(robot, "/dev/null,/dev/null,/dev/null,/dev/null", world=World(robot)):
            pass


def test_quadarm_walk_world_mujoco_mcu_sim_trots_on_the_firmwares_pulses(tmp_path, endpoint):
    """The command itself: the summary says the world ran on the boards' clock, the body moved
    forward in the world, every board measured changing pulses and no line was lost."""
    import subprocess

    from tests.test_bridge_sim import QUADARM

    robot_with(tmp_path, 'leg = "rr"\n')
    r = subprocess.run([str(QUADARM), "walk", "--world", "mujoco", "--mcu", "sim", "--gait", "trot", "--vx", "40",
                        "--duration", "4", "--quiet", "--no-record", "--listen", endpoint, "--robot", str(tmp_path / "robot.toml")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    out = r.stdout
    world = next(ln for ln in out.splitlines() if ln.startswith("world (mujoco)"))
    assert "one clock with the simulated boards" in world and "stopped" not in world, world
    assert float(world.split("the body moved to x ")[1].split()[0]) > 10.0, world  # it walked, on the firmware's pulses
    for n in m.LEGS:
        line = next(ln for ln in out.splitlines() if ln.startswith(f"bridge {n} (serial)"))
        assert "reconnects 0" in line and "crc errors 0" in line and "DRIVING" in line, line
        sim_line = next(ln for ln in out.splitlines() if ln.startswith(f"simulated MCU {n}"))
        assert all(int(c) >= 3 for c in sim_line.split(": ")[1].split(" ")[0].split("/")), sim_line
    assert "serial_lost" not in out and "imu_lost" not in out, out
