"""Single-leg motion: straight lines in Cartesian space, timed so that no servo is asked to
turn faster than its rated speed, every sample solved and checked.

The seed moved its arm by interpolating the three joint angles in 30 steps, so its tip swept
an arc between targets; `seed_joint_interpolation` reproduces that for comparison.

Timing: along the line (path length s), the speed is the smallest of the requested speed,
the speed at which the fastest joint reaches ``speed_margin`` times the rated servo speed
(from dq/ds measured on a fine sampling of the path), and the acceleration limit (a forward
and a backward pass, starting and ending at rest). The result is sampled at ``rate_hz``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .kinematics import LegKinematics, _fmt

_PATH_STEP_MM = 0.25  # fine sampling of the path for the speed limits
_START_TOL = 1e-6  # rad: the start pose solved back from its own tip (the stretched arm loses ~1e-8)


class MotionError(ValueError):
    """A motion that cannot be done: what was asked, where it fails and why."""


@dataclass
class Trajectory:
    """Timed samples: ``t_s`` (N,), joint ``angles`` (N, 3) rad, tip ``points`` (N, 3) mm
    (the tip where the angles put it, through forward kinematics). ``notes``: what the
    envelope changed on the way (clamped end points)."""

    t_s: np.ndarray
    angles: np.ndarray
    points: np.ndarray
    notes: list[str] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0]) if len(self.t_s) else 0.0

    def joint_speed(self) -> np.ndarray:
        """Mean joint speed over each sample interval, (N-1, 3) rad/s."""
        dt = np.diff(self.t_s)
        return np.diff(self.angles, axis=0) / np.where(dt > 0, dt, np.inf)[:, None]

    @staticmethod
    def concat(parts: list["Trajectory"]) -> "Trajectory":
        """One trajectory after the other (each part starts where the previous one ends)."""
        parts = [p for p in parts if len(p.t_s)]
        if not parts:
            return Trajectory(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))
        t, a, pts, notes = [parts[0].t_s], [parts[0].angles], [parts[0].points], list(parts[0].notes)
        end = parts[0].t_s[-1]
        for p in parts[1:]:
            t.append(p.t_s[1:] - p.t_s[0] + end)
            a.append(p.angles[1:])
            pts.append(p.points[1:])
            notes += p.notes
            end = t[-1][-1] if len(t[-1]) else end
        return Trajectory(np.concatenate(t), np.concatenate(a), np.concatenate(pts), notes)


def line_deviation(points, p0, p1) -> np.ndarray:
    """Distance (N,) mm of each point from the segment p0-p1."""
    points, p0, p1 = (np.asarray(v, dtype=float) for v in (points, p0, p1))
    d = p1 - p0
    n2 = float(d @ d)
    s = np.clip((points - p0) @ d / n2, 0.0, 1.0) if n2 > 0 else np.zeros(len(points))
    return np.linalg.norm(points - (p0 + s[:, None] * d), axis=-1)


def plan_line(k: LegKinematics, start_q, target, speed_mm_s: float, rate_hz: float = 50.0,
              accel_mm_s2: float | None = 2000.0, speed_margin: float = 0.95) -> Trajectory:
    """Move the tip from where ``start_q`` puts it to ``target`` on a straight line.

    Every sample is solved with the joint limits and the protection envelope, on the elbow
    branch of the start pose; the end target may be clamped by the envelope (reported in
    ``notes``), the path itself may not. Raises MotionError when the line cannot be
    followed: the message names the first point that fails and why.

    >>> k = LegKinematics()
    >>> tr = plan_line(k, k.home, (80.0, 10.0, -70.0), speed_mm_s=50.0, rate_hz=50.0)
    >>> round(tr.duration_s, 2), tr.points[-1].round(6).tolist()
    (0.5, [80.0, 10.0, -70.0])
    """
    for name, v in (("speed_mm_s", speed_mm_s), ("rate_hz", rate_hz)):
        if not (math.isfinite(v) and v > 0):
            raise MotionError(f"{name} must be a positive number, got {v}")
    if accel_mm_s2 is not None and not (math.isfinite(accel_mm_s2) and accel_mm_s2 > 0):
        raise MotionError(f"accel_mm_s2 must be a positive number or None, got {accel_mm_s2}")
    q0 = np.asarray(start_q, dtype=float)
    if q0.shape != (3,) or not np.all(np.isfinite(q0)):
        raise MotionError(f"start pose must be three finite joint angles (rad), got {start_q}")
    if not k.within_limits(q0):
        raise MotionError(f"start pose {np.degrees(q0).round(2).tolist()} deg is outside the joint limits")
    target = np.asarray(target, dtype=float)
    end = k.inverse(target, current=q0)
    if not end.ok:
        raise MotionError(f"cannot move to {_fmt(target)} mm: {end.reasons.item()}")
    notes = [end.notes.item()] if end.clamped else []
    p0, p1 = k.forward(q0), end.targets
    length = float(np.linalg.norm(p1 - p0))
    if length < 1e-9:
        return Trajectory(np.zeros(1), q0[None].copy(), p0[None].copy(), notes)

    # at least one sample inside the line: with an acceleration limit both ends are at rest, and
    # a line of one interval (under _PATH_STEP_MM) would have no speed anywhere on it
    n = max(3, int(math.ceil(length / _PATH_STEP_MM)) + 1)
    s = np.linspace(0.0, length, n)
    q = _solve_path(k, q0, p0, p1, s / length)
    if np.abs(q[0] - q0).max() > _START_TOL:
        # the checks solve the start's own tip to another pose: q0 is one they refuse (its links
        # cross the protection envelope) or another branch; the line's first sample would jump there
        raise MotionError(f"the start pose {np.degrees(q0).round(2).tolist()} deg is not the pose the leg's checks take for "
                          f"its tip {_fmt(p0)} mm (they take {np.degrees(q[0]).round(2).tolist()} deg: the start's links "
                          "cross the protection envelope); move the joints to an allowed pose first")

    margin = speed_margin
    for _ in range(6):
        t = _time_law(k, s, q, speed_mm_s, accel_mm_s2, margin)
        m = int(math.floor(t[-1] * rate_hz + 1e-9))
        ts = np.append(np.arange(m + 1) / rate_hz, t[-1]) if t[-1] * rate_hz - m > 1e-9 else np.arange(m + 1) / rate_hz
        ss = np.interp(ts, t, s)
        qs = _solve_path(k, q0, p0, p1, ss / length)
        tr = Trajectory(ts, qs, k.forward(qs), notes)
        if len(ts) < 2 or np.abs(tr.joint_speed()).max() <= k.rated_speed * (1 + 1e-9):
            return tr
        margin *= 0.9  # interpolation between the fine samples overshot; slow down a little
    raise MotionError("could not time the line under the rated servo speed")


def _solve_path(k: LegKinematics, q0, p0, p1, frac) -> np.ndarray:
    pts = p0 + frac[:, None] * (p1 - p0)
    r = k.inverse(pts, current=q0)
    bad = ~r.ok | r.clamped
    if bad.any():
        i = int(np.argmax(bad))
        why = r.notes[i] if r.ok[i] else str(r.reasons[i])
        raise MotionError(f"the straight line {_fmt(p0)} -> {_fmt(p1)} mm cannot be followed: at {_fmt(pts[i])} mm, {why}")
    branch = r.branch
    if np.any(branch != branch[0]):
        i = int(np.argmax(branch != branch[0]))
        raise MotionError(
            f"the straight line {_fmt(p0)} -> {_fmt(p1)} mm leaves the start pose's elbow branch at {_fmt(pts[i])} mm; "
            "go through an intermediate point"
        )
    return r.angles


def _time_law(k, s, q, speed, accel, margin) -> np.ndarray:
    """Time (N,) at each path sample under the speed, joint speed and accel limits."""
    ds = np.diff(s)
    dq_ds = np.abs(np.diff(q, axis=0)).max(axis=1) / ds  # rad per mm, per interval
    v_seg = np.minimum(speed, margin * k.rated_speed / np.maximum(dq_ds, 1e-12))
    v = np.empty(len(s))
    v[0], v[-1] = v_seg[0], v_seg[-1]
    v[1:-1] = np.minimum(v_seg[:-1], v_seg[1:])
    if accel is not None:
        v[0] = v[-1] = 0.0
        for i in range(1, len(s)):
            v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2 * accel * ds[i - 1]))
        for i in range(len(s) - 2, -1, -1):
            v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * accel * ds[i]))
    # a sample interval is no faster than its own limit, whatever its end speeds
    v_mid = np.minimum(0.5 * (v[:-1] + v[1:]), v_seg)
    return np.concatenate([[0.0], np.cumsum(ds / np.maximum(v_mid, 1e-9))])


def seed_joint_interpolation(k: LegKinematics, q0, q1, steps: int = 30, step_s: float = 0.05) -> Trajectory:
    """The seed firmware's move: joint angles interpolated linearly in ``steps`` steps,
    ``step_s`` apart. Its tip does not follow a straight line."""
    q0, q1 = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
    f = np.linspace(0.0, 1.0, steps + 1)[:, None]
    q = q0 + f * (q1 - q0)
    return Trajectory(np.arange(steps + 1) * step_s, q, k.forward(q))
