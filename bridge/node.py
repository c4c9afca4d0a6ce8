"""The bridge node: one per leg. It takes that leg's servo commands from the bus, hands them
to its servos (a backend: `bridge.virtual.VirtualServos` by default, or a microcontroller over
a serial line, `bridge.serial_link.SerialLink`) and publishes telemetry at 10 Hz, also while no
command comes (a silent bus is when a person wants to see the servos hold and relax). It
measures the pipeline latency of every command: from the planner's stamp on the targets to the
command's arrival here. The node owns its backend: closing the node closes it.

While its leg node is alive but sends nothing (an estop, or a leg that lost the planner and
holds), it sends the last command again every quarter of the firmware's ``hold_ms``, so that a
robot that is powered and safe never goes limp on the firmware's silence timeouts. When the leg
node goes (its liveliness token), it says so (``leg_lost``) and stops: nothing checks that leg's
commands any more, so the firmware holds for ``hold_ms`` and relaxes after ``relax_ms``. It
forgets that node's last command: a command that comes while the leg node is gone is not sent,
and when a leg node comes back the bridge sends nothing until that node's first command (the
old one was checked by a node that is gone, for servos that may have relaxed since).

On quadarm/relax (a fallen robot: the planner sends it) the servos go limp (the firmware's RELAX,
or the backend's ``relax``) and no servo command is driven or fed again until the relax is
lifted.

The bridge of the leg whose board carries the body's IMU (the description's ``[imu]``) also
reads it over its serial line and publishes ``quadarm/imu`` (`bridge.imu.ImuReader`).
"""

from __future__ import annotations

import math
import threading
import time

from core import messages as m
from core.bus import Node

from .imu import ImuReader
from .virtual import VirtualServos

TELEMETRY_PERIOD_NS = 100_000_000  # 10 Hz: what a person or a plot needs; more would be a tenth of the bus's messages


class LatencyHistogram:
    """Latencies (ns) in memory that does not grow with the run: a count per bin, the bins 1 %
    wide from 1 us to 100 s (a latency outside that counts in the first or the last), so a
    percentile is right to within 1 %; the count, the maximum and the last are exact. (A list
    of every sample grew by 8 bytes and an object per command: 1.5 MB a minute for a walk.)"""

    LO_NS = 1_000.0
    STEP = 1.01
    BINS = int(math.log(1e11 / LO_NS) / math.log(STEP)) + 1

    def __init__(self):
        self.counts = [0] * self.BINS
        self.n = 0
        self.max_ns: int | None = None
        self.last_ns: int | None = None

    _INV_LOG_STEP = 1.0 / math.log(STEP)

    def add(self, ns: int) -> None:
        i = int(math.log(ns / self.LO_NS) * self._INV_LOG_STEP) if ns > self.LO_NS else 0
        self.counts[min(i, self.BINS - 1)] += 1
        self.n += 1
        self.last_ns = ns
        if self.max_ns is None or ns > self.max_ns:
            self.max_ns = ns

    @classmethod
    def merged(cls, hists) -> "LatencyHistogram":
        out = cls()
        for h in hists:
            out.counts = [a + b for a, b in zip(out.counts, h.counts)]
            out.n += h.n
            if h.max_ns is not None and (out.max_ns is None or h.max_ns > out.max_ns):
                out.max_ns = h.max_ns
        return out

    def percentile_ns(self, q: float) -> float:
        """The q-th percentile (0..100): the middle of the bin it falls in."""
        if not self.n:
            return math.nan
        rank, seen = q / 100.0 * self.n, 0
        for i, c in enumerate(self.counts):
            seen += c
            if c and seen >= rank:
                return min(self.LO_NS * self.STEP ** (i + 0.5), float(self.max_ns))
        return float(self.max_ns)

    def stats(self) -> dict[str, float]:
        """p50, p99, max (ms) and n, as the walk's summary says them ({}: no sample)."""
        if not self.n:
            return {}
        return {"p50": self.percentile_ns(50) / 1e6, "p99": self.percentile_ns(99) / 1e6, "max": self.max_ns / 1e6,
                "n": float(self.n)}


