"""The two hosts of tests/test_two_hosts.py, each one process started inside its own network
namespace (``ip netns exec NS python -m tests.hosts ROLE ...``), composing the same nodes the
launchers do:

    robot     the robot's computer: a zenoh router (or, with --secure, a client of
              `quadarm router --secure` running beside it), four leg nodes, four bridges on
              virtual servos, and with --planner the planner too
    operator  the laptop: with --planner the planner; a commander

Each writes what it sees on the bus as JSON lines to OUT (``{"t": CLOCK_MONOTONIC s, "k": key,
"m": message}``; the namespaces share the machine's clock), and takes commands on standard
input, one a line:

    velocity VX [GAIT]          repeat a velocity command (at --rate Hz) until the next line
    leg LEG X Y Z               repeat a single-leg move
    quiet                       stop repeating
    estop IDENTITY | release IDENTITY   once, from that identity's own session (--secure)
    estop | release             once, from the commander's session

It says "ready" on standard output once its nodes are up, and ends on SIGTERM or the end of its
input, closing every node and session."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

from core import messages as m
from core.bus import BusOptions, Node, Repeater, open_session


def _session(args, identity: str | None, **kw):
    if args.secure:
        return open_session(BusOptions("client", [], [args.connect] if args.connect else [], None, args.secure, identity))
    return open_session(BusOptions(**kw))


class Lines:
    """Everything a session sees, as JSON lines."""

    def __init__(self, path: str):
        self.f = open(path, "w", buffering=1 << 16)
        self.lock = threading.Lock()

    def __call__(self, sample) -> None:
        line = f'{{"t":{time.monotonic():.6f},"k":"{sample.key_expr}","m":{sample.payload.to_bytes().decode()}}}\n'
        with self.lock:
            self.f.write(line)

    def flush(self) -> None:
        with self.lock:
            self.f.flush()

    def close(self) -> None:
        with self.lock:
            self.f.close()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.hosts")
    p.add_argument("role", choices=("robot", "operator"))
    p.add_argument("out")
    p.add_argument("--listen", help="robot: the router's endpoint")
    p.add_argument("--connect", help="the robot's router (operator; robot with --secure)")
    p.add_argument("--secure", metavar="DIR")
    p.add_argument("--planner", action="store_true")
    p.add_argument("--rate", type=float, default=10.0, help="the commander's repeat rate, Hz")
    args = p.parse_args(argv)

    from bridge.node import BridgeNode
    from gait.node import GaitNode
    from gait.robot import Robot
    from leg.node import LegNode

    robot = Robot.load()
    sessions, nodes = [], []
    lines = Lines(args.out)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    try:
        if args.role == "robot" and not args.secure:
            main_s = open_session(BusOptions("router", [args.listen], []))
        else:
            watcher = "recorder" if args.role == "robot" else "viewer"
            main_s = _session(args, watcher, mode="client", connect=[args.connect])
        sessions.append(main_s)
        main_s.declare_subscriber("quadarm/**", lines)

        def node_session(identity):
            if not args.secure:
                return main_s
            s = _session(args, identity)
            sessions.append(s)
            return s

        if args.role == "robot":
            for n in m.LEGS:
                nodes.append(LegNode(node_session(f"leg-{n}"), robot, n))
                nodes.append(BridgeNode(node_session(f"bridge-{n}"), robot, n))
        planner = None
        if args.planner:
            planner = GaitNode(node_session("planner"), robot)
            nodes.append(planner)
            planner.start()
        commander = Node(node_session("teleop"), "teleop")
        nodes.append(commander)
        repeat = Repeater(commander, args.rate)
        print("ready", flush=True)

        def read_commands():
            for line in sys.stdin:
                words = line.split()
                if not words:
                    continue
                cmd, rest = words[0], words[1:]
                if cmd == "velocity":
                    repeat.clear()
                    repeat.set(m.CMD_VELOCITY.key, m.VelocityCommand(vx=float(rest[0]), gait=rest[1] if len(rest) > 1 else "trot"))
                elif cmd == "leg":
                    repeat.clear()
                    repeat.set(m.CMD_LEG.key, m.LegCommand(leg=rest[0], target=tuple(map(float, rest[1:4]))))
                elif cmd == "quiet":
                    repeat.clear()
                elif cmd in ("estop", "release"):
                    topic = m.ESTOP_ENGAGE if cmd == "estop" else m.ESTOP_RELEASE
                    msg = m.encode(m.Estop(source=rest[0] if rest else "teleop", reason="tests.hosts"))
                    if rest:
                        s = _session(args, rest[0])
                        time.sleep(0.5)
                        for _ in range(3):
                            s.put(topic.key, msg)
                            time.sleep(0.05)
                        s.close()
                    else:
                        for _ in range(3):
                            commander.session.put(topic.key, msg)
                            time.sleep(0.05)
                print(f"done {cmd}", flush=True)
            stop.set()

        threading.Thread(target=read_commands, daemon=True).start()
        while not stop.wait(0.2):
            lines.flush()
        repeat.close()
        if planner is not None:
            planner.stop()
        for n in nodes:
            stop_ = getattr(n, "stop", None)
            if callable(stop_) and n is not planner:
                stop_()
    finally:
        for n in reversed(nodes):
            n.close()
        for s in reversed(sessions):
            s.close()
        lines.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
