"""The robot specification: the robot description (``robots/seed.toml``, or the file given with
``--robot``) read once and checked once into frozen dataclasses. Every default is a field default
here, every number derived from the description is one method here, and every part of quadarm
takes a `RobotSpec` instead of reading the file. The leg calibration files (servo trims) are read
here too, when the description is.

Standard library only (tomllib, dataclasses): the firmware's config generator
(``firmware/gen_config.py``) imports this module without the project's environment.

A description the robot cannot run with is refused on loading, with one error for every part
alike (the CLI, the firmware build, the physics world): the file, the table and key, and what is
allowed. What the leg firmware accepts (its pins, pulse range, baud rates) is such a limit. A key
that nothing reads (a typo: ``step_heigth_mm``) is refused too, naming the nearest known key, in
the description and in a calibration file alike.

>>> s = load()
>>> s.name, s.gait.step_height_mm, s.firmware.hold_ms
('quadarm-seed', 14.0, 500)
>>> s.leg.joints[0].pulse_range_us(), s.leg.firmware_slew_us_s()
((500, 2500), (6667, 6667, 6667))
>>> loads("[leg]", source="robot.toml")
Traceback (most recent call last):
...
core.spec.DescriptionError: robot.toml: [leg]: needs [[leg.joints]] tables named t1, t2, t3 in that order
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

DEFAULT_ROBOT = Path(__file__).resolve().parent / "robots" / "seed.toml"
JOINTS = ("t1", "t2", "t3")

# What the leg firmware accepts (firmware/PROTOCOL.md): a description outside it is refused on
# loading, so that a robot that walks in the simulator also builds and runs on the hardware.
SERVO_PINS = tuple(range(2, 14))  # the digital pins of an Arduino Uno/Nano (0 and 1 are the UART)
PULSE_RANGE_US = (400, 2600)  # the firmware's absolute pulse range
BAUD_RATES = (115200, 250000, 500000, 1000000)
U16_MAX = 0xFFFF  # slew rates and silence timeouts travel as 16-bit numbers
IMU_ADDRESSES = (0x68, 0x69)  # an MPU-6050's I2C address: AD0 low or high
# the firmware reads the IMU on a 1 ms tick, so a rate is 1000 Hz over whole milliseconds
IMU_RATES_HZ = (100, 125, 200, 250)
# bytes on the leg's line per exchange (firmware/PROTOCOL.md): IMU_REQ 7 + IMU 26, SET_PULSES 13 + STATUS 27;
# the IMU's board carries both, the planner's commands at gait.rate_hz, and must keep some room
IMU_EXCHANGE_BYTES, COMMAND_EXCHANGE_BYTES = 33, 40
LINE_SHARE = 0.9

TOPIC_ROOT = "quadarm"  # every bus key starts with it (core.messages.ROOT): no robot may be named so
_NAMESPACE = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]*")

MAX_TRIM_DEG = 45.0  # a calibration trim beyond this is a mounting error, not a trim
ENVELOPE_ACTIONS = ("clamp", "reject")
CHAIN_OPS = ("rot_x", "rot_y", "rot_z", "trans_x", "trans_y", "trans_z")
_JOINT_EXPR = re.compile(r"^\s*(-?)\s*(t[123])\s*(?:([+-])\s*([0-9.]+(?:[eE][+-]?\d+)?))?\s*$")
_LINK_EXPR = re.compile(r"^\s*(-?)\s*([A-Za-z_]\w*)\s*$")


class DescriptionError(ValueError):
    """The robot description (or a calibration file) is missing, malformed or inconsistent."""


def check_namespace(name: str) -> str:
    """A robot's namespace (its name on a shared bus, the description's ``namespace``): one zenoh
    key chunk (so no '/', '*', '$', '#', '?'), and since it also names the robot's identities'
    files and its rerun entities, only letters, digits, '-', '_' and '.' (not first); not
    quadarm itself. Raises ValueError saying what is wrong.

    >>> check_namespace("robot-3")
    'robot-3'
    """
    if not isinstance(name, str) or not _NAMESPACE.fullmatch(name):
        raise ValueError(f"namespace {name!r}: a robot's name is one zenoh key chunk (no / * $ # ?) of letters, digits, "
                         "'-', '_' and '.' (not first), e.g. rex or robot-3")
    if name == TOPIC_ROOT:
        raise ValueError(f"namespace {name!r} would read as a key of the robot with no namespace: choose another name")
    return name


# --- fields read from a table: the default and the check are declared with the field -------------

_REQUIRED = dataclasses.MISSING


def _positive(v: float) -> str | None:
    return None if v > 0 else f"must be positive, got {v:g}"


def _non_negative(v: float) -> str | None:
    return None if v >= 0 else f"must not be negative, got {v:g}"


def _positive_each(v: tuple[float, ...]) -> str | None:
    return None if all(x > 0 for x in v) else f"must be positive on every axis, got {list(v)}"


def _whole(v: float) -> str | None:
    return None if v == int(v) and v >= 0 else f"must be a whole number, got {v:g}"


def _read(kind: str, default=_REQUIRED, check=None, key: str | None = None, **opts):
    """A dataclass field read from the table's ``key`` (default: the field's name)."""
    kw = {} if default is _REQUIRED else {"default": default}
    return field(metadata={"kind": kind, "check": check, "key": key, **opts}, **kw)


def number(default=_REQUIRED, check=None, key=None):
    return _read("number", default, check, key)


def numbers(n: int, default=_REQUIRED, key=None, check=None):
    return _read("numbers", default, check, key, n=n)


def text(default=_REQUIRED, choices: tuple[str, ...] | None = None, key=None):
    return _read("text", default, None, key, choices=choices)


def nearest(key: str, known) -> str:
    """ " (did you mean 'x'?)" for the known name nearest to key, "" when none is near."""
    close = difflib.get_close_matches(key, list(known), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


class _Table:
    """One TOML table with typed getters whose errors say where and what was expected. Every
    key asked for is noted (``asked``), so that a key nobody asked for, a typo, is refused at
    the end of the reading (`unknown_keys`); the tables made from one file share ``tables``."""

    def __init__(self, data: dict[str, Any], where: str, base_dir: Path | None, tables: list | None = None):
        self.data, self.where, self.base_dir = data, where, base_dir
        self.asked: set[str] = set()
        self.tables = tables if tables is not None else []
        self.tables.append(self)

    def __contains__(self, key: str) -> bool:
        self.asked.add(key)
        return key in self.data

    def get(self, key: str, default=None):
        self.asked.add(key)
        return self.data.get(key, default)

    def keys(self) -> list[str]:
        """Every key, each one taken as known (a table of names: [legs])."""
        self.asked.update(self.data)
        return list(self.data)

    def error(self, message: str) -> DescriptionError:
        return DescriptionError(f"{self.where}: {message}")

    def missing(self, what: str, key: str) -> DescriptionError:
        """A required key that is not there; a key of the table near it is its typo."""
        close = difflib.get_close_matches(key, [k for k in self.data if k != key], n=1, cutoff=0.6)
        return self.error(f"missing {what} {key!r}" + (f" ({close[0]!r} is there: a typo?)" if close else ""))

    def unknown_keys(self) -> None:
        """Refuse a key of this table that nothing read: a typo, or a key of another table."""
        for key in self.data:
            if key not in self.asked:
                raise self.error(f"unknown key {key!r}{nearest(key, self.asked)}; the keys here are {', '.join(sorted(self.asked))}")

    def sub(self, key: str, optional: bool = False) -> _Table | None:
        v = self.get(key)
        if v is None:
            if optional:
                return None
            raise self.missing("table", key)
        if not isinstance(v, dict):
            raise self.error(f"{key!r} must be a table")
        return _Table(v, f"{self.where}.{key}", self.base_dir, self.tables)

    def subs(self, key: str) -> list[_Table]:
        v = self.get(key, [])
        if not isinstance(v, list) or not all(isinstance(t, dict) for t in v):
            raise self.error(f"{key!r} must be an array of tables ([[{key}]])")
        return [_Table(t, f"{self.where}.{key}[{i}]", self.base_dir, self.tables) for i, t in enumerate(v)]

    def number(self, key: str, default=_REQUIRED) -> float:
        v = self.get(key, None if default is _REQUIRED else default)
        if v is None:
            raise self.missing("number", key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.error(f"{key!r} must be a finite number, got {v!r}")
        return float(v)

    def numbers(self, key: str, n: int, default=_REQUIRED) -> tuple[float, ...]:
        v = self.get(key, None if default is _REQUIRED else default)
        if v is None:
            raise self.missing(f"list of {n} numbers", key)
        ok = isinstance(v, (list, tuple)) and len(v) == n and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)
        if not ok:
            raise self.error(f"{key!r} must be a list of {n} finite numbers, got {v!r}")
        return tuple(float(x) for x in v)

    def text(self, key: str, default=_REQUIRED, choices: tuple[str, ...] | None = None) -> str:
        v = self.get(key, None if default is _REQUIRED else default)
        if not isinstance(v, str):
            raise self.error(f"{key!r} must be a string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.error(f"{key!r} is {v!r}; allowed: {', '.join(choices)}")
        return v

    def path(self, key: str) -> Path | None:
        v = self.get(key)
        if v is None:
            return None
        if not isinstance(v, str):
            raise self.error(f"{key!r} must be a file path string")
        return (self.base_dir / v).resolve() if self.base_dir is not None else Path(v)

    def build(self, cls, **given):
        """An instance of the dataclass ``cls``: each field declared with `number`, `numbers` or
        `text` read from this table (with its default and its check), the others ``given``."""
        values = dict(given)
        for f in dataclasses.fields(cls):
            meta = f.metadata
            if "kind" not in meta or f.name in values:
                continue
            key = meta["key"] or f.name
            default = f.default
            if meta["kind"] == "number":
                v = self.number(key, default)
            elif meta["kind"] == "numbers":
                v = self.numbers(key, meta["n"], default)
            else:
                v = self.text(key, default, meta["choices"])
            problem = meta["check"](v) if meta["check"] is not None else None
            if problem:
                raise self.error(f"{key} {problem}")
            values[f.name] = v
        return cls(**values)


# --- the leg -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Step:
    """One elementary transform of the leg's chain: ``op`` about/along an axis by
    ``const + scale * q[joint]`` (radians for rotations, mm for translations)."""

    op: str
    const: float
    joint: int | None = None
    scale: float = 1.0


@dataclass(frozen=True, kw_only=True)
class JointSpec:
    """One joint's servo, a ``[[leg.joints]]`` table (t1 base, t2 middle, t3 tip):
    ``servo_deg = direction * joint_deg + offset_deg + trim_deg``, and ``pulse_us`` linear from
    ``pulse_min_us`` at ``servo_min_deg`` to ``pulse_max_us`` at ``servo_max_deg``. The defaults
    are an SG90-class servo."""

    name: str = text()
    pin: int  # servo_pin, an Arduino digital pin
    direction: int = 1
    offset_deg: float = number(90.0)
    servo_min_deg: float = number(0.0)
    servo_max_deg: float = number(180.0)
    pulse_min_us: float = number(500.0)
    pulse_max_us: float = number(2500.0)
    limit_min_deg: float | None = None  # narrows the range the servo allows
    limit_max_deg: float | None = None

    @property
    def us_per_deg(self) -> float:
        """Pulse microseconds per servo degree (2000 us over 180 degrees on the seed)."""
        return (self.pulse_max_us - self.pulse_min_us) / (self.servo_max_deg - self.servo_min_deg)

    def joint_limits_deg(self, trim_deg: float = 0.0) -> tuple[float, float]:
        """The joint's range, degrees: the servo's range mapped back, intersected with the limits."""
        lo, hi = sorted((s - self.offset_deg - trim_deg) / self.direction for s in (self.servo_min_deg, self.servo_max_deg))
        if self.limit_min_deg is not None:
            lo = max(lo, self.limit_min_deg)
        if self.limit_max_deg is not None:
            hi = min(hi, self.limit_max_deg)
        return lo, hi

    def pulse_range_us(self) -> tuple[int, int]:
        """The servo's pulse range in whole microseconds, rounded inwards (the firmware's limits
        when nothing narrower is configured)."""
        return math.ceil(self.pulse_min_us), math.floor(self.pulse_max_us)

    def slew_us_s(self, rated_speed_deg_s: float) -> float:
        """The servo's rated speed as a pulse slew rate, us/s."""
        return rated_speed_deg_s * self.us_per_deg


