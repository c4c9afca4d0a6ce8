"""Benchmark of what the robot's software costs a small computer: CPU per 100 Hz tick.

What it measures (each section can be chosen with ``--only``):

1. **walk** -- ``quadarm walk --gait trot --vx 60`` (planner, four leg nodes, four virtual
   bridges, one process), recorder off (``--no-record``) and on (``--record`` to a temporary
   MCAP). CPU per tick in steady state: a long run's user+system CPU (``os.wait4``'s rusage of
   the child) minus a short run's, divided by the difference of their ticks, so start-up
   (imports, the planner's limits) cancels out. With the recorder, the walk adds the Foxglove 3D
   channels to its recording once the robot has stopped, in a child process at idle priority
   (``quadarm record --finish``); that child's CPU (the walk's summary states it) is taken out of
   the tick's and shown apart, per second walked. The walk's peak resident memory (VmHWM, the
   walk's process alone) is read while it runs. Each run listens on a fresh port, never on
   the default 7447 (another quadarm on the machine would join the measured bus).
   ``--baseline-tree DIR`` (a checkout of other code, e.g. ``git worktree add DIR main``) runs
   each walk with that code too, interleaved (new, baseline, new, baseline), for a before/after in
   one run under the same load.
2. **procs** -- the same robot spread over processes as the README shows it: ``quadarm router``,
   four ``quadarm node bridge NAME``, four ``quadarm node leg NAME``, ``quadarm node gait``
   (peers, connected to the router), with and without ``quadarm record``, and once more with the
   four leg nodes in one process (``quadarm node legs``) instead of four. This script is a
   client of the router (it sends the velocity command and watches the liveliness tokens; it
   subscribes to no data). CPU of each process over a steady window (``/proc/PID/stat``), per
   planner tick (window x rate; the planner's missed deadlines, which it prints on exit, are
   reported beside it), resident memory and threads of each process.
3. **floor** -- a bare controller in this process, as Stanford Pupper's ``Controller.run``: per
   tick only ``Planner.step`` and four IK solves (``LegKinematics.inverse_one``, the scalar
   path, joint limits only), no bus, no envelope, no collision checks, no recording. CPU per
   tick (time.process_time), best of three: back to back over ``--floor-ticks`` ticks, and
   paced at 100 Hz (sleeping to each deadline, as the walk and Pupper's loop do) over 1000
   ticks. The walk is compared with the paced floor: a tick after a 10 ms sleep costs this
   machine several times the CPU of the same tick run back to back (likely cold caches and a
   core clocked down; the cause was not isolated), in the walk as in the floor. Beside it,
   paced the same way, the floor with the leg nodes' checks as plain calls instead of the
   four IK solves (the targets message, one ``LegDecider.decide_legs`` for the four legs: IK
   with limits and envelope, body and inter-leg collisions; each leg's ``servo_command`` and
   virtual servos): what a tick costs with every check the robot makes before a servo moves,
   and no bus, nodes or threads. The walk is shown as a multiple of both.
4. **capped** -- the walk of (1), recorder on, inside a cgroup capped at 25 % of one core
   (``--share``; a stand-in for a Pi-class core only as far as this machine's core is fast: a
   slower machine needs a larger share for the same stand-in; `benchmarks/cgroup.py`: v2 ``cpu.max`` or v1
   ``cpu.cfs_quota_us``) for ``--capped-duration`` seconds (default 60): ticks, missed
   deadlines, latency p50/p99/max (the walk's own summary: the planner's targets stamp to the
   servo command's arrival at the bridges) and how often the cgroup was throttled.
   ``--hog`` runs a busy loop outside the cgroup meanwhile (the other core taken). Without root
   the section says that cgroups are unavailable, and why.
5. **demo** -- ``make demo``'s walk (four simulated microcontrollers running the real firmware,
   ``--rrd``): its latency p50/p99.

The goals (issues 12 and 24) are printed beside the figures: walk with the recorder <= 1 ms of CPU per
tick and <= 1.5x the paced floor, without it <= 1.2x, the walk with the recorder <= 80 MB
resident; capped (issue 24: ``--capped-duration 600 --hog``): 0 missed deadlines after the walk's first
second and p99 <= 1 ms; demo p99 <=
20 ms; across processes the cost of each node process stated. It is a benchmark, not a test:
nothing is asserted. The machine may be shared: every figure says how much of a core the rest
of the machine used meanwhile ("others"), and ``--wait-idle`` waits for a quiet machine first.

    .venv/bin/python benchmarks/cpu.py                       # everything, ~5 min
    .venv/bin/python benchmarks/cpu.py --only walk,floor     # the one-process figures
    .venv/bin/python benchmarks/cpu.py --only floor,walk --baseline-tree ../main   # and main's beside them
    .venv/bin/python benchmarks/cpu.py --only capped --capped-duration 600 --hog
    .venv/bin/python benchmarks/cpu.py --only capped --share 0.5          # the cgroup at 50 % of a core
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import zenoh  # noqa: E402

from cgroup import CgroupUnavailable, CpuCap  # noqa: E402
from gait.planner import Command, Planner  # noqa: E402
from latency import (_stop, _version, _wait_port, cpu_seconds, free_port, machine_busy_s, machine_steal_s,  # noqa: E402
                     quadarm_command, spawner, wait_idle)
from core import messages as m  # noqa: E402
from core.bus import BusOptions, open_session  # noqa: E402
from gait.robot import Robot  # noqa: E402

GOAL_WALK_MS = 1.0  # CPU per tick, recorder on
GOAL_ON_FACTOR = 1.5  # the walk with the recorder, CPU per tick, at most this times the paced floor (issue 24)
GOAL_OFF_FACTOR = 1.2  # and without it
GOAL_RSS_MB = 80.0  # the whole robot in one process, resident (with the recorder)
GOAL_CAPPED_P99_MS = 1.0
GOAL_DEMO_P99_MS = 20.0
CAP_SHARE = 0.25
SECTIONS = ("walk", "procs", "floor", "capped", "demo")


# --- the walk's summary -------------------------------------------------------------------------


@dataclass
class WalkRun:
    cpu_s: float = float("nan")
    ticks: int = 0
    missed: int = 0
    missed_after_1s: int = 0  # of those, after the walk's first second of ticking (start-up's are before)
    wall_s: float = float("nan")
    p50_ms: float = float("nan")
    p99_ms: float = float("nan")
    max_ms: float = float("nan")
    others_pct: float = float("nan")  # % of one core the rest of the machine used meanwhile
    steal_s: float = float("nan")  # CPU seconds the hypervisor took from the machine meanwhile (all cores)
    returncode: int = 0
    output: str = ""
    finish_cpu_s: float = 0.0  # CPU of the child that added the 3D channels after the walk (in cpu_s too)
    peak_rss_mb: float = float("nan")  # VmHWM of the walk's process


_TICKS = re.compile(r"ticks (\d+) in ([\d.]+) s, missed deadlines (\d+)")
_MISSED_LATE = re.compile(r"missed deadlines \d+ \((\d+) after the first second\)")
_FINISH = re.compile(r"finish CPU ([\d.]+) s")
_LATENCY = re.compile(r"at the bridges: p50 ([\d.na]+) ms, p99 ([\d.na]+) ms, max ([\d.na]+) ms")


def parse_summary(text: str, run: WalkRun) -> WalkRun:
    """Fill ticks, missed deadlines and latency from `quadarm walk`'s summary lines."""
    t = _TICKS.search(text)
    if t:
        run.ticks, run.wall_s, run.missed = int(t.group(1)), float(t.group(2)), int(t.group(3))
    late = _MISSED_LATE.search(text)
    run.missed_after_1s = int(late.group(1)) if late else run.missed
    lat = _LATENCY.search(text)
    if lat:
        run.p50_ms, run.p99_ms, run.max_ms = (float(x) for x in lat.groups())
    f = _FINISH.search(text)
    if f:
        run.finish_cpu_s = float(f.group(1))
    return run


