"""Benchmark: how fast each gait really walks, in the physics world (sim/, MuJoCo).

Each case stands 1.5 s, is commanded a velocity, waits for the planner's ramp and one gait
period, then is measured for 10 s of simulated time (`sim.walking.walk`: the planner, the leg
nodes' checks and the servo map in-process, the world stepping one planner tick per tick).
The table: commanded, accepted (after the planner's workspace and servo-speed limits) and
achieved speed and their ratio (achieved / accepted), lateral and yaw drift (for a turn in
place: how far its centre wandered), the lowest body height, the largest roll and pitch, the
feet's slip as a fraction of their planned travel, the measured static margin (minimum, and
the fraction of ticks with a positive one) beside the planner's (and the largest difference
between the two at any tick), the share of servo-ticks at
stall torque, the real-time factor, and whether the walk passes `sim.walking.failures`.

Goal (the issue): every case >= 90% of its accepted speed, no fall, roll and pitch under 10
degrees; the crawl keeps a positive static margin at every tick. Runs are deterministic.

    .venv/bin/python benchmarks/walking.py              # every table: about 500 s of simulated time
    .venv/bin/python benchmarks/walking.py --measure 4 --markdown
    .venv/bin/python benchmarks/walking.py --variations     # the walking check across model variations

Then, with the body's IMU (the description's ``[imu]``, or one on the rr board added for the
run), the same walks with it off and on (`sim.walking.walk(imu=...)`): the held heading's turn
ratio and drifts, the drifts also between the means over the window's first and last gait
periods (a trot yaws and sways at every step, which the end ticks catch at different phases);
on a 10 degree slope rising ahead and one rising to the left, standing (pitch and roll after
2 s) and walking forward at half speed (mean and largest |pitch| and |roll|, the mean tilt over
the last 3 s), whatever the planner does with the attitude; and pushes from the
side while trotting: the largest tilt and, with the IMU, when the planner said ``fallen`` and
relaxed the servos after the true tilt crossed the fall limit, or that it did not fall.

    .venv/bin/python benchmarks/walking.py --calibrate      # the trot's sideways_stride, measured
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from core.spec import ImuSpec  # noqa: E402
from gait.planner import Command  # noqa: E402
from gait.robot import Robot  # noqa: E402
from sim import walking  # noqa: E402
from sim.model import SimParams, start_height_mm  # noqa: E402

# (label, gait, vx mm/s, vy mm/s, yaw rate rad/s)
CASES = [
    ("crawl", "crawl", 20.0, 0.0, 0.0),
    ("crawl", "crawl", 40.0, 0.0, 0.0),
    ("crawl", "crawl", 55.0, 0.0, 0.0),
    ("trot", "trot", 40.0, 0.0, 0.0),
    ("trot", "trot", 70.0, 0.0, 0.0),
    ("trot", "trot", 100.0, 0.0, 0.0),
    ("turn in place", "trot", 0.0, 0.0, 0.1),
    ("turn in place", "trot", 0.0, 0.0, 0.2),
    ("turn in place", "trot", 0.0, 0.0, 0.3),  # above what the planner accepts (it scales)
    ("sideways", "trot", 0.0, 10.0, 0.0),
    ("sideways", "trot", 0.0, 20.0, 0.0),
    ("sideways", "trot", 0.0, 30.0, 0.0),  # above what the planner accepts
]

HEADER = ["gait", "commanded", "accepted", "achieved", "ratio", "lateral mm", "yaw drift deg", "min height mm",
          "max roll deg", "max pitch deg", "slip", "margin min mm (ok)", "planner margin min mm", "saturation",
          "RTF", "walks"]


def _speed(v: float, turn: bool) -> str:
    return f"{v:.2f} rad/s" if turn else f"{v:.1f} mm/s"


def row(label: str, mt: dict, fails: list[str]) -> list[str]:
    turn = math.isnan(mt["lateral_mm"])
    cmd = mt["commanded_yaw_rate"] if turn else math.hypot(mt["commanded_vx"], mt["commanded_vy"])
    lateral = f"{mt['drift_mm']:.1f} (centre)" if turn else f"{mt['lateral_mm']:.1f}"
    yaw = "-" if turn else f"{mt['yaw_drift_deg']:.1f}"
    margin = f"{mt['margin_min_mm']:.1f} ({100 * mt['margin_ok']:.0f}%)" if label == "crawl" else "-"
    plan_margin = f"{mt['plan_margin_min_mm']:.1f} (off by <= {mt['margin_err_mm']:.1f})" if label == "crawl" else "-"
    return [label, _speed(cmd, turn), _speed(mt["accepted"], turn), _speed(mt["achieved"], turn), f"{mt['speed_ratio']:.2f}",
            lateral, yaw, f"{mt['min_height_mm']:.1f}", f"{mt['max_roll_deg']:.1f}", f"{mt['max_pitch_deg']:.1f}",
            f"{mt['slip']:.3f}", margin, plan_margin, f"{100 * mt['saturation']:.1f}%", f"{mt['rtf']:.1f}",
            "yes" if not fails else "NO: " + "; ".join(fails)]


def print_table(rows: list[list[str]], markdown: bool) -> None:
    if markdown:
        print("| " + " | ".join(HEADER) + " |")
        print("|" + "|".join("---" for _ in HEADER) + "|")
        for r in rows:
            print("| " + " | ".join(r) + " |")
        return
    w = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(HEADER)]
    print("  ".join(h.ljust(w[i]) for i, h in enumerate(HEADER)))
    for r in rows:
        print("  ".join(c.ljust(w[i]) for i, c in enumerate(r)))


# What the model does not know for sure, varied one at a time: does the walking check hold?
VARIATIONS = {
    "as described": {},
    "timestep 2 ms": {"physics": {"timestep_s": 0.002}},
    "friction 0.6": {"physics": {"friction": 0.6}},
    "friction 1.0": {"physics": {"friction": 1.0}},
    "contacts 10 ms": {"physics": {"contact_time_constant_s": 0.01}},
    "no noslip": {"physics": {"noslip_iterations": 0}},
    "kp 1.5": {"servo": {"kp_nm_per_rad": 1.5}},
    "kp 3": {"servo": {"kp_nm_per_rad": 3.0}},
    "stall torque -20%": {"servo": {"stall_torque_nm": 0.144}},
    "servos 12 g": {"servo": {"servo_mass_kg": 0.012}},
    "armature x2": {"servo": {"armature_kg_m2": 4e-4}},
}
VARIATION_CASES = [("crawl", Command(gait="crawl", vx=40.0)), ("trot", Command(gait="trot", vx=80.0)),
                   ("turn", Command(gait="trot", yaw_rate=0.2)), ("sideways", Command(gait="trot", vy=20.0))]


def varied(params: SimParams, change: dict) -> SimParams:
    return replace(params, servo=replace(params.servo, **change.get("servo", {})),
                   physics=replace(params.physics, **change.get("physics", {})))


def run_variations(robot, settle_s: float, measure_s: float) -> None:
    base = SimParams.from_robot(robot)
    height = start_height_mm(robot, base)
    header = ["variation", *(name for name, _ in VARIATION_CASES)]
    rows, ratios, failed = [], [], []
    for label, change in VARIATIONS.items():
        cells = [label]
        for name, cmd in VARIATION_CASES:
            mt = walking.metrics(walking.walk(robot, cmd, settle_s=settle_s, measure_s=measure_s, params=varied(base, change)))
            fails = walking.failures(mt, height)
            ratios.append(mt["speed_ratio"])
            cells.append(f"{mt['speed_ratio']:.2f}" + ("" if not fails else " FAILS: " + "; ".join(fails)))
            if fails:
                failed.append(f"{label} / {name}")
        rows.append(cells)
        print(f"{label}: {' '.join(cells[1:])}", file=sys.stderr, flush=True)
    print(f"speed ratio (and the walking check) per model variation, {measure_s:g} s measured")
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---" for _ in header) + "|")
    for r in rows:
        print("| " + " | ".join(r) + " |")
    print(f"\nratios {min(ratios):.2f}..{max(ratios):.2f}; the check fails {', '.join(failed) if failed else 'none'}")


IMU_CASES = [("turn in place", Command(gait="trot", yaw_rate=0.1)), ("turn in place", Command(gait="trot", yaw_rate=0.2)),
             ("turn in place", Command(gait="trot", yaw_rate=0.3)), ("trot", Command(gait="trot", vx=100.0)),
             ("sideways", Command(gait="trot", vy=10.0)), ("sideways", Command(gait="trot", vy=20.0)),
             ("sideways", Command(gait="trot", vy=30.0)), ("crawl", Command(gait="crawl", vx=40.0))]
SLOPE_DEG = 10.0
SLOPE_CASES = [("crawl", Command(gait="crawl", vx=27.5)), ("trot", Command(gait="trot", vx=50.0))]  # half speed
SLOPE_WAYS = [("uphill", 0.0), ("across", 90.0)]  # walking forward, the slope rising ahead / to the left (slope_yaw deg)
PUSH_CMD = Command(gait="trot", vx=70.0)
PUSH_AT_S = 2.0  # the push: this long after the walking command
# (force N, world frame, at the body's origin; seconds): from the left, and from the left and below
PUSHES = [((0.0, 3.0, 0.0), 0.2), ((0.0, 25.0, 0.0), 0.2), ((0.0, 40.0, 0.0), 0.2), ((0.0, 20.0, 20.0), 0.1)]
CALIBRATE_VY = (10.0, 20.0, 30.0)  # the sideways cases' speeds


def with_imu(robot, leg: str = "rr"):
    """The robot with its [imu], or with one on the leg's board added (the defaults of docs/imu.md)."""
    from dataclasses import replace as replaced

    return robot if robot.spec.imu is not None else Robot.from_spec(replaced(robot.spec, imu=ImuSpec(leg=leg)))


