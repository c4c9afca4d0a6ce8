"""Benchmark: the servos' current while the robot stands and walks, in the physics world, and
what that asks of the battery and the UBEC (docs/hardware.md, "Power"); the same for a heavier
robot beside the description's own mass, in the same run.

Each case stands 1.5 s, then walks (or stands) for ``--measure`` simulated seconds, the
planner, the leg nodes' checks and the servo map in-process (`sim.walking.drive_tick`, as the
walking benchmark), the world stepping one planner tick per tick. Every tick reads the twelve
actuators' torques. A hobby servo's current follows its torque: the model here is
``idle + (stall current - idle) * |torque| / stall torque`` per servo, with the SG90's 650 mA at
its stall torque (`quadarm.hardware.SERVO_STALL_A`, ``[leg.servo_model] stall_torque_nm``) and
10 mA idle. It prints, per case, the total current's mean, its 99th percentile and its peak,
the share of servo-ticks at stall (`sim.world.SATURATED`), and the run time of a battery through a UBEC at that mean.

    .venv/bin/python benchmarks/power.py                       # seed 0.40 kg and 0.55 kg
    .venv/bin/python benchmarks/power.py --mass-kg 0.40 0.70 --battery-mah 1000
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core.messages import LEGS  # noqa: E402
from gait.node import targets_message  # noqa: E402
from gait.planner import Command, Planner  # noqa: E402
from gait.robot import Robot  # noqa: E402
from leg.node import LegDecider  # noqa: E402
from quadarm.hardware import SERVO_STALL_A  # noqa: E402
from sim.walking import drive_tick  # noqa: E402
from sim.world import World  # noqa: E402

IDLE_A = 0.010  # an SG90 holding still with no load
CASES = [("stand", "trot", 0.0), ("crawl 40 mm/s", "crawl", 40.0), ("trot 70 mm/s", "trot", 70.0)]
SERVO_V, PACK_V, UBEC_EFFICIENCY, USABLE = 6.0, 7.4, 0.85, 0.8  # a 2S LiPo used to 80 %


def currents(robot: Robot, gait: str, vx: float, settle_s: float, measure_s: float) -> tuple[np.ndarray, float]:
    """The total servo current (A) at each measured tick, and the share of servo-ticks at the
    stall torque."""
    planner = Planner(robot)
    world = World(robot)
    deciders = {n: LegDecider(robot, n) for n in LEGS}
    dt = 1.0 / planner.rate_hz
    stall = robot.spec.leg.servo_model.stall_torque_nm
    st = planner.initial_state(gait)
    out, stalled = [], []
    for i in range(int(round((settle_s + measure_s) / dt))):
        cmd = Command(gait=gait) if i * dt < settle_s else Command(gait=gait, vx=vx)
        st, tk = planner.step(st, cmd, dt)
        msg = targets_message(tk)
        msg.seq, msg.stamp_ns = i, i + 1
        drive_tick(world, deciders, msg)
        world.step(dt)
        if i * dt >= settle_s:
            truth = world.state()
            tau = np.abs(truth.torque_nm)
            out.append(float((IDLE_A + (SERVO_STALL_A - IDLE_A) * np.minimum(tau / stall, 1.0)).sum()))
            stalled.append(float(np.mean(truth.saturated)))  # at stall at any physics step of the tick
    return np.array(out), float(np.mean(stalled))


def with_mass(robot: Robot, kg: float) -> Robot:
    spec = robot.spec
    return Robot.from_spec(dataclasses.replace(spec, _body=dataclasses.replace(spec.body, mass_kg=kg)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", help="a robot description (default the seed quadruped)")
    ap.add_argument("--mass-kg", type=float, nargs="+", help="whole-robot masses to compare (default: the description's and 0.55)")
    ap.add_argument("--measure", type=float, default=6.0, help="measured simulated seconds per case (default 6)")
    ap.add_argument("--settle", type=float, default=1.5, help="standing seconds before the command (default 1.5)")
    ap.add_argument("--battery-mah", type=float, default=1000.0, help="the 2S LiPo's capacity for the run time (default 1000)")
    args = ap.parse_args(argv)
    base = Robot.load(args.robot)
    masses = args.mass_kg or [base.spec.body.mass_kg, 0.55]
    print(f"quadarm power benchmark: {base.name}, {args.measure:g} s measured per case after {args.settle:g} s standing; "
          f"servo current = {IDLE_A * 1000:.0f} mA + {SERVO_STALL_A * 1000:.0f} mA x torque / stall torque; run time of a "
          f"{args.battery_mah:g} mAh 2S pack ({PACK_V:g} V, {USABLE:.0%} used) through a UBEC at {SERVO_V:g} V, "
          f"{UBEC_EFFICIENCY:.0%} efficient")
    print("| mass kg | case | mean A | p99 A | peak A | servo-ticks at stall | pack A | run time min |")
    print("|---|---|---|---|---|---|---|---|")
    for kg in masses:
        robot = with_mass(base, kg)
        for label, gait, vx in CASES:
            amps, sat = currents(robot, gait, vx, args.settle, args.measure)
            pack = amps.mean() * SERVO_V / (PACK_V * UBEC_EFFICIENCY)
            minutes = args.battery_mah / 1000 * USABLE / pack * 60
            print(f"| {kg:.2f} | {label} | {amps.mean():.2f} | {np.percentile(amps, 99):.2f} | {amps.max():.2f} | "
                  f"{sat:.1%} | {pack:.2f} | {minutes:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
