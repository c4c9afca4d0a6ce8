"""`quadarm leg ...`: one leg. Kinematics (fk, ik), the workspace, straight-line moves and
writing (planned, on the running robot with --leg, or on the leg's own microcontroller with
--port), calibration, and the single-leg demo.

Contract (other tools and tests call it):
    quadarm leg fk T1 T2 T3 [--rad] [--no-limits] -> CSV header x,y,z and one row per pose (mm)
    quadarm leg ik X Y Z [--no-limits]            -> CSV t1,t2,t3,servo1,servo2,servo3,ok,reason
    either with "-" instead of numbers reads rows from standard input; --json for JSON lines.
    Exit status 0 when every row was solved, 2 when any was not or the input was malformed
    (fk: a pose outside the joint limits, unless --no-limits).
"""

from __future__ import annotations

import math
import sys
import threading
import uuid
from pathlib import Path

import numpy as np

from core import messages as msgs
from bridge.serial_link import LinkSettings
from bridge.single_leg import Calibrator, LegPortError, keys_from, leg_port, play
from core.spec import read_trims
from leg import LegKinematics, LegModel
from leg.motion import MotionError, line_deviation, plan_line, seed_joint_interpolation
from leg.workspace import volume_cm3
from leg.writing import WritingArea, WritingError, plan_writing
from core.bus import Repeater, add_bus_arguments, robot_name
from quadarm.launch import serve, terminate_as_interrupt
from quadarm.roster import PLANNER, Hearers, leg_node, nobody_hears

from .common import (EXIT_FAIL, EXIT_OK, PICTURE_SUFFIXES, InputError, bus_node, check_ports, output_dir, output_file, read_rows,
                     robot_spec, say, write_table)

# a target farther than this from the leg's base is a typo (a leg reaches about a tenth of a metre)
MAX_TARGET_MM = 1e6


def _leg(args):
    return LegKinematics(LegModel.from_spec(robot_spec(args), args.leg, args.calibration))


def _targets(values: list[str]) -> np.ndarray:
    """Target rows (mm) from the command line or standard input; a coordinate beyond
    MAX_TARGET_MM is refused (it would only overflow into a meaningless distance)."""
    p = read_rows(values, ("x", "y", "z"))
    far = [i for i, row in enumerate(p) if np.any(np.isfinite(row) & (np.abs(row) > MAX_TARGET_MM))]
    if far:
        rows = "; ".join(f"({', '.join(f'{v:g}' for v in p[i])})" for i in far[:5])
        raise InputError(f"target {rows} mm: a coordinate is a number of mm within +-{MAX_TARGET_MM:.0e} (a leg reaches "
                         "about 100 mm)")
    return p


def _outside_limits(k, q_rad: np.ndarray, rad: bool) -> str | None:
    """What of the poses (rows, rad) is outside the leg's joint limits, in the units given."""
    bad = [i for i in range(len(q_rad)) if not k.within_limits(q_rad[i])]
    if not bad:
        return None
    to = (lambda v: v) if rad else np.degrees
    unit = "rad" if rad else "deg"
    lo, hi = to(k.lo), to(k.hi)
    said = []
    for i in bad[:5]:
        q = to(q_rad[i])
        joints = [f"{n} {q[j]:g}" for j, n in enumerate(("t1", "t2", "t3")) if not k.lo[j] - 1e-9 <= q_rad[i][j] <= k.hi[j] + 1e-9]
        said.append(f"({', '.join(f'{v:g}' for v in q)}) {unit} ({', '.join(joints)})")
    limits = ", ".join(f"{n} {lo[j]:.4g}..{hi[j]:.4g}" for j, n in enumerate(("t1", "t2", "t3")))
    more = f" and {len(bad) - 5} more" if len(bad) > 5 else ""
    return (f"joint angles outside the joint limits: {'; '.join(said)}{more}; the limits are {limits} {unit} "
            f"(the angles are read as {'radians: drop --rad for degrees' if rad else 'degrees: --rad for radians'}; "
            "--no-limits computes them anyway)")