def walk_args(duration: float, record: str | None, extra: list[str] = ()) -> list[str]:
    rec = ["--record", record] if record else ["--no-record"]
    return [*quadarm_command(), "walk", "--gait", "trot", "--vx", "60", "--duration", f"{duration:g}", "--quiet", "--verbose",
            "--listen", f"tcp/127.0.0.1:{free_port()}", *rec, *extra]


def peak_rss_mb(pid: int) -> float:
    """VmHWM of a process, MB; nan once it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def run_walk(duration: float, record: bool, cap: CpuCap | None = None, extra: list[str] = (), timeout: float | None = None,
             tree: Path | None = None) -> WalkRun:
    """One `quadarm walk` in a child process (in the cgroup of ``cap`` from birth): its CPU
    (rusage of the child and anything it waited for), its peak resident memory and its summary.
    ``tree``: the code of that checkout instead of this one (PYTHONPATH)."""
    tmp = Path(tempfile.mkdtemp(prefix="quadarm-cpu-"))
    try:
        out = open(tmp / "out.txt", "w+")
        b0, s0, t0 = machine_busy_s(), machine_steal_s(), time.monotonic()
        env = dict(os.environ, PYTHONPATH=str(tree)) if tree is not None else None
        p = subprocess.Popen(walk_args(duration, str(tmp / "walk.mcap") if record else None, extra), cwd=tree or ROOT, env=env,
                             stdout=out, stderr=subprocess.STDOUT, preexec_fn=cap.join_self if cap else None)
        deadline = time.monotonic() + (timeout or duration * 4 + 120)
        rss = float("nan")
        while True:
            hwm = peak_rss_mb(p.pid)  # it only grows; nan once the process has exited
            rss = hwm if hwm == hwm else rss
            pid, status, ru = os.wait4(p.pid, os.WNOHANG)
            if pid:
                break
            if time.monotonic() > deadline:
                p.kill()
                pid, status, ru = os.wait4(p.pid, 0)
                break
            time.sleep(0.05)
        p.returncode = os.waitstatus_to_exitcode(status)
        wall = time.monotonic() - t0
        out.seek(0)
        run = parse_summary(out.read(), WalkRun(cpu_s=ru.ru_utime + ru.ru_stime, returncode=p.returncode, peak_rss_mb=rss))
        out.seek(0)
        run.output = out.read()
        out.close()
        run.others_pct = 100.0 * max(0.0, machine_busy_s() - b0 - run.cpu_s) / wall
        run.steal_s = machine_steal_s() - s0
        return run
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@dataclass
class Steady:
    """CPU per tick in steady state: (long - short) / (ticks long - ticks short)."""

    name: str
    long: WalkRun
    short: WalkRun

    @property
    def ms_per_tick(self) -> float:
        """While walking: the 3D channels' finish after the walk is not the tick's."""
        dt = self.long.ticks - self.short.ticks
        used = (self.long.cpu_s - self.long.finish_cpu_s) - (self.short.cpu_s - self.short.finish_cpu_s)
        return 1e3 * used / dt if dt > 0 else float("nan")

    @property
    def finish_per_s(self) -> float:
        """CPU seconds of the 3D channels' finish per second walked (long run)."""
        return self.long.finish_cpu_s / self.long.wall_s if self.long.wall_s > 0 else float("nan")

    @property
    def others(self) -> float:
        return max(self.long.others_pct, self.short.others_pct)

    def line(self) -> str:
        lo, sh = self.long, self.short
        return (f"{self.name}: {self.ms_per_tick:.3f} ms CPU per tick ({100 * self.ms_per_tick / 10:.1f} % of a core at 100 Hz); "
                f"long run {lo.cpu_s:.2f} s CPU, {lo.ticks} ticks, {lo.missed} missed, p50 {lo.p50_ms:.2f} ms p99 {lo.p99_ms:.2f} ms; "
                f"short run {sh.cpu_s:.2f} s CPU, {sh.ticks} ticks; peak RSS {lo.peak_rss_mb:.1f} MB; "
                f"3D finish after the walk {lo.finish_cpu_s:.2f} s CPU at idle priority; "
                f"others {self.others:.0f} % of a core; steal {lo.steal_s:.2f} s")


