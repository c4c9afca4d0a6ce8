"""Benchmark of the walking pipeline's latency: planner tick -> all four servo commands at the bridges.

What it measures, for each planner rate (default 100 Hz and 400 Hz), with the robot trotting
(default: ``--gait trot --vx 60``, the README's example) for ``--duration`` seconds (default 10)
after a warm-up:

1. **floor** -- the same pipeline as plain function calls, no bus: ``Planner.step`` -> the
   FootTargets message (built as ``GaitNode.tick`` builds it) -> for each leg
   ``LegDecider.decide`` -> servo mapping (``servo_deg``, ``pulse_us``) ->
   ``VirtualServos.command``, on the same schedule as ``GaitNode.run``. The latency is from the
   point where the node would stamp the message (after the planner step) to the fourth
   ``VirtualServos.command``; the whole tick (step included) is reported beside it.
2. **one process** -- one zenoh session, a monitor, four leg nodes (``LegNodes``, as ``quadarm walk``), four ``BridgeNode`` and a
   ``GaitNode`` composed as ``quadarm.launch.walk`` composes them. Each bridge gets a virtual
   servo set wrapped in a pass-through tap (the ``backend=`` argument of ``BridgeNode``): when
   the bridge hands a command to its backend, the tap records the bridge's own latency
   sample (``BridgeNode.latency.last_ns``) with the bridge's ``last_targets_seq``, so every
   sample gets its targets seq. "All four arrived" for a tick is the
   largest of the four bridges' latencies for that targets seq. Missed ticks: ``GaitNode.missed``
   over the measuring window.
3. **across processes** -- the planner, each leg node and each bridge as separate OS processes
   (``quadarm node gait|leg NAME|bridge NAME --connect tcp/127.0.0.1:PORT --rate R``, 9
   processes) on a fresh port. By default this script's own measuring session is the listening
   peer they all connect to (zenoh gossip then links the peers directly; the number of direct
   links the measuring session has is printed); ``--hub router`` starts ``quadarm router`` on
   the port instead. A command's latency is ``arrival - targets_stamp_ns`` (CLOCK_MONOTONIC is
   shared by the processes of one machine), "all four arrived" per targets seq the largest of
   its four. By default (``--observer bridges``) the arrivals are taken by the bridges
   themselves: each bridge process runs as ``benchmarks/bridge_probe.py``, which keeps every
   command's arrival as the bridge takes it and writes them when it exits, and nothing else
   subscribes to the commands or the targets during the window: the layout measured is the
   robot's own. ``--observer session``: this script's session subscribes to
   ``quadarm/leg/*/servo`` and takes the arrivals in the thread zenoh delivers them in, a second
   subscriber of each leg's servo topic in a process more than the robot's (each leg node sends
   each command twice, and the session wakes five times a tick on the same cores); it also takes the
   targets, so its result says how long the first hop (the planner's put to another process)
   took. Either way each bridge's own latency (per command, its whole run: what ``quadarm node
   bridge`` says when it ends) is printed beside it, and when each of a tick's four commands
   came. The planner process reports nothing, so its missed ticks are inferred from the targets
   stamps the servo commands carry: an interval of more than 1.5 periods between consecutive
   targets seqs counts round(interval / period) - 1 missed ticks (at least 1).

   The layout of a robot's own small computer (docs/small-computer.md) is ``--hub router --legs
   one``: ``quadarm router``, the planner, ``quadarm node legs`` and four bridges, 7 processes;
   ``--node-mode client`` makes every node (and the measuring session) a client of the router,
   so every message goes through it (the locked bus's layout); ``--realtime`` runs the nodes and
   the router with ``--realtime`` (the real-time scheduler) and this script with them.
   ``--baseline-tree DIR`` runs each configuration with the node processes of another checkout
   too (``git worktree add DIR main``; its processes under ``chrt --fifo`` for ``--realtime``),
   interleaved with this tree's ``--repeat`` times, for a before/after under the same load;
   ``--zenoh-config FILE`` gives every node process of this tree a zenoh config to try.

For every configuration: p50, p99 and max of the "all four arrived" latency, the ticks in the
window, missed ticks (and, for comparison, the stamp-interval inference in every
configuration), incomplete ticks (a targets seq in the window for which fewer than four
servo commands arrived: a leg that held, or a lost message), and CPU use over the window as %
of one core (utime + stime from /proc/PID/stat; per process across processes, per thread in
one process, where the nodes cannot be told apart by process).

The measuring window is by targets stamp: [warm-up end, warm-up end + duration). After it the
planner stops and the script waits until no servo command has arrived for 0.5 s, so a command
still queued is measured rather than counted as lost.

It ends with a table of the figures next to the goals: in one process p99 <= 1 ms (at each
rate); across processes p99 <= 2 ms at 100 Hz; 0 missed ticks at 100 Hz. It is a benchmark,
not a test: nothing is asserted. The default run takes about 80 s on a quiet machine. The
machine may be shared: before each configuration the script waits (``--wait-idle``, up to 60 s)
until the rest of the machine uses less than 20% of a core, and every result says how much the
rest of the machine used during its window ("others %core"). ``--long`` runs only the
across-processes configuration at 100 Hz for 600 s (the "0 missed ticks in 10 minutes" goal).

Run it from the repository root:

    .venv/bin/python benchmarks/latency.py            # 100 and 400 Hz, 10 s each
    .venv/bin/python benchmarks/latency.py --long                      # 600 s across processes, 100 Hz
    .venv/bin/python benchmarks/latency.py --only procs --rates 100 --hub router --duration 30
    .venv/bin/python benchmarks/latency.py --only procs --rates 100 --hub router --legs one --realtime \
        --baseline-tree /tmp/main --repeat 3    # the small computer's layout, against main
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import msgspec  # noqa: E402
import numpy as np  # noqa: E402
import zenoh  # noqa: E402

from bridge.node import BridgeNode  # noqa: E402
from bridge.virtual import VirtualServos  # noqa: E402
from gait.node import GaitNode  # noqa: E402
from gait.node import targets_message as gait_targets_message  # noqa: E402
from gait.planner import Command, Planner  # noqa: E402
from leg.node import LegDecider, LegNodes  # noqa: E402
from core import messages as m  # noqa: E402
from core.bus import REALTIME_PRIORITY, BusOptions, Node, Repeater, open_session, set_realtime, set_switch_interval  # noqa: E402
from quadarm.launch import Monitor  # noqa: E402
from gait.robot import Robot  # noqa: E402

GOAL_ONE_P99_MS = 1.0  # in one process, at each rate
GOAL_PROCS_P99_MS = 2.0  # across processes, at 100 Hz
GOAL_MISSED_RATE = 100.0  # 0 missed ticks at this rate
LATE_FACTOR = 1.5  # a targets interval above this many periods means missed ticks
QUIET_S = 0.5  # drain: stop waiting once no servo command has arrived for this long
DRAIN_CAP_S = 60.0
START_TIMEOUT_S = 90.0  # nine Python processes starting on a small machine
CLK_TCK = os.sysconf("SC_CLK_TCK")
IDLE_PCT = 20.0  # --wait-idle: the rest of the machine counts as quiet below this % of one core


# --- helpers ----------------------------------------------------------------------------------


def cpu_seconds(pid: int | str = "self", tid: int | None = None) -> float | None:
    """utime + stime of a process (or one of its threads) in seconds; None when it is gone."""
    path = f"/proc/{pid}/stat" if tid is None else f"/proc/{pid}/task/{tid}/stat"
    try:
        data = Path(path).read_text()
    except OSError:
        return None
    rest = data[data.rindex(")") + 2:].split()  # rest[0] is field 3 (state); utime is field 14
    return (int(rest[11]) + int(rest[12])) / CLK_TCK


def _cpu_jiffies() -> list[int]:
    """The machine's line of /proc/stat: user nice system idle iowait irq softirq steal ..."""
    return [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]


