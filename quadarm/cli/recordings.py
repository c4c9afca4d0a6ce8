"""`quadarm record`, `recover`, `replay`, `view`: recordings of the bus (MCAP) and the views of
a recording or of the live bus (rerun, Foxglove). rerun and the Foxglove server are imported
only by the commands that show something: rerun takes most of a second to import."""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

from core import messages as msgs
from core.bus import AlreadyAlive, add_bus_arguments
from quadarm.launch import run_recorder, serve
from recordings.playback import replay_to_bus
from recordings.recorder import UnreadableRecording, check_recording, finish, recover

from .common import EXIT_OK, InputError, bus_options, bus_session, output_file, rerun_stream, robot_of, robot_spec


def cmd_record(args) -> int:
    if args.finish:
        given = [name for name, v in (("--out", args.out), ("--live-3d", args.live_3d), ("--split-size", args.split_size),
                                      ("--split-duration", args.split_duration), ("--duration", args.duration),
                                      ("--all-robots", args.all_robots)) if v]
        if given:
            raise InputError(f"--finish records nothing: it takes no {', '.join(given)}")
        return _finish(args.finish)
    for name, v in (("--split-size", args.split_size), ("--split-duration", args.split_duration), ("--duration", args.duration)):
        if v is not None and not v > 0:
            raise InputError(f"{name} must be positive")
    out = args.out or str(Path("recordings") / f"record-{time.strftime('%Y%m%d-%H%M%S')}.mcap")
    opts = bus_options(args)
    keys = msgs.keys_in(opts.namespace, args.topics, args.all_robots)
    files = run_recorder(out, keys[0] if len(keys) == 1 else keys, robot_spec(args), opts,
                         int(args.split_size) if args.split_size else None, args.split_duration, args.duration,
                         live_3d=args.live_3d)
    for f in files:
        print(f)
    return EXIT_OK


def _finish(files: list[str]) -> int:
    """`quadarm record --finish FILE...`: each recording completed in place (its 3D channels)."""
    for f in files:
        if not Path(f).is_file():
            raise InputError(f"{f} does not exist (--finish takes recordings to complete)")
    for f in files:
        try:
            c = finish(f)
        except ValueError as e:
            raise InputError(str(e)) from None
        how = f"; it was cut off ({c.get('stopped_at')}), what survived is kept" if c["truncated"] else ""
        print(f"{f}: {c['derived']} 3D messages made from its {c['messages'] - c['derived']} bus messages{how}")
    return EXIT_OK


def cmd_recover(args) -> int:
    if not Path(args.bad).exists():
        raise InputError(f"{args.bad} does not exist")
    if Path(args.fixed).exists() and Path(args.fixed).resolve() == Path(args.bad).resolve():
        raise InputError("the fixed file must be another file than the one to recover (it would be emptied first)")
    try:
        c = recover(args.bad, args.fixed)
    except ValueError as e:
        raise InputError(str(e)) from None
    how = f"cut off ({c.get('stopped_at')})" if c["truncated"] else "complete"
    print(f"{args.fixed}: {c['messages']} messages ({c['derived']} of them on the 3D channels, made anew), {c['channels']} bus "
          f"channels, {c['attachments']} attachments; the input was {how}")
    return EXIT_OK


def refuse_unreadable(path: str) -> None:
    """Refuse a file a replay cannot read, before anything opens (the bus, the viewer)."""
    try:
        check_recording(path)
    except UnreadableRecording as e:
        hint = f"; `quadarm recover {path} FIXED.mcap` rewrites what it holds into a file that replays" if e.cut_off else ""
        raise InputError(f"{e}{hint}") from None


def cmd_replay(args) -> int:
    if args.speed is not None and not (math.isfinite(args.speed) and args.speed > 0):
        raise InputError(f"--speed must be a positive multiple of real time (1: as recorded, 2: twice as fast), got {args.speed:g}")
    refuse_unreadable(args.file)
    if args.to_bus:

        with bus_session(args) as session:
            try:
                stats = replay_to_bus(args.file, session, args.topics, args.speed or 1.0, args.start, args.end, not args.quiet,
                                      source=args.source, release_estop=args.release_estop)
            except KeyboardInterrupt:
                stats = None
            except (ValueError, AlreadyAlive) as e:
                raise InputError(str(e)) from None
        if stats is not None:
            print(f"replayed {stats['messages']} messages ({', '.join(f'{k} {v}' for k, v in sorted(stats['per_topic'].items()))}); "
                  f"late p50 {stats['late_ms_p50']:.2f} ms, max {stats['late_ms_max']:.2f} ms")
        return EXIT_OK
    from recordings.rerun_view import replay_to_rerun

    if args.rrd is None and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise InputError("no screen to show the rerun viewer on: give --rrd FILE to write a recording instead")
    if args.rrd is not None:
        output_file(args.rrd, "--rrd")
    stats = replay_to_rerun(args.file, _robot_for_replay(args), rrd=args.rrd, spawn=args.rrd is None,
                            speed=args.speed, start_s=args.start, end_s=args.end, progress=not args.quiet)
    print(json.dumps(stats))
    return EXIT_OK


