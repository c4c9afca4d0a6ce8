"""A virtual servo set: three hobby servos that follow their commanded pulses at the rated
speed, in the bridge's own process. It stands in for a microcontroller when there is no
hardware, and it does what the firmware does first: it keeps the pulses inside each servo's
range and ignores a command that is not three finite numbers.
"""

from __future__ import annotations

import threading
import time

import numpy as np


class VirtualServos:
    """Pulse widths (us) that move toward their targets no faster than ``rate_us_s``."""

    name = "virtual"

    def __init__(self, pulse_min_us, pulse_max_us, rate_us_s, clock=time.monotonic):
        self.lo = np.asarray(pulse_min_us, dtype=float)
        self.hi = np.asarray(pulse_max_us, dtype=float)
        self.rate = np.asarray(rate_us_s, dtype=float)
        self.clock = clock
        self.pulse: np.ndarray | None = None  # nothing driven before the first command
        self.target: np.ndarray | None = None
        self.acked_seq = -1
        self.rejected = 0
        self._t = clock()
        self._lock = threading.Lock()

    @classmethod
    def for_leg(cls, k) -> "VirtualServos":
        """Ranges and speed from a LegKinematics: each servo's pulse range, its rated speed in
        pulse microseconds per second."""
        js = k.servos.joints
        return cls([j.pulse_min_us for j in js], [j.pulse_max_us for j in js], k.model.spec.leg.slew_us_s())

    def command(self, pulse_us, seq: int) -> bool:
        p = np.asarray(pulse_us, dtype=float)
        if p.shape != (3,) or not np.isfinite(p).all():
            self.rejected += 1
            return False
        with self._lock:
            self._advance()
            # (ufuncs, not np.clip: the same numbers at a fraction of the cost, 400 times a second)
            self.target = np.minimum(np.maximum(p, self.lo), self.hi)
            if self.pulse is None:
                self.pulse = self.target.copy()  # a real servo jumps to its first command
            self.acked_seq = seq
        return True

    def _advance(self) -> None:
        now = self.clock()
        dt, self._t = now - self._t, now
        if self.pulse is not None and self.target is not None:
            self.pulse = self.ramp(dt)

    def ramp(self, dt_s) -> np.ndarray:
        """The pulses dt_s seconds on (a number, or an array (n, 1) for n times at once) if no new
        command comes: each moves toward its target at no more than its rate."""
        step = self.rate * dt_s
        return self.pulse + np.minimum(np.maximum(self.target - self.pulse, -step), step)

    def driven(self) -> np.ndarray | None:
        """The pulses the servos are at now."""
        with self._lock:
            self._advance()
            return None if self.pulse is None else self.pulse.copy()

    def telemetry(self) -> dict:
        """The BridgeTelemetry fields this backend knows."""
        driven = self.driven()
        return dict(backend=self.name, acked_seq=self.acked_seq, pulse_us=tuple(map(float, driven if driven is not None else np.zeros(3))))

    def close(self) -> None:
        pass
