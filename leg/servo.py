"""Servo mapping: joint radians <-> servo degrees <-> pulse microseconds, per joint.

    servo_deg = direction * joint_deg + offset_deg + trim_deg
    pulse_us  = pulse_min_us + (servo_deg - servo_min_deg) * (pulse_max_us - pulse_min_us)
                                / (servo_max_deg - servo_min_deg)

The offsets and ranges come from the robot description; the trims from the leg's small
calibration file. The joint limits follow from the servo range (a servo cannot go past its
ends), narrowed where the description says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from core.description import DescriptionError, Table, load_toml

from .geometry import JOINTS


@dataclass(frozen=True)
class ServoJoint:
    name: str
    pin: int
    direction: float
    offset_deg: float
    servo_min_deg: float
    servo_max_deg: float
    pulse_min_us: float
    pulse_max_us: float
    limit_min_deg: float | None = None
    limit_max_deg: float | None = None
    trim_deg: float = 0.0

    @classmethod
    def from_table(cls, t: Table) -> "ServoJoint":
        direction = t.number("direction", 1.0)
        if direction not in (1.0, -1.0):
            raise DescriptionError(f"{t.where}: direction must be 1 or -1, got {direction}")
        j = cls(
            name=t.string("name"),
            pin=int(t.number("servo_pin")),
            direction=direction,
            offset_deg=t.number("offset_deg", 90.0),
            servo_min_deg=t.number("servo_min_deg", 0.0),
            servo_max_deg=t.number("servo_max_deg", 180.0),
            pulse_min_us=t.number("pulse_min_us", 500.0),
            pulse_max_us=t.number("pulse_max_us", 2500.0),
            limit_min_deg=t.number("limit_min_deg") if "limit_min_deg" in t else None,
            limit_max_deg=t.number("limit_max_deg") if "limit_max_deg" in t else None,
        )
        if not j.servo_min_deg < j.servo_max_deg:
            raise DescriptionError(f"{t.where}: servo_min_deg must be below servo_max_deg")
        if not 0 < j.pulse_min_us < j.pulse_max_us:
            raise DescriptionError(f"{t.where}: need 0 < pulse_min_us < pulse_max_us")
        lo, hi = j.joint_limits_deg()
        if not lo < hi:
            raise DescriptionError(f"{t.where}: the joint limits leave no range ({lo}..{hi} degrees)")
        return j

    def joint_limits_deg(self) -> tuple[float, float]:
        """Joint range in degrees: the servo range mapped back, intersected with the limits."""
        ends = sorted((s - self.offset_deg - self.trim_deg) / self.direction for s in (self.servo_min_deg, self.servo_max_deg))
        lo = ends[0] if self.limit_min_deg is None else max(ends[0], self.limit_min_deg)
        hi = ends[1] if self.limit_max_deg is None else min(ends[1], self.limit_max_deg)
        return lo, hi


@dataclass(frozen=True)
class ServoMap:
    """The three joints' mappings, applied to arrays (..., 3) at once."""

    joints: tuple[ServoJoint, ServoJoint, ServoJoint]

    @classmethod
    def from_table(cls, leg: Table, calibration: Path | None = None) -> "ServoMap":
        tables = leg.subs("joints")
        if [t.string("name") for t in tables] != list(JOINTS):
            raise DescriptionError(f"{leg.where}: needs [[leg.joints]] tables named t1, t2, t3 in that order")
        m = cls(tuple(ServoJoint.from_table(t) for t in tables))
        return m.with_trims(read_calibration(calibration)) if calibration is not None else m

    def with_trims(self, trims_deg: dict[str, float]) -> "ServoMap":
        return ServoMap(tuple(replace(j, trim_deg=trims_deg.get(j.name, 0.0)) for j in self.joints))

    def _col(self, attr: str) -> np.ndarray:
        return np.array([getattr(j, attr) for j in self.joints], dtype=float)

    @property
    def limits_rad(self) -> tuple[np.ndarray, np.ndarray]:
        lims = np.radians([j.joint_limits_deg() for j in self.joints])
        return lims[:, 0].copy(), lims[:, 1].copy()

    def servo_deg(self, q_rad) -> np.ndarray:
        """Servo command in degrees for joint angles in radians.

        >>> ServoMap.seed().servo_deg([math.pi / 2, 0.0, -math.pi / 2]).tolist()
        [180.0, 90.0, 0.0]
        """
        return self._col("direction") * np.degrees(q_rad) + self._col("offset_deg") + self._col("trim_deg")

    def joint_rad(self, servo_deg) -> np.ndarray:
        """Inverse of servo_deg."""
        s = np.asarray(servo_deg, dtype=float)
        return np.radians((s - self._col("offset_deg") - self._col("trim_deg")) / self._col("direction"))

    def pulse_us(self, servo_deg) -> np.ndarray:
        """Pulse width in microseconds for servo degrees; outside the servo range it raises."""
        s = np.asarray(servo_deg, dtype=float)
        lo, hi = self._col("servo_min_deg"), self._col("servo_max_deg")
        tol = 1e-9
        if not np.all((s >= lo - tol) & (s <= hi + tol)):
            raise ValueError(f"servo command {np.round(s, 3).tolist()} deg is outside the servo range {lo.tolist()}..{hi.tolist()} deg")
        plo, phi = self._col("pulse_min_us"), self._col("pulse_max_us")
        return plo + (np.clip(s, lo, hi) - lo) * (phi - plo) / (hi - lo)

    def servo_deg_from_pulse(self, pulse_us) -> np.ndarray:
        """Inverse of pulse_us (what a servo does with a pulse): pulses outside each servo's
        pulse range are clamped to it first, as the servo's own end stops do.

        >>> ServoMap.seed().servo_deg_from_pulse([2500.0, 1500.0, 400.0]).tolist()
        [180.0, 90.0, 0.0]
        """
        p = np.asarray(pulse_us, dtype=float)
        plo, phi = self._col("pulse_min_us"), self._col("pulse_max_us")
        lo, hi = self._col("servo_min_deg"), self._col("servo_max_deg")
        return lo + (np.clip(p, plo, phi) - plo) * (hi - lo) / (phi - plo)

    @property
    def us_per_deg(self) -> np.ndarray:
        """Pulse microseconds per servo degree, per joint (2000 us over 180 deg on the seed)."""
        return (self._col("pulse_max_us") - self._col("pulse_min_us")) / (self._col("servo_max_deg") - self._col("servo_min_deg"))

    def pulse_limits_us(self) -> tuple[np.ndarray, np.ndarray]:
        """The pulses (us) at each joint's limits, low and high (a reversed joint swaps them)."""
        lo, hi = self.limits_rad
        a, b = self.pulse_us(self.servo_deg(lo)), self.pulse_us(self.servo_deg(hi))
        return np.minimum(a, b), np.maximum(a, b)

    @staticmethod
    def seed() -> "ServoMap":
        j = [ServoJoint(n, p, 1.0, 90.0, 0.0, 180.0, 500.0, 2500.0) for n, p in zip(JOINTS, (5, 6, 3))]
        return ServoMap(tuple(j))


def read_calibration(path: Path) -> dict[str, float]:
    """Trims in degrees from a leg's calibration file; a missing file means no trim."""
    if not path.exists():
        return {}
    data = load_toml(path, "calibration file")
    trims = data.get("trim_deg", {})
    if not isinstance(trims, dict) or set(trims) - set(JOINTS):
        raise DescriptionError(f"calibration file {path}: 'trim_deg' must be a table with keys among t1, t2, t3")
    out = {}
    for k, v in trims.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > 45:
            raise DescriptionError(f"calibration file {path}: trim_deg.{k} must be a number within +-45 degrees, got {v!r}")
        out[k] = float(v)
    return out