def cmd_view(args) -> int:
    """The live bus in rerun (through the same code as a replay), in Foxglove (--foxglove), or both."""
    robot = robot_of(args)
    if args.foxglove and args.all_robots:
        raise InputError("--foxglove shows one robot: give --namespace NAME (--all-robots is for rerun and record)")
    if not 0 <= args.port <= 65535:
        raise InputError(f"--port must be 0..65535 (0: any free port), got {args.port}")
    stream = rerun_stream(args.rrd) if args.rrd or not args.foxglove else None
    try:
        with bus_session(args) as session:
            views = []
            try:
                if stream is not None:
                    from recordings.rerun_view import LiveView

                    views.append(LiveView(session, robot, stream, all_robots=args.all_robots))
                if args.foxglove:
                    from recordings.foxglove_view import FoxgloveView

                    try:
                        views.append(FoxgloveView(session, robot, host=args.host, port=args.port))
                    except ValueError as e:
                        raise InputError(f"{e}; give another --port (0: any free one) or --host") from None
                    print(f"quadarm view: Foxglove WebSocket server on {views[-1].url} (in Foxglove: Open connection, "
                          "Foxglove WebSocket, this URL; the layout: docs/foxglove-layout.json)", file=sys.stderr, flush=True)
                serve(args.duration)
            finally:
                for v in views:
                    v.close()
    finally:
        if stream is not None:
            stream.flush()
    return EXIT_OK


def _robot_for_replay(args):

    return robot_of(args) if args.robot else None


def add_commands(sub, common) -> None:
    rc = sub.add_parser("record", parents=[common], help="record the bus to MCAP until Ctrl-C (another machine's robot too)")
    rc.add_argument("--out", metavar="FILE", help="the MCAP file (default recordings/record-DATE-TIME.mcap)")
    rc.add_argument("--topics", default="quadarm/**", metavar="KEYEXPR", help="what to record (default quadarm/**)")
    rc.add_argument("--split-size", type=float, metavar="BYTES", help="start a new file when this one reaches BYTES")
    rc.add_argument("--split-duration", type=float, metavar="S", help="start a new file every S seconds")
    rc.add_argument("--duration", type=float, help="seconds to record (default: until Ctrl-C)")
    rc.add_argument("--all-robots", action="store_true", help="every robot on the bus, each channel under its full key (NAME/quadarm/...)")
    rc.add_argument("--live-3d", action="store_true",
                    help="make the Foxglove 3D channels while recording (a recorder on a laptop); default: when the recording closes, "
                         "at idle priority")
    rc.add_argument("--finish", nargs="+", metavar="FILE",
                    help="record nothing: complete these recordings in place with their Foxglove 3D channels, made from their bus "
                         "channels (a cut-off one is recovered too)")
    add_bus_arguments(rc)
    rc.set_defaults(func=cmd_record)

    rv = sub.add_parser("recover", help="rewrite what survived of a cut-off recording into a valid MCAP file, with its Foxglove 3D channels")
    rv.add_argument("bad")
    rv.add_argument("fixed")
    rv.set_defaults(func=cmd_recover)

    rp = sub.add_parser("replay", parents=[common], help="replay a recording in rerun (or --rrd FILE), or back onto the bus (--to-bus)")
    rp.add_argument("file")
    rp.add_argument("--rrd", metavar="FILE", help="write a rerun .rrd file instead of spawning the viewer")
    rp.add_argument("--to-bus", action="store_true", help="republish on zenoh with the original timing")
    rp.add_argument("--topics", action="append", metavar="KEYEXPR", help="with --to-bus: what to republish (repeatable; default the "
                    "targets and the estop's engage; never the targets while a planner runs in that robot)")
    rp.add_argument("--release-estop", action="store_true", help="with --to-bus: replay the recorded estop releases too "
                    "(never without it: a replay must not let a live robot's estop go)")
    rp.add_argument("--speed", type=float, help="multiple of real time (default: 1 onto the bus; as fast as possible into an .rrd)")
    rp.add_argument("--start", type=float, metavar="S", help="from S seconds into the recording")
    rp.add_argument("--end", type=float, metavar="S", help="up to S seconds into the recording")
    rp.add_argument("--quiet", action="store_true", help="no progress bar")
    rp.add_argument("--from", dest="source", metavar="NAME",
                    help="with --to-bus: the recorded robot to replay, when the recording holds several ('' the one with no namespace)")
    add_bus_arguments(rp)
    rp.set_defaults(func=cmd_replay)

    vw = sub.add_parser("view", parents=[common], help="show the live bus in rerun (or log it to --rrd FILE), or serve it to Foxglove (--foxglove)")
    vw.add_argument("--rrd", metavar="FILE", help="write a rerun .rrd file instead of spawning the viewer")
    vw.add_argument("--foxglove", action="store_true", help="serve the bus and the robot in 3D to Foxglove (WebSocket) instead of rerun")
    vw.add_argument("--port", type=int, default=8765, help="with --foxglove: the WebSocket port (default 8765; 0: any free one)")
    vw.add_argument("--host", default="127.0.0.1", help="with --foxglove: the address to listen on (default 127.0.0.1; 0.0.0.0 for other machines)")
    vw.add_argument("--duration", type=float, help="seconds (default: until Ctrl-C)")
    vw.add_argument("--all-robots", action="store_true", help="every robot on the bus, each under its own name")
    add_bus_arguments(vw)
    vw.set_defaults(func=cmd_view)