def cmd_fk(args) -> int:
    q = read_rows(args.angles, ("t1", "t2", "t3"))
    if not np.all(np.isfinite(q)):
        raise InputError("joint angles must be finite numbers")
    k = _leg(args)
    q_rad = q if args.rad else np.radians(q)
    problem = None if args.no_limits else _outside_limits(k, q_rad, args.rad)
    if problem:
        raise InputError(problem)
    p = k.forward(q_rad)
    write_table(["x", "y", "z"], [[float(v) for v in row] for row in p], args.json)
    return EXIT_OK


def cmd_ik(args) -> int:
    p = _targets(args.target)
    k = _leg(args)
    current = np.radians(args.current) if args.current else None
    r = k.inverse(p, current=current, limits=not args.no_limits, envelope=not args.no_limits)
    deg = np.degrees(r.angles)
    servo = k.servo_deg(r.angles)
    rows = []
    notes, reasons = r.notes, r.reasons
    for i in range(len(p)):
        why = str(reasons[i]) if not r.ok[i] else (notes[i] or "")
        rows.append([*map(float, deg[i]), *map(float, servo[i]), bool(r.ok[i]), why])
    write_table(["t1", "t2", "t3", "servo1", "servo2", "servo3", "ok", "reason"], rows, args.json)
    if len(p) == 1 and not r.ok[0]:
        print(f"quadarm: {reasons[0]}", file=sys.stderr)
    return EXIT_OK if r.ok.all() else EXIT_FAIL


def cmd_workspace(args) -> int:
    from leg.plots import draw_workspace  # matplotlib: only for the commands that draw

    output_file(args.png, "--png", PICTURE_SUFFIXES)
    k = _leg(args)
    stats = draw_workspace(k, args.png, args.z)
    lo, hi = k.limited_reach_mm()
    print(f"wrote {args.png}")
    print(f"shoulder distance reachable: {k.planar.reach_mm[0]:.2f}..{k.planar.reach_mm[1]:.2f} mm (geometry), "
          f"{lo:.2f}..{hi:.2f} mm (joint limits)")
    print(f"side section (y = 0): {stats['section_cm2']:.1f} cm2; slice at z = {stats['slice_z_mm']:g} mm: {stats['slice_cm2']:.1f} cm2")
    if args.volume:
        print(f"reachable volume: {volume_cm3(k):.1f} cm3")
    return EXIT_OK


def _trajectory_table(k, tr, pen=None):
    header = ["t_s", "t1_deg", "t2_deg", "t3_deg", "servo1_deg", "servo2_deg", "servo3_deg", "pulse1_us", "pulse2_us", "pulse3_us", "x_mm", "y_mm", "z_mm"]
    cols = [tr.t_s[:, None], np.degrees(tr.angles), k.servo_deg(tr.angles), k.pulse_us(tr.angles), tr.points]
    if pen is not None:
        header.append("pen_down")
        cols.append(pen[:, None].astype(float))
    data = np.hstack(cols)
    rows = [[float(v) for v in row] for row in data]
    if pen is not None:
        for row in rows:
            row[-1] = bool(row[-1])
    return header, rows


def _emit_trajectory(header, rows, out: Path | None, as_json: bool) -> None:
    if out is None:
        write_table(header, rows, as_json)
        return
    with open(out, "w", newline="") as f:
        write_table(header, rows, as_json or out.suffix == ".jsonl", f)
    print(f"wrote {out} ({len(rows)} samples)", file=sys.stderr)


def cmd_move(args) -> int:
    if args.leg is not None and not args.plan_only and args.port is None:
        return _move_on_robot(args)
    if args.down:
        raise InputError("--down needs --leg: it puts a lifted leg of the running robot down")
    if args.out is not None:
        output_file(args.out, "--out")
    k = _leg(args)
    target = _targets(args.target)[0]
    start = np.radians(args.start) if args.start else k.home
    try:
        tr = plan_line(k, start, target, args.speed, args.rate)
    except MotionError as e:
        print(f"quadarm: {e}", file=sys.stderr)
        return EXIT_FAIL
    for n in tr.notes:
        print(f"quadarm: {n}", file=sys.stderr)
    if args.port is not None:
        return _play_on_port(args, k, tr, f"move to {tuple(float(v) for v in target)} mm")
    _emit_trajectory(*_trajectory_table(k, tr), args.out, args.json)
    return EXIT_OK