def machine_busy_s() -> float:
    """CPU seconds the whole machine has spent busy (all cores; /proc/stat, idle and iowait excluded)."""
    f = _cpu_jiffies()
    return (sum(f[:8]) - f[3] - f[4]) / CLK_TCK


def machine_steal_s() -> float:
    """CPU seconds the hypervisor has taken from this machine's cores (/proc/stat ``steal``):
    time a virtual machine's process was ready to run and was not, which no code of ours can
    win back; a benchmark says it beside missed deadlines."""
    f = _cpu_jiffies()
    return f[7] / CLK_TCK if len(f) > 7 else 0.0


def thread_cpu() -> dict[int, tuple[str, float]]:
    """Every thread of this process: tid -> (name, cpu seconds)."""
    out = {}
    for d in Path("/proc/self/task").iterdir():
        tid = int(d.name)
        c = cpu_seconds("self", tid)
        try:
            name = (d / "comm").read_text().strip()
        except OSError:
            continue
        if c is not None:
            out[tid] = (name, c)
    return out


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ms(ns) -> float:
    return float(ns) / 1e6


def pct(values_ns, q) -> float:
    return float(np.percentile(np.asarray(values_ns, dtype=float), q)) / 1e6 if len(values_ns) else float("nan")


def infer_missed(stamps: dict[int, int], period_ns: float) -> tuple[int, int]:
    """(missed ticks, late intervals) from consecutive targets seqs' stamps: an interval of more
    than LATE_FACTOR periods counts round(interval / period) - 1 missed ticks, at least 1.
    Intervals across a seq that never arrived are skipped (that tick was published)."""
    seqs = sorted(stamps)
    missed = late = 0
    for a, b in zip(seqs, seqs[1:]):
        if b != a + 1:
            continue
        dt = stamps[b] - stamps[a]
        if dt > LATE_FACTOR * period_ns:
            late += 1
            missed += max(1, round(dt / period_ns) - 1)
    return missed, late


@dataclass
class Result:
    config: str  # floor | one process | across processes
    rate_hz: float
    duration_s: float
    ticks: int = 0  # targets seqs in the window
    complete: list[int] = field(default_factory=list)  # "all four arrived" latency per complete tick, ns
    per_command: list[int] = field(default_factory=list)  # every single command's latency, ns
    missed: int | None = None  # by the planner (floor, one process) or inferred (across processes)
    missed_source: str = ""
    missed_inferred: int = 0
    late_intervals: int = 0
    incomplete: int = 0
    cpu: list[tuple[str, float]] = field(default_factory=list)  # (what, % of one core)
    other_load: float = float("nan")  # % of one core used by the rest of the machine in the window
    notes: list[str] = field(default_factory=list)

    @property
    def p50(self):
        return pct(self.complete, 50)

    @property
    def p99(self):
        return pct(self.complete, 99)

    @property
    def max(self):
        return ms(max(self.complete)) if self.complete else float("nan")


def summarize_ticks(res: Result, samples, t0: int, t1: int, period_ns: float) -> None:
    """samples: (leg, targets_seq, targets_stamp_ns, latency_ns). Fills res from the ticks
    whose targets stamp lies in [t0, t1)."""
    by_seq: dict[int, dict[str, int]] = defaultdict(dict)
    stamps: dict[int, int] = {}
    for leg, seq, stamp, lat in samples:
        if t0 <= stamp < t1:
            by_seq[seq][leg] = lat
            stamps[seq] = stamp
            res.per_command.append(lat)
    if not by_seq:
        res.notes.append("no servo command arrived in the window")
        return
    lo, hi = min(by_seq), max(by_seq)
    res.ticks = hi - lo + 1
    res.complete = [max(v.values()) for s, v in sorted(by_seq.items()) if len(v) == 4]
    res.incomplete = res.ticks - len(res.complete)
    res.missed_inferred, res.late_intervals = infer_missed(stamps, period_ns)


