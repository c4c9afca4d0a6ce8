"""Falls (issue 20): a body tilted past the description's fall_tilt_deg makes the planner halt,
say `fallen` once and send quadarm/relax, on which every bridge lets its servos go limp; it
walks again only upright and on a command that comes after. In the physics world with a fixed
push: the servos are limp within 100 ms (simulated) of the true tilt crossing the limit."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from core import messages as m
from core.bus import BusOptions, Node, open_session
from core.spec import ImuSpec
from core.transforms import rpy_rotation
from gait.attitude import AttitudeEstimator, AttitudeNode, ImuCheck, believed_attitude
from gait.node import GaitNode
from gait.planner import Command
from sim.world import World
from tests.test_bus import InProcRobot, wait_until
from tests.test_imu_physics import robot_with

LIMIT_DEG = 55.0


def attitude(tilt_deg: float, starting: bool = False) -> m.Attitude:
    t = math.radians(tilt_deg)
    return m.Attitude(roll=t, pitch=0.0, yaw=0.0, rate=(0.0, 0.0, 0.0), tilt=t, starting=starting)


class Heard:
    """What a listener on the session heard: relax messages, events, the world's states, and
    quadarm/imu and quadarm/attitude."""

    def __init__(self, session):
        self.node = Node(session, "test-listener")
        self.relax: list[m.Relax] = []
        self.events: list[m.Event] = []
        self.states: list[m.SimState] = []
        self.imu: list[m.Imu] = []
        self.attitude: list[m.Attitude] = []
        self._lock = threading.Lock()
        self.node.subscribe(m.RELAX, lambda k, x: self._add(self.relax, x))
        self.node.subscribe(m.EVENTS, lambda k, x: self._add(self.events, x))
        self.node.subscribe(m.SIM_STATE, lambda k, x: self._add(self.states, x), direct=True)
        self.node.subscribe(m.IMU, lambda k, x: self._add(self.imu, x), direct=True)
        self.node.subscribe(m.ATTITUDE, lambda k, x: self._add(self.attitude, x), direct=True)

    def _add(self, where, x) -> None:
        with self._lock:
            where.append(x)

    def copy(self, name: str) -> list:
        with self._lock:
            return list(getattr(self, name))

    def kinds(self) -> list[str]:
        with self._lock:
            return [e.kind for e in self.events if e.kind in ("fallen", "upright")]


def velocity(node: GaitNode, vx: float) -> None:
    """A velocity command stream as a teleop sends it (the planner takes a stream from its second
    message, and its gate runs on the arrival clock): two messages 20 ms apart, ticks between."""
    for _ in range(2):
        node._on_velocity(m.CMD_VELOCITY.key, m.VelocityCommand(vx=vx))
        for _ in range(5):
            node.tick()
        time.sleep(0.02)


def test_the_planner_halts_relaxes_once_and_walks_again_only_upright_and_commanded(tmp_path, endpoint):
    robot = robot_with(tmp_path, 'leg = "fl"\n')
    session = open_session(BusOptions(listen=[endpoint]))
    heard = Heard(session)
    node = GaitNode(session, robot, require_legs=False)
    try:
        velocity(node, 50.0)
        assert node.cmd.vx == 50.0 and node.command().halt == ""
        node._on_attitude("", attitude(50.0, starting=True))
        node._on_attitude("", attitude(54.0))  # below the limit
        assert node.fallen is None
        node._on_attitude("", attitude(60.0))
        node._on_attitude("", attitude(120.0))
        node._on_attitude("", attitude(179.0))  # lying on its back: still the one fall
        assert "fallen" in node.command().halt and node.cmd.vx == 0.0
        assert node.tick().mode == "halt"
        assert wait_until(lambda: heard.relax and heard.kinds(), 3.0)
        velocity(node, 50.0)  # lying down: no command is taken
        assert node.cmd.vx == 0.0 and "fallen" in node.command().halt
        node._on_attitude("", attitude(10.0))  # upright again, by hand ...
        assert "fallen" in node.command().halt  # ... it still waits for a command
        velocity(node, 40.0)
        assert node.cmd.vx == 40.0 and node.command().halt == "" and node.tick().mode != "halt"
        assert wait_until(lambda: len(heard.relax) == 2 and len(heard.kinds()) == 2, 3.0)
        assert [r.relax for r in heard.relax] == [True, False] and heard.kinds() == ["fallen", "upright"]
    finally:
        node.close()
        heard.node.close()
        session.close()


def test_without_imu_the_planner_watches_no_attitude(robot, endpoint):
    session = open_session(BusOptions(listen=[endpoint]))
    node = GaitNode(session, robot, require_legs=False)
    try:
        assert node.fall_tilt is None
    finally:
        node.close()
        session.close()


def test_on_relax_the_command_waiting_for_the_line_is_not_sent_after_the_relax(robot, endpoint):
    """A SET_PULSES waiting in the link's mailbox when quadarm/relax comes would reach the
    firmware after its RELAX and drive the servos again: it is dropped, the RELAX goes alone."""
    from bridge import protocol as proto
    from bridge.node import BridgeNode
    from bridge.serial_link import SerialLink

    session = open_session(BusOptions(listen=[endpoint]))
    link = SerialLink.for_leg("loop://", robot, "fl")  # not started: what it would send stays queued
    bridge = BridgeNode(session, robot, "fl", backend=link)
    k = robot.legs["fl"]
    try:
        q = tuple(map(math.radians, (0.0, 10.0, 70.0)))
        us = tuple(map(float, k.pulse_us(q)))
        bridge._on_servo(m.LEG_SERVO.of("fl"), m.ServoCommand(leg="fl", joint_rad=q, servo_deg=(90.0, 90.0, 90.0), pulse_us=us,
                                                               targets_seq=1))
        bridge._on_relax(m.RELAX.key, m.Relax(relax=True, source="test", reason="fallen"))
        dead = threading.Event()
        dead.set()
        sent = []
        while (item := link._next(dead)) is not None:
            sent.append(type(item.msg))
        assert sent == [proto.Relax]
    finally:
        bridge.close()
        session.close()


@pytest.mark.parametrize("push", [dict(torque_nm=(1.0, 0.0, 0.0), duration_s=0.3),  # a roll: over on its side and beyond
                                  dict(force_n=(0.0, 40.0, 0.0), duration_s=0.2)])  # a shove: rolled over, the IMU saturated
def test_a_push_that_tips_the_robot_over_relaxes_every_servo_within_100_ms_of_the_tilt_crossing_the_limit(tmp_path, endpoint, push):
    robot = robot_with(tmp_path, f'leg = "fl"\nfall_tilt_deg = {LIMIT_DEG}\n')
    world = World(robot, imu_seed=1)
    with InProcRobot(robot, endpoint, Command(gait="trot", vx=0.0), world=world) as bot:
        heard = Heard(bot.session)
        est = AttitudeNode(bot.session, robot.spec.imu)
        try:
            sim_time = lambda: bot.world_node.last.t_s if bot.world_node.last is not None else 0.0  # noqa: E731
            # the estimator's start-up (3 s) passes standing
            assert wait_until(lambda: sim_time() > 3.5 and est.last is not None and not est.last.starting, 60.0)
            assert bot.planner.fallen is None and not any(s.limp for s in world.servos.values())
            world.push(**push)
            assert wait_until(lambda: all(s.limp for s in world.servos.values()), 30.0), "the servos never went limp"
            t_limp = max(s.limp_at_s for s in world.servos.values())
            assert wait_until(lambda: sim_time() > t_limp + 1.0, 30.0)
            with heard._lock:
                states = list(heard.states)

            def tilt(s: m.SimState) -> float:
                r, p, _ = s.body_rpy_rad
                return math.degrees(math.acos(max(-1.0, min(1.0, math.cos(r) * math.cos(p)))))

            t_cross = next(s.t_s for s in states if tilt(s) > LIMIT_DEG)
            # (the estimated tilt, noisy, may cross the limit a tick or two before the true one)
            assert -0.03 <= t_limp - t_cross <= 0.1, f"limp {t_limp - t_cross:+.3f} s after the tilt crossed {LIMIT_DEG} degrees"
            assert heard.kinds() == ["fallen"]  # once, though it lies there since
            assert all(b.held_off > 0 for b in bot.bridges.values())  # the legs' commands since were not driven
            assert all(s.limp for s in world.servos.values())
            assert bot.planner.last.mode == "halt"
        finally:
            est.close()
            heard.node.close()


def test_on_relax_the_bridge_of_a_microcontroller_stops_its_pulses_and_drives_nothing_until_lifted(robot, endpoint):
    import dataclasses

    from bridge.node import BridgeNode
    from bridge.serial_link import LinkSettings, SerialLink
    from bridge.sim import SimLeg, build

    build()
    sim = SimLeg(("--no-rx-events",)).start()
    session = open_session(BusOptions(listen=[endpoint]))
    settings = dataclasses.replace(LinkSettings.from_spec(robot.spec), reply_timeout_s=2.0)
    link = SerialLink.for_leg(sim.pty, robot, "fl", settings=settings, open_port=sim.open_port).start()
    bridge = BridgeNode(session, robot, "fl", backend=link)
    pub = Node(session, "test-planner")
    k = robot.legs["fl"]

    def servo(q_deg, seq):
        import numpy as np

        q = np.radians(q_deg)
        us = tuple(map(float, k.pulse_us(q)))
        pub.publish(m.LEG_SERVO.of("fl"), m.ServoCommand(leg="fl", joint_rad=tuple(map(float, q)), servo_deg=(90.0, 90.0, 90.0),
                                                         pulse_us=us, targets_seq=seq))
        return us

    try:
        assert link.wait_connected(15)
        servo([0.0, 10.0, 70.0], 1)
        assert sim.wait_for(lambda: all(sim.pulses(p) for p in (5, 6, 3)), 10.0)
        pub.publish(m.RELAX.key, m.Relax(relax=True, source="test", reason="fallen"))
        assert sim.wait_for(lambda: len(sim.events("stopped")) >= 3, 10.0), "the pulses did not stop"
        t_stop = max(e["t_ms"] for e in sim.events("stopped"))
        for seq in range(2, 6):  # the legs go on commanding: nothing is driven
            servo([5.0, 15.0, 60.0], seq)
        assert wait_until(lambda: bridge.held_off >= 4, 5.0)
        assert not sim.wait_for(lambda: any(sim.pulses(p, t_stop) for p in (5, 6, 3)), 1.0)
        pub.publish(m.RELAX.key, m.Relax(relax=False, source="test"))
        assert wait_until(lambda: not bridge.relaxed, 5.0)
        want = servo([5.0, 15.0, 60.0], 7)
        assert sim.wait_for(lambda: all(any(abs(w - u) < 1 for _, w in sim.pulses(p, t_stop)) for p, u in zip((5, 6, 3), want)),
                            10.0), "the servos were not driven again"
    finally:
        pub.close()
        bridge.close()
        session.close()
        sim.stop()


def test_a_command_while_fallen_does_not_end_the_wait_for_a_fresh_one(tmp_path, endpoint):
    """After an estop's release the planner holds until a fresh command; a fall meanwhile takes no
    command: one that comes while the body lies down neither says `resumed` nor ends the wait.
    Upright again, the next velocity command ends both the fall and the wait."""
    robot = robot_with(tmp_path, 'leg = "rr"\n')
    session = open_session(BusOptions(listen=[endpoint]))
    heard = Heard(session)
    node = GaitNode(session, robot, require_legs=False)

    def said(kind: str) -> list[m.Event]:
        with heard._lock:
            return [e for e in heard.events if e.kind == kind]

    try:
        node._on_estop(True, m.Estop(source="test", reason="held"))
        node.tick()
        node._on_estop(False, m.Estop(source="test"))
        node.tick()  # no leg heard: nothing to start again from, so it holds for a fresh command
        assert node.link.mode == "fresh"
        node._on_attitude("", attitude(70.0))
        velocity(node, 50.0)  # lying down
        assert node.link.mode == "fresh" and node.cmd.vx == 0.0 and node.fallen is not None
        node._on_attitude("", attitude(5.0))
        velocity(node, 30.0)
        assert node.link.mode == "ok" and node.cmd.vx == 30.0 and node.command().halt == ""
        assert wait_until(lambda: said("upright") and said("resumed"), 3.0)
        time.sleep(0.2)
        assert len(said("resumed")) == 1 and len(said("fallen")) == 1, [e.kind for e in heard.events]
    finally:
        node.close()
        heard.node.close()
        session.close()


G = 9.80665
BROKE_OFF = st.one_of(
    # ms to the next stamp: a gap, or (wrapped) back; not back by less than half a period (5 ms),
    # whose next stamp is a read's a little early, not told from one
    st.tuples(st.just("gap"), st.integers(101, 2**32 - 6)),
    st.tuples(st.sampled_from(["lost", "missing", "bus_error", "wrong_chip", "off"]), st.integers(1, 50)),  # this many said
)


@settings(max_examples=60, deadline=None)
# (the stamps back by one period: the first sample after has the last one's stamp again)
@example(settle_s=2.0, broke=("gap", 2**32 - 10), past_deg=5.0, azimuth=0.0, seed=0)
# (back by 9 ms: the next stamp 1 ms after the last)
@example(settle_s=2.0, broke=("gap", 2**32 - 9), past_deg=5.0, azimuth=0.0, seed=0)
@given(settle_s=st.floats(0.5, 6.0), broke=BROKE_OFF, past_deg=st.floats(5.0, 125.0), azimuth=st.floats(-math.pi, math.pi),
       seed=st.integers(0, 2**16))
def test_a_body_that_fell_while_its_samples_broke_off_is_fallen_within_half_a_second_of_them_coming_again(
        settle_s, broke, past_deg, azimuth, seed):
    """The line down, the chip not answering, or the board restarted (its stamps jump on, or
    back): the gyro did not see the body turn meanwhile. Samples of a body lying still at least
    5 degrees past the fall limit, any way over, coming again: the node's path (the check, the
    filter) has it past the limit within 0.5 s of them, not once the filter's rejection of an
    accelerometer that disagrees with it times out."""
    spec = ImuSpec(leg="fl", rate_hz=100)
    rng = np.random.default_rng(seed)
    check, est = ImuCheck(spec), AttitudeEstimator(spec)
    t_ms = 0

    def feed(R, status="ok"):
        a = R.T @ np.array([0.0, 0.0, G]) + rng.normal(0, 0.033, 3)
        return believed_attitude(check, est, m.Imu(leg="fl", status=status, accel=tuple(map(float, a)),
                                                   gyro=tuple(map(float, rng.normal(0, 0.0007, 3))), sample_ms=t_ms))

    for _ in range(int(settle_s * 100)):  # standing level
        t_ms += 10
        assert feed(np.eye(3)).tilt < math.radians(5.0)
    kind, n = broke
    if kind == "gap":
        t_ms = (t_ms + n) & 0xFFFFFFFF
    else:  # the bridge says so every 100 ms
        for _ in range(n):
            assert feed(np.eye(3), status=kind) is None
        t_ms += 100 * (n - 1)
    tilt = math.radians(spec.fall_tilt_deg + past_deg)
    R = rpy_rotation(math.atan2(math.sin(tilt) * math.sin(azimuth), math.cos(tilt)), math.asin(math.sin(tilt) * math.cos(azimuth)), 0.0)
    assert math.acos(R[2, 2]) == pytest.approx(tilt)
    for i in range(50):
        t_ms += 10
        att = feed(R)
        if att is not None and att.tilt > math.radians(spec.fall_tilt_deg):
            break
    else:
        raise AssertionError(f"not past the limit after 0.5 s of samples: {att}")