def measure_walk(long_s: float, short_s: float, record: bool, trees: dict[str, Path | None] | None = None) -> dict[str, Steady]:
    """Steady CPU per tick of the walk with each tree's code (name -> checkout; None: this one),
    their runs interleaved: every tree's short run, then every tree's long run."""
    trees = trees or {"": None}
    names = {t: f"walk, one process, recorder {'on' if record else 'off'}{f' ({t})' if t else ''}" for t in trees}
    runs: dict[str, list[WalkRun]] = {t: [] for t in trees}
    for duration in (short_s, long_s):
        for t, tree in trees.items():
            r = run_walk(duration, record, tree=tree)
            if r.returncode != 0 or not r.ticks:
                raise RuntimeError(f"{names[t]}: quadarm walk failed (exit {r.returncode}):\n{r.output[-2000:]}")
            runs[t].append(r)
    return {t: Steady(names[t], long, short) for t, (short, long) in runs.items()}


# --- across processes ---------------------------------------------------------------------------


@dataclass
class ProcFigure:
    name: str
    cpu_ms_per_tick: float
    rss_mb: float
    threads: int


@dataclass
class ProcsResult:
    record: bool
    window_s: float
    rate_hz: float
    figures: list[ProcFigure] = field(default_factory=list)
    planner_report: str = ""
    others_pct: float = float("nan")
    notes: list[str] = field(default_factory=list)

    @property
    def total_ms(self) -> float:
        return sum(f.cpu_ms_per_tick for f in self.figures)


