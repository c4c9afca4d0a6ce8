"""The leg protocol, version 2 (`firmware/PROTOCOL.md`): frames as data, their encoding and a
streaming decoder. Bytes only: no ports, no threads (`bridge/serial_link.py` has those).

    wire = COBS(type:u8 seq:u16 payload crc:u16) 0x00, little-endian, CRC-16/IBM-3740

Each frame type is a frozen dataclass whose ``LAYOUT`` lists its fields (name, struct code,
count); packing, unpacking, the vector file and the ``name=value`` text all read that one
layout.

>>> encode(SetPulses((1500, 1500, 1500)), seq=1).hex(" ")
'03 03 01 09 dc 05 dc 05 dc 05 cb f2 00'
>>> Decoder().feed(bytes.fromhex("03030109dc05dc05dc05cbf200"))[0].message
SetPulses(pulse_us=(1500, 1500, 1500))
"""

from __future__ import annotations

import enum
import math
import struct
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from cobs import cobs
from crc import Calculator, Crc16

from core.spec import PULSE_RANGE_US  # what the firmware accepts: a robot description is checked against it

PROTOCOL_VERSION = 2
MAX_ENCODED = 32  # COBS bytes before the delimiter; a longer frame is dropped and counted
HEADER = struct.Struct("<BH")
CRC = struct.Struct("<H")
MIN_BODY = HEADER.size + CRC.size
VECTORS = Path(__file__).resolve().parent.parent / "firmware" / "vectors.txt"

# a Calculator keeps its register between init and digest: one per thread (the links of a walk
# encode and decode in several threads at once, and a shared one would mix their registers)
_crc = threading.local()


def crc16(data: bytes) -> int:
    """CRC-16/IBM-3740 (CCITT-FALSE): poly 0x1021, init 0xFFFF, no reflection, no final xor.

    >>> hex(crc16(b"123456789"))
    '0x29b1'
    """
    calc = getattr(_crc, "calc", None)
    if calc is None:
        calc = _crc.calc = Calculator(Crc16.IBM_3740, optimized=True)
    return calc.checksum(data)


class ProtocolError(ValueError):
    """A value that cannot be put in a frame (says which field, the value and what is allowed)."""


class Flags(enum.IntFlag):
    """STATUS.flags bits."""

    DRIVING = 1 << 0
    CONFIGURED = 1 << 1
    HOLD = 1 << 2
    RELAXED = 1 << 3
    WATCHDOG_RESET = 1 << 4
    SLEWING = 1 << 5
    IMU_FAULT = 1 << 6  # the IMU is set up and missing, not an MPU-6050, or its bus failed (IMU.state says which)


class LastError(enum.IntEnum):
    """STATUS.last_error: why the frame this STATUS answers was refused (0: accepted)."""

    OK = 0
    OUT_OF_LIMITS = 1
    BAD_CONFIG = 2
    BAD_BAUD = 3
    BAD_IMU = 4


class ImuState(enum.IntEnum):
    """IMU.state: what the firmware's MPU-6050 driver is doing."""

    OFF = 0  # no IMU_SETUP (or one with address 0) since reset
    STARTING = 1  # set up: waking the chip and setting its rates, no sample read yet
    OK = 2  # the sample is fresh: read in the last period
    MISSING = 3  # nothing answered at the address (unplugged, wrong address, no power)
    WRONG_CHIP = 4  # WHO_AM_I did not say 0x68
    BUS_ERROR = 5  # a transfer failed or did not finish within its period (a stuck bus): the TWI was reset


# the ranges the firmware sets (ACCEL_CONFIG +-4 g, GYRO_CONFIG +-500 deg/s): counts per unit
ACCEL_LSB_PER_G = 8192.0
GYRO_LSB_PER_DEG_S = 65.5
STANDARD_GRAVITY = 9.80665  # m/s^2 per g


_RANGES = {"B": (0, 0xFF), "H": (0, 0xFFFF), "h": (-0x8000, 0x7FFF), "I": (0, 0xFFFFFFFF)}


