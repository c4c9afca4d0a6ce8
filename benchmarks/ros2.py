"""Benchmark of `quadarm ros2` beside the robot's own cost: CPU per 100 Hz planner tick.

One run, three windows of ``--window`` seconds on one robot (``quadarm walk --no-record --vx 60``,
listening on a fresh loopback port):

1. **walk alone** -- the robot's own process: the baseline of this run;
2. **walk + ros2** -- ``quadarm ros2`` connected to it, nobody on the ROS side (DDS sends nothing);
3. **walk + ros2 + subscriber** -- as (2), with this script a ROS 2 node subscribed to
   /joint_states and /odom, as robot_state_publisher and RViz are (its own CPU is not counted).

Per process, CPU over the window (``/proc/PID/stat``) divided by the planner ticks in it (this
script counts the targets messages on the bus, a subscriber in all three windows alike: on a busy
machine the planner misses deadlines and ticks fewer than 100 a second), resident memory and threads; the rest of the machine's use meanwhile ("others", % of one core), since the
machine may be shared (``--wait-idle`` waits for a quiet one first). Then the ROS node's cost
beside the robot's. ROS_DOMAIN_ID is taken from this process's id and discovery kept on
localhost, so the measurement sees no other ROS 2 system. Nothing is asserted: it prints figures.

    .venv/bin/python benchmarks/ros2.py                 # three windows of 15 s, about a minute
    .venv/bin/python benchmarks/ros2.py --window 30
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from cpu import proc_status  # noqa: E402
from core import messages as m  # noqa: E402
from core.bus import BusOptions, open_session  # noqa: E402
from latency import _stop, _wait_port, cpu_seconds, free_port, machine_busy_s, spawner, wait_idle  # noqa: E402

RATE_HZ = 100.0


def window(pids: dict[str, int], seconds: float, ticks: list[int]) -> tuple[dict[str, tuple[float, float, int]], float, int]:
    """Per process (CPU ms per planner tick, resident MB, threads) over the window, others' % of a
    core, and the ticks (``ticks[0]`` counts the planner's targets messages)."""
    a = {k: cpu_seconds(p) for k, p in pids.items()}
    b0, t0, n0 = machine_busy_s(), time.monotonic(), ticks[0]
    time.sleep(seconds)
    b = {k: cpu_seconds(p) for k, p in pids.items()}
    wall, n = time.monotonic() - t0, ticks[0] - n0
    out, mine = {}, 0.0
    for k, p in pids.items():
        used = b[k] - a[k]
        mine += used
        out[k] = (1e3 * used / max(n, 1), *proc_status(p))
    return out, 100.0 * max(0.0, machine_busy_s() - b0 - mine) / wall, n


class Subscriber:
    """This process as a ROS 2 node subscribed to /joint_states and /odom, spinning in a thread."""

    def __init__(self, domain: int):
        import rclpy
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState

        self.rclpy, self.context = rclpy, rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("bench_subscriber", context=self.context)
        self.count = {"joint_states": 0, "odom": 0}
        for t, topic in ((JointState, "joint_states"), (Odometry, "odom")):
            self.node.create_subscription(t, f"/{topic}", lambda msg, k=topic: self.count.__setitem__(k, self.count[k] + 1), 100)
        self.ex = SingleThreadedExecutor(context=self.context)
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        try:
            self.ex.spin()
        except Exception:  # shutting down
            pass

    def close(self):
        self.ex.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="CPU per tick of quadarm ros2 beside the robot's (see the module docstring).")
    ap.add_argument("--window", type=float, default=15.0, help="seconds of each window (default 15)")
    ap.add_argument("--warmup", type=float, default=5.0, help="seconds before the first window and after each start (default 5)")
    ap.add_argument("--wait-idle", type=float, default=30.0, metavar="S", help="wait up to S s for a quiet machine first (0: no)")
    args = ap.parse_args(argv)
    try:
        import rclpy  # noqa: F401
    except ImportError as e:
        print(f"benchmarks/ros2.py: ROS 2 is not installed (the extra quadarm[ros2]: scripts/setup --ros2): {e}")
        return 2
    domain = 10 + os.getpid() % 200
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    if args.wait_idle > 0:
        waited, busy = wait_idle(args.wait_idle)
        print(f"machine: {os.cpu_count()} cores; waited {waited:.0f} s for it to be quiet (others at {busy:.0f} % of a core)")
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    logdir = Path(tempfile.mkdtemp(prefix="quadarm-bench-ros2-"))
    procs: dict[str, subprocess.Popen] = {}
    logs = []
    spawn = spawner(logdir, procs, logs)

    rows: list[tuple[str, dict, float, int]] = []
    sub = session = None
    ticks = [0]
    try:
        spawn("walk", ["walk", "--no-record", "--quiet", "--vx", "60", "--listen", ep])
        _wait_port(port, 60.0, procs["walk"])
        session = open_session(BusOptions(mode="client", connect=[ep]))
        counter = session.declare_subscriber(m.GAIT_TARGETS.key, lambda sample: ticks.__setitem__(0, ticks[0] + 1))
        time.sleep(args.warmup)
        rows.append(("walk alone", *window({"walk": procs["walk"].pid}, args.window, ticks)))
        spawn("ros2", ["ros2", "--mode", "client", "--connect", ep])
        time.sleep(args.warmup)
        pids = {k: p.pid for k, p in procs.items()}
        rows.append(("walk + ros2", *window(pids, args.window, ticks)))
        sub = Subscriber(domain)
        time.sleep(args.warmup)
        before = dict(sub.count)
        rows.append(("walk + ros2 + subscriber", *window(pids, args.window, ticks)))
        got = {k: (sub.count[k] - before[k]) / args.window for k in sub.count}
        dead = [k for k, p in procs.items() if p.poll() is not None]
        if dead:
            print(f"exited during the run: {dead}; logs in {logdir}")
            return 1
    finally:
        if sub is not None:
            sub.close()
        if session is not None:
            counter.undeclare()
            session.close()
        _stop(procs, list(procs))
        for f in logs:
            f.close()
    print(f"quadarm ros2 beside the robot, CPU per planner tick (the planner at {RATE_HZ:g} Hz), windows of {args.window:g} s:")
    print(f"  {'window':26s} {'process':6s} {'ms/tick':>8s} {'RSS MB':>8s} {'threads':>8s} {'ticks/s':>8s}   others")
    for name, figures, others, n in rows:
        for k, (ms, rss, threads) in figures.items():
            print(f"  {name:26s} {k:6s} {ms:8.3f} {rss:8.1f} {threads:8d} {n / args.window:8.1f}   {others:5.0f} % of a core")
    base_ms = rows[0][1]["walk"][0]
    for name, figures, _, _ in rows[1:]:
        print(f"  {name}: the robot's own process {figures['walk'][0] - base_ms:+.3f} ms/tick beside walk alone; "
              f"the ROS node {figures['ros2'][0]:.3f} ms/tick = {figures['ros2'][0] / base_ms:.2f} x the robot's own")
    print(f"  the subscriber received {got['joint_states']:.1f} /joint_states and {got['odom']:.1f} /odom per second")
    print("  " + " ".join(ln.strip() for ln in (logdir / "walk.log").read_text().splitlines() if "ticks" in ln))
    return 0


if __name__ == "__main__":
    sys.exit(main())
