"""`quadarm robots`: the robots alive on the bus (a class's robots, each in its namespace)."""

from __future__ import annotations

import json
import time

from core.bus import add_bus_arguments
from quadarm.launch import terminate_as_interrupt
from quadarm.roster import Roster, table

from .common import EXIT_OK, InputError, bus_session


def cmd_robots(args) -> int:
    if not args.wait > 0:
        raise InputError("--wait must be positive (seconds)")
    with bus_session(args) as session:
        roster = Roster(session)
        try:
            with terminate_as_interrupt():
                while True:
                    time.sleep(args.wait)
                    robots = roster.robots()
                    if args.json:
                        for r in robots:
                            print(json.dumps(r.row()), flush=True)
                    else:
                        print("\n".join(table(robots, args.wait)), flush=True)
                    if not args.watch:
                        break
                    if not args.json:
                        print(flush=True)
        except KeyboardInterrupt:
            pass
        finally:
            roster.close()
    return EXIT_OK


def add_commands(sub, common) -> None:
    rb = sub.add_parser("robots", help="list the robots alive on the bus: name, gait and mode, last command's age, nodes")
    rb.add_argument("--wait", type=float, default=1.0, metavar="S", help="watch the bus for S seconds before listing (default 1)")
    rb.add_argument("--watch", action="store_true", help="list again every --wait seconds, until Ctrl-C")
    rb.add_argument("--json", action="store_true", help="one JSON object per robot")
    add_bus_arguments(rb, namespace=False)
    rb.set_defaults(func=cmd_robots)
