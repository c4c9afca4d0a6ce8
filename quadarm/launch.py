"""Launchers: compose nodes on sessions. `walk` runs the whole robot in one process on one
session; `run_node` runs one node in its own process, so the robot can be spread over
processes and machines. The node code is the same either way.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

import zenoh

from core import messages as m
from core import secure
from core.bus import BusOptions, Node, freeze_heap, open_session, refuse_alive
from quadarm.roster import PLANNER, bridge_node, leg_node, walk_nodes


@contextmanager
def terminate_as_interrupt():
    """SIGTERM behaves like Ctrl-C, so every exit path closes the session (a session with
    callback subscribers left open hangs the process at exit)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def serve(duration_s: float | None = None, until=None) -> None:
    """Block until Ctrl-C, SIGTERM (which behaves as Ctrl-C), duration_s seconds or until()
    is true."""
    end = None if duration_s is None else time.monotonic() + duration_s
    try:
        with terminate_as_interrupt():
            while (end is None or time.monotonic() < end) and not (until is not None and until()):
                time.sleep(0.1 if end is None else max(0.0, min(0.1, end - time.monotonic())))
    except KeyboardInterrupt:
        pass


class Monitor(Node):
    """Counts what a person wants in a summary: events by kind. (The leg states by status
    are the leg nodes' own counts: a leg publishes its state on changes, not every tick.)"""

    def __init__(self, session, name: str = "monitor"):
        super().__init__(session, name)
        self.events: Counter[str] = Counter()
        self.event_log: list[m.Event] = []
        self.subscribe(m.EVENTS, self._on_event)

    def _on_event(self, key, ev: m.Event) -> None:
        self.events[ev.kind] += 1
        if len(self.event_log) < 1000:
            self.event_log.append(ev)


@dataclass
class WalkSummary:
    ticks: int
    missed: int
    duration_s: float
    latency_ms: dict[str, float]
    states: dict[str, int]
    events: dict[str, int]
    x_mm: float  # planner odometry: where the walk frame went, from where it started (x forward, y left)
    y_mm: float
    yaw_rad: float
    commands: int
    notes: list[str] = field(default_factory=list)
    gait: str = "trot"  # the command at the end: the gait and velocity asked (vx, vy mm/s, yaw rate rad/s) ...
    asked: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: float = 1.0  # ... and the factor the planner scaled that velocity by to what the legs can do
    missed_after_1s: int = 0  # missed deadlines after the first second of ticking

    @property
    def distance_mm(self) -> float:
        return math.hypot(self.x_mm, self.y_mm)

    def lines(self, verbose: bool = False) -> list[str]:
        """The summary a person reads; ``verbose``: also the developers' figures (latency)."""
        lat = self.latency_ms
        out = [f"ticks {self.ticks} in {self.duration_s:.1f} s, missed deadlines {self.missed}"
               + (f" ({self.missed_after_1s} after the first second)" if verbose else "")]
        if verbose:
            out.append(f"targets -> servo command at the bridges: p50 {lat.get('p50', float('nan')):.3f} ms, "
                       f"p99 {lat.get('p99', float('nan')):.3f} ms, max {lat.get('max', float('nan')):.3f} ms "
                       f"over {self.commands} commands")
        out.append(f"walked x {round(self.x_mm)} mm, y {round(self.y_mm)} mm from where it started (x forward, y left), "
                   f"turned {round(math.degrees(self.yaw_rad))} deg (planner odometry)")  # round: never "-0"
        out += self._speed_lines()
        out += [
            "leg states: " + (", ".join(f"{k} {v}" for k, v in sorted(self.states.items())) or "none"),
            f"collisions refused: {self.states.get('collision', 0)}",
            "events: " + (", ".join(f"{k} {v}" for k, v in sorted(self.events.items())) or "none"),
        ]
        return out + self.notes

    def _speed_lines(self) -> list[str]:
        def speed(v) -> str:
            return f"vx {v[0]:.0f} mm/s, vy {v[1]:.0f} mm/s, yaw {v[2]:.2f} rad/s"

        if self.gait == "stand" and any(self.asked):
            return [f"gait stand: the robot stands, the speed asked ({speed(self.asked)}) is not walked "
                    f"(give --gait crawl or trot to walk)"]
        if self.scale < 1.0:
            return [f"speed: asked {speed(self.asked)}; scaled by {self.scale:.2f} to "
                    f"{speed([v * self.scale for v in self.asked])}, what the legs' reach and servo speed allow"]
        return []


