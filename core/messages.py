"""Every message on the bus and every topic, defined once.

A message type is a msgspec Struct: encoded as JSON on the bus, decoded strictly (unknown
fields, missing fields and wrong types are errors), and its JSON Schema is generated from the
same definition (`schema(Type)`), for the recorder and for anyone reading a recording.

Every message carries ``seq`` (per publisher, from 0) and ``stamp_ns`` (CLOCK_MONOTONIC
nanoseconds, shared by the processes of one machine). Units are the house's: millimetres,
radians, seconds, unless the field name says otherwise (``servo_deg``, ``pulse_us``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache
from typing import Annotated, Any, Literal

import msgspec

from core.spec import TOPIC_ROOT, check_namespace  # noqa: F401 (a robot's name on the bus: the description's rule)

LEGS = ("fl", "fr", "rl", "rr")
GAITS = ("crawl", "trot", "stand")

Seq = Annotated[int, msgspec.Meta(ge=0, description="per-publisher sequence number, from 0")]
Stamp = Annotated[int, msgspec.Meta(ge=0, description="CLOCK_MONOTONIC nanoseconds at publication")]
Vec3 = tuple[float, float, float]
LegName = Literal["fl", "fr", "rl", "rr"]


def now_ns() -> int:
    """The bus clock: CLOCK_MONOTONIC nanoseconds (the same in every process on a machine)."""
    return time.monotonic_ns()


class Message(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    seq: Seq = 0
    stamp_ns: Stamp = 0


class PerLeg3(msgspec.Struct, forbid_unknown_fields=True):
    """Three numbers per leg, e.g. a foot position in that leg's base frame (mm)."""

    fl: Vec3
    fr: Vec3
    rl: Vec3
    rr: Vec3


class PerLegBool(msgspec.Struct, forbid_unknown_fields=True):
    fl: bool
    fr: bool
    rl: bool
    rr: bool


class PerLegFloat(msgspec.Struct, forbid_unknown_fields=True):
    fl: float
    fr: float
    rl: float
    rr: float


class VelocityCommand(Message, kw_only=True, forbid_unknown_fields=True):
    """What the robot should do: body velocity (mm/s, rad/s) in the body frame, the body
    height (mm above the ground; None keeps the current one) and the gait."""

    vx: float = 0.0
    vy: float = 0.0
    yaw_rate: float = 0.0
    body_height: float | None = None
    gait: Literal["crawl", "trot", "stand"] = "trot"


class PoseCommand(Message, kw_only=True, forbid_unknown_fields=True):
    """Body pose while standing: height (mm; None keeps it) and roll, pitch, yaw (rad)."""

    height: float | None = None
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0


class LegCommand(Message, kw_only=True, forbid_unknown_fields=True):
    """Lift one leg and move its foot to ``target`` (mm, in that leg's base frame) while
    standing; ``target`` None puts it back down. ``request_id`` comes back in the leg's state."""

    leg: LegName
    target: Vec3 | None = None
    speed: float = 40.0
    request_id: str = ""


class FootTargets(Message, kw_only=True, forbid_unknown_fields=True):
    """One planner tick: every foot in its own leg's base frame (mm), whether each foot is in
    stance (``contact``), the gait phase (0..1 over a cycle) and each leg's own phase, and the
    static stability margin (mm from the mass centre's ground projection to the edge of the
    support polygon; negative outside). ``body_xyz``/``body_rpy`` are the body pose in the
    planner's odometry frame (where it believes the body is)."""

    gait: str
    mode: Literal["walk", "stand", "halt"]
    feet: PerLeg3
    contact: PerLegBool
    phase: float
    leg_phase: PerLegFloat
    margin_mm: float
    com_xy: tuple[float, float]
    body_xyz: Vec3
    body_rpy: Vec3
    velocity: Vec3  # vx, vy (mm/s), yaw rate (rad/s) actually commanded (after limits)
    # which start of the planner from where the legs said their feet were (0: none yet; a new
    # number each time, after legs lost it): a leg that lost the planner follows only targets
    # whose sync differs from the one it lost, never late ones from before
    sync: int = 0


