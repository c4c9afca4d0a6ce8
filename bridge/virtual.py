"""A virtual servo set: three hobby servos that follow their commanded pulses at the rated
speed, in the bridge's own process. It stands in for a microcontroller when there is no
hardware, and it does what the firmware does first: it keeps the pulses inside each servo's
range and ignores a command that is not three finite numbers.
"""

from __future__ import annotations

import math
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
        # the three servos as plain floats (400 commands a second); `pulse` and `target` are
        # their arrays. Nothing is driven before the first command.
        self._pulse: list[float] | None = None
        self._target: list[float] | None = None
        self._lo_f, self._hi_f = self.lo.tolist(), self.hi.tolist()
        self._rate_f = np.broadcast_to(self.rate, (3,)).tolist()
        self.acked_seq = -1
        self.rejected = 0
        self._t = clock()
        self._lock = threading.Lock()

    @property
    def pulse(self) -> np.ndarray | None:
        return None if self._pulse is None else np.array(self._pulse)

    @property
    def target(self) -> np.ndarray | None:
        return None if self._target is None else np.array(self._target)

    @classmethod
    def for_leg(cls, k) -> "VirtualServos":
        """Ranges and speed from a LegKinematics: each servo's pulse range, its rated speed in
        pulse microseconds per second."""
        js = k.servos.joints
        return cls([j.pulse_min_us for j in js], [j.pulse_max_us for j in js], k.model.spec.leg.slew_us_s())

    def command(self, pulse_us, seq: int) -> bool:
        if type(pulse_us) is tuple and len(pulse_us) == 3:  # a ServoCommand's pulses
            p = pulse_us
            ok = all(map(math.isfinite, p))
        else:
            a = np.asarray(pulse_us, dtype=float)
            ok = a.shape == (3,) and bool(np.isfinite(a).all())
            p = a.tolist() if ok else None
        if not ok:
            self.rejected += 1
            return False
        target = [min(max(v, lo), hi) for v, lo, hi in zip(p, self._lo_f, self._hi_f)]
        with self._lock:
            self._advance()
            self._target = target
            if self._pulse is None:
                self._pulse = list(target)  # a real servo jumps to its first command
            self.acked_seq = seq
        return True

    def relax(self) -> None:
        """The pulses stop, as the firmware's RELAX: nothing is driven and where the servos are
        is no longer known; the next command is a jump, as the first one."""
        with self._lock:
            self._pulse = self._target = None

    def _advance(self) -> None:
        now = self.clock()
        dt, self._t = now - self._t, now
        if self._pulse is not None and self._target is not None:  # `ramp`, on floats
            self._pulse = [x + min(max(t - x, -r * dt), r * dt) for x, t, r in zip(self._pulse, self._target, self._rate_f)]

    def ramp(self, dt_s) -> np.ndarray:
        """The pulses dt_s seconds on (a number, or an array (n, 1) for n times at once) if no new
        command comes: each moves toward its target at no more than its rate."""
        step = self.rate * dt_s
        pulse = self.pulse
        return pulse + np.minimum(np.maximum(self.target - pulse, -step), step)

    def driven(self) -> np.ndarray | None:
        """The pulses the servos are at now."""
        with self._lock:
            self._advance()
            return self.pulse

    def telemetry(self) -> dict:
        """The BridgeTelemetry fields this backend knows."""
        driven = self.driven()
        return dict(backend=self.name, acked_seq=self.acked_seq, pulse_us=tuple(map(float, driven if driven is not None else np.zeros(3))))

    def close(self) -> None:
        pass
