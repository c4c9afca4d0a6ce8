"""`quadarm hardware wiring`, `hardware parts`, `hardware udev`: building the robot (docs/hardware.md)."""

from __future__ import annotations

import sys

from core import messages as m
from quadarm import hardware

from .common import EXIT_OK, InputError, output_dir, output_file, robot_of

WIRING_SUFFIXES = (".svg", ".png", ".pdf")


def cmd_wiring(args) -> int:
    output_file(args.out, "--out", WIRING_SUFFIXES)
    w = hardware.wiring(robot_of(args, warn_calibration=False))
    hardware.draw(w, args.out)
    print(f"{args.out}: {w.robot}, {len(w.legs)} legs, {w.servos} servos, pins "
          + ", ".join(f"{n} {hardware.pins_text(wires)}" for n, wires in w.legs.items()))
    return EXIT_OK


def cmd_parts(args) -> int:
    try:
        from quadarm import parts
    except ImportError as e:
        raise InputError(f"quadarm hardware parts needs the parts extra ({e.name} is missing): pip install 'quadarm[parts]'") from None
    robot = robot_of(args, warn_calibration=False)  # the plates do not depend on the servos' trims
    output_dir(args.out, "--out")
    try:
        plates, files = parts.write(robot, args.out)
    except parts.PartsError as e:
        raise InputError(str(e)) from None
    for p in plates:
        w, h = p.size()
        print(f"{p.name}: {p.title}, x{p.quantity}, {w:.1f} x {h:.1f} x {p.thickness:g} mm, {p.volume_cm3():.1f} cm3 each")
    print(f"{args.out}: {len(files)} files (DXF and STL of each plate, parts.svg, assembly.svg)")
    return EXIT_OK


def cmd_udev(args) -> int:
    try:
        serials = hardware.serials_from(args.serials, args.serial)
        text = hardware.udev_rules(serials)
    except hardware.HardwareError as e:
        raise InputError(str(e)) from None
    missing = [n for n in m.LEGS if n not in serials]
    if missing:
        print(f"quadarm: no serial number for leg {', '.join(missing)}: no rule for it", file=sys.stderr)
    if args.out:
        output_file(args.out, "--out").write_text(text)
    else:
        sys.stdout.write(text)
    return EXIT_OK


def add_commands(sub, common) -> None:
    hw = sub.add_parser("hardware", help="building the robot: the plates to cut, the wiring picture, udev rules for the legs' boards")
    hsub = hw.add_subparsers(dest="hardware_command", required=True, metavar="HARDWARE_COMMAND")
    wi = hsub.add_parser("wiring", parents=[common], help="draw the wiring (pins from the robot description) to an SVG or PNG")
    wi.add_argument("--out", default="wiring.svg", metavar="FILE", help="the picture (.svg, .png or .pdf; default wiring.svg)")
    wi.set_defaults(func=cmd_wiring)
    pa = hsub.add_parser("parts", parents=[common], help="the plates from the robot description: DXF to laser-cut, STL to print, "
                         "an assembly sheet")
    pa.add_argument("--out", default="parts", metavar="DIR", help="the folder for the files (default parts)")
    pa.set_defaults(func=cmd_parts)
    ud = hsub.add_parser("udev", help="udev rules naming each leg's board /dev/quadarm-LEG by its USB serial number")
    ud.add_argument("--serial", action="append", metavar="LEG=SERIAL", help="a board's USB serial number (repeatable)")
    ud.add_argument("--serials", metavar="FILE", help='a TOML file: fl = "SERIAL" ... (--serial overrides it)')
    ud.add_argument("--out", metavar="FILE", help="write the rules to FILE (default: standard output)")
    ud.set_defaults(func=cmd_udev)
