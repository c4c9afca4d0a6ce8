"""The body's IMU in the physics world (sim/imu.py): MuJoCo's accelerometer and gyro on a site
turned as the description's [imu] says, with its noise and bias, as the firmware's frames, and
on quadarm/imu from the world node through the bridge's own conversion."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from bridge.imu import body_sample
from core import messages as m
from core.bus import BusOptions, Node, open_session
from core.spec import DEFAULT_ROBOT
from gait.robot import Robot
from sim.model import to_mjcf
from sim.node import WorldNode
from sim.world import World
from tests.conftest import foot_targets
from tests.test_bus import wait_until

G = 9.81  # MuJoCo's gravity


def robot_with(tmp_path, table: str, baud: int = 115200) -> Robot:
    """The seed robot with an [imu] table (and a [bridge] baud)."""
    path = tmp_path / "robot.toml"
    text = DEFAULT_ROBOT.read_text()
    assert "baud = 115200" in text
    path.write_text(text.replace("baud = 115200", f"baud = {baud}") + "\n[imu]\n" + table)
    return Robot.load(path)


def standing(robot, seconds: float = 1.0, seed: int = 0):
    w = World(robot, imu_seed=seed)
    for _ in range(int(seconds * 100)):
        w.step(0.01)
    return w, w.take_imu()


def test_without_imu_the_model_has_no_imu_sensors_and_the_world_no_samples(robot):
    assert "imu" not in to_mjcf(robot)
    w = World(robot)
    w.step(0.01)
    assert w.imu_chip is None and w.take_imu() == []


def test_standing_still_the_chip_measures_gravity_in_its_own_axes_and_the_body_frame_sample_is_level(tmp_path):
    exact = 'leg = "rr"\naccel_noise_m_s2 = 0\ngyro_noise_rad_s = 0\n'
    for rpy, chip_axis in (((0, 0, 0), (0, 0, 1)), ((180, 0, 0), (0, 0, -1)), ((0, 90, 0), (-1, 0, 0))):
        robot = robot_with(tmp_path, exact + f"rpy_deg = {list(rpy)}\n")
        _, frames = standing(robot)
        last = frames[-1]
        assert np.allclose(last.accel_m_s2, np.multiply(chip_axis, G), atol=0.05), (rpy, last.accel_m_s2)
        msg = body_sample(robot.spec.imu, "rr", last)
        assert np.allclose(msg.accel, (0, 0, G), atol=0.05) and np.allclose(msg.gyro, 0, atol=0.01), (rpy, msg)


@pytest.mark.parametrize("rate_hz", [100, 250])
def test_samples_come_at_the_rate_of_simulated_time(tmp_path, rate_hz):
    robot = robot_with(tmp_path, f'leg = "fl"\nrate_hz = {rate_hz}\n', baud=250000)  # 250 Hz needs the faster line
    _, frames = standing(robot, 0.5)
    assert len(frames) == rate_hz // 2
    stamps = [f.t_ms for f in frames]
    assert np.allclose(np.diff(stamps), 1000 / rate_hz, atol=1) and [f.count for f in frames] == list(range(1, len(frames) + 1))


def test_noise_and_bias_come_from_the_description_and_a_seed_repeats_them(tmp_path):
    robot = robot_with(tmp_path, 'leg = "fl"\naccel_bias_m_s2 = [0.5, 0, 0]\naccel_noise_m_s2 = 0.2\n'
                                 'gyro_bias_rad_s = [0, 0, -0.05]\ngyro_noise_rad_s = 0.01\n')
    _, a = standing(robot, 2.0, seed=7)
    _, b = standing(robot, 2.0, seed=7)
    _, c = standing(robot, 2.0, seed=8)
    assert a == b and a != c
    acc = np.array([f.accel_m_s2 for f in a[20:]])
    gyr = np.array([f.gyro_rad_s for f in a[20:]])
    assert acc[:, 0].mean() == pytest.approx(0.5, abs=0.05) and acc[:, 0].std() == pytest.approx(0.2, rel=0.2)
    assert gyr[:, 2].mean() == pytest.approx(-0.05, abs=0.003) and gyr[:, 2].std() == pytest.approx(0.01, rel=0.25)
    assert acc[:, 2].mean() == pytest.approx(G, abs=0.05)


def test_the_world_node_publishes_the_samples_of_each_tick_on_quadarm_imu(tmp_path, endpoint):
    robot = robot_with(tmp_path, 'leg = "fl"\nrpy_deg = [180, 0, 0]\n')
    session = open_session(BusOptions(listen=[endpoint]))
    got: list[m.Imu] = []
    lock = threading.Lock()
    listener = Node(session, "test-listener")
    listener.subscribe(m.IMU, lambda k, msg: (lock.acquire(), got.append(msg), lock.release()))
    node = WorldNode(session, robot, World(robot))
    feet = {n: (0.0, 0.0, 0.0) for n in m.LEGS}  # the world steps on each targets message; it does not read them
    pub = Node(session, "test-planner")
    try:
        for i in range(5):  # five planner ticks (no leg nodes: the world waits out each tick)
            pub.publish(m.GAIT_TARGETS.key, foot_targets(feet, seq=i))
        assert wait_until(lambda: node.ticks >= 5 and len(got) >= 5, 10.0), (node.ticks, len(got))
        with lock:
            msgs = list(got)
        assert all(g.status == "ok" and g.leg == "fl" for g in msgs)
        assert [g.count for g in msgs] == list(range(1, len(msgs) + 1))  # one per 10 ms tick, none lost
        assert np.allclose(msgs[-1].accel, (0, 0, G), atol=0.5)  # the chip upside down, the sample the body's
    finally:
        pub.close()
        node.close()
        listener.close()
        session.close()
