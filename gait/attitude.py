"""The body's attitude from its IMU: x-io's Fusion AHRS (the ``imufusion`` package: a C library,
the revised Madgwick filter with the gyro's offset tracked while the body is still, and the
accelerometer ignored while it disagrees with the estimate, as it does at each footfall) fed with
quadarm/imu, giving quadarm/attitude per sample.

The body frame is Fusion's NWU convention: x forward, y left, z up. Fusion takes degrees per
second and g; quadarm's messages carry rad/s and m/s^2, converted here and only here.
"""

from __future__ import annotations

import math
import threading

import imufusion
import numpy as np

from core import messages as m
from core.bus import Node
from core.spec import ImuSpec

STANDARD_GRAVITY = 9.80665
GAIN = 0.5  # Fusion's default: how much the accelerometer corrects the gyro
ACCEL_REJECTION_DEG = 10.0  # the accelerometer is ignored while it is this far from the estimate
REJECTION_TIMEOUT_S = 5.0  # ... for at most this long, then the estimate follows it again
GYRO_RANGE_DEG_S = 500.0  # the firmware's +-500 deg/s: a rate beyond it makes Fusion start again
STILL_DEG_S = 3.0  # the gyro's offset is learnt while every axis stays under this ...
STILL_S = 3.0  # ... for this long
# the accelerometer says which way is down only while it measures gravity's magnitude, within
# this: thrown, dropped or hopping (under it), shoved, landing or sliding to a stop on the floor
# (over it: a deceleration of more than 4.5 m/s^2 beside gravity), it is not given to the filter
# at all, which then turns with the gyro alone
ACCEL_GRAVITY_M_S2 = 1.0

# what the body's IMU cannot measure (`ImuCheck`); each must last this long to count, and the
# IMU is good again after BACK_S of plausible samples
ACCEL_RAIL_M_S2 = 0.99 * 4 * STANDARD_GRAVITY  # the firmware's +-4 g, at its rail
GYRO_RAIL_RAD_S = 0.99 * math.radians(GYRO_RANGE_DEG_S)
SATURATED_S = 0.2  # at a rail this long, with the other sensor saying the body is still
# what no chip measures: each of its axes is within the range, so the body's vector (the chip's
# turned) is at most sqrt(3) of it (1 % over: rounding)
ACCEL_MAX_M_S2 = 1.01 * math.sqrt(3) * 4 * STANDARD_GRAVITY
GYRO_MAX_RAD_S = 1.01 * math.sqrt(3) * math.radians(GYRO_RANGE_DEG_S)
REST_RAD_S = 0.05  # the body at rest: every gyro axis under this ...
STEADY_DEG = 2.0  # the body not turning: the acceleration's direction moves less than this a sample
GRAVITY_OFF_M_S2 = 2.0  # ... while the acceleration's magnitude is this far from gravity ...
GRAVITY_S = 0.5  # ... this long
BACK_S = 0.5