class ServoCommand(Message, kw_only=True, forbid_unknown_fields=True):
    """A leg node's answer to targets message ``targets_seq`` (stamped ``targets_stamp_ns``,
    so a bridge can measure the pipeline's latency): the joint angles it checked, and the
    same as servo degrees and pulse widths."""

    leg: LegName
    joint_rad: Vec3
    servo_deg: Vec3
    pulse_us: Vec3
    targets_seq: int
    targets_stamp_ns: int = 0


class LegState(Message, kw_only=True, forbid_unknown_fields=True):
    """What a leg node did with targets ``targets_seq``. Anything but ok/clamped means the
    command was not published and the leg holds its last safe pose (``joint_rad``), except
    ``planner_lost``: the leg lost the planner, puts its foot down on its own (``joint_rad`` where
    it is on the way, ``foot_mm`` its foot) and then holds."""

    leg: LegName
    status: Literal["ok", "clamped", "unreachable", "collision", "estop", "invalid", "planner_lost"]
    reason: str = ""
    targets_seq: int = -1
    foot_mm: Vec3 | None = None
    joint_rad: Vec3 | None = None


class BridgeTelemetry(Message, kw_only=True, forbid_unknown_fields=True):
    """A bridge's view of its servos: pulses being driven (0: not driven), the seq of the last
    servo command the servos acknowledged, round-trip time and error counters (a serial
    backend adds the microcontroller's own counts to its own: ``crc_errors`` and
    ``frame_errors`` of both directions, ``rejected`` commands), whether the line is up and
    the microcontroller's STATUS flags (DRIVING, CONFIGURED, HOLD, RELAXED, WATCHDOG_RESET,
    SLEWING) as of its last reply."""

    leg: LegName
    backend: str
    acked_seq: int
    pulse_us: Vec3
    rtt_ms: float | None = None
    crc_errors: int = 0
    frame_errors: int = 0
    timeouts: int = 0
    reconnects: int = 0
    rejected: int = 0
    connected: bool = True
    flags: list[str] = []


class Event(Message, kw_only=True, forbid_unknown_fields=True):
    """Something a person should know: a refusal, a scaled-down command, a dropped message,
    a lost node. ``kind`` is a short machine-readable word."""

    source: str
    kind: str
    level: Literal["info", "warning", "error"] = "info"
    message: str
    detail: dict[str, Any] = {}


class Estop(Message, kw_only=True, forbid_unknown_fields=True):
    """Emergency stop: on ``quadarm/estop/engage`` every leg holds where it is and the planner
    halts, until a message on ``quadarm/estop/release``. The key says which, not a field: the
    router's access list tells the two apart (anyone may engage it; only those who may command
    may release it)."""

    source: str = ""
    reason: str = ""


class SimState(Message, kw_only=True, forbid_unknown_fields=True):
    """Ground truth of the physics world (sim/) after planner tick ``targets_seq``, at simulated
    time ``t_s``. World frame: z up, the ground at z = 0, x forward as the robot stood at the
    start. ``body_vel_mm_s`` is in the world frame, ``body_rate_rad_s`` in the body frame;
    ``foot_slip_mm_s`` is the horizontal speed of each foot at its contact point (0 in the
    air); ``saturated`` names the servos ("fl.t2") that hit their stall torque in the tick;
    ``support_margin_mm`` is the measured mass centre's margin in the polygon of the feet in
    contact; ``other_contact`` names what else touches the floor (a fallen robot)."""

    t_s: float
    targets_seq: int
    body_xyz_mm: Vec3
    body_rpy_rad: Vec3
    body_vel_mm_s: Vec3
    body_rate_rad_s: Vec3
    com_xyz_mm: Vec3
    foot_xyz_mm: PerLeg3
    foot_contact: PerLegBool
    foot_slip_mm_s: PerLegFloat
    joint_torque_nm: PerLeg3
    saturated: list[str] = []
    support_margin_mm: float
    other_contact: list[str] = []


