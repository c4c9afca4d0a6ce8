"""The leg node: one per leg. It takes the planner's foot targets, solves its own foot, checks
everything, and publishes servo commands only when the command is safe.

Checks, in order: the IK with joint limits and the protection envelope (leg.kinematics), its
links against the body, and its links against the other three legs' links. The other legs'
links are computed from the same targets message (each node solves all four feet, each from
its model of that leg's last safe pose), so all four nodes decide on the same data in the
same tick: two legs that would collide both refuse. An unsafe command is never published:
the leg holds its last safe pose and says why on its state topic and quadarm/events.

It watches the planner (`leg.loss.PlannerWatch`): when the planner's liveliness goes or its
targets stop, the leg puts its foot down on its own, through the same checks, and holds; it
follows a planner again only from fresh targets that start from where its foot is.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from core import messages as m
from core.bus import Node

from .collision import box_clearance, describe_pair, leg_capsules, leg_clearances
from .loss import PlannerWatch


class LegDecider:
    """The node's logic without the bus: feed it targets messages, it says what to do."""

    def __init__(self, robot, leg: str):
        if leg not in m.LEGS:
            raise ValueError(f"no leg {leg!r}; the legs are {', '.join(m.LEGS)}")
        self.robot = robot
        self.leg = leg
        self.clearance = robot.gait.inter_leg_clearance_mm
        q0 = {n: robot.legs[n].inverse(robot.stance_foot_mm).angles for n in m.LEGS}
        self.q = {n: np.asarray(v, dtype=float) for n, v in q0.items()}  # last safe pose of every leg
        self.body_lo = robot.body.box_lo
        self.body_hi = robot.body.box_hi

    # Leg nodes that share a process (and a robot) get the same targets and hold the same
    # model of the four legs, so they would compute the same verdicts: the first one to see a
    # message computes them, the others reuse them (keyed by the message and the model).
    _shared: dict[int, tuple[tuple, tuple]] = {}
    _shared_lock = threading.Lock()

    def decide(self, targets: m.FootTargets) -> tuple[m.LegState, np.ndarray | None]:
        """State for this leg, and the joint angles to command (None: hold)."""
        current = np.array([self.q[n] for n in m.LEGS])
        key = (targets.seq, targets.stamp_ns, current.tobytes(), targets.feet)
        with self._shared_lock:
            hit = self._shared.get(id(self.robot))
            if hit is not None and hit[0] == key:
                verdict, poses = hit[1]
            else:
                verdict, poses = self._verdicts(targets, current)
                self._shared[id(self.robot)] = (key, (verdict, poses))
        for i, n in enumerate(m.LEGS):
            if verdict[n][0] in ("ok", "clamped"):
                self.q[n] = poses[i]
        status, reason = verdict[self.leg]
        foot = tuple(float(v) for v in getattr(targets.feet, self.leg))
        safe = status in ("ok", "clamped")
        q = self.q[self.leg]
        state = m.LegState(leg=self.leg, status=status, reason=reason, targets_seq=targets.seq,
                           foot_mm=foot, joint_rad=tuple(float(v) for v in q))
        return state, (q.copy() if safe else None)

    def _verdicts(self, targets: m.FootTargets, current: np.ndarray):
        """(status, reason) of every leg, and the poses they would take."""
        robot = self.robot
        feet = np.array([getattr(targets.feet, n) for n in m.LEGS], dtype=float)
        solved = robot.solve_feet(feet, current)
        verdict = {n: (s[1], s[3]) for n, s in zip(m.LEGS, solved)}
        held = np.array([self.q[n] for n in m.LEGS])
        poses = np.array([s[2] if s[0] else held[i] for i, (n, s) in enumerate(zip(m.LEGS, solved))])
        # A leg refused now holds its last safe pose, so the others are checked against that:
        # repeat until no verdict changes (each round can only refuse more legs).
        for _ in range(len(m.LEGS)):
            caps = leg_capsules(m.LEGS, [robot.legs[n] for n in m.LEGS], [robot.mounts[n] for n in m.LEGS], poses)
            body = box_clearance(caps, self.body_lo, self.body_hi) - self.clearance
            between, which = leg_clearances(caps)
            changed = False
            for i, n in enumerate(m.LEGS):
                if verdict[n][0] not in ("ok", "clamped"):
                    continue
                if body[i] < 0:
                    verdict[n] = ("collision", f"{n} would hit the body ({-body[i]:.1f} mm inside the clearance)")
                    changed = True
                    continue
                j = int(np.argmin(between[i]))
                if between[i, j] < self.clearance:
                    verdict[n] = ("collision", f"{describe_pair(caps, which[i, j])} would come {between[i, j]:.1f} mm apart "
                                               f"(at least {self.clearance:g} mm)")
                    changed = True
            for i, n in enumerate(m.LEGS):
                if verdict[n][0] not in ("ok", "clamped"):
                    poses[i] = held[i]
            if not changed:
                break
        return verdict, poses