def _table(header: list[str], rows: list[list[str]]) -> None:
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---" for _ in header) + "|")
    for r in rows:
        print("| " + " | ".join(r) + " |")


def _pair(off: float, on: float, fmt: str) -> str:
    return f"{off:{fmt}} / {on:{fmt}}"


def run_imu(robot, settle_s: float, measure_s: float) -> None:
    """The IMU off and on, in this run."""
    robot = with_imu(robot)
    rows = []
    for label, cmd in IMU_CASES:
        off, on = (walking.metrics(walking.walk(robot, cmd, settle_s=settle_s, measure_s=measure_s, imu=imu)) for imu in (False, True))
        turn = math.isnan(off["lateral_mm"])
        cells = [label, _speed(off["commanded_yaw_rate"] if turn else math.hypot(off["commanded_vx"], off["commanded_vy"]), turn),
                 _pair(off["speed_ratio"], on["speed_ratio"], ".3f")]
        if turn:
            cells += [_pair(off["drift_mm"], on["drift_mm"], ".1f") + " (centre)", "-", "-", "-", "-"]
        else:
            per_m = [1e3 * mt["lateral_mean_mm"] / max(abs(mt["achieved"]) * mt["window_s"], 1.0) for mt in (off, on)]
            cells += [_pair(off["lateral_mm"], on["lateral_mm"], ".1f"), _pair(off["lateral_mean_mm"], on["lateral_mean_mm"], ".1f"),
                      _pair(*per_m, ".1f"), _pair(off["yaw_drift_deg"], on["yaw_drift_deg"], ".2f"),
                      _pair(off["yaw_drift_mean_deg"], on["yaw_drift_mean_deg"], ".2f")]
        rows.append(cells)
        print(f"imu {label} {cells[1]}: ratio {cells[2]}", file=sys.stderr, flush=True)
    print(f"\nthe body's IMU off / on ({robot.spec.imu.leg} board), {measure_s:g} s measured per case")
    _table(["gait", "commanded", "ratio", "lateral mm", "lateral mm (period means)", "lateral mm per m (period means)",
            "yaw drift deg", "yaw drift deg (period means)"], rows)

    _slope_rows(robot, settle_s, measure_s)
    _push_rows(robot, settle_s)


