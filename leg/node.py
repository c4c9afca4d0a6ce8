"""The leg node: one per leg. It takes the planner's foot targets, solves its own foot, checks
everything, and publishes servo commands only when the command is safe.

Checks, in order: the IK with joint limits and the protection envelope (leg.kinematics), its
links against the body, and its links against the other three legs' links. The other legs'
links are computed from the same targets message (each node solves all four feet, each from
its model of that leg's last safe pose), so all four nodes decide on the same data in the
same tick: two legs that would collide both refuse. An unsafe command is never published:
the leg holds its last safe pose and says why on its state topic and quadarm/events.

Leg nodes that share a process share that work (`LegNodes`): one subscriber to the targets,
one decision per message for all the legs it hosts, each leg still its own node on the bus
(its liveliness token, its topics, its events). A leg node alone in its process (on another
machine, say) is a `LegNode` that subscribes for itself; the decision is the same code.
It watches the planner (`leg.loss.PlannerWatch`): when the planner's liveliness goes or its
targets stop, the leg puts its foot down on its own, through the same checks, and holds; it
follows a planner again only from fresh targets that start from where its foot is.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from core import messages as m
from core.bus import Node

from .collision import LegShape, box_clearance_one, describe_parts, pair_clearance_one
from .kinematics import INVALID
from .loss import PlannerWatch

# A leg's state goes out when its status or reason changes and otherwise on every STATE_EVERY-th
# targets message (20 Hz at 100 Hz): a state per tick would be four of a tick's nine messages, for
# readers (a person, teleop, the recording) that need the changes, not a copy of every ok.
STATE_EVERY = 5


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
        # the same, as plain floats for the tick's scalar checks (built once, not per tick)
        self._shapes = [LegShape.of(n, robot.legs[n], robot.mounts[n]) for n in m.LEGS]
        self._box = (tuple(map(float, self.body_lo)), tuple(map(float, self.body_hi)))

    # Leg nodes that share a process (and a robot) get the same targets and hold the same
    # model of the four legs, so they would compute the same verdicts: the first one to see a
    # message computes them, the others reuse them (keyed by the message and the model).
    # (`LegNodes` asks one decider for all its legs at once; this serves separate deciders.)
    _shared: dict[int, tuple[tuple, tuple]] = {}
    _shared_lock = threading.Lock()

    def decide(self, targets: m.FootTargets) -> tuple[m.LegState, np.ndarray | None]:
        """State for this leg, and the joint angles to command (None: hold)."""
        return self.decide_legs(targets, (self.leg,))[0]

    def decide_legs(self, targets: m.FootTargets, legs, held=()) -> list[tuple[m.LegState, np.ndarray | None]]:
        """`decide` for several legs from one computation of the verdicts (this decider's
        model holds all four legs): per leg in ``legs``, its state and the angles to command.
        ``held``: legs of this model that do not follow these targets (on their own): they are
        checked against where they are, and their model stays."""
        current = tuple(tuple(self.q[n].tolist()) for n in m.LEGS)
        held = tuple(n for n in m.LEGS if n in held)
        key = (targets.seq, targets.stamp_ns, current, targets.feet, held)
        with self._shared_lock:
            hit = self._shared.get(id(self.robot))
            if hit is not None and hit[0] == key:
                verdict, poses = hit[1]
            else:
                verdict, poses = self._verdicts(targets, current, held)
                self._shared[id(self.robot)] = (key, (verdict, poses))
        for i, n in enumerate(m.LEGS):
            if verdict[n][0] in ("ok", "clamped") and n not in held:
                self.q[n] = np.array(poses[i])
        out = []
        for leg in legs:
            status, reason = verdict[leg]
            q = self.q[leg]
            state = m.LegState(leg=leg, status=status, reason=reason, targets_seq=targets.seq,
                               foot_mm=getattr(targets.feet, leg), joint_rad=tuple(q.tolist()))
            out.append((state, q.copy() if status in ("ok", "clamped") else None))
        return out

    def _solve(self, feet, current) -> list[tuple[str, str, tuple | None, tuple | None]]:
        """Per leg (status, reason or clamp note, angles or None, the pose's points or None):
        ok / clamped / unreachable / invalid, as `Robot.solve_feet` says (its batch answer is
        the reference). The scalar IK answers the plain case; anything else (a clamp, a
        refusal) asks the batch IK, which says why."""
        out = []
        for shape, foot, cur in zip(self._shapes, feet, current):
            k = shape.k
            found = k.inverse_checked_points_one(foot[0], foot[1], foot[2], cur)
            if found is not None:
                out.append(("ok", "", *found))
                continue
            r = k.inverse(np.asarray(foot, dtype=float), current=np.asarray(cur))
            if r.ok:
                clamped = bool(r.clamped)
                out.append(("clamped" if clamped else "ok", str(r.notes.item()) if clamped else "", tuple(r.angles.tolist()), None))
            else:
                out.append(("invalid" if int(r.status) == INVALID else "unreachable", str(r.reasons.item()), None, None))
        return out

    def _verdicts(self, targets: m.FootTargets, current: tuple, held: tuple = ()):
        """(status, reason) of every leg, and the poses they would take (a leg in ``held``:
        the pose it has)."""
        feet = [getattr(targets.feet, n) for n in m.LEGS]
        solved = self._solve(feet, current)
        for i, n in enumerate(m.LEGS):
            if n in held:
                solved[i] = ("ok", "", current[i], None)
        verdict = {n: (s[0], s[1]) for n, s in zip(m.LEGS, solved)}
        held = current
        poses = [s[2] if s[2] is not None else held[i] for i, s in enumerate(solved)]
        points = [s[3] for s in solved]  # of the solved poses, from the IK's own link check
        lo, hi = self._box
        clear = self.clearance
        # A leg refused now holds its last safe pose, so the others are checked against that:
        # repeat until no verdict changes (each round can only refuse more legs).
        caps = [None] * len(m.LEGS)
        between: dict[tuple[int, int], tuple[float, int, int]] = {}
        for _ in range(len(m.LEGS)):
            changed = False
            for i, shape in enumerate(self._shapes):
                if caps[i] is None:
                    caps[i] = shape.capsules(poses[i], points[i])
                    for key in [p for p in between if i in p]:  # its pairs are measured again
                        del between[key]
            for i, n in enumerate(m.LEGS):
                if verdict[n][0] not in ("ok", "clamped"):
                    continue
                body = box_clearance_one(caps[i], lo, hi, enough=clear) - clear
                if body < 0:
                    verdict[n] = ("collision", f"{n} would hit the body ({-body:.1f} mm inside the clearance)")
                    changed = True
                    continue
                # the closest other leg (the first of equals, as argmin), if closer than allowed
                best_j, best = -1, math.inf
                for j in range(len(m.LEGS)):
                    if j == i:
                        continue
                    a, b = min(i, j), max(i, j)
                    if (a, b) not in between:
                        between[(a, b)] = pair_clearance_one(caps[a], caps[b], enough=clear)
                    if between[(a, b)][0] < best:
                        best_j, best = j, between[(a, b)][0]
                if best < clear:
                    a, b = min(i, best_j), max(i, best_j)
                    _, pa, pb = between[(a, b)]
                    verdict[n] = ("collision", f"{describe_parts(m.LEGS[a], pa, m.LEGS[b], pb)} would come {best:.1f} mm apart "
                                               f"(at least {clear:g} mm)")
                    changed = True
            for i, n in enumerate(m.LEGS):
                if verdict[n][0] not in ("ok", "clamped") and poses[i] is not held[i]:
                    poses[i], points[i] = held[i], None
                    caps[i] = None
            if not changed:
                break
        return verdict, poses


def servo_command(k, leg: str, q, targets: m.FootTargets) -> m.ServoCommand:
    """The servo command of checked joint angles q (rad) of leg (its `LegKinematics` k), in
    answer to targets: the angles, the servo degrees and the pulses of the leg's servo map."""
    q = tuple(q.tolist() if isinstance(q, np.ndarray) else map(float, q))
    servo, pulse = k.servos.command_one(q)
    return m.ServoCommand(leg=leg, joint_rad=q, servo_deg=servo, pulse_us=pulse,
                          targets_seq=targets.seq, targets_stamp_ns=targets.stamp_ns)


class LegNode(Node):
    """Subscribes quadarm/gait/targets and the estop; publishes quadarm/leg/{leg}/servo
    and quadarm/leg/{leg}/state; watches the planner and puts its foot down on its own when
    it goes. ``subscribe=False``: a `LegNodes` of several legs subscribes for it and hands it
    its decisions (``decider``: theirs, shared)."""

    def __init__(self, session, robot, leg: str, decider: LegDecider | None = None, subscribe: bool = True,
                 lock: threading.Lock | None = None):
        """``subscribe=False`` (a `LegNodes`): no subscription and no watch thread of its own;
        the LegNodes hands it the targets and polls its watch (`poll_watch`). ``lock``: the
        lock that guards its planner watch and its decider (a `LegNodes`: theirs, one for all
        its legs, as they share the decider)."""
        super().__init__(session, f"leg/{leg}")
        self.decider = decider or LegDecider(robot, leg)
        self.leg = leg
        self.k = robot.legs[leg]
        self.watch = PlannerWatch(self.k, leg, robot.stance_foot_mm, robot.gait.targets_timeout_s)
        self.last_seq = -1  # of the targets followed last
        self.estop = False
        self.counts: dict[str, int] = {}
        self._last_status = "ok"
        self._last_state: tuple[str, str] | None = None  # (status, reason) last published
        self._since_state = 0
        # The watch, the decider's model and the estop flag are read and changed under this
        # lock only: by the targets, the watch's clock and the planner's liveliness.
        self._lock = lock or threading.Lock()
        self.servo_key = m.LEG_SERVO.of(leg)
        self.state_key = m.LEG_STATE.of(leg)
        self.declare(self.servo_key, self.state_key)
        # Targets are decided as they are delivered (Node.subscribe direct): in the planner's
        # process inside its put, in a process of their own in zenoh's receiving thread. There
        # is no queue here to fall behind in; a node slower than the planner lets zenoh drop
        # (never pile up) messages. `superseded` (messages skipped for newer ones) stays 0.
        self.superseded = 0
        self._stop = threading.Event()
        self._watcher = None
        self.on_liveliness(m.ALIVE.format(node="planner"), self._on_planner_alive)
        if subscribe:
            self.latch(m.ESTOP_ENGAGE, m.ESTOP_RELEASE, self._on_estop)
            self.subscribe(m.GAIT_TARGETS, self._on_targets, direct=True)
            self._watcher = threading.Thread(target=self._watch, name=f"leg-{leg} watch", daemon=True)
            self._watcher.start()

    def _on_targets(self, key: str, msg: m.FootTargets) -> None:
        self.handle_targets(msg)

    def stop(self) -> None:
        """Stop watching the planner (a launcher shutting the robot down: the planner going
        away is no news then); close() follows."""
        self._stop.set()

    @property
    def stopped(self) -> bool:
        """Stopped (`stop`) or closed: its planner watch is no longer polled."""
        return self._stop.is_set()

    def close(self) -> None:
        self._stop.set()
        if self._watcher is not None and threading.current_thread() is not self._watcher:
            self._watcher.join(timeout=2.0)
        super().close()

    def _on_planner_alive(self, key: str, alive: bool) -> None:
        with self._lock:
            self.watch.planner_alive(alive, time.monotonic())

    def _watch(self) -> None:
        """The planner watch's clock (a leg alone in its process)."""
        while not self._stop.wait(1.0 / self.watch.rate_hz):
            self.poll_watch()

    def poll_watch(self) -> None:
        """One poll of the planner watch: on its own, the leg moves and speaks from here."""
        if self.stopped:
            return
        try:
            with self._lock:
                self._on_own(self.watch.poll(time.monotonic(), self.decider.q[self.leg], hold=self.estop))
        except Exception as e:
            self.report_error(f"the planner watch of {self.leg}", e)

    def decide(self, msg: m.FootTargets) -> tuple[m.LegState, np.ndarray | None]:
        """This leg's own decision on msg (its state, the angles to command or None), whichever
        leg its decider (shared with the other legs of a `LegNodes`) was made for."""
        return self.decider.decide_legs(msg, (self.leg,))[0]

    def _on_own(self, step) -> None:
        """Publish what the leg does on its own: the events, a pose through the same checks as
        any target (the other legs where the leg last knew them), its state."""
        for kind, level, text, detail in step.events:
            self.event(kind, text, level, **detail)
        q = self.decider.q[self.leg]
        state = None
        if step.q is not None:
            own = self._own_targets(step.q)
            state, q_ok = self.decide(own)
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
        with self._lock:
            changed, self.estop = engaged != self.estop, engaged
        if changed:
            self.event("estop", f"{'holding: estop' if engaged else 'estop released'} ({msg.source or 'unknown'}: {msg.reason})",
                       "warning" if engaged else "info")

    def follows(self, msg: m.FootTargets) -> bool:
        """Whether this leg follows msg (the planner watch's verdict, its events said); the
        caller holds the lock."""
        follow, events = self.watch.targets(msg, time.monotonic(), self.decider.q[self.leg])
        for kind, level, text, detail in events:
            self.event(kind, text, level, **detail)
        if follow:
            self.last_seq = msg.seq
        return follow

    def holding(self, msg: m.FootTargets) -> m.LegState:
        """The state of a leg held by the estop: no decision, the model of the legs stays."""
        return m.LegState(leg=self.leg, status="estop", reason="estop engaged: holding", targets_seq=msg.seq,
                          foot_mm=getattr(msg.feet, self.leg), joint_rad=tuple(self.decider.q[self.leg].tolist()))

    def handle_targets(self, msg: m.FootTargets) -> None:
        """Decide on one targets message and publish the result."""
        with self._lock:
            if not self.follows(msg):  # on its own: late targets, or a planner that has not started from here
                return
            self.answer(msg, self.holding(msg), None) if self.estop else self.answer(msg, *self.decide(msg))

    def answer(self, msg: m.FootTargets, state: m.LegState, q) -> None:
        """Publish a decision: the servo command when q is not None, the state when it says
        something new (or STATE_EVERY messages after the last), an event when the leg holds."""
        self.command(msg, q)
        self.report(msg, state)

    def command(self, msg: m.FootTargets, q) -> None:
        """The servo command of a decision (none when q is None: the leg holds)."""
        if q is not None:
            self.publish(self.servo_key, servo_command(self.k, self.leg, q, msg))

    def report(self, msg: m.FootTargets, state: m.LegState) -> None:
        """The rest of `answer`: the state when it says something new, an event when the leg holds."""
        said = (state.status, state.reason)
        self._since_state += 1
        if said != self._last_state or self._since_state >= STATE_EVERY:
            self.publish(self.state_key, state)
            self._last_state, self._since_state = said, 0
        self.counts[state.status] = self.counts.get(state.status, 0) + 1
        if state.status != self._last_status and state.status not in ("ok", "clamped"):
            self.event(state.status, f"{self.leg} holds: {state.reason}", "warning", targets_seq=msg.seq)
        self._last_status = state.status if state.status not in ("ok", "clamped") else "ok"


class LegNodes:
    """The leg nodes of one process: one `LegNode` per leg (each its own node on the bus), one
    subscriber to the targets and to the estop for all of them, and one decision per targets
    message for all of them (`LegDecider.decide_legs`), in the thread that delivers it, and one
    thread that polls every leg's planner watch. The estop holds every leg of the process alike.

    One lock guards them all (the decider they share, every leg's planner watch and estop
    flag): a targets message, a poll of the watches and the planner's liveliness are never
    taken at the same time. Each leg publishes only its own decision (the decider was made for
    the first leg: `LegNode.decide` asks it for the leg's own)."""

    def __init__(self, session, robot, legs=m.LEGS):
        legs = tuple(legs)
        self.decider = LegDecider(robot, legs[0])
        self.nodes: dict[str, LegNode] = {}
        self._stop = threading.Event()
        self._watcher: threading.Thread | None = None
        self._lock = threading.Lock()
        try:
            for n in legs:
                self.nodes[n] = LegNode(session, robot, n, decider=self.decider, subscribe=False, lock=self._lock)
            host = self.nodes[legs[0]]  # its subscriptions serve them all
            self.estop = False
            host.latch(m.ESTOP_ENGAGE, m.ESTOP_RELEASE, self._on_estop)
            host.subscribe(m.GAIT_TARGETS, self._on_targets, direct=True)
            self._watcher = threading.Thread(target=self._watch, name="legs watch", daemon=True)
            self._watcher.start()
        except BaseException:
            self.close()
            raise

    def _watch(self) -> None:
        """One clock for the planner watches of all the legs (a thread per leg was four
        wake-ups where one does). Each poll takes the lock the legs share."""
        period = 1.0 / next(iter(self.nodes.values())).watch.rate_hz
        while not self._stop.wait(period):
            if all(node.stopped for node in self.nodes.values()):  # stopped or closed one by one
                return
            for node in self.nodes.values():
                node.poll_watch()

    def _on_estop(self, engaged: bool, msg: m.Estop) -> None:
        for node in self.nodes.values():
            node._on_estop(engaged, msg)
        with self._lock:
            self.estop = engaged

    def _on_targets(self, key: str, msg: m.FootTargets) -> None:
        with self._lock:
            following = [n for n, node in self.nodes.items() if node.follows(msg)]  # the others are on their own
            if self.estop or any(node.estop for node in self.nodes.values()):
                for n in following:
                    self.nodes[n].answer(msg, self.nodes[n].holding(msg), None)
                return
            alone = tuple(n for n in self.nodes if n not in following)
            decided = list(zip(following, self.decider.decide_legs(msg, tuple(following), held=alone)))
            # every leg's servo command before any leg's state: the bridges wait for the commands
            # (the tick's latency is its last command's), nobody on the tick's path for a state
            for n, (state, q) in decided:
                self.nodes[n].command(msg, q)
            for n, (state, q) in decided:
                self.nodes[n].report(msg, state)

    @property
    def name(self) -> str:
        """``legs/fl,fr,rl,rr``: what a launcher calls this process's leg nodes."""
        return "legs/" + ",".join(self.nodes)

    def __getitem__(self, leg: str) -> LegNode:
        return self.nodes[leg]

    def values(self):
        return self.nodes.values()

    def close(self) -> None:
        self._stop.set()
        if self._watcher is not None and threading.current_thread() is not self._watcher:
            self._watcher.join(timeout=2.0)
        for node in reversed(list(self.nodes.values())):
            node.close()