class McuError(RuntimeError):
    """The microcontrollers asked for could not be started or reached."""


def parse_mcu(spec: str) -> str | dict[str, str]:
    """``virtual``, ``sim``, or four pyserial URLs in leg order (``URL,URL,URL,URL``) or by
    name (``fl=URL,fr=URL,rl=URL,rr=URL``): a dict leg -> URL.

    >>> parse_mcu("rr=/dev/ttyUSB3,fl=/dev/ttyUSB0,fr=/dev/ttyUSB1,rl=/dev/ttyUSB2")["rl"]
    '/dev/ttyUSB2'
    """
    if spec in ("virtual", "sim"):
        return spec
    named: dict[str, str] = {}
    positional: list[str] = []
    why = ""
    for s in (s.strip() for s in spec.split(",")):
        k, sep, v = s.partition("=")
        if sep and k in m.LEGS:  # a URL may hold "=" too (socket://pi:7000?logging=debug), never after a leg name
            why = why or (f"leg {k} is given twice" if k in named else "")
            named[k] = v.strip()
        else:
            positional.append(s)
    if not why and named and positional:
        why = "it mixes URLs by leg name and in leg order"
    elif not why and named:
        missing = [n for n in m.LEGS if not named.get(n)]
        why = f"no URL for leg {', '.join(missing)}" if missing else ""
    elif not why:
        empty = [str(i + 1) for i, u in enumerate(positional) if not u]
        why = (f"{len(positional)} URLs given, one per leg is needed" if len(positional) != 4
               else f"URL {', '.join(empty)} is empty" if empty else "")
    if not why:
        return {n: named[n] for n in m.LEGS} if named else dict(zip(m.LEGS, positional))
    raise ValueError(f"--mcu {spec!r}: {why}; give virtual, sim, four serial URLs in the order {','.join(m.LEGS)} "
                     f"or fl=URL,fr=URL,rl=URL,rr=URL")