class AttitudeEstimator:
    """One filter, fed one `core.messages.Imu` at a time (``update``); only samples that are
    "ok" (and numbers, the rate within what the chip measures) move it. The time between samples
    comes from their firmware stamps (``sample_ms``), or is one period of the description's rate.
    When the samples broke off (one that moves nothing came, a stamp more than a few periods on,
    or back, or less than half a period on: the board restarted) the gyro did not see what the
    body did meanwhile: the filter starts again from the accelerometer (`restart`). (A restart
    whose stamps land within half a period of where the next read's would have is not told from
    that read.)"""

    def __init__(self, spec: ImuSpec):
        self.period_s = 1.0 / spec.rate_hz
        self.ahrs = imufusion.Ahrs()
        self.ahrs.set_settings(imufusion.AhrsSettings(
            sample_rate=float(spec.rate_hz), convention=imufusion.CONVENTION_NWU, gain=GAIN,
            gyroscope_range=GYRO_RANGE_DEG_S, acceleration_rejection=ACCEL_REJECTION_DEG, magnetic_rejection=0.0,
            rejection_timeout=REJECTION_TIMEOUT_S))
        self.bias = imufusion.Bias()
        self.bias.set_settings(imufusion.BiasSettings(sample_rate=float(spec.rate_hz), stationary_threshold=STILL_DEG_S,
                                                      stationary_period=STILL_S))
        self._last_ms: int | None = None
        self._broke = False  # the samples broke off since the last one that moved the filter
        self.samples = 0

    def _dt(self, sample_ms: int | None) -> tuple[float, bool]:
        """(the time since the last sample, whether the samples broke off before this one)"""
        dt, broke = self.period_s, False
        if sample_ms is not None and self._last_ms is not None:
            step = ((sample_ms - self._last_ms) & 0xFFFFFFFF) / 1e3
            # a sample or a few missed (the firmware stamps its reads, one period apart to the ms)
            if 0.5 * self.period_s <= step <= 10 * self.period_s:
                dt = step
            else:  # longer, back (wrapped), or sooner than any read: a gap, or a restart of the board
                broke = True
        self._last_ms = sample_ms
        return dt, broke

    def restart(self) -> None:
        """Start the filter again from the accelerometer (the gyro's offset stays learnt): after
        samples that moved nothing, the body may lie any way up; the filter, from the attitude it
        had, would take the accelerometer's disagreement for motion and ignore it for
        ``REJECTION_TIMEOUT_S``."""
        self.ahrs.restart()

    def update(self, imu: m.Imu) -> m.Attitude | None:
        if imu.status != "ok" or not all(map(math.isfinite, (*imu.accel, *imu.gyro))) or \
                math.hypot(*imu.gyro) > GYRO_MAX_RAD_S:
            # no measurement: a value that is not a number would stay in the gyro's learnt offset
            # for good, a rate far beyond the chip's turns Fusion's quaternion to NaN
            self._broke = True
            return None
        dt, broke = self._dt(imu.sample_ms)
        if (broke or self._broke) and self.samples:
            self.restart()
        self._broke = False
        gyro = self.bias.update(np.degrees(np.asarray(imu.gyro, dtype=float)))
        self.ahrs.set_sample_period(dt)
        accel = np.asarray(imu.accel, dtype=float)
        if abs(math.hypot(*imu.accel) - STANDARD_GRAVITY) > ACCEL_GRAVITY_M_S2:  # (hypot: no overflow)
            accel = np.zeros(3)  # Fusion skips a zero accelerometer: the gyro alone this sample
        self.ahrs.update_no_magnetometer(gyro, accel / STANDARD_GRAVITY)
        self.samples += 1
        q = self.ahrs.get_quaternion()
        roll, pitch, yaw = (math.radians(float(a)) for a in imufusion.quaternion_to_euler(q))
        zz = float(imufusion.quaternion_to_matrix(q)[2, 2])
        return m.Attitude(roll=roll, pitch=pitch, yaw=yaw, rate=tuple(float(math.radians(g)) for g in gyro),
                          tilt=math.acos(max(-1.0, min(1.0, zz))), sample_ms=imu.sample_ms,
                          starting=bool(self.ahrs.get_flags().startup),
                          accel_ignored=bool(self.ahrs.get_internal_states().accelerometer_ignored))


class HeadingHold:
    """The gyro closes the loop on yaw while walking: the heading the planner means to turn
    through (the yaw rate it walks, integrated from when the walk started) against the one the
    body turned through (the attitude's rates made a rate about the vertical, integrated: the
    filter's own yaw stays at zero through its start-up), the error through a PI (the
    description's ``heading_kp_per_s``, ``heading_ki_per_s2``) gives a correction of the yaw rate
    (at most ``heading_max_rad_s``; the planner's ``yaw_trim``). With no attitude (none yet,
    lost, not believable) or not walking it lets go, and starts again from zero."""

    def __init__(self, spec: ImuSpec):
        self.kp, self.ki, self.max = spec.heading_kp_per_s, spec.heading_ki_per_s2, spec.heading_max_rad_s
        self.on = False
        self.error = self.integral = self.trim = 0.0

    def update(self, att: m.Attitude | None, planned_rate: float, walking: bool, dt: float) -> float:
        """The yaw-rate correction (rad/s) for the next tick, after a tick of dt at planned_rate."""
        if att is None or not walking or self.kp <= 0:
            self.on, self.error, self.integral, self.trim = False, 0.0, 0.0, 0.0
            return 0.0
        if self.on:
            _, q, r = att.rate
            turned = (math.sin(att.roll) * q + math.cos(att.roll) * r) / max(math.cos(att.pitch), 0.1)  # d(yaw)/dt
            self.error += (planned_rate - turned) * dt
        self.on = True
        bound = self.max / self.ki if self.ki > 0 else 0.0
        self.integral = min(max(self.integral + self.error * dt, -bound), bound)
        self.trim = min(max(self.kp * self.error + self.ki * self.integral, -self.max), self.max)
        return self.trim


