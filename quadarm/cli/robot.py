"""`quadarm walk`, `node`, `router`, `estop`, `pose`, `teleop`: running the robot (in one
process or one node per process) and saying things to it."""

from __future__ import annotations

import math
import os
import shutil
import sys
import time
from contextlib import contextmanager, nullcontext
from pathlib import Path

from core import messages as msgs
from core import secure
from core.bus import (ESTOP_GAP_S, ESTOP_SENDS, REALTIME_PRIORITY, AlreadyAlive, BusOptions, Node, RealtimeError, Repeater,
                      add_bus_arguments, refuse_alive, robot_name, set_realtime)
from core.secure import SecureError
from quadarm import teleop
from quadarm.launch import McuError, leg_backends, parse_mcu, run_node, run_router, serve, walk
from quadarm.roster import PLANNER, Hearers, nobody_hears, walk_nodes

from .common import (EXIT_FAIL, EXIT_OK, InputError, bus_node, bus_options, bus_session, check_ports, finite, output_file,
                     rerun_stream, robot_of, say)


def cmd_walk(args) -> int:

    if getattr(args, "secure", None):
        raise SecureError("walk --secure is refused: walk runs planner, legs and bridges on one session, and no single "
                          "identity of the secure profile may do all of that; run the nodes as separate processes "
                          "(quadarm router --secure DIR; quadarm node gait|leg NAME|bridge NAME --secure DIR)")
    robot = robot_of(args)
    finite(**{"--vx": args.vx, "--vy": args.vy, "--yaw-rate": args.yaw_rate, "--rate": args.rate, "--duration": args.duration,
              "--slope-deg": args.slope_deg, "--slope-yaw-deg": args.slope_yaw_deg})
    if (args.slope_deg or args.slope_yaw_deg) and not args.world:
        raise InputError("--slope-deg tilts the physics world's floor: add --world mujoco")
    if not abs(args.slope_deg) < 45:
        raise InputError(f"--slope-deg must be under 45 degrees either way, got {args.slope_deg:g}")
    if args.rate is not None and args.rate <= 0:
        raise InputError("--rate must be positive (Hz)")
    if args.duration is not None and args.duration <= 0:
        raise InputError("--duration must be positive (seconds)")
    try:
        ports = parse_mcu(args.mcu)
    except ValueError as e:
        raise InputError(str(e)) from None
    if args.world and isinstance(ports, dict):
        raise InputError(f"--world {args.world} is driven by virtual servos or by simulated microcontrollers (--mcu sim), "
                         f"not by real boards: drop --mcu {args.mcu}, or give --mcu sim")
    if isinstance(ports, dict):
        check_ports(ports)
    from gait.planner import Command

    cmd = Command(vx=args.vx, vy=args.vy, yaw_rate=args.yaw_rate, gait=args.gait, height=args.height)
    print(f"quadarm walk: {robot.name}, gait {args.gait}, vx {args.vx:g} mm/s, vy {args.vy:g} mm/s, yaw {args.yaw_rate:g} rad/s, "
          f"{'%g s' % args.duration if args.duration else 'until Ctrl-C'}", file=sys.stderr)
    record = None
    if not args.no_record:
        record = args.record or str(Path("recordings") / f"walk-{time.strftime('%Y%m%d-%H%M%S')}.mcap")
    if args.video is not None:
        output_file(args.video, "--video")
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

    try:
        # the robot's nodes are checked before anything starts: walk checks them on its own session, and
        # here before the microcontrollers of --mcu are opened or started
        hardware = robot_session(args, walk_nodes(bool(args.world))) if args.mcu != "virtual" else nullcontext()
        with hardware as session, leg_backends(robot, args.mcu, world=mcu_world(robot, args), rate_hz=args.rate) as backends:
            summary = walk(robot, cmd, args.duration, args.rate, bus_options(args), progress=not args.quiet,
                           record=record, on_start=on_start, on_stop=on_stop, backends=backends, world=args.world,
                           video=args.video, session=session, slope_rad=math.radians(args.slope_deg),
                           slope_yaw_rad=math.radians(args.slope_yaw_deg))
            for n, s in (getattr(backends, "sims", None) or {}).items():
                counts = [s.counts[j.pin] for j in robot.legs[n].servos.joints]
                summary.notes.append(f"simulated MCU {n} ({s.pty}): {'/'.join(map(str, counts))} pulse lines measured, "
                                     f"{s.counts['rx_frame']} frames taken, simulated time {s.now_ms / 1e3:.1f} s")
    except (McuError, ValueError, AlreadyAlive) as e:
        raise InputError(str(e)) from None
    except KeyboardInterrupt:  # before the robot ran (building, starting, connecting): nothing to sum up
        print("quadarm walk: interrupted before the robot started", file=sys.stderr)
        return 130
    for line in summary.lines(verbose=args.verbose) + view_lines(args.rrd, record):
        print(line)
    return EXIT_OK