@contextmanager
def leg_backends(robot, mcu: str, connect_timeout_s: float = 15.0, sim_args: tuple[str, ...] = ("--changes-only",),
                 world=None, rate_hz: float | None = None):
    """The four bridges' backends for ``--mcu``: None (each bridge makes its virtual servos),
    or a SerialLink per leg, connected and configured, to the given URLs or to four simulated
    microcontrollers running the real firmware (``sim``; yielded as ``backends.sims``).
    ``world`` (a `sim.world.World`, with ``sim`` only): the boards' pulses drive its servos and
    its body's motion feeds the simulated MPU-6050, on one clock of ``1 / rate_hz`` ticks
    (`sim.mcu.McuWorld`, yielded as ``backends.clock``; it runs from before the links connect).
    Everything started here is stopped on exit."""
    spec = parse_mcu(mcu)
    if world is not None and spec != "sim":
        raise ValueError("the physics world is driven by virtual servos (--mcu virtual) or by simulated "
                         f"microcontrollers (--mcu sim), not by {mcu!r}: a real board cannot move it")
    if spec == "virtual":
        yield None
        return
    from bridge.serial_link import LinkError, LinkSettings, SerialLink
    from bridge.sim import SimError, SimLeg, build

    sims: dict = {}
    links: dict = {}
    clock = None
    try:
        if spec == "sim":
            try:
                build()
                imu = robot.spec.imu  # the board with the body's IMU gets the simulator's MPU-6050
                lockstep = ("--lockstep",) if world is not None else ()
                for n in m.LEGS:
                    chip = ("--imu", f"0x{imu.address:02x}") if imu is not None and imu.leg == n else ()
                    sims[n] = SimLeg((*sim_args, *lockstep, *chip)).start()
            except SimError as e:
                raise McuError(str(e)) from None
            spec = {n: s.pty for n, s in sims.items()}
            if world is not None:
                from sim.mcu import McuWorld

                clock = McuWorld(world, sims, 1.0 / float(rate_hz or robot.gait.rate_hz)).start()
        settings = LinkSettings.from_spec(robot.spec)
        if clock is not None:
            # the boards' time moves only when the clock's thread runs it: on a busy machine it can
            # stand still for longer than a board on a wall clock would take to answer
            settings = replace(settings, reply_timeout_s=max(settings.reply_timeout_s, LOCKSTEP_REPLY_TIMEOUT_S))
        for n in m.LEGS:
            kw = {"open_port": sims[n].open_port} if n in sims else {}
            links[n] = SerialLink.for_leg(spec[n], robot, n, on_event=_print_event, settings=settings, **kw).start()
        for n, link in links.items():
            try:
                ok = link.wait_connected(connect_timeout_s)
            except LinkError as e:
                raise McuError(f"leg {n} at {spec[n]}: {e}") from None
            if not ok:
                why = link.problem or (clock.error if clock is not None else None)
                raise McuError(f"leg {n}: no leg firmware answered at {spec[n]} in {connect_timeout_s:g} s"
                               + (f" ({why})" if why else ""))
        yield _Backends(links, sims, clock)
    finally:
        for link in links.values():
            link.close()
        if clock is not None:
            clock.close()
        for s in sims.values():
            s.stop()


LOCKSTEP_REPLY_TIMEOUT_S = 1.0  # a simulated board's reply, in wall time, when the physics world runs its clock


class _Backends(dict):
    def __init__(self, links, sims, clock=None):
        super().__init__(links)
        self.sims = sims
        self.clock = clock


WORLDS = ("mujoco",)


