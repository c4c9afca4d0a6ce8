"""Benchmark: what the locked bus costs. Pipeline latency across processes (planner tick ->
all four servo commands, as benchmarks/latency.py measures it) with and without the secure
profile, in the same run, on the same topology:

- **plain**: `quadarm router --listen tcp/127.0.0.1:P` and the nine nodes (`quadarm node gait|leg
  NAME|bridge NAME --mode client --connect tcp/127.0.0.1:P`), the measuring session a client too;
- **secure**: a profile made by `quadarm secure init` in a temporary directory, `quadarm router
  --secure DIR` (TLS with client certificates, passwords, the access list) and the same nine
  nodes with `--secure DIR` (each its own identity), the measuring session as identity viewer.

The only difference is TLS + authentication + access control. The measuring session subscribes to
quadarm/leg/*/servo and takes ``now_ns - targets_stamp_ns`` on arrival; a tick's latency is the
largest of its four. The goal: secure p99 within 1.25x of plain p99. Not a test: nothing is asserted.

    .venv/bin/python benchmarks/secure.py                 # 100 Hz, 10 s each, ~50 s
    .venv/bin/python benchmarks/secure.py --duration 30 --rate 200 --repeat 2
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import zenoh  # noqa: E402

from latency import (START_TIMEOUT_S, Result, _drain, _servo_decoder, _stop, _tails, free_port,  # noqa: E402
                     quadarm_command, summarize_ticks, wait_idle)
from core import messages as m  # noqa: E402
from core.bus import BusOptions, Node, Repeater, open_session  # noqa: E402

GOAL_RATIO = 1.25  # secure p99 / plain p99


def run(profile: str, rate: float, duration: float, warmup: float, workdir: Path) -> Result:
    res = Result(profile, rate, duration)
    port = free_port()
    base = quadarm_command()
    logdir = workdir / f"logs-{profile}-{port}"
    logdir.mkdir()
    if profile == "secure":
        prof = workdir / f"profile-{port}"
        subprocess.run(base + ["secure", "init", str(prof), "--endpoint", f"tls/127.0.0.1:{port}"], check=True,
                       capture_output=True)
        router = ["router", "--secure", str(prof)]
        node_bus = ["--secure", str(prof)]
        mine = BusOptions("client", secure=str(prof), identity="viewer")
        teleop = BusOptions("client", secure=str(prof), identity="teleop")  # may command; may not read the targets
    else:
        ep = f"tcp/127.0.0.1:{port}"
        router = ["router", "--listen", ep]
        node_bus = ["--mode", "client", "--connect", ep]
        mine = teleop = BusOptions("client", [], [ep])
    procs: dict[str, subprocess.Popen] = {}
    logs = []
    sessions: list[zenoh.Session] = []
    repeats: list[Repeater] = []
    samples: list = []
    alive: set[str] = set()
    env = dict(os.environ, PYTHONUNBUFFERED="1", CI="true")

    def spawn(name, args):
        f = open(logdir / f"{name}.log", "w")
        logs.append(f)
        procs[name] = subprocess.Popen(base + args, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT, env=env)

    def opened(opts):
        end = time.monotonic() + 20
        while True:
            try:
                s = open_session(opts)
                sessions.append(s)
                return s
            except zenoh.ZError:
                if time.monotonic() > end or procs["router"].poll() is not None:
                    raise
                time.sleep(0.1)

    try:
        spawn("router", router)
        t_open = time.monotonic()
        s = opened(mine)
        res.notes.append(f"measuring session opened {1e3 * (time.monotonic() - t_open):.0f} ms after the router started")

        def on_servo(sample):
            now = m.now_ns()
            st = _servo_decoder.decode(sample.payload.to_bytes())
            samples.append((str(sample.key_expr).split("/")[2], st.targets_seq, st.targets_stamp_ns, now - st.targets_stamp_ns))

        def on_alive(sample):
            k = str(sample.key_expr)[len("quadarm/alive/"):]
            (alive.add if sample.kind == zenoh.SampleKind.PUT else alive.discard)(k)

        s.liveliness().declare_subscriber("quadarm/alive/**", on_alive, history=True)
        s.declare_subscriber(m.LEG_SERVO.wildcard, on_servo)
        for n in m.LEGS:
            spawn(f"bridge-{n}", ["node", "bridge", n, *node_bus])
            spawn(f"leg-{n}", ["node", "leg", n, *node_bus])
        spawn("planner", ["node", "gait", "--rate", f"{rate:g}", *node_bus])
        want = {"planner", *(f"leg/{n}" for n in m.LEGS), *(f"bridge/{n}" for n in m.LEGS)}
        t0 = time.monotonic()
        while not want <= alive:
            dead = [k for k, p in procs.items() if p.poll() is not None]
            if dead or time.monotonic() - t0 > START_TIMEOUT_S:
                raise RuntimeError(f"{profile}: nodes not up (alive {sorted(alive)}, exited {dead}):\n" + _tails(logdir))
            time.sleep(0.05)
        cmd = opened(teleop)
        walking = []
        w = s.declare_subscriber(m.GAIT_TARGETS.key, lambda x: walking.append(m.decode(x.payload.to_bytes(), m.FootTargets).mode))
        commander = Node(cmd, "teleop")
        repeats.append(Repeater(commander))  # repeated all along, as a commander does (a bus command lapses)
        repeats[-1].set(m.CMD_VELOCITY.key, m.VelocityCommand(vx=60.0, gait="trot"))
        end = time.monotonic() + 15
        while time.monotonic() < end and "walk" not in walking[-5:]:
            time.sleep(0.2)
        w.undeclare()
        if "walk" not in walking:
            res.notes.append("the planner did not walk")
        time.sleep(warmup)
        a = m.now_ns()
        time.sleep(duration)
        b = m.now_ns()
        _stop(procs, ["planner"])
        _drain(lambda: len(samples))
        summarize_ticks(res, samples, a, b, 1e9 / rate)
    finally:
        for r in repeats:
            r.close()
            r.node.close()
        for x in reversed(sessions):
            x.close()
        _stop(procs, list(procs))
        for f in logs:
            f.close()
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rate", type=float, default=100.0, help="planner rate, Hz (default 100)")
    ap.add_argument("--duration", type=float, default=10.0, help="measuring window per profile, s (default 10)")
    ap.add_argument("--warmup", type=float, default=2.0)
    ap.add_argument("--repeat", type=int, default=1, help="plain, secure, plain, secure, ... (default once each)")
    ap.add_argument("--wait-idle", type=float, default=30.0, help="wait up to S seconds for a quiet machine first")
    args = ap.parse_args(argv)
    print(f"zenoh {zenoh.__version__ if hasattr(zenoh, '__version__') else ''}, {os.cpu_count()} cores; {args.rate:g} Hz, "
          f"{args.duration:g} s per profile, across 10 processes + this one", flush=True)
    work = Path(tempfile.mkdtemp(prefix="quadarm-secure-bench-"))
    results: dict[str, list[Result]] = {"plain": [], "secure": []}
    try:
        for _ in range(args.repeat):
            for profile in ("plain", "secure"):
                if args.wait_idle:
                    wait_idle(args.wait_idle)
                r = run(profile, args.rate, args.duration, args.warmup, work)
                results[profile].append(r)
                print(f"{profile:7s} p50 {r.p50:.3f} ms  p99 {r.p99:.3f} ms  max {r.max:.3f} ms  ticks {r.ticks}  "
                      f"complete {len(r.complete)}  incomplete {r.incomplete}  late intervals {r.late_intervals}"
                      + ("".join(f"\n        {n}" for n in r.notes)), flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    import numpy as np

    def pooled(rs, q):
        v = [x for r in rs for x in r.complete]
        return float(np.percentile(v, q)) / 1e6 if v else float("nan")

    p = {k: (pooled(v, 50), pooled(v, 99)) for k, v in results.items()}
    ratio50, ratio99 = p["secure"][0] / p["plain"][0], p["secure"][1] / p["plain"][1]
    print(f"\nplain  p50 {p['plain'][0]:.3f} ms  p99 {p['plain'][1]:.3f} ms")
    print(f"secure p50 {p['secure'][0]:.3f} ms  p99 {p['secure'][1]:.3f} ms")
    print(f"ratio  p50 {ratio50:.2f}x  p99 {ratio99:.2f}x   goal p99 <= {GOAL_RATIO:g}x: {'met' if ratio99 <= GOAL_RATIO else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
