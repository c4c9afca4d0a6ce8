"""What the robot does with its IMU beyond falls: IMU data that cannot be believed (not a number,
saturated, stuck, not gravity at rest) is refused by the attitude node, said once as
``imu_bad`` (and ``imu_back``), and the planner walks open loop meanwhile; the held heading
(gait.attitude.HeadingHold) measured in the physics world against the same walk without it."""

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
from gait.attitude import AttitudeEstimator, AttitudeNode, ImuCheck, believed_attitude
from gait.node import GaitNode
from gait.planner import Command
from sim import walking
from tests.test_bus import wait_until
from tests.test_imu_physics import robot_with

G = 9.80665


@pytest.fixture(scope="module")
def imu_robot(tmp_path_factory):
    return robot_with(tmp_path_factory.mktemp("imu"), 'leg = "rr"\n')


class Bus:
    """An attitude node and a planner node (walking without leg nodes, ticked by the test) on one
    session, a bridge's stand-in publishing samples, and the events they say."""

    def __init__(self, robot, endpoint, command: Command):
        self.session = open_session(BusOptions(listen=[endpoint]))
        self.events: list[m.Event] = []
        self.attitudes: list[m.Attitude] = []
        self._lock = threading.Lock()
        self.listener = Node(self.session, "test-listener")
        self.listener.subscribe(m.EVENTS, lambda k, e: self._add(self.events, e), direct=True)
        self.listener.subscribe(m.ATTITUDE, lambda k, a: self._add(self.attitudes, a), direct=True)
        self.attitude = AttitudeNode(self.session, robot.spec.imu)
        self.planner = GaitNode(self.session, robot, command=command, require_legs=False)
        self.bridge = Node(self.session, "test-bridge")
        self.rng = np.random.default_rng(1)
        self.t_ms = 0

    def _add(self, into, x) -> None:
        with self._lock:
            into.append(x)

    def kinds(self) -> list[str]:
        with self._lock:
            return [e.kind for e in self.events if e.kind.startswith("imu_")]

    def samples(self, seconds: float, accel=None, gyro=None) -> None:
        """seconds of 100 Hz samples (a still, level body with the data sheet's noise, unless
        given), one planner tick after each."""
        for _ in range(int(round(seconds * 100))):
            a = accel if accel is not None else (0.0, 0.0, G) + self.rng.normal(0, 0.033, 3)
            g = gyro if gyro is not None else self.rng.normal(0, 0.0007, 3)
            self.sample(a, g)

    def sample(self, accel, gyro) -> None:
        """One sample 10 ms after the last, then one planner tick."""
        self.t_ms += 10
        self.bridge.publish(m.IMU.key, m.Imu(leg="rr", status="ok", accel=tuple(map(float, accel)),
                                             gyro=tuple(map(float, gyro)), sample_ms=self.t_ms))
        self.planner.tick()

    def kinds_of(self, *kinds: str) -> list[str]:
        with self._lock:
            return [e.kind for e in self.events if e.kind in kinds]

    def close(self) -> None:
        for n in (self.bridge, self.planner, self.attitude, self.listener):
            n.close()
        self.session.close()


GYRO_RAIL = math.radians(500.0)  # the firmware's +-500 deg/s

BAD = {
    "saturated": (0.3, dict(accel=(0.0, 0.0, 40.0))),
    "a gyro axis stuck at its rail at rest": (0.3, dict(gyro=(GYRO_RAIL, 0.0, 0.0))),
    "stuck": (1.2, dict(accel=(0.01, -0.02, 9.79), gyro=(0.001, 0.0, -0.001))),
    "gravity far from 9.81 at rest": (0.7, dict(accel=(0.0, 0.0, 5.0))),
}