def proc_status(pid: int) -> tuple[float, int]:
    """(resident MB, threads) of a process."""
    rss, threads = float("nan"), 0
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                rss = int(line.split()[1]) / 1024
            elif line.startswith("Threads:"):
                threads = int(line.split()[1])
    except OSError:
        pass
    return rss, threads


def measure_procs(record: bool, window_s: float, warmup_s: float, rate: float = 100.0, legs_one: bool = False) -> ProcsResult:
    """``legs_one``: the four leg nodes in one process (``quadarm node legs``) instead of four."""
    res = ProcsResult(record, window_s, rate)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    logdir = Path(tempfile.mkdtemp(prefix="quadarm-cpu-procs-"))
    procs: dict[str, subprocess.Popen] = {}
    logs = []
    spawn = spawner(logdir, procs, logs, dict(os.environ, PYTHONUNBUFFERED="1"))
    session = None
    alive: set[str] = set()

    try:
        spawn("router", ["router", "--listen", ep])
        _wait_port(port, 60.0, procs["router"])
        session = open_session(BusOptions("client", [], [ep]))

        def on_alive(sample):
            k = str(sample.key_expr)[len("quadarm/alive/"):]
            (alive.add if sample.kind == zenoh.SampleKind.PUT else alive.discard)(k)

        tok = session.liveliness().declare_subscriber("quadarm/alive/**", on_alive, history=True)
        conn = ["--connect", ep]
        for n in m.LEGS:
            spawn(f"bridge {n}", ["node", "bridge", n, *conn])
        if legs_one:
            spawn("legs (all four)", ["node", "legs", *conn])
        else:
            for n in m.LEGS:
                spawn(f"leg {n}", ["node", "leg", n, *conn])
        spawn("planner", ["node", "gait", "--rate", f"{rate:g}", *conn])
        if record:
            spawn("recorder", ["record", "--out", str(logdir / "procs.mcap"), *conn])
        want = {"planner", *(f"leg/{n}" for n in m.LEGS), *(f"bridge/{n}" for n in m.LEGS)}
        t_start = time.monotonic()
        while not want <= alive:
            dead = [k for k, p in procs.items() if p.poll() is not None]
            if dead or time.monotonic() - t_start > 120:
                raise RuntimeError(f"nodes not up (alive {sorted(alive)}, exited {dead}); logs in {logdir}")
            time.sleep(0.1)
        res.notes.append(f"{len(procs)} processes up in {time.monotonic() - t_start:.1f} s")
        vel = m.VelocityCommand(vx=60.0, gait="trot")
        for _ in range(5):  # the planner walks once all four legs are alive; say it a few times
            vel.stamp_ns = m.now_ns()
            session.put(m.CMD_VELOCITY.key, m.encode(vel))
            time.sleep(0.2)
        time.sleep(warmup_s)
        pids = {k: p.pid for k, p in procs.items()}
        a = {k: cpu_seconds(p) for k, p in pids.items()}
        b0, s0, t0 = machine_busy_s(), machine_steal_s(), time.monotonic()
        time.sleep(window_s)
        b = {k: cpu_seconds(p) for k, p in pids.items()}
        wall = time.monotonic() - t0
        dead = [k for k, p in procs.items() if p.poll() is not None]
        if dead:
            raise RuntimeError(f"process(es) exited during the window: {dead}; logs in {logdir}")
        ticks = wall * rate
        mine = 0.0
        for k in pids:
            rss, threads = proc_status(pids[k])
            used = b[k] - a[k]
            mine += used
            res.figures.append(ProcFigure(k, 1e3 * used / ticks, rss, threads))
        res.others_pct = 100.0 * max(0.0, machine_busy_s() - b0 - mine) / wall
        tok.undeclare()
        _stop(procs, ["planner"])
        res.planner_report = " ".join(ln.strip() for ln in (logdir / "planner.log").read_text().splitlines()
                                      if "ticks" in ln) or "(the planner reported nothing)"
    finally:
        _stop(procs, list(procs))
        if session is not None:
            session.close()
        for f in logs:
            f.close()
        shutil.rmtree(logdir, ignore_errors=True)
    return res