def mcu_world(robot, args):
    """``--world mujoco --mcu sim``: the physics world the simulated boards drive (`sim.mcu`),
    made before they start; otherwise None (walk makes its own world)."""
    if not (args.world and args.mcu == "sim"):
        return None
    from sim.world import World

    return World(robot, slope_rad=math.radians(args.slope_deg), slope_yaw_rad=math.radians(args.slope_yaw_deg))


def view_lines(rrd: str | None, mcap: str | None) -> list[str]:
    """How to look at what a walk wrote: the rerun viewer of quadarm's venv on the .rrd, Foxglove
    (or rerun, through replay) on the MCAP recording."""
    out = []
    if rrd is not None:
        out.append(f"view it: {_beside_python('rerun')} {rrd}   (the rerun viewer, installed with quadarm)")
    if mcap is not None:
        out.append(f"{'     or' if out else 'view it:'} open {mcap} in Foxglove (Open local file); in rerun: "
                   f"{_beside_python('quadarm')} replay {mcap}")
    return out


def _beside_python(name: str) -> str:
    """The command ``name`` as installed beside this Python (the venv's bin: rerun-sdk's viewer,
    quadarm itself), relative to the working folder when it is under it."""
    found = shutil.which(name, path=str(Path(sys.executable).parent)) or shutil.which(name) or name
    return os.path.relpath(found) if Path(found).is_relative_to(Path.cwd()) else found


@contextmanager
def robot_session(args, nodes):
    """The command's session, once none of ``nodes`` (planner, leg/fl, ...) is alive in its robot
    already (`AlreadyAlive`)."""
    with bus_session(args) as session:
        refuse_alive(session, nodes)
        yield session


def cmd_node(args) -> int:

    args.name = args.name if args.name is not None else args.leg
    if args.kind in ("leg", "bridge") and args.name not in msgs.LEGS:
        raise InputError(f"quadarm node {args.kind} needs a leg name: fl, fr, rl or rr")
    if args.kind == "legs":
        args.name = parse_legs(args.name)
        if args.secure:  # the locked bus's access list gives each leg node an identity of its own
            raise InputError("quadarm node legs: the locked bus gives each leg node its own identity (leg-fl, ...), "
                             "which only it may publish as; run quadarm node leg NAME for each leg with --secure")
    if args.port is not None and args.kind != "bridge":
        raise InputError("--port is for a bridge node (the serial line to its leg's microcontroller)")
    opts = bus_options(args)
    if args.secure and not args.identity:  # the node's own identity: planner, leg-fl, bridge-fl, ... (rex/planner in a class)
        opts.identity = secure.identity_of(opts.namespace, "planner" if args.kind == "gait" else f"{args.kind}-{args.name}")
    realtime(args)
    try:
        run_node(args.kind, robot_of(args), args.name, opts, args.duration, args.rate, args.port)
    except (McuError, AlreadyAlive) as e:
        raise InputError(str(e)) from None
    return EXIT_OK


def parse_legs(spec: str | None) -> tuple[str, ...]:
    """The legs of ``quadarm node legs``: comma separated, in any order (None: all four), in leg order.

    >>> parse_legs("rr,fl")
    ('fl', 'rr')
    """
    if spec is None:
        return msgs.LEGS
    names = [n.strip() for n in spec.split(",")]
    bad = [n for n in names if n not in msgs.LEGS]
    if bad or len(set(names)) != len(names):
        why = f"no leg {bad[0]!r}" if bad else "a leg is given twice"
        raise InputError(f"quadarm node legs {spec!r}: {why}; give legs from fl, fr, rl, rr, comma separated (default all four)")
    return tuple(n for n in msgs.LEGS if n in names)


def cmd_router(args) -> int:

    opts = BusOptions.from_args(args)
    realtime(args)
    run_router(opts, args.duration)
    return EXIT_OK


