"""The `quadarm` command line. Degrees at this edge (``--rad`` where offered), millimetres.

Contract (other tools and tests call it):
    quadarm leg fk T1 T2 T3 [--rad]     -> CSV header x,y,z and one row per pose (mm)
    quadarm leg ik X Y Z [--no-limits]  -> CSV t1,t2,t3,servo1,servo2,servo3,ok,reason
    either with "-" instead of numbers reads rows from standard input; --json for JSON lines.
    Exit status 0 when every row was solved, 2 when any was not or the input was malformed.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

EXIT_OK, EXIT_FAIL = 0, 2


class InputError(ValueError):
    pass


# --- input rows ---------------------------------------------------------------------------


def read_rows(values: list[str], names: tuple[str, ...], stream=None) -> np.ndarray:
    """Numbers from the command line (exactly len(names)) or, for "-", one row per line of
    the stream (comma or space separated; blank lines, '#' comments and a header line of the
    column names are skipped). Raises InputError naming every malformed line."""
    n = len(names)
    if values != ["-"]:
        if len(values) != n:
            raise InputError(f"expected {n} numbers ({' '.join(names)}) or '-' for standard input, got {len(values)}")
        return np.array([[_number(v, names[i], "argument") for i, v in enumerate(values)]])
    rows, errors = [], []
    stream = stream if stream is not None else sys.stdin
    first = True
    for lineno, line in enumerate(stream, 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        fields = text.replace(",", " ").split()
        if first and [f.lower() for f in fields] == list(names):
            first = False
            continue  # a header line, before any data
        first = False
        if len(fields) != n:
            errors.append(f"line {lineno}: expected {n} numbers ({' '.join(names)}), got {len(fields)}: {line.strip()!r}")
            continue
        try:
            rows.append([_number(f, names[i], f"line {lineno}") for i, f in enumerate(fields)])
        except InputError as e:
            errors.append(str(e))
    if errors:
        raise InputError("malformed input:\n  " + "\n  ".join(errors))
    if not rows:
        raise InputError("no rows on standard input")
    return np.array(rows, dtype=float)


def _number(text: str, name: str, where: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise InputError(f"{where}: {name} must be a number, got {text!r}") from None


# --- output -------------------------------------------------------------------------------


def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if v is None:
        return ""
    if isinstance(v, float) and not math.isfinite(v):
        return ""
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.6f}"
    return str(v)


def write_table(header: list[str], rows: list[list], as_json: bool, out=None) -> None:
    out = out if out is not None else sys.stdout
    if as_json:
        for r in rows:
            rec = {h: (None if isinstance(v, float) and not math.isfinite(v) else v) for h, v in zip(header, r)}
            out.write(json.dumps(rec) + "\n")
        return
    w = csv.writer(out, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow([_fmt(v) for v in r])


# --- commands -----------------------------------------------------------------------------


def _leg(args):
    from leg import LegKinematics

    return LegKinematics.from_file(args.robot, args.calibration, args.leg)


def cmd_fk(args) -> int:
    q = read_rows(args.angles, ("t1", "t2", "t3"))
    if not np.all(np.isfinite(q)):
        raise InputError("joint angles must be finite numbers")
    k = _leg(args)
    p = k.forward(q if args.rad else np.radians(q))
    write_table(["x", "y", "z"], [[float(v) for v in row] for row in p], args.json)
    return EXIT_OK


def cmd_ik(args) -> int:
    p = read_rows(args.target, ("x", "y", "z"))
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
    from leg.plots import draw_workspace
    from leg.workspace import volume_cm3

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
    from leg.motion import MotionError, plan_line

    if args.leg is not None and not args.plan_only and args.port is None:
        return _move_on_robot(args)
    if args.down:
        raise InputError("--down needs --leg: it puts a lifted leg of the running robot down")
    k = _leg(args)
    target = read_rows(args.target, ("x", "y", "z"))[0]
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
    from bridge.serial_link import LinkSettings

    return LinkSettings.from_spec(k.model.spec)


def _play_on_port(args, k, trajectory, what: str) -> int:
    """Drive one leg through its serial line along a planned (checked) trajectory."""
    from bridge.single_leg import LegPortError, leg_port, play
    from quadarm.launch import terminate_as_interrupt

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
        return _interrupted(what)
    rtt = f"{r.rtt_ms:.2f} ms" if r.rtt_ms is not None else "none"
    print(f"{what} on {args.port}: {r.samples} commands in {trajectory.duration_s:.2f} s, "
          f"{'all acknowledged' if r.acked else 'NOT all acknowledged'}, rtt {rtt}, timeouts {r.timeouts}, "
          f"worst lateness {r.late_ms_max:.1f} ms{measured}")
    return EXIT_OK if r.acked else EXIT_FAIL


def cmd_calibrate(args) -> int:
    from bridge.single_leg import Calibrator, LegPortError, keys_from, leg_port
    from core.spec import read_trims
    from leg import LegKinematics

    leg = args.leg or "fl"
    if leg not in ("fl", "fr", "rl", "rr"):
        raise InputError(f"--leg must be one of fl, fr, rl, rr, got {leg!r}")
    k = LegKinematics.from_file(args.robot, None, leg)  # its trims are replaced by those being edited
    path = Path(args.calibration) if args.calibration else k.model.spec.legs[leg].calibration
    if path is None:
        raise InputError(f"the robot description names no calibration file for leg {leg}: give --calibration FILE")
    from quadarm.launch import terminate_as_interrupt

    try:
        with terminate_as_interrupt(), leg_port(args.port, k, _link_settings(k)) as link:
            Calibrator(link, k, read_trims(path), path).run(keys_from(sys.stdin))
    except LegPortError as e:
        print(f"quadarm: error: {e}", file=sys.stderr)
        return EXIT_FAIL
    except KeyboardInterrupt:
        return _interrupted(f"calibration of leg {leg}")
    return EXIT_OK


def _interrupted(what: str) -> int:
    """Ctrl-C or SIGTERM on a leg's line: the port is closed; the firmware holds the last
    pulses it got for hold_ms, then relaxes (PROTOCOL.md)."""
    print(f"quadarm: {what}: interrupted; the port is closed (a leg that got commands holds its last pose, "
          f"then its firmware relaxes it)", file=sys.stderr)
    return 130


def _move_on_robot(args) -> int:
    """Send a single-leg move to the running robot and report what its leg node does."""
    import threading
    import time
    import uuid

    from core import messages as msgs
    from core.bus import BusOptions, Node, open_session

    target = None if args.down else tuple(float(v) for v in read_rows(args.target, ("x", "y", "z"))[0])
    if target is not None and not all(math.isfinite(v) for v in target):
        raise InputError("the target must be three finite numbers (mm)")
    request = uuid.uuid4().hex[:8]
    session = open_session(BusOptions.from_args(args))
    node = Node(session, f"cli/{request}")
    refused: list[str] = []
    states: list = []
    done = threading.Event()

    def on_event(key, ev):
        if ev.detail.get("request_id") == request and ev.kind == "refused":
            refused.append(ev.message)
            done.set()

    def on_state(key, st):
        states.append(st)

    try:
        node.subscribe(msgs.EVENTS, on_event)
        node.subscribe(msgs.LEG_STATE, on_state, key=msgs.LEG_STATE.of(args.leg))
        time.sleep(0.3)  # let the subscriptions reach the robot
        node.publish(msgs.CMD_LEG.key, msgs.LegCommand(leg=args.leg, target=target, speed=args.speed, request_id=request))
        done.wait(args.wait)
    finally:
        node.close()
        session.close()
    if refused:
        print(f"quadarm: {refused[0]}", file=sys.stderr)
        return EXIT_FAIL
    if not states:
        print(f"quadarm: no state from leg {args.leg} in {args.wait:g} s: is the robot running (quadarm walk / quadarm node leg {args.leg})?", file=sys.stderr)
        return EXIT_FAIL
    last = states[-1]
    bad = [s for s in states if s.status not in ("ok", "clamped")]
    print(f"leg {args.leg}: {last.status}, foot at {tuple(round(v, 1) for v in last.foot_mm)} mm" + (f" ({last.reason})" if last.reason else ""))
    for s in bad[:3]:
        print(f"quadarm: {args.leg} held: {s.reason}", file=sys.stderr)
    return EXIT_OK if last.status in ("ok", "clamped") else EXIT_FAIL


def cmd_walk(args) -> int:
    from gait.planner import Command
    from core.bus import BusOptions
    from quadarm.launch import walk
    from gait.robot import Robot

    if getattr(args, "secure", None):
        from core.secure import SecureError

        raise SecureError("walk --secure is refused: walk runs planner, legs and bridges on one session, and no single "
                          "identity of the secure profile may do all of that; run the nodes as separate processes "
                          "(quadarm router --secure DIR; quadarm node gait|leg NAME|bridge NAME --secure DIR)")
    robot = Robot.load(args.robot)
    for name, v in (("--vx", args.vx), ("--vy", args.vy), ("--yaw-rate", args.yaw_rate), ("--rate", args.rate), ("--duration", args.duration)):
        if v is not None and not math.isfinite(v):
            raise InputError(f"{name} must be a finite number")
    if args.rate is not None and args.rate <= 0:
        raise InputError("--rate must be positive (Hz)")
    if args.duration is not None and args.duration <= 0:
        raise InputError("--duration must be positive (seconds)")
    cmd = Command(vx=args.vx, vy=args.vy, yaw_rate=args.yaw_rate, gait=args.gait, height=args.height)
    print(f"quadarm walk: {robot.name}, gait {args.gait}, vx {args.vx:g} mm/s, vy {args.vy:g} mm/s, yaw {args.yaw_rate:g} rad/s, "
          f"{'%g s' % args.duration if args.duration else 'until Ctrl-C'}", file=sys.stderr)
    record = None
    if not args.no_record:
        import time as _time

        record = args.record or str(Path("recordings") / f"walk-{_time.strftime('%Y%m%d-%H%M%S')}.mcap")
    view, stream = {}, None
    if args.rerun or args.rrd:
        stream = rerun_stream(args.rrd)

    def on_start(session):
        if stream is not None:
            from recordings.rerun_view import LiveView

            view["v"] = LiveView(session, robot, stream)

    def on_stop():
        if "v" in view:
            view["v"].close()
            stream.flush()

    if args.world and args.mcu != "virtual":
        raise InputError(f"--world {args.world} takes the servo commands itself: drop --mcu {args.mcu}")
    from quadarm.launch import McuError, leg_backends

    try:
        with leg_backends(robot, args.mcu) as backends:
            summary = walk(robot, cmd, args.duration, args.rate, BusOptions.from_args(args), progress=not args.quiet,
                           record=record, on_start=on_start, on_stop=on_stop, backends=backends, world=args.world,
                           video=args.video)
            for n, s in (getattr(backends, "sims", None) or {}).items():
                counts = [s.counts[j.pin] for j in robot.legs[n].servos.joints]
                summary.notes.append(f"simulated MCU {n} ({s.pty}): {'/'.join(map(str, counts))} pulse lines measured, "
                                     f"{s.counts['rx_frame']} frames taken, simulated time {s.now_ms / 1e3:.1f} s")
    except (McuError, ValueError) as e:
        raise InputError(str(e)) from None
    except KeyboardInterrupt:  # before the robot ran (building, starting, connecting): nothing to sum up
        print("quadarm walk: interrupted before the robot started", file=sys.stderr)
        return 130
    for line in summary.lines():
        print(line)
    return EXIT_OK


def cmd_node(args) -> int:
    from core.bus import BusOptions
    from quadarm.launch import run_node
    from gait.robot import Robot

    args.name = args.name or args.leg
    if args.kind in ("leg", "bridge") and args.name not in ("fl", "fr", "rl", "rr"):
        raise InputError(f"quadarm node {args.kind} needs a leg name: fl, fr, rl or rr")
    if args.port is not None and args.kind != "bridge":
        raise InputError("--port is for a bridge node (the serial line to its leg's microcontroller)")
    if args.secure and not args.identity:  # the node's own identity: planner, leg-fl, bridge-fl, ...
        args.identity = "planner" if args.kind == "gait" else f"{args.kind}-{args.name}"
    from quadarm.launch import McuError

    try:
        run_node(args.kind, Robot.load(args.robot), args.name, BusOptions.from_args(args), args.duration, args.rate, args.port)
    except McuError as e:
        raise InputError(str(e)) from None
    return EXIT_OK


def cmd_firmware_build(args) -> int:
    from bridge.sim import SimError, build

    try:
        out = build(("all",) if args.all else ("firmware", "harness"))
    except SimError as e:
        raise InputError(str(e)) from None
    sizes = [ln for ln in out.splitlines() if "Program:" in ln or "Data:" in ln]
    print("\n".join(sizes) or "firmware and harness are up to date")
    return EXIT_OK


def cmd_firmware_sim(args) -> int:
    """The leg firmware in the simulator: the pty path first, then the measured pulses."""
    import threading

    from bridge.sim import SimError, SimLeg, build
    from quadarm.launch import serve

    if args.duration is not None and not args.duration > 0:
        raise InputError("--duration must be positive (seconds)")
    try:
        out = open(args.pulses, "w") if args.pulses else sys.stdout
    except OSError as e:
        raise InputError(f"cannot write the pulses to {args.pulses}: {e.strerror}") from None
    lock = threading.Lock()
    gone = threading.Event()  # whoever read the lines went away (quadarm firmware sim | head): stop, as a filter does

    def on_line(text, d):
        if args.leg:
            d = {"leg": args.leg, **d}
            text = json.dumps(d) + "\n"
        with lock:
            if gone.is_set():
                return
            try:
                out.write(text)
                out.flush()
            except BrokenPipeError:
                gone.set()

    harness_args = (["--changes-only"] if args.changes_only else []) + (["--cpu-load"] if args.cpu_load else [])
    try:
        build()
        sim = SimLeg(tuple(harness_args), on_line=on_line, keep=False).start()
    except SimError as e:
        raise InputError(str(e)) from None
    try:
        print(json.dumps({"pty": sim.pty, **({"leg": args.leg} if args.leg else {})}), flush=True)
        print(f"quadarm: leg firmware in simavr on {sim.pty}" + (f", pulses to {args.pulses}" if args.pulses else ""),
              file=sys.stderr, flush=True)
        serve(args.duration, until=lambda: sim.proc.poll() is not None or gone.is_set())
    finally:
        code = sim.stop()
        if out is not sys.stdout:
            out.close()
        elif gone.is_set():  # what is left in stdout's buffer cannot go anywhere either: not at exit either
            import os

            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    if code not in (0, -15, None):
        print(f"quadarm: the harness exited with {code}", file=sys.stderr)
    return EXIT_OK


def cmd_router(args) -> int:
    from core.bus import BusOptions
    from quadarm.launch import run_router

    run_router(BusOptions.from_args(args), args.duration)
    return EXIT_OK


def cmd_secure_init(args) -> int:
    from core import secure

    prof = secure.init(args.dir, args.endpoint, args.days, args.force)
    print(f"quadarm: secure profile in {prof.dir}: CA, {len(prof.identities)} identities + router, credentials (0600), "
          f"router config {prof.router_config.name}; endpoint {prof.endpoint}", file=sys.stderr)
    print(f"  quadarm router --secure {prof.dir}\n  quadarm node gait --secure {prof.dir}   (identity planner)\n"
          f"  quadarm record --secure {prof.dir} --identity recorder", file=sys.stderr)
    return EXIT_OK


def cmd_secure_router_config(args) -> int:
    from core import secure

    out = secure.write_router_config(args.dir, args.endpoint, access=not args.no_access_control)
    print(f"quadarm: wrote {out}" + (" (access control OFF)" if args.no_access_control else ""), file=sys.stderr)
    return EXIT_OK


def cmd_estop(args) -> int:
    import time

    from core import messages as msgs
    from core.bus import BusOptions, Node, open_session

    session = open_session(BusOptions.from_args(args))
    node = Node(session, "estop")
    try:
        time.sleep(0.3)
        for _ in range(3):  # a stop must get through: say it more than once
            node.publish(msgs.ESTOP.key, msgs.Estop(engaged=not args.release, source="cli", reason=args.reason))
            time.sleep(0.05)
    finally:
        node.close()
        session.close()
    print("estop " + ("released" if args.release else "engaged"))
    return EXIT_OK


def cmd_pose(args) -> int:
    """Stand and hold a body pose (the planner scales it to what the legs reach, and says so)."""
    import time

    from core import messages as msgs
    from core.bus import BusOptions, Node, open_session

    vals = [args.height, args.roll_deg, args.pitch_deg, args.yaw_deg]
    if not all(v is None or math.isfinite(v) for v in vals):
        raise InputError("pose values must be finite numbers")
    session = open_session(BusOptions.from_args(args))
    node = Node(session, "pose")
    try:
        time.sleep(0.3)
        node.publish(msgs.CMD_VELOCITY.key, msgs.VelocityCommand(gait="stand", body_height=args.height))
        node.publish(msgs.CMD_POSE.key, msgs.PoseCommand(height=args.height, roll=math.radians(args.roll_deg),
                                                         pitch=math.radians(args.pitch_deg), yaw=math.radians(args.yaw_deg)))
        time.sleep(0.1)
    finally:
        node.close()
        session.close()
    print(f"stand: roll {args.roll_deg:g}, pitch {args.pitch_deg:g}, yaw {args.yaw_deg:g} deg"
          + (f", height {args.height:g} mm" if args.height is not None else ""))
    return EXIT_OK


def cmd_teleop(args) -> int:
    from quadarm import teleop
    from core.bus import BusOptions, open_session

    session = open_session(BusOptions.from_args(args))
    try:
        teleop.run(session)
    except KeyboardInterrupt:
        pass
    finally:
        session.close()
    return EXIT_OK


def cmd_record(args) -> int:
    import time as _time

    from core.bus import BusOptions
    from quadarm.launch import run_recorder

    for name, v in (("--split-size", args.split_size), ("--split-duration", args.split_duration), ("--duration", args.duration)):
        if v is not None and not v > 0:
            raise InputError(f"{name} must be positive")
    out = args.out or str(Path("recordings") / f"record-{_time.strftime('%Y%m%d-%H%M%S')}.mcap")
    from core import spec

    files = run_recorder(out, args.topics, spec.load(args.robot), BusOptions.from_args(args),
                         int(args.split_size) if args.split_size else None, args.split_duration, args.duration)
    for f in files:
        print(f)
    return EXIT_OK


def cmd_recover(args) -> int:
    from recordings.recorder import recover

    if not Path(args.bad).exists():
        raise InputError(f"{args.bad} does not exist")
    if Path(args.fixed).exists() and Path(args.fixed).resolve() == Path(args.bad).resolve():
        raise InputError("the fixed file must be another file than the one to recover (it would be emptied first)")
    try:
        c = recover(args.bad, args.fixed)
    except ValueError as e:
        raise InputError(str(e)) from None
    how = f"cut off ({c.get('stopped_at')})" if c["truncated"] else "complete"
    print(f"{args.fixed}: {c['messages']} messages on {c['channels']} channels, {c['attachments']} attachments; the input was {how}")
    return EXIT_OK


def cmd_replay(args) -> int:
    if args.to_bus:
        from core.bus import BusOptions, open_session
        from recordings.playback import replay_to_bus

        session = open_session(BusOptions.from_args(args))
        try:
            stats = replay_to_bus(args.file, session, args.topics, args.speed or 1.0, args.start, args.end, not args.quiet)
        except KeyboardInterrupt:
            stats = None
        finally:
            session.close()
        if stats is not None:
            print(f"replayed {stats['messages']} messages ({', '.join(f'{k} {v}' for k, v in sorted(stats['per_topic'].items()))}); "
                  f"late p50 {stats['late_ms_p50']:.2f} ms, max {stats['late_ms_max']:.2f} ms")
        return EXIT_OK
    import os

    from recordings.rerun_view import replay_to_rerun

    if args.rrd is None and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise InputError("no screen to show the rerun viewer on: give --rrd FILE to write a recording instead")
    if not Path(args.file).exists():
        raise InputError(f"{args.file} does not exist")
    stats = replay_to_rerun(args.file, _robot_for_replay(args), rrd=args.rrd, spawn=args.rrd is None,
                            speed=args.speed, start_s=args.start, end_s=args.end, progress=not args.quiet)
    print(json.dumps(stats))
    return EXIT_OK


def rerun_stream(rrd: str | None, app: str = "quadarm"):
    """A rerun recording stream writing to rrd, or spawning the viewer (needs a screen)."""
    import os

    import rerun as rr

    stream = rr.RecordingStream(app)
    if rrd is not None:
        stream.save(rrd)
    elif os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        stream.spawn()
    else:
        raise InputError("no screen to show the rerun viewer on: give --rrd FILE to write a recording instead")
    return stream


def cmd_view(args) -> int:
    """The live bus in rerun, through the same code as a replay."""
    from core.bus import BusOptions, open_session
    from quadarm.launch import serve
    from gait.robot import Robot
    from recordings.rerun_view import LiveView

    robot = Robot.load(args.robot)
    stream = rerun_stream(args.rrd)
    session = open_session(BusOptions.from_args(args))
    view = None
    try:
        view = LiveView(session, robot, stream)
        serve(args.duration)
    finally:
        if view is not None:
            view.close()
        session.close()
        stream.flush()
    return EXIT_OK


def _robot_for_replay(args):
    from gait.robot import Robot

    return Robot.load(args.robot) if args.robot else None


def cmd_urdf(args) -> int:
    from gait.robot import Robot
    from sim.urdf import to_urdf

    sys.stdout.write(to_urdf(Robot.load(args.robot)))
    return EXIT_OK


def cmd_topics(args) -> int:
    """The bus's topics and message types, from the one module that defines them."""
    from core import messages as msgs

    if args.schema:
        for t in msgs.TOPICS:
            print(json.dumps({"key": t.key, "type": t.type.__name__, "schema": msgs.schema(t.type)}))
        return EXIT_OK
    for t in msgs.TOPICS:
        fields = ", ".join(f for f in t.type.__struct_fields__ if f not in ("seq", "stamp_ns"))
        print(f"{t.key:32s} {t.type.__name__:16s} {t.doc}\n{'':49s} fields: seq, stamp_ns, {fields}")
    print(f"{msgs.ALIVE:32s} {'(liveliness)':16s} one token per node: planner, leg/fl .. leg/rr, bridge/fl .. bridge/rr")
    return EXIT_OK


