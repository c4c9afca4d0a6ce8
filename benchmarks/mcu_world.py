"""Benchmark of the leg firmware in simavr driving the physics world (``quadarm walk --world mujoco
--mcu sim``, sim/mcu.py), against its parts in the same run:

1. **the world alone** -- `sim.world.World` stepped in the planner's 10 ms ticks as fast as it
   goes (no bus, no planner): simulated seconds per wall second.
2. **the boards alone** -- four harnesses with ``--lockstep`` (the board in ``[imu]`` with its
   MPU-6050, fed a sample each tick), ticked 10 ms at a time from Python as fast as they answer,
   their firmware idle (nothing connected: no pulses): simulated seconds per wall second.
3. **the combination** -- `quadarm.launch.walk` with the world and the boards (`leg_backends`
   given the world), standing on a ``--slope-deg`` floor for ``--duration`` wall seconds, the
   clock paced to the wall (at most real time): the real-time factor it reached (simulated
   seconds of ``quadarm/sim/state`` per wall second), the wall time spent waiting for the boards
   and stepping the world, the IMU samples a second on ``quadarm/imu`` (simulated and wall time)
   and the gaps in their count, and the estimator's pitch against the world's true pitch at each
   sample's time once its start-up is over.
4. **the world on virtual servos** -- the same walk with ``--world mujoco`` alone (the world's own
   IMU frames, its clock the planner's): the same figures, as the baseline.

A benchmark, not a test: nothing is asserted.

    .venv/bin/python benchmarks/mcu_world.py
    .venv/bin/python benchmarks/mcu_world.py --duration 30 --slope-deg 5
"""

from __future__ import annotations

import argparse
import bisect
import math
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from core import messages as m  # noqa: E402
from core.bus import BusOptions, Node  # noqa: E402
from core.spec import DEFAULT_ROBOT  # noqa: E402
from gait.planner import Command  # noqa: E402
from gait.robot import Robot  # noqa: E402

TICK_S = 0.01


def robot_with_imu(leg: str) -> Robot:
    path = Path(tempfile.mkdtemp(prefix="mcu-world-")) / "robot.toml"
    path.write_text(DEFAULT_ROBOT.read_text() + f'\n[imu]\nleg = "{leg}"\n')
    return Robot.load(path)


def world_alone(robot, sim_s: float) -> float:
    from sim.world import World

    w = World(robot)
    w.sample_imu = False  # as the combination's world: its chip's samples are taken below
    t0 = time.perf_counter()
    for _ in range(int(round(sim_s / TICK_S))):
        w.imu_chip.measure(*w.imu_sensors())
        w.step(TICK_S)
    return sim_s / (time.perf_counter() - t0)


def boards_alone(robot, sim_s: float) -> float:
    from bridge.sim import SimLeg, build

    build()
    imu = robot.spec.imu
    sims = {n: SimLeg(("--changes-only", "--lockstep", *(("--imu", "0x68") if n == imu.leg else ())), keep=False).start()
            for n in m.LEGS}
    try:
        t0 = time.perf_counter()
        n_ticks = int(round(sim_s / TICK_S))
        for i in range(1, n_ticks + 1):
            sims[imu.leg].set_imu_counts((0, 0, 8192), (0, 0, 0))
            for s in sims.values():
                s.run_to(i * TICK_S * 1e3)
            for s in sims.values():
                s.wait_at(i * TICK_S * 1e3, 10.0)
        return sim_s / (time.perf_counter() - t0)
    finally:
        for s in sims.values():
            s.stop()