# --- the floor ----------------------------------------------------------------------------------


def measure_floor(ticks: int, robot: Robot, rate_hz: float | None = None, checked: bool = False) -> float:
    """CPU ms per tick of a bare controller: Planner.step and four scalar IK solves. Back to
    back (``rate_hz`` None: the work alone, caches hot) or paced at ``rate_hz`` on a monotonic
    clock, sleeping to each deadline as the walk's planner does. Paced is what the walk is
    compared with: on this kind of machine the same tick costs several times more CPU after
    a 10 ms sleep than back to back (the module docstring), and the walk's figure carries that
    cost too. ``checked``: the same controller with the leg nodes' checks as plain calls in
    place of the four IK solves: the targets message, one decision for the four legs
    (`LegDecider.decide_legs`: IK with limits and envelope, the body and inter-leg
    collisions), each leg's servo command (`servo_command`) and its virtual servos; no bus,
    no nodes, no threads. Best of three."""
    from bridge.virtual import VirtualServos
    from gait.node import targets_message
    from leg.node import LegDecider, servo_command

    best = float("inf")
    for _ in range(3):
        planner = Planner(robot)
        st = planner.initial_state("trot")
        cmd = Command(vx=60.0, gait="trot")
        legs = [(n, robot.legs[n]) for n in m.LEGS]
        q = {n: tuple(robot.legs[n].home) for n in m.LEGS}
        decider = LegDecider(robot, m.LEGS[0])
        servos = {n: VirtualServos.for_leg(k) for n, k in legs}
        dt = 1.0 / planner.rate_hz
        seq = 0
        for _ in range(200):  # start walking first (the ramp, the limits' cache)
            st, tk = planner.step(st, cmd, dt)
        period = None if rate_hz is None else 1.0 / rate_hz
        t0 = time.process_time()
        nxt = time.monotonic()
        for _ in range(ticks):
            st, tk = planner.step(st, cmd, dt)
            if checked:
                msg = targets_message(tk)
                msg.seq, msg.stamp_ns, seq = seq, m.now_ns(), seq + 1
                for n, (state, qn) in zip(m.LEGS, decider.decide_legs(msg, m.LEGS)):
                    if qn is not None:
                        c = servo_command(robot.legs[n], n, qn, msg)
                        servos[n].command(c.pulse_us, seq)
            else:
                for n, k in legs:
                    x, y, z = tk.feet_leg[n]
                    q[n] = k.inverse_one(float(x), float(y), float(z), q[n])
            if period is not None:
                nxt += period
                delay = nxt - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
        best = min(best, 1e3 * (time.process_time() - t0) / ticks)
    return best


