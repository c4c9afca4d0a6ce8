"""quadarm/attitude (gait/attitude.py, x-io's Fusion through imufusion): from samples of a sensor
held at known attitudes, turned at known rates, with noise and a gyro offset, and from the
physics world's IMU beside its ground truth; the node on the bus."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core import messages as m
from core.bus import BusOptions, Node, open_session
from core.spec import ImuSpec
from core.transforms import rpy_rotation
from gait.attitude import REJECTION_TIMEOUT_S, AttitudeEstimator, AttitudeNode
from sim.world import World
from tests.test_bus import wait_until
from tests.test_imu_physics import robot_with

G = 9.80665
SPEC = ImuSpec(leg="fl", rate_hz=100)


def sample(R: np.ndarray, gyro=(0.0, 0.0, 0.0), t_ms: int = 0, accel_extra=(0.0, 0.0, 0.0)) -> m.Imu:
    """What a still IMU measures with the body at R (world from body): the reaction to gravity,
    in the body's axes."""
    accel = R.T @ np.array([0.0, 0.0, G]) + accel_extra
    return m.Imu(leg="fl", status="ok", accel=tuple(map(float, accel)), gyro=tuple(map(float, gyro)), sample_ms=t_ms)


def run(est: AttitudeEstimator, samples) -> m.Attitude:
    att = None
    for s in samples:
        att = est.update(s) or att
    return att


@pytest.mark.parametrize("roll_deg, pitch_deg", [(0, 0), (20, 0), (0, -30), (15, 25)])
def test_a_still_body_is_found_at_its_roll_and_pitch(roll_deg, pitch_deg):
    R = rpy_rotation(math.radians(roll_deg), math.radians(pitch_deg), 0.0)
    att = run(AttitudeEstimator(SPEC), (sample(R, t_ms=10 * i) for i in range(400)))
    assert math.degrees(att.roll) == pytest.approx(roll_deg, abs=0.5)
    assert math.degrees(att.pitch) == pytest.approx(pitch_deg, abs=0.5)
    assert math.degrees(att.tilt) == pytest.approx(math.degrees(math.acos(R[2, 2])), abs=0.5)
    assert not att.starting


def test_a_turn_about_the_vertical_is_integrated_into_yaw_and_the_rate_is_reported():
    est = AttitudeEstimator(SPEC)
    run(est, (sample(np.eye(3), t_ms=10 * i) for i in range(400)))  # settle
    rate = math.radians(30.0)
    att = None
    for i in range(300):  # 3 s at 30 deg/s: 90 degrees
        R = rpy_rotation(0.0, 0.0, rate * (i + 1) * 0.01)
        att = est.update(sample(R, gyro=(0.0, 0.0, rate), t_ms=4000 + 10 * i))
    assert math.degrees(att.yaw) == pytest.approx(90.0, abs=1.0)
    assert att.rate[2] == pytest.approx(rate, abs=1e-3)
    assert abs(att.roll) < math.radians(0.5) and abs(att.pitch) < math.radians(0.5)


def test_upside_down_is_a_tilt_of_pi_and_samples_that_are_not_ok_do_not_move_it():
    R = rpy_rotation(math.pi, 0.0, 0.0)
    est = AttitudeEstimator(SPEC)
    att = run(est, (sample(R, t_ms=10 * i) for i in range(400)))
    assert math.degrees(att.tilt) == pytest.approx(180.0, abs=1.0)
    n = est.samples
    assert est.update(m.Imu(leg="fl", status="missing", accel=(0.0, 0.0, 0.0), gyro=(9.0, 9.0, 9.0))) is None
    assert est.samples == n


