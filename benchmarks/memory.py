"""Benchmark of what the robot's processes keep: resident memory growth over a long run.

What it measures (each section can be chosen with ``--only``):

1. **walk** -- ``quadarm walk --gait trot --vx 60`` (planner, four leg nodes, four virtual
   bridges and the recorder, one process), on a fresh port (never the default 7447);
   **walk-norec** the same with ``--no-record`` (what the recorder adds, by difference).
2. **procs** -- the robot spread over processes: ``quadarm router``, ``quadarm node gait``,
   ``quadarm node legs fl,fr,rl`` (several leg nodes in one process), ``quadarm node leg rr``,
   four ``quadarm node bridge NAME`` and ``quadarm record``, connected to the router. This
   script is a client of the router and sends the velocity command at 20 Hz (a bus command
   lapses unless repeated), so the planner walks all along.

Each process's resident memory (``VmRSS`` of ``/proc/PID/status``) is sampled every
``--interval`` seconds for ``--minutes`` minutes. The first minute is the baseline (start-up:
imports, caches filling, zenoh's buffers); then the growth rate is the slope of a straight line
fitted to the samples after it, in MB per minute, printed beside the first minute's. The goal
(issue 19): after its first minute, no process grows more than 0.1 MB per minute over 10
minutes (the default). It is a benchmark, not a test: nothing is asserted.

    .venv/bin/python benchmarks/memory.py                          # all three, 11 minutes each
    .venv/bin/python benchmarks/memory.py --only walk --minutes 4  # a short run
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import numpy as np  # noqa: E402

from cpu import proc_status  # noqa: E402
from latency import _stop, _wait_port, free_port, quadarm_command, spawner  # noqa: E402
from core import messages as m  # noqa: E402
from core.bus import BusOptions, open_session  # noqa: E402

GOAL_MB_PER_MIN = 0.1
BASELINE_S = 60.0


def sample(procs: dict[str, subprocess.Popen], minutes: float, interval: float) -> dict[str, list[tuple[float, float]]]:
    """(seconds since start, MB) of each process every interval, for minutes; a line a minute."""
    out: dict[str, list[tuple[float, float]]] = {k: [] for k in procs}
    t0 = time.monotonic()
    end, tell = t0 + minutes * 60.0, t0 + 60.0
    while True:
        now = time.monotonic()
        for k, p in procs.items():
            if p.poll() is not None:
                raise RuntimeError(f"{k} exited ({p.returncode}) during the run")
            out[k].append((now - t0, proc_status(p.pid)[0]))
        if now >= tell:
            print(f"  {now - t0:4.0f} s: " + ", ".join(f"{k} {v[-1][1]:.1f}" for k, v in out.items()) + " MB", flush=True)
            tell += 60.0
        if now >= end:
            return out
        time.sleep(max(0.0, min(interval, end - time.monotonic())))


def report(samples: dict[str, list[tuple[float, float]]]) -> list[str]:
    lines = [f"  {'process':<18} {'start MB':>9} {'at 60 s':>8} {'end MB':>8} {'first minute':>14} {'after it':>12}   goal"]
    for k, v in samples.items():
        t = np.array([x for x, _ in v])
        mb = np.array([y for _, y in v])
        first = mb[t <= BASELINE_S]
        later = t >= BASELINE_S
        base = (first[-1] - first[0]) / (t[t <= BASELINE_S][-1] - t[0]) * 60.0 if len(first) > 1 else float("nan")
        slope = np.polyfit(t[later] / 60.0, mb[later], 1)[0] if later.sum() > 2 else float("nan")
        span = (t[-1] - BASELINE_S) / 60.0
        met = "met" if slope <= GOAL_MB_PER_MIN else "NOT met"
        lines.append(f"  {k:<18} {mb[0]:9.1f} {first[-1]:8.1f} {mb[-1]:8.1f} {base:+9.2f} MB/min {slope:+7.3f} MB/min   "
                     f"<= {GOAL_MB_PER_MIN} MB/min over {span:.1f} min: {met}")
    return lines


def measure_walk(minutes: float, interval: float, record: bool = True) -> list[str]:
    tmp = Path(tempfile.mkdtemp(prefix="quadarm-memory-"))
    procs: dict[str, subprocess.Popen] = {}
    try:
        log = open(tmp / "walk.log", "w")
        args = [*quadarm_command(), "walk", "--gait", "trot", "--vx", "60", "--duration", f"{minutes * 60 + 30:g}", "--quiet",
                "--listen", f"tcp/127.0.0.1:{free_port()}", *(["--record", str(tmp / "walk.mcap")] if record else ["--no-record"])]
        procs["walk"] = subprocess.Popen(args, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
        time.sleep(3.0)  # its imports and nodes (the first sample is after start-up)
        samples = sample(procs, minutes, interval)
        return report(samples)
    finally:
        _stop(procs, list(procs))
        shutil.rmtree(tmp, ignore_errors=True)


def measure_procs(minutes: float, interval: float) -> list[str]:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    tmp = Path(tempfile.mkdtemp(prefix="quadarm-memory-procs-"))
    procs: dict[str, subprocess.Popen] = {}
    logs = []
    session = None
    stop = threading.Event()
    spawn = spawner(tmp, procs, logs, dict(os.environ, PYTHONUNBUFFERED="1"))

    try:
        spawn("router", ["router", "--listen", ep])
        _wait_port(port, 60.0, procs["router"])
        conn = ["--connect", ep]
        for n in m.LEGS:
            spawn(f"bridge {n}", ["node", "bridge", n, *conn])
        spawn("legs fl,fr,rl", ["node", "legs", "fl,fr,rl", *conn])
        spawn("leg rr", ["node", "leg", "rr", *conn])
        spawn("gait", ["node", "gait", *conn])
        spawn("record", ["record", "--out", str(tmp / "procs.mcap"), *conn])
        session = open_session(BusOptions("client", [], [ep]))

        def command():  # the velocity command, repeated (its lease)
            pub = session.declare_publisher(m.CMD_VELOCITY.key)
            seq = 0
            while not stop.wait(0.05):
                pub.put(m.encode(m.VelocityCommand(seq=seq, stamp_ns=m.now_ns(), vx=60.0, gait="trot")))
                seq += 1

        threading.Thread(target=command, daemon=True).start()
        time.sleep(5.0)  # start-up
        samples = sample(procs, minutes, interval)
        return report(samples)
    finally:
        stop.set()
        _stop(procs, list(procs))
        if session is not None:
            session.close()
        for f in logs:
            f.close()
        shutil.rmtree(tmp, ignore_errors=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", default="walk,walk-norec,procs", help="comma separated: walk, walk-norec, procs (default all three)")
    ap.add_argument("--minutes", type=float, default=11.0, help="minutes per section, the first one the baseline (default 11)")
    ap.add_argument("--interval", type=float, default=5.0, help="seconds between samples (default 5)")
    a = ap.parse_args(argv)
    if not a.minutes > BASELINE_S / 60.0:
        ap.error(f"--minutes must be more than the first minute (the baseline), got {a.minutes:g}")
    if not a.interval > 0:
        ap.error(f"--interval must be a positive number of seconds, got {a.interval:g}")
    sections = a.only.split(",")
    unknown = [n for n in sections if n not in ("walk", "walk-norec", "procs")]
    if unknown:
        ap.error(f"no section {unknown[0]!r}; the sections are walk, walk-norec, procs")
    print(f"quadarm memory benchmark (benchmarks/memory.py): resident memory, {a.minutes:g} min per section, "
          f"sampled every {a.interval:g} s; baseline: the first minute")
    for name in sections:
        if name == "walk":
            print("walk: quadarm walk --gait trot --vx 60 --record (one process)", flush=True)
            lines = measure_walk(a.minutes, a.interval)
        elif name == "walk-norec":
            print("walk-norec: quadarm walk --gait trot --vx 60 --no-record (one process)", flush=True)
            lines = measure_walk(a.minutes, a.interval, record=False)
        elif name == "procs":
            print("procs: router, gait, legs fl,fr,rl, leg rr, four bridges, record (one process each)", flush=True)
            lines = measure_procs(a.minutes, a.interval)
        print("\n".join(lines), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