# --- the capped walk ----------------------------------------------------------------------------


@dataclass
class CappedResult:
    run: WalkRun | None = None
    cap: str = ""
    throttled: tuple[int, int, float] = (0, 0, 0.0)
    unavailable: str = ""
    hog: bool = False


def measure_capped(duration: float, hog: bool, share: float = CAP_SHARE, weight: int | None = None) -> CappedResult:
    res = CappedResult(hog=hog)
    hog_p = None
    try:
        with CpuCap(share, name=f"quadarm-cpu-bench-{os.getpid()}", weight=weight) as cap:
            res.cap = cap.describe()
            if hog:
                hog_p = subprocess.Popen([sys.executable, "-c", "while True: pass"])
            res.run = run_walk(duration, True, cap=cap, timeout=duration * 10 + 300)
            res.throttled = cap.throttled()
    except CgroupUnavailable as e:
        res.unavailable = str(e)
    finally:
        if hog_p is not None:
            hog_p.kill()
            hog_p.wait()
    return res


# --- report -------------------------------------------------------------------------------------


def met(ok: bool) -> str:
    return "met" if ok else "NOT met"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="CPU per 100 Hz tick of the walking robot (see the module docstring).")
    ap.add_argument("--only", default=",".join(SECTIONS), help=f"sections, comma separated: {', '.join(SECTIONS)} (default all)")
    ap.add_argument("--long", type=float, default=23.0, help="walk: seconds of the long run (default 23)")
    ap.add_argument("--short", type=float, default=3.0, help="walk: seconds of the short run (default 3)")
    ap.add_argument("--window", type=float, default=20.0, help="procs: seconds measured (default 20)")
    ap.add_argument("--warmup", type=float, default=5.0, help="procs: seconds of walking before the window (default 5)")
    ap.add_argument("--floor-ticks", type=int, default=3000, help="floor: ticks per repeat (default 3000)")
    ap.add_argument("--capped-duration", type=float, default=60.0, help="capped: seconds of walking (default 60)")
    ap.add_argument("--hog", action="store_true", help="capped: a busy loop outside the cgroup meanwhile")
    ap.add_argument("--share", type=float, default=CAP_SHARE, metavar="F",
                    help=f"capped: the share of one core the cgroup allows (default {CAP_SHARE:g}, the goal's stand-in for a Pi-class core)")
    ap.add_argument("--capped-weight", type=int, metavar="W",
                    help="capped: the cgroup's CPU weight, 1..10000 (cgroup v2 cpu.weight; default the kernel's, 100): on a "
                    "machine loaded by other work, each runnable task outside weighs as much as the whole cgroup, which is "
                    "then starved below its cap; a weight of 1000 keeps that load from counting against it")
    ap.add_argument("--baseline-tree", type=Path, metavar="DIR",
                    help="walk: also run each walk with the code of this checkout, interleaved, as the same-run baseline")
    ap.add_argument("--wait-idle", type=float, default=30.0, metavar="S",
                    help="before each section wait up to S s for the rest of the machine to go quiet (default 30; 0: no)")
    args = ap.parse_args(argv)
    only = [s.strip() for s in args.only.split(",") if s.strip()]
    if not set(only) <= set(SECTIONS) or args.long <= args.short or args.short <= 0:
        ap.error(f"--only takes {', '.join(SECTIONS)}; --long must exceed --short > 0")
    if args.capped_weight is not None and not 1 <= args.capped_weight <= 10000:
        ap.error(f"--capped-weight is 1..10000 (the kernel's default is 100), not {args.capped_weight}")
    if not 0 < args.share <= 1:
        ap.error(f"--share is a share of one core, more than 0 and at most 1, not {args.share:g}")
    signal.signal(signal.SIGTERM, lambda *a: (_ for _ in ()).throw(KeyboardInterrupt))
    robot = Robot.load()
    print("quadarm CPU benchmark (benchmarks/cpu.py)")
    print(f"python {platform.python_version()}, eclipse-zenoh {_version('eclipse-zenoh')}, {os.cpu_count()} cores "
          f"({platform.processor() or platform.machine()}), load average {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(flush=True)
    table: list[tuple[str, str, str, str]] = []  # what, figure, goal, met
    floor = checked = None
    t_all = time.monotonic()

    def quiet():
        if args.wait_idle > 0:
            wait_idle(args.wait_idle)

    if "floor" in only:
        quiet()
        hot = measure_floor(args.floor_ticks, robot)
        print(f"floor (bare controller: Planner.step + 4 scalar IK solves, no bus, no checks), back to back: {hot:.3f} ms CPU "
              "per tick", flush=True)
        floor = measure_floor(min(args.floor_ticks, 1000), robot, rate_hz=100.0)
        print(f"floor, paced at 100 Hz as the walk is: {floor:.3f} ms CPU per tick ({floor / hot:.1f}x back to back)", flush=True)
        checked = measure_floor(min(args.floor_ticks, 1000), robot, rate_hz=100.0, checked=True)
        print(f"floor with the leg nodes' checks as plain calls (the decision of the four legs, servo commands, virtual "
              f"servos; no bus), paced at 100 Hz: {checked:.3f} ms CPU per tick ({checked / floor:.2f}x the paced floor)", flush=True)
        table.append(("bare controller (floor), back to back, CPU per tick", f"{hot:.3f} ms", "-", ""))
        table.append(("bare controller (floor), paced at 100 Hz, CPU per tick", f"{floor:.3f} ms", "-", ""))
        table.append(("the floor with the leg checks as plain calls, paced, CPU per tick", f"{checked:.3f} ms "
                      f"({checked / floor:.2f}x paced floor)", "-", ""))
    if "walk" in only:
        trees = {"": None, "baseline": args.baseline_tree.resolve()} if args.baseline_tree else None
        for record in (False, True):
            quiet()
            for t, s in measure_walk(args.long, args.short, record, trees).items():
                print(s.line(), flush=True)
                what = f"walk, one process, recorder {'on' if record else 'off'}{f' ({t}: {args.baseline_tree})' if t else ''}"
                factor = GOAL_ON_FACTOR if record else GOAL_OFF_FACTOR
                goal = f"<= {factor:g}x paced floor" + (f" and <= {GOAL_WALK_MS:g} ms" if record else "")
                ok = met(s.ms_per_tick <= factor * floor and (not record or s.ms_per_tick <= GOAL_WALK_MS)) if floor else \
                    "(no floor measured: --only floor,walk)"
                extra = f" ({s.ms_per_tick / floor:.2f}x paced floor, {s.ms_per_tick / checked:.2f}x with the checks)" if floor else ""
                table.append((f"{what}, CPU per tick", f"{s.ms_per_tick:.3f} ms{extra}", "-" if t else goal, "" if t else ok))
                if record:
                    table.append((f"{what}: peak resident memory", f"{s.long.peak_rss_mb:.1f} MB",
                                  "-" if t else f"<= {GOAL_RSS_MB:g} MB", "" if t else met(s.long.peak_rss_mb <= GOAL_RSS_MB)))
                    table.append((f"{what}: the 3D channels' finish after the walk (idle priority), CPU per second walked",
                                  f"{s.finish_per_s:.3f} s", "-", ""))
    if "procs" in only:
        for record, legs_one in ((False, False), (True, False), (False, True)):
            quiet()
            r = measure_procs(record, args.window, args.warmup, legs_one=legs_one)
            what = f"across processes, recorder {'on' if record else 'off'}" + (", the four leg nodes in one process" if legs_one else "")
            print(f"{what}: {r.total_ms:.3f} ms CPU per tick in all ({r.window_s:g} s window); others {r.others_pct:.0f} % of a core")
            for f in r.figures:
                print(f"    {f.name:10s} {f.cpu_ms_per_tick:7.3f} ms per tick  RSS {f.rss_mb:5.1f} MB  {f.threads} threads")
            print(f"    planner: {r.planner_report}")
            for n in r.notes:
                print(f"    {n}")
            sys.stdout.flush()
            per = {f.name.split()[0]: [] for f in r.figures}
            for f in r.figures:
                per[f.name.split()[0]].append(f)
            parts = ", ".join(f"{k} {max(x.cpu_ms_per_tick for x in v):.3f} ms / {max(x.rss_mb for x in v):.0f} MB"
                              for k, v in per.items())
            table.append((f"{what}: CPU per tick in all; per process (the largest of each kind), CPU per tick / RSS",
                          f"{r.total_ms:.3f} ms; {parts}", "stated", ""))
    if "capped" in only:
        quiet()
        c = measure_capped(args.capped_duration, args.hog, args.share, args.capped_weight)
        pct = f"{args.share * 100:g} %"
        if c.unavailable:
            print(f"capped: NOT RUN, cgroups are not available here: {c.unavailable}", flush=True)
            table.append((f"walk in a {pct} cgroup", "not run: no cgroup (" + c.unavailable + ")", "", ""))
        else:
            r = c.run
            periods, throttled, secs = c.throttled
            print(f"capped ({c.cap}{'; a busy loop on another core' if c.hog else ''}): {r.ticks} ticks in {r.wall_s:.1f} s, "
                  f"missed deadlines {r.missed} ({r.missed_after_1s} after the first second), latency p50 {r.p50_ms:.3f} ms p99 {r.p99_ms:.3f} ms max {r.max_ms:.3f} ms; "
                  f"CPU {r.cpu_s:.1f} s; throttled in {throttled} of {periods} periods ({secs:.2f} s); the hypervisor "
                  f"took {r.steal_s:.2f} s of CPU from the machine meanwhile (steal)", flush=True)
            if r.returncode != 0 or not r.ticks:
                print(r.output[-2000:])
            table.append((f"walk in a {pct} cgroup, {args.capped_duration:g} s{' + hog' if c.hog else ''}: missed deadlines "
                          "after the first second (in all)", f"{r.missed_after_1s} ({r.missed} of {r.ticks + r.missed})", "0",
                          met(r.missed_after_1s == 0 and r.ticks > 0)))
            table.append(("... latency p50 / p99 / max", f"{r.p50_ms:.2f} / {r.p99_ms:.2f} / {r.max_ms:.2f} ms",
                          f"p99 <= {GOAL_CAPPED_P99_MS:g} ms", met(r.p99_ms <= GOAL_CAPPED_P99_MS)))
    if "demo" in only:
        quiet()
        tmp = Path(tempfile.mkdtemp(prefix="quadarm-cpu-demo-"))
        try:
            r = run_walk(5.0, False, extra=["--mcu", "sim", "--rrd", str(tmp / "walk.rrd")])
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        if r.returncode != 0 or not r.ticks:
            print(f"demo: failed (exit {r.returncode}):\n{r.output[-2000:]}")
        print(f"demo (walk --mcu sim --rrd, 5 s): {r.ticks} ticks, missed {r.missed}, latency p50 {r.p50_ms:.2f} ms "
              f"p99 {r.p99_ms:.2f} ms max {r.max_ms:.2f} ms", flush=True)
        table.append(("make demo (4 simulated MCUs) latency p50 / p99", f"{r.p50_ms:.2f} / {r.p99_ms:.2f} ms",
                      f"p99 <= {GOAL_DEMO_P99_MS:g} ms", met(r.p99_ms <= GOAL_DEMO_P99_MS)))

    print()
    print(f"| what ({os.cpu_count()} cores) | measured | goal | |")
    print("|---|---|---|---|")
    for row in table:
        print("| " + " | ".join(row) + " |")
    print(f"\ntotal run time {time.monotonic() - t_all:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