@dataclass(frozen=True, kw_only=True)
class CapsuleSpec:
    p0_mm: tuple[float, float, float] = numbers(3)
    p1_mm: tuple[float, float, float] = numbers(3)
    radius_mm: float = number(check=_non_negative)


@dataclass(frozen=True, kw_only=True)
class BoxSpec:
    """A keep-out box, axis-aligned in the leg's base frame."""

    name: str
    min_mm: tuple[float, float, float] = numbers(3)
    max_mm: tuple[float, float, float] = numbers(3)
    action: str = text("reject", ENVELOPE_ACTIONS)


@dataclass(frozen=True, kw_only=True)
class EnvelopeSpec:
    """``[leg.envelope]``: where the tip may go and where the links may not (none: no limits)."""

    floor_z_mm: float | None = None  # no floor
    floor_action: str = text("clamp", ENVELOPE_ACTIONS)
    link_radius_mm: float = number(0.0, _non_negative)
    base_capsule: CapsuleSpec | None = None
    keep_out: tuple[BoxSpec, ...] = ()


@dataclass(frozen=True, kw_only=True)
class ServoModelSpec:
    """``[leg.servo_model]``: the servo as the physics world models it, SI units."""

    stall_torque_nm: float = number(check=_positive)
    kp_nm_per_rad: float = number(check=_positive)
    armature_kg_m2: float = number(check=_non_negative)
    frictionloss_nm: float = number(check=_non_negative)
    servo_mass_kg: float = number(check=_non_negative)
    link_mass_kg_per_m: float = number(check=_non_negative)


