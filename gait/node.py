"""The planner node: owns the clock and the bus around the pure `gait.planner`.

It ticks at the configured rate (default 100 Hz from the robot description) and publishes one
targets message per tick. It listens to velocity, pose and single-leg commands, to the estop,
and to the legs' liveliness: it walks only once all four leg nodes are alive, and when one
dies it halts (every foot set down, velocity zero) within a tick of hearing of it.

A command from the bus is stamped with the planner's clock when it arrives, and lapses
``command_lease_s`` later unless repeated (`gait.planner`); the command the node is made with
(``quadarm walk``'s own) is local and does not. A command stream that starts after a silence is
taken from its second message, never from a burst (`gait.link.CommandGate`: what a link queued
during a partition arrives all at once when it comes back).

It also hears every leg's state (`gait.link.LegLink`): a leg silent for twice the legs' own
``targets_timeout_s`` halts the planner; legs that lost the planner make it start again from
where their feet are, hold still until they all follow, then wait for a fresh command.

With an IMU (the description's ``[imu]``) it watches quadarm/attitude: a body tilted past
``fall_tilt_deg`` (or upside down) has fallen. The planner then halts, says ``fallen`` once and
sends quadarm/relax, on which the bridges let the servos go limp; it walks again only once the
body is upright (tilted less than ``UPRIGHT_DEG``) and a velocity command comes after that.
While walking with a fresh attitude (``ATTITUDE_FRESH_S``) it holds the heading
(`gait.attitude.HeadingHold`), standing it levels the body (`gait.attitude.BodyLevel`); with none (the IMU lost, or not believed) it walks open loop.

The estop: the legs hold where they are, and so does the planner (it freezes: its model stays
where the legs are, no foot goes down in the model while the legs hold it up). Its release is a
new start, as after a loss: from where the legs say their feet are (a foot held in the air then
goes straight down, no faster than the servos follow), every command dropped, then it waits
for a fresh command. The command the node is made with (``quadarm walk``'s own) is dropped too:
after an estop the robot stands until someone commands it again.
"""

from __future__ import annotations

import math
import secrets
import threading
import time
from dataclasses import replace

import numpy as np

from core import messages as m
from core.bus import Node, freeze_heap

from .attitude import BodyLevel, HeadingHold, body_control
from .link import CommandGate, LegLink
from .planner import Command, Planner

# The first tick comes this long after the planner starts. Start-up (imports, the nodes, the
# planner's limits) has just used seconds of CPU: under a CPU quota (a cgroup, systemd's
# CPUQuota=) the quota of the current period is spent, and the first ticks would wait for the
# next period, tens of ms late. Two of the kernel's default 100 ms periods let that pass.
START_SETTLE_S = 0.2
UPRIGHT_DEG = 20.0  # a fallen robot tilted less than this (and less than half the fall limit) is upright again
ATTITUDE_FRESH_S = 0.1  # an attitude older than this (planner time) is none: the IMU is lost or not believed


def targets_message(tk, sync: int = 0) -> m.FootTargets:
    """The bus message of a planner tick (seq and stamp are set when it is published)."""
    return m.FootTargets(
        gait=tk.gait, mode=tk.mode,
        feet=m.PerLeg3(*(tuple(tk.feet_leg[n].tolist()) for n in m.LEGS)),
        contact=m.PerLegBool(*(bool(tk.contact[n]) for n in m.LEGS)),
        phase=float(tk.phase), leg_phase=m.PerLegFloat(*(float(tk.leg_phase[n]) for n in m.LEGS)),
        margin_mm=float(tk.margin_mm) if math.isfinite(tk.margin_mm) else -1e9,
        com_xy=tuple(tk.com_xy.tolist()), body_xyz=tuple(tk.body_xyz.tolist()),
        body_rpy=tuple(tk.body_rpy.tolist()), velocity=tuple(tk.velocity.tolist()), sync=sync,
    )