class SimPush(Message, kw_only=True, forbid_unknown_fields=True):
    """A push on the body in the physics world (sim/): ``force_n`` (N, world frame, at the
    body's origin) for ``duration_s`` of simulated time. Only a world node takes it; it says
    ``push`` on quadarm/events when it does (a real robot has none, and nothing answers)."""

    force_n: Vec3
    duration_s: float


class Imu(Message, kw_only=True, forbid_unknown_fields=True):
    """One sample of the body's IMU (the robot description's ``[imu]``), from the bridge of the
    leg whose board has the chip: ``accel`` (m/s^2, what an accelerometer measures: about
    (0, 0, 9.81) standing level) and ``gyro`` (rad/s) in the BODY frame, the chip's rotation
    already applied. ``status`` other than ok: the numbers are the last good sample (zeros if
    none) and say nothing new; "starting" the chip is being set up, "missing" nothing answers at
    its address, "wrong_chip" something else does, "bus_error" the I2C bus failed, "off" the
    firmware was not asked to read it, "lost" the bridge's line to the board is down.
    ``sample_ms`` is the firmware's stamp of the sample (ms since the board's reset) and
    ``count`` the samples it read since it was set up (a gap in it is a sample missed)."""

    leg: LegName
    status: Literal["ok", "starting", "missing", "wrong_chip", "bus_error", "off", "lost"]
    accel: Vec3
    gyro: Vec3
    sample_ms: int | None = None
    count: int = 0


class Attitude(Message, kw_only=True, forbid_unknown_fields=True):
    """The body's attitude estimated from quadarm/imu (gait.attitude): ``roll`` and ``pitch``
    (rad) from level, ``yaw`` (rad) from the heading the estimator started with (there is no
    compass: it drifts slowly), ``rate`` the body's angular rate (rad/s, body frame, the gyro
    less its estimated offset), ``tilt`` (rad) the angle of the body's z axis from vertical (pi:
    upside down). ``starting``: the filter's first seconds, when it trusts the accelerometer
    more; ``accel_ignored``: the accelerometer disagreed with the estimate (a step, a push, a
    fall) and the gyro alone carries it. ``sample_ms`` is the IMU sample's stamp."""

    roll: float
    pitch: float
    yaw: float
    rate: Vec3
    tilt: float
    sample_ms: int | None = None
    starting: bool = False
    accel_ignored: bool = False


class Relax(Message, kw_only=True, forbid_unknown_fields=True):
    """``relax`` True: every bridge lets its servos go limp (the firmware's RELAX) and drives no
    servo command until a Relax with ``relax`` False comes (the planner sends both: a fallen
    robot, then an upright one that was given a fresh command)."""

    relax: bool
    source: str = ""
    reason: str = ""


# --- topics ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Topic:
    key: str  # zenoh key expression; "{leg}" is one of LEGS
    type: type[Message]
    doc: str
    # Who may publish it and who reads it, as identities of the locked bus (core/secure.py
    # turns these into the router's access list, and refuses a topic with no publisher):
    # "planner", "teleop", "leg-{leg}" (on a {leg} topic: that leg's own key only; on any other
    # topic: every leg), "bridge-{leg}", "*" (any authenticated identity), "nodes" (all but the
    # read-only recorder and viewer, which read everything and are not listed).
    publishers: tuple[str, ...] = ()
    subscribers: tuple[str, ...] = ()
    # On a tick's path (the planner's targets, the legs' servo commands) or a stop: a publisher
    # sends it at zenoh's highest data priority (REAL_TIME: ahead of the other messages waiting on
    # the same link). core.bus applies it (URGENT_QOS).
    urgent: bool = False

    def of(self, leg: str) -> str:
        return self.key.format(leg=leg)

    @property
    def wildcard(self) -> str:
        return self.key.replace("{leg}", "*")