def realtime(args) -> None:
    """--realtime: this process's threads, and those its session starts, on the real-time
    scheduler (before the session opens: its threads inherit it)."""
    if args.realtime:
        try:
            set_realtime()
        except RealtimeError as e:
            raise InputError(str(e)) from None


def add_realtime_argument(parser) -> None:
    parser.add_argument("--realtime", action="store_true",
                        help=f"run on the real-time scheduler (SCHED_FIFO {REALTIME_PRIORITY}): the tick's wake-ups come "
                             "before other programs' work (needs root, CAP_SYS_NICE or an rtprio limit)")


def cmd_estop(args) -> int:
    """The estop of one robot (its namespace, or the robot with none), or with --all-robots of
    every robot on the bus: the one with no namespace and every namespaced one (one put on an
    expression for all of them, and one per robot of a class's locked-bus profile, whose access
    list lets only a robot's own key through to its nodes). Anyone may engage it; only those who
    may command a robot (its planner, its teleop) may release it."""
    topic = msgs.ESTOP_RELEASE if args.release else msgs.ESTOP_ENGAGE
    opts = bus_options(args)
    if args.release and opts.secure and opts.identity and opts.identity.rpartition(secure.ROBOT_SEP)[2] not in topic.publishers:
        # the router would drop it silently: say so instead of "released"
        raise SecureError(f"identity {opts.identity} may not release the estop (only {', '.join(topic.publishers)} may: "
                          f"those who may command the robot); give --identity {topic.publishers[0]}")
    if args.all_robots:
        robots = secure.Profile.load(opts.secure).robots if opts.secure else ()
        keys = [*msgs.keys_in(None, topic.key, all_robots=True), *(msgs.key_in(r, topic.key) for r in robots)]
    else:
        keys = [topic.key]
    with bus_session(args) as session:
        node = Node(session, "estop", namespace=None) if args.all_robots else Node(session, "estop")
        hear = Hearers(session, all_robots=args.all_robots)  # (and the time for the node's publisher to find the robot's subscribers)
        try:
            for _ in range(ESTOP_SENDS):  # a stop must get through: say it more than once
                for key in keys:
                    node.publish(key, msgs.Estop(source="cli", reason=args.reason))
                time.sleep(ESTOP_GAP_S)
            held = estop_held(session, None if args.all_robots else node.namespace, args.all_robots)
            heard = hear.robots() if args.all_robots else {hear.namespace: hear.who()}
        finally:
            hear.close()
            node.close()
    return say_heard(args.release, {ns: who for ns, who in heard.items() if who}, held, args.all_robots, hear.namespace)


def estop_held(session, namespace: str | None, all_robots: bool = False, timeout_s: float = 1.0) -> set[str | None]:
    """The robots (namespaces) in which a node says the estop holds: each node that follows the
    estop answers a query on its engage key while it holds (`core.bus.Node.latch`)."""
    held = set()
    for key in msgs.keys_in(namespace, msgs.ESTOP_ENGAGE.key, all_robots):
        for reply in session.get(key, timeout=timeout_s):
            if reply.ok is not None:
                held.add(msgs.split_key(str(reply.ok.key_expr))[0])
    return held


def say_heard(release: bool, heard: dict, held: set, all_robots: bool, namespace: str | None) -> int:
    """Tell what came of an estop: per robot, who heard it, and whether its nodes now say it holds
    (an engage) or no longer (a release). Exit 2 when nobody heard it or a robot disagrees."""
    said = "estop release" if release else "estop"
    if not heard:
        print(f"quadarm: {said} sent, but nobody heard it: {nobody_hears('any robot' if all_robots else robot_name(namespace))}",
              file=sys.stderr)
        return EXIT_FAIL
    code = EXIT_OK
    lines = []
    for ns, who in sorted(heard.items(), key=lambda kv: (kv[0] is not None, kv[0] or "")):
        if (ns in held) == release:  # an engage that nobody holds, a release that someone still holds
            code = EXIT_FAIL
            why = ("it still holds there: a node missed the release or the estop was engaged again; say it again"
                   if release else "none of them says it holds")
            print(f"quadarm: {said} sent to {robot_name(ns)} ({who} alive), but {why}", file=sys.stderr)
        else:
            lines.append((ns, who))
    if lines:
        verb = "released" if release else "engaged"
        if all_robots:
            print(f"estop {verb} (every robot): " + "; ".join(f"{robot_name(ns)}: heard by {who}" for ns, who in lines))
        else:
            ns, who = lines[0]
            print(f"estop {verb}" + (f" (robot {ns})" if ns else "") + f": heard by {who}")
    return code


