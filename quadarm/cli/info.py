"""`quadarm urdf`, `topics`: what the robot and the bus are, for other tools."""

from __future__ import annotations

import json
import sys

from core import messages as msgs
from sim.urdf import to_urdf

from .common import EXIT_OK, robot_of


def cmd_urdf(args) -> int:
    sys.stdout.write(to_urdf(robot_of(args)))
    return EXIT_OK


def cmd_topics(args) -> int:
    """The bus's topics and message types, from the one module that defines them."""
    if args.schema:
        for t in msgs.TOPICS:
            print(json.dumps({"key": t.key, "type": t.type.__name__, "schema": msgs.schema(t.type)}))
        return EXIT_OK
    for t in msgs.TOPICS:
        fields = ", ".join(f for f in t.type.__struct_fields__ if f not in ("seq", "stamp_ns"))
        print(f"{t.key:32s} {t.type.__name__:16s} {t.doc}\n{'':49s} fields: seq, stamp_ns, {fields}")
    print(f"{msgs.ALIVE:32s} {'(liveliness)':16s} one token per node: planner, leg/fl .. leg/rr, bridge/fl .. bridge/rr")
    return EXIT_OK


def add_commands(sub, common) -> None:
    ur = sub.add_parser("urdf", parents=[common], help="print the robot description as URDF (rerun, RViz, ...)")
    ur.set_defaults(func=cmd_urdf)

    tc = sub.add_parser("topics", help="list the bus topics and their message types (--schema: JSON Schemas)")
    tc.add_argument("--schema", action="store_true", help="print each topic's JSON Schema (one JSON object per line)")
    tc.set_defaults(func=cmd_topics)