# A command from the bus lapses after the robot description's command_lease_s (0.5 s by
# default) unless repeated: a commander repeats its current one this often (core.bus.Repeater).
COMMAND_REPEAT_HZ = 20.0
_CMD = dict(publishers=("planner", "teleop"), subscribers=("planner",))
CMD_VELOCITY = Topic("quadarm/cmd/velocity", VelocityCommand, "body velocity, height and gait, to the planner", **_CMD)
CMD_POSE = Topic("quadarm/cmd/pose", PoseCommand, "body pose while standing, to the planner", **_CMD)
CMD_LEG = Topic("quadarm/cmd/leg", LegCommand, "move one lifted leg while standing, to the planner", **_CMD)
GAIT_TARGETS = Topic("quadarm/gait/targets", FootTargets, "all four foot targets, one message per planner tick",
                     publishers=("planner",), subscribers=("leg-{leg}",), urgent=True)
LEG_SERVO = Topic("quadarm/leg/{leg}/servo", ServoCommand, "checked joint angles and servo commands, to that leg's bridge",
                  publishers=("leg-{leg}",), subscribers=("bridge-{leg}",), urgent=True)
LEG_STATE = Topic("quadarm/leg/{leg}/state", LegState, "what that leg node did with each targets message",
                  publishers=("leg-{leg}",), subscribers=("planner", "teleop"))
BRIDGE_TELEMETRY = Topic("quadarm/bridge/{leg}/telemetry", BridgeTelemetry, "what that leg's servos are doing",
                         publishers=("bridge-{leg}",))
EVENTS = Topic("quadarm/events", Event, "refusals, scaled commands, dropped messages, lost nodes",
               publishers=("nodes",), subscribers=("teleop",))
ESTOP_ENGAGE = Topic("quadarm/estop/engage", Estop, "emergency stop: every leg holds, the planner halts (latched)",
                     publishers=("*",), subscribers=("planner", "leg-{leg}"), urgent=True)
ESTOP_RELEASE = Topic("quadarm/estop/release", Estop, "lets an engaged estop go (only those who may command)",
                      publishers=_CMD["publishers"], subscribers=("planner", "leg-{leg}"))

# the physics world stands in for the bridges; walk (which runs it) refuses --secure, so on the
# locked bus any node identity may host it, the read-only recorder and viewer not
SIM_STATE = Topic("quadarm/sim/state", SimState, "ground truth of the physics world, one message per planner tick",
                  publishers=("nodes",))
SIM_PUSH = Topic("quadarm/sim/push", SimPush, "a push on the body, to the physics world's node only",
                 publishers=("teleop",))  # a commander says it (on a locked bus, as teleop)

IMU = Topic("quadarm/imu", Imu, "the body's acceleration and angular rate, from the bridge of the board with the IMU",
            publishers=("bridge-{leg}",), subscribers=("planner",))

ATTITUDE = Topic("quadarm/attitude", Attitude, "roll, pitch, yaw and rates of the body, estimated from quadarm/imu",
                 publishers=("nodes",), subscribers=("planner",))

RELAX = Topic("quadarm/relax", Relax, "the servos go limp (a fallen robot) or may be driven again",
              publishers=("planner",), subscribers=("bridge-{leg}",))

TOPICS = (CMD_VELOCITY, CMD_POSE, CMD_LEG, GAIT_TARGETS, LEG_SERVO, LEG_STATE, BRIDGE_TELEMETRY, EVENTS, ESTOP_ENGAGE,
          ESTOP_RELEASE, SIM_STATE, SIM_PUSH, IMU, ATTITUDE, RELAX)
ALIVE = "quadarm/alive/{node}"  # liveliness tokens: quadarm/alive/planner, quadarm/alive/leg/fl, ...


# --- namespaces: one robot's keys among many ------------------------------------------------
# A robot with a namespace (a class's robot "rex") has every key of its own under that name:
# rex/quadarm/gait/targets, rex/quadarm/alive/planner. With no namespace the keys are as above.
# Every key that goes on the bus is built by key_in, and read back by split_key.

ROOT = TOPIC_ROOT  # every topic key starts with it
ANY_ROBOT = "*"  # the namespace chunk of a key expression that stands for every namespaced robot


