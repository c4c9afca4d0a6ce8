"""The bridge node: one per leg. It takes that leg's servo commands from the bus, hands them
to its servos (a backend: `bridge.virtual.VirtualServos` here; a microcontroller over a serial
line later) and publishes telemetry. It measures the pipeline latency of every command: from
the planner's stamp on the targets to the command's arrival here.
"""

from __future__ import annotations

import threading

import numpy as np

from quadarm import messages as m
from quadarm.bus import Node

from .virtual import VirtualServos

TELEMETRY_PERIOD_NS = 50_000_000  # 20 Hz


class BridgeNode(Node):
    def __init__(self, session, robot, leg: str, backend=None):
        super().__init__(session, f"bridge/{leg}")
        self.leg = leg
        self.backend = backend if backend is not None else VirtualServos.for_leg(robot.legs[leg])
        self.latency_ns: list[int] = []  # targets stamp -> arrival here, one per command
        self.received = 0
        self.last_targets_seq = -1
        self._last_telemetry = 0
        self._lock = threading.Lock()
        self.telemetry_key = m.BRIDGE_TELEMETRY.of(leg)
        self.subscribe(m.LEG_SERVO, self._on_servo, key=m.LEG_SERVO.of(leg))

    def _on_servo(self, key: str, msg: m.ServoCommand) -> None:
        arrived = m.now_ns()
        if msg.leg != self.leg:
            self.event("malformed", f"servo command for leg {msg.leg} on {key}: ignored", "warning")
            return
        with self._lock:
            self.received += 1
            if msg.targets_stamp_ns:
                self.latency_ns.append(arrived - msg.targets_stamp_ns)
            self.last_targets_seq = msg.targets_seq
            self.backend.command(msg.pulse_us, msg.seq)
            if arrived - self._last_telemetry >= TELEMETRY_PERIOD_NS:
                self._last_telemetry = arrived
                driven = self.backend.driven()
                self.publish(self.telemetry_key, m.BridgeTelemetry(
                    leg=self.leg, backend=self.backend.name, acked_seq=self.backend.acked_seq,
                    pulse_us=tuple(map(float, driven if driven is not None else np.zeros(3)))))
