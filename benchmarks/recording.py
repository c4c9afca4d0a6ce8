"""Benchmark of the recording part: how fast the recorder writes, what it costs while the robot
walks, and how fast a recording replays into rerun.

1. **throughput** -- messages per second through ``recordings.recorder.McapLog.add`` (per
   message: the seq/stamp header parsed with msgspec, the lock, the channel lookup, the
   Writer), against the raw ``mcap`` Writer on the same messages with the same chunk size and
   compression, channels registered up front (baseline "raw Writer"), and the raw Writer plus
   the same header parse (baseline "raw + header"). The messages are realistic payloads:
   ``--ticks`` (default 1000) ticks of a trot from ``gait.planner.Planner`` encoded as
   FootTargets, each answered by the four legs' ``LegDecider`` as ServoCommand (5 messages a
   tick), replayed ``--repeat`` times per round. Best and median of ``--rounds`` rounds.
2. **recorder CPU at 100 Hz** -- ``quadarm walk --no-record`` (the whole robot, 100 Hz) in one
   subprocess and ``quadarm record --connect`` in another; the recorder's utime + stime from
   /proc/PID/stat over ``--duration`` seconds (default 10) after a warm-up, as % of one core.
   Baselines in the same run: ``quadarm record --live-3d`` (the Foxglove 3D channels made while
   recording, not when the recording closes), and a ``quadarm record`` on the same bus recording a
   key expression nobody publishes (an idle session, its flush thread). The bus rate in the
   window comes from the recording itself (log times inside the window).
3. **replay into an .rrd** -- ``recordings.rerun_view.replay_to_rerun(path, robot=None,
   rrd=TMP, progress=False)`` on recordings/sample.mcap and on the recording of part 2, in
   multiples of real time (seconds of data per second of wall time). Baseline: reading the
   same file with the mcap reader and decoding every message (the floor of any replay).
   Median of 3 runs after a first one, which also pays one-time costs and is shown apart.

Prints a table of the figures next to the goals (recorder CPU <= 5% of a core at 100 Hz,
replay >= 50x real time). A benchmark, not a test: nothing is asserted. It runs about 40 s.

    .venv/bin/python benchmarks/recording.py
    .venv/bin/python benchmarks/recording.py --duration 30 --rounds 7
"""

from __future__ import annotations

import argparse
import os
import platform
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import msgspec  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap.writer import CompressionType, Writer  # noqa: E402

from core import messages as m  # noqa: E402
from gait.robot import Robot  # noqa: E402
from recordings import recorder as rec  # noqa: E402

CLK_TCK = os.sysconf("SC_CLK_TCK")
CPU_GOAL_PCT = 5.0
REPLAY_GOAL_X = 50.0
SAMPLE = ROOT / "recordings" / "sample.mcap"


# --- helpers ----------------------------------------------------------------------------------


def cpu_seconds(pid: int) -> float | None:
    """utime + stime of a process in seconds (all its threads); None when it is gone."""
    try:
        data = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    rest = data[data.rindex(")") + 2:].split()  # rest[0] is field 3 (state); utime is field 14
    return (int(rest[11]) + int(rest[12])) / CLK_TCK


def machine_busy_s() -> float:
    """CPU seconds the whole machine has spent busy (all cores; idle and iowait excluded).
    Tick-sampled: with many short bursts it reads lower than the per-process figures."""
    f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    return (sum(f[:8]) - f[3] - f[4]) / CLK_TCK


def thread_cpu(pid: int) -> dict[str, float]:
    """CPU seconds of a process's threads, summed by thread name (zenoh's runtime threads,
    the Python main thread, the recorder's flush thread)."""
    out: dict[str, float] = {}
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return out
    for d in tasks:
        try:
            name = (d / "comm").read_text().strip()
            data = (d / "stat").read_text()
        except OSError:
            continue
        rest = data[data.rindex(")") + 2:].split()
        key = name.rstrip("0123456789-") or name
        out[key] = out.get(key, 0.0) + (int(rest[11]) + int(rest[12])) / CLK_TCK
    return out


# A process that takes from each sample what the recorder takes (key and payload) and does
# nothing else with it: the floor of any Python subscriber of quadarm/** (the bus's cost).
NULL_SUBSCRIBER = """
import signal, sys, threading
from core.bus import BusOptions, open_session
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *a: stop.set())
s = open_session(BusOptions(connect=[sys.argv[1]]))
n = [0]
def cb(sample):
    str(sample.key_expr); sample.payload.to_bytes(); n[0] += 1
sub = s.declare_subscriber("quadarm/**", cb)
print("null subscriber ready", flush=True)
stop.wait()
sub.undeclare()
s.close()
print(f"null subscriber received {n[0]}", flush=True)
"""