def walk(robot, command, duration_s: float | None, rate_hz: float | None = None, bus: BusOptions | None = None,
         progress: bool = True, on_start=None, record: str | None = None, on_stop=None, backends=None,
         world: str | None = None, video: str | None = None, session=None, slope_rad: float = 0.0,
         slope_yaw_rad: float = 0.0) -> WalkSummary:
    """The whole robot in one process: planner, four leg nodes, four bridges, one session.
    Runs for duration_s seconds (None: until Ctrl-C). ``backends``: leg -> servo backend
    (default: virtual servos; see ``leg_backends``); the bridges close them. ``record``: an
    MCAP file to record everything on the bus to (its 3D channels are added when it closes:
    `finish_recordings`). ``on_start(session)`` runs before the
    planner starts, ``on_stop()`` after the nodes have closed (both for viewers and tests).
    ``world="mujoco"``: the bridges drive the physics world's servos instead (sim/), and its
    node publishes the ground truth; ``video``: a GIF (or PNG) of the world, written at the end;
    ``slope_rad``: its floor tilted, rising towards ``slope_yaw_rad`` from the robot's heading.
    With a world and ``backends`` from `leg_backends` given that world (``--mcu sim``), the
    simulated boards' pulses drive it on their shared clock (``backends.clock``): the world is
    the clock's, and the slope is the one it was made with.
    Raises `core.bus.AlreadyAlive` before it starts anything when a node of this robot (its
    planner, a leg, a bridge, the world) is alive on the bus already: two would drive one robot.
    ``session``: an open session to run on instead, the caller's (left open), on which the caller
    has made that check itself (`refuse_alive` with `walk_nodes`)."""
    from bridge.node import BridgeNode, LatencyHistogram, TelemetryClock
    from gait.node import GaitNode
    from leg.node import LegNodes

    if world is not None and world not in WORLDS:
        raise ValueError(f"no world {world!r}; the worlds are {', '.join(WORLDS)}")
    clock = getattr(backends, "clock", None)
    if world is not None and backends and clock is None:
        raise ValueError("a physics world is driven by its virtual servos or by simulated microcontrollers "
                         "(leg_backends with the world: --mcu sim), not by serial URLs")
    if video is not None and world is None:
        raise ValueError("a video needs a world to film: give world='mujoco' (--world mujoco)")
    if (slope_rad or slope_yaw_rad) and world is None:
        raise ValueError("a slope is the physics world's floor: give world='mujoco' (--world mujoco)")
    sim_world, frames, world_node = None, None, None
    if world is not None:
        from sim.video import FrameRecorder, check_path
        from sim.world import World

        if clock is not None:
            sim_world = clock.world
            if (sim_world.slope_rad, sim_world.slope_yaw_rad) != (float(slope_rad), float(slope_yaw_rad)):
                raise ValueError("the simulated boards' world has another slope than the one asked")
        else:
            sim_world = World(robot, slope_rad=slope_rad, slope_yaw_rad=slope_yaw_rad)
        sim_world.steps_for(1.0 / float(rate_hz or robot.gait.rate_hz))  # the planner's tick, in whole steps
        if video is not None:
            check_path(video)
            frames = FrameRecorder()
    own_session = session is None
    if own_session:
        session = open_session(bus)
        try:
            refuse_alive(session, walk_nodes(world is not None))
        except BaseException:
            session.close()
            raise
    nodes: list[Node] = []
    legs = None  # LegNodes
    bridges: list = []
    planner = None
    recorder = None
    telemetry = None
    t0 = time.monotonic()
    try:
        if record is not None:
            from recordings.recorder import Recorder

            # written in the planner's thread after each tick (`GaitNode.after_tick`), not by a thread of its own
            recorder = Recorder(session, record, m.key_in(bus.namespace if bus else None, "quadarm/**"), robot=robot.spec,
                                clock=False)
        monitor = Monitor(session, "walk")
        nodes.append(monitor)
        # the four leg nodes of this process share one subscriber and one decision per tick
        legs = LegNodes(session, robot, m.LEGS)
        nodes += list(legs.values())
        bridges = [BridgeNode(session, robot, n, sim_world.servos[n] if sim_world and clock is None
                              else (backends or {}).get(n), clock=False) for n in m.LEGS]
        nodes += bridges
        telemetry = TelemetryClock(bridges)  # one clock for the four bridges' telemetry
        if sim_world is not None:
            from sim.node import WorldNode

            world_node = WorldNode(session, robot, sim_world, rate_hz, on_tick=frames.capture if frames else None,
                                   clock=clock)
            nodes.append(world_node)
        if robot.spec.imu is not None:  # the body's IMU (a board's, or the world's): its attitude on quadarm/attitude
            from gait.attitude import AttitudeNode

            # simavr's chip alone measures a still body without noise: its repeated values are no
            # fault (fed by the world, it has the description's noise)
            sims = getattr(backends, "sims", None)
            nodes.append(AttitudeNode(session, robot.spec.imu, stuck_s=0.0 if sims and clock is None else None))
        planner = GaitNode(session, robot, rate_hz, command=command)  # local: it does not lapse as a bus command does
        nodes.append(planner)
        if recorder is not None:
            planner.after_tick.append(recorder.pump_due)
        if on_start is not None:
            on_start(session)
        with terminate_as_interrupt():
            bar = _progress_bar(duration_s) if progress else None
            planner.start(duration_s)
            _wait(planner, duration_s, bar)
    except KeyboardInterrupt:
        pass
    finally:
        if planner is not None:
            planner.stop()
        for n in [*(legs.values() if legs is not None else ()), *bridges]:  # shutting down: the planner and the legs going away is no news
            n.stop()
        time.sleep(0.05)  # let the last messages arrive
        if telemetry is not None:
            telemetry.close()
        for n in reversed(nodes):
            n.close()
        if recorder is not None:
            recorder.close()
        if on_stop is not None:
            on_stop()
        if own_session:
            session.close()
    if planner is None:  # a Ctrl-C while the nodes were being made: no robot ran, nothing to sum up
        raise KeyboardInterrupt
    lat = LatencyHistogram.merged(b.latency for b in bridges).stats()
    st = planner.state
    notes = [f"recorded {recorder.messages} messages to {', '.join(map(str, recorder.files))}",
             finish_recordings(recorder.files)] if recorder is not None else []
    if world_node is not None and world_node.last is not None:
        s = world_node.last
        how = (f"one clock with the simulated boards: {clock.ticks} ticks in {clock.wall_s:.2f} s of wall time, "
               f"{clock.rtf:.2f}x real time; waiting for the boards {clock.boards_s:.2f} s, stepping the world "
               f"{clock.world_s:.2f} s" + (f"; stopped: {clock.error}" if clock.error else "") if clock is not None
               else f"{world_node.waited_out} of {world_node.ticks} ticks stepped without all four servo commands")
        notes.append(f"world ({world}): the body moved to x {s.body_xyz_mm[0]:.0f} y {s.body_xyz_mm[1]:.0f} mm, yaw "
                     f"{math.degrees(s.body_rpy_rad[2]):.0f} deg, height {s.body_xyz_mm[2]:.1f} mm after {s.t_s:.2f} s simulated "
                     f"({how})")
    if frames is not None:
        cut = frames.cut_at_s
        written = frames.write(video)
        cut_note = f"; the first {cut:.1f} s only: {frames.max_frames} frames at most" if cut is not None and written.suffix.lower() == ".gif" else ""
        notes.append(f"video: {written} ({len(frames.frames)} frames{cut_note})")
    notes += [_bridge_line(b) for b in bridges if b.last_telemetry is not None and b.backend.name != "virtual"]
    states = Counter()
    for leg in legs.values():
        states.update(leg.counts)
    asked = planner.cmd
    return WalkSummary(planner.ticks, planner.missed, time.monotonic() - t0, lat, dict(states), dict(monitor.events),
                       *map(float, st.odom), sum(b.received for b in bridges), notes,
                       asked.gait, (asked.vx, asked.vy, asked.yaw_rate), float(st.scale), planner.missed_after_1s)