def _link_settings(k):
    return LinkSettings.from_spec(k.model.spec)


def _play_on_port(args, k, trajectory, what: str) -> int:
    """Drive one leg through its serial line along a planned (checked) trajectory."""

    if args.port != "sim":
        check_ports({args.leg or "": args.port})
    try:
        with terminate_as_interrupt(), leg_port(args.port, k, _link_settings(k)) as link:
            r = play(link, k, trajectory)
            measured = ""
            if link.sim is not None:
                last = k.pulse_us(trajectory.angles[-1])
                link.sim.wait_for(lambda: all(link.sim.pulses(j.pin) and abs(link.sim.pulses(j.pin)[-1][1] - last[i]) < 5
                                              for i, j in enumerate(k.servos.joints)), 3.0)
                got = [link.sim.pulses(j.pin)[-1][1] if link.sim.pulses(j.pin) else float("nan") for j in k.servos.joints]
                measured = f"; the simulated MCU drives {'/'.join(f'{v:.1f}' for v in got)} us"
    except LegPortError as e:
        print(f"quadarm: error: {e}", file=sys.stderr)
        return EXIT_FAIL
    except KeyboardInterrupt:
        return interrupted(what)
    rtt = f"{r.rtt_ms:.2f} ms" if r.rtt_ms is not None else "none"
    print(f"{what} on {args.port}: {r.samples} commands in {trajectory.duration_s:.2f} s, "
          f"{'all acknowledged' if r.acked else 'NOT all acknowledged'}, rtt {rtt}, timeouts {r.timeouts}, "
          f"worst lateness {r.late_ms_max:.1f} ms{measured}")
    return EXIT_OK if r.acked else EXIT_FAIL


def cmd_calibrate(args) -> int:

    leg = args.leg
    if leg is None:
        raise InputError("leg calibrate needs --leg NAME (fl, fr, rl or rr): the leg whose calibration file it writes")
    if leg not in ("fl", "fr", "rl", "rr"):
        raise InputError(f"--leg must be one of fl, fr, rl, rr, got {leg!r}")
    k = LegKinematics(LegModel.from_spec(robot_spec(args, warn_calibration=False), leg))  # its trims: those being edited
    path = Path(args.calibration) if args.calibration else k.model.spec.legs[leg].calibration
    if path is None:
        raise InputError(f"the robot description names no calibration file for leg {leg}: give --calibration FILE")
    if args.port != "sim":
        check_ports({leg: args.port})
    try:
        with terminate_as_interrupt(), leg_port(args.port, k, _link_settings(k)) as link:
            Calibrator(link, k, read_trims(path), path).run(keys_from(sys.stdin))
    except LegPortError as e:
        print(f"quadarm: error: {e}", file=sys.stderr)
        return EXIT_FAIL
    except KeyboardInterrupt:
        return interrupted(f"calibration of leg {leg}")
    return EXIT_OK


def interrupted(what: str) -> int:
    """Ctrl-C or SIGTERM on a leg's line: the port is closed; the firmware holds the last
    pulses it got for hold_ms, then relaxes (PROTOCOL.md)."""
    print(f"quadarm: {what}: interrupted; the port is closed (a leg that got commands holds its last pose, "
          f"then its firmware relaxes it)", file=sys.stderr)
    return 130