@dataclass(frozen=True)
class Payload:
    """A frame type: ``TYPE`` (the type byte) and ``LAYOUT`` ((field, struct code, count), ...)."""

    TYPE: ClassVar[int]
    LAYOUT: ClassVar[tuple[tuple[str, str, int], ...]] = ()

    def __post_init__(self) -> None:
        for name, code, count in self.LAYOUT:
            v = getattr(self, name)
            lo, hi = _RANGES[code]
            values = v if count > 1 else (v,)
            if count > 1:
                if not isinstance(v, tuple) or len(v) != count:
                    raise ProtocolError(f"{type(self).__name__}.{name} must be {count} integers, got {v!r}")
            for i, x in enumerate(values):
                where = f"{type(self).__name__}.{name}" + (f"[{i}]" if count > 1 else "")
                if isinstance(x, bool) or not isinstance(x, int):
                    raise ProtocolError(f"{where} must be an integer {lo}..{hi}, got {x!r}")
                if not lo <= x <= hi:
                    raise ProtocolError(f"{where} = {x} does not fit its field: allowed {lo}..{hi}")

    @classmethod
    def struct(cls) -> struct.Struct:
        return struct.Struct("<" + "".join(f"{n}{c}" for _, c, n in cls.LAYOUT))

    def pack(self) -> bytes:
        flat = []
        for name, _, count in self.LAYOUT:
            v = getattr(self, name)
            flat.extend(v if count > 1 else (v,))
        return self.struct().pack(*flat)

    @classmethod
    def unpack(cls, payload: bytes) -> "Payload":
        flat = cls.struct().unpack(payload)
        kw, i = {}, 0
        for name, _, count in cls.LAYOUT:
            kw[name] = tuple(flat[i:i + count]) if count > 1 else flat[i]
            i += count
        return cls(**kw)

    def text(self) -> str:
        """The fields as ``name=value`` pairs (a repeated field ``a/b/c``), ``-`` if none."""
        parts = []
        for name, _, count in self.LAYOUT:
            v = getattr(self, name)
            parts.append(f"{name}=" + ("/".join(map(str, v)) if count > 1 else str(v)))
        return ",".join(parts) or "-"


def _pulses(name: str, values, n: int = 3) -> tuple[int, ...]:
    """Round microseconds to integers for a u16 field; non-finite or out-of-range values raise."""
    try:
        vals = [float(v) for v in values]
    except (TypeError, ValueError):
        raise ProtocolError(f"{name} must be {n} numbers (us), got {values!r}") from None
    if len(vals) != n:
        raise ProtocolError(f"{name} must be {n} numbers (us), got {len(vals)}")
    for i, v in enumerate(vals):
        if not math.isfinite(v):
            raise ProtocolError(f"{name}[{i}] = {v} is not a finite number of microseconds")
        if not 0 <= round(v) <= 0xFFFF:
            raise ProtocolError(f"{name}[{i}] = {v:g} us does not fit a u16: allowed 0..65535 us")
    return tuple(int(round(v)) for v in vals)


@dataclass(frozen=True)
class Hello(Payload):
    TYPE: ClassVar[int] = 0x01


@dataclass(frozen=True)
class Ping(Payload):
    TYPE: ClassVar[int] = 0x02


@dataclass(frozen=True)
class SetPulses(Payload):
    """Servo pulse widths (us) in pin order t1, t2, t3."""

    TYPE: ClassVar[int] = 0x03
    LAYOUT: ClassVar = (("pulse_us", "H", 3),)
    pulse_us: tuple[int, int, int]

    @classmethod
    def from_us(cls, pulse_us) -> "SetPulses":
        """From any three numbers (floats are rounded to the microsecond)."""
        return cls(_pulses("pulse_us", pulse_us))


@dataclass(frozen=True)
class Relax(Payload):
    TYPE: ClassVar[int] = 0x04