def cmd_pose(args) -> int:
    """Stand and hold a body pose (the planner scales it to what the legs reach, and says so)
    while this command runs: it repeats the pose (a command from the bus lapses after the
    robot's command_lease_s), and when it ends the robot stands level again."""

    vals = [args.height, args.roll_deg, args.pitch_deg, args.yaw_deg, args.duration]
    if not all(v is None or math.isfinite(v) for v in vals):
        raise InputError("pose values must be finite numbers")
    if args.duration is not None and args.duration <= 0:
        raise InputError("--duration must be positive (seconds)")
    what = (f"stand: roll {args.roll_deg:g}, pitch {args.pitch_deg:g}, yaw {args.yaw_deg:g} deg"
            + (f", height {args.height:g} mm" if args.height is not None else ""))
    with bus_node(args, "pose") as node:
        hear = Hearers(node.session, say)
        rep = None
        try:
            if not hear.has(PLANNER):
                print(f"quadarm: nothing would hold this pose: {nobody_hears(robot_name(hear.namespace), 'planner')}", file=sys.stderr)
                return EXIT_FAIL
            rep = Repeater(node)
            rep.set(msgs.CMD_VELOCITY.key, msgs.VelocityCommand(gait="stand", body_height=args.height))
            rep.set(msgs.CMD_POSE.key, msgs.PoseCommand(height=args.height, roll=math.radians(args.roll_deg),
                                                        pitch=math.radians(args.pitch_deg), yaw=math.radians(args.yaw_deg)))
            print(what + (f" for {args.duration:g} s" if args.duration else " until Ctrl-C") + f"; heard by {hear.who()}",
                  file=sys.stderr, flush=True)
            hear.watch()
            serve(args.duration)
        finally:
            if rep is not None:
                rep.close()
            hear.close()
    print(what + "; released (the robot stands level once the pose lapses)")
    return EXIT_OK


def cmd_teleop(args) -> int:
    if args.gamepad is not None or args.list_gamepads or args.gamepad_test or args.mapping:
        return _gamepad(args)
    with bus_session(args) as session:
        try:
            teleop.run(session)
        except KeyboardInterrupt:
            pass
    return EXIT_OK


def _gamepad(args) -> int:
    try:
        from quadarm import gamepad
    except ImportError as e:
        raise InputError(f"the gamepad needs the evdev package (Linux): {e}") from None
    try:
        gamepad.check_device(args.gamepad)
        if args.list_gamepads:
            return EXIT_OK if gamepad.list_gamepads() else EXIT_FAIL
        mapping = gamepad.load_mapping(args.mapping)  # a bad file stops here: nothing opened, nothing moves
        if args.gamepad_test:
            gamepad.show(gamepad.PadReader(args.gamepad or None), mapping)
            return EXIT_OK
        heights = gamepad.heights_for(robot_of(args))
        with bus_session(args) as session:
            gamepad.run(session, mapping, heights, args.gamepad or None)
    except gamepad.GamepadError as e:
        raise InputError(str(e)) from None
    except KeyboardInterrupt:
        pass
    return EXIT_OK


