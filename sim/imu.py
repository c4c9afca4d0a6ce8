"""The body's IMU in the physics world: MuJoCo's accelerometer and gyro on the body's ``imu``
site (placed and turned as the robot description's ``[imu]`` says, so they measure in the chip's
axes), made into the IMU frames the firmware would send (`bridge.protocol.Imu`): the
description's bias and noise added (a seeded generator: the same seed, the same samples),
quantized to the firmware's ranges (+-4 g, +-500 deg/s) and saturating at them. The world's
node turns them into ``quadarm/imu`` with the bridge's own conversion (`bridge.imu.body_sample`),
so a sample from the physics world and one from a chip on a board take the same path.
"""

from __future__ import annotations

import math

import numpy as np

from bridge import protocol as p
from core.spec import ImuSpec


def counts(v: np.ndarray, per_unit: float) -> tuple[int, int, int]:
    """Chip counts of three values at per_unit counts per unit, rounded, saturating at int16."""
    return tuple(int(c) for c in np.clip(np.rint(np.asarray(v) * per_unit), -32768, 32767))


class SimulatedChip:
    """Frames of an MPU-6050 from what the sensors measure (chip axes, SI units)."""

    def __init__(self, spec: ImuSpec, seed: int = 0):
        self.spec = spec
        self.rng = np.random.default_rng(seed)
        self.count = 0

    def measure(self, accel_m_s2, gyro_rad_s) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
        """One sample's accelerometer and gyro counts at the firmware's ranges: the true values
        with the description's bias and a draw of its noise. The one place both simulated chips
        (this one's frames, and simavr's MPU-6050 fed by `sim.mcu`) get their noise from."""
        s = self.spec
        a = np.asarray(accel_m_s2, dtype=float) + s.accel_bias_m_s2 + self.rng.normal(0.0, s.accel_noise_m_s2, 3)
        g = np.asarray(gyro_rad_s, dtype=float) + s.gyro_bias_rad_s + self.rng.normal(0.0, s.gyro_noise_rad_s, 3)
        return counts(a, p.ACCEL_LSB_PER_G / p.STANDARD_GRAVITY), counts(g, p.GYRO_LSB_PER_DEG_S * 180 / math.pi)

    def frame(self, accel_m_s2, gyro_rad_s, t_s: float) -> p.Imu:
        a, g = self.measure(accel_m_s2, gyro_rad_s)
        self.count = (self.count + 1) & 0xFFFF
        return p.Imu(a, g, int(round(t_s * 1e3)) & 0xFFFFFFFF, self.count, p.ImuState.OK)