class BodyLevel:
    """A level body on a slope: the body's measured roll and pitch from what is wanted (the
    commanded pose while standing, level otherwise), integrated at the description's
    ``level_per_s``, give a roll and pitch of the body against the ground (at most
    ``level_max_deg``; the planner's ``level``, applied as a body pose is: rate-limited, and
    every foot still goes through the leg nodes' checks). ``reaches(roll, pitch)``: whether the
    legs reach with that level (`gait.planner.Planner.reaches`); one they do not is not taken
    (the level stays, or, if it no longer reaches either, shrinks). With no attitude or halted
    it goes back to none. ``bound`` (roll, pitch): the most the planner's stance is planned for
    (`gait.planner.Planner.level_bound`; the level does not wind up beyond it).

    It integrates while the robot stands still (``active``: every foot down) and, ``walking``
    steadily on a slope's stance (a ``bound``), at ``WALK_GAIN`` of that rate: a stepping body's
    attitude swings with its steps, and the slower integral averages the swing out, so a walk
    started before the body was level goes on levelling as far as the walking stance allows.
    Otherwise (``holding``: stepping in place to a new stance, starting or stopping, walking on
    level ground) it keeps the level it has.

    ``ground`` is the ground's roll and pitch against level: the measured attitude less the
    body's against the ground (``body``, the planner's), measured standing still (every rate
    under ``GROUND_STILL_RAD_S``), low-passed
    over ``GROUND_S`` and rounded to whole ``GROUND_STEP_DEG`` (changed only once the estimate
    has settled, within ``GROUND_SETTLED_DEG`` of the raw one, and is more than
    ``GROUND_HYSTERESIS`` of a step from it), at most ``level_max_deg``: the planner's
    ``ground``, for which it plans its stance (`gait.planner.Planner.stance_for`)."""

    GROUND_S = 0.1
    GROUND_STEP_DEG = 1.0
    GROUND_HYSTERESIS = 0.75
    GROUND_SETTLED_DEG = 0.3
    GROUND_STILL_RAD_S = 0.05
    WALK_GAIN = 1.0 / 3.0  # walking, the level integrates at this share of level_per_s

    def __init__(self, spec: ImuSpec):
        self.k, self.max = spec.level_per_s, math.radians(spec.level_max_deg)
        self.level = (0.0, 0.0)
        self.ground = (0.0, 0.0)
        self._ground_f: tuple[float, float] | None = None

    def _ground_step(self, att: m.Attitude, body: tuple[float, float], dt: float) -> None:
        if max(abs(v) for v in att.rate) > self.GROUND_STILL_RAD_S:  # a body still swinging from its steps
            return
        now = (att.roll - body[0], att.pitch - body[1])
        f = self._ground_f or now
        a = min(1.0, dt / self.GROUND_S)
        self._ground_f = f = tuple(v + a * (x - v) for v, x in zip(f, now))
        if max(abs(x - v) for x, v in zip(now, f)) > math.radians(self.GROUND_SETTLED_DEG):
            return
        step = math.radians(self.GROUND_STEP_DEG)
        self.ground = tuple(
            min(max(round(x / step) * step, -self.max), self.max) if abs(x - g) > self.GROUND_HYSTERESIS * step else g
            for x, g in zip(f, self.ground))

    def update(self, att: m.Attitude | None, wanted: tuple[float, float], active: bool, dt: float,
               reaches=None, body: tuple[float, float] | None = None, holding: bool = False,
               bound: tuple[float, float] | None = None, walking: bool = False) -> tuple[float, float]:
        if att is None or not (active or holding) or self.k <= 0:
            self.level, self.ground, self._ground_f = (0.0, 0.0), (0.0, 0.0), None
            return self.level
        if not (active or (walking and bound is not None)):
            # (stepping in place to a new stance, or walking on level ground: a push's tilt is no
            # ground to level the body against)
            return self.level
        if active and body is not None:  # (the ground is measured standing still only)
            self._ground_step(att, body, dt)
        k = self.k if active else self.k * self.WALK_GAIN
        top = (self.max, self.max) if bound is None else tuple(min(self.max, b) for b in bound)
        new = tuple(min(max(v - k * (a - w) * dt, -b), b)
                    for v, a, w, b in zip(self.level, (att.roll, att.pitch), wanted, top))
        if reaches is not None and not reaches(*new):
            new = self.level if reaches(*self.level) else tuple(0.9 * v for v in self.level)
        self.level = new
        return self.level