class GaitNode(Node):
    def __init__(self, session, robot, rate_hz: float | None = None, command: Command | None = None,
                 require_legs: bool = True):
        super().__init__(session, "planner")
        self.planner = Planner(robot)
        self.rate_hz = float(rate_hz or self.planner.rate_hz)
        if not self.rate_hz > 0:
            raise ValueError(f"rate must be positive, got {rate_hz}")
        self.state = self.planner.initial_state((command or Command()).gait if (command or Command()).gait != "stand" else "trot")
        self.cmd = command or Command()
        self._prepare(self.cmd)
        self.require_legs = require_legs
        self.estop: m.Estop | None = None
        self._released: m.Estop | None = None  # an estop release the clock has not started again from yet
        self.alive: set[str] = set()
        self.lost: set[str] = set()
        self.leg_target: tuple[str, tuple | None] | None = None
        self.leg_at: float | None = None  # when the bus brought leg_target (planner time)
        self.leg_speed = m.LegCommand.speed  # mm/s
        self.link = LegLink(2 * robot.gait.targets_timeout_s)
        self.gate = CommandGate(self.planner.command_lease_s)
        self.sync = 0  # FootTargets.sync: a new one at each start from where the legs are
        self.ticks = 0
        self.missed = 0
        self.missed_after_1s = 0  # of those, after the first second of ticking (start-up's own are before)
        self.last: m.FootTargets | None = None
        self.fallen: m.Attitude | None = None  # the attitude that crossed the fall limit; None: not fallen
        self.upright_again = False  # fallen, and upright since: the next velocity command gets it going
        imu = robot.spec.imu
        self.fall_tilt = math.radians(imu.fall_tilt_deg) if imu is not None else None
        self.attitude: tuple[float, m.Attitude] | None = None  # (planner time it came, the newest attitude)
        self.heading = HeadingHold(imu) if imu is not None else None
        self.leveller = BodyLevel(imu) if imu is not None else None
        self._ground = (0.0, 0.0)  # the ground handed to the planner (`_stance_ready`)
        self._stance_thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        # work of this process that runs in the planner's thread after each tick's messages
        # (never before them: it delays no command), instead of in a thread of its own that
        # would wake in the middle of a tick and take the interpreter from it (the recorder's
        # writing, in `quadarm walk`)
        self.after_tick: list = []
        self.subscribe(m.CMD_VELOCITY, self._on_velocity)
        self.subscribe(m.CMD_POSE, self._on_pose)
        self.subscribe(m.CMD_LEG, self._on_leg)
        self.latch(m.ESTOP_ENGAGE, m.ESTOP_RELEASE, self._on_estop)
        self.on_liveliness(m.ALIVE.format(node="leg/*"), self._on_alive)
        # short and non-blocking: taken in the delivering thread (leg nodes of this process
        # answer inside the planner's own put), not handed to a thread of its own
        self.subscribe(m.LEG_STATE, self._on_state, direct=True)
        if self.fall_tilt is not None:
            self.declare(m.RELAX.key)
            self.subscribe(m.ATTITUDE, self._on_attitude, direct=True)  # the relax must not wait for a thread

    # -- inputs --------------------------------------------------------------------------------

    def _fresh(self, key: str, lifts_fall: bool = False) -> tuple[bool, bool]:
        """A valid command came on key: take it? (not the first of a stream, not a late burst).
        A refused command never comes here: it is no command (it neither starts a stream nor
        ends the wait for a fresh one). The gate runs on the arrival clock: the planner's own
        clock moves by whole ticks and not at all while the planner stalls. A fallen robot takes
        no command, and none ends its wait for a fresh one, except a velocity command
        (``lifts_fall``) once the body is upright again: that one ends the fall. Returns (taken,
        the fall it ended)."""
        now = time.monotonic()
        with self._lock:
            if not self.gate.arrived(key, now):
                return False, False
            lifted = self.fallen is not None
            if lifted and not (lifts_fall and self.upright_again):
                return False, False  # a robot lying down takes no command
            self.fallen = None
            events = self.link.commanded()
        for kind, level, text, detail in events:
            self.event(kind, text, level, **detail)
        return True, lifted

    def _on_state(self, key, msg: m.LegState) -> None:
        with self._lock:
            self.link.heard(msg.leg, msg, self.state.t)

    def _on_attitude(self, key, att: m.Attitude) -> None:
        # (also while the estimator starts: then it follows the accelerometer closely, and a fall
        # fast enough to pass the gyro's range restarts it)
        with self._lock:
            self.attitude = (self.state.t, att)
            fell = self.fallen is None and att.tilt > self.fall_tilt
            if fell:
                self.fallen, self.upright_again = att, False
                self.cmd = replace(self.cmd, vx=0.0, vy=0.0, yaw_rate=0.0, velocity_at=None)
            elif self.fallen is not None:
                self.upright_again = att.tilt < math.radians(min(UPRIGHT_DEG, math.degrees(self.fall_tilt) / 2))
        if fell:
            tilt = math.degrees(att.tilt)
            self.publish(m.RELAX.key, m.Relax(relax=True, source=self.name, reason=f"fallen: tilted {tilt:.0f} degrees"))
            self.event("fallen", f"the body is tilted {tilt:.0f} degrees (the limit is {math.degrees(self.fall_tilt):.0f}): "
                       "halted, the servos let go; upright again, a fresh command starts it", "error", tilt_deg=tilt)

    def _on_velocity(self, key, msg: m.VelocityCommand) -> None:
        vals = (msg.vx, msg.vy, msg.yaw_rate) + ((msg.body_height,) if msg.body_height is not None else ())
        if not all(map(math.isfinite, vals)):
            self.event("refused", f"velocity command with a non-finite value ignored: {msg}", "warning")
            return
        taken, lifted = self._fresh(key, lifts_fall=True)
        if not taken:
            return
        if lifted:
            self.publish(m.RELAX.key, m.Relax(relax=False, source=self.name, reason="upright, and commanded"))
            self.event("upright", "the body is upright and a command came: the servos are driven again")
        with self._lock:
            self.cmd = replace(self.cmd, vx=msg.vx, vy=msg.vy, yaw_rate=msg.yaw_rate, gait=msg.gait,
                               height=msg.body_height if msg.body_height is not None else self.cmd.height,
                               velocity_at=self.state.t)
            cmd = self.cmd
        self._prepare(cmd)

    def _prepare(self, cmd: Command) -> None:
        """Work out a command's limits before a tick needs them (on the bus's thread for a bus
        command), so that the tick that takes it finds them computed (they take tens of ms: a
        tick has 10)."""
        p = self.planner
        if cmd.gait in p.gaits:
            h = cmd.height if cmd.height is not None else p.robot.stance_height_mm
            p.scale_for(p.gaits[cmd.gait], np.array([cmd.vx, cmd.vy, cmd.yaw_rate], dtype=float),
                        min(p.height_range[1], max(p.height_range[0], h)))

    def _on_pose(self, key, msg: m.PoseCommand) -> None:
        vals = (msg.roll, msg.pitch, msg.yaw) + ((msg.height,) if msg.height is not None else ())
        if not all(map(math.isfinite, vals)):
            self.event("refused", f"pose command with a non-finite value ignored: {msg}", "warning")
            return
        if not self._fresh(key)[0]:
            return
        with self._lock:
            self.cmd = replace(self.cmd, roll=msg.roll, pitch=msg.pitch, yaw=msg.yaw,
                               height=msg.height if msg.height is not None else self.cmd.height, pose_at=self.state.t)

    def _on_leg(self, key, msg: m.LegCommand) -> None:
        k = self.planner.robot.legs[msg.leg]
        if not (math.isfinite(msg.speed) and msg.speed > 0):
            self.event("refused", f"leg {msg.leg} move refused: speed {msg.speed} mm/s is not a positive number",
                       "warning", leg=msg.leg, request_id=msg.request_id)
            return
        if msg.target is not None:
            r = k.inverse(np.asarray(msg.target, dtype=float))
            if not r.ok or r.clamped:
                why = r.reasons.item() if not r.ok else r.notes.item()
                self.event("refused", f"leg {msg.leg} move refused: {why}", "warning", leg=msg.leg, request_id=msg.request_id)
                return
        if not self._fresh(key)[0]:
            return
        target = None if msg.target is None else tuple(msg.target)
        with self._lock:
            repeated = self.leg_target == (msg.leg, target) and self.leg_speed == msg.speed
            self.leg_target, self.leg_at, self.leg_speed = (msg.leg, target), self.state.t, msg.speed
        if repeated:  # a commander repeating its command (the lease): said once
            return
        self.event("leg_move", f"leg {msg.leg} {'to ' + str(tuple(round(v, 1) for v in msg.target)) if msg.target else 'down'}",
                   leg=msg.leg, request_id=msg.request_id)

    def _on_estop(self, engaged: bool, msg: m.Estop) -> None:
        with self._lock:
            if engaged:
                self.estop, self._released = msg, None
            elif self.estop is not None:
                self.estop, self._released = None, msg

    def _on_alive(self, key: str, alive: bool) -> None:
        if self._stop.is_set():  # a stopped planner commands nothing: the legs going away is no news
            return
        leg = key.rsplit("/", 1)[-1]
        with self._lock:
            if alive:
                self.alive.add(leg)
                self.lost.discard(leg)
            elif leg in self.alive:
                self.alive.discard(leg)
                self.lost.add(leg)
        if not alive:
            self.event("leg_lost", f"leg node {leg} is gone: halting", "error", leg=leg)

    # -- the clock -----------------------------------------------------------------------------

    def command(self) -> Command:
        with self._lock:
            cmd = self.cmd
            halt = ""
            if self.estop is not None:  # the legs hold: so does the model
                return replace(cmd, freeze=f"estop ({self.estop.source or 'unknown'}: {self.estop.reason})")
            if self._released is not None:  # released since this tick's links: it starts again on the next
                return replace(cmd, freeze="estop released: starting again from where the feet are")
            if self.link.mode in ("resync", "fresh"):
                why = ("starting again from where the feet are" if self.link.mode == "resync"
                       else "the legs follow: waiting for a fresh command")
                return replace(cmd, freeze=why, land=self.link.mode == "fresh")
            if self.link.mode == "silent":
                halt = f"no state from leg node(s) {', '.join(sorted(self.link.silent))}"
            elif self.fallen is not None:
                halt = f"fallen (tilted {math.degrees(self.fallen.tilt):.0f} degrees)"
            elif self.lost:
                halt = f"leg node(s) lost: {', '.join(sorted(self.lost))}"
            elif self.require_legs and len(self.alive) < 4:
                cmd = replace(cmd, vx=0.0, vy=0.0, yaw_rate=0.0)  # stand until every leg node is up
            if self.leg_target is not None:
                cmd = replace(cmd, gait="stand", leg_target=self.leg_target, leg_speed=self.leg_speed, leg_at=self.leg_at)
            # the command as it came when nothing overrides it (walking on: no new object per tick)
            return cmd if cmd.halt == halt else replace(cmd, halt=halt)

    def _body_control(self, cmd: Command) -> Command:
        """The command with the held heading's correction of the yaw rate and the level body's
        roll and pitch (none without a fresh attitude: open loop, as without an IMU)."""
        st = self.state
        with self._lock:
            at, att = self.attitude or (None, None)
        fresh = att if at is not None and st.t - at <= ATTITUDE_FRESH_S else None
        pose = (cmd.roll, cmd.pitch) if cmd.gait == "stand" else (0.0, 0.0)
        trim, level, ground = body_control(self.planner, st, fresh, self.heading, self.leveller, pose, 1.0 / self.rate_hz)
        ground = self._stance_ready(ground, cmd)
        return replace(cmd, yaw_trim=trim, level=level, ground=ground) if trim or any(level) or any(ground) else cmd

    def _stance_ready(self, ground: tuple[float, float], cmd: Command) -> tuple[float, float]:
        """The ground to hand the planner: a new one once its stances (standing, and walking at
        the command's velocity) are worked out, on a thread of their own (a stance is a search of
        tens to hundreds of ms: a tick has 10); meanwhile the one before."""
        p = self.planner
        gait = self.state.gait
        vel = p.stance_velocity(cmd.vx, cmd.vy)
        if p.has_stance(ground, gait, (0.0, 0.0)) and p.has_stance(ground, gait, vel):
            self._ground = ground
            return ground
        if self._stance_thread is None or not self._stance_thread.is_alive():
            def plan():
                for v in ((0.0, 0.0), vel):
                    p.stance_for(ground, p.gaits[gait], v)
            self._stance_thread = threading.Thread(target=plan, name="stance", daemon=True)
            self._stance_thread.start()
        return self._ground

    def _links(self) -> list:
        """The legs' side of this tick: on a resync, drop the bus commands (they were given to
        a robot that is no longer where they assumed) and take a new sync; while it lasts,
        stand where the legs say their feet are."""
        with self._lock:
            was = self.link.mode
            events = self.link.step(self.state.t, self.ticks)
            released, self._released = self._released, None
            if released is not None:
                events += self.link.restart(self.ticks, f"estop released ({released.source or 'unknown'}: {released.reason})")
            if (self.link.mode == "resync" and was != "resync") or released is not None:
                self.sync = secrets.randbelow(2**31 - 1) + 1
                self.cmd = replace(self.cmd, vx=0.0, vy=0.0, yaw_rate=0.0, roll=0.0, pitch=0.0, yaw=0.0,
                                   velocity_at=None, pose_at=None)
                self.leg_target = self.leg_at = None
            q = self.link.feet_rad()
            legs = self.planner.robot.legs
            if self.link.mode == "resync" and len(q) == len(m.LEGS):
                self.state = self.planner.resync(self.state, {n: legs[n].forward(np.asarray(q[n])) for n in m.LEGS})
            elif self.estop is not None:
                # the estop: a leg that holds is where its state says (it may have held before
                # this planner heard the estop, its model ticks ahead); one that still follows
                # is where the model is. The model stands there, so that a leg released before
                # the planner follows targets where it already is.
                held = {n: s.joint_rad for n, (s, _) in self.link.last.items() if s.status == "estop" and s.joint_rad is not None}
                if held:
                    feet = self.planner.feet_in_legs(self.state)
                    feet.update({n: legs[n].forward(np.asarray(v)) for n, v in held.items()})
                    self.state = self.planner.resync(self.state, feet)
        return events

    def tick(self) -> m.FootTargets:
        link_events = self._links()
        cmd = self.command()
        if self.heading is not None:
            cmd = self._body_control(cmd)
        # only this thread (the clock) writes the state; the handlers read its time under the lock
        state, tk = self.planner.step(self.state, cmd, 1.0 / self.rate_hz)
        with self._lock:
            self.state = state
        if cmd.leg_target is not None and self.state.leg_move is None and \
                (cmd.leg_target[1] is None or "leg" in self.planner.lapsed(self.state.t, cmd)):
            with self._lock:  # the leg is down again (asked to, or its command lapsed): back to the gait
                if self.leg_target == cmd.leg_target:
                    self.leg_target = None
        msg = targets_message(tk, self.sync)
        self.publish(m.GAIT_TARGETS.key, msg)
        for kind, level, text, detail in link_events + tk.events:
            self.event(kind, text, level, **detail)
        self.ticks += 1
        self.last = msg
        return msg

    def run(self, duration_s: float | None = None) -> None:
        """Tick until stop() (or for duration_s, counted from the first tick, which comes
        START_SETTLE_S after the call). A tick that starts more than one period late counts as
        missed (the schedule then restarts from now). Start-up is over here: the heap it left
        is frozen first (`core.bus.freeze_heap`), inside the settle."""
        freeze_heap()
        if self._stop.wait(START_SETTLE_S):
            return
        period = 1.0 / self.rate_hz
        start = time.monotonic()
        nxt = start
        while not self._stop.is_set():
            now = time.monotonic()
            if duration_s is not None and now - start >= duration_s:
                break
            if now - nxt > period:
                late = int((now - nxt) / period)
                self.missed += late
                if now - start >= 1.0:
                    self.missed_after_1s += late
                nxt = now
            self.tick()
            for work in self.after_tick:
                try:
                    work()
                except Exception as e:  # the clock goes on; the failure is said
                    self.report_error("work after the tick", e)
            nxt += period
            delay = nxt - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)

    def start(self, duration_s: float | None = None) -> None:
        self._thread = threading.Thread(target=self.run, args=(duration_s,), name="planner", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def close(self) -> None:
        self.stop()
        super().close()