def _tilt_deg(rpy: np.ndarray) -> np.ndarray:
    """The body's tilt from the vertical, per row of (roll, pitch, yaw)."""
    return np.degrees(np.arccos(np.clip(np.cos(rpy[:, 0]) * np.cos(rpy[:, 1]), -1.0, 1.0)))


def _slope_rows(robot, settle_s: float, measure_s: float) -> None:
    """On a slope rising ahead, and one rising to the left: the body's pitch and roll standing
    (after 2 s) and walking forward at half speed (mean and largest |pitch| and |roll| from the
    walking command on; the mean tilt from level over the last 3 s), IMU off / on; whatever the
    planner does with the attitude (it levels, or not)."""
    slope = math.radians(SLOPE_DEG)
    rows = []
    for way, yaw_deg in SLOPE_WAYS:
        stand = {}
        for imu in (False, True):  # standing: a walk with no velocity, 2 s of it
            run = walking.walk(robot, Command(gait="trot"), settle_s=2.0, measure_s=0.1, imu=imu, slope_rad=slope,
                               slope_yaw_rad=math.radians(yaw_deg))
            n2 = int(round(2.0 / run.dt_s)) - 1
            stand[imu] = np.degrees(run.body_rpy[n2, :2])
        rows.append([f"stand, {way}", "-", f"{_pair(stand[False][1], stand[True][1], '.1f')} (after 2 s)", "-",
                     f"{_pair(stand[False][0], stand[True][0], '.1f')} (after 2 s)", "-", "-", "-"])
        for label, cmd in SLOPE_CASES:
            res = {}
            for imu in (False, True):
                # (on a slope the accepted speed changes with the stance, and a start may brake: measured from max_ramp_s on)
                run = walking.walk(robot, cmd, settle_s=settle_s, measure_s=measure_s, imu=imu, slope_rad=slope,
                                   slope_yaw_rad=math.radians(yaw_deg), max_ramp_s=3.0, require_steady=False)
                rp = np.degrees(np.abs(run.body_rpy[run.walk_start:, :2]))
                res[imu] = (walking.metrics(run)["speed_ratio"], rp.mean(axis=0), rp.max(axis=0),
                            float(_tilt_deg(run.body_rpy[-int(round(3.0 / run.dt_s)):]).mean()))
            rows.append([f"{label} {way}", _speed(cmd.vx, False), _pair(res[False][1][1], res[True][1][1], ".1f"),
                         _pair(res[False][2][1], res[True][2][1], ".1f"), _pair(res[False][1][0], res[True][1][0], ".1f"),
                         _pair(res[False][2][0], res[True][2][0], ".1f"), _pair(res[False][3], res[True][3], ".1f"),
                         _pair(res[False][0], res[True][0], ".2f")])
            print(f"slope {label} {way}: pitch mean {rows[-1][2]}, roll mean {rows[-1][4]}, tilt last 3 s {rows[-1][6]}",
                  file=sys.stderr, flush=True)
    print(f"\non a {SLOPE_DEG:g} degree slope, walking forward (IMU off / on)")
    _table(["case", "commanded", "mean pitch deg", "max pitch deg", "mean roll deg", "max roll deg",
            "mean tilt deg, last 3 s", "ratio"], rows)