def _bridge_line(b) -> str:
    t = b.last_telemetry
    rtt = f"{t.rtt_ms:.2f} ms" if t.rtt_ms is not None else "none"
    return (f"bridge {b.leg} ({t.backend}): acked seq {t.acked_seq}, rtt {rtt}, timeouts {t.timeouts}, crc errors {t.crc_errors}, "
            f"frame errors {t.frame_errors}, rejected {t.rejected}, reconnects {t.reconnects}, refused {b.refused}, "
            f"flags {'/'.join(t.flags) or 'none'}")


def _progress_bar(duration_s):
    """The walk's progress bar, made before the planner's first tick: importing tqdm and drawing
    the bar while the planner runs would take the interpreter from it for a tick or two."""
    from tqdm import tqdm

    return tqdm(total=duration_s, unit="s", file=sys.stderr, bar_format="{l_bar}{bar}| {n:.1f}/{total_fmt} s {postfix}"
                if duration_s else "{desc} {n:.1f} s {postfix}", leave=False)


def progress_text(targets: m.FootTargets) -> str:
    """The progress line's words for the planner's last targets: gait/mode, where the body is,
    the feet down and, on three or four (crawl, stand), the static margin: how far the mass
    centre is inside their polygon. On two (a trot's stride) there is no polygon to be inside:
    the trot balances by stepping, and the line says so instead of a negative margin."""
    down = sum(getattr(targets.contact, n) for n in m.LEGS)
    where = f"{targets.gait}/{targets.mode} x {targets.body_xyz[0]:.0f} y {targets.body_xyz[1]:.0f} mm"
    if down >= 3:
        return f"{where}, {down} feet down, margin {targets.margin_mm:.0f} mm"
    return f"{where}, {down} feet down, stepping (no static margin)"