def body_control(planner, st, att: m.Attitude | None, hold: HeadingHold, leveller: BodyLevel,
                 pose: tuple[float, float], dt: float) -> tuple[float, tuple[float, float], tuple[float, float]]:
    """The planner's ``yaw_trim``, ``level`` and ``ground`` for its next tick, after a tick of dt
    that left it at st (a `gait.planner.PlannerState`), from the attitude (None: none fresh).
    The heading is held while walking; the body levelled standing still, and more slowly
    walking, as far as the planner's stance for the ground leaves the feet their reach, towards
    pose (roll, pitch: the commanded stand pose)."""
    walking = not st.paused and not st.halted and st.leg_move is None and not st.restep  # (not stepping in place)
    standing = st.paused and not st.swings and not st.halted and st.leg_move is None
    trim = hold.update(att, float(st.vel[2]), walking, dt)
    r, p, y = st.rpy.tolist()
    r0, p0 = r - leveller.level[0], p - leveller.level[1]  # the body's pose without the level
    bound = planner.level_bound(st)
    level = leveller.update(att, pose, standing, dt,
                            reaches=lambda lr, lp: planner.reaches(st, (r0 + lr, p0 + lp, y)), bound=bound,
                            body=(r, p), holding=not st.halted and st.leg_move is None,
                            walking=walking and bound is not None and planner.steady(st))
    return trim, level, leveller.ground


class ImuCheck:
    """Whether the IMU's "ok" samples are believable, one sample at a time (``update`` returns
    why not, or None): at once, a value that is not a number or one beyond what the chip
    measures (``ACCEL_MAX_M_S2``, ``GYRO_MAX_RAD_S``: a frame no firmware sent); an axis at the
    firmware's range for ``SATURATED_S`` while the other sensor says the body is still (the
    accelerometer at its rail with the gyro at rest; the gyro at its rail while the acceleration
    is gravity's and does not turn: a body shoved, thrown or tumbling saturates a real chip, and
    that is motion, not a failed sensor), every value exactly repeated for the description's ``stuck_s`` (a real chip's
    noise never repeats six values; 0: not checked), or, at rest, an acceleration that is not
    gravity's 9.81 m/s^2 (within ``GRAVITY_OFF_M_S2``) for ``GRAVITY_S``. Once bad, it stays bad
    until ``BACK_S`` of samples with none of these."""

    def __init__(self, spec: ImuSpec, stuck_s: float | None = None):
        hz = spec.rate_hz
        self._n = {"saturated": math.ceil(SATURATED_S * hz), "gravity": math.ceil(GRAVITY_S * hz),
                   "stuck": math.ceil((spec.stuck_s if stuck_s is None else stuck_s) * hz)}
        self._back_n = math.ceil(BACK_S * hz)
        self._runs = dict.fromkeys(self._n, 0)
        self._good = 0
        self._prev: tuple | None = None
        self._prev_accel: np.ndarray | None = None
        self.bad: str | None = None  # why the IMU is not believed now

    def _now(self, imu: m.Imu) -> tuple[bool, str | None]:
        """(whether this sample is implausible, and why the IMU is bad now if it counts)"""
        vals = (*imu.accel, *imu.gyro)
        if not all(map(math.isfinite, vals)):
            return True, f"a sample that is not a number ({', '.join(f'{v:g}' for v in vals)})"
        if math.hypot(*imu.accel) > ACCEL_MAX_M_S2 or math.hypot(*imu.gyro) > GYRO_MAX_RAD_S:
            return True, f"a sample beyond what the chip measures ({', '.join(f'{v:g}' for v in vals)})"
        a, g = np.asarray(imu.accel, dtype=float), np.asarray(imu.gyro, dtype=float)
        norm, at_rest = float(np.linalg.norm(a)), bool((np.abs(g) < REST_RAD_S).all())
        prev, self._prev_accel = self._prev_accel, a
        steady = abs(norm - STANDARD_GRAVITY) <= GRAVITY_OFF_M_S2 and prev is not None and \
            float(a @ prev) >= math.cos(math.radians(STEADY_DEG)) * norm * float(np.linalg.norm(prev))
        runs = {"saturated": bool(((np.abs(a) >= ACCEL_RAIL_M_S2).any() and at_rest) or ((np.abs(g) >= GYRO_RAIL_RAD_S).any() and steady)),
                "stuck": self._prev == vals and self._n["stuck"] > 0,
                "gravity": at_rest and abs(norm - STANDARD_GRAVITY) > GRAVITY_OFF_M_S2}
        self._prev = vals
        words = {"saturated": "at the end of its range", "stuck": "repeating the same values",
                 "gravity": f"at rest, measuring {float(np.linalg.norm(a)):.1f} m/s^2 instead of gravity's 9.8"}
        found = None
        for kind, now in runs.items():
            self._runs[kind] = self._runs[kind] + 1 if now else 0
            if now and self._runs[kind] >= self._n[kind] and found is None:
                found = words[kind]
        return any(runs.values()), found

    def update(self, imu: m.Imu) -> str | None:
        now, reason = self._now(imu)
        if reason is not None:
            self.bad, self._good = reason, 0
        elif self.bad is not None:
            self._good = 0 if now else self._good + 1
            if self._good >= self._back_n:
                self.bad = None
        return self.bad