def cmd_write(args) -> int:
    from leg.writing import WritingArea, WritingError, plan_writing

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
    from leg.motion import line_deviation, plan_line, seed_joint_interpolation
    from leg.plots import draw_workspace, draw_writing
    from leg.writing import plan_writing

    k = _leg(args)
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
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


# --- parser -------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    from core.bus import add_bus_arguments

    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--robot", metavar="FILE", help="robot description TOML (default: the seed arm that ships with quadarm)")
    common.add_argument("--calibration", metavar="FILE", help="a calibration file (servo trims) to use instead of the leg's own")
    common.add_argument("--leg", metavar="NAME", help="which of the robot's legs (its calibration); default: the nominal leg, no trims")

    p = argparse.ArgumentParser(prog="quadarm", description="Open software for four-legged robots built from hobby servos.")
    from quadarm import __version__

    p.add_argument("--version", action="version", version=f"quadarm {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    leg = sub.add_parser("leg", help="one leg: kinematics, workspace, motion, writing")
    legsub = leg.add_subparsers(dest="leg_command", required=True, metavar="LEG_COMMAND")

    fk = legsub.add_parser("fk", parents=[common], help="forward kinematics: joint angles -> tip x,y,z (mm)")
    fk.add_argument("angles", nargs="+", metavar="T", help="T1 T2 T3 in degrees, or - to read rows from standard input")
    fk.add_argument("--rad", action="store_true", help="angles are in radians")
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

    wk = sub.add_parser("walk", parents=[common], help="run the whole robot (planner, four legs, four bridges) in one process")
    wk.add_argument("--gait", choices=("crawl", "trot", "stand"), default="trot", help="gait (default trot)")
    wk.add_argument("--vx", type=float, default=0.0, help="forward speed, mm/s")
    wk.add_argument("--vy", type=float, default=0.0, help="speed to the left, mm/s")
    wk.add_argument("--yaw-rate", type=float, default=0.0, help="turn rate, rad/s (positive: to the left)")
    wk.add_argument("--height", type=float, help="body height, mm (default: the stance of the description)")
    wk.add_argument("--duration", type=float, help="seconds to run (default: until Ctrl-C)")
    wk.add_argument("--rate", type=float, help="planner rate, Hz (default: the description's, 100)")
    wk.add_argument("--quiet", action="store_true", help="no progress line")
    wk.add_argument("--record", metavar="FILE", help="record to FILE (default recordings/walk-DATE-TIME.mcap)")
    wk.add_argument("--no-record", action="store_true", help="do not record")
    wk.add_argument("--rerun", action="store_true", help="show the walk live in the rerun viewer")
    wk.add_argument("--rrd", metavar="FILE", help="log the walk to a rerun .rrd file")
    wk.add_argument("--world", choices=("mujoco",), help="walk in the physics world (pip install quadarm[sim]) instead of on virtual servos")
    wk.add_argument("--video", metavar="FILE", help="with --world: film it to FILE (.gif animated, .png the last frame)")
    wk.add_argument("--mcu", default="virtual", metavar="SPEC",
                    help="the servos: virtual (in-process, default), sim (four simulated microcontrollers running the real "
                    "firmware), or four serial URLs in leg order fl,fr,rl,rr (or fl=URL,fr=URL,rl=URL,rr=URL)")
    add_bus_arguments(wk)
    wk.set_defaults(func=cmd_walk)

    nd = sub.add_parser("node", parents=[common], help="run one node in this process: gait, leg NAME or bridge NAME")
    nd.add_argument("kind", choices=("gait", "leg", "bridge"))
    nd.add_argument("name", nargs="?", help="the leg (fl, fr, rl, rr) for leg and bridge nodes")
    nd.add_argument("--duration", type=float, help="seconds to run (default: until Ctrl-C / SIGTERM)")
    nd.add_argument("--rate", type=float, help="planner rate, Hz (gait node)")
    nd.add_argument("--port", metavar="URL", help="bridge node: its leg's microcontroller (a serial device, socket://, a pty)")
    add_bus_arguments(nd)
    nd.set_defaults(func=cmd_node)

    rt = sub.add_parser("router", help="run a zenoh router (default: listening on tcp/127.0.0.1:7447)")
    rt.add_argument("--duration", type=float, help="seconds to run (default: until Ctrl-C)")
    add_bus_arguments(rt)
    rt.set_defaults(func=cmd_router)

    sc = sub.add_parser("secure", help="the locked bus: certificates, passwords and the router's access list")
    scsub = sc.add_subparsers(dest="secure_command", required=True, metavar="SECURE_COMMAND")
    si = scsub.add_parser("init", help="create a profile: CA, one certificate per node identity, credentials, router config")
    si.add_argument("dir")
    si.add_argument("--endpoint", default="tls/127.0.0.1:7448", help="the router's TLS endpoint (default tls/127.0.0.1:7448)")
    si.add_argument("--days", type=int, default=3650, help="certificate validity (default 3650 days)")
    si.add_argument("--force", action="store_true", help="replace an existing profile (new CA, keys and passwords)")
    si.set_defaults(func=cmd_secure_init)
    sr = scsub.add_parser("router-config", help="regenerate the router config of a profile (after core/messages.py changed)")
    sr.add_argument("dir")
    sr.add_argument("--endpoint", help="move the router to another tls/ endpoint")
    sr.add_argument("--no-access-control", action="store_true", help="turn the access list off (to show what it stops)")
    sr.set_defaults(func=cmd_secure_router_config)

    es = sub.add_parser("estop", help="emergency stop: every leg holds where it is (--release to let go)")
    es.add_argument("--release", action="store_true")
    es.add_argument("--reason", default="quadarm estop")
    add_bus_arguments(es)
    es.set_defaults(func=cmd_estop)

    rc = sub.add_parser("record", parents=[common], help="record the bus to MCAP until Ctrl-C (another machine's robot too)")
    rc.add_argument("--out", metavar="FILE", help="the MCAP file (default recordings/record-DATE-TIME.mcap)")
    rc.add_argument("--topics", default="quadarm/**", metavar="KEYEXPR", help="what to record (default quadarm/**)")
    rc.add_argument("--split-size", type=float, metavar="BYTES", help="start a new file when this one reaches BYTES")
    rc.add_argument("--split-duration", type=float, metavar="S", help="start a new file every S seconds")
    rc.add_argument("--duration", type=float, help="seconds to record (default: until Ctrl-C)")
    add_bus_arguments(rc)
    rc.set_defaults(func=cmd_record)

    rv = sub.add_parser("recover", help="rewrite what survived of a cut-off recording into a valid MCAP file")
    rv.add_argument("bad")
    rv.add_argument("fixed")
    rv.set_defaults(func=cmd_recover)

    rp = sub.add_parser("replay", parents=[common], help="replay a recording in rerun (or --rrd FILE), or back onto the bus (--to-bus)")
    rp.add_argument("file")
    rp.add_argument("--rrd", metavar="FILE", help="write a rerun .rrd file instead of spawning the viewer")
    rp.add_argument("--to-bus", action="store_true", help="republish on zenoh with the original timing")
    rp.add_argument("--topics", action="append", metavar="KEYEXPR", help="with --to-bus: what to republish (repeatable; default the targets and the estop)")
    rp.add_argument("--speed", type=float, help="multiple of real time (default: 1 onto the bus; as fast as possible into an .rrd)")
    rp.add_argument("--start", type=float, metavar="S", help="from S seconds into the recording")
    rp.add_argument("--end", type=float, metavar="S", help="up to S seconds into the recording")
    rp.add_argument("--quiet", action="store_true", help="no progress bar")
    add_bus_arguments(rp)
    rp.set_defaults(func=cmd_replay)

    vw = sub.add_parser("view", parents=[common], help="show the live bus in rerun (or log it to --rrd FILE)")
    vw.add_argument("--rrd", metavar="FILE", help="write a rerun .rrd file instead of spawning the viewer")
    vw.add_argument("--duration", type=float, help="seconds (default: until Ctrl-C)")
    add_bus_arguments(vw)
    vw.set_defaults(func=cmd_view)

    ur = sub.add_parser("urdf", parents=[common], help="print the robot description as URDF (rerun, RViz, ...)")
    ur.set_defaults(func=cmd_urdf)

    tc = sub.add_parser("topics", help="list the bus topics and their message types (--schema: JSON Schemas)")
    tc.add_argument("--schema", action="store_true", help="print each topic's JSON Schema (one JSON object per line)")
    tc.set_defaults(func=cmd_topics)

    ps = sub.add_parser("pose", help="stand and hold a body pose on the running robot (height, roll, pitch, yaw)")
    ps.add_argument("--height", type=float, metavar="MM", help="body height, mm")
    ps.add_argument("--roll-deg", type=float, default=0.0)
    ps.add_argument("--pitch-deg", type=float, default=0.0)
    ps.add_argument("--yaw-deg", type=float, default=0.0)
    add_bus_arguments(ps)
    ps.set_defaults(func=cmd_pose)

    fw = sub.add_parser("firmware", help="the leg firmware: build it, run it in the simulator")
    fwsub = fw.add_subparsers(dest="firmware_command", required=True, metavar="FIRMWARE_COMMAND")
    fb = fwsub.add_parser("build", help="build the firmware and the simulator harness (make -C firmware)")
    fb.add_argument("--all", action="store_true", help="also the host-side C tests")
    fb.set_defaults(func=cmd_firmware_build)
    fs = fwsub.add_parser("sim", help="run the firmware in simavr: prints the pty path, then the measured pulses as JSON lines")
    fs.add_argument("--leg", choices=("fl", "fr", "rl", "rr"), help="label the lines with this leg")
    fs.add_argument("--pulses", metavar="FILE", help="write the pulse lines to FILE instead of standard output")
    fs.add_argument("--duration", type=float, help="seconds (default: until Ctrl-C / SIGTERM)")
    fs.add_argument("--changes-only", action="store_true", help="a line only when a width changes (and a heartbeat)")
    fs.add_argument("--cpu-load", action="store_true", help="also the MCU's interrupt load, a line per 20 ms")
    fs.set_defaults(func=cmd_firmware_sim)

    tp = sub.add_parser("teleop", help="keyboard velocity commands (arrows/WASD, Q/E turn, space stop)")
    add_bus_arguments(tp)
    tp.set_defaults(func=cmd_teleop)
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:  # a command that has nothing to close or sum up yet (still importing)
        print("quadarm: interrupted", file=sys.stderr)
        return 130


def _main(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    from core.secure import SecureError
    from core.spec import DescriptionError

    try:
        return args.func(args)
    except (InputError, DescriptionError, SecureError) as e:
        print(f"quadarm: error: {e}", file=sys.stderr)
        return EXIT_FAIL
    except BrokenPipeError:
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