def servo_command(k, leg: str, q, targets: m.FootTargets) -> m.ServoCommand:
    """The servo command of checked joint angles q (rad) of leg (its `LegKinematics` k), in
    answer to targets: the angles, the servo degrees and the pulses of the leg's servo map."""
    servo = k.servo_deg(q)
    return m.ServoCommand(leg=leg, joint_rad=tuple(map(float, q)), servo_deg=tuple(map(float, servo)),
                          pulse_us=tuple(map(float, k.servos.pulse_us(servo))), targets_seq=targets.seq,
                          targets_stamp_ns=targets.stamp_ns)


class LegNode(Node):
    """Subscribes quadarm/gait/targets and the estop; publishes quadarm/leg/{leg}/servo
    and quadarm/leg/{leg}/state."""

    def __init__(self, session, robot, leg: str):
        super().__init__(session, f"leg/{leg}")
        self.decider = LegDecider(robot, leg)
        self.leg = leg
        self.k = robot.legs[leg]
        self.watch = PlannerWatch(self.k, leg, robot.stance_foot_mm, robot.gait.targets_timeout_s)
        self.last_seq = -1  # of the targets followed last
        self.estop = False
        self.counts: dict[str, int] = {}
        self._last_status = "ok"
        self._lock = threading.Lock()
        self.servo_key = m.LEG_SERVO.of(leg)
        self.state_key = m.LEG_STATE.of(leg)
        # The bus callback only hands the newest targets to this node's worker: when the node
        # falls behind (a busy machine), it skips to the newest instead of queueing stale
        # commands for the servos. `superseded` counts the skipped ones.
        self.superseded = 0
        self._pending: m.FootTargets | None = None
        self._wake = threading.Condition()
        self._running = True
        self._worker = threading.Thread(target=self._work, name=f"leg-{leg}", daemon=True)
        self._worker.start()
        self._stop = threading.Event()
        self._watcher = threading.Thread(target=self._watch, name=f"leg-{leg} watch", daemon=True)
        self.latch(m.ESTOP_ENGAGE, m.ESTOP_RELEASE, self._on_estop)
        self.on_liveliness(m.ALIVE.format(node="planner"), self._on_planner_alive)
        self.subscribe(m.GAIT_TARGETS, self._on_targets)
        self._watcher.start()

    def _on_targets(self, key: str, msg: m.FootTargets) -> None:
        with self._wake:
            if self._pending is not None:
                self.superseded += 1
            self._pending = msg
            self._wake.notify()

    def _work(self) -> None:
        while True:
            with self._wake:
                while self._pending is None and self._running:
                    self._wake.wait()
                if not self._running:
                    return
                msg, self._pending = self._pending, None
            try:
                self.handle_targets(msg)
            except Exception as e:  # as Node.subscribe does for handlers: count, say, go on
                self.handler_errors += 1
                try:
                    self.event("error", f"targets handler failed: {type(e).__name__}: {e}", "error")
                except Exception:
                    pass

    def stop(self) -> None:
        """Stop watching the planner (a launcher shutting the robot down: the planner going
        away is no news then); close() follows."""
        self._stop.set()

    def close(self) -> None:
        self._stop.set()
        with self._wake:
            self._running = False
            self._wake.notify()
        self._worker.join(timeout=2.0)
        self._watcher.join(timeout=2.0)
        super().close()

    def _on_planner_alive(self, key: str, alive: bool) -> None:
        with self._lock:
            self.watch.planner_alive(alive, time.monotonic())

    def _watch(self) -> None:
        """The planner watch's clock: on its own, the leg moves and speaks from here."""
        while not self._stop.wait(1.0 / self.watch.rate_hz):
            try:
                with self._lock:
                    self._on_own(self.watch.poll(time.monotonic(), self.decider.q[self.leg], hold=self.estop))
            except Exception as e:
                self.report_error(f"the planner watch of {self.leg}", e)

    def _on_own(self, step) -> None:
        """Publish what the leg does on its own: the events, a pose through the same checks as
        any target (the other legs where the leg last knew them), its state."""
        for kind, level, text, detail in step.events:
            self.event(kind, text, level, **detail)
        q = self.decider.q[self.leg]
        state = None
        if step.q is not None:
            own = self._own_targets(step.q)
            state, q_ok = self.decider.decide(own)
            if q_ok is not None:
                self.publish(self.servo_key, servo_command(self.k, self.leg, q_ok, own))
                q, state = q_ok, None
        if state is None and step.status:
            foot = tuple(float(v) for v in self.k.forward(q))
            state = m.LegState(leg=self.leg, status=step.status, reason=step.reason, targets_seq=self.last_seq,
                               foot_mm=foot, joint_rad=tuple(float(v) for v in q))
        if state is not None:
            self.publish(self.state_key, state)
            self.counts[state.status] = self.counts.get(state.status, 0) + 1

    def _own_targets(self, q) -> m.FootTargets:
        """A targets message putting this leg at joint angles q and the others where this node
        last knew them (its decider's model), as the last targets it followed."""
        feet = {n: tuple(float(v) for v in self.decider.robot.legs[n].forward(q if n == self.leg else self.decider.q[n]))
                for n in m.LEGS}
        return m.FootTargets(seq=max(self.last_seq, 0), stamp_ns=0, gait="stand", mode="halt", feet=m.PerLeg3(**feet),
                             contact=m.PerLegBool(**{n: n != self.leg for n in m.LEGS}), phase=0.0,
                             leg_phase=m.PerLegFloat(0.0, 0.0, 0.0, 0.0), margin_mm=0.0, com_xy=(0.0, 0.0),
                             body_xyz=(0.0, 0.0, 0.0), body_rpy=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0))

    def _on_estop(self, engaged: bool, msg: m.Estop) -> None:
        if engaged != self.estop:
            self.estop = engaged
            self.event("estop", f"{'holding: estop' if engaged else 'estop released'} ({msg.source or 'unknown'}: {msg.reason})",
                       "warning" if engaged else "info")

    def handle_targets(self, msg: m.FootTargets) -> None:
        """Decide on one targets message and publish the result (the worker calls this)."""
        with self._lock:
            follow, events = self.watch.targets(msg, time.monotonic(), self.decider.q[self.leg])
            for kind, level, text, detail in events:
                self.event(kind, text, level, **detail)
            if not follow:  # on its own: late targets, or a planner that has not started from here
                return
            self.last_seq = msg.seq
            if self.estop:  # hold: no decision, the model of the legs stays where they are
                q_held = self.decider.q[self.leg]
                state = m.LegState(leg=self.leg, status="estop", reason="estop engaged: holding", targets_seq=msg.seq,
                                   foot_mm=tuple(float(v) for v in getattr(msg.feet, self.leg)),
                                   joint_rad=tuple(float(v) for v in q_held))
                q = None
            else:
                state, q = self.decider.decide(msg)
            if q is not None:
                self.publish(self.servo_key, servo_command(self.k, self.leg, q, msg))
            self.publish(self.state_key, state)
            self.counts[state.status] = self.counts.get(state.status, 0) + 1
            if state.status != self._last_status and state.status not in ("ok", "clamped"):
                self.event(state.status, f"{self.leg} holds: {state.reason}", "warning", targets_seq=msg.seq)
            self._last_status = state.status if state.status not in ("ok", "clamped") else "ok"