def believed_attitude(check: ImuCheck, estimator: AttitudeEstimator, imu: m.Imu) -> m.Attitude | None:
    """One sample through the check into the filter: the attitude it gives, or None while the
    IMU is not believed. When it is believed again, the filter starts again from the
    accelerometer."""
    if imu.status != "ok":
        return estimator.update(imu)  # None: it moves nothing (the filter hears that the samples broke off)
    was = check.bad
    if check.update(imu) is not None:
        return None
    if was is not None:
        estimator.restart()  # the body may have turned any way meanwhile
    return estimator.update(imu)


class AttitudeNode(Node):
    """Subscribes quadarm/imu, publishes quadarm/attitude for each sample that moves the filter;
    ``last`` is the newest. Samples `ImuCheck` does not believe move nothing: the node says
    ``imu_bad`` on quadarm/events (once, with why) and publishes no attitude until they are
    believable again, when it says ``imu_back`` and the filter starts again from the
    accelerometer: a robot that fell meanwhile is ``fallen`` as soon as it is believed (the
    planner, hearing no attitude, walks open loop meanwhile). ``stuck_s``: the repeated-values check's time (default the description's;
    0 for a simulated chip that measures without noise)."""

    def __init__(self, session, spec: ImuSpec, stuck_s: float | None = None):
        super().__init__(session, "attitude")
        self.estimator = AttitudeEstimator(spec)
        self.check = ImuCheck(spec, stuck_s)
        self.last: m.Attitude | None = None
        self._lock = threading.Lock()
        self.declare(m.ATTITUDE.key)
        # direct: a sample is a few tens of microseconds of filter; in the thread that delivers it, a
        # fall reaches the planner (whose attitude handler is direct too) with no thread hand-off
        self.subscribe(m.IMU, self._on_imu, direct=True)

    def _on_imu(self, key: str, msg: m.Imu) -> None:
        with self._lock:
            was = self.check.bad
            att = believed_attitude(self.check, self.estimator, msg)
            bad = self.check.bad
            if att is not None:
                self.last = self.publish(m.ATTITUDE.key, att)
        if bad is not None and was is None:
            self.event("imu_bad", f"the IMU on the {msg.leg} board is not believable: {bad}; walking without it", "error",
                       leg=msg.leg, reason=bad)
        elif bad is None and was is not None:
            self.event("imu_back", f"the IMU on the {msg.leg} board is believable again", leg=msg.leg)