class CpuWindow:
    """CPU seconds of some processes between start() and stop(), as % of one core."""

    def __init__(self, pids: dict[str, int]):
        self.pids = pids
        self.a: dict[str, float | None] = {}
        self.b: dict[str, float | None] = {}

    def start(self):
        self.t0 = time.monotonic()
        self.a = {k: cpu_seconds(p) for k, p in self.pids.items()}
        self.m0, self.s0 = machine_busy_s(), machine_steal_s()

    def stop(self):
        self.t1 = time.monotonic()
        self.b = {k: cpu_seconds(p) for k, p in self.pids.items()}
        self.m1, self.s1 = machine_busy_s(), machine_steal_s()

    def steal(self) -> float:
        """% of one core the hypervisor took from the machine over the window."""
        return 100.0 * (self.s1 - self.s0) / (self.t1 - self.t0)

    def others(self) -> float:
        """% of one core the rest of the machine used over the window (other users' load)."""
        mine = sum(self.b[k] - self.a[k] for k in self.pids if self.a.get(k) is not None and self.b.get(k) is not None)
        return 100.0 * max(0.0, (self.m1 - self.m0) - mine) / (self.t1 - self.t0)

    def percent(self) -> list[tuple[str, float]]:
        wall = self.t1 - self.t0
        out = []
        for k in self.pids:
            a, b = self.a.get(k), self.b.get(k)
            out.append((k, float("nan") if a is None or b is None else 100.0 * (b - a) / wall))
        return out


def velocity_message(cmd: Command) -> m.VelocityCommand:
    return m.VelocityCommand(vx=cmd.vx, vy=cmd.vy, yaw_rate=cmd.yaw_rate, body_height=cmd.height, gait=cmd.gait)


# --- 1. the floor: plain function calls ----------------------------------------------------------


def targets_message(tk, seq: int) -> m.FootTargets:
    """A planner Tick as GaitNode.tick turns it into a FootTargets message, stamped."""
    msg = gait_targets_message(tk)
    msg.seq = seq
    msg.stamp_ns = m.now_ns()  # where Node.publish stamps it
    return msg


def run_floor(robot: Robot, rate: float, duration: float, warmup: float, cmd: Command) -> Result:
    res = Result("floor (no bus)", rate, duration)
    planner = Planner(robot)
    state = planner.initial_state(cmd.gait if cmd.gait != "stand" else "trot")
    deciders = [LegDecider(robot, n) for n in m.LEGS]
    kins = [robot.legs[n] for n in m.LEGS]
    servos = [VirtualServos.for_leg(k) for k in kins]
    period = 1.0 / rate
    period_ns = 1e9 * period
    samples = []  # (leg "all", seq, stamp, latency)
    tick_ns: list[int] = []
    step_ns: list[int] = []
    first_ns: list[int] = []  # the first leg's decide
    rest_ns: list[int] = []  # the other three legs' decide
    map_ns: list[int] = []  # servo mapping and command, four legs
    held = 0
    seq = 0
    missed = 0
    measuring = False
    start = time.monotonic()
    t_window0 = start + warmup
    nxt = start
    cpu = CpuWindow({"floor (this process)": os.getpid()})
    t0_ns = t1_ns = 0
    while True:  # GaitNode.run's schedule
        now = time.monotonic()
        if not measuring and now >= t_window0:
            measuring, missed, t0_ns = True, 0, m.now_ns()
            cpu.start()
        if now - start >= warmup + duration:
            t1_ns = m.now_ns()
            cpu.stop()
            break
        if now - nxt > period:
            missed += int((now - nxt) / period)
            nxt = now
        a = m.now_ns()
        state, tk = planner.step(state, cmd, period)
        msg = targets_message(tk, seq)
        t_map = 0
        t_dec = [0, 0, 0, 0]
        for i, (d, k, sv) in enumerate(zip(deciders, kins, servos)):
            c0 = m.now_ns()
            st, q = d.decide(msg)
            c1 = m.now_ns()
            t_dec[i] = c1 - c0
            if q is None:
                held += 1
                continue
            servo = k.servo_deg(q)
            sv.command(k.servos.pulse_us(servo), seq)
            t_map += m.now_ns() - c1
        b = m.now_ns()
        samples.append(("all", seq, msg.stamp_ns, b - msg.stamp_ns))
        if measuring:
            tick_ns.append(b - a)
            step_ns.append(msg.stamp_ns - a)
            first_ns.append(t_dec[0])
            rest_ns.append(sum(t_dec[1:]))
            map_ns.append(t_map)
        seq += 1
        nxt += period
        delay = nxt - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    summarize_ticks(res, samples, t0_ns, t1_ns, period_ns)
    res.complete = list(res.per_command)  # one sample per tick: all four legs in sequence
    res.incomplete = 0
    res.missed, res.missed_source = missed, "schedule (as GaitNode.run)"
    res.cpu = cpu.percent()
    res.other_load = cpu.others()
    res.notes.append(f"of the latency, p50: LegDecider.decide of the first leg (computes the verdicts of all four) "
                     f"{pct(first_ns, 50):.3f} ms, of the other three (reuse them) {pct(rest_ns, 50):.3f} ms, "
                     f"servo mapping + VirtualServos.command, four legs, {pct(map_ns, 50):.3f} ms")
    res.notes.append(f"whole tick with the planner step: p50 {pct(tick_ns, 50):.3f} ms, p99 {pct(tick_ns, 99):.3f} ms, "
                     f"max {ms(max(tick_ns)):.3f} ms; planner step + message alone p50 {pct(step_ns, 50):.3f} ms")
    res.notes.append(f"mode {tk.mode}, velocity {tuple(round(float(v), 1) for v in tk.velocity)}; leg decisions that held: {held}")
    return res


# --- 2. one process, one session ----------------------------------------------------------------


class TapBackend:
    """A pass-through servo backend that pairs each of its bridge's latency samples with the
    targets seq of the command (BridgeNode sets last_targets_seq and adds to its latency just
    before it hands the command to its backend)."""

    def __init__(self, inner, leg: str, sink: list):
        self.inner = inner
        self.leg = leg
        self.sink = sink
        self.bridge: BridgeNode | None = None
        self._n = 0

    def command(self, pulse_us, seq):
        b = self.bridge
        if b is not None and b.latency.n > self._n:
            self._n = b.latency.n
            # the bridge keeps no stamp: now - latency is the targets stamp plus the few us from
            # the bridge's arrival time to this call (used only to select the window)
            self.sink.append((self.leg, b.last_targets_seq, m.now_ns() - b.latency.last_ns, b.latency.last_ns))
        return self.inner.command(pulse_us, seq)

    def __getattr__(self, name):  # name, acked_seq, driven(), ...
        return getattr(self.inner, name)


