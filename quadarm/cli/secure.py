"""`quadarm secure ...`: the locked bus's profile (certificates, passwords, the router's
access list)."""

from __future__ import annotations

import sys

from core import secure

from .common import EXIT_OK


def cmd_secure_init(args) -> int:
    robots = tuple(r.strip() for r in args.robots.split(",")) if args.robots is not None else ()
    if args.robots is not None and not any(robots):
        raise secure.SecureError("--robots needs at least one robot name (e.g. --robots rex,ada)")
    prof = secure.init(args.dir, args.endpoint, args.days, args.force, robots=robots, san=tuple(args.san or ()))
    print(f"quadarm: secure profile in {prof.dir}: CA, {len(prof.identities)} identities + router, credentials (0600), "
          f"router config {prof.router_config.name}; endpoint {prof.endpoint}"
          + (f"; robots {', '.join(prof.robots)}" if prof.robots else "")
          + f"; the router's certificate is valid for {', '.join(secure.router_names(prof))}", file=sys.stderr)
    if prof.robots:
        r = prof.robots[0]
        print(f"  quadarm router --secure {prof.dir}\n  quadarm node gait --secure {prof.dir} --namespace {r}   (identity {r}/planner)\n"
              f"  quadarm teleop --secure {prof.dir} --identity {r}/teleop   (robot {r} only)\n"
              f"  quadarm view --secure {prof.dir} --identity viewer --all-robots --rrd class.rrd", file=sys.stderr)
        return EXIT_OK
    print(f"  quadarm router --secure {prof.dir}\n  quadarm node gait --secure {prof.dir}   (identity planner)\n"
          f"  quadarm record --secure {prof.dir} --identity recorder", file=sys.stderr)
    return EXIT_OK


def cmd_secure_show(args) -> int:
    print("\n".join(secure.show(args.dir)))
    return EXIT_OK


def cmd_secure_router_config(args) -> int:
    out = secure.write_router_config(args.dir, args.endpoint, access=not args.no_access_control)
    print(f"quadarm: wrote {out}" + (" (access control OFF)" if args.no_access_control else ""), file=sys.stderr)
    return EXIT_OK


def add_commands(sub, common) -> None:
    sc = sub.add_parser("secure", help="the locked bus: certificates, passwords and the router's access list")
    scsub = sc.add_subparsers(dest="secure_command", required=True, metavar="SECURE_COMMAND")
    si = scsub.add_parser("init", help="create a profile: CA, one certificate per node identity, credentials, router config")
    si.add_argument("dir")
    si.add_argument("--endpoint", default="tls/127.0.0.1:7448", help="the router's TLS endpoint, the address the nodes dial (default tls/127.0.0.1:7448); "
                    "its host (an IP address or a DNS name) goes into the router's certificate")
    si.add_argument("--san", action="append", metavar="NAME",
                    help="another name or address the router's certificate is valid for (repeatable; the endpoint's host, "
                    "localhost and 127.0.0.1 always are)")
    si.add_argument("--days", type=int, default=3650, help="certificate validity (default 3650 days)")
    si.add_argument("--force", action="store_true", help="replace an existing profile (new CA, keys and passwords)")
    si.add_argument("--robots", metavar="NAME,NAME", help="a class of robots on one router, each in its namespace: identities "
                    "NAME/planner, NAME/leg-fl, ..., NAME/teleop per robot, and the teacher's recorder and viewer")
    si.set_defaults(func=cmd_secure_init)
    sw = scsub.add_parser("show", help="what a profile holds: its endpoint, what the router's certificate is valid for, the identities")
    sw.add_argument("dir")
    sw.set_defaults(func=cmd_secure_show)
    sr = scsub.add_parser("router-config", help="regenerate the router config of a profile (after core/messages.py changed)")
    sr.add_argument("dir")
    sr.add_argument("--endpoint", help="move the router to another tls/ endpoint")
    sr.add_argument("--no-access-control", action="store_true", help="turn the access list off (to show what it stops)")
    sr.set_defaults(func=cmd_secure_router_config)
