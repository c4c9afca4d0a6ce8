"""A bridge backend that drives one leg's microcontroller over a serial line, speaking the leg
protocol (`bridge/protocol.py`). Any pyserial URL: a device (`/dev/ttyUSB0`), a pty (the
simulator's `/dev/pts/N`), `socket://host:port`, `rfc2217://host:port`; the same code path
for all.

Two threads per connection: the writer (this link's own thread: connect, handshake, then
send) and a reader that never stops reading (a host that writes without reading deadlocks a
pty). ``command()`` only puts the newest pulses in a one-slot mailbox (latest wins), so a bus
callback never waits on the line. At most ``window`` (3) frames are in flight; the MCU answers
every frame, in order, so a reply is matched to the oldest frame with its seq.

On connect: HELLO (the protocol version and the servo pins must match, or the link refuses
with the reason and stops), then CONFIGURE with the limits and slew rate derived from the
robot description, before any SET_PULSES. A lost port (unplugged, closed, a dead socket, or
too many unanswered frames in a row) is reported and reopened, with a new handshake, until
the link is closed. A STATUS without the CONFIGURED flag (the MCU was reset) is configured
again.
"""

from __future__ import annotations

import collections
import math
import os
import threading
import time
from concurrent import futures
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Callable

import numpy as np
import serial

from core.spec import BAUD_RATES, BridgeSpec, FirmwareSpec, RobotSpec

from . import protocol as p

MAX_SILENT_TIMEOUTS = 5  # unanswered frames in a row that make the link reconnect


def port_problem(url: str) -> str | None:
    """Why the serial device at url cannot be opened now, one of PORT_PROBLEMS, or None: a
    device that is there, or a URL (socket://, rfc2217://, loop://) that only opening tells. It
    only looks: opening an Arduino's port resets the board."""
    if "://" in url:
        return None
    if not os.path.exists(url):
        return "no such device"
    if not os.access(url, os.R_OK | os.W_OK):
        return "permission denied"
    return None


# what each of port_problem's answers means, and what to do
PORT_PROBLEMS = {
    "no such device": "the board unplugged, or a udev rule that does not match it: ls -l /dev/quadarm-* /dev/ttyUSB* /dev/ttyACM*",
    "permission denied": "the user is not in the dialout group: sudo usermod -aG dialout $USER, then log in again",
}


def _why(e: OSError) -> str:
    """An OSError's reason once: pyserial's SerialException repeats the errno inside its text."""
    return os.strerror(e.errno) if isinstance(e.errno, int) and e.errno > 0 else str(e)


class LinkError(RuntimeError):
    """The far end is not a leg this bridge can drive (protocol, pins, configuration)."""


class Disconnected(ConnectionError):
    """The frame was not answered: the port went away before its reply."""


@dataclass(frozen=True)
class LinkSettings:
    """The serial line and the silence timeouts; the defaults are the robot specification's."""

    baud: int = BridgeSpec.baud
    hold_ms: int = FirmwareSpec.hold_ms
    relax_ms: int = FirmwareSpec.relax_ms
    reply_timeout_s: float = BridgeSpec.reply_timeout_ms / 1e3
    reconnect_s: float = BridgeSpec.reconnect_ms / 1e3
    window: int = 3  # frames in flight: PROTOCOL.md allows 4 unanswered (the MCU buffers 64 bytes)

    @classmethod
    def from_spec(cls, spec: RobotSpec) -> "LinkSettings":
        """The line of a robot's ``[bridge]`` table and the silence timeouts of its ``[firmware]``
        table (the same numbers firmware/gen_config.py compiles into the firmware)."""
        b, f = spec.bridge, spec.firmware
        return cls(baud=b.baud, hold_ms=f.hold_ms, relax_ms=f.relax_ms,
                   reply_timeout_s=b.reply_timeout_ms / 1e3, reconnect_s=b.reconnect_ms / 1e3)