@pytest.mark.parametrize("what", list(BAD))
def test_unbelievable_imu_data_is_said_once_moves_no_attitude_and_the_planner_walks_open_loop(imu_robot, endpoint, what):
    seconds, bad = BAD[what]
    bus = Bus(imu_robot, endpoint, Command(gait="trot", yaw_rate=0.2))
    try:
        bus.samples(1.5)  # walking a turn while the gyro says the body does not turn: the held heading corrects
        assert bus.planner.heading.on and bus.planner.heading.trim > 0  # turn more
        assert bus.kinds() == []
        bus.samples(seconds, **bad)
        assert wait_until(lambda: bus.kinds() == ["imu_bad"], 2.0), bus.kinds()
        n = len(bus.attitudes)
        bus.samples(0.3, **bad)  # still bad: said once, no attitude, no correction (open loop)
        assert bus.kinds() == ["imu_bad"] and len(bus.attitudes) == n
        assert not bus.planner.heading.on and bus.planner.last.velocity[2] == pytest.approx(0.2, abs=0.02)
        bus.samples(0.7)  # believable again
        assert wait_until(lambda: bus.kinds() == ["imu_bad", "imu_back"], 2.0), bus.kinds()
        assert len(bus.attitudes) > n and bus.planner.heading.on
        assert bus.planner.handler_errors == 0 and bus.attitude.handler_errors == 0
    finally:
        bus.close()


def test_a_sample_that_is_not_a_number_is_dropped_by_the_bus_and_the_planner_walks_open_loop(imu_robot, endpoint):
    bus = Bus(imu_robot, endpoint, Command(gait="trot", yaw_rate=0.2))
    try:
        bus.samples(1.5)
        assert bus.planner.heading.on
        n = len(bus.attitudes)
        bus.samples(0.3, accel=(0.0, float("nan"), G))  # JSON carries NaN as null: not a valid Imu
        with bus._lock:
            malformed = [e for e in bus.events if e.kind == "malformed" and e.source == "attitude"]
        assert malformed and len(bus.attitudes) == n and not bus.planner.heading.on
        bus.samples(0.2)
        assert len(bus.attitudes) > n and bus.planner.heading.on and bus.attitude.handler_errors == 0
    finally:
        bus.close()


def test_a_footfall_spike_and_a_body_that_moves_are_not_refused(imu_robot, endpoint):
    bus = Bus(imu_robot, endpoint, Command(gait="stand"))
    try:
        bus.samples(0.5)
        bus.samples(0.05, accel=(0.0, 0.0, 40.0))  # a hard footfall: 50 ms at the rail
        bus.samples(0.5, gyro=(0.0, 0.0, 0.5))  # turning: the acceleration is not checked against gravity
        bus.samples(0.3)
        assert bus.kinds() == []
    finally:
        bus.close()


def test_a_body_tumbling_faster_than_the_gyro_measures_or_shoved_past_the_accelerometer_s_range_is_believed_and_falls(imu_robot, endpoint):
    """A real chip saturates when the body is thrown about: the rail with the other sensor saying
    the body moves is motion, not a failed sensor. Rolling over at 10 rad/s, the gyro at its 500
    deg/s rail and the accelerometer's gravity turning with the body: believed, and fallen."""
    from core.transforms import rpy_rotation

    bus = Bus(imu_robot, endpoint, Command(gait="trot", vx=50.0))
    try:
        bus.samples(1.5)
        bus.samples(0.3, accel=(0.0, 40.0, 9.0), gyro=(0.3, 0.0, 0.1))  # shoved from the side, turning a little
        assert bus.kinds() == [] and bus.planner.fallen is None
        for i in range(1, 31):  # 0.3 s rolling over at 10 rad/s: 172 degrees
            R = rpy_rotation(0.1 * i, 0.0, 0.0)
            bus.sample(R.T @ np.array([0.0, 0.0, G]), (GYRO_RAIL, 0.0, 0.0))
        assert wait_until(lambda: bus.kinds_of("fallen"), 2.0), bus.events
        assert bus.kinds() == [] and bus.planner.fallen is not None
    finally:
        bus.close()


