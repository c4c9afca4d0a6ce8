"""Walking in the physics world, measured: a walk driven in-process, tick by tick, and the
figures that say whether it walked.

`drive_tick` is the robot's pipeline for one planner tick without the bus: the planner's
targets message goes through each leg's `leg.node.LegDecider` (IK, envelope, collision
checks) and `leg.node.servo_command` (the servo map) to the world's servo backends, exactly
the calls the leg nodes and bridges make on the bus; `walk` then advances the world one tick. The
simulated time is the planner's clock: ``dt = 1 / rate_hz`` per tick. Runs are deterministic.

`walk` settles the robot standing, commands a velocity, waits for the planner's ramp to end
and one gait period more, then measures for ``measure_s``. `metrics` turns the run into the
figures of the benchmark table, `failures` into the reasons a walk does not count as walking
(`TOLERANCES`; the same check for the good gaits and the broken ones of the tests).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from bridge.imu import body_sample
from gait import support
from gait.attitude import AttitudeEstimator, BodyLevel, HeadingHold, ImuCheck, believed_attitude, body_control
from gait.node import targets_message
from gait.planner import Command, Planner
from leg.node import LegDecider, servo_command
from core.messages import LEGS

from .world import Truth, World


def drive_tick(world: World, deciders: dict[str, LegDecider], targets) -> dict[str, str]:
    """Hand one targets message to every leg as the bus would (the caller then advances the
    world one planner tick: ``world.step(dt)``). Returns each leg's status (ok, clamped, or
    why it held)."""
    status = {}
    for leg in LEGS:
        state, q = deciders[leg].decide(targets)
        status[leg] = state.status
        if q is not None:
            cmd = servo_command(world.robot.legs[leg], leg, q, targets)
            world.servos[leg].command(cmd.pulse_us, cmd.seq)
    return status


@dataclass
class Run:
    """A walk, one row per planner tick (arrays over ticks)."""

    command: Command
    dt_s: float
    gait_period_s: float
    window: tuple[int, int]  # the measured ticks [i0, i1)
    t: np.ndarray
    body_xyz: np.ndarray  # (n, 3) mm, world (physics)
    body_rpy: np.ndarray  # (n, 3) rad
    odom: np.ndarray  # (n, 3) planner odometry x, y mm, yaw rad
    plan_xyz: np.ndarray  # (n, 3) mm the planner's body position
    plan_vel: np.ndarray  # (n, 3) velocity the planner uses (after its limits)
    plan_contact: np.ndarray  # (n, 4)
    contact: np.ndarray  # (n, 4) physics
    slip_mm_s: np.ndarray  # (n, 4)
    swing_mm: np.ndarray  # (n, 4) planned foot travel in the air in the tick (world)
    plan_margin: np.ndarray  # (n,)
    margin: np.ndarray  # (n,) physics: the measured mass centre in the polygon of the planner's stance feet, measured
    contact_margin: np.ndarray  # (n,) physics: ... in the polygon of the feet that touch the floor
    saturated: np.ndarray  # (n, 4, 3)
    other_contact: np.ndarray  # (n,) bool: something but a foot touches the floor
    statuses: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    walk_start: int = 0  # the tick of the walking command
    fallen_tick: int | None = None  # with the IMU: the tick whose attitude was past the fall limit (the servos relaxed then)

    @property
    def rtf(self) -> float:
        """Real-time factor: simulated seconds per wall-clock second."""
        return float(self.t[-1] / self.wall_s) if self.wall_s > 0 else math.inf


def walk(robot, command: Command, settle_s: float = 1.5, measure_s: float = 10.0, params=None,
         planner: Planner | None = None, max_ramp_s: float = 10.0, imu: bool = False, imu_seed: int = 0,
         slope_rad: float = 0.0, slope_yaw_rad: float = 0.0, push: tuple | None = None, require_steady: bool = True) -> Run:
    """Stand for settle_s, then walk under command until measure_s after the planner's ramp
    (and one more gait period) are over. ``planner``: one with changed parameters (the tests'
    broken gaits). ``imu`` (the description needs an ``[imu]``): the world's IMU samples go
    through `gait.attitude.ImuCheck` and the estimator, the held heading
    (`gait.attitude.HeadingHold`) corrects the planner's yaw rate and the level body
    (`gait.attitude.BodyLevel`) its roll and pitch, as the planner node does on the bus; an
    attitude tilted past the description's ``fall_tilt_deg`` halts the planner and relaxes every
    servo (`gait.node`'s ``fallen`` and quadarm/relax: the bridges then ignore servo commands).
    ``slope_rad``, ``slope_yaw_rad``: the world's floor tilted (`sim.world.World`);
    ``push``: (force N (3,), duration s, the time s from the walking command) on the body.
    A planner that has not walked steadily at what it accepts by ``max_ramp_s`` is an error,
    unless not ``require_steady``: then the measurement starts there (a planner that keeps
    braking, as on a slope)."""
    planner = planner or Planner(robot)
    world = World(robot, params, imu_seed=imu_seed, slope_rad=slope_rad, slope_yaw_rad=slope_yaw_rad)
    body = BodyImu(robot.spec.imu, planner) if imu else None
    deciders = {n: LegDecider(robot, n) for n in LEGS}
    dt = 1.0 / planner.rate_hz
    gait = planner.gaits[command.gait]
    st = planner.initial_state(command.gait)
    stand = Command(gait=command.gait)
    rows: dict[str, list] = {k: [] for k in _ROW_FIELDS}
    statuses: dict[str, int] = {}
    n_settle = int(round(settle_s / dt))
    i0 = i1 = None
    fallen = None
    steady_since = None
    wall0 = time.perf_counter()
    i = 0
    while i1 is None or i < i1:
        cmd = stand if i < n_settle else command
        if body is not None:
            cmd = body.command(cmd)
        if fallen is None and body is not None and body.fallen:
            fallen = i - 1  # the attitude of the last tick's samples
            for leg in LEGS:
                world.servos[leg].relax()
        if fallen is not None:
            cmd = replace(cmd, vx=0.0, vy=0.0, yaw_rate=0.0, halt="fallen")
        if push is not None and i == n_settle + int(round(push[2] / dt)):
            world.push(push[0], duration_s=push[1])
        feet_before = {n: st.feet[n].copy() for n in LEGS}
        st, tk = planner.step(st, cmd, dt)
        msg = targets_message(tk)
        msg.seq, msg.stamp_ns = i, i + 1
        for s in (drive_tick(world, deciders, msg) if fallen is None else {}).values():
            statuses[s] = statuses.get(s, 0) + 1
        world.step(dt)
        if body is not None:
            body.tick(world.take_imu(), st, dt)
        tr = world.state()
        _row(rows, tr, st, tk, feet_before)
        if i >= n_settle and i0 is None:
            # what the planner accepts now (on a slope its stance, and so its scale, may change)
            target = np.array([command.vx, command.vy, command.yaw_rate]) * st.scale
            if np.allclose(st.vel, target, atol=1e-9):
                steady_since = i if steady_since is None else steady_since
                if i - steady_since >= int(round(gait.period_s / dt)):
                    i0 = i
                    i1 = i0 + int(round(measure_s / dt))
            elif (i - n_settle) * dt > max_ramp_s and not require_steady:
                i0, i1 = i, i + int(round(measure_s / dt))
            elif (i - n_settle) * dt > max_ramp_s:
                raise RuntimeError(f"the planner did not reach the commanded velocity within {max_ramp_s} s: at {st.vel}")
        i += 1
    wall = time.perf_counter() - wall0
    return Run(command, dt, gait.period_s, (i0, i1), **{k: np.asarray(v) for k, v in rows.items()},
               statuses=statuses, wall_s=wall, walk_start=n_settle, fallen_tick=fallen)


class BodyImu:
    """The body's IMU in an in-process walk: the planner node's attitude-side work without the
    bus (the plausibility check, the estimator, the held heading), fed the world's samples."""

    def __init__(self, spec, planner: Planner):
        if spec is None:
            raise ValueError("a walk with the IMU needs an [imu] table in the robot description")
        self.spec = spec
        self.check, self.estimator, self.hold = ImuCheck(spec), AttitudeEstimator(spec), HeadingHold(spec)
        self.leveller = BodyLevel(spec)
        self.planner = planner
        self.fall_tilt = math.radians(spec.fall_tilt_deg)
        self.fallen = False
        self.attitude = None
        self.trim = 0.0
        self.level = (0.0, 0.0)
        self.ground = (0.0, 0.0)

    def command(self, cmd: Command) -> Command:
        """cmd with the held heading's and the level body's corrections of the last tick."""
        if self.trim or any(self.level) or any(self.ground):
            return replace(cmd, yaw_trim=self.trim, level=self.level, ground=self.ground)
        return cmd

    def tick(self, frames, st, dt: float) -> None:
        for frame in frames:
            sample = body_sample(self.spec, self.spec.leg, frame)
            att = believed_attitude(self.check, self.estimator, sample)
            self.attitude = None if self.check.bad is not None else att or self.attitude
            self.fallen = self.fallen or (self.attitude is not None and self.attitude.tilt > self.fall_tilt)
        self.trim, self.level, self.ground = body_control(self.planner, st, self.attitude, self.hold, self.leveller, (0.0, 0.0), dt)


# the per-tick arrays of a Run, in the order of its fields: one row of each per tick
_ROW_FIELDS = ("t", "body_xyz", "body_rpy", "odom", "plan_xyz", "plan_vel", "plan_contact", "contact", "slip_mm_s",
               "swing_mm", "plan_margin", "margin", "contact_margin", "saturated", "other_contact")


def _row(rows, tr: Truth, st, tk, feet_before) -> None:
    stance = np.array([tr.feet[n].xyz_mm[:2] for n in LEGS if tk.contact[n]])
    row = {
        "t": tr.t_s,
        "body_xyz": tr.body_xyz_mm,
        "body_rpy": tr.body_rpy_rad,
        "odom": st.odom.copy(),
        "plan_xyz": np.asarray(tk.body_xyz, dtype=float),
        "plan_vel": st.vel.copy(),
        "plan_contact": [tk.contact[n] for n in LEGS],
        "contact": [tr.feet[n].contact for n in LEGS],
        "slip_mm_s": [tr.feet[n].slip_mm_s for n in LEGS],
        "swing_mm": [0.0 if tk.contact[n] else float(np.linalg.norm(st.feet[n][:2] - feet_before[n][:2])) for n in LEGS],
        "plan_margin": tk.margin_mm,
        "margin": support.margin(stance, tr.com_xyz_mm[:2]) if len(stance) else -math.inf,
        "contact_margin": tr.support_margin_mm,
        "saturated": tr.saturated,
        "other_contact": bool(tr.other_contact),
    }
    for k in _ROW_FIELDS:
        rows[k].append(row[k])


# --- the figures ------------------------------------------------------------------------------


def metrics(run: Run) -> dict[str, float]:
    """The benchmark's figures of a run. Speeds over the measured window; body height, tilt and
    ground contact of anything but a foot over the whole walk (from the walking command on).

    speed_ratio: achieved / accepted along the commanded direction (a yaw rate for a turn in
    place); lateral_mm: drift across it; yaw_drift_deg: heading change of a straight walk
    (for a turn: drift_mm, how far the body centre wandered); lateral_mean_mm and
    yaw_drift_mean_deg: the same between the means over the window's first and last gait periods; slip: the feet's slip at their
    contact points over the window as a fraction of the planned foot travel through the air (the
    planner's own figure is 0: its stance feet do not move); margin_min_mm: the measured static
    margin's minimum (the measured mass centre in the polygon of the planner's stance feet at
    their measured places), margin_ok: the fraction of ticks with a positive one; margin_err_mm:
    the largest |planner margin - measured margin|; contact_margin_ok: the fraction of ticks with
    the mass centre inside the polygon of the feet that touch the floor (a lightly loaded foot
    lifts off by a fraction of a millimetre: this one flickers); contact_agree: fraction of
    foot-ticks where the planner and the physics agree on contact; saturation: fraction of
    servo-ticks at stall torque."""
    i0, i1 = run.window
    w = slice(i0, i1)
    walk_ = slice(run.walk_start, i1)
    T = (i1 - i0) * run.dt_s
    cmd = np.array([run.command.vx, run.command.vy, run.command.yaw_rate])
    acc = run.plan_vel[i1 - 1]
    # rows are the state after each tick: the window's i1 - i0 ticks run from the state after
    # tick i0 - 1 to the state after tick i1 - 1
    a, b = max(i0 - 1, 0), i1 - 1
    T_moved = (b - a) * run.dt_s
    dp = run.body_xyz[b, :2] - run.body_xyz[a, :2]
    yaw = np.unwrap(run.body_rpy[:, 2])
    dyaw = float(yaw[b] - yaw[a])
    out: dict[str, float] = {"commanded_vx": cmd[0], "commanded_vy": cmd[1], "commanded_yaw_rate": cmd[2],
                             "accepted_vx": acc[0], "accepted_vy": acc[1], "accepted_yaw_rate": acc[2], "window_s": T}
    lin = math.hypot(acc[0], acc[1])
    if lin > 1e-9:
        # the commanded direction, in the world, as the body faced at the window's start
        u_body = acc[:2] / lin
        c, s = math.cos(yaw[a]), math.sin(yaw[a])
        u = np.array([c * u_body[0] - s * u_body[1], s * u_body[0] + c * u_body[1]])
        along = float(dp @ u)
        # the same over whole gait periods: the mean of the first period of the window against the
        # last one's (a trot's body yaws and sways at each step: the window's two end ticks catch
        # that at different phases)
        k = max(1, min(int(round(run.gait_period_s / run.dt_s)), (b - a) // 2))
        dp_mean = run.body_xyz[b - k + 1:b + 1, :2].mean(axis=0) - run.body_xyz[a:a + k, :2].mean(axis=0)
        c, s = math.cos(yaw[a:a + k].mean()), math.sin(yaw[a:a + k].mean())  # the direction the body faced, on the mean
        u_mean = np.array([c * u_body[0] - s * u_body[1], s * u_body[0] + c * u_body[1]])
        out.update(accepted=lin, achieved=along / T_moved, speed_ratio=along / (lin * T_moved),
                   lateral_mm=float(dp @ np.array([-u[1], u[0]])), yaw_drift_deg=math.degrees(dyaw), drift_mm=float("nan"),
                   lateral_mean_mm=float(dp_mean @ np.array([-u_mean[1], u_mean[0]])),
                   yaw_drift_mean_deg=math.degrees(float(yaw[b - k + 1:b + 1].mean() - yaw[a:a + k].mean())))
    elif abs(acc[2]) > 1e-9:
        out.update(accepted=acc[2], achieved=dyaw / T_moved, speed_ratio=dyaw / (acc[2] * T_moved), lateral_mm=float("nan"),
                   yaw_drift_deg=float("nan"), drift_mm=float(np.linalg.norm(dp)), lateral_mean_mm=float("nan"),
                   yaw_drift_mean_deg=float("nan"))
    else:
        raise ValueError("a walk needs a velocity command: vx, vy or yaw_rate")
    travel = float(run.swing_mm[w].sum())
    slip = float((run.slip_mm_s[w] * run.contact[w]).sum() * run.dt_s)
    out.update(
        min_height_mm=float(run.body_xyz[walk_, 2].min()),
        max_roll_deg=float(np.degrees(np.abs(run.body_rpy[walk_, 0]).max())),
        max_pitch_deg=float(np.degrees(np.abs(run.body_rpy[walk_, 1]).max())),
        other_contact=float(run.other_contact[walk_].mean()),
        slip=slip / travel if travel > 0 else float("inf"),
        margin_min_mm=float(run.margin[w].min()),
        margin_ok=float((run.margin[w] > 0).mean()),
        plan_margin_min_mm=float(run.plan_margin[w].min()),
        margin_err_mm=_max_abs_diff(run.plan_margin[w], run.margin[w]),
        contact_margin_ok=float((run.contact_margin[w] > 0).mean()),
        contact_agree=float((run.plan_contact[w] == run.contact[w]).mean()),
        saturation=float(run.saturated[w].mean()),
        rtf=run.rtf,
    )
    return out


def _max_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b|, infinite where exactly one of them is (no support at all)."""
    both = np.isfinite(a) & np.isfinite(b)
    if np.any(np.isfinite(a) != np.isfinite(b)):
        return math.inf
    return float(np.abs(a[both] - b[both]).max()) if both.any() else 0.0


@dataclass(frozen=True)
class Tolerances:
    """What counts as walking. The speed-ratio band is the issue's; docs/physics.md has
    0.83..1.06 for good gaits across 24 model variations, and 0.01..0.23 for broken ones. A
    low, wide robot does not fall over even in a broken gait: it sags (55-65 mm against >= 74
    for good gaits there), hence the height floor below the planned height."""

    speed_ratio: tuple[float, float] = (0.8, 1.15)
    max_tilt_deg: float = 10.0
    sag_mm: float = 6.0  # the body may sink this far below its planned standing height
    lateral_frac: float = 0.15  # lateral drift, of the distance walked
    yaw_drift_deg: float = 10.0  # heading change over the window of a straight walk
    turn_drift_mm: float = 30.0  # how far the centre of a turn in place may wander
    max_slip: float = 0.15  # foot slip, of the planned foot travel


TOLERANCES = Tolerances()


def failures(mt: dict[str, float], planned_height_mm: float, tol: Tolerances = TOLERANCES) -> list[str]:
    """Why a run does not count as walking (empty: it walks)."""
    out = []
    lo, hi = tol.speed_ratio
    if not lo <= mt["speed_ratio"] <= hi:
        out.append(f"speed ratio {mt['speed_ratio']:.2f} outside {lo}..{hi}")
    if mt["max_roll_deg"] > tol.max_tilt_deg or mt["max_pitch_deg"] > tol.max_tilt_deg:
        out.append(f"tilt roll {mt['max_roll_deg']:.1f} / pitch {mt['max_pitch_deg']:.1f} deg over {tol.max_tilt_deg} deg")
    if mt["min_height_mm"] < planned_height_mm - tol.sag_mm:
        out.append(f"body sagged to {mt['min_height_mm']:.1f} mm (planned {planned_height_mm:.1f} mm, "
                   f"at most {tol.sag_mm} mm lower)")
    if mt["other_contact"] > 0:
        out.append(f"something other than a foot touched the floor in {100 * mt['other_contact']:.1f}% of ticks")
    if not math.isnan(mt["lateral_mm"]):
        dist = abs(mt["achieved"]) * mt["window_s"]
        if abs(mt["lateral_mm"]) > tol.lateral_frac * max(dist, 1.0):
            out.append(f"lateral drift {mt['lateral_mm']:.0f} mm over {dist:.0f} mm walked (at most {tol.lateral_frac:.0%})")
        if abs(mt["yaw_drift_deg"]) > tol.yaw_drift_deg:
            out.append(f"heading drifted {mt['yaw_drift_deg']:.1f} deg (at most {tol.yaw_drift_deg} deg)")
    if not math.isnan(mt["drift_mm"]) and mt["drift_mm"] > tol.turn_drift_mm:
        out.append(f"the turn's centre wandered {mt['drift_mm']:.0f} mm (at most {tol.turn_drift_mm} mm)")
    if mt["slip"] > tol.max_slip:
        out.append(f"feet slipped {mt['slip']:.2f} of their travel (at most {tol.max_slip})")
    return out
