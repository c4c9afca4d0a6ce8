"""Which robots are on the bus: `quadarm robots`.

A robot is a namespace (or the robot with none) that has at least one of a robot's own nodes
alive (planner, a leg, a bridge, the physics world), from their liveliness tokens: it is listed
as long as one is alive, and goes as soon as the last one's token goes (a node that closes
says so at once; one that dies, when its session's lease runs out). Each robot's gait and mode
come from its planner's last targets, the age of its last command from when the roster last
saw one on its cmd/ topics (none seen since it started: None).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import zenoh

from core import messages as m

ROBOT_NODES = ("planner", "leg/", "bridge/", "sim")  # a robot's own nodes (the others: teleop, estop, viewer, the CLI's)
COMMANDS = (m.CMD_VELOCITY, m.CMD_POSE, m.CMD_LEG)
ALIVE_ROOT = m.ALIVE.format(node="")


def is_robot_node(node: str) -> bool:
    return any(node == n or (n.endswith("/") and node.startswith(n)) for n in ROBOT_NODES)


@dataclass
class RobotInfo:
    name: str | None  # its namespace; None: the robot with no namespace
    nodes: list[str]  # every node alive in its namespace (planner, leg/fl, ..., teleop)
    gait: str | None = None
    mode: str | None = None
    command_age_s: float | None = None

    def row(self) -> dict:
        return {"name": self.name, "nodes": self.nodes, "gait": self.gait, "mode": self.mode,
                "command_age_s": None if self.command_age_s is None else round(self.command_age_s, 3)}


@dataclass
class _Seen:
    nodes: set[str] = field(default_factory=set)
    targets: m.FootTargets | None = None
    command_at: float | None = None


class Roster:
    """Watches every robot on an open session (every namespace, and the robot with none) until
    `close`; `robots()` is what it knows now. Not a Node: it has no token of its own, so it
    never lists itself."""

    def __init__(self, session):
        self._lock = threading.Lock()
        self._seen: dict[str | None, _Seen] = {}
        self._subs = []
        for k in m.keys_in(None, m.ALIVE.format(node="**"), all_robots=True):
            self._subs.append(session.liveliness().declare_subscriber(k, self._on_alive, history=True))
        for k in m.keys_in(None, m.GAIT_TARGETS.key, all_robots=True):
            self._subs.append(session.declare_subscriber(k, self._on_targets))
        for t in COMMANDS:
            for k in m.keys_in(None, t.wildcard, all_robots=True):
                self._subs.append(session.declare_subscriber(k, self._on_command))

    def _robot(self, key: str) -> tuple[_Seen, str]:
        ns, local = m.split_key(key)
        return self._seen.setdefault(ns, _Seen()), local

    def _on_alive(self, sample) -> None:
        with self._lock:
            seen, local = self._robot(str(sample.key_expr))
            node = local[len(ALIVE_ROOT):]
            if sample.kind == zenoh.SampleKind.PUT:
                seen.nodes.add(node)
            else:
                seen.nodes.discard(node)

    def _on_targets(self, sample) -> None:
        try:
            msg = m.decode(sample.payload.to_bytes(), m.FootTargets)
        except m.DecodeError:
            return
        with self._lock:
            self._robot(str(sample.key_expr))[0].targets = msg

    def _on_command(self, sample) -> None:
        with self._lock:
            self._robot(str(sample.key_expr))[0].command_at = time.monotonic()

    def robots(self) -> list[RobotInfo]:
        """The robots alive now, by name (the robot with no namespace first)."""
        now = time.monotonic()
        out = []
        with self._lock:
            for ns, seen in self._seen.items():
                if not any(is_robot_node(n) for n in seen.nodes):
                    continue
                t = seen.targets
                out.append(RobotInfo(ns, sorted(seen.nodes), t.gait if t else None, t.mode if t else None,
                                     None if seen.command_at is None else now - seen.command_at))
        return sorted(out, key=lambda r: (r.name is not None, r.name or ""))

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self._subs.clear()


def robots_on(session, wait_s: float = 1.0) -> list[RobotInfo]:
    """The robots alive on the bus, after watching it for ``wait_s`` seconds (for the planners'
    targets and the commands to come by)."""
    roster = Roster(session)
    try:
        time.sleep(wait_s)
        return roster.robots()
    finally:
        roster.close()


def table(robots: list[RobotInfo], waited_s: float | None = None) -> list[str]:
    """The robots as lines for a person: name, gait/mode, last command's age, nodes alive."""
    if not robots:
        return ["no robot alive on the bus"]
    lines = [f"{'robot':12s} {'gait/mode':14s} {'command':12s} nodes"]
    for r in robots:
        gait = f"{r.gait}/{r.mode}" if r.gait else "-"
        if r.command_age_s is not None:
            cmd = f"{r.command_age_s:.1f} s ago"
        else:
            cmd = f"none in {waited_s:g} s" if waited_s is not None else "none seen"
        own = [n for n in r.nodes if is_robot_node(n)]
        others = [n for n in r.nodes if not is_robot_node(n)]
        nodes = f"{len(own)}: {' '.join(own)}" + (f" (and {' '.join(others)})" if others else "")
        lines.append(f"{r.name or '(none)':12s} {gait:14s} {cmd:12s} {nodes}")
    return lines