@dataclass(frozen=True)
class Configure(Payload):
    """Pulse limits (us), slew rate (us/s) per servo, and the silence timeouts (ms)."""

    TYPE: ClassVar[int] = 0x05
    LAYOUT: ClassVar = (("min_us", "H", 3), ("max_us", "H", 3), ("slew_us_s", "H", 3), ("hold_ms", "H", 1), ("relax_ms", "H", 1))
    min_us: tuple[int, int, int]
    max_us: tuple[int, int, int]
    slew_us_s: tuple[int, int, int]
    hold_ms: int
    relax_ms: int

    def check(self) -> "Configure":
        """What the firmware would refuse as BAD_CONFIG, refused here first with the reason."""
        lo, hi = PULSE_RANGE_US  # the firmware's absolute pulse range (PROTOCOL.md, BAD_CONFIG)
        for i in range(3):
            if not lo <= self.min_us[i] <= self.max_us[i] <= hi:
                raise ProtocolError(f"servo {i + 1}: limits {self.min_us[i]}..{self.max_us[i]} us must be ordered and "
                                    f"within the firmware's {lo}..{hi} us")
            if self.slew_us_s[i] == 0:
                raise ProtocolError(f"servo {i + 1}: the slew rate must be above 0 us/s")
        if self.hold_ms == 0:
            raise ProtocolError("hold_ms must be above 0 ms")
        if self.relax_ms < self.hold_ms:
            raise ProtocolError(f"relax_ms ({self.relax_ms}) must be at least hold_ms ({self.hold_ms})")
        return self


@dataclass(frozen=True)
class SetBaud(Payload):
    TYPE: ClassVar[int] = 0x06
    LAYOUT: ClassVar = (("baud", "I", 1),)
    baud: int


@dataclass(frozen=True)
class StatusReq(Payload):
    TYPE: ClassVar[int] = 0x07


@dataclass(frozen=True)
class ImuSetup(Payload):
    """Read an MPU-6050 at I2C ``address`` (0x68 or 0x69; 0 turns the driver off) ``rate_hz``
    times a second (1000 over whole milliseconds, 100..500)."""

    TYPE: ClassVar[int] = 0x08
    LAYOUT: ClassVar = (("address", "B", 1), ("rate_hz", "H", 1))
    address: int
    rate_hz: int


@dataclass(frozen=True)
class ImuReq(Payload):
    TYPE: ClassVar[int] = 0x09


@dataclass(frozen=True)
class HelloReply(Payload):
    TYPE: ClassVar[int] = 0x81
    LAYOUT: ClassVar = (("protocol", "B", 1), ("fw_major", "B", 1), ("fw_minor", "B", 1), ("fw_patch", "B", 1),
                        ("n_servos", "B", 1), ("pins", "B", 3), ("f_cpu_mhz", "B", 1))
    protocol: int
    fw_major: int
    fw_minor: int
    fw_patch: int
    n_servos: int
    pins: tuple[int, int, int]
    f_cpu_mhz: int

    @property
    def firmware(self) -> str:
        return f"{self.fw_major}.{self.fw_minor}.{self.fw_patch}"


@dataclass(frozen=True)
class Pong(Payload):
    TYPE: ClassVar[int] = 0x82
    LAYOUT: ClassVar = (("uptime_ms", "I", 1),)
    uptime_ms: int