def _push_rows(robot, settle_s: float) -> None:
    """A trot pushed from the left (as `quadarm sim push` does): with the IMU off / on, the largest
    tilt, and with it on, when the planner said ``fallen`` and relaxed the servos after the true
    tilt crossed the fall limit (in-process: the relax is the same tick; on the bus add its
    latency), or that it did not fall."""
    limit = robot.spec.imu.fall_tilt_deg
    measure_s = PUSH_AT_S + 3.0
    rows = []
    for force, duration in PUSHES:
        res = {}
        for imu in (False, True):
            run = walking.walk(robot, PUSH_CMD, settle_s=settle_s, measure_s=measure_s, imu=imu,
                               push=(force, duration, PUSH_AT_S))
            tilt = _tilt_deg(run.body_rpy)
            # a body that fell, or was said to have fallen, walks no more: no drifts
            res[imu] = (run, tilt, walking.metrics(run) if run.fallen_tick is None and tilt.max() <= limit else None)
        (_, tilt_off, mt_off), (run, tilt, mt) = res[False], res[True]
        pushed = run.walk_start + int(round(PUSH_AT_S / run.dt_s))
        crossed = np.flatnonzero(tilt[pushed:] > limit)
        ms = lambda k: f"{1e3 * (run.t[k] - run.t[pushed]):.0f} ms"  # noqa: E731
        fell = f"true tilt past {limit:g} deg {ms(pushed + crossed[0])} after the push" if len(crossed) else "did not fall"
        if run.fallen_tick is None:
            said = "no fallen" + (" (a fall missed)" if len(crossed) else "")
        elif len(crossed):
            late = 1e3 * (run.t[run.fallen_tick] - run.t[pushed + crossed[0]])
            said = f"fallen and the relax {late:.0f} ms after the true tilt crossed" if late >= 0 else \
                f"fallen and the relax {-late:.0f} ms before the true tilt crossed"
        else:
            said = f"fallen at {ms(run.fallen_tick)}, the body never tilted past {limit:g} deg"
        drift = [("-", "-") if x is None else (f"{x['yaw_drift_mean_deg']:.2f}", f"{x['lateral_mean_mm']:.1f}") for x in (mt_off, mt)]
        name = f"{force[1]:g} N left" + (f" and {force[2]:g} N up" if force[2] else "")
        rows.append([f"trot, pushed {name} for {duration:g} s", _speed(PUSH_CMD.vx, False),
                     _pair(tilt_off.max(), tilt.max(), ".1f"), fell, said, f"{drift[0][0]} / {drift[1][0]}",
                     f"{drift[0][1]} / {drift[1][1]}"])
        print(f"push {name}: {fell}; {said}", file=sys.stderr, flush=True)
    print(f"\npushed while trotting ({PUSH_AT_S:g} s after the walking command; IMU off / on; the fall limit {limit:g} deg; "
          f"drifts over the {measure_s:g} s window, period means)")
    _table(["case", "commanded", "max tilt deg", "fell (IMU on)", "the planner (IMU on)", "yaw drift deg", "lateral mm"], rows)