def test_a_body_found_lying_down_when_the_imu_is_believed_again_has_fallen_at_once(imu_robot, endpoint):
    """While the IMU is not believed its samples move nothing; believed again, the filter starts
    from the accelerometer, which says the body lies on its side: fallen then, not once the
    filter's rejection of an accelerometer that disagrees with it times out (5 s)."""
    bus = Bus(imu_robot, endpoint, Command(gait="trot", vx=50.0))
    try:
        bus.samples(3.5)  # the filter's start-up (3 s) is over: it ignores an accelerometer that disagrees
        bus.samples(0.3, accel=(0.0, 0.0, 40.0))  # at rest, the accelerometer stuck at its rail
        assert wait_until(lambda: bus.kinds() == ["imu_bad"], 2.0), bus.kinds()
        assert bus.planner.fallen is None and not bus.kinds_of("fallen")
        bus.samples(0.8, accel=(0.0, G, 0.0))  # lying still on its left side: believable again after 0.5 s
        assert wait_until(lambda: bus.kinds() == ["imu_bad", "imu_back"] and bus.kinds_of("fallen"), 2.0), bus.events
        assert bus.planner.fallen is not None and "fallen" in bus.planner.command().halt
    finally:
        bus.close()


# --- the held heading, in the physics world (deterministic) -------------------------------------


def test_turning_in_place_achieves_what_was_accepted_with_the_imu_and_over_rotates_without(imu_robot):
    cmd = Command(gait="trot", yaw_rate=0.2)
    blind = walking.metrics(walking.walk(imu_robot, cmd, measure_s=3.0))
    held = walking.metrics(walking.walk(imu_robot, cmd, measure_s=3.0, imu=True))
    assert blind["speed_ratio"] > 1.05  # the same run's baseline: the modelled servos over-rotate
    assert 0.97 <= held["speed_ratio"] <= 1.03, held["speed_ratio"]


def test_a_straight_trot_with_the_imu_holds_its_heading_and_line(imu_robot):
    mt = walking.metrics(walking.walk(imu_robot, Command(gait="trot", vx=100.0), measure_s=4.0, imu=True))
    walked_m = mt["achieved"] * mt["window_s"] / 1e3
    assert abs(mt["yaw_drift_mean_deg"]) <= 0.5 * 4.0 / 10.0  # the 0.5 degrees in 10 s
    assert abs(mt["lateral_mean_mm"]) <= 5.0 * walked_m


def test_in_process_the_check_refuses_a_number_that_is_not_one_at_once_and_a_noiseless_chip_is_not_stuck_with_stuck_s_0(imu_robot):
    from gait.attitude import ImuCheck

    spec = imu_robot.spec.imu
    nan = m.Imu(leg="rr", status="ok", accel=(0.0, 0.0, float("nan")), gyro=(0.0, 0.0, 0.0))
    assert "not a number" in ImuCheck(spec).update(nan)
    still = m.Imu(leg="rr", status="ok", accel=(0.0, 0.0, G), gyro=(0.0, 0.0, 0.0))
    stuck, simavr = ImuCheck(spec), ImuCheck(spec, stuck_s=0.0)
    for _ in range(150):
        said, quiet = stuck.update(still), simavr.update(still)
    assert said == "repeating the same values" and quiet is None


# --- the node's path in-process (the check, the filter), on any input ------------------------------

SPEC = ImuSpec(leg="rr", rate_hz=100)
ANY_FLOAT = st.one_of(st.floats(-50.0, 50.0), st.floats(allow_nan=True, allow_infinity=True),
                      st.sampled_from([1e3, -1e5, 1e30, 1e39, 1e300, -1e308]))
ANY_SAMPLE = st.tuples(
    st.sampled_from(["ok"] * 6 + ["lost", "missing", "bus_error"]),
    st.tuples(ANY_FLOAT, ANY_FLOAT, ANY_FLOAT), st.tuples(ANY_FLOAT, ANY_FLOAT, ANY_FLOAT),
    st.one_of(st.none(), st.integers(-2**40, 2**40), st.sampled_from([0, 10, 10, 20, 2**32 - 10])),  # stamps: any, repeated, back
    st.integers(1, 30),  # this many of it in a row
)