@dataclass(frozen=True)
class Status(Payload):
    """What the MCU is doing: the widths driven now (0: not driven), flags, counters."""

    TYPE: ClassVar[int] = 0x83
    LAYOUT: ClassVar = (("pulse_us", "H", 3), ("flags", "B", 1), ("last_error", "B", 1), ("crc_errors", "H", 1),
                        ("frame_errors", "H", 1), ("rx_overruns", "H", 1), ("rejected", "H", 1), ("uptime_ms", "I", 1))
    pulse_us: tuple[int, int, int]
    flags: int
    last_error: int
    crc_errors: int
    frame_errors: int
    rx_overruns: int
    rejected: int
    uptime_ms: int

    @property
    def flag_set(self) -> Flags:
        return Flags(self.flags & sum(Flags))

    @property
    def flag_names(self) -> tuple[str, ...]:
        """The names of the flags that are set, in bit order.

        >>> Status((1500, 0, 0), 0b1011, 0, 0, 0, 0, 0, 0).flag_names
        ('DRIVING', 'CONFIGURED', 'RELAXED')
        """
        return tuple(f.name for f in Flags if self.flags & f)

    @property
    def error(self) -> LastError | int:
        try:
            return LastError(self.last_error)
        except ValueError:
            return self.last_error

    @property
    def error_name(self) -> str:
        """The name of last_error, also of a code this protocol version does not have.

        >>> Status((0, 0, 0), 0, 9, 0, 0, 0, 0, 0).error_name
        'error 9 (unknown to protocol 2)'
        """
        e = self.error
        return e.name if isinstance(e, LastError) else f"error {e} (unknown to protocol {PROTOCOL_VERSION})"


@dataclass(frozen=True)
class Imu(Payload):
    """The newest MPU-6050 sample, raw counts in the chip's axes (``accel`` at ACCEL_LSB_PER_G,
    ``gyro`` at GYRO_LSB_PER_DEG_S), read at uptime ``t_ms``; ``count`` samples read since the
    IMU_SETUP (wrapping), so a host sees a sample it already has or one it missed."""

    TYPE: ClassVar[int] = 0x84
    LAYOUT: ClassVar = (("accel", "h", 3), ("gyro", "h", 3), ("t_ms", "I", 1), ("count", "H", 1), ("state", "B", 1))
    accel: tuple[int, int, int]
    gyro: tuple[int, int, int]
    t_ms: int
    count: int
    state: int

    @property
    def accel_m_s2(self) -> tuple[float, float, float]:
        """The acceleration in the chip's axes, m/s^2 (what an accelerometer measures: +g up at rest)."""
        return tuple(v / ACCEL_LSB_PER_G * STANDARD_GRAVITY for v in self.accel)

    @property
    def gyro_rad_s(self) -> tuple[float, float, float]:
        """The angular rate in the chip's axes, rad/s.

        >>> round(Imu((0, 0, 8192), (0, 0, -3753), 0, 0, 2).gyro_rad_s[2], 4)  # 3753 counts: 57.3 deg/s, 1 rad/s
        -1.0
        """
        return tuple(math.radians(v / GYRO_LSB_PER_DEG_S) for v in self.gyro)

    @property
    def state_name(self) -> str:
        try:
            return ImuState(self.state).name
        except ValueError:
            return f"state {self.state} (unknown to protocol {PROTOCOL_VERSION})"


PAYLOADS: dict[int, type[Payload]] = {c.TYPE: c for c in (Hello, Ping, SetPulses, Relax, Configure, SetBaud, StatusReq,
                                                          ImuSetup, ImuReq, HelloReply, Pong, Status, Imu)}
REPLY_TO: dict[int, int] = {Hello.TYPE: HelloReply.TYPE, Ping.TYPE: Pong.TYPE, SetPulses.TYPE: Status.TYPE,
                            Relax.TYPE: Status.TYPE, Configure.TYPE: Status.TYPE, SetBaud.TYPE: Status.TYPE,
                            StatusReq.TYPE: Status.TYPE, ImuSetup.TYPE: Status.TYPE, ImuReq.TYPE: Imu.TYPE}
PAYLOAD_SIZE = {t: c.struct().size for t, c in PAYLOADS.items()}


@dataclass(frozen=True)
class Frame:
    type: int
    seq: int
    payload: bytes

    @property
    def message(self) -> Payload:
        return PAYLOADS[self.type].unpack(self.payload)


def _check_seq(seq: int) -> None:
    if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq <= 0xFFFF:
        raise ProtocolError(f"seq must be an integer 0..65535, got {seq!r}")