@dataclass(frozen=True, kw_only=True)
class LegSpec:
    """``[leg]``: one leg, the same for every leg of the robot."""

    chain: tuple[Step, ...]
    joints: tuple[JointSpec, JointSpec, JointSpec]
    home_deg: tuple[float, float, float] = numbers(3, (0.0, 0.0, 0.0))
    rated_speed_deg_s: float = number(600.0, _positive)  # SG90 class: 0.1 s per 60 degrees at 4.8 V
    envelope: EnvelopeSpec = EnvelopeSpec()
    servo_model: ServoModelSpec | None = None
    calibration: Path | None = None  # [leg.calibration] file: trims for a leg named in no [legs] table
    trim_deg: dict[str, float] = field(default_factory=dict)  # read from that file

    def slew_us_s(self) -> tuple[float, float, float]:
        """Each servo's rated speed as a pulse slew rate, us/s: rated_speed_deg_s * (pulse span /
        servo span)."""
        return tuple(j.slew_us_s(self.rated_speed_deg_s) for j in self.joints)

    def firmware_slew_us_s(self) -> tuple[int, int, int]:
        """`slew_us_s` in whole us/s, as the firmware runs it (compiled in, and in CONFIGURE)."""
        return tuple(round(v) for v in self.slew_us_s())


