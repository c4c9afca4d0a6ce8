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


class AttitudeEstimator:
    """One filter, fed one `core.messages.Imu` at a time (``update``); only samples that are
    "ok" move it. The time between samples comes from their firmware stamps (``sample_ms``), or
    is one period of the description's rate."""

    def __init__(self, spec: ImuSpec):
        self.period_s = 1.0 / spec.rate_hz
        self.ahrs = imufusion.Ahrs()
        self.ahrs.set_settings(imufusion.AhrsSettings(
            sample_rate=float(spec.rate_hz), convention=imufusion.CONVENTION_NWU, gain=GAIN,
            gyroscope_range=GYRO_RANGE_DEG_S, acceleration_rejection=ACCEL_REJECTION_DEG, magnetic_rejection=0.0,
            rejection_timeout=REJECTION_TIMEOUT_S * spec.rate_hz))
        self.bias = imufusion.Bias()
        self.bias.set_settings(imufusion.BiasSettings(sample_rate=float(spec.rate_hz), stationary_threshold=STILL_DEG_S,
                                                      stationary_period=STILL_S))
        self._last_ms: int | None = None
        self.samples = 0

    def _dt(self, sample_ms: int | None) -> float:
        dt = self.period_s
        if sample_ms is not None and self._last_ms is not None:
            step = ((sample_ms - self._last_ms) & 0xFFFFFFFF) / 1e3
            if 0 < step <= 10 * self.period_s:  # a sample or a few missed; longer: a restart of the board
                dt = step
        self._last_ms = sample_ms
        return dt

    def update(self, imu: m.Imu) -> m.Attitude | None:
        if imu.status != "ok":
            return None
        gyro = self.bias.update(np.degrees(np.asarray(imu.gyro, dtype=float)))
        self.ahrs.set_sample_period(self._dt(imu.sample_ms))
        self.ahrs.update_no_magnetometer(gyro, np.asarray(imu.accel, dtype=float) / STANDARD_GRAVITY)
        self.samples += 1
        q = self.ahrs.get_quaternion()
        roll, pitch, yaw = (math.radians(float(a)) for a in imufusion.quaternion_to_euler(q))
        zz = float(imufusion.quaternion_to_matrix(q)[2, 2])
        return m.Attitude(roll=roll, pitch=pitch, yaw=yaw, rate=tuple(float(math.radians(g)) for g in gyro),
                          tilt=math.acos(max(-1.0, min(1.0, zz))), sample_ms=imu.sample_ms,
                          starting=bool(self.ahrs.get_flags().startup),
                          accel_ignored=bool(self.ahrs.get_internal_states().accelerometer_ignored))


class AttitudeNode(Node):
    """Subscribes quadarm/imu, publishes quadarm/attitude for each sample that moves the filter;
    ``last`` is the newest."""

    def __init__(self, session, spec: ImuSpec):
        super().__init__(session, "attitude")
        self.estimator = AttitudeEstimator(spec)
        self.last: m.Attitude | None = None
        self._lock = threading.Lock()
        self.declare(m.ATTITUDE.key)
        # direct: a sample is a few tens of microseconds of filter; in the thread that delivers it, a
        # fall reaches the planner (whose attitude handler is direct too) with no thread hand-off
        self.subscribe(m.IMU, self._on_imu, direct=True)

    def _on_imu(self, key: str, msg: m.Imu) -> None:
        with self._lock:
            att = self.estimator.update(msg)
            if att is not None:
                self.last = self.publish(m.ATTITUDE.key, att)
