"""The physics world as a node on the bus, in place of the bridges' servos.

The four bridges (`bridge.node.BridgeNode`) take their servo commands from the bus as always;
their backends are the world's `PhysicsServos`. The world node steps the world in simulated
time locked to the planner's clock: one planner tick (``1 / rate_hz``) per targets message, once
that tick's four servo commands have arrived, or the next targets message has (a dead or
holding leg sends none: the world must not wait for it), or ``WAIT_S`` of wall time has passed.
It takes pushes on the body from ``quadarm/sim/push`` (and says ``push`` on quadarm/events).
After each tick it publishes the ground truth on ``quadarm/sim/state``, and, with an ``[imu]``
in the description, the IMU samples of the tick on ``quadarm/imu`` (as the bridge of the leg
with the chip would: `bridge.imu.body_sample`).

With a ``clock`` (`sim.mcu.McuWorld`: the leg firmware in simavr drives the world's servos) the
world steps on that clock, not on the planner's messages, and the node publishes the ground truth
after each of its ticks; ``quadarm/imu`` then comes from the bridge of the board with the chip.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from bridge.imu import body_sample
from core import messages as m
from core.bus import Node

from .world import Truth, World

WAIT_S = 0.1  # the longest the world waits for a tick's servo commands (wall clock)


def state_message(tr: Truth, targets_seq: int) -> m.SimState:
    """The bus message of the world's ground truth."""
    feet = tr.feet
    margin = tr.support_margin_mm
    return m.SimState(
        t_s=float(tr.t_s), targets_seq=int(targets_seq),
        body_xyz_mm=tuple(map(float, tr.body_xyz_mm)), body_rpy_rad=tuple(map(float, tr.body_rpy_rad)),
        body_vel_mm_s=tuple(map(float, tr.body_vel_mm_s)), body_rate_rad_s=tuple(map(float, tr.body_rate_rad_s)),
        com_xyz_mm=tuple(map(float, tr.com_xyz_mm)),
        foot_xyz_mm=m.PerLeg3(*(tuple(map(float, feet[n].xyz_mm)) for n in m.LEGS)),
        foot_contact=m.PerLegBool(*(bool(feet[n].contact) for n in m.LEGS)),
        foot_slip_mm_s=m.PerLegFloat(*(float(feet[n].slip_mm_s) for n in m.LEGS)),
        joint_torque_nm=m.PerLeg3(*(tuple(map(float, tr.torque_nm[i])) for i in range(len(m.LEGS)))),
        saturated=[f"{n}.t{j + 1}" for i, n in enumerate(m.LEGS) for j in range(3) if tr.saturated[i, j]],
        support_margin_mm=float(margin) if np.isfinite(margin) else -1e9,
        other_contact=list(tr.other_contact),
    )


class WorldNode(Node):
    """Subscribes quadarm/gait/targets; publishes quadarm/sim/state. ``on_tick(world)`` runs
    after every tick (for a video's frames)."""

    def __init__(self, session, robot, world: World, rate_hz: float | None = None, on_tick=None, clock=None):
        super().__init__(session, "sim")
        self.clock = clock
        self.world = world
        self.dt = 1.0 / float(rate_hz or robot.gait.rate_hz)
        self.on_tick = on_tick
        self.ticks = 0
        self.waited_out = 0  # ticks stepped without all four commands (a lost leg, an estop)
        self.last: m.SimState | None = None
        self._pending: list[int] = []  # targets seqs not yet stepped
        self._fresh: set[str] = set()  # legs commanded since the last tick
        self._cv = threading.Condition()
        self._running = True
        self._targets_seq = -1  # the last targets message heard (with a clock)
        if clock is None:
            for leg, servos in world.servos.items():
                servos.listener = self._on_command
            self._worker = threading.Thread(target=self._work, name="sim-world", daemon=True)
            self._worker.start()
        else:
            self._worker = None
            clock.on_tick = self._clock_tick
        self.subscribe(m.GAIT_TARGETS, self._on_targets)
        self.subscribe(m.SIM_PUSH, self._on_push)

    def _on_targets(self, key: str, msg: m.FootTargets) -> None:
        if self.clock is not None:
            self._targets_seq = msg.seq
            return
        with self._cv:
            self._pending.append(msg.seq)
            self._cv.notify()

    def _on_push(self, key: str, msg: m.SimPush) -> None:
        try:
            self.world.push(msg.force_n, duration_s=msg.duration_s)
        except ValueError as e:
            self.event("refused", f"push refused: {e}", "warning")
            return
        f = ", ".join(f"{v:g}" for v in msg.force_n)
        self.event("push", f"pushed the body with ({f}) N for {msg.duration_s:g} s from {self.world.time_s:.2f} s simulated",
                   force_n=list(msg.force_n), duration_s=msg.duration_s)

    def _on_command(self, leg: str) -> None:
        with self._cv:
            self._fresh.add(leg)
            self._cv.notify()

    def _clock_tick(self) -> None:
        try:
            self._published(self._targets_seq)
        except Exception as e:
            self.report_error("world state", e)

    def _published(self, seq: int) -> None:
        """After a tick: the ground truth, the tick's IMU samples (none with a clock), the frames."""
        self.last = self.publish(m.SIM_STATE.key, state_message(self.world.state(), seq))
        imu = self.world.robot.spec.imu
        for frame in self.world.take_imu():
            self.publish(m.IMU.key, body_sample(imu, imu.leg, frame))
        self.ticks += 1
        if self.on_tick is not None:
            self.on_tick(self.world)

    def _work(self) -> None:
        while True:
            with self._cv:
                while self._running and not self._pending:
                    self._cv.wait()
                if not self._running:
                    return
                deadline = time.monotonic() + WAIT_S
                while self._running and len(self._fresh) < len(m.LEGS) and len(self._pending) < 2:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    self._cv.wait(left)
                if not self._running:
                    return
                seq = self._pending.pop(0)
                if len(self._fresh) < len(m.LEGS):
                    self.waited_out += 1
                self._fresh.clear()
            try:
                self.world.step(self.dt)
                self._published(seq)
            except Exception as e:  # as the other nodes' workers: count, say, go on
                self.report_error("world step", e)

    def close(self) -> None:
        with self._cv:
            self._running = False
            self._cv.notify()
        if self._worker is not None:
            self._worker.join(timeout=2.0)
        if self.clock is not None:
            self.clock.on_tick = None
        for servos in self.world.servos.values():
            servos.listener = None
        super().close()