def run_one_process(robot: Robot, rate: float, duration: float, warmup: float, cmd: Command) -> Result:
    res = Result("one process", rate, duration)
    period_ns = 1e9 / rate
    port = free_port()
    session = open_session(BusOptions("peer", [f"tcp/127.0.0.1:{port}"], []))
    samples: list = []  # (leg, targets_seq, arrival - latency (~stamp), latency)
    nodes = []
    planner = None
    try:
        monitor = Monitor(session, "bench")
        nodes.append(monitor)
        legs = list(LegNodes(session, robot, m.LEGS).values())  # as quadarm walk: one decision per tick
        taps = [TapBackend(VirtualServos.for_leg(robot.legs[n]), n, samples) for n in m.LEGS]
        bridges = [BridgeNode(session, robot, n, backend=t) for n, t in zip(m.LEGS, taps)]
        for t, b in zip(taps, bridges):
            t.bridge = b
        nodes += legs + bridges
        planner = GaitNode(session, robot, rate, command=cmd)  # local, as quadarm walk's own command
        nodes.append(planner)
        planner.start(None)
        walking = _wait_for(lambda: planner.last is not None and planner.last.mode == "walk", 10.0)
        if not walking:
            res.notes.append(f"the planner did not walk within 10 s (mode {planner.last.mode if planner.last else None})")
        time.sleep(warmup)
        me = os.getpid()
        th0 = thread_cpu()
        cpu = CpuWindow({"one process (all nodes)": me})
        cpu.start()
        missed0, t0 = planner.missed, m.now_ns()
        time.sleep(duration)
        missed1, t1 = planner.missed, m.now_ns()
        cpu.stop()
        th1 = thread_cpu()
        last = planner.last
        planner.stop()
        _drain(lambda: len(samples))
        summarize_ticks(res, [(leg, seq, stamp, lat) for leg, seq, stamp, lat in samples], t0, t1, period_ns)
        res.missed, res.missed_source = missed1 - missed0, "GaitNode.missed"
        res.cpu = cpu.percent() + _thread_breakdown(th0, th1, cpu.t1 - cpu.t0, planner._thread.native_id)
        res.other_load = cpu.others()
        n_bridge = sum(b.latency.n for b in bridges)
        res.notes.append(f"mode {last.mode}, velocity {tuple(round(v, 1) for v in last.velocity)}; "
                         f"leg states {dict(sum((Counter(leg.counts) for leg in legs), Counter()))}; events {dict(monitor.events) or 'none'}")
        res.notes.append(f"bridge latency samples {n_bridge}, paired with a targets seq by the tap {len(samples)}"
                         + ("" if n_bridge == len(samples) else "  (MISMATCH)"))
        errs = sum(n.handler_errors for n in nodes)
        if errs:
            res.notes.append(f"handler errors in the nodes: {errs}")
    finally:
        if planner is not None:
            planner.stop()
        time.sleep(0.05)
        for n in reversed(nodes):
            n.close()
        session.close()
    return res


def _thread_breakdown(th0, th1, wall, planner_tid) -> list[tuple[str, float]]:
    groups: dict[str, float] = defaultdict(float)
    for tid, (name, c1) in th1.items():
        c0 = th0.get(tid, (name, 0.0))[1]
        key = "  planner thread" if tid == planner_tid else ("  main thread (this script)" if tid == os.getpid()
                                                            else "  other threads (zenoh runtime: callbacks)")
        groups[key] += c1 - c0
    return [(k, 100.0 * v / wall) for k, v in sorted(groups.items())]


