"""What the page shows, gathered from the bus: the planner's last targets (mode, gait, velocity,
margin, the feet and the mass centre seen from above, in the body frame), each leg's state, the
latest events and the estop. Bus callbacks write, the server reads `snapshot()` ten times a
second; a lock between them."""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from typing import Callable

from core import messages as m
from core.bus import Node
from gait.robot import Robot

EVENTS_KEPT = 5
STALE_S = 1.0  # no targets for this long: the page says the planner is not heard from


def body_outline(robot: Robot) -> dict:
    """The body's box and each leg's mount seen from above (mm, body frame: x forward, y left)."""
    lo, hi = robot.body.box_lo.tolist(), robot.body.box_hi.tolist()
    return {"box": [lo[0], lo[1], hi[0], hi[1]],
            "mounts": {n: [round(v, 1) for v in robot.mounts[n].xyz.tolist()[:2]] for n in m.LEGS},
            "stance": {n: [round(v, 1) for v in p.tolist()[:2]] for n, p in robot.neutral_feet_body().items()}}


def top_view(robot: Robot, t: m.FootTargets) -> dict:
    """The feet (body frame, mm), which are in contact, and the mass centre's ground point."""
    feet = {n: robot.mounts[n].to_body(getattr(t.feet, n)) for n in m.LEGS}
    yaw = t.body_rpy[2]
    dx, dy = t.com_xy[0] - t.body_xyz[0], t.com_xy[1] - t.body_xyz[1]
    c, s = math.cos(yaw), math.sin(yaw)
    return {"feet": {n: [round(float(p[0]), 1), round(float(p[1]), 1)] for n, p in feet.items()},
            "contact": {n: bool(getattr(t.contact, n)) for n in m.LEGS},
            "com": [round(c * dx + s * dy, 1), round(-s * dx + c * dy, 1)]}


class Status:
    """Follows one robot's bus through ``node`` (its namespace is the node's)."""

    def __init__(self, node: Node, robot: Robot, on_estop: Callable[[bool], None] = lambda engaged: None,
                 clock: Callable[[], float] = time.monotonic):
        self.node, self.robot, self.on_estop, self.clock = node, robot, on_estop, clock
        self._lock = threading.Lock()
        self._targets: m.FootTargets | None = None
        self._targets_at = -math.inf
        self._legs: dict[str, dict] = {}
        self._events: deque[dict] = deque(maxlen=EVENTS_KEPT)
        self._estop: dict | None = None
        node.subscribe(m.GAIT_TARGETS, self._on_targets)
        node.subscribe(m.LEG_STATE, self._on_leg)
        node.subscribe(m.EVENTS, self._on_event)
        node.latch(m.ESTOP_ENGAGE, m.ESTOP_RELEASE, self._on_estop)

    def _on_targets(self, key: str, t: m.FootTargets) -> None:
        with self._lock:
            self._targets, self._targets_at = t, self.clock()

    def _on_leg(self, key: str, s: m.LegState) -> None:
        with self._lock:
            self._legs[s.leg] = {"status": s.status, "reason": s.reason}

    def _on_event(self, key: str, e: m.Event) -> None:
        with self._lock:
            self._events.append({"source": e.source, "level": e.level, "message": e.message})

    def _on_estop(self, engaged: bool, msg: m.Estop) -> None:
        with self._lock:
            self._estop = {"source": msg.source, "reason": msg.reason} if engaged else None
        self.on_estop(engaged)

    @property
    def estop(self) -> dict | None:
        with self._lock:
            return self._estop

    def snapshot(self) -> dict:
        with self._lock:
            t, at, legs, events, estop = self._targets, self._targets_at, dict(self._legs), list(self._events), self._estop
        out: dict = {"legs": legs, "events": events, "estop": estop, "planner": t is not None and self.clock() - at < STALE_S}
        if t is not None:
            out.update(mode=t.mode, gait=t.gait, velocity=[round(v, 3) for v in t.velocity],
                       margin_mm=round(t.margin_mm, 1) if t.margin_mm > -1e8 else None, **top_view(self.robot, t))
        return out
