"""`quadarm web`: the page that drives the robot from a phone or a laptop (quadarm/web/)."""

from __future__ import annotations

from core import secure
from core.bus import BusError, add_bus_arguments

from .common import EXIT_OK, InputError, bus_options, robot_of

DEFAULT_PORT = 8080


def cmd_web(args) -> int:
    from quadarm.web.server import run

    if not 0 < args.port < 65536:
        raise InputError(f"--port {args.port}: a TCP port is 1..65535")
    if args.duration is not None and not args.duration > 0:
        raise InputError("--duration must be positive (seconds)")
    opts = bus_options(args)
    if opts.secure and not opts.identity:  # the page commands as teleop (rex/teleop in a class)
        opts.identity = secure.identity_of(opts.namespace, "teleop")
    try:
        run(robot_of(args), opts, args.host, args.port, args.duration)
    except OSError as e:  # the port is taken, the host is not this machine's
        raise InputError(f"cannot serve on {args.host or 'the default host'}:{args.port}: {e.strerror or e}") from None
    except BusError as e:  # the router (--connect, the locked bus's) is not there: the message says so
        raise InputError(f"cannot open the bus: {e}") from None
    return EXIT_OK


def add_commands(sub, common) -> None:
    wb = sub.add_parser("web", help="serve a page that drives the robot from a phone or a laptop (joystick, gaits, estop, status)")
    wb.add_argument("--host", help="the address to serve on (default: localhost; with --secure the profile's endpoint host)")
    wb.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"TCP port (default {DEFAULT_PORT})")
    wb.add_argument("--duration", type=float, help="seconds to serve (default: until Ctrl-C)")
    wb.add_argument("--robot", metavar="FILE", help="robot description TOML (its heights, its body seen from above)")
    add_bus_arguments(wb)
    wb.set_defaults(func=cmd_web)