def _move_on_robot(args) -> int:
    """Send a single-leg move to the running robot and report what its leg node does. A lifted
    leg stays there while this command runs (it repeats the move: a command from the bus
    lapses after the robot's command_lease_s), until --hold seconds or Ctrl-C; then the planner
    puts it back down. --down puts it down at once."""
    target = None if args.down else tuple(float(v) for v in _targets(args.target)[0])
    if target is not None and not all(math.isfinite(v) for v in target):
        raise InputError("the target must be three finite numbers (mm)")
    if args.hold is not None and not (math.isfinite(args.hold) and args.hold > 0):
        raise InputError("--hold must be a positive number of seconds")
    if not (math.isfinite(args.speed) and args.speed > 0):
        raise InputError(f"--speed must be a positive number of mm/s, got {args.speed:g}")
    request = uuid.uuid4().hex[:8]
    refused: list[str] = []
    states: list = []
    done = threading.Event()

    def on_event(key, ev):
        if ev.detail.get("request_id") == request and ev.kind == "refused":
            refused.append(ev.message)
            done.set()

    def on_state(key, st):
        states.append(st)

    with bus_node(args, f"cli/{request}") as node:
        node.subscribe(msgs.EVENTS, on_event)
        node.subscribe(msgs.LEG_STATE, on_state, key=msgs.LEG_STATE.of(args.leg))
        hear = Hearers(node.session, say)  # (and the time for the subscriptions to reach the robot)
        rep = None
        try:
            where = robot_name(hear.namespace)
            missing = next((n for n in (PLANNER, leg_node(args.leg)) if not hear.has(n)), None)
            if missing is not None:
                what = "planner" if missing == PLANNER else f"leg node {args.leg}"
                print(f"quadarm: nothing would move leg {args.leg}: {nobody_hears(where, what)}", file=sys.stderr)
                return EXIT_FAIL
            rep = Repeater(node)
            rep.set(msgs.CMD_LEG.key, msgs.LegCommand(leg=args.leg, target=target, speed=args.speed, request_id=request))
            print(f"quadarm: leg {args.leg} move sent to {where}: heard by {hear.who()}", file=sys.stderr, flush=True)
            hear.watch()
            done.wait(args.wait)
            code = _report_move(args, refused, states)
            if code == EXIT_OK and target is not None:
                print(f"quadarm: holding leg {args.leg} " + (f"for {args.hold:g} s" if args.hold else "until Ctrl-C")
                      + "; then it goes back down", file=sys.stderr, flush=True)
                serve(args.hold)
        finally:
            if rep is not None:
                rep.close()
            hear.close()
    return code


def _report_move(args, refused: list[str], states: list) -> int:
    if refused:
        print(f"quadarm: {refused[0]}", file=sys.stderr)
        return EXIT_FAIL
    if not states:
        print(f"quadarm: no state from leg {args.leg} in {args.wait:g} s: is the robot running (quadarm walk / quadarm node leg {args.leg})?", file=sys.stderr)
        return EXIT_FAIL
    last = states[-1]
    bad = [s for s in states if s.status not in ("ok", "clamped")]
    print(f"leg {args.leg}: {last.status}, foot at {tuple(round(v, 1) for v in last.foot_mm)} mm" + (f" ({last.reason})" if last.reason else ""),
          flush=True)
    for s in bad[:3]:
        print(f"quadarm: {args.leg} held: {s.reason}", file=sys.stderr)
    return EXIT_OK if last.status in ("ok", "clamped") else EXIT_FAIL


def cmd_write(args) -> int:
    for option, path, suffixes in (("--png", args.png, PICTURE_SUFFIXES), ("--out", args.out, None)):
        if path is not None:
            output_file(path, option, suffixes)
    k = _leg(args)
    area = WritingArea(pen_down_z_mm=args.pen_down, pen_up_z_mm=args.pen_up)
    try:
        plan = plan_writing(k, args.text, area, draw_speed_mm_s=args.speed, rate_hz=args.rate)
    except WritingError as e:
        print(f"quadarm: {e}", file=sys.stderr)
        return EXIT_FAIL
    for n in plan.notes:
        print(f"quadarm: {n}", file=sys.stderr)
    print(f"quadarm: {args.text!r}: {plan.char_height_mm:.1f} mm letters, {plan.trajectory.duration_s:.1f} s, "
          f"pen down z = {area.pen_down_z_mm:g} mm, up z = {plan.pen_up_z_mm:.1f} mm", file=sys.stderr)
    if args.png:
        from leg.plots import draw_writing

        draw_writing(k, plan, args.png)
        print(f"wrote {args.png}", file=sys.stderr)
    if args.port is not None:
        return _play_on_port(args, k, plan.trajectory, f"writing {args.text!r}")
    if args.out or not args.png:
        _emit_trajectory(*_trajectory_table(k, plan.trajectory, plan.pen_down), args.out, args.json)
    return EXIT_OK