def encode_raw(type_: int, seq: int, payload: bytes, crc: int | None = None) -> bytes:
    """COBS(type seq payload crc) 0x00 for any bytes (no check of type or length: the vector
    generator builds bad frames with it). ``crc`` None: the right one."""
    body = HEADER.pack(type_, seq) + payload
    return cobs.encode(body + CRC.pack(crc16(body) if crc is None else crc)) + b"\x00"


def encode(msg: Payload, seq: int) -> bytes:
    """One frame on the wire, delimiter included."""
    _check_seq(seq)
    return encode_raw(msg.TYPE, seq, msg.pack())


class FrameError(ValueError):
    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason  # "crc" or "frame", as the vector file and the firmware count them


def decode_frame(encoded: bytes) -> Frame:
    """One frame from its COBS bytes (no delimiter). Raises FrameError: reason "crc" for a bad
    CRC, "frame" for too long, broken COBS, too short, an unknown type or a wrong length
    (the CRC is checked before the type and the length)."""
    if len(encoded) > MAX_ENCODED:
        raise FrameError("frame", f"frame of {len(encoded)} encoded bytes: at most {MAX_ENCODED}")
    try:
        body = cobs.decode(encoded)
    except cobs.DecodeError as e:
        raise FrameError("frame", f"broken COBS: {e}") from None
    if len(body) < MIN_BODY:
        raise FrameError("frame", f"frame body of {len(body)} bytes: a frame has at least {MIN_BODY}")
    (crc,) = CRC.unpack_from(body, len(body) - CRC.size)
    if crc16(body[:-CRC.size]) != crc:
        raise FrameError("crc", f"bad CRC: 0x{crc:04x} sent, 0x{crc16(body[:-CRC.size]):04x} computed")
    type_, seq = HEADER.unpack_from(body)
    payload = body[HEADER.size:-CRC.size]
    if type_ not in PAYLOADS:
        raise FrameError("frame", f"unknown frame type 0x{type_:02x}")
    if len(payload) != PAYLOAD_SIZE[type_]:
        raise FrameError("frame", f"{PAYLOADS[type_].__name__} payload of {len(payload)} bytes: it has {PAYLOAD_SIZE[type_]}")
    return Frame(type_, seq, payload)


class Decoder:
    """Feed bytes as they come, get whole frames. Bad frames are dropped and counted
    (``crc_errors``, ``frame_errors``); a frame longer than MAX_ENCODED is dropped without
    being kept (the buffer never holds more), and decoding resyncs at the next 0x00. Empty
    frames (0x00 0x00) are idle line, not errors."""

    def __init__(self):
        self._buf = bytearray()
        self._overflow = False
        self.frames = 0
        self.crc_errors = 0
        self.frame_errors = 0
        self.last_error: str = ""

    def feed(self, data: bytes) -> list[Frame]:
        out: list[Frame] = []
        start, n = 0, len(data)
        while start <= n:
            end = data.find(0, start)
            if end < 0:
                if not self._overflow:
                    self._buf += data[start:]
                    if len(self._buf) > MAX_ENCODED:
                        self._overflow = True
                        self._buf.clear()
                break
            piece = data[start:end]
            start = end + 1
            if self._overflow or len(self._buf) + len(piece) > MAX_ENCODED:
                self._count(FrameError("frame", f"frame longer than {MAX_ENCODED} encoded bytes"))
            elif self._buf or piece:
                try:
                    out.append(decode_frame(bytes(self._buf + piece)))
                    self.frames += 1
                except FrameError as e:
                    self._count(e)
            self._buf.clear()
            self._overflow = False
        return out

    def _count(self, e: FrameError) -> None:
        if e.reason == "crc":
            self.crc_errors += 1
        else:
            self.frame_errors += 1
        self.last_error = str(e)


# --- the test vectors -------------------------------------------------------------------------


