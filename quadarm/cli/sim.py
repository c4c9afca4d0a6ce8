"""`quadarm sim`: saying things to the physics world (`quadarm walk --world mujoco`): a push on
the body. Only a world node takes them; a real robot has none, and the command says that
nothing heard it (exit status 2)."""

from __future__ import annotations

import math
import threading
import sys
import time

from core import messages as msgs
from core.bus import add_bus_arguments

from .common import EXIT_FAIL, EXIT_OK, InputError, bus_node

MAX_FORCE_N = 50.0  # ten times the seed robot's weight: more is a typo, not a push
MAX_DURATION_S = 5.0
FIND_S = 1.0  # how long to look for the world node
ANSWER_S = 2.0  # how long it may take to say it pushed


def parse_force(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        f = tuple(float(v) for v in parts)
    except ValueError:
        f = ()
    if len(f) != 3 or not all(map(math.isfinite, f)):
        raise InputError(f"--force is three finite numbers in newtons, FX,FY,FZ (world frame), got {text!r}")
    if math.hypot(*f) > MAX_FORCE_N:
        raise InputError(f"--force {text} is {math.hypot(*f):.0f} N: at most {MAX_FORCE_N:g} N")
    return f


def cmd_push(args) -> int:
    force = parse_force(args.force)
    if not (math.isfinite(args.duration) and 0 < args.duration <= MAX_DURATION_S):
        raise InputError(f"--duration is a positive number of seconds, at most {MAX_DURATION_S:g}, got {args.duration:g}")
    heard = threading.Event()
    with bus_node(args, "push") as node:
        world = node.key(msgs.ALIVE.format(node="sim"))
        if not list(node.session.liveliness().get(world, timeout=FIND_S)):
            print(f"quadarm: error: nothing heard the push: no physics world on the bus (a {world} token); only "
                  "`quadarm walk --world mujoco` takes one, a real robot has no world to push", file=sys.stderr)
            return EXIT_FAIL
        node.subscribe(msgs.EVENTS, lambda k, e: heard.set() if e.kind == "push" and e.source == "sim" else None)
        time.sleep(0.2)  # the subscriber and the publisher declared before the one put
        node.publish(msgs.SIM_PUSH.key, msgs.SimPush(force_n=force, duration_s=args.duration))
        if not heard.wait(ANSWER_S):
            print("quadarm: error: nothing heard the push: the physics world did not say it pushed", file=sys.stderr)
            return EXIT_FAIL
    print(f"pushed the body with ({args.force}) N for {args.duration:g} s")
    return EXIT_OK


def add_commands(sub, common) -> None:
    sm = sub.add_parser("sim", help="say things to the physics world (quadarm walk --world mujoco): push the body")
    group = sm.add_subparsers(dest="sim_command", required=True, metavar="SIM_COMMAND")
    ps = group.add_parser("push", help="push the body in the physics world (refused where there is none: a real robot)")
    ps.add_argument("--force", required=True, metavar="FX,FY,FZ", help="newtons, world frame (x forward at the start, z up)")
    ps.add_argument("--duration", type=float, default=0.1, metavar="S", help="seconds of simulated time (default 0.1)")
    add_bus_arguments(ps)
    ps.set_defaults(func=cmd_push)