def cmd_demo(args) -> int:
    """The single-leg demo: what the seed did, done right, in a few seconds."""
    from leg.plots import draw_workspace, draw_writing

    k = _leg(args)
    out = output_dir(args.out_dir, "--out-dir")
    say = print
    say(f"quadarm single-leg demo: {k.name}, robot description {args.robot or 'default (seed arm)'}")
    say("\n1. the seed's test targets through the exact IK (default joint limits and envelope):")
    for p in [(89.61, 0.0, -68.17), (80.0, 10.0, -70.0), (120.0, 0.0, 60.0), (130.0, 0.0, -72.0), (100.0, 0.0, -90.0)]:
        r = k.inverse(p)
        if r.ok:
            extra = f"  [{r.notes.item()}]" if r.clamped else ""
            say(f"   {p} -> t = {np.degrees(r.angles).round(2).tolist()} deg, servo {k.servo_deg(r.angles).round(1).tolist()}{extra}")
        else:
            say(f"   {p} -> refused: {r.reasons.item()}")
    bare = k.inverse((120.0, 0.0, 60.0), limits=False, envelope=False)
    say(f"   (120, 0, 60) with limits lifted -> {np.degrees(bare.angles).round(2).tolist()} deg, "
        f"back through FK {k.forward(bare.angles).round(9).tolist()} mm")
    target = (70.0, 15.0, -70.0)
    q1 = k.inverse(target).angles
    seed = seed_joint_interpolation(k, k.home, q1)
    line = plan_line(k, k.home, target, 40.0, 50.0)
    p0 = k.forward(k.home)
    say(f"\n2. home -> {target}: the seed's 30-step joint interpolation strays {line_deviation(seed.points, p0, target).max():.2f} mm "
        f"from the straight line; quadarm's line planner {line_deviation(line.points, p0, target).max():.1e} mm, "
        f"{line.duration_s:.2f} s, peak joint speed {np.degrees(np.abs(line.joint_speed()).max()):.0f} deg/s "
        f"(rated {np.degrees(k.rated_speed):.0f})")
    ws = out / "workspace.png"
    stats = draw_workspace(k, ws)
    say(f"\n3. workspace: {stats['section_cm2']:.0f} cm2 in the side section; picture {ws}")
    plan = plan_writing(k, args.text)
    png, csv_path = out / "write.png", out / "write.csv"
    draw_writing(k, plan, png)
    with open(csv_path, "w", newline="") as f:
        write_table(*_trajectory_table(k, plan.trajectory, plan.pen_down), False, f)
    say(f"\n4. writing {args.text!r}: {plan.char_height_mm:.1f} mm letters, {plan.trajectory.duration_s:.1f} s, "
        f"{len(plan.trajectory.t_s)} samples -> {csv_path}, {png}")
    for n in plan.notes:
        say(f"   {n}")
    return EXIT_OK