# --- the quadruped -------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class MountSpec:
    """``[legs.NAME]``: where one leg's base frame sits on the body, and its servo trims."""

    mount_mm: tuple[float, float, float] = numbers(3)
    mount_yaw_deg: float = number()
    calibration: Path | None = None  # its calibration file (a missing file means no trim)
    trim_deg: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class BodySpec:
    size_mm: tuple[float, float, float] = numbers(3, check=_positive_each)
    box_center_mm: tuple[float, float, float] = numbers(3, (0.0, 0.0, 0.0))
    mass_kg: float = number(check=_positive)
    com_mm: tuple[float, float, float] = numbers(3, (0.0, 0.0, 0.0))


@dataclass(frozen=True, kw_only=True)
class CrawlSpec:
    """``[gait.crawl]``: one leg swings at a time, in ``order``; the body sways to keep the mass
    centre ``margin_mm`` inside the triangle of the other three."""

    period_s: float = number(check=_positive)
    duty: float = number()
    order: tuple[str, ...]
    margin_mm: float = number(check=_non_negative)


@dataclass(frozen=True, kw_only=True)
class TrotSpec:
    """``[gait.trot]``: diagonal ``pairs`` swing together. ``sideways_stride``: the walk frame
    moves sideways at this times the accepted sideways speed (1: as commanded), a calibration of
    how far the robot really goes for a planned sideways stride (`benchmarks/walking.py
    --calibrate` measures it)."""

    period_s: float = number(check=_positive)
    duty: float = number()
    pairs: tuple[tuple[str, ...], ...]
    sideways_stride: float = number(1.0, _positive)


@dataclass(frozen=True, kw_only=True)
class GaitSpec:
    rate_hz: float = number(100.0, _positive)
    step_height_mm: float = number(14.0, _non_negative)
    max_accel_mm_s2: float = number(150.0, _positive)  # how fast the commanded velocity may change
    max_yaw_accel_rad_s2: float = number(1.0, _positive)
    inter_leg_clearance_mm: float = number(5.0, _non_negative)  # between the links of two legs
    command_lease_s: float = number(0.5, _positive)  # a command from the bus holds this long unless repeated
    targets_timeout_s: float = number(0.2, _positive)  # a leg node with no targets this long has lost the planner
    crawl: CrawlSpec
    trot: TrotSpec


@dataclass(frozen=True, kw_only=True)
class FirmwareSpec:
    """``[firmware]``: with no valid frame for ``hold_ms`` the servos hold, after ``relax_ms`` the
    pulses stop. Compiled into the firmware and sent again by the bridge (CONFIGURE)."""

    hold_ms: int = 500
    relax_ms: int = 2000


@dataclass(frozen=True, kw_only=True)
class BridgeSpec:
    """``[bridge]``: the serial line from a leg's bridge to its microcontroller."""

    baud: int = 115200
    reply_timeout_ms: float = number(100.0, _positive)  # a frame not answered by then is a timeout
    reconnect_ms: float = number(500.0, _positive)  # how often a lost port is tried again


def _tilt(v: float) -> str | None:
    return None if 0 < v < 180 else f"must be between 0 and 180 degrees, got {v:g}"