def calibrate(robot, settle_s: float, measure_s: float) -> None:
    """The trot's ``sideways_stride``: sideways walks with it at 1 (as planned) and at the
    description's, the ratio achieved / accepted of each; the calibration is 1 / the mean ratio
    at 1."""
    from dataclasses import replace as replaced

    spec = robot.spec
    now = spec.gait.trot.sideways_stride
    out = {}
    for k in sorted({1.0, now}):
        r = Robot.from_spec(replaced(spec, _gait=replaced(spec.gait, trot=replaced(spec.gait.trot, sideways_stride=k))))
        out[k] = [walking.metrics(walking.walk(r, Command(gait="trot", vy=vy), settle_s=settle_s, measure_s=measure_s))["speed_ratio"]
                  for vy in CALIBRATE_VY]
        print(f"sideways_stride {k:g}: ratios {' '.join(f'{v:.3f}' for v in out[k])}", file=sys.stderr, flush=True)
    speeds = ", ".join(f"{v:g}" for v in CALIBRATE_VY)
    print(f"sideways trot at {speeds} mm/s, {measure_s:g} s measured: ratio achieved / accepted")
    for k, ratios in out.items():
        print(f"  sideways_stride = {k:g}: {', '.join(f'{v:.3f}' for v in ratios)}")
    print(f"[gait.trot] sideways_stride = {1.0 / float(np.mean(out[1.0])):.3f}  (1 / the mean ratio at 1; the description has {now:g})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--measure", type=float, default=10.0, help="measured simulated seconds per case (default 10)")
    ap.add_argument("--settle", type=float, default=1.5, help="standing seconds before the command (default 1.5)")
    ap.add_argument("--robot", help="a robot description (default the seed quadruped)")
    ap.add_argument("--markdown", action="store_true", help="print the table as Markdown (for the README)")
    ap.add_argument("--variations", action="store_true", help="instead: one gait of each kind across model variations")
    ap.add_argument("--no-imu", action="store_true", help="without the tables of the body's IMU off and on (slope, push)")
    ap.add_argument("--calibrate", action="store_true", help="instead: measure the trot's sideways_stride")
    args = ap.parse_args(argv)
    robot = Robot.load(args.robot)
    wall0 = time.perf_counter()
    if args.calibrate:
        calibrate(robot, args.settle, args.measure)
        return 0
    if args.variations:
        run_variations(robot, args.settle, args.measure)
        return 0
    height = start_height_mm(robot, SimParams.from_robot(robot))
    rows, goal = [], []
    for label, gait, vx, vy, w in CASES:
        run = walking.walk(robot, Command(gait=gait, vx=vx, vy=vy, yaw_rate=w), settle_s=args.settle, measure_s=args.measure)
        mt = walking.metrics(run)
        fails = walking.failures(mt, height)
        rows.append(row(label, mt, fails))
        met = mt["speed_ratio"] >= 0.9 and not fails and (label != "crawl" or mt["margin_ok"] == 1.0)
        goal.append((label, rows[-1][1], met))
        print(f"{label} {rows[-1][1]}: ratio {mt['speed_ratio']:.2f} ({run.t[-1]:.1f} s simulated, RTF {mt['rtf']:.1f})",
              file=sys.stderr, flush=True)
    print(f"quadarm walking benchmark: {robot.name}, {args.measure:g} s measured per case after {args.settle:g} s standing "
          f"and the ramp; planned body height {height:.1f} mm")
    print_table(rows, args.markdown)
    missed = [f"{g} {c}" for g, c, ok in goal if not ok]
    print(f"\ngoal (ratio >= 0.9, walks, crawl margin > 0 at every tick): {'met by every case' if not missed else 'NOT met by ' + ', '.join(missed)}")
    if not args.no_imu:
        run_imu(robot, args.settle, args.measure)
    print(f"\n(the benchmark took {time.perf_counter() - wall0:.0f} s of wall-clock time)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