def _ok_vectors() -> list[tuple[str, int, Payload]]:
    c = Configure((500, 500, 500), (2500, 2500, 2500), (6667, 6667, 6667), 500, 2000)
    return [
        ("hello", 0, Hello()),
        ("hello_seq_max", 65535, Hello()),
        ("ping", 1, Ping()),
        ("set_pulses_1500", 1, SetPulses((1500, 1500, 1500))),  # the worked example of PROTOCOL.md (the firmware tests find it by name)
        ("set_pulses_ends", 2, SetPulses((500, 2500, 1500))),
        ("set_pulses_zero_bytes", 256, SetPulses((512, 1024, 1280))),  # 0x00 in the seq and in every pulse
        ("set_pulses_all_zero", 0, SetPulses((0, 0, 0))),
        ("set_pulses_seq_max", 65535, SetPulses((1501, 1499, 1500))),
        ("set_pulses_seq_wrapped", 0, SetPulses((1502, 1498, 1500))),
        ("set_pulses_ff", 0xFFFF, SetPulses((0xFFFF, 0xFFFF, 0xFFFF))),
        ("relax", 3, Relax()),
        ("configure_seed", 4, c),
        ("configure_narrow", 5, Configure((1000, 900, 800), (2000, 2100, 2200), (100, 2000, 65535), 0, 0)),
        ("set_baud_250000", 6, SetBaud(250000)),
        ("set_baud_1000000", 7, SetBaud(1000000)),  # 0x000f4240: two 0x00 bytes
        ("status_req", 8, StatusReq()),
        ("hello_reply", 0, HelloReply(2, 1, 0, 0, 3, (5, 6, 3), 16)),
        ("pong_zero", 1, Pong(0)),
        ("pong_large", 2, Pong(0xDEADBEEF)),
        ("status_idle", 3, Status((0, 0, 0), 0, 0, 0, 0, 0, 0, 12)),
        ("status_driving", 4, Status((1500, 1500, 1500), int(Flags.DRIVING | Flags.CONFIGURED), 0, 0, 0, 0, 0, 1234)),
        ("status_out_of_limits", 5, Status((1500, 1400, 1600), int(Flags.DRIVING | Flags.SLEWING), LastError.OUT_OF_LIMITS,
                                           1, 2, 3, 4, 70000)),
        ("status_relaxed", 256, Status((0, 0, 0), int(Flags.CONFIGURED | Flags.HOLD | Flags.RELAXED | Flags.WATCHDOG_RESET),
                                       0, 65535, 65535, 65535, 65535, 0xFFFFFFFF)),
        ("imu_setup", 9, ImuSetup(0x68, 100)),
        ("imu_setup_off", 10, ImuSetup(0, 250)),
        ("imu_req", 11, ImuReq()),
        ("imu_level", 12, Imu((-12, 40, 8192), (3, -1, 0), 1000, 1, ImuState.OK)),  # at rest, flat: +1 g on z
        ("imu_extremes", 13, Imu((-32768, 32767, 0), (32767, -32768, 256), 0xFFFFFFFF, 65535, ImuState.OK)),
        ("imu_missing", 14, Imu((0, 0, 0), (0, 0, 0), 70, 0, ImuState.MISSING)),
        ("status_bad_imu", 15, Status((0, 0, 0), 0, LastError.BAD_IMU, 0, 0, 0, 1, 20)),
        ("status_saturated", 65535, Status((2600, 400, 65535), int(sum(Flags)), LastError.BAD_BAUD, 65535, 65535, 65535, 65535,
                                           0xFFFFFFFF)),
    ]