def _wait(planner, duration_s, bar) -> None:
    start = time.monotonic()
    try:
        while planner._thread is not None and planner._thread.is_alive():
            planner._thread.join(timeout=0.25)
            if bar is not None:
                last = planner.last
                bar.n = min(time.monotonic() - start, duration_s or 1e9)
                if last is not None:
                    bar.set_postfix_str(progress_text(last), refresh=False)
                bar.refresh()
    finally:
        if bar is not None:
            bar.close()


def run_node(kind: str, robot, leg, bus: BusOptions | None, duration_s: float | None = None,
             rate_hz: float | None = None, port: str | None = None) -> None:
    """One node in this process, on its own session, until Ctrl-C, SIGTERM or duration_s.
    A bridge node drives virtual servos, or with ``port`` (a pyserial URL) its leg's
    microcontroller. Kind ``legs``: the leg nodes of ``leg`` (a tuple of names) in one process,
    sharing one decision per targets message (`leg.node.LegNodes`), as `walk` runs them: each
    is still its own node on the bus, and a fraction of the CPU of one process per leg.
    Raises `core.bus.AlreadyAlive` before it starts when a node of the same name is alive in
    this robot already."""
    if kind not in ("gait", "leg", "legs", "bridge"):
        raise ValueError(f"no node kind {kind!r}; allowed: gait, leg, legs, bridge")
    names = ([PLANNER] if kind == "gait" else [leg_node(n) for n in leg] if kind == "legs"
             else [(leg_node if kind == "leg" else bridge_node)(leg)])
    session = open_session(bus)
    node = None
    until = None
    try:
        refuse_alive(session, names)
        with terminate_as_interrupt():
            if kind == "gait":
                from gait.node import GaitNode

                node = GaitNode(session, robot, rate_hz)
                node.start(duration_s)
                try:
                    while node._thread.is_alive():
                        node._thread.join(timeout=0.5)
                finally:  # a planner on its own says what a walk's summary says of it
                    node.stop()
                    print(f"quadarm: node planner: ticks {node.ticks}, missed deadlines {node.missed}", file=sys.stderr, flush=True)
            else:
                if kind == "leg":
                    from leg.node import LegNode

                    node = LegNode(session, robot, leg)
                elif kind == "legs":
                    from leg.node import LegNodes

                    node = LegNodes(session, robot, leg)
                elif kind == "bridge":
                    from bridge.node import BridgeNode

                    backend = None
                    if port is not None:
                        from bridge.serial_link import SerialLink

                        backend = SerialLink.for_leg(port, robot, leg, on_event=_print_event)
                    node = BridgeNode(session, robot, leg, backend)
                    if backend is not None:
                        backend.start()
                        until = lambda: backend.error is not None  # noqa: E731
                freeze_heap()
                print(f"quadarm: node {node.name} running", file=sys.stderr, flush=True)
                serve(duration_s, until)
    except KeyboardInterrupt:
        pass
    finally:
        if node is not None:
            node.close()
        session.close()
        if kind == "bridge" and node is not None and node.latency.n:  # a bridge on its own says what a walk's summary says of it
            lat = node.latency.stats()
            print(f"quadarm: node {node.name}: {node.received} servo commands, latency from the planner's tick p50 "
                  f"{lat['p50']:.3f} ms, p99 {lat['p99']:.3f} ms, max {lat['max']:.3f} ms", file=sys.stderr, flush=True)
    if until is not None and until():
        raise McuError(node.backend.error)