def test_a_gyro_offset_of_a_still_body_is_learnt_so_yaw_stops_drifting():
    offset = math.radians(1.0)  # 1 deg/s: 15 degrees in 15 s if nothing removed it
    rng = np.random.default_rng(1)
    est = AttitudeEstimator(SPEC)
    samples = [sample(np.eye(3), gyro=(0.0, 0.0, offset + rng.normal(0, 0.0007)), t_ms=10 * i,
                      accel_extra=rng.normal(0, 0.033, 3)) for i in range(6000)]
    run(est, samples[:4500])  # 45 s still: Fusion's offset filter has a time constant of seconds
    yaw_then = est.update(samples[4500]).yaw
    att = run(est, samples[4501:])  # the last 15 s
    assert abs(math.degrees(att.yaw - yaw_then)) < 0.5, "the offset was not removed: yaw drifted"
    assert abs(att.rate[2]) < math.radians(0.05)


@settings(max_examples=30, deadline=None)
@given(roll=st.floats(-math.pi, math.pi), pitch=st.floats(-1.5, 1.5), settle_s=st.floats(0.0, 6.0))
def test_a_still_body_the_estimate_disagrees_with_is_followed_once_the_rejection_times_out(roll, pitch, settle_s):
    """Fusion ignores an accelerometer that disagrees with its estimate for at most
    REJECTION_TIMEOUT_S (seconds: the filter is given its sample rate), then follows it again: a
    body lying still at an attitude the gyro never saw it turn to (an estimate gone wrong) is
    more than half-way found 3 s after the timeout, whatever the attitude and however long the
    body stood level before (the filter's start-up over or not)."""
    est = AttitudeEstimator(SPEC)
    n = int(settle_s * 100)
    run(est, (sample(np.eye(3), t_ms=10 * i) for i in range(n)))
    R = rpy_rotation(roll, pitch, 0.0)
    att = run(est, (sample(R, t_ms=10 * (n + i)) for i in range(int((REJECTION_TIMEOUT_S + 3.0) * 100))))
    truth = math.degrees(math.acos(R[2, 2]))
    assert abs(math.degrees(att.tilt) - truth) <= truth / 2 + 1.0, (att, truth)
    assert not att.accel_ignored


ANY_FLOAT = st.one_of(st.floats(-50.0, 50.0), st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([1e30, -1e39, 1e300]))


@settings(max_examples=50, deadline=None)
@given(bad=st.lists(st.tuples(st.tuples(ANY_FLOAT, ANY_FLOAT, ANY_FLOAT), st.tuples(ANY_FLOAT, ANY_FLOAT, ANY_FLOAT)), min_size=1, max_size=8))
def test_the_filter_fed_anything_gives_no_attitude_that_is_not_a_number_and_is_level_again_after_a_gap(bad):
    """The estimator alone (without the check in front of it): a value that is not a number, or a
    rate beyond what the chip measures, moves nothing (not a number, it would stay in the gyro's
    learnt offset for good; a rate beyond float's range turns Fusion's quaternion to NaN); every
    attitude is finite, and after a gap a level still body is found level and not turning."""
    est = AttitudeEstimator(SPEC)
    run(est, (sample(np.eye(3), t_ms=10 * i) for i in range(400)))  # still for longer than the offset filter waits
    for i, (accel, gyro) in enumerate(bad):
        att = est.update(m.Imu(leg="fl", status="ok", accel=accel, gyro=gyro, sample_ms=4000 + 10 * i))
        assert att is None or all(map(math.isfinite, (att.roll, att.pitch, att.yaw, att.tilt, *att.rate))), (att, accel, gyro)
    atts = [est.update(sample(np.eye(3), gyro=(1e-4 * (i % 3), 0.0, 0.0), t_ms=9000 + 10 * i)) for i in range(100)]
    assert all(all(map(math.isfinite, (a.roll, a.pitch, a.yaw, a.tilt, *a.rate))) for a in atts)
    assert atts[-1].tilt < math.radians(2.0) and abs(atts[-1].rate[0]) < 1e-3, atts[-1]