@dataclass(frozen=True, kw_only=True)
class ImuSpec:
    """``[imu]``: an MPU-6050 on the I2C pins (A4/A5) of one leg's board. ``rpy_deg`` turns the
    chip's axes into the body's (a vector in the body frame is Rz(yaw) Ry(pitch) Rx(roll) times
    the same vector in the chip's axes). The noise (standard deviation per sample) and bias are
    those of a simulated sensor; the defaults are the MPU-6050 data sheet's noise densities over
    the firmware's 44 Hz low-pass filter. ``fall_tilt_deg``: a body tilted further has fallen."""

    leg: str = text()
    address: int = 0x68
    rpy_deg: tuple[float, float, float] = numbers(3, (0.0, 0.0, 0.0))
    rate_hz: int = 100
    accel_noise_m_s2: float = number(0.033, _non_negative)
    accel_bias_m_s2: tuple[float, float, float] = numbers(3, (0.0, 0.0, 0.0))
    gyro_noise_rad_s: float = number(0.0007, _non_negative)
    gyro_bias_rad_s: tuple[float, float, float] = numbers(3, (0.0, 0.0, 0.0))
    fall_tilt_deg: float = number(55.0, _tilt)
    stuck_s: float = number(1.0, _non_negative)  # a chip repeating every value this long is stuck (0: not checked)
    # the held heading while walking (gait.attitude.HeadingHold): a PI on the heading's error
    heading_kp_per_s: float = number(2.0, _non_negative)  # 0: no held heading
    heading_ki_per_s2: float = number(0.5, _non_negative)
    heading_max_rad_s: float = number(0.1, _non_negative)  # the largest correction of the yaw rate
    # the level body (gait.attitude.BodyLevel): the tilt measured, integrated away
    level_per_s: float = number(3.0, _non_negative)  # 0: no levelling
    level_max_deg: float = number(15.0, _non_negative)  # the largest tilt of the body against the ground's

    def rotation_rows(self) -> tuple[tuple[float, float, float], ...]:
        """The chip-to-body rotation as three rows (body = R @ chip).

        >>> [tuple(round(x, 9) + 0.0 for x in r) for r in ImuSpec(leg="fl", rpy_deg=(0, 0, 90)).rotation_rows()]
        [(0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)]
        """
        r, p, y = (math.radians(a) for a in self.rpy_deg)
        cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
        return ((cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
                (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
                (-sp, cp * sr, cp * cr))


@dataclass(frozen=True, kw_only=True)
class PhysicsSpec:
    """``[physics]``: the physics world's settings (sim/, MuJoCo), SI units."""

    timestep_s: float = number(check=_positive)
    contact_time_constant_s: float = number(check=_positive)
    contact_damping_ratio: float = number(check=_positive)
    friction: float = number(check=_positive)
    noslip_iterations: int = number(check=_whole)
    foot_radius_mm: float = number(check=_positive)


def _below_1(v: float) -> str | None:
    return None if 0 <= v < 1 else f"must be at least 0 and below 1 mm, got {v:g}"


@dataclass(frozen=True, kw_only=True)
class PartsSpec:
    """``[parts]``: the plates that `quadarm hardware parts` draws for the laser cutter and the
    3D printer. ``kerf_mm`` is added to every pocket and hole (a servo pocket is 22.8 + kerf by
    12.2 + kerf mm) so that a servo and a screw fit after the laser's cut; the outlines are
    drawn at size. ``wall_mm`` is the material left between a pocket or a hole and an edge."""

    plate_thickness_mm: float = number(3.0, _positive)  # 3 mm plywood or acrylic
    kerf_mm: float = number(0.2, _below_1)
    wall_mm: float = number(4.0, _positive)


@dataclass(frozen=True, kw_only=True)
class RobotSpec:
    """A whole robot description. Only ``[leg]`` is required (a single arm); the quadruped's
    tables (``legs``, ``body``, ``stance``, ``gait``, ``physics``) raise a `DescriptionError`
    naming the table when asked for and absent."""

    source: str  # the file (or what the text came from), for messages
    path: Path | None  # the file, None for a text
    name: str = "robot"
    namespace: str | None = None  # its name on a shared bus (keys NAME/quadarm/...); None: quadarm/...
    leg: LegSpec
    firmware: FirmwareSpec = FirmwareSpec()
    bridge: BridgeSpec = BridgeSpec()
    parts: PartsSpec = PartsSpec()
    _legs: dict[str, MountSpec] | None = None
    _body: BodySpec | None = None
    _stance_foot_mm: tuple[float, float, float] | None = None
    _gait: GaitSpec | None = None
    _physics: PhysicsSpec | None = None
    imu: ImuSpec | None = None  # no [imu]: the robot has no body sensor

    def _need(self, value, table: str):
        if value is None:
            raise DescriptionError(f"{self.source}: has no [{table}] table")
        return value

    @property
    def legs(self) -> dict[str, MountSpec]:
        return self._need(self._legs, "legs")

    @property
    def body(self) -> BodySpec:
        return self._need(self._body, "body")

    @property
    def stance_foot_mm(self) -> tuple[float, float, float]:
        """The neutral foot of every leg, in its own base frame."""
        return self._need(self._stance_foot_mm, "stance")

    @property
    def gait(self) -> GaitSpec:
        return self._need(self._gait, "gait")

    @property
    def physics(self) -> PhysicsSpec:
        return self._need(self._physics, "physics")

    def calibration_files(self) -> dict[str, Path]:
        """Per leg of ``[legs]``, the calibration file it names, where that file exists (none for
        a description read from a text: its file names point nowhere on this disk)."""
        if self.path is None:
            return {}
        return {n: m.calibration for n, m in (self._legs or {}).items() if m.calibration is not None and m.calibration.exists()}

    def missing_calibrations(self) -> dict[str, Path]:
        """Per leg of ``[legs]``, the calibration file it names where that file does not exist
        (its servos run with no trim): a description copied without its calibration folder."""
        if self.path is None:
            return {}
        return {n: m.calibration for n, m in (self._legs or {}).items() if m.calibration is not None and not m.calibration.exists()}

    def trims_of(self, leg: str | None) -> dict[str, float]:
        """The servo trims (degrees) of one of the robot's legs; None: those of ``[leg.calibration]``."""
        if leg is None:
            return self.leg.trim_deg
        if leg not in self.legs:
            raise DescriptionError(f"{self.source}: [legs]: no leg {leg!r}; the legs are {', '.join(self.legs)}")
        m = self.legs[leg]
        return m.trim_deg if m.calibration is not None else self.leg.trim_deg


# --- loading -------------------------------------------------------------------------------------


def load(path: str | Path | None = None) -> RobotSpec:
    """Read and check a robot description and the calibration files it names; ``None`` is the
    default that ships with quadarm."""
    p = Path(path) if path is not None else DEFAULT_ROBOT
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise DescriptionError(f"robot description {p} does not exist") from None
    except OSError as e:
        raise DescriptionError(f"robot description {p} cannot be read: {e}") from None
    p = p.resolve()
    return _parse(_toml(data, f"robot description {p}"), str(p), p, p.parent, lambda leg, cal: read_trims(cal))


def loads(data: str | bytes, source: str = "robot description", calibrations: dict[str, str | bytes] | None = None) -> RobotSpec:
    """A robot description from its text. ``calibrations``: per leg name, the text of the
    calibration file the leg names (a recording carries them beside the description); the
    leg-level ``[leg.calibration]`` file and any file on disk are not read."""
    cals = calibrations or {}

    def trims(leg: str | None, path: Path) -> dict[str, float]:
        return _trims(_toml(cals[leg], f"calibration file of leg {leg}"), f"calibration file of leg {leg}") if leg in cals else {}

    return _parse(_toml(data, source), source, None, None, trims)


def read_trims(path: Path) -> dict[str, float]:
    """Trims in degrees from a leg's calibration file; a missing file means no trim."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return {}
    return _trims(_toml(data, f"calibration file {path}"), f"calibration file {path}")


def _toml(data: str | bytes, what: str) -> dict[str, Any]:
    try:
        return tomllib.loads(data.decode() if isinstance(data, bytes) else data)
    except UnicodeDecodeError as e:
        raise DescriptionError(f"{what} is not UTF-8 text: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise DescriptionError(f"{what} is not valid TOML: {e}") from None


def _trims(data: dict[str, Any], what: str) -> dict[str, float]:
    for key in data:
        if key != "trim_deg":
            raise DescriptionError(f"{what}: unknown key {key!r}{nearest(key, ('trim_deg',))}; a calibration file holds "
                                   "only trim_deg = { t1 = DEG, t2 = DEG, t3 = DEG }")
    trims = data.get("trim_deg", {})
    if not isinstance(trims, dict) or set(trims) - set(JOINTS):
        raise DescriptionError(f"{what}: 'trim_deg' must be a table with keys among {', '.join(JOINTS)}")
    out = {}
    for k, v in trims.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > MAX_TRIM_DEG:
            raise DescriptionError(f"{what}: trim_deg.{k} must be a number within +-{MAX_TRIM_DEG:g} degrees, got {v!r}")
        out[k] = float(v)
    return out


def _parse(data: dict[str, Any], source: str, path: Path | None, base_dir: Path | None, trims) -> RobotSpec:
    top = _Table(data, source, base_dir)

    def table(name: str, optional: bool = False) -> _Table | None:
        v = top.get(name)
        if v is None and optional:
            return None
        if not isinstance(v, dict):
            raise DescriptionError(f"{source}: has no [{name}] table")
        return _Table(v, f"{source}: [{name}]", base_dir, top.tables)

    spec = _parse_tables(top, table, source, path, trims)
    for t in top.tables:
        t.unknown_keys()
    return spec


def _parse_tables(top: _Table, table, source: str, path: Path | None, trims) -> RobotSpec:
    name = top.get("name", RobotSpec.name)
    if not isinstance(name, str):
        raise DescriptionError(f"{source}: 'name' must be a string, got {name!r}")
    namespace = top.get("namespace", RobotSpec.namespace)
    if namespace is not None:
        try:
            check_namespace(namespace)
        except ValueError as e:
            raise DescriptionError(f"{source}: {e}") from None
    leg = _parse_leg(table("leg"), trims)
    legs = _parse_legs(table("legs", True), trims)
    body, stance, gait, fw, br, ph = (table(n, True) for n in ("body", "stance", "gait", "firmware", "bridge", "physics"))
    return RobotSpec(
        source=source, path=path, name=name, namespace=namespace, leg=leg, _legs=legs,
        _body=body.build(BodySpec) if body is not None else None,
        _stance_foot_mm=stance.numbers("foot_mm", 3) if stance is not None else None,
        _gait=_parse_gait(gait, legs) if gait is not None else None,
        firmware=_parse_firmware(fw, source) if fw is not None else FirmwareSpec(),
        bridge=_parse_bridge(br) if br is not None else BridgeSpec(),
        _physics=_parse_physics(ph) if ph is not None else None,
        parts=pt.build(PartsSpec) if (pt := table("parts", True)) is not None else PartsSpec(),
        imu=_parse_imu(table("imu", True), legs, gait, br),
    )


def _parse_leg(t: _Table, trims) -> LegSpec:
    joints = tuple(_parse_joint(j) for j in t.subs("joints"))
    if [j.name for j in joints] != list(JOINTS):
        raise t.error(f"needs [[leg.joints]] tables named {', '.join(JOINTS)} in that order")
    pins = [j.pin for j in joints]
    if len(set(pins)) != len(pins):
        raise t.error(f"two joints share a servo_pin: {pins}; each servo needs its own pin")
    cal = t.sub("calibration", optional=True)
    cal_path = cal.path("file") if cal is not None else None
    env = t.sub("envelope", optional=True)
    sm = t.sub("servo_model", optional=True)
    leg = t.build(LegSpec, chain=_parse_chain(t), joints=joints,
                  envelope=_parse_envelope(env) if env is not None else EnvelopeSpec(),
                  servo_model=sm.build(ServoModelSpec) if sm is not None else None,
                  calibration=cal_path, trim_deg=trims(None, cal_path) if cal_path is not None else {})
    for j, slew in zip(joints, leg.firmware_slew_us_s()):
        if not 1 <= slew <= U16_MAX:
            raise t.error(f"rated_speed_deg_s {leg.rated_speed_deg_s:g} gives joint {j.name} a slew rate of {slew} us/s; "
                          f"allowed: 1..{U16_MAX}")
    return leg


def _parse_joint(t: _Table) -> JointSpec:
    direction = t.number("direction", JointSpec.direction)
    if direction not in (1.0, -1.0):
        raise t.error(f"direction must be 1 or -1, got {direction:g}")
    pin = t.number("servo_pin")
    if pin not in SERVO_PINS:
        raise t.error(f"servo_pin {pin:g} is not a digital pin {SERVO_PINS[0]}..{SERVO_PINS[-1]} of an Uno/Nano "
                      "(0 and 1 are its serial line)")
    limits = {k: t.number(k) if k in t else None for k in ("limit_min_deg", "limit_max_deg")}
    j = t.build(JointSpec, pin=int(pin), direction=int(direction), **limits)
    if not j.servo_min_deg < j.servo_max_deg:
        raise t.error("servo_min_deg must be below servo_max_deg")
    lo_us, hi_us = j.pulse_range_us()
    if not PULSE_RANGE_US[0] <= lo_us < hi_us <= PULSE_RANGE_US[1]:
        raise t.error(f"pulse {j.pulse_min_us:g}..{j.pulse_max_us:g} us is not an increasing range inside the firmware's "
                      f"{PULSE_RANGE_US[0]}..{PULSE_RANGE_US[1]} us")
    lo, hi = j.joint_limits_deg()
    if not lo < hi:
        raise t.error(f"the joint limits leave no range ({lo:g}..{hi:g} degrees)")
    return j


def _parse_chain(t: _Table) -> tuple[Step, ...]:
    """``chain`` of a ``[leg]`` table: rotations in degrees or joint expressions (``"t2 - 90"``),
    translations in mm or link-constant names (``a1`` is the key ``a1_mm``)."""
    raw = t.get("chain")
    if not isinstance(raw, list) or not raw:
        raise t.error("'chain' must be a non-empty list of [op, amount]")
    steps = []
    for i, item in enumerate(raw):
        where = f"chain[{i}] = {item!r}"
        if not (isinstance(item, list) and len(item) == 2 and item[0] in CHAIN_OPS):
            raise t.error(f"{where}: expected [op, amount] with op one of {', '.join(CHAIN_OPS)}")
        op, amount = item
        if isinstance(amount, (int, float)) and not isinstance(amount, bool):
            steps.append(Step(op, math.radians(amount) if op.startswith("rot") else float(amount)))
        elif not isinstance(amount, str):
            raise t.error(f"{where}: amount must be a number or a name")
        elif op.startswith("rot"):
            m = _JOINT_EXPR.match(amount)
            if not m:
                raise t.error(f"{where}: a rotation amount is degrees or 'tN [+/- degrees]'")
            const = float(m.group(4) or 0.0) * (-1.0 if m.group(3) == "-" else 1.0)
            steps.append(Step(op, math.radians(const), JOINTS.index(m.group(2)), -1.0 if m.group(1) else 1.0))
        else:
            m = _LINK_EXPR.match(amount)
            if not m:
                raise t.error(f"{where}: a translation amount is mm or a link name like 'a1'")
            value = t.number(f"{m.group(2)}_mm")
            if not value > 0:
                raise t.error(f"{m.group(2)}_mm must be positive (a link's length, mm; '-{m.group(2)}' in the chain turns "
                              f"it around), got {value:g}")
            steps.append(Step(op, -value if m.group(1) else value))
    used = sorted({s.joint for s in steps if s.joint is not None})
    if used != [0, 1, 2]:
        raise t.error(f"the chain must use each of {', '.join(JOINTS)} once; it uses {used}")
    return tuple(steps)


def _parse_envelope(t: _Table) -> EnvelopeSpec:
    boxes = []
    for b in t.subs("keep_out"):
        box = b.build(BoxSpec, name=b.text("name", f"box {len(boxes)}"))
        if not all(lo < hi for lo, hi in zip(box.min_mm, box.max_mm)):
            raise b.error("min_mm must be below max_mm on every axis")
        boxes.append(box)
    cap = t.sub("base_capsule", optional=True)
    return t.build(EnvelopeSpec, floor_z_mm=t.number("floor_z_mm") if "floor_z_mm" in t else None,
                   base_capsule=cap.build(CapsuleSpec) if cap is not None else None, keep_out=tuple(boxes))


def _parse_legs(t: _Table | None, trims) -> dict[str, MountSpec] | None:
    if t is None:
        return None
    out = {}
    for name in t.keys():
        s = t.sub(name)
        cal = s.path("calibration")
        out[name] = s.build(MountSpec, calibration=cal, trim_deg=trims(name, cal) if cal is not None else {})
    return out


def _parse_gait(t: _Table, legs: dict[str, MountSpec] | None) -> GaitSpec:
    names = sorted(legs) if legs is not None else None
    c, tr = t.sub("crawl"), t.sub("trot")
    order = c.get("order")
    if not isinstance(order, list) or (names is not None and sorted(order) != names):
        raise c.error(f"order must list each leg once ({', '.join(names or ['the leg names'])}), got {order!r}")
    crawl = c.build(CrawlSpec, order=tuple(order))
    if not 0.75 < crawl.duty < 1:
        raise c.error(f"duty {crawl.duty:g}: a crawl needs 0.75 < duty < 1 (one leg at a time, with four-foot phases to sway)")
    pairs = tr.get("pairs")
    flat = [leg for p in pairs for leg in p] if isinstance(pairs, list) and all(isinstance(p, list) for p in pairs) else None
    if flat is None or (names is not None and sorted(flat) != names):
        raise tr.error(f"pairs must hold each leg once ({', '.join(names or ['the leg names'])}), got {pairs!r}")
    trot = tr.build(TrotSpec, pairs=tuple(tuple(p) for p in pairs))
    if not 0 < trot.duty < 1:
        raise tr.error(f"duty {trot.duty:g}: allowed 0 < duty < 1")
    return t.build(GaitSpec, crawl=crawl, trot=trot)


def _parse_firmware(t: _Table, source: str) -> FirmwareSpec:
    hold = t.number("hold_ms", FirmwareSpec.hold_ms)
    relax = t.number("relax_ms", FirmwareSpec.relax_ms)
    if not (hold == int(hold) and relax == int(relax) and 1 <= hold <= relax <= U16_MAX):
        raise DescriptionError(f"{source}: [firmware] needs 0 < hold_ms <= relax_ms <= {U16_MAX}, whole milliseconds, "
                               f"got {hold:g}, {relax:g}")
    return FirmwareSpec(hold_ms=int(hold), relax_ms=int(relax))


def _parse_bridge(t: _Table) -> BridgeSpec:
    baud = t.number("baud", BridgeSpec.baud)
    if baud not in BAUD_RATES:
        raise t.error(f"baud {baud:g} is not a rate the firmware offers: {', '.join(map(str, BAUD_RATES))}")
    return t.build(BridgeSpec, baud=int(baud))


def _parse_physics(t: _Table) -> PhysicsSpec:
    ph = t.build(PhysicsSpec)
    ph = dataclasses.replace(ph, noslip_iterations=int(ph.noslip_iterations))
    if ph.contact_time_constant_s < 2 * ph.timestep_s:
        raise t.error(f"contact_time_constant_s ({ph.contact_time_constant_s:g}) must be at least twice timestep_s "
                      f"({ph.timestep_s:g}), or MuJoCo stiffens it silently")
    return ph


def _parse_imu(t: _Table | None, legs: dict[str, MountSpec] | None, gait: _Table | None, bridge: _Table | None) -> ImuSpec | None:
    if t is None:
        return None
    for key in t.data:  # a misspelt key would otherwise be a silent default
        if key not in ImuSpec.__dataclass_fields__:
            raise t.error(f"unknown key {key!r}; [imu] has {', '.join(ImuSpec.__dataclass_fields__)}")
    address, rate = t.number("address", ImuSpec.address), t.number("rate_hz", ImuSpec.rate_hz)
    if address not in IMU_ADDRESSES:
        raise t.error(f"address {address:g} is not an MPU-6050's: 0x68 (104, AD0 low) or 0x69 (105, AD0 high)")
    if rate not in IMU_RATES_HZ:
        raise t.error(f"rate_hz {rate:g} is not one the firmware reads at: {', '.join(map(str, IMU_RATES_HZ))}")
    imu = t.build(ImuSpec, address=int(address), rate_hz=int(rate))
    if legs is not None and imu.leg not in legs:
        raise t.error(f"leg {imu.leg!r} is not one of the robot's legs: {', '.join(legs)}")
    baud = _parse_bridge(bridge).baud if bridge is not None else BridgeSpec.baud
    commands_hz = gait.number("rate_hz", GaitSpec.rate_hz) if gait is not None else GaitSpec.rate_hz
    need, room = imu.rate_hz * IMU_EXCHANGE_BYTES + commands_hz * COMMAND_EXCHANGE_BYTES, LINE_SHARE * baud / 10
    if need > room:
        raise t.error(f"rate_hz {imu.rate_hz} beside the planner's {commands_hz:g} Hz of commands needs {need:.0f} bytes/s of "
                      f"the leg's line, more than {LINE_SHARE:.0%} of {baud} baud ({room:.0f}): lower rate_hz or raise [bridge] baud")
    return imu