class BridgeNode(Node):
    def __init__(self, session, robot, leg: str, backend=None, clock: bool = True):
        """``clock=False``: no telemetry thread of its own; a `TelemetryClock` of the process's
        bridges calls `telemetry_tick` for it."""
        super().__init__(session, f"bridge/{leg}")
        self.leg = leg
        self.backend = backend if backend is not None else VirtualServos.for_leg(robot.legs[leg])
        if hasattr(self.backend, "on_event"):  # the link's connects, losses and refusals go on quadarm/events too
            also = self.backend.on_event  # (which tells a person, when there is one: the node's log would say it twice)
            self.backend.on_event = self.event if also is None else (lambda *a: (self.publish_event(*a), also(*a)))
        self.latency = LatencyHistogram()  # targets stamp -> arrival here, of every command
        self.received = 0
        self.refused = 0  # commands the backend would not take (not three finite pulses)
        self.last_targets_seq = -1
        self.last_telemetry: m.BridgeTelemetry | None = None
        self.feed_s = robot.spec.firmware.hold_ms / 4e3
        self.fed = 0  # commands sent again to keep the firmware fed
        self.stale = 0  # commands that came while the leg node was gone: not sent
        self.leg_alive: bool | None = None  # the leg node's liveliness (None: not heard of)
        self.relaxed = False  # quadarm/relax: limp, and commands are dropped (counted in held_off)
        self.held_off = 0
        self._last: tuple[tuple, int, float] | None = None  # pulses, seq, when sent
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.telemetry_key = m.BRIDGE_TELEMETRY.of(leg)
        self.declare(self.telemetry_key)
        # direct: a command goes to the servos in the thread that delivers it (in the leg
        # node's own put when both share a process), never through a thread hand-off
        self.subscribe(m.LEG_SERVO, self._on_servo, key=m.LEG_SERVO.of(leg), direct=True)
        self.on_liveliness(m.ALIVE.format(node=f"leg/{leg}"), self._on_leg_alive)
        self.subscribe(m.RELAX, self._on_relax, direct=True)
        self._ticker = None
        if clock:
            self._ticker = threading.Thread(target=self._telemetry_loop, name=f"bridge-telemetry {leg}", daemon=True)
            self._ticker.start()
        imu = robot.spec.imu
        self.imu = ImuReader(self, self.backend, imu, leg).start() \
            if imu is not None and imu.leg == leg and hasattr(self.backend, "submit") else None

    def _on_servo(self, key: str, msg: m.ServoCommand) -> None:
        arrived = m.now_ns()
        if msg.leg != self.leg:
            self.event("malformed", f"servo command for leg {msg.leg} on {key}: ignored", "warning")
            return
        with self._lock:
            if self.leg_alive is False:  # no leg node checks this command (a late one from a node that is gone)
                self.stale += 1
                return
            self.received += 1
            if self.relaxed:
                self.held_off += 1
                return
            if msg.targets_stamp_ns:
                self.latency.add(arrived - msg.targets_stamp_ns)
            self.last_targets_seq = msg.targets_seq
            if not self.backend.command(msg.pulse_us, msg.seq):
                self.refused += 1
            else:
                self._last = (msg.pulse_us, msg.seq, time.monotonic())

    def _on_relax(self, key: str, msg: m.Relax) -> None:
        with self._lock:
            was, self.relaxed = self.relaxed, msg.relax
            if msg.relax and not was:
                self._last = None  # nothing to feed: the firmware must stay relaxed
                if hasattr(self.backend, "relax"):  # a microcontroller's link: RELAX, no command waiting after it
                    self.backend.relax()

    def _on_leg_alive(self, key: str, alive: bool) -> None:
        if self._stop.is_set():
            return
        with self._lock:
            was, self.leg_alive = self.leg_alive, alive
            if not alive:
                self._last = None  # nothing to feed until the leg node's next command
        if was and not alive:
            self.event("leg_lost", f"leg node {self.leg} is gone: its servos get no more commands (the firmware holds, "
                       "then relaxes)", "error", leg=self.leg)
        elif was is False and alive:
            self.event("leg_back", f"leg node {self.leg} is back", leg=self.leg)

    def feed(self, now: float) -> bool:
        """Send the last command again if nothing came for feed_s and the leg node is alive."""
        with self._lock:
            if self._last is None or not self.leg_alive or now - self._last[2] < self.feed_s:
                return False
            pulses, seq, _ = self._last
            self._last = (pulses, seq, now)
            self.fed += 1
            return self.backend.command(pulses, seq)

    def publish_telemetry(self) -> m.BridgeTelemetry:
        t = m.BridgeTelemetry(leg=self.leg, **self.backend.telemetry())
        self.last_telemetry = t
        self.publish(self.telemetry_key, t)
        return t

    def _telemetry_loop(self) -> None:
        while not self._stop.wait(TELEMETRY_PERIOD_NS / 1e9):
            self.telemetry_tick()

    def telemetry_tick(self) -> None:
        """One period of the telemetry clock: feed the servos if they need it, publish the telemetry."""
        if self._stop.is_set():
            return
        try:
            self.feed(time.monotonic())
            self.publish_telemetry()
        except Exception as e:  # a closing session: the node is going away
            if not self._stop.is_set():
                self.event("telemetry_failed", f"bridge {self.leg}: telemetry not published: {e}", "warning")

    def stop(self) -> None:
        """Stop feeding the servos and watching the leg node (a launcher shutting the robot
        down); close() follows."""
        self._stop.set()

    def close(self) -> None:
        self._stop.set()
        if self.imu is not None:
            self.imu.close()
        if self._ticker is not None and self._ticker.is_alive():
            self._ticker.join(timeout=1.0)
        super().close()
        self.backend.close()


class TelemetryClock:
    """One telemetry clock for the bridges of one process (made with ``clock=False``): one
    thread wakes every period and runs each bridge's `telemetry_tick`, where a thread per bridge
    was four wake-ups, each contending with the planner's tick for the interpreter."""

    def __init__(self, bridges):
        self.bridges = list(bridges)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bridge-telemetry", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(TELEMETRY_PERIOD_NS / 1e9):
            for b in self.bridges:
                b.telemetry_tick()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=1.0)
