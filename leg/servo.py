"""Servo mapping: joint radians <-> servo degrees <-> pulse microseconds, per joint.

    servo_deg = direction * joint_deg + offset_deg + trim_deg
    pulse_us  = pulse_min_us + (servo_deg - servo_min_deg) * (pulse_max_us - pulse_min_us)
                                / (servo_max_deg - servo_min_deg)

The offsets and ranges are the robot specification's joints (`core.spec.JointSpec`); the trims
come from the leg's small calibration file. The joint limits follow from the servo range (a
servo cannot go past its ends), narrowed where the description says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from core.spec import JOINTS, JointSpec


@dataclass(frozen=True)
class ServoMap:
    """The three joints' mappings, applied to arrays (..., 3) at once. ``trims_deg``: each
    joint's calibration trim."""

    joints: tuple[JointSpec, JointSpec, JointSpec]
    trims_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def with_trims(self, trims_deg: dict[str, float]) -> "ServoMap":
        return ServoMap(self.joints, tuple(float(trims_deg.get(j.name, 0.0)) for j in self.joints))

    def _col(self, attr: str) -> np.ndarray:
        return np.array([getattr(j, attr) for j in self.joints], dtype=float)

    @property
    def limits_rad(self) -> tuple[np.ndarray, np.ndarray]:
        lims = np.radians([j.joint_limits_deg(t) for j, t in zip(self.joints, self.trims_deg)])
        return lims[:, 0].copy(), lims[:, 1].copy()

    def servo_deg(self, q_rad) -> np.ndarray:
        """Servo command in degrees for joint angles in radians.

        >>> ServoMap.seed().servo_deg([np.pi / 2, 0.0, -np.pi / 2]).tolist()
        [180.0, 90.0, 0.0]
        """
        return self._col("direction") * np.degrees(q_rad) + self._col("offset_deg") + np.array(self.trims_deg)

    def joint_rad(self, servo_deg) -> np.ndarray:
        """Inverse of servo_deg."""
        s = np.asarray(servo_deg, dtype=float)
        return np.radians((s - self._col("offset_deg") - np.array(self.trims_deg)) / self._col("direction"))

    def pulse_us(self, servo_deg) -> np.ndarray:
        """Pulse width in microseconds for servo degrees; outside the servo range it raises."""
        s = np.asarray(servo_deg, dtype=float)
        lo, hi = self._col("servo_min_deg"), self._col("servo_max_deg")
        tol = 1e-9
        if not np.all((s >= lo - tol) & (s <= hi + tol)):
            raise ValueError(f"servo command {np.round(s, 3).tolist()} deg is outside the servo range {lo.tolist()}..{hi.tolist()} deg")
        plo, phi = self._col("pulse_min_us"), self._col("pulse_max_us")
        return plo + (np.clip(s, lo, hi) - lo) * (phi - plo) / (hi - lo)

    @cached_property
    def _floats(self) -> tuple[tuple[float, ...], ...]:
        """Per joint as plain floats (the map is frozen): direction, offset, trim, servo range, pulse range."""
        return tuple((float(j.direction), float(j.offset_deg), float(t), float(j.servo_min_deg), float(j.servo_max_deg),
                      float(j.pulse_min_us), float(j.pulse_max_us)) for j, t in zip(self.joints, self.trims_deg))

    def command_one(self, q_rad) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Scalar fast path of `servo_deg` then `pulse_us` for one pose (3 joint angles, rad):
        (servo degrees, pulse microseconds) as 3-tuples of floats; outside the servo range it
        raises, as `pulse_us` does."""
        servo, pulse = [], []
        for q, (d, off, trim, lo, hi, plo, phi) in zip(q_rad, self._floats):
            s = d * math.degrees(q) + off + trim
            if not (lo - 1e-9 <= s <= hi + 1e-9):
                self.pulse_us(self.servo_deg(q_rad))  # raises the ValueError that says which and why
            servo.append(s)
            pulse.append(plo + (min(hi, max(lo, s)) - lo) * (phi - plo) / (hi - lo))
        return tuple(servo), tuple(pulse)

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

    def pulse_limits_us(self) -> tuple[np.ndarray, np.ndarray]:
        """The pulses (us) at each joint's limits, low and high (a reversed joint swaps them)."""
        lo, hi = self.limits_rad
        a, b = self.pulse_us(self.servo_deg(lo)), self.pulse_us(self.servo_deg(hi))
        return np.minimum(a, b), np.maximum(a, b)

    @staticmethod
    def seed() -> "ServoMap":
        """The seed arm's servos: the spec's default joint on pins 5, 6, 3."""
        return ServoMap(tuple(JointSpec(name=n, pin=p) for n, p in zip(JOINTS, (5, 6, 3))))
