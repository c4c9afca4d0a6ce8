"""Which robots are on the bus (`quadarm robots`), and who of a robot hears a command
(`Hearers`: its planner and leg nodes alive, for estop, pose, leg move and teleop).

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
from dataclasses import dataclass

from core import messages as m
from core.bus import PLANNER, SESSION_NAMESPACE, Alive, robot_name, settle, undeclare

# a robot's own nodes, as they name themselves (GaitNode, LegNode, BridgeNode, WorldNode); the
# others are the commanders and watchers (teleop, estop, viewer, the CLI's)
WORLD = "sim"
ROBOT_NODES = (PLANNER, "leg/", "bridge/", WORLD)
COMMANDS = (m.CMD_VELOCITY, m.CMD_POSE, m.CMD_LEG)


def is_robot_node(node: str) -> bool:
    return any(node == n or (n.endswith("/") and node.startswith(n)) for n in ROBOT_NODES)


def leg_node(leg: str) -> str:
    return f"leg/{leg}"


def bridge_node(leg: str) -> str:
    return f"bridge/{leg}"


def walk_nodes(world: bool = False) -> list[str]:
    """The robot's nodes that `quadarm walk` runs: the planner, four legs, four bridges (and with
    a world, its node)."""
    return [PLANNER, *map(leg_node, m.LEGS), *map(bridge_node, m.LEGS), *([WORLD] if world else [])]


def hearers(nodes) -> str | None:
    """Who among a robot's nodes alive hears its commands and its estop, for a person; None when
    neither the planner nor any leg node is alive.

    >>> hearers({"planner", "leg/fl", "leg/fr", "leg/rl", "bridge/fl"})
    'the planner and legs fl, fr, rl (no leg node rr)'
    >>> hearers({"leg/fl", "leg/fr", "leg/rl", "leg/rr"}), hearers({"planner"})
    ('legs fl, fr, rl, rr (no planner)', 'the planner (no leg node fl, fr, rl, rr)')
    """
    planner = PLANNER in nodes
    legs = [n for n in m.LEGS if leg_node(n) in nodes]
    if not planner and not legs:
        return None
    said = " and ".join((["the planner"] if planner else []) + ([f"leg{'s' if len(legs) > 1 else ''} {', '.join(legs)}"] if legs else []))
    missing = ([] if planner else ["planner"]) + (["leg node " + ", ".join(n for n in m.LEGS if n not in legs)] if len(legs) < 4 else [])
    return said + (f" (no {', no '.join(missing)})" if missing else "")


def nobody_hears(robot: str, what: str = "planner or leg node") -> str:
    """What to tell a person whose command nobody hears: no such node alive in that robot (as
    `core.bus.robot_name` says it, or "any robot")."""
    return (f"no {what} of {robot} is alive on this bus: is the robot running (quadarm walk), "
            f"and are --connect and --namespace right? (quadarm robots lists the robots on the bus)")


class Hearers:
    """Who hears what a command says to a robot: its planner and leg nodes alive, from their
    liveliness tokens (`core.bus.Alive`), read once the bus has settled (`core.bus.settle`).
    After `watch`, ``say`` is told of each of them that goes or comes back."""

    def __init__(self, session, say=None, namespace=SESSION_NAMESPACE, all_robots: bool = False):
        self._say, self._watching = say, False
        self.alive = Alive(session, namespace, all_robots, on_change=self._changed)
        self.namespace = self.alive.namespace
        settle(session)

    def who(self, namespace=SESSION_NAMESPACE) -> str | None:
        """`hearers` of one robot (default the one watched) now."""
        return hearers(self.alive.nodes(namespace))

    def robots(self) -> dict[str | None, str]:
        """Every robot with a planner or a leg node alive now: namespace -> who hears it."""
        return {ns: hearers(nodes) for ns, nodes in self.alive.robots().items() if hearers(nodes)}

    def has(self, node: str) -> bool:
        """Whether that node (planner, leg/fl, ...) of the watched robot is alive now."""
        return node in self.alive.nodes()

    def watch(self) -> None:
        self._watching = True

    def _changed(self, namespace, node: str, alive: bool) -> None:
        if not (self._watching and self._say is not None and (node == PLANNER or node.startswith("leg/"))):
            return
        if alive:
            self._say(f"{node} of {robot_name(namespace)} is alive again")
        else:
            self._say(f"{node} of {robot_name(namespace)} is gone" + (": nothing hears the commands now" if node == PLANNER else ""))

    def close(self) -> None:
        self.alive.close()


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
    targets: m.FootTargets | None = None
    command_at: float | None = None


class Roster:
    """Watches every robot on an open session (every namespace, and the robot with none) until
    `close`; `robots()` is what it knows now. Not a Node: it has no token of its own, so it
    never lists itself."""

    def __init__(self, session):
        self._lock = threading.Lock()
        self._seen: dict[str | None, _Seen] = {}
        self._alive = Alive(session, all_robots=True)
        self._subs = []
        for k in m.keys_in(None, m.GAIT_TARGETS.key, all_robots=True):
            self._subs.append(session.declare_subscriber(k, self._on_targets))
        for t in COMMANDS:
            for k in m.keys_in(None, t.wildcard, all_robots=True):
                self._subs.append(session.declare_subscriber(k, self._on_command))

    def _robot(self, key: str) -> _Seen:
        return self._seen.setdefault(m.split_key(key)[0], _Seen())

    def _on_targets(self, sample) -> None:
        try:
            msg = m.decode(sample.payload.to_bytes(), m.FootTargets)
        except m.DecodeError:
            return
        with self._lock:
            self._robot(str(sample.key_expr)).targets = msg

    def _on_command(self, sample) -> None:
        with self._lock:
            self._robot(str(sample.key_expr)).command_at = time.monotonic()

    def robots(self) -> list[RobotInfo]:
        """The robots alive now, by name (the robot with no namespace first)."""
        now = time.monotonic()
        out = []
        with self._lock:
            for ns, nodes in self._alive.robots().items():
                if not any(is_robot_node(n) for n in nodes):
                    continue
                seen = self._seen.get(ns, _Seen())
                t = seen.targets
                out.append(RobotInfo(ns, sorted(nodes), t.gait if t else None, t.mode if t else None,
                                     None if seen.command_at is None else now - seen.command_at))
        return sorted(out, key=lambda r: (r.name is not None, r.name or ""))

    def close(self) -> None:
        self._alive.close()
        undeclare(self._subs)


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