def quiet(rng, n: int, t_ms: int):
    """n samples of a still, level body with the data sheet's noise, 10 ms apart after t_ms."""
    for i in range(1, n + 1):
        yield m.Imu(leg="rr", status="ok", accel=tuple(map(float, (0.0, 0.0, G) + rng.normal(0, 0.033, 3))),
                    gyro=tuple(map(float, rng.normal(0, 0.0007, 3))), sample_ms=t_ms + 10 * i)


def finite(att: m.Attitude) -> bool:
    return all(map(math.isfinite, (att.roll, att.pitch, att.yaw, att.tilt, *att.rate))) and 0.0 <= att.tilt <= math.pi


@settings(max_examples=60, deadline=None)
@given(settle_s=st.floats(0.0, 4.0), bad=st.lists(ANY_SAMPLE, min_size=1, max_size=12), seed=st.integers(0, 2**16))
def test_whatever_samples_come_no_attitude_is_not_a_number_and_a_good_level_imu_is_believed_level_again(settle_s, bad, seed):
    """Any samples (not numbers, infinite, far beyond the chip's range, any stamps: none,
    repeated, back, far on; lost between): the check and the filter raise nothing, every attitude
    they give is finite, and after 1 s of a good still level IMU it is believed and level."""
    rng = np.random.default_rng(seed)
    check, est = ImuCheck(SPEC), AttitudeEstimator(SPEC)
    for s in quiet(rng, int(settle_s * 100), 0):
        believed_attitude(check, est, s)
    for status, accel, gyro, t_ms, n in bad:
        for _ in range(n):
            att = believed_attitude(check, est, m.Imu(leg="rr", status=status, accel=accel, gyro=gyro, sample_ms=t_ms))
            assert att is None or finite(att), (att, accel, gyro)
    atts = [believed_attitude(check, est, s) for s in quiet(rng, 100, 10**6)]
    assert all(finite(a) for a in atts if a is not None)
    assert check.bad is None and atts[-1] is not None and atts[-1].tilt < math.radians(5.0), (check.bad, atts[-1])


@settings(max_examples=60, deadline=None)
@given(axis=st.integers(0, 5), beyond=st.one_of(st.floats(1.02, 10.0), st.floats(1.02, 1e300)), sign=st.sampled_from([1.0, -1.0]),
       seed=st.integers(0, 2**16))
def test_one_frame_beyond_what_the_chip_measures_is_not_believed_and_fells_nothing(axis, beyond, sign, seed):
    """A frame with an axis no chip measures (a corrupt frame, a stand-in's bug) among a still
    level body's: said not believable at once, it moves no attitude past the fall limit, and the
    IMU is believed again, level, 1 s later."""
    rng = np.random.default_rng(seed)
    check, est = ImuCheck(SPEC), AttitudeEstimator(SPEC)
    atts = [believed_attitude(check, est, s) for s in quiet(rng, 400, 0)]
    vals = [0.0, 0.0, G, 0.0, 0.0, 0.0]
    vals[axis] = sign * beyond * math.sqrt(3) * (4 * G if axis < 3 else GYRO_RAIL)  # each of the chip's axes at +-4 g, +-500 deg/s
    atts.append(believed_attitude(check, est, m.Imu(leg="rr", status="ok", accel=tuple(vals[:3]), gyro=tuple(vals[3:]), sample_ms=4010)))
    assert atts[-1] is None and "beyond" in check.bad
    atts += [believed_attitude(check, est, s) for s in quiet(rng, 100, 4010)]
    assert all(a.tilt < math.radians(SPEC.fall_tilt_deg) for a in atts if a is not None)
    assert check.bad is None and atts[-1].tilt < math.radians(5.0)