def key_in(namespace: str | None, key: str) -> str:
    """The key (or key expression) ``key`` of robot ``namespace``; None: the robot with no
    namespace, whose keys are the topics' own. ``ANY_ROBOT`` makes an expression for every
    namespaced robot.

    >>> key_in(None, "quadarm/gait/targets"), key_in("rex", "quadarm/gait/targets")
    ('quadarm/gait/targets', 'rex/quadarm/gait/targets')
    """
    return key if namespace is None else f"{namespace}/{key}"


def keys_in(namespace: str | None, key: str, all_robots: bool = False) -> tuple[str, ...]:
    """The key expressions for ``key`` of one robot, or with ``all_robots`` of every robot on
    the bus (the one with no namespace and each namespaced one).

    >>> keys_in(None, "quadarm/**", all_robots=True)
    ('quadarm/**', '*/quadarm/**')
    """
    if all_robots:
        return (key, key_in(ANY_ROBOT, key))
    return (key_in(namespace, key),)


def split_key(key: str) -> tuple[str | None, str]:
    """(namespace, the key as the robot with no namespace has it) of a key from the bus; the
    namespace is None for a key of the robot with no namespace (and for a key that is no
    quadarm key at all, which comes back as it is).

    >>> split_key("rex/quadarm/leg/fl/servo"), split_key("quadarm/estop")
    (('rex', 'quadarm/leg/fl/servo'), (None, 'quadarm/estop'))
    """
    if key == ROOT or key.startswith(ROOT + "/"):
        return None, key
    ns, sep, rest = key.partition("/")
    if sep and (rest == ROOT or rest.startswith(ROOT + "/")):
        return ns, rest
    return None, key


def topic_for_key(key: str) -> Topic | None:
    """The topic a concrete key belongs to, in any robot's namespace (quadarm/leg/fl/servo and
    rex/quadarm/leg/fl/servo -> LEG_SERVO); `split_key` says whose it is."""
    parts = split_key(key)[1].split("/")
    for t in TOPICS:
        tp = t.key.split("/")
        if len(tp) == len(parts) and all(a == b or (a == "{leg}" and b in LEGS) for a, b in zip(tp, parts)):
            return t
    return None


@lru_cache(maxsize=1024)
def topic_and_leg(key: str) -> tuple[Topic | None, str | None]:
    """The topic of a concrete key (any robot's) and, on a {leg} topic, the leg
    (quadarm/leg/fl/servo -> LEG_SERVO, "fl"); cached, for the viewers that look up every message's key."""
    topic = topic_for_key(key)
    leg = next((p for p in split_key(key)[1].split("/") if p in LEGS), None) if topic is not None and "{leg}" in topic.key else None
    return topic, leg


# --- encoding -------------------------------------------------------------------------------

_encoder = msgspec.json.Encoder()
_decoders: dict[type, msgspec.json.Decoder] = {}


class DecodeError(ValueError):
    """A payload that is not valid JSON of the expected message type."""


def encode(msg: Message) -> bytes:
    return _encoder.encode(msg)


def decoder(type_: type[Message]) -> msgspec.json.Decoder:
    """The decoder of a message type, made once. Making one reads the type's annotations
    (about a millisecond): a subscriber asks for it when it subscribes, so that its first
    message (on the hot path, a planner tick) does not pay for it."""
    dec = _decoders.get(type_)
    if dec is None:
        dec = _decoders[type_] = msgspec.json.Decoder(type_)
    return dec


def decode(data: bytes | bytearray | memoryview, type_: type[Message]) -> Message:
    dec = _decoders.get(type_) or decoder(type_)
    try:
        return dec.decode(bytes(data))
    except (msgspec.DecodeError, msgspec.ValidationError) as e:
        raise DecodeError(f"not a valid {type_.__name__}: {e}") from None


def schema(type_: type[Message]) -> dict:
    """JSON Schema (draft 2020-12) of a message type, with its definitions inlined under $defs."""
    return msgspec.json.schema(type_)
