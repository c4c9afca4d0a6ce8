"""A leg on its own: what a leg node does when it loses the planner (no clock, no bus: the node
hands it the time, the targets and the planner's liveliness, and publishes what it returns).

The planner is lost when its liveliness token goes, or when no targets have come for
``timeout_s`` (a cut link keeps a token alive for the transport's lease, ~10 s), counted only
over polls that came on time: a process stalled as a whole (a loaded machine: the planner's
thread stalled too) is not a lost planner. Then, once:
the event ``planner_lost``, and the leg acts alone: its foot goes straight down to the ground
at its current x/y (the ground as the planner last had it under this leg: the foot's height the
last time it was in stance), on a straight line timed under the servo's rated speed
(`leg.motion.plan_line`), each sample through the leg node's own checks; then it holds there.

It follows a planner again only from fresh targets: once its foot is down, from a planner that
is alive, whose targets say it started again from where the legs are (their ``sync`` differs from
the one the leg lost: targets delivered late from before the loss never do) and put this foot
where it is (no jump). Until then it ignores targets and says where it is (``planner_lost``
states), which is what such a planner starts from.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core import messages as m

from .motion import MotionError, Trajectory, plan_line

# fresh targets put the foot where it is: the planner starts from the pose the leg itself said,
# so only rounding separates them (a planner that started from an older state, one delivered late
# after a partition, is off by more: the leg waits for it to catch up)
MATCH_MM = 0.01
STATE_PERIOD_S = 0.1  # while on its own and still: how often the leg says where it is


@dataclass
class Step:
    """What the leg node does now: say the events, command q (None: nothing to command), and
    publish a state when ``status`` is set (with ``reason``)."""

    events: list[tuple[str, str, str, dict]] = field(default_factory=list)
    q: np.ndarray | None = None
    status: str = ""
    reason: str = ""


class PlannerWatch:
    def __init__(self, k, leg: str, stance_foot_mm, timeout_s: float, speed_mm_s: float = 60.0, rate_hz: float = 50.0):
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be positive, got {timeout_s}")
        self.k, self.leg = k, leg
        self.timeout_s, self.speed_mm_s, self.rate_hz = timeout_s, speed_mm_s, rate_hz
        self.ground_z = float(stance_foot_mm[2])
        self.lost = False
        self.alive: bool | None = None  # the planner's liveliness token (None: not heard of)
        self.last_targets: float | None = None  # when targets last came (None: never)
        self.sync = 0  # of the targets followed last
        self.lost_sync: int | None = None
        self.why = ""
        self._descent: Trajectory | None = None
        self._t = 0.0  # time along the descent
        self._polled: float | None = None
        self._quiet = 0.0  # seconds of on-time polls with no targets
        self._said: float | None = None

    @property
    def holding(self) -> bool:
        """Lost, and the foot is where it goes (down, or as far as it could)."""
        return self.lost and self._descent is None

    def planner_alive(self, alive: bool, now: float) -> None:
        self.alive = alive

    def targets(self, msg: m.FootTargets, now: float, q) -> tuple[bool, list]:
        """Targets came at now; q: the leg's pose. (follow them?, events)."""
        if not self.lost:
            self.last_targets, self._quiet = now, 0.0
            self.sync = msg.sync
            if getattr(msg.contact, self.leg):
                self.ground_z = float(getattr(msg.feet, self.leg)[2])
            return True, []
        foot = self.k.forward(np.asarray(q, dtype=float))
        target = np.asarray(getattr(msg.feet, self.leg), dtype=float)
        fresh = (self.holding and self.alive is not False and msg.sync != self.lost_sync
                 and float(np.linalg.norm(target - foot)) <= MATCH_MM)
        if not fresh:
            return False, []
        self.lost, self.last_targets, self.sync, self._quiet = False, now, msg.sync, 0.0
        return True, [("planner_back", "info", f"{self.leg} follows the planner again (it started from where the feet are)",
                       {"leg": self.leg, "sync": msg.sync})]

    def poll(self, now: float, q, hold: bool = False) -> Step:
        """Called every 1/rate_hz or so with the leg's pose q; ``hold`` (the estop): no motion,
        the descent waits."""
        dt = 0.0 if self._polled is None else max(0.0, now - self._polled)
        self._polled = now
        if self.last_targets is not None:
            self._quiet += min(dt, 2.0 / self.rate_hz)  # a late poll counts as two periods at most
        if not self.lost:
            why = self._loss(now)
            if not why:
                return Step()
            return self._lose(now, q, why, hold)
        if self._descent is not None:
            if not hold:
                self._t += dt
            tr = self._descent
            qs = np.array([np.interp(min(self._t, tr.t_s[-1]), tr.t_s, tr.angles[:, j]) for j in range(3)])
            if self._t >= tr.t_s[-1]:
                self._descent = None
            return Step(q=None if hold else qs, status="planner_lost", reason=self._reason(now))
        if self._said is None or now - self._said >= STATE_PERIOD_S:
            self._said = now
            return Step(status="planner_lost", reason=self._reason(now))
        return Step()

    def _loss(self, now: float) -> str:
        if self.alive is False and self.last_targets is not None:
            return "its liveliness token is gone"
        if self.last_targets is not None and self._quiet > self.timeout_s:
            return f"no targets for {now - self.last_targets:.2f} s"
        return ""

    def _lose(self, now: float, q, why: str, hold: bool) -> Step:
        self.lost, self.lost_sync, self.why, self._t, self._said = True, self.sync, why, 0.0, None
        q = np.asarray(q, dtype=float)
        foot = self.k.forward(q)
        goal = np.array([foot[0], foot[1], self.ground_z])
        events = []
        self._descent = None
        if foot[2] > self.ground_z + 0.05:
            try:
                self._descent = plan_line(self.k, q, goal, self.speed_mm_s, self.rate_hz)
            except MotionError as e:
                events.append(("unreachable", "warning", f"{self.leg} cannot put its foot down on its own: {e}; holding",
                               {"leg": self.leg}))
        down = f"putting the foot down at ({foot[0]:.1f}, {foot[1]:.1f}) to z {self.ground_z:.1f} mm" \
            if self._descent is not None else "holding"
        events.insert(0, ("planner_lost", "error", f"{self.leg} lost the planner ({why}): {down}",
                          {"leg": self.leg, "why": why, "foot_mm": [float(v) for v in foot], "ground_z_mm": self.ground_z}))
        step = self.poll(now, q, hold)
        step.events = events + step.events
        return step

    def _reason(self, now: float) -> str:
        what = "putting the foot down" if self._descent is not None else "holding, foot down"
        return f"planner lost ({self.why}): {what}; following it again once it starts from where the feet are"