def free_port() -> int:
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port != 7447:
            return port


def quadarm() -> str:
    return str(Path(sys.executable).parent / "quadarm")


# --- 1. throughput ----------------------------------------------------------------------------


def make_messages(robot: Robot, ticks: int) -> list[tuple[str, bytes]]:
    """(key, payload) of a short trot: one FootTargets per tick and the four legs' answers, as
    the planner and the leg nodes would publish them (seq per key, monotonic stamps)."""
    from gait.node import targets_message
    from gait.planner import Command, Planner
    from leg.node import LegDecider

    planner = Planner(robot)
    state = planner.initial_state("trot")
    cmd = Command(vx=60.0, gait="trot")
    deciders = {n: LegDecider(robot, n) for n in m.LEGS}
    dt = 1.0 / planner.rate_hz
    stamp = m.now_ns()
    out: list[tuple[str, bytes]] = []
    for i in range(ticks):
        state, tk = planner.step(state, cmd, dt)
        stamp += int(dt * 1e9)
        t = targets_message(tk)
        t.seq, t.stamp_ns = i, stamp
        out.append((m.GAIT_TARGETS.key, m.encode(t)))
        for n in m.LEGS:
            _, q = deciders[n].decide(t)
            if q is None:
                continue
            k = robot.legs[n]
            servo = k.servo_deg(q)
            c = m.ServoCommand(leg=n, joint_rad=tuple(map(float, q)), servo_deg=tuple(map(float, servo)),
                               pulse_us=tuple(map(float, k.servos.pulse_us(servo))), targets_seq=i,
                               targets_stamp_ns=stamp, seq=i, stamp_ns=stamp + 200_000)
            out.append((m.LEG_SERVO.of(n), m.encode(c)))
    return out


def run_mcaplog(msgs, repeat: int, path: Path) -> float:
    log = rec.McapLog(path, robot=None, command_line=["benchmark"])
    t0 = time.perf_counter()
    for _ in range(repeat):
        for key, payload in msgs:
            log.add(key, payload)
    log.finish()
    return time.perf_counter() - t0


def run_raw(msgs, repeat: int, path: Path, parse_header: bool) -> float:
    keys = sorted({k for k, _ in msgs})
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=rec.CHUNK_BYTES, compression=CompressionType.ZSTD)
        w.start(profile=rec.PROFILE, library="benchmark")
        schemas: dict[str, int] = {}
        channels = {}
        for k in keys:
            t = m.topic_for_key(k)
            name = f"quadarm.{t.type.__name__}"
            if name not in schemas:
                schemas[name] = w.register_schema(name, "jsonschema", rec.schema_json(t.type))
            channels[k] = w.register_channel(k, "json", schemas[name])
        t0 = time.perf_counter()
        header_of = rec.header_of
        for _ in range(repeat):
            for key, payload in msgs:
                now = time.time_ns()
                if parse_header:
                    seq, stamp = header_of(payload)
                    w.add_message(channels[key], log_time=now, data=payload, publish_time=stamp or now, sequence=seq)
                else:
                    w.add_message(channels[key], log_time=now, data=payload, publish_time=now)
        w.finish()
        return time.perf_counter() - t0


def bench_throughput(robot: Robot, ticks: int, repeat: int, rounds: int, tmp: Path) -> dict:
    t0 = time.perf_counter()
    msgs = make_messages(robot, ticks)
    made_s = time.perf_counter() - t0
    n = len(msgs) * repeat
    sizes = [len(p) for _, p in msgs]
    print(f"\n1. throughput: {len(msgs)} messages from {ticks} planner ticks ({made_s:.1f} s to make), "
          f"payload {min(sizes)}-{max(sizes)} B (mean {statistics.mean(sizes):.0f}), x{repeat} per round, {rounds} rounds")
    runs = {
        "McapLog.add": lambda p: run_mcaplog(msgs, repeat, p),
        "raw Writer": lambda p: run_raw(msgs, repeat, p, False),
        "raw + header": lambda p: run_raw(msgs, repeat, p, True),
    }
    rates: dict[str, list[float]] = {k: [] for k in runs}
    for r in range(rounds):
        for name, fn in runs.items():  # interleaved, so a busy moment hits all three alike
            p = tmp / f"tp-{name.split()[0]}-{r}.mcap"
            rates[name].append(n / fn(p))
            p.unlink()
    out = {}
    for name, v in rates.items():
        out[name] = {"best": max(v), "median": statistics.median(v)}
        print(f"   {name:14s} best {max(v):9,.0f} msg/s, median {statistics.median(v):9,.0f} msg/s")
    ratio = out["McapLog.add"]["median"] / out["raw Writer"]["median"]
    print(f"   McapLog.add runs at {ratio:.0%} of the raw Writer (median), "
          f"{out['McapLog.add']['median'] / out['raw + header']['median']:.0%} of raw + header parse")
    return out