def _print_event(kind: str, message: str, level: str = "info") -> None:
    print(f"quadarm: {message}", file=sys.stderr, flush=True)


def run_recorder(out, keyexpr: str | tuple[str, ...], robot, bus: BusOptions | None, split_bytes=None, split_s=None,
                 duration_s: float | None = None, live_3d: bool = False) -> list:
    """`quadarm record`: record the bus (another machine's robot, too) until Ctrl-C/SIGTERM;
    ``keyexpr`` one key expression or several (every robot: quadarm/** and */quadarm/**).
    ``live_3d``: the Foxglove 3D channels while recording (a laptop); else when it closes
    (`finish_recordings`)."""
    from recordings.recorder import Recorder

    session = open_session(bus)
    rec = None
    try:
        rec = Recorder(session, out, keyexpr, robot, split_bytes, split_s, foxglove_3d=live_3d)
        what = keyexpr if isinstance(keyexpr, str) else " and ".join(keyexpr)
        print(f"quadarm: recording {what} to {out}", file=sys.stderr, flush=True)
        serve(duration_s)
    finally:
        files = rec.close() if rec is not None else []
        session.close()
    if rec is not None:
        print(f"quadarm: recorded {rec.messages} messages to {', '.join(map(str, files))}", file=sys.stderr)
        if not live_3d and files:
            print(f"quadarm: {finish_recordings(files)}", file=sys.stderr)
    return files


def _lowest_priority() -> None:
    # in the child before it runs: the scheduler's idle class where there is one (Linux), and nice 19
    os.nice(19)
    if hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_IDLE"):
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        except OSError:
            pass


def finish_recordings(files) -> str:
    """Add the Foxglove 3D channels to closed recordings of the bus channels (``quadarm record
    --finish``: `recordings.recorder.finish`) in a process of their own at the lowest priority
    (SCHED_IDLE, nice 19), so that neither the robot's tick nor its process's memory pays for
    them, and wait for it: when this returns the recordings show the robot in 3D. Interrupted
    (Ctrl-C), it stops waiting and the process goes on by itself (a session of its own). Returns a
    line for the summary: how long it took and the CPU it used."""
    files = [str(f) for f in files]
    cmd = [sys.executable, "-c", "import sys; from quadarm.cli import main; sys.exit(main())", "record", "--finish", *files]
    t0 = time.monotonic()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, preexec_fn=_lowest_priority, start_new_session=True)
    try:
        _, status, ru = os.wait4(p.pid, 0)
    except KeyboardInterrupt:
        return f"the 3D channels are being added to {', '.join(files)} by process {p.pid} (idle priority), on its own"
    code = os.waitstatus_to_exitcode(status)
    if code != 0:
        return f"adding the 3D channels failed (exit {code}); the recording has the bus channels: quadarm record --finish {' '.join(files)}"
    return (f"3D channels added in {time.monotonic() - t0:.1f} s once the recording closed "
            f"(finish CPU {ru.ru_utime + ru.ru_stime:.2f} s, idle priority)")


def run_router(bus: BusOptions, duration_s: float | None = None) -> None:
    """A zenoh router (a Python session in router mode: there is no zenohd on PyPI). With
    ``bus.secure`` it is the router of the locked bus: a TLS listener only, mTLS, passwords and
    the profile's access list (`core.secure.router_config`)."""
    if bus.secure:
        cfg, listen, acl = secure.router_config(bus)
        session = zenoh.open(cfg)
        what = (f" (secure profile {Path(bus.secure).resolve()}: mTLS, passwords, "
                f"access list {'on' if acl else 'OFF'})")
    else:
        opts = BusOptions("router", bus.listen or ["tcp/127.0.0.1:7447"], bus.connect, bus.config_file)
        session, listen, what = open_session(opts), opts.listen, ""
    print(f"quadarm: router listening on {', '.join(listen)}{what}", file=sys.stderr, flush=True)
    try:
        serve(duration_s)
    finally:
        session.close()