def _wait_for(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def _drain(count) -> float:
    """Wait until count() has not changed for QUIET_S (at most DRAIN_CAP_S); seconds waited."""
    t0 = time.monotonic()
    last, since = count(), time.monotonic()
    while time.monotonic() - t0 < DRAIN_CAP_S:
        time.sleep(0.05)
        n = count()
        if n != last:
            last, since = n, time.monotonic()
        elif time.monotonic() - since >= QUIET_S:
            break
    return time.monotonic() - t0


# --- 3. across processes ----------------------------------------------------------------------------


class ServoStamp(msgspec.Struct):
    """The three fields of a ServoCommand this script needs (the others are skipped)."""

    targets_seq: int
    targets_stamp_ns: int = 0


_servo_decoder = msgspec.json.Decoder(ServoStamp)


class TargetsStamp(msgspec.Struct):
    """The two fields of a FootTargets this script needs."""

    seq: int
    stamp_ns: int


_targets_decoder = msgspec.json.Decoder(TargetsStamp)


def quadarm_command() -> list[str]:
    exe = Path(sys.executable).with_name("quadarm")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("quadarm")
    return [found] if found else [sys.executable, "-m", "quadarm.cli"]


def spawner(logdir: Path, procs: dict, logs: list, env: dict | None = None, cwd: Path = ROOT, prefix: list[str] = (),
            command: list[str] | None = None):
    """spawn(name, args): ``quadarm ARGS`` (or ``command ARGS``) in a process of its own (run by
    ``prefix``, e.g. chrt, when given), kept in procs[name], its output in logdir/NAME.log (a / or
    a space in the name made -), the open log appended to logs (the caller closes them)."""
    base = [*prefix, *(command or quadarm_command())]

    def spawn(name: str, args: list[str]) -> None:
        f = open(logdir / (name.replace("/", "-").replace(" ", "-") + ".log"), "w")
        logs.append(f)
        procs[name] = subprocess.Popen(base + list(args), cwd=cwd, stdout=f, stderr=subprocess.STDOUT,
                                       stdin=subprocess.DEVNULL, env=env)

    return spawn


def run_processes(robot_path: str | None, rate: float, duration: float, warmup: float, cmd: Command,
                  hub: str = "peer", legs_one: bool = False, tree: Path | None = None,
                  zenoh_config: str | None = None, realtime: bool = False, mode: str = "peer",
                  observer: str = "bridges") -> Result:
    """``legs_one``: the four leg nodes in one process (``quadarm node legs``) instead of four.
    ``tree``: the node processes run that checkout's code (PYTHONPATH), for a baseline in the
    same run. ``zenoh_config``: a zenoh config file every node process (and the router) is given
    (``--zenoh-config``), to try a transport setting. ``realtime``: the node processes and the
    router on the real-time scheduler (``--realtime``; a baseline tree's, which may not have the
    option, under ``chrt --fifo``, the same scheduling). ``mode``: the node processes' and the
    measuring session's zenoh mode (client: every message through the router). ``observer``:
    where a command's arrival is taken: at its bridge (``bridges``: each bridge process keeps
    its commands' arrivals, `bridge_probe.py`, and nothing else subscribes to the commands or
    the targets in the window) or by this script's session, subscribed to every command and to
    the targets (``session``: a process more on the tick's path; it also times the first hop)."""
    what = ", ".join(x for x in (("router" if hub == "router" else ""), ("clients" if mode == "client" else ""),
                                 ("legs in one" if legs_one else ""), ("realtime" if realtime else "")) if x)
    res = Result("across processes" + (f" ({what})" if what else "") + (f" [{tree}]" if tree else ""), rate, duration)
    period_ns = 1e9 / rate
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    logdir = Path(tempfile.mkdtemp(prefix="quadarm-latency-"))
    robot_args = ["--robot", robot_path] if robot_path else []
    procs: dict[str, subprocess.Popen] = {}
    logs: list = []
    session = None
    subs = []
    repeat = commander = None
    samples: list = []  # (leg, targets_seq, targets_stamp_ns, latency_ns)
    order: dict[int, list[int]] = defaultdict(list)  # targets seq -> its commands' latencies in arrival order
    targets_lat: dict[int, int] = {}  # targets seq -> its arrival here - its stamp
    alive: set[str] = set()
    bad_payloads = [0]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    chrt = ["chrt", "--fifo", str(REALTIME_PRIORITY)] if realtime and tree is not None else []
    spawn_in = spawner(logdir, procs, logs, env=env, cwd=tree or ROOT, prefix=chrt)
    # the bridges run by bridge_probe.py, which imports the node code from PYTHONPATH
    probe_env = dict(env, PYTHONPATH=str(tree or ROOT))
    arrivals = {n: logdir / f"arrivals-{n}.npy" for n in m.LEGS}
    extra = (["--zenoh-config", str(Path(zenoh_config).resolve())] if zenoh_config else []) + \
        (["--realtime"] if realtime and tree is None else [])

    def spawn(name, args):
        spawn_in(name, [*args, *extra])

    def spawn_bridge(leg, args):
        if observer == "session":
            return spawn(f"bridge/{leg}", args)
        spawner(logdir, procs, logs, env=dict(probe_env, QUADARM_BENCH_ARRIVALS=str(arrivals[leg])), cwd=tree or ROOT,
                prefix=chrt, command=[sys.executable, str(ROOT / "benchmarks" / "bridge_probe.py")])(f"bridge/{leg}", [*args, *extra])

    try:
        if hub == "router":
            spawn("router", ["router", "--listen", ep])
            _wait_port(port, 30.0, procs["router"])
            session = open_session(BusOptions(mode, [], [ep], zenoh_config))
        else:
            session = open_session(BusOptions("peer", [ep], [], zenoh_config))

        def on_servo(sample):
            now = m.now_ns()
            try:
                s = _servo_decoder.decode(sample.payload.to_bytes())
            except msgspec.DecodeError:
                bad_payloads[0] += 1
                return
            leg = str(sample.key_expr).split("/")[2]
            samples.append((leg, s.targets_seq, s.targets_stamp_ns, now - s.targets_stamp_ns))
            if s.targets_stamp_ns:  # (a leg on its own answers targets of its own, stamped 0)
                order[s.targets_seq].append(now - s.targets_stamp_ns)

        def on_targets(sample):  # the first hop: the planner's put -> here (as it reaches the leg nodes)
            now = m.now_ns()
            try:
                t = _targets_decoder.decode(sample.payload.to_bytes())
            except msgspec.DecodeError:
                return
            targets_lat[t.seq] = now - t.stamp_ns

        def on_alive(sample):
            k = str(sample.key_expr)[len("quadarm/alive/"):]
            (alive.add if sample.kind == zenoh.SampleKind.PUT else alive.discard)(k)

        subs.append(session.liveliness().declare_subscriber("quadarm/alive/**", on_alive, history=True))
        if observer == "session":
            # taken where zenoh delivers them, as a bridge takes its commands (Node.subscribe direct), not
            # after the hand-off to a Python thread of its own that a plain callback gets
            subs.append(session.declare_subscriber(m.LEG_SERVO.wildcard, zenoh.handlers.Callback(on_servo, indirect=False)))
            subs.append(session.declare_subscriber(m.GAIT_TARGETS.key, zenoh.handlers.Callback(on_targets, indirect=False)))
        conn = ["--connect", ep] + (["--mode", mode] if mode != "peer" else [])
        for n in m.LEGS:
            spawn_bridge(n, ["node", "bridge", n, *conn, *robot_args])
        if legs_one:
            spawn("legs", ["node", "legs", *conn, *robot_args])
        else:
            for n in m.LEGS:
                spawn(f"leg/{n}", ["node", "leg", n, *conn, *robot_args])
        spawn("planner", ["node", "gait", "--rate", f"{rate:g}", *conn, *robot_args])
        want = {"planner", *(f"leg/{n}" for n in m.LEGS), *(f"bridge/{n}" for n in m.LEGS)}
        t_start = time.monotonic()
        while not want <= alive:
            dead = [k for k, p in procs.items() if p.poll() is not None]
            if dead or time.monotonic() - t_start > START_TIMEOUT_S:
                raise RuntimeError(f"nodes not up after {time.monotonic() - t_start:.0f} s (alive: {sorted(alive)}; "
                                   f"exited: {dead}); logs in {logdir}:\n" + _tails(logdir))
            time.sleep(0.05)
        startup = time.monotonic() - t_start
        # tell the planner to walk, and watch its targets until it does (then stop watching)
        seen: list = []
        watch = session.declare_subscriber(m.GAIT_TARGETS.key, lambda s: seen.append(m.decode(s.payload.to_bytes(), m.FootTargets)))
        commander = Node(session, "bench")
        repeat = Repeater(commander)  # repeated all along, as a commander does (a bus command lapses)
        repeat.set(m.CMD_VELOCITY.key, velocity_message(cmd))
        walking = False
        t_cmd = time.monotonic()
        while time.monotonic() - t_cmd < 10.0:
            time.sleep(0.2)
            if seen and seen[-1].mode == "walk":
                walking = True
                break
        last = seen[-1] if seen else None
        watch.undeclare()
        if not walking:
            res.notes.append(f"the planner did not walk within 10 s (mode {last.mode if last else None})")
        time.sleep(warmup)
        cpu = CpuWindow({**{k: p.pid for k, p in procs.items()}, "measuring session (this script)": os.getpid()})
        cpu.start()
        t0 = m.now_ns()
        _sleep_watching(duration, procs, samples if observer == "session" else None)
        t1 = m.now_ns()
        cpu.stop()
        info = session.info
        peers = len(list(info.peers_zid()))
        routers = len(list(info.routers_zid()))
        sockets = [_sockets(p.pid) for k, p in procs.items() if k != "router"]
        _stop(procs, ["planner"])
        if observer == "session":
            drained = _drain(lambda: len(samples))
        else:  # each bridge writes what it was given as it exits
            time.sleep(QUIET_S)
            drained = QUIET_S
            _stop(procs, [f"bridge/{n}" for n in m.LEGS])
            for n in m.LEGS:
                if not arrivals[n].exists():
                    raise RuntimeError(f"bridge/{n} wrote no arrivals (killed before it exited?); logs in {logdir}:\n" + _tails(logdir))
                for seq, stamp, arrived in np.load(arrivals[n]).tolist():
                    samples.append((n, seq, stamp, arrived - stamp))
                    if stamp:
                        order[seq].append(arrived - stamp)
            for seq in order:
                order[seq].sort()
        summarize_ticks(res, samples, t0, t1, period_ns)
        res.missed, res.missed_source = res.missed_inferred, "targets stamps"
        res.cpu = cpu.percent()
        res.other_load = cpu.others()
        res.notes.append(f"the hypervisor took {cpu.steal():.1f} % of a core from the machine over the window (steal: "
                         "time a ready thread did not run)")
        res.notes.append(f"{len(procs) - (hub == 'router')} node processes up in {startup:.1f} s; hub: {'quadarm router' if hub == 'router' else 'this script, a listening peer'} "
                         f"on {ep}; the measuring session's direct links: {peers} peers, {routers} routers; "
                         f"open sockets per node process {min(sockets)}..{max(sockets)} (a full mesh: {len(procs)} links each); "
                         f"drained {drained:.1f} s after the planner stopped")
        if last is not None:
            res.notes.append(f"mode {last.mode}, velocity {tuple(round(v, 1) for v in last.velocity)} when first seen walking "
                             f"(ramping up; the window starts {warmup:g} s later)")
        window = {seq for _, seq, stamp, _ in samples if t0 <= stamp < t1}
        hop = [targets_lat[q] for q in window if q in targets_lat]
        res.notes.append("measured at the bridges (each keeps its commands' arrivals; nothing else subscribes to the tick's "
                         "messages)" if observer == "bridges" else
                         "measured by this script's session (a process more, subscribed to every command and the targets)")
        res.notes.append((f"of it: the targets reach this process (the planner's put, one hop) p50 {pct(hop, 50):.3f} ms, "
                          f"p99 {pct(hop, 99):.3f} ms; " if hop else "of it: ") + ", ".join(
                             f"command {i + 1} of a tick p50 {pct(v, 50):.3f} ms" for i, v in enumerate(
                                 [[order[q][i] for q in window if len(order[q]) > i] for i in range(4)])))
        slow = sorted((max(order[q]), q) for q in window if len(order[q]) >= 4 and (q in targets_lat or not hop))
        slow = [q for _, q in slow[-max(1, len(slow) // 100):]]  # the slowest 1 % of the ticks
        if slow:
            first = (f"the first hop {np.mean([targets_lat[q] for q in slow]) / 1e6:.3f} ms, then to their first command "
                     f"{np.mean([min(order[q]) - targets_lat[q] for q in slow]) / 1e6:.3f} ms" if hop else
                     f"to their first command {np.mean([min(order[q]) for q in slow]) / 1e6:.3f} ms")
            res.notes.append(f"the slowest 1 % of the ticks ({len(slow)}): {first}, first to fourth command "
                             f"{np.mean([max(order[q]) - min(order[q]) for q in slow]) / 1e6:.3f} ms (means)")
        if bad_payloads[0]:
            res.notes.append(f"undecodable servo payloads: {bad_payloads[0]}")
    finally:
        if repeat is not None:
            repeat.close()
            commander.close()
        for s in subs:
            try:
                s.undeclare()
            except Exception:
                pass
        _stop(procs, list(procs))
        if session is not None:
            session.close()
        for f in logs:
            f.close()
    bridges = [_bridge_line(logdir, n) for n in m.LEGS]
    if all(bridges):
        res.notes.append("each bridge's own latency (its whole run, warm-up included; per command): "
                         + "; ".join(f"{n} {b}" for n, b in zip(m.LEGS, bridges)))
    shutil.rmtree(logdir, ignore_errors=True)
    return res


def _bridge_line(logdir: Path, leg: str) -> str | None:
    """What a bridge process said of its latency when it ended (quadarm node bridge's last line)."""
    try:
        text = (logdir / f"bridge-{leg}.log").read_text(errors="replace")
    except OSError:
        return None
    found = re.search(r"latency from the planner's tick (p50 [\d.]+ ms, p99 [\d.]+ ms, max [\d.]+ ms)", text)
    return found.group(1) if found else None


def _sockets(pid: int) -> int:
    """Open sockets of a process (its zenoh links and listeners)."""
    n = 0
    try:
        for fd in Path(f"/proc/{pid}/fd").iterdir():
            try:
                n += os.readlink(fd).startswith("socket:")
            except OSError:
                pass
    except OSError:
        return -1
    return n


def _wait_port(port: int, timeout: float, proc: subprocess.Popen) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise RuntimeError(f"the router exited with {proc.returncode}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise RuntimeError(f"nothing listens on port {port} after {timeout:g} s")


def _sleep_watching(duration: float, procs: dict[str, subprocess.Popen], samples: list | None) -> None:
    """Sleep for the window, failing if a node process dies; a progress line every minute (with
    the servo commands taken so far, unless they are taken at the bridges: ``samples`` None)."""
    start = time.monotonic()
    end, tell = start + duration, start + 60.0
    while time.monotonic() < end:
        dead = [k for k, p in procs.items() if p.poll() is not None]
        if dead:
            raise RuntimeError(f"node process(es) exited during the run: {dead}")
        if time.monotonic() >= tell:
            tell += 60.0
            taken = "" if samples is None else f", {len(samples)} servo commands"
            print(f"  ... {time.monotonic() - start:.0f} of {duration:g} s{taken}", file=sys.stderr, flush=True)
        time.sleep(min(0.5, max(0.0, end - time.monotonic())))


def _stop(procs: dict[str, subprocess.Popen], names: list[str], timeout: float = 5.0) -> None:
    """SIGTERM (the nodes close their sessions on it), then SIGKILL what is still there."""
    for k in names:
        p = procs.get(k)
        if p is not None and p.poll() is None:
            p.send_signal(signal.SIGTERM)
    end = time.monotonic() + timeout
    for k in names:
        p = procs.get(k)
        if p is None:
            continue
        try:
            p.wait(timeout=max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            print(f"  {k} (pid {p.pid}) did not exit on SIGTERM within {timeout:g} s: killed", file=sys.stderr)
            p.kill()
            p.wait()


def _tails(logdir: Path, n: int = 8) -> str:
    out = []
    for f in sorted(logdir.glob("*.log")):
        lines = f.read_text(errors="replace").splitlines()[-n:]
        out.append(f"--- {f.name}\n" + "\n".join(lines))
    return "\n".join(out)


# --- report ----------------------------------------------------------------------------------------


def goals(r: Result) -> tuple[str, bool | None, str, bool | None]:
    """(p99 goal, met, missed goal, met) of a result; None: no goal."""
    p99_goal, p99_met = "-", None
    if r.config == "one process":
        p99_goal, p99_met = f"<= {GOAL_ONE_P99_MS:g} ms", r.p99 <= GOAL_ONE_P99_MS
    elif r.config.startswith("across processes") and r.rate_hz == GOAL_MISSED_RATE:
        p99_goal, p99_met = f"<= {GOAL_PROCS_P99_MS:g} ms", r.p99 <= GOAL_PROCS_P99_MS
    miss_goal, miss_met = "-", None
    if r.rate_hz == GOAL_MISSED_RATE and not r.config.startswith("floor"):
        miss_goal = "0 in 10 min" if r.duration_s >= 600 else "0"
        miss_met = r.missed == 0
    return p99_goal, p99_met, miss_goal, miss_met


def print_result(r: Result) -> None:
    print(f"{r.config}, {r.rate_hz:g} Hz, {r.duration_s:g} s: {r.ticks} ticks, {len(r.complete)} with all four commands")
    print(f"    all four arrived: p50 {r.p50:.3f} ms, p99 {r.p99:.3f} ms, max {r.max:.3f} ms")
    if r.per_command and not r.config.startswith("floor"):
        print(f"    single commands ({len(r.per_command)}): p50 {pct(r.per_command, 50):.3f} ms, "
              f"p99 {pct(r.per_command, 99):.3f} ms, max {ms(max(r.per_command)):.3f} ms")
    print(f"    missed ticks {r.missed} ({r.missed_source}); from the targets stamps: {r.missed_inferred} in "
          f"{r.late_intervals} intervals > {LATE_FACTOR:g} periods; incomplete ticks {r.incomplete}")
    print("    CPU over the window, % of one core: " + ", ".join(f"{k.strip()} {v:.1f}" for k, v in r.cpu)
          + f"; the rest of the machine {r.other_load:.1f}")
    for n in r.notes:
        print(f"    {n}")
    sys.stdout.flush()


def yes(v: bool | None) -> str:
    return "" if v is None else ("met" if v else "NOT met")


def print_table(results: list[Result]) -> None:
    print()
    title = "Summary: planner tick (targets stamp) -> all four servo commands at the bridges"
    print(title)
    print("-" * len(title))
    head = ["configuration", "rate", "ticks", "p50 ms", "p99 ms", "max ms", "missed", "incompl.", "CPU %core",
            "others %core", "goal p99", "", "goal missed", ""]
    rows = []
    for r in results:
        g = goals(r)
        cpu_total = sum(v for k, v in r.cpu if not k.startswith(" ") and "this script" not in k and math.isfinite(v))
        rows.append([r.config, f"{r.rate_hz:g} Hz", str(r.ticks), f"{r.p50:.3f}", f"{r.p99:.3f}", f"{r.max:.3f}",
                     str(r.missed), str(r.incomplete), f"{cpu_total:.0f}", f"{r.other_load:.0f}",
                     g[0], yes(g[1]), g[2], yes(g[3])])
    w = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(head)]
    print("  ".join(h.ljust(w[i]) for i, h in enumerate(head)).rstrip())
    for row in rows:
        print("  ".join(c.ljust(w[i]) if i == 0 or i >= 10 else c.rjust(w[i]) for i, c in enumerate(row)).rstrip())
    print()
    print("CPU %core: the nodes' CPU time over the window, % of one core (the measuring session not counted);")
    print("others %core: what the rest of the machine used meanwhile (other users' load: a figure taken beside a large one is suspect).")
    print("Per node:")
    for r in results:
        print(f"  {r.config}, {r.rate_hz:g} Hz: " + ", ".join(f"{k.strip()} {v:.1f}" for k, v in r.cpu)
              + f"; the rest of the machine {r.other_load:.1f}")


def wait_idle(timeout: float) -> tuple[float, float]:
    """Wait (up to timeout s) until the machine has used < IDLE_PCT% of one core for 2 s in a
    row (this process idle meanwhile). (seconds waited, busy % of the last 2 s)."""
    t0 = time.monotonic()
    if timeout <= 0:
        return 0.0, float("nan")
    while True:
        b0 = machine_busy_s()
        time.sleep(2.0)
        busy = 50.0 * (machine_busy_s() - b0)
        if busy < IDLE_PCT or time.monotonic() - t0 >= timeout:
            return time.monotonic() - t0, busy


def _version(dist: str) -> str:
    try:
        from importlib.metadata import version

        return version(dist)
    except Exception:
        return "?"


def _term_as_interrupt(signum, frame):
    raise KeyboardInterrupt  # so the finally blocks stop the node processes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Latency from a planner tick to all four servo commands (see the module docstring).")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds measured per configuration (default 10)")
    ap.add_argument("--warmup", type=float, default=1.0, help="seconds of walking before the window (default 1)")
    ap.add_argument("--rates", default="100,400", help="planner rates, Hz, comma separated (default 100,400)")
    ap.add_argument("--only", default="floor,one,procs", help="configurations: floor, one, procs (default all)")
    ap.add_argument("--hub", choices=("peer", "router"), default="peer",
                    help="across processes: the nodes connect to this script's listening peer (default) or to a quadarm router")
    ap.add_argument("--node-mode", choices=("peer", "client"), default="peer",
                    help="across processes, with --hub router: the nodes' zenoh mode (default peer: linked directly to each "
                         "other, as the router's gossip tells them; client: every message through the router)")
    ap.add_argument("--legs", choices=("each", "one"), default="each",
                    help="across processes: a process per leg node (default) or the four in one (quadarm node legs)")
    ap.add_argument("--baseline-tree", type=Path, metavar="DIR",
                    help="across processes: also run the node processes with the code of this checkout (e.g. "
                         "`git worktree add DIR main`), interleaved with this tree's, as the same-run baseline")
    ap.add_argument("--repeat", type=int, default=1, metavar="N",
                    help="across processes: run each configuration N times (interleaved with the baseline's; default 1)")
    ap.add_argument("--zenoh-config", metavar="FILE",
                    help="across processes: a zenoh config file given to every node process and the router "
                         "(--zenoh-config; not to the baseline's), to try a transport setting")
    ap.add_argument("--realtime", action="store_true",
                    help="across processes: the node processes and the router on the real-time scheduler (--realtime), "
                         "and this script's measuring session with them")
    ap.add_argument("--observer", choices=("bridges", "session"), default="bridges",
                    help="across processes: take each command's arrival at its bridge (default: the bridge processes keep "
                         "them, nothing else subscribes) or in this script's session (subscribed to every command and "
                         "the targets: a process more on the tick's path, which also times the first hop)")
    ap.add_argument("--long", action="store_true", help="600 s at 100 Hz across processes only (0 missed ticks in 10 minutes)")
    ap.add_argument("--gait", choices=("trot", "crawl"), default="trot")
    ap.add_argument("--vx", type=float, default=60.0, help="forward speed, mm/s (default 60)")
    ap.add_argument("--robot", metavar="FILE", help="robot description (default: the seed)")
    ap.add_argument("--wait-idle", type=float, default=60.0, metavar="S",
                    help=f"before each configuration wait up to S seconds for other load to fall below {IDLE_PCT:g}%% "
                         "of a core (default 60; 0: do not wait)")
    args = ap.parse_args(argv)
    if args.long:
        args.duration, args.rates, args.only = 600.0, "100", "procs"
    rates = [float(x) for x in args.rates.split(",") if x.strip()]
    only = {x.strip() for x in args.only.split(",") if x.strip()}
    if not only <= {"floor", "one", "procs"} or not rates or min(rates) <= 0 or args.duration <= 0:
        ap.error("--only takes floor, one, procs; --rates and --duration must be positive")
    if args.node_mode == "client" and args.hub != "router":
        ap.error("--node-mode client needs --hub router (clients talk through a router)")

    signal.signal(signal.SIGTERM, _term_as_interrupt)
    set_switch_interval()  # the one-process robot runs here as in any quadarm command
    if args.realtime:  # the measuring session takes the commands off the bus as a bridge would
        set_realtime()
    robot = Robot.load(args.robot)
    cmd = Command(vx=args.vx, gait=args.gait)
    print("quadarm pipeline latency benchmark (benchmarks/latency.py)")
    print(f"python {platform.python_version()}, numpy {np.__version__}, eclipse-zenoh {_version('eclipse-zenoh')}, "
          f"{os.cpu_count()} CPUs, load average {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"robot {robot.name}, gait {cmd.gait}, vx {cmd.vx:g} mm/s; {args.duration:g} s per configuration after "
          f"{args.warmup:g} s of walking; rates {', '.join(f'{r:g}' for r in rates)} Hz")
    if args.wait_idle > 0:
        print(f"before each configuration: waiting up to {args.wait_idle:g} s for the rest of the machine to use "
              f"< {IDLE_PCT:g}% of one core for 2 s (--wait-idle)")
    print()
    t_all = time.monotonic()
    results = []
    runs = {"floor": lambda rate: run_floor(robot, rate, args.duration, args.warmup, cmd),
            "one": lambda rate: run_one_process(robot, rate, args.duration, args.warmup, cmd),
            "procs": lambda rate, tree=None: run_processes(args.robot, rate, args.duration, args.warmup, cmd, args.hub,
                                                           args.legs == "one", tree, None if tree else args.zenoh_config,
                                                           args.realtime, args.node_mode, args.observer)}
    trees = [None] + ([args.baseline_tree.resolve()] if args.baseline_tree else [])
    interrupted = False
    try:
        for rate in rates:
            for key in ("floor", "one", "procs"):
                if key not in only:
                    continue
                for tree in (trees * max(1, args.repeat) if key == "procs" else [None]):
                    waited, busy = wait_idle(args.wait_idle)
                    r = runs[key](rate, tree) if tree is not None else runs[key](rate)
                    if args.wait_idle > 0:
                        r.notes.append(f"before it: waited {waited:.0f} s for a quiet machine; the rest of the machine then used "
                                       f"{busy:.0f}% of one core" + ("" if busy < IDLE_PCT else "  (NOT quiet: gave up waiting)"))
                    results.append(r)
                    print_result(r)
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: the node processes are stopped; report what is done
        interrupted = True
        print("\ninterrupted: the configuration under way is not reported")
    if results:
        print_table(results)
    print()
    print(f"total run time {time.monotonic() - t_all:.0f} s")
    return 130 if interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