# --- 2. recorder CPU with the robot walking ---------------------------------------------------


def wait_log(log: Path, text: str, proc: subprocess.Popen, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if log.exists() and text in log.read_text(errors="replace"):
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.05)
    return False


def stop(procs: dict[str, subprocess.Popen], timeout: float = 10.0) -> dict[str, int | None]:
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    codes = {}
    end = time.monotonic() + timeout
    for name, p in procs.items():
        try:
            codes[name] = p.wait(max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(10)
            codes[name] = None
    return codes


def bench_cpu(duration: float, warmup: float, tmp: Path) -> dict:
    ep = f"tcp/127.0.0.1:{free_port()}"
    env = dict(os.environ, PYTHONUNBUFFERED="1", CI="true")
    logs = {n: tmp / f"{n}.log" for n in ("walk", "record", "live3d", "idle", "null")}
    out_file, idle_file = tmp / "walk-rec.mcap", tmp / "idle.mcap"
    procs: dict[str, subprocess.Popen] = {}

    def spawn(name, *args, cmd=None):
        with open(logs[name], "wb") as f:
            procs[name] = subprocess.Popen(cmd or [quadarm(), *args], stdout=f, stderr=subprocess.STDOUT,
                                           stdin=subprocess.DEVNULL, env=env, cwd=tmp)

    print(f"\n2. recorder CPU: quadarm walk --no-record (trot, vx 40, 100 Hz) + quadarm record on {ep}, "
          f"{warmup:g} s warm-up, {duration:g} s window")
    result: dict = {}
    try:
        spawn("walk", "walk", "--vx", "40", "--quiet", "--no-record", "--listen", ep,
              "--duration", str(warmup + duration + 30))
        if not wait_log(logs["walk"], "quadarm walk:", procs["walk"], 30):
            raise RuntimeError("walk did not start:\n" + logs["walk"].read_text(errors="replace")[-800:])
        time.sleep(1.0)  # its session listens
        spawn("record", "record", "--out", str(out_file), "--connect", ep)
        spawn("live3d", "record", "--out", str(tmp / "live3d.mcap"), "--live-3d", "--connect", ep)
        spawn("idle", "record", "--out", str(idle_file), "--topics", "nothing/recorded/**", "--connect", ep)
        spawn("null", cmd=[sys.executable, "-c", NULL_SUBSCRIBER, ep])
        for n, ready in (("record", "quadarm: recording"), ("live3d", "quadarm: recording"), ("idle", "quadarm: recording"),
                         ("null", "null subscriber ready")):
            if not wait_log(logs[n], ready, procs[n], 30):
                raise RuntimeError(f"{n} did not start:\n" + logs[n].read_text(errors="replace")[-800:])
        time.sleep(warmup)
        pids = {n: p.pid for n, p in procs.items()}
        c0 = {n: cpu_seconds(pid) for n, pid in pids.items()}
        th0 = {n: thread_cpu(pids[n]) for n in ("record", "null")}
        busy0, w0, u0 = machine_busy_s(), time.monotonic(), time.time_ns()
        time.sleep(duration)
        c1 = {n: cpu_seconds(pid) for n, pid in pids.items()}
        th1 = {n: thread_cpu(pids[n]) for n in ("record", "null")}
        busy1, w1, u1 = machine_busy_s(), time.monotonic(), time.time_ns()
        load = os.getloadavg()[0]
        wall = w1 - w0
        if any(v is None for v in (*c0.values(), *c1.values())):
            raise RuntimeError("a process ended during the window: " + ", ".join(
                f"{n} rc {p.poll()}" for n, p in procs.items()))
        pct = {n: 100.0 * (c1[n] - c0[n]) / wall for n in pids}
        machine = 100.0 * (busy1 - busy0) / wall
        threads = {n: {k: 100.0 * (v - th0[n].get(k, 0.0)) / wall for k, v in th1[n].items()} for n in th1}
        result = {"pct": pct, "machine": machine, "wall": wall, "threads": threads, "load": load}
    finally:
        codes = stop(procs)
    if not result:
        return {}
    recorded = None
    if out_file.exists():
        try:
            with open(out_file, "rb") as f:
                in_window = sum(1 for _, _, msg in make_reader(f).iter_messages(log_time_order=False)
                                if u0 <= msg.log_time < u1)
            recorded = in_window / ((u1 - u0) / 1e9)
        except Exception as e:  # a file that did not finalize is a result too
            print(f"   could not read {out_file}: {type(e).__name__}: {e}")
    result["bus_rate"] = recorded
    result["file"] = out_file
    result["codes"] = codes
    pct = result["pct"]
    print(f"   recorder        {pct['record']:5.2f} % of a core ({result['wall']:.1f} s window; the bus channels, the 3D ones "
          "made when it closes)")
    print(f"   --live-3d       {pct['live3d']:5.2f} % of a core (the same, with the 3D channels made while recording: the baseline)")
    print(f"   idle recorder   {pct['idle']:5.2f} % of a core (same bus, records nothing: the baseline)")
    print(f"   null subscriber {pct['null']:5.2f} % of a core (same bus, quadarm/**: takes key and payload, "
          f"then nothing: the floor of a Python subscriber)")
    print(f"   walk (9 nodes)  {pct['walk']:5.1f} % of a core")
    for n, label in (("record", "recorder"), ("null", "null subscriber")):
        print(f"   {label} by thread (threads zenoh does not name, Python's among "
              f"them, carry the process's name; the callbacks run on zenoh's rx threads): " if n == "record" else f"   {label} by thread: ", end="")
        print(", ".join(f"{k} {v:.2f} %" for k, v in sorted(result["threads"][n].items(), key=lambda kv: -kv[1]) if v >= 0.05))
    print(f"   whole machine {result['machine']:.0f} % of a core (tick-sampled /proc/stat: undercounts short bursts), "
          f"load {result['load']:.2f}")
    if recorded is not None:
        print(f"   recorded {recorded:,.0f} msg/s in the window; "
              f"{pct['record'] / max(recorded, 1e-9) * 1e4:.1f} us of recorder CPU per message")
    print(f"   exit codes after SIGTERM: {codes}")
    return result


# --- 3. replay into an .rrd -------------------------------------------------------------------


def data_seconds(path: Path) -> tuple[float, int]:
    with open(path, "rb") as f:
        st = make_reader(f).get_summary().statistics
    return (st.message_end_time - st.message_start_time) / 1e9, st.message_count


def read_baseline(path: Path) -> float:
    """Seconds to read every message with the mcap reader and decode the bus's (JSON) strictly;
    the 3D channels for Foxglove are read, not decoded (the replay into rerun skips them)."""
    decoders: dict[str, msgspec.json.Decoder] = {}
    t0 = time.perf_counter()
    with open(path, "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages():
            if ch.message_encoding != "json":
                continue
            d = decoders.get(ch.topic)
            if d is None:
                topic = m.topic_for_key(ch.topic)
                d = decoders[ch.topic] = msgspec.json.Decoder(topic.type if topic else dict)
            d.decode(msg.data)
    return time.perf_counter() - t0


def bench_replay(paths: list[Path], tmp: Path, runs: int = 3) -> dict:
    print(f"\n3. replay into an .rrd (recordings.rerun_view.replay_to_rerun, as fast as possible; "
          f"median of {runs} runs after a first one)")
    try:
        t0 = time.perf_counter()
        from recordings.rerun_view import replay_to_rerun
        import_s = time.perf_counter() - t0
    except ImportError as e:
        print(f"   not measured (recordings.rerun_view missing): {e}")
        return {"missing": True}
    print(f"   (import recordings.rerun_view: {import_s:.2f} s, not counted)")
    out = {}
    for path in paths:
        if not path.exists():
            continue
        secs, count = data_seconds(path)
        walls, own, size, err = [], None, 0, None
        for i in range(runs + 1):  # the first run also pays one-time costs (rerun's stream, the URDF): reported apart
            rrd = tmp / f"{path.stem}-{i}.rrd"
            t0 = time.perf_counter()
            try:
                stats = replay_to_rerun(str(path), robot=None, rrd=str(rrd), progress=False)
            except Exception as e:
                err = f"{type(e).__name__}: {e}"
                break
            walls.append(time.perf_counter() - t0)
            own = stats.get("realtime_x") if isinstance(stats, dict) else None
            size = rrd.stat().st_size if rrd.exists() else 0
            rrd.unlink(missing_ok=True)
        if err is not None:
            print(f"   {path.name}: replay_to_rerun failed: {err}")
            out[path.name] = {"error": err}
            continue
        base = min(read_baseline(path) for _ in range(3))
        cold, warm = walls[0], walls[1:]
        x = secs / statistics.median(warm)
        out[path.name] = {"x": x, "best_x": secs / min(warm), "cold_x": secs / cold, "own_x": own, "base_x": secs / base,
                          "secs": secs, "count": count}
        print(f"   {path.name:16s} {secs:5.1f} s of data, {count} messages: median {statistics.median(warm):.3f} s "
              f"-> {x:6.1f}x real time (best {secs / min(warm):.1f}x, first run {secs / cold:.1f}x; its own figure, "
              f"last run, {own if own is None else f'{own:.1f}x'}), .rrd {size / 1e6:.1f} MB; "
              f"baseline mcap read + decode {base:.3f} s -> {secs / base:,.0f}x")
    return out


# --- the table ----------------------------------------------------------------------------------


def yes(ok: bool | None) -> str:
    return "n/a" if ok is None else ("yes" if ok else "NO")


def print_table(tp: dict, cpu: dict, rp: dict) -> None:
    rows = []
    bus = cpu.get("bus_rate") if cpu else None
    v = tp["McapLog.add"]["median"]
    rows.append(("recorder throughput (McapLog.add)", f"{v:,.0f} msg/s",
                 f"raw Writer {tp['raw Writer']['median']:,.0f}; + header {tp['raw + header']['median']:,.0f}",
                 f">= bus rate ({bus:,.0f} msg/s)" if bus else ">= bus rate", yes(v >= bus) if bus else "n/a"))
    if cpu:
        p = cpu["pct"]["record"]
        rows.append(("recorder CPU at 100 Hz", f"{p:.2f} % core",
                     f"null subscriber {cpu['pct']['null']:.2f} %; idle recorder {cpu['pct']['idle']:.2f} %",
                     f"<= {CPU_GOAL_PCT:g} %", yes(p <= CPU_GOAL_PCT)))
    else:
        rows.append(("recorder CPU at 100 Hz", "not measured", "", f"<= {CPU_GOAL_PCT:g} %", "n/a"))
    if rp.get("missing"):
        rows.append(("replay into .rrd", "not measured (recordings.rerun_view missing)", "", f">= {REPLAY_GOAL_X:g}x", "n/a"))
    else:
        for name, r in rp.items():
            if "error" in r:
                rows.append((f"replay into .rrd ({name})", "failed", r["error"][:40], f">= {REPLAY_GOAL_X:g}x", "n/a"))
            else:
                rows.append((f"replay into .rrd ({name})", f"{r['x']:.1f}x real time (first {r['cold_x']:.0f}x)",
                             f"mcap read+decode {r['base_x']:,.0f}x",
                             f">= {REPLAY_GOAL_X:g}x", yes(r["x"] >= REPLAY_GOAL_X)))
    head = ("what", "measured", "baseline (same run)", "goal", "met")
    w = [max(len(str(r[i])) for r in (head, *rows)) for i in range(5)]
    print("\nsummary")
    print("  " + "  ".join(h.ljust(w[i]) for i, h in enumerate(head)))
    print("  " + "  ".join("-" * w[i] for i in range(5)))
    for r in rows:
        print("  " + "  ".join(str(c).ljust(w[i]) for i, c in enumerate(r)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ticks", type=int, default=1000, help="planner ticks of messages for the throughput part")
    ap.add_argument("--repeat", type=int, default=4, help="times the messages are written per round")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--duration", type=float, default=10.0, help="CPU window, seconds")
    ap.add_argument("--warmup", type=float, default=2.0)
    ap.add_argument("--skip-cpu", action="store_true")
    args = ap.parse_args()

    print(f"quadarm recording benchmark: Python {platform.python_version()}, {os.cpu_count()} cores, "
          f"load {' '.join(f'{x:.2f}' for x in os.getloadavg())}, mcap writer chunk {rec.CHUNK_BYTES // 1024} KiB zstd")
    robot = Robot.load()
    with tempfile.TemporaryDirectory(prefix="quadarm-bench-rec-") as d:
        tmp = Path(d)
        tp = bench_throughput(robot, args.ticks, args.repeat, args.rounds, tmp)
        cpu = {} if args.skip_cpu else bench_cpu(args.duration, args.warmup, tmp)
        paths = [SAMPLE] + ([cpu["file"]] if cpu.get("file") and cpu["file"].exists() else [])
        rp = bench_replay(paths, tmp)
        print_table(tp, cpu, rp)


if __name__ == "__main__":
    main()