def leg_configure(k, settings: LinkSettings) -> p.Configure:
    """CONFIGURE for a leg (a LegKinematics): each joint's limits as pulses (rounded outwards
    to the microsecond, so that a command at a limit, rounded, still fits), its rated speed as
    the firmware's slew rate (`core.spec.LegSpec.firmware_slew_us_s`), the silence timeouts of
    the settings.

    >>> from leg import LegKinematics
    >>> c = leg_configure(LegKinematics(), LinkSettings())
    >>> c.min_us, c.max_us, c.slew_us_s, c.hold_ms, c.relax_ms
    ((500, 500, 500), (2500, 2500, 2500), (6667, 6667, 6667), 500, 2000)
    """
    lo, hi = k.servos.pulse_limits_us()
    cfg = p.Configure(tuple(int(math.floor(v + 1e-6)) for v in lo), tuple(int(math.ceil(v - 1e-6)) for v in hi),
                      k.model.spec.leg.firmware_slew_us_s(), settings.hold_ms, settings.relax_ms)
    return cfg.check()


@dataclass
class _Pending:
    seq: int
    msg: p.Payload
    future: Future
    sent: float
    bus_seq: int | None = None  # a SET_PULSES from command(): the ServoCommand seq it carries


class SerialLink:
    """The serial backend of a BridgeNode (``name``, ``command``, ``driven``, ``acked_seq``,
    ``telemetry``, ``close``), and a request/reply client (``request``) for the CLI and tests."""

    name = "serial"

    def __init__(self, url: str, configure: p.Configure, pins: tuple[int, int, int] | None = None,
                 settings: LinkSettings | None = None, on_event: Callable[..., None] | None = None,
                 open_port: Callable[..., serial.SerialBase] = serial.serial_for_url):
        self.url = url
        self.configure = configure
        self.pins = pins
        self.settings = settings or LinkSettings()
        self.on_event = on_event  # on_event(kind, message, level)
        self._open_port = open_port
        self.decoder = p.Decoder()
        self.hello: p.HelloReply | None = None
        self.status: p.Status | None = None
        self.acked_seq = -1
        self.rejected = 0  # commands refused here (not three finite numbers that fit) or by the MCU
        self.timeouts = 0
        self.reconnects = 0  # connections made again after the first
        self.connects = 0
        self._said = ""
        self.unexpected = 0  # replies with no frame waiting for them, or of the wrong type
        self.rtt_s: collections.deque[float] = collections.deque(maxlen=2000)
        self.error: str | None = None  # why the link gave up (a refusing MCU, a URL that is none)
        self.problem: str = ""  # the last reason it is not connected (a port that does not open, a lost line)
        self.connected = threading.Event()
        self._cv = threading.Condition()
        self._latest: tuple[p.SetPulses, int] | None = None
        self._queue: collections.deque[_Pending] = collections.deque()
        self._inflight: collections.deque[_Pending] = collections.deque()
        self._seq = 0
        self._silent_timeouts = 0
        self._reconfigure = False
        self._stop = threading.Event()
        self._read_error = ""
        self._thread = threading.Thread(target=self._run, name=f"serial-link {url}", daemon=True)

    @classmethod
    def for_leg(cls, url: str, robot, leg: str, **kw) -> "SerialLink":
        """A link for one leg of a Robot: its CONFIGURE and pins from the description."""
        settings = kw.pop("settings", None) or LinkSettings.from_spec(robot.spec)
        return cls.for_kinematics(url, robot.legs[leg], settings, **kw)

    @classmethod
    def for_kinematics(cls, url: str, k, settings: LinkSettings, **kw) -> "SerialLink":
        """A link for a LegKinematics: CONFIGURE from its limits and speed, its servo pins."""
        return cls(url, leg_configure(k, settings), tuple(j.pin for j in k.servos.joints), settings, **kw)

    # -- lifecycle -------------------------------------------------------------------------

    def start(self) -> "SerialLink":
        self._thread.start()
        return self

    def wait_connected(self, timeout: float) -> bool:
        """True once the handshake is done; raises LinkError if the link gave up."""
        end = time.monotonic() + timeout
        while not self.connected.wait(0.05):
            if self.error is not None:
                raise LinkError(self.error)
            if time.monotonic() >= end:
                return False
        return True

    def close(self) -> None:
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    # -- the backend interface -------------------------------------------------------------

    def command(self, pulse_us, seq: int) -> bool:
        """Send these pulses as soon as the line allows; a newer command replaces one not yet
        sent. Never blocks. False (and counted) for pulses that cannot be sent."""
        try:
            msg = p.SetPulses.from_us(np.asarray(pulse_us, dtype=float).reshape(-1))
        except (p.ProtocolError, ValueError):
            self.rejected += 1
            return False
        with self._cv:
            self._latest = (msg, seq)
            self._cv.notify()
        return True

    def relax(self) -> Future:
        """The firmware's RELAX, before any frame waiting, and the command in the mailbox dropped:
        sent after the RELAX, that SET_PULSES would drive the servos again. Its future gets the reply."""
        fut: Future = Future()
        with self._cv:
            self._latest = None
            self._queue.append(_Pending(-1, p.Relax(), fut, 0.0))
            self._cv.notify()
        return fut

    def driven(self) -> np.ndarray | None:
        """The widths the MCU said it drives (its last STATUS); None before any, when relaxed, or
        while the line is down (what it drives then is not known)."""
        s = self.status
        if s is None or not s.flags & p.Flags.DRIVING or not self.connected.is_set():
            return None
        return np.array(s.pulse_us, dtype=float)

    @property
    def rtt_ms(self) -> float | None:
        """Median round trip of the last 20 frames, write to reply, in ms."""
        r = list(self.rtt_s)[-20:]
        return float(np.median(r)) * 1e3 if r else None

    def telemetry(self) -> dict:
        """The BridgeTelemetry fields: counters of both ends (the MCU's are since its reset)."""
        s = self.status
        driven = self.driven()
        return dict(backend=self.name, acked_seq=self.acked_seq,
                    pulse_us=tuple(map(float, driven if driven is not None else np.zeros(3))),
                    rtt_ms=self.rtt_ms, crc_errors=self.decoder.crc_errors + (s.crc_errors if s else 0),
                    frame_errors=self.decoder.frame_errors + (s.frame_errors if s else 0),
                    timeouts=self.timeouts, reconnects=self.reconnects, rejected=self.rejected + (s.rejected if s else 0),
                    connected=self.connected.is_set(), flags=list(s.flag_names) if s and self.connected.is_set() else [])

    # -- requests --------------------------------------------------------------------------

    def submit(self, msg: p.Payload) -> Future:
        """Queue one frame (in order, before any pending command); the future gets its reply,
        or TimeoutError / Disconnected."""
        fut: Future = Future()
        with self._cv:
            self._queue.append(_Pending(-1, msg, fut, 0.0))
            self._cv.notify()
        return fut

    def request(self, msg: p.Payload, timeout: float | None = None) -> p.Payload:
        return self.submit(msg).result(timeout if timeout is not None else self.settings.reply_timeout_s * 10 + 1.0)

    # -- the writer ------------------------------------------------------------------------

    def _event(self, kind: str, message: str, level: str = "info") -> None:
        if self.on_event is not None:
            try:
                self.on_event(kind, message, level)
            except Exception:
                pass

    def _say_once(self, kind: str, message: str) -> None:
        """A problem that repeats at every retry is said once, until the link is up again."""
        if self._said != kind:
            self._said = kind
            self._event(kind, message, "warning")

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                port = self._open_port(self.url, baudrate=BAUD_RATES[0], timeout=0.05, write_timeout=1.0)
            except ValueError as e:  # not a URL pyserial knows: waiting will not help
                self.error = f"{self.url} is not a serial port URL pyserial can open: {e}"
                self._event("serial_refused", self.error, "error")
                return
            except (serial.SerialException, OSError) as e:
                self.problem = f"cannot open {self.url}: {_why(e)}"
                self._say_once("serial_unavailable", f"{self.problem}; trying again every {self.settings.reconnect_s:g} s")
                self._stop.wait(self.settings.reconnect_s)
                continue
            was_up = self.connects
            try:
                self._session(port)
            except LinkError as e:
                self.error = str(e)
                self._event("serial_refused", f"{self.url}: {e}", "error")
                self._stop.set()
            except (serial.SerialException, OSError, Disconnected, TimeoutError) as e:
                self.problem = f"{self.url}: {e}"
                if self._stop.is_set():
                    pass
                elif self.connects > was_up:  # it was up: a loss, always said
                    self._said = ""
                    self._event("serial_lost", f"{self.problem}; reconnecting", "warning")
                else:
                    self._say_once("serial_no_answer", f"{self.url}: no leg firmware answers ({e}); trying again every "
                                   f"{self.settings.reconnect_s:g} s")
            finally:
                self.connected.clear()
                try:
                    port.close()
                except Exception:
                    pass
                self._fail_all(Disconnected(f"{self.url} was disconnected"))
            if not self._stop.is_set():
                self._stop.wait(self.settings.reconnect_s)

    def _session(self, port) -> None:
        dead = threading.Event()
        reader = threading.Thread(target=self._read, args=(port, dead), name=f"serial-read {self.url}", daemon=True)
        reader.start()
        try:
            self._handshake(port, dead)
            self.connects += 1
            self.reconnects = self.connects - 1
            self._said = ""
            self.connected.set()
            h = self.hello
            self._event("serial_connected", f"{self.url}: leg firmware {h.firmware}, protocol {h.protocol}, pins "
                        f"{'/'.join(map(str, h.pins))}, configured {self.configure.text()}")
            while not self._stop.is_set():
                if dead.is_set():
                    raise Disconnected(f"the port closed ({self._read_error or 'end of file'})")
                if self._silent_timeouts >= MAX_SILENT_TIMEOUTS:
                    raise Disconnected(f"{self._silent_timeouts} frames in a row unanswered")
                if self._reconfigure:
                    self._reconfigure = False
                    self._event("serial_reset", f"{self.url}: the MCU lost its configuration (reset?): configuring again", "warning")
                    self._expect(self._exchange(port, dead, self.configure), p.Status, "CONFIGURE")
                item = self._next(dead)
                if item is not None:
                    self._write(port, item)
        finally:
            dead.set()
            reader.join(timeout=1.0)

    def _next(self, dead: threading.Event) -> _Pending | None:
        """The next frame to send, once the window has room; expires unanswered frames."""
        with self._cv:
            while not self._stop.is_set():
                self._expire()
                if len(self._inflight) < self.settings.window:
                    if self._queue:
                        return self._queue.popleft()
                    if self._latest is not None:
                        msg, bus_seq = self._latest
                        self._latest = None
                        return _Pending(-1, msg, Future(), 0.0, bus_seq)
                if self._reconfigure or self._silent_timeouts >= MAX_SILENT_TIMEOUTS or dead.is_set():
                    return None
                self._cv.wait(0.01)
        return None

    def _expire(self) -> None:
        now = time.monotonic()
        while self._inflight and now - self._inflight[0].sent > self.settings.reply_timeout_s:
            lost = self._inflight.popleft()
            self.timeouts += 1
            self._silent_timeouts += 1
            lost.future.set_exception(TimeoutError(f"no reply to {type(lost.msg).__name__} seq {lost.seq} in "
                                                   f"{self.settings.reply_timeout_s * 1e3:.0f} ms"))

    def _write(self, port, item: _Pending) -> None:
        with self._cv:
            item.seq = self._seq
            self._seq = (self._seq + 1) & 0xFFFF
            item.sent = time.monotonic()
            self._inflight.append(item)
        port.write(p.encode(item.msg, item.seq))

    def _exchange(self, port, dead: threading.Event, msg: p.Payload, tries: int = 1) -> p.Payload:
        """Send one frame now and wait for its reply (the handshake, before commands flow)."""
        for attempt in range(tries):
            item = _Pending(-1, msg, Future(), 0.0)
            self._write(port, item)
            while not item.future.done():
                if dead.is_set():
                    raise Disconnected(f"the port closed ({self._read_error or 'end of file'})")
                with self._cv:
                    self._expire()
                futures.wait([item.future], timeout=0.005)
            try:
                return item.future.result()
            except TimeoutError:
                if attempt == tries - 1:
                    raise
        raise AssertionError("unreachable")

    @staticmethod
    def _expect(reply, type_, what: str):
        if not isinstance(reply, type_):
            raise Disconnected(f"{what} was answered with {type(reply).__name__}")
        return reply

    def _handshake(self, port, dead: threading.Event) -> None:
        # the first bytes after opening can be lost (seen in simavr): a 0x00 ends whatever
        # half frame the MCU holds, and HELLO is tried a few times
        port.write(b"\x00")
        with self._cv:
            self._silent_timeouts = 0
        h = self._hello(port, dead)
        if h.protocol != p.PROTOCOL_VERSION:
            raise LinkError(f"the MCU speaks leg protocol {h.protocol} (firmware {h.firmware}); this bridge speaks "
                            f"{p.PROTOCOL_VERSION}: flash the firmware of this quadarm version (make -C firmware)")
        if h.n_servos != 3 or (self.pins is not None and tuple(h.pins) != tuple(self.pins)):
            raise LinkError(f"the MCU drives {h.n_servos} servos on pins {'/'.join(map(str, h.pins))}; the robot description "
                            f"has 3 on pins {'/'.join(map(str, self.pins or ()))}: fix the description or the firmware's config.h")
        self.hello = h
        st = self._expect(self._exchange(port, dead, self.configure), p.Status, "CONFIGURE")
        if st.last_error:
            raise LinkError(f"the MCU refused CONFIGURE {self.configure.text()}: {st.error_name}")
        self._reconfigure = False
        if port.baudrate != self.settings.baud:
            st = self._expect(self._exchange(port, dead, p.SetBaud(self.settings.baud)), p.Status, "SET_BAUD")
            if st.last_error:
                raise LinkError(f"the MCU refused SET_BAUD {self.settings.baud}: {st.error_name}")
            port.baudrate = self.settings.baud  # the MCU switches once its reply has left
            self._expect(self._exchange(port, dead, p.Ping(), tries=3), p.Pong, "PING")

    def _hello(self, port, dead: threading.Event) -> p.HelloReply:
        """HELLO at the reset rate; a few tries, and at the fast rate too, for an MCU that kept
        the rate of an earlier connection."""
        rates = [BAUD_RATES[0]] + ([self.settings.baud] if self.settings.baud != BAUD_RATES[0] else [])
        for attempt in range(6):
            rate = rates[attempt % len(rates)]
            if port.baudrate != rate:
                port.baudrate = rate
                port.write(b"\x00")
            try:
                return self._expect(self._exchange(port, dead, p.Hello()), p.HelloReply, "HELLO")
            except TimeoutError:
                if attempt == 5:
                    raise
        raise AssertionError("unreachable")

    # -- the reader ------------------------------------------------------------------------

    def _read(self, port, dead: threading.Event) -> None:
        self._read_error = ""
        try:
            while not dead.is_set():
                data = port.read(max(1, port.in_waiting))
                if data:
                    for f in self.decoder.feed(data):
                        self._on_frame(f)
        except Exception as e:  # a closed or vanished port: the writer reconnects
            self._read_error = str(e)
        finally:
            dead.set()
            with self._cv:
                self._cv.notify_all()

    def _on_frame(self, f: p.Frame) -> None:
        now = time.monotonic()
        with self._cv:
            item = None
            # a seq no frame in flight has is a late reply to one that expired: it says nothing
            # about the frames sent after it
            if any(x.seq == f.seq for x in self._inflight):
                while self._inflight:
                    head = self._inflight.popleft()
                    if head.seq == f.seq:
                        item = head
                        break
                    self.timeouts += 1  # the MCU answers in order: an older frame's reply is lost
                    head.future.set_exception(TimeoutError(f"no reply to {type(head.msg).__name__} seq {head.seq}"))
            if item is None or p.REPLY_TO.get(item.msg.TYPE) != f.type:
                self.unexpected += 1
                if item is not None:
                    item.future.set_exception(Disconnected(f"{type(item.msg).__name__} answered with type 0x{f.type:02x}"))
                return
            self._silent_timeouts = 0
            msg = f.message
            self.rtt_s.append(now - item.sent)
            if isinstance(msg, p.Status):
                self.status = msg
                if not msg.last_error and item.bus_seq is not None:
                    self.acked_seq = item.bus_seq
                if not msg.flags & p.Flags.CONFIGURED and not isinstance(item.msg, p.Configure) and self.connected.is_set():
                    self._reconfigure = True
            self._cv.notify_all()
        item.future.set_result(msg)

    def _fail_all(self, exc: Exception) -> None:
        with self._cv:
            pending = list(self._inflight) + list(self._queue)
            self._inflight.clear()
            self._queue.clear()
        for item in pending:
            if not item.future.done():
                item.future.set_exception(exc)