def test_the_estimate_of_the_physics_worlds_imu_matches_its_ground_truth(tmp_path):
    robot = robot_with(tmp_path, 'leg = "fl"\nrpy_deg = [0, 0, 90]\n')
    world = World(robot, imu_seed=3)
    est = AttitudeEstimator(robot.spec.imu)
    from bridge.imu import body_sample

    att = None
    for _ in range(300):
        world.step(0.01)
        for frame in world.take_imu():
            att = est.update(body_sample(robot.spec.imu, "fl", frame)) or att
    truth = world.state().body_rpy_rad
    assert abs(att.roll - truth[0]) < math.radians(0.5) and abs(att.pitch - truth[1]) < math.radians(0.5), (att, truth)


def test_the_node_publishes_an_attitude_per_imu_sample(endpoint):
    session = open_session(BusOptions(listen=[endpoint]))
    got: list[m.Attitude] = []
    lock = threading.Lock()
    listener = Node(session, "test-listener")
    listener.subscribe(m.ATTITUDE, lambda k, a: (lock.acquire(), got.append(a), lock.release()))
    node = AttitudeNode(session, SPEC)
    pub = Node(session, "test-bridge")
    R = rpy_rotation(math.radians(10), 0.0, 0.0)
    try:
        for i in range(50):
            pub.publish(m.IMU.key, sample(R, t_ms=10 * i))
        pub.publish(m.IMU.key, m.Imu(leg="fl", status="lost", accel=(0.0, 0.0, 0.0), gyro=(0.0, 0.0, 0.0)))
        assert wait_until(lambda: len(got) >= 50, 5.0)
        assert len(got) == 50 and [a.sample_ms for a in got] == [10 * i for i in range(50)]
        assert math.degrees(got[-1].roll) == pytest.approx(10.0, abs=1.0)  # the start-up trusts the accelerometer
    finally:
        pub.close()
        node.close()
        listener.close()
        session.close()


def test_walking_in_the_physics_world_records_the_imu_and_the_attitude_beside_the_ground_truth(tmp_path, free_port):
    """`quadarm walk --world mujoco` with an [imu]: quadarm/imu from the world, quadarm/attitude
    from the estimator walk runs, both recorded; the estimate follows the body's true roll and pitch."""
    from mcap.reader import make_reader

    from gait.planner import Command
    from quadarm.launch import walk

    robot = robot_with(tmp_path, 'leg = "fl"\nrpy_deg = [180, 0, 0]\n')
    rec = tmp_path / "walk.mcap"
    walk(robot, Command(gait="trot", vx=60.0), duration_s=3.0, bus=BusOptions(listen=[f"tcp/127.0.0.1:{free_port}"]),
         progress=False, record=str(rec), world="mujoco")
    with open(rec, "rb") as f:
        msgs = [(ch.topic, m.decode(data.data, m.topic_for_key(ch.topic).type)) for _, ch, data in make_reader(f).iter_messages(
            topics=[m.IMU.key, m.ATTITUDE.key, m.SIM_STATE.key])]
    imu = [x for t, x in msgs if t == m.IMU.key]
    att = [x for t, x in msgs if t == m.ATTITUDE.key]
    truth = [x for t, x in msgs if t == m.SIM_STATE.key]
    # (walk closes the nodes one by one: a few samples at the end may find the estimator gone)
    assert len(imu) > 100 and len(att) >= 0.9 * len(imu) and all(x.status == "ok" for x in imu)
    # one IMU sample per 10 ms tick (the world's clock): the state of the tick of the last attitude's sample
    last = att[-1]
    near = min(truth, key=lambda s: abs(last.sample_ms - s.t_s * 1e3))
    assert abs(last.sample_ms - near.t_s * 1e3) <= 10
    assert abs(last.roll - near.body_rpy_rad[0]) < math.radians(2) and abs(last.pitch - near.body_rpy_rad[1]) < math.radians(2), \
        (last, near.body_rpy_rad)
