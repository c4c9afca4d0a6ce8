"""The body's IMU as the bridge of the leg whose board has the chip reads it: it asks the
firmware for its newest MPU-6050 sample ``rate_hz`` times a second (IMU_REQ, one at a time, so
the servo commands on the same line always get their turn), turns it into the body frame with
the chip's rotation from the robot description (``[imu]``) and publishes it on ``quadarm/imu``.

The firmware reads the chip only after IMU_SETUP (address, rate); a board that answers "off"
(it was reset, or just connected) is set up again. A fresh sample (its count moved on) is
published as it comes; while the chip is not "ok" (missing, a failing bus, or the line to the
board down: "lost") one message says so every ``STATUS_PERIOD_S``, and the change is an event:
``imu_lost`` when the samples stop (or the chip is not there from the start), ``imu_back`` when
they come again.
"""

from __future__ import annotations

import threading
import time

from core import messages as m
from core.spec import ImuSpec

from . import protocol as p

STATUS_PERIOD_S = 0.1  # how often a chip that is not ok says so


def to_body(rows, v) -> tuple[float, float, float]:
    """rows @ v for a 3x3 rotation given as rows (`core.spec.ImuSpec.rotation_rows`).

    >>> to_body(ImuSpec(leg="fl", rpy_deg=(180, 0, 0)).rotation_rows(), (0.0, 0.0, 9.81))[2]
    -9.81
    """
    return tuple(r[0] * v[0] + r[1] * v[1] + r[2] * v[2] for r in rows)


def body_sample(spec: ImuSpec, leg: str, frame: p.Imu) -> m.Imu:
    """The quadarm/imu message of an IMU frame: SI units, the body's axes."""
    rows = spec.rotation_rows()
    try:
        status = p.ImuState(frame.state).name.lower()
    except ValueError:  # a state this protocol does not have: no sample to trust
        status = "bus_error"
    return m.Imu(leg=leg, status=status, accel=to_body(rows, frame.accel_m_s2), gyro=to_body(rows, frame.gyro_rad_s),
                 sample_ms=frame.t_ms, count=frame.count)


class ImuReader:
    """Polls the IMU over a SerialLink (its ``submit``/``request`` and ``connected``) and
    publishes through a node. ``published`` counts fresh samples, ``missed`` the samples the
    firmware read that no poll saw (a gap in the count), ``refused`` IMU_SETUPs it refused."""

    def __init__(self, node, link, spec: ImuSpec, leg: str):
        self.node, self.link, self.spec, self.leg = node, link, spec, leg
        self.period_s = 1.0 / spec.rate_hz
        self.key = m.IMU.key
        node.declare(self.key)
        self.published = 0
        self.missed = 0
        self.refused = 0
        self.status = "starting"
        self.last: m.Imu | None = None
        self._count: int | None = None
        self._said_at = 0.0
        self._lost_said = False  # imu_lost was said: imu_back is due when samples come again
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"imu {leg}", daemon=True)

    def start(self) -> "ImuReader":
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def _setup(self) -> bool:
        reply = self.link.request(p.ImuSetup(self.spec.address, self.spec.rate_hz))
        if isinstance(reply, p.Status) and reply.last_error == 0:
            self._count = None
            return True
        self.refused += 1
        self.node.event("imu_refused", f"the {self.leg} board refused IMU_SETUP address 0x{self.spec.address:02x} "
                        f"{self.spec.rate_hz} Hz ({getattr(reply, 'error_name', reply)})", "error", leg=self.leg)
        return False

    def _run(self) -> None:
        due = time.monotonic()
        setup = True
        while not self._stop.wait(max(0.0, due - time.monotonic())):
            now = time.monotonic()
            due = max(due + self.period_s, now)  # late: the next poll a period from now, no burst to catch up
            if not self.link.connected.is_set():
                setup = True
                self._not_ok(m.Imu(leg=self.leg, status="lost", accel=self._held("accel"), gyro=self._held("gyro")), now)
                continue
            try:
                if setup:
                    if not self._setup():
                        self._stop.wait(1.0)
                        continue
                    setup = False
                frame = self.link.request(p.ImuReq())
            except Exception:  # no reply (a timeout, a lost line): the link reports and reconnects
                continue
            if not isinstance(frame, p.Imu):
                continue
            if frame.state == p.ImuState.OFF:
                setup = True  # the board was reset: it forgot its IMU_SETUP
                continue
            msg = body_sample(self.spec, self.leg, frame)
            if msg.status == "ok":
                self._fresh(msg, frame.count)
            else:
                self._not_ok(msg, now)

    def _held(self, field: str) -> tuple[float, float, float]:
        return getattr(self.last, field) if self.last is not None else (0.0, 0.0, 0.0)

    def _fresh(self, msg: m.Imu, count: int) -> None:
        if self._count is not None and count == self._count:
            return  # the sample this poll already had
        if self._count is not None:
            self.missed += (count - self._count - 1) % 65536
        self._count = count
        if self._lost_said:
            self._lost_said = False
            self.node.event("imu_back", f"the IMU on the {self.leg} board answers again", leg=self.leg)
        self.status = "ok"
        self.last = msg
        self.node.publish(self.key, msg)
        self.published += 1

    def _not_ok(self, msg: m.Imu, now: float) -> None:
        changed = msg.status != self.status
        # said once until the samples come again (a chip missing, then the line down, is one
        # loss); the line down before a sample ever came is the link's to say (serial_no_answer)
        if changed and not self._lost_said and msg.status != "starting" and (msg.status != "lost" or self.last is not None):
            self._lost_said = True
            self.node.event("imu_lost", f"the IMU on the {self.leg} board is {msg.status.replace('_', ' ')}: no samples",
                            "warning", leg=self.leg, status=msg.status)
        if changed or now - self._said_at >= STATUS_PERIOD_S:
            self._said_at = now
            self.status = msg.status
            self.node.publish(self.key, msg)