def _bad_vectors() -> list[tuple[str, bytes, str]]:
    good = encode(SetPulses((1500, 1500, 1500)), 1)
    body = HEADER.pack(SetPulses.TYPE, 1) + SetPulses((1500, 1500, 1500)).pack()
    crc = crc16(body)
    flipped = bytearray(cobs.decode(good[:-1]))
    flipped[3] ^= 0x01  # one bit of a pulse
    return [
        ("crc_flipped", encode_raw(SetPulses.TYPE, 1, SetPulses((1500, 1500, 1500)).pack(), crc ^ 0x0100), "crc"),
        ("crc_payload_bit", cobs.encode(bytes(flipped)) + b"\x00", "crc"),
        ("crc_ping_zero", encode_raw(Ping.TYPE, 9, b"", 0), "crc"),
        ("crc_big_endian", encode_raw(Hello.TYPE, 5, b"", int.from_bytes(crc16(HEADER.pack(Hello.TYPE, 5)).to_bytes(2, "little"), "big")),
         "crc"),
        ("length_short", encode_raw(SetPulses.TYPE, 1, b"\xdc\x05\xdc\x05"), "frame"),
        ("length_long", encode_raw(Ping.TYPE, 1, b"\x01"), "frame"),
        ("set_pulses_long", encode_raw(SetPulses.TYPE, 1, SetPulses((1500, 1500, 1500)).pack() + b"\xdc\x05"), "frame"),
        ("status_short", encode_raw(Status.TYPE, 1, bytes(19)), "frame"),
        ("status_long", encode_raw(Status.TYPE, 2, bytes(21)), "frame"),
        ("reply_type_to_mcu_unknown_81_long", encode_raw(HelloReply.TYPE, 1, bytes(10)), "frame"),
        ("unknown_type_0a", encode_raw(0x0A, 1, b""), "frame"),
        ("unknown_type_85", encode_raw(0x85, 1, b""), "frame"),
        ("imu_setup_short", encode_raw(ImuSetup.TYPE, 1, b"\x68"), "frame"),
        ("imu_long", encode_raw(Imu.TYPE, 1, bytes(20)), "frame"),
        ("unknown_type_00", encode_raw(0x00, 1, b""), "frame"),
        ("unknown_type_80", encode_raw(0x80, 1, b""), "frame"),
        ("cobs_code_past_end", bytes([0x09]) + good[1:5] + b"\x00", "frame"),
        ("cobs_truncated", good[:6] + b"\x00", "frame"),
        ("cobs_overrun", bytes.fromhex("05010200"), "frame"),
        ("too_short", cobs.encode(b"\x02\x01") + b"\x00", "frame"),
        ("body_four_bytes", cobs.encode(b"\x01\x00\x00\x00") + b"\x00", "frame"),
        ("too_long_33", bytes(range(0x21, 0x21 + 33)) + b"\x00", "frame"),
        ("too_long", encode_raw(Status.TYPE, 1, bytes(range(1, 36))), "frame"),
    ]


def vector_lines() -> list[str]:
    lines = ["# quadarm leg protocol v1 test vectors: generated by `python -m bridge.protocol vectors`; do not edit.",
             "# ok  NAME WIRE_HEX TYPE_HEX SEQ PAYLOAD_HEX FIELDS",
             "# bad NAME WIRE_HEX REASON",
             "# Types 0x01..0x09 go host -> MCU, 0x81..0x84 MCU -> host; a receiver treats the other direction's",
             "# types as unknown. The CRC is checked before the type and the length."]
    for name, seq, msg in _ok_vectors():
        p = msg.pack()
        lines.append(f"ok {name} {encode(msg, seq).hex()} {msg.TYPE:02x} {seq} {p.hex() or '-'} {msg.text()}")
    for name, wire, reason in _bad_vectors():
        lines.append(f"bad {name} {wire.hex()} {reason}")
    return lines


def write_vectors(path: Path = VECTORS) -> Path:
    path.write_text("\n".join(vector_lines()) + "\n")
    return path


def main(argv: list[str]) -> int:
    if argv[:1] != ["vectors"]:
        print("usage: python -m bridge.protocol vectors [FILE]   (writes firmware/vectors.txt by default)", file=sys.stderr)
        return 2
    out = write_vectors(Path(argv[1]) if len(argv) > 1 else VECTORS)
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