def add_commands(sub, common) -> None:
    wk = sub.add_parser("walk", parents=[common], help="run the whole robot (planner, four legs, four bridges) in one process")
    wk.add_argument("--gait", choices=("crawl", "trot", "stand"), default="trot", help="gait (default trot)")
    wk.add_argument("--vx", type=float, default=0.0, help="forward speed, mm/s")
    wk.add_argument("--vy", type=float, default=0.0, help="speed to the left, mm/s")
    wk.add_argument("--yaw-rate", type=float, default=0.0, help="turn rate, rad/s (positive: to the left)")
    wk.add_argument("--height", type=float, help="body height, mm (default: the stance of the description)")
    wk.add_argument("--duration", type=float, help="seconds to run (default: until Ctrl-C)")
    wk.add_argument("--rate", type=float, help="planner rate, Hz (default: the description's, 100)")
    wk.add_argument("--quiet", action="store_true", help="no progress line")
    wk.add_argument("--verbose", action="store_true", help="also the developers' figures in the summary (latency)")
    wk.add_argument("--record", metavar="FILE", help="record to FILE (default recordings/walk-DATE-TIME.mcap)")
    wk.add_argument("--no-record", action="store_true", help="do not record")
    wk.add_argument("--rerun", action="store_true", help="show the walk live in the rerun viewer")
    wk.add_argument("--rrd", metavar="FILE", help="log the walk to a rerun .rrd file")
    wk.add_argument("--world", choices=("mujoco",), help="walk in the physics world (pip install quadarm[sim]): its servos, or with --mcu sim "
                    "the simulated boards' pulses, move the robot")
    wk.add_argument("--slope-deg", type=float, default=0.0, metavar="D",
                    help="with --world: the floor tilted by D degrees, the robot facing uphill (default 0)")
    wk.add_argument("--slope-yaw-deg", type=float, default=0.0, metavar="Y",
                    help="with --slope-deg: uphill lies Y degrees to the left of the robot's heading (default 0)")
    wk.add_argument("--video", metavar="FILE", help="with --world: film it to FILE (.gif animated, .png the last frame)")
    wk.add_argument("--mcu", default="virtual", metavar="SPEC",
                    help="the servos: virtual (in-process, default), sim (four simulated microcontrollers running the real "
                    "firmware), or four serial URLs in leg order fl,fr,rl,rr (or fl=URL,fr=URL,rl=URL,rr=URL)")
    add_bus_arguments(wk)
    wk.set_defaults(func=cmd_walk)

    nd = sub.add_parser("node", parents=[common],
                        help="run one node in this process: gait, leg NAME, bridge NAME, or legs [fl,fr,...] "
                             "(several leg nodes in one process, sharing their work)")
    nd.add_argument("kind", choices=("gait", "leg", "legs", "bridge"))
    nd.add_argument("name", nargs="?", help="the leg (fl, fr, rl, rr) for leg and bridge nodes; legs: comma separated "
                                            "(default all four)")
    nd.add_argument("--duration", type=float, help="seconds to run (default: until Ctrl-C / SIGTERM)")
    nd.add_argument("--rate", type=float, help="planner rate, Hz (gait node)")
    nd.add_argument("--port", metavar="URL", help="bridge node: its leg's microcontroller (a serial device, socket://, a pty)")
    add_realtime_argument(nd)
    add_bus_arguments(nd)
    nd.set_defaults(func=cmd_node)

    rt = sub.add_parser("router", help="run a zenoh router (default: listening on tcp/127.0.0.1:7447)")
    rt.add_argument("--duration", type=float, help="seconds to run (default: until Ctrl-C)")
    add_realtime_argument(rt)
    add_bus_arguments(rt, namespace=False)
    rt.set_defaults(func=cmd_router)

    es = sub.add_parser("estop", help="emergency stop: every leg holds where it is (--release to let go)")
    es.add_argument("--release", action="store_true")
    es.add_argument("--reason", default="quadarm estop")
    es.add_argument("--all-robots", action="store_true", help="every robot on the bus, whatever its namespace")
    add_bus_arguments(es)
    es.set_defaults(func=cmd_estop)

    ps = sub.add_parser("pose", help="stand and hold a body pose on the running robot (height, roll, pitch, yaw) while it runs")
    ps.add_argument("--height", type=float, metavar="MM", help="body height, mm")
    ps.add_argument("--roll-deg", type=float, default=0.0)
    ps.add_argument("--pitch-deg", type=float, default=0.0)
    ps.add_argument("--yaw-deg", type=float, default=0.0)
    ps.add_argument("--duration", type=float, metavar="S", help="hold the pose S seconds (default: until Ctrl-C); then it lapses")
    add_bus_arguments(ps)
    ps.set_defaults(func=cmd_pose)

    tp = sub.add_parser("teleop", help="keyboard velocity commands (arrows/WASD, Q/E turn, space stop), or a gamepad")
    tp.add_argument("--gamepad", nargs="?", const="", metavar="DEVICE", help="drive with a gamepad (hold LB/L1 to walk): "
                    "DEVICE is /dev/input/by-id/... or /dev/input/eventN; default the first pad found")
    tp.add_argument("--list-gamepads", action="store_true", help="list the gamepads with their names and paths")
    tp.add_argument("--gamepad-test", action="store_true", help="print the pad's axes and buttons as they move (to write a mapping)")
    tp.add_argument("--mapping", metavar="FILE", help="a gamepad mapping (TOML, the shape of quadarm/gamepad.toml) over the default")
    tp.add_argument("--robot", metavar="FILE", help="robot description TOML (the body heights the pad may ask for)")
    add_bus_arguments(tp)
    tp.set_defaults(func=cmd_teleop)