def combination(robot, duration_s: float, slope_deg: float, port: int, mcu: bool = True) -> dict:
    from quadarm.launch import leg_backends, walk
    from sim.world import World

    heard: dict[str, list] = {"imu": [], "attitude": [], "states": []}
    lock = threading.Lock()

    def on_start(session):
        node = Node(session, "bench-listener")
        for topic, name in ((m.IMU, "imu"), (m.ATTITUDE, "attitude"), (m.SIM_STATE, "states")):
            node.subscribe(topic, lambda k, x, name=name: (lock.acquire(), heard[name].append((time.monotonic(), x)),
                                                             lock.release()), direct=True)

    world = World(robot, slope_rad=math.radians(slope_deg))
    out: dict = {}
    with leg_backends(robot, "sim" if mcu else "virtual", world=world if mcu else None) as backends:
        clock = getattr(backends, "clock", None)
        if clock is not None:
            boards0, world0 = clock.boards_s, clock.world_s
        summary = walk(robot, Command(gait="stand"), duration_s, bus=BusOptions(listen=[f"tcp/127.0.0.1:{port}"]),
                       progress=False, world="mujoco", backends=backends, on_start=on_start, slope_rad=math.radians(slope_deg))
        if clock is not None:
            out.update(boards_s=clock.boards_s - boards0, world_s=clock.world_s - world0, error=clock.error,
                       bridges=[n for n in summary.notes if n.startswith("bridge ")])
    with lock:
        imu = [(t, x) for t, x in heard["imu"] if x.status == "ok"]
        att = [x for _, x in heard["attitude"] if not x.starting]
        states = [x for _, x in heard["states"]]
        (wa, sa), (wb, sb) = heard["states"][0], heard["states"][-1]
    out.update(rtf=(sb.t_s - sa.t_s) / (wb - wa), wall_s=wb - wa)
    if len(imu) > 1:
        (w0, a), (w1, b) = imu[0], imu[-1]
        out["imu_hz_sim"] = (b.count - a.count) / ((b.sample_ms - a.sample_ms) / 1e3)
        out["imu_hz_wall"] = (len(imu) - 1) / (w1 - w0)
        out["imu_gaps"] = sum(y.count - x.count != 1 for (_, x), (_, y) in zip(imu, imu[1:]))
    times = [s.t_s for s in states]
    err = [math.degrees(a.pitch - states[min(bisect.bisect_left(times, a.sample_ms / 1e3), len(states) - 1)].body_rpy_rad[1])
           for a in att if states]
    if err:
        e = np.abs(err)
        out.update(pitch_err_mean=float(e.mean()), pitch_err_max=float(e.max()), n_att=len(err),
                   true_pitch=math.degrees(states[-1].body_rpy_rad[1]))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=20.0, help="wall seconds of the combination (default 20)")
    ap.add_argument("--parts-s", type=float, default=5.0, help="simulated seconds of the world and of the boards alone")
    ap.add_argument("--slope-deg", type=float, default=10.0, help="the floor's slope (default 10)")
    ap.add_argument("--port", type=int, default=7461, help="the bus's local port")
    args = ap.parse_args()
    robot = robot_with_imu("rr")
    print(f"world alone (10 ms ticks, unpaced): {world_alone(robot, args.parts_s):.1f}x real time")
    print(f"four boards alone (lockstep 10 ms ticks, unpaced, idle firmware): {boards_alone(robot, args.parts_s):.2f}x real time")
    for mcu in (True, False):
        c = combination(robot, args.duration, args.slope_deg, args.port + (0 if mcu else 1), mcu)
        what = "the firmware in simavr driving the world" if mcu else "the world on virtual servos (baseline)"
        print(f"{what}, standing on {args.slope_deg:g} deg: {c['rtf']:.2f}x real time over {c['wall_s']:.1f} s"
              + (f"; waiting for the boards {c['boards_s']:.1f} s, stepping the world {c['world_s']:.1f} s" if mcu else "")
              + (f"; stopped: {c['error']}" if c.get("error") else ""))
        if "imu_hz_sim" in c:
            print(f"  quadarm/imu: {c['imu_hz_sim']:.1f} samples per simulated s, {c['imu_hz_wall']:.1f} per wall s, "
                  f"{c['imu_gaps']} gaps in the count")
        for line in c.get("bridges", ()):
            print("  " + line)
        if "pitch_err_mean" in c:
            print(f"  attitude pitch vs the world's true pitch ({c['n_att']} estimates after start-up; true pitch at the end "
                  f"{c['true_pitch']:.2f} deg): mean |error| {c['pitch_err_mean']:.3f} deg, max {c['pitch_err_max']:.3f} deg")
    return 0


if __name__ == "__main__":
    sys.exit(main())