def add_commands(sub, common) -> None:
    leg = sub.add_parser("leg", help="one leg: kinematics, workspace, motion, writing")
    legsub = leg.add_subparsers(dest="leg_command", required=True, metavar="LEG_COMMAND")

    fk = legsub.add_parser("fk", parents=[common], help="forward kinematics: joint angles -> tip x,y,z (mm)")
    fk.add_argument("angles", nargs="+", metavar="T", help="T1 T2 T3 in degrees, or - to read rows from standard input")
    fk.add_argument("--rad", action="store_true", help="angles are in radians")
    fk.add_argument("--no-limits", action="store_true", help="compute poses outside the joint limits too")
    fk.add_argument("--json", action="store_true", help="JSON lines instead of CSV")
    fk.set_defaults(func=cmd_fk)

    ik = legsub.add_parser("ik", parents=[common], help="inverse kinematics: tip x,y,z (mm) -> joint and servo degrees")
    ik.add_argument("target", nargs="+", metavar="P", help="X Y Z in mm, or - to read rows from standard input")
    ik.add_argument("--no-limits", action="store_true", help="solve the bare geometry: no joint limits, no envelope")
    ik.add_argument("--current", nargs=3, type=float, metavar=("T1", "T2", "T3"), help="current pose (deg) to stay closest to; default home")
    ik.add_argument("--json", action="store_true", help="JSON lines instead of CSV")
    ik.set_defaults(func=cmd_ik)

    ws = legsub.add_parser("workspace", parents=[common], help="draw the reachable set (limits and envelope included)")
    ws.add_argument("--png", required=True, metavar="FILE", help="picture to write")
    ws.add_argument("--z", type=float, metavar="MM", help="height of the top slice (default: just above the floor)")
    ws.add_argument("--volume", action="store_true", help="also count the reachable volume (a few seconds)")
    ws.set_defaults(func=cmd_workspace)

    mv = legsub.add_parser("move", parents=[common], help="move one leg's tip on a straight line: on the running robot with --leg, else print the plan")
    mv.add_argument("target", nargs="*", metavar="P", help="X Y Z in mm (in the leg's base frame)")
    mv.add_argument("--down", action="store_true", help="with --leg: put the lifted leg back down")
    mv.add_argument("--plan-only", action="store_true", help="with --leg: only print the plan (that leg's calibration), do not move")
    mv.add_argument("--wait", type=float, default=4.0, help="with --leg: seconds to watch the leg's state (default 4)")
    mv.add_argument("--hold", type=float, metavar="S", help="with --leg: keep the foot there S seconds more (default: until Ctrl-C), "
                    "then it goes back down")
    add_bus_arguments(mv)
    mv.add_argument("--from", dest="start", nargs=3, type=float, metavar=("T1", "T2", "T3"), help="start pose in degrees (default home)")
    mv.add_argument("--speed", type=float, default=50.0, help="tip speed, mm/s (default 50)")
    mv.add_argument("--rate", type=float, default=50.0, help="sample rate, Hz (default 50)")
    mv.add_argument("--out", type=Path, metavar="FILE", help="write the trajectory to FILE (.csv, or .jsonl for JSON lines)")
    mv.add_argument("--json", action="store_true", help="JSON lines instead of CSV")
    mv.add_argument("--port", metavar="URL", help="drive the leg's microcontroller along the line: a serial device, socket://, "
                    "rfc2217://, a pty, or sim (the firmware in the simulator); the leg starts at --from (default home)")
    mv.set_defaults(func=cmd_move)

    wr = legsub.add_parser("write", parents=[common], help="plan the pen strokes of a text (the seed's demo, done right)")
    wr.add_argument("text")
    wr.add_argument("--out", type=Path, metavar="FILE", help="write the timed joint trajectory (.csv or .jsonl)")
    wr.add_argument("--png", metavar="FILE", help="draw the strokes as the tip traces them")
    wr.add_argument("--speed", type=float, default=20.0, help="drawing speed, mm/s (default 20)")
    wr.add_argument("--rate", type=float, default=50.0, help="sample rate, Hz (default 50)")
    wr.add_argument("--pen-down", type=float, default=-70.0, metavar="Z", help="pen-down height, mm (default -70)")
    wr.add_argument("--pen-up", type=float, default=-50.0, metavar="Z", help="requested pen-up height, mm (default -50; lowered where out of reach)")
    wr.add_argument("--json", action="store_true", help="JSON lines instead of CSV")
    wr.add_argument("--port", metavar="URL", help="write it with the leg's microcontroller (a serial URL, or sim)")
    wr.set_defaults(func=cmd_write)

    cal = legsub.add_parser("calibrate", parents=[common], help="trim each servo by hand, the leg held at home, and save "
                            "the leg's calibration file (keys: 1 2 3 joint, +/- 1 deg, ]/[ 0.1 deg, 0, s save, q quit)")
    cal.add_argument("--port", required=True, metavar="URL", help="the leg's microcontroller (a serial URL, or sim)")
    cal.set_defaults(func=cmd_calibrate)

    demo = legsub.add_parser("demo", parents=[common], help="the single-leg demo: IK of the seed's targets, a line move, workspace, writing")
    demo.add_argument("--out-dir", default="out", help="where the pictures and the trajectory go (default out/)")
    demo.add_argument("--text", default="QUADARM", help="text to write (default QUADARM)")
    demo.set_defaults(func=cmd_demo)
