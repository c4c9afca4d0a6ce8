"""The gait planner as a pure step function: ``step(state, command, dt) -> (state, tick)``.

No clock, no bus: the node around it owns both, so a test drives it tick by tick.

How it works:
- Feet live in the *world* (odometry) frame, the ground at z = 0. A foot in stance keeps its
  world position exactly; the body moves over it. That is what "no slip" means.
- The gait is a cycle phase in [0, 1); each leg has its own phase offset and is in stance
  for the first ``duty`` of its cycle. At lift-off the foot leaves from where it is; it lands
  where, at mid-stance, it will be under its neutral position (Raibert placement), predicted
  from the commanded velocity and updated every tick.
- Swing: horizontal minimum-jerk blend (zero velocity and acceleration at both ends), height
  h (1 - cos 2 pi s) / 2: zero vertical velocity at lift-off and touch-down.
- Crawl: the body sways so that the mass centre is at the point nearest to where it would be
  that lies inside the triangle of the three stance feet with the margin; between swings
  (all four feet down) it blends to the next triangle's point.
- Velocity commands are ramped (acceleration limits), then scaled down where the feet would
  leave any leg's workspace or a joint would have to turn faster than the servo can; the
  scaling is reported as an event.
- Start and stop: with zero velocity the legs keep stepping until every foot has landed at
  its neutral place, then the cycle pauses with all feet down. A gait change stops the robot
  that way first, and starts the new gait from rest.
- Leases: a velocity, pose or leg command that came over the bus says when it came (on the
  planner's own clock, ``PlannerState.t``); ``command_lease_s`` after that, unless repeated, it
  lapses: the velocity goes to zero (the normal ramp: the robot comes to a stand), the pose
  back to level, a lifted leg back down, and the planner says so once (``command_expired``;
  not for a command that asked for none of these, as a commander's last stop).
  A local command (no arrival time) does not lapse.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from core.messages import LEGS
from core.transforms import rpy_rotation, rpy_rotation_rows
from gait.robot import Robot

from . import support

MODES = ("walk", "stand", "halt")


# --- configuration --------------------------------------------------------------------------


@dataclass(frozen=True)
class Gait:
    name: str
    period_s: float
    duty: float
    offsets: dict[str, float]  # phase at which each leg's stance begins
    margin_mm: float | None = None  # crawl: the static margin to keep by swaying
    sideways_stride: float = 1.0  # the walk frame's sideways speed, of the accepted one (core.spec.TrotSpec)

    def leg_phase(self, phase: float, leg: str) -> float:
        return (phase - self.offsets[leg]) % 1.0

    def in_stance(self, phase: float, leg: str) -> bool:
        return self.leg_phase(phase, leg) < self.duty

    def all_down_windows(self) -> list[tuple[float, float]]:
        """Phase intervals in which every leg is in stance."""
        grid = np.linspace(0, 1, 2001)[:-1]
        # in_stance on the whole grid at once (numpy's % on floats is Python's: the same phases)
        down = (((grid[:, None] - np.array([self.offsets[l] for l in LEGS])) % 1.0) < self.duty).all(axis=1)
        edge = np.concatenate(([False], down, [False]))
        starts = np.flatnonzero(edge[1:] & ~edge[:-1])  # grid points where all legs come down
        ends = np.flatnonzero(~edge[1:] & edge[:-1])  # the first grid point after (len(grid): 1.0)
        return [(grid[a], grid[b] if b < len(grid) else 1.0) for a, b in zip(starts, ends)]


def gaits_from_robot(robot: Robot) -> dict[str, Gait]:
    """The crawl and the trot of the robot's ``[gait]`` (checked by `core.spec`: each leg once,
    a crawl's duty above 0.75)."""
    crawl, trot = robot.gait.crawl, robot.gait.trot
    swing = 1.0 - crawl.duty
    gap = 0.25 - swing
    # swing k starts at gap + k/4; stance starts where the swing ends
    crawl_off = {leg: (gap + k * 0.25 + swing) % 1.0 for k, leg in enumerate(crawl.order)}
    trot_off = {leg: (k * 0.5) % 1.0 for k, pair in enumerate(trot.pairs) for leg in pair}
    return {
        "crawl": Gait("crawl", crawl.period_s, crawl.duty, crawl_off, crawl.margin_mm),
        "trot": Gait("trot", trot.period_s, trot.duty, trot_off, sideways_stride=trot.sideways_stride),
    }


# --- commands and state -----------------------------------------------------------------------


@dataclass(frozen=True)
class Command:
    """What the node hands the planner each tick (from the bus messages it has)."""

    vx: float = 0.0
    vy: float = 0.0
    yaw_rate: float = 0.0
    gait: str = "trot"  # crawl | trot | stand
    height: float | None = None
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    leg_target: tuple[str, tuple[float, float, float] | None] | None = None  # stand mode: (leg, target in leg frame or None)
    leg_speed: float = 40.0  # mm/s, the lifted foot's mean speed (capped at what the servos follow)
    halt: str = ""  # non-empty: stop and set every foot down (a lost or silent leg), a single-leg move's too, with the reason
    freeze: str = ""  # non-empty: every foot and the body stay exactly where they are (estop, resync), with the reason
    land: bool = False  # with freeze: a foot in the air meanwhile goes straight down (waiting for a fresh command)
    # rad/s added to the yaw rate of the walk frame after the limits and the ramp, while walking:
    # a heading controller's correction (gait.attitude.HeadingHold; small, it bounds it)
    yaw_trim: float = 0.0
    # roll, pitch (rad) added to the body's attitude in every gait but a halt: a levelling
    # controller's (gait.attitude.BodyLevel), against the ground's tilt; rate-limited as a pose
    level: tuple[float, float] = (0.0, 0.0)
    # roll, pitch (rad) of the ground against level (the same controller's estimate, in whole
    # steps): the planner stands and walks on the stance it plans for it (`Planner.stance_for`)
    ground: tuple[float, float] = (0.0, 0.0)
    # when the bus last brought each part (the planner's clock, PlannerState.t); None: a local
    # command, which does not lapse
    velocity_at: float | None = None
    pose_at: float | None = None
    leg_at: float | None = None


LEASED = ("velocity", "pose", "leg")  # the parts of a Command that lapse

@dataclass(frozen=True)
class Stance:
    """How the robot stands on ground tilted by ``ground`` (roll, pitch against level, rad): the
    body turned by ``level`` (roll, pitch) against the ground, ``height`` above it, each foot's
    neutral place under the walk frame (``neutral``, x, y mm) and the body's origin ``shift``
    (x, y mm, walk frame) from where the mass centre's point puts it: on tilted ground the
    planner's mass centre (``com_world``) is where gravity projects it, uphill of the point
    under it along the ground's normal."""

    ground: tuple[float, float]
    level: tuple[float, float]
    height: float
    neutral: tuple[tuple[float, float], ...]  # per leg, in LEGS order
    shift: tuple[float, float] = (0.0, 0.0)


@dataclass
class Swing:
    start: np.ndarray  # world position at lift-off
    target: np.ndarray  # predicted touch-down, updated every tick
    descend_from: np.ndarray | None = None  # halted: where the straight descent began
    descend_t: float = 0.0


@dataclass
class LegMove:
    """A stand-mode single-leg move: shift, lift and move, hold, put down, unshift.
    ``target_leg``: the requested foot position in the leg's base frame."""

    leg: str
    target_leg: np.ndarray
    stage: str  # shift | move | hold | return | unshift
    start: np.ndarray
    goal: np.ndarray
    t: float = 0.0
    duration: float = 1.0
    speed: float = 40.0  # mm/s, the foot's mean speed while it moves


@dataclass
class PlannerState:
    t: float
    gait: str
    phase: float
    paused: bool
    mode: str
    odom: np.ndarray  # walk frame in the world: x, y (mm), yaw (rad)
    vel: np.ndarray  # vx, vy (mm/s), yaw rate (rad/s) in use (ramped, scaled)
    height: float
    rpy: np.ndarray
    com_world: np.ndarray  # where the planner puts the mass centre (x, y), world
    feet: dict[str, np.ndarray]  # world positions
    swings: dict[str, Swing]
    window_start: np.ndarray | None = None  # crawl: mass centre where a four-foot blend began
    window_phase: float = 0.0  # ... and the phase at which it began
    pose_scale: float = 1.0
    pose_for: tuple | None = None
    accel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_for: tuple | None = None
    braked_for: tuple | None = None
    pending_gait: str | None = None
    scale: float = 1.0
    scaled_for: tuple | None = None
    height_for: float | None = None  # the out-of-range body height last said
    leg_move: LegMove | None = None
    halted: str = ""
    lapsed: tuple[tuple[str, float], ...] = ()  # (part, its arrival time) of the lapsed commands already said
    stance: Stance | None = None  # on tilted ground (None: level ground, the description's stance)
    restep: bool = False  # the stance changed: the feet step to its neutral places, even standing
    shift: tuple[float, float] = (0.0, 0.0)  # the body origin's shift in use (walk frame), moving to the stance's
    height_held: bool = False  # the body's height was held back last tick: a foot would have left its reach

    def copy(self) -> "PlannerState":
        # field by field, not dataclasses.replace (which inspects the fields on every call:
        # this runs once per tick)
        new = object.__new__(PlannerState)
        new.__dict__.update(self.__dict__)
        new.odom, new.vel, new.accel = self.odom.copy(), self.vel.copy(), self.accel.copy()
        new.rpy, new.com_world = self.rpy.copy(), self.com_world.copy()
        new.feet = {k: v.copy() for k, v in self.feet.items()}
        new.swings = {k: Swing(s.start.copy(), s.target.copy(), None if s.descend_from is None else s.descend_from.copy(), s.descend_t)
                      for k, s in self.swings.items()}
        new.window_start = None if self.window_start is None else self.window_start.copy()
        new.leg_move = None if self.leg_move is None else replace(self.leg_move)
        return new


@dataclass
class Tick:
    """One planner output: foot targets in each leg's base frame (mm), contact, phases,
    the static margin, and what happened (events: (kind, level, message, detail))."""

    feet_leg: dict[str, np.ndarray]
    feet_world: dict[str, np.ndarray]
    contact: dict[str, bool]
    phase: float
    leg_phase: dict[str, float]
    margin_mm: float
    com_xy: np.ndarray
    body_xyz: np.ndarray
    body_rpy: np.ndarray
    velocity: np.ndarray
    gait: str
    mode: str
    events: list[tuple[str, str, str, dict]] = field(default_factory=list)


# --- helpers -----------------------------------------------------------------------------------


def _rot2(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def _advance(odom: np.ndarray, vel: np.ndarray, dt: float) -> np.ndarray:
    """Integrate a body-frame velocity over dt (exact for constant velocity: an arc)."""
    return np.array(_advance_f(odom, vel, dt))


def _stepped(vel: np.ndarray, gait: Gait) -> np.ndarray:
    """The velocity the walk frame moves at: the accepted one, its sideways part times the
    gait's calibrated ``sideways_stride`` (the feet are placed in that frame; ``PlannerState.vel``
    stays the accepted velocity)."""
    return vel if gait.sideways_stride == 1.0 else vel * (1.0, gait.sideways_stride, 1.0)


def _floats(v) -> list:
    return v.tolist() if isinstance(v, np.ndarray) else v


def _advance_f(odom, vel, dt: float) -> tuple[float, float, float]:
    """`_advance` on plain floats: (x, y, yaw)."""
    x, y, yaw = _floats(odom)
    vx, vy, w = _floats(vel)
    if abs(w) < 1e-9:
        dx, dy = vx * dt, vy * dt
    else:
        a = w * dt
        s, c = math.sin(a), math.cos(a)
        dx = (vx * s - vy * (1 - c)) / w
        dy = (vx * (1 - c) + vy * s) / w
    c0, s0 = math.cos(yaw), math.sin(yaw)
    return x + c0 * dx - s0 * dy, y + s0 * dx + c0 * dy, yaw + w * dt


def _carried(p, old_odom, new_odom) -> np.ndarray:
    """A world point (x, y) fixed in the walk frame, carried from one odometry pose to the next."""
    (px, py), (ax, ay, ayaw), (bx, by, byaw) = p.tolist(), old_odom.tolist(), new_odom.tolist()
    x, y = _turn(byaw, *_turn(-ayaw, px - ax, py - ay))
    return np.array([bx + x, by + y])


def _turn(a: float, x: float, y: float) -> tuple[float, float]:
    """`_rot2(a) @ (x, y)` on plain floats."""
    c, s = math.cos(a), math.sin(a)
    return c * x - s * y, s * x + c * y


def _min_jerk(s: float) -> float:
    s = min(1.0, max(0.0, s))
    return s * s * s * (10 - 15 * s + 6 * s * s)


def _smoothstep(s: float) -> float:
    s = min(1.0, max(0.0, s))
    return s * s * (3 - 2 * s)


# --- the planner -------------------------------------------------------------------------------


class Planner:
    """Configuration and precomputation for one robot; `step` is pure."""

    def __init__(self, robot: Robot):
        self.robot = robot
        g = robot.gait
        self.rate_hz = g.rate_hz
        self.step_height = g.step_height_mm
        self.max_accel = g.max_accel_mm_s2
        self.max_yaw_accel = g.max_yaw_accel_rad_s2
        self.command_lease_s = g.command_lease_s
        self.gaits = gaits_from_robot(robot)
        self.neutral_body = robot.neutral_feet_body()  # body frame, z = -height
        self.com_body = robot.body.com_mm[:2].copy()
        self.height_range = self._height_range()
        self.max_leg_speed = self._max_leg_speed()
        self._feasible_cache: dict[tuple, float] = {}
        self._scale_last: tuple | None = None
        self._com_body_f = tuple(self.com_body.tolist())
        self._mounts_f = {n: (math.cos(mt.yaw), math.sin(mt.yaw), tuple(map(float, mt.xyz))) for n, mt in robot.mounts.items()}
        self._neutral_f = {n: tuple(map(float, self.neutral_body[n][:2])) for n in LEGS}
        self._stance_cache: dict[tuple, Stance | None] = {}

    # -- start ---------------------------------------------------------------------------------

    def initial_state(self, gait: str = "trot") -> PlannerState:
        h = self.robot.stance_height_mm
        feet = {n: np.array([p[0], p[1], 0.0]) for n, p in self.neutral_body.items()}
        return PlannerState(
            t=0.0, gait=gait if gait in self.gaits else "trot", phase=self._window_phase(gait if gait in self.gaits else "trot"),
            paused=True, mode="stand", odom=np.zeros(3), vel=np.zeros(3), height=h, rpy=np.zeros(3),
            com_world=self.com_body.copy(), feet=feet, swings={},
        )

    def _window_phase(self, gait: str) -> float:
        """A phase in the middle of a four-foot window of the gait."""
        a, b = max(self.gaits[gait].all_down_windows(), key=lambda w: w[1] - w[0])
        return 0.5 * (a + b)

    # -- geometry ------------------------------------------------------------------------------

    def body_pose(self, st: PlannerState) -> tuple[np.ndarray, np.ndarray]:
        """Body origin (world, mm) and rotation (world from body)."""
        R = rpy_rotation(st.rpy[0], st.rpy[1], st.odom[2] + st.rpy[2])
        com_offset = R[:2, :2] @ self.com_body
        xy = st.com_world - com_offset + _rot2(st.odom[2]) @ st.shift
        return np.array([xy[0], xy[1], st.height]), R

    def feet_in_legs(self, st: PlannerState, feet_world: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
        fw = st.feet if feet_world is None else feet_world
        origin, R = self._pose_floats(st.rpy, float(st.odom[2]), st.com_world, st.height, st.shift)
        return {n: np.array(self._to_leg(n, fw[n], origin, R)) for n in LEGS}

    # body_pose and feet_in_legs in plain floats, for what runs every tick (numpy's overhead on
    # 3-vectors was most of a tick's cost)

    def _pose_floats(self, rpy, odom_yaw: float, com_world, height: float, shift=(0.0, 0.0)):
        """`body_pose` of a body at odometry yaw odom_yaw: origin (x, y, z), R as rows; shift:
        the stance's (`Stance.shift`, walk frame)."""
        r, p, y = rpy.tolist()
        R = rpy_rotation_rows(r, p, odom_yaw + y)
        cx, cy = self._com_body_f
        x, y = com_world.tolist()
        sx, sy = _turn(odom_yaw, *shift) if shift[0] or shift[1] else (0.0, 0.0)
        return (x - (R[0][0] * cx + R[0][1] * cy) + sx, y - (R[1][0] * cx + R[1][1] * cy) + sy, float(height)), R

    def _to_leg(self, leg: str, p_world, origin, R) -> tuple[float, float, float]:
        """A world point in leg's base frame, the body at (origin, R) from `_pose_floats`."""
        px, py, pz = p_world.tolist()
        dx, dy, dz = px - origin[0], py - origin[1], pz - origin[2]
        bx = dx * R[0][0] + dy * R[1][0] + dz * R[2][0]
        by = dx * R[0][1] + dy * R[1][1] + dz * R[2][1]
        bz = dx * R[0][2] + dy * R[1][2] + dz * R[2][2]
        c, s, (mx, my, mz) = self._mounts_f[leg]
        vx, vy = bx - mx, by - my
        return vx * c + vy * s, -vx * s + vy * c, bz - mz

    def neutral_xy(self, st: PlannerState, leg: str) -> tuple[float, float]:
        """The leg's neutral foot (x, y) under the walk frame: the description's, or its slope stance's."""
        return self._neutral_f[leg] if st.stance is None else st.stance.neutral[LEGS.index(leg)]

    # -- tilted ground ---------------------------------------------------------------------------

    STANCE_STEPS_MM = (5.0, 5.0)  # the grid of the feet's neutral places searched on a slope: along, out
    STANCE_REACH_MM = (35.0, -10.0, 30.0)  # ... at most this far along the ground's x, and in and out of the leg
    SHIFT_RATE_MM_S = 20.0  # how fast the body's origin moves to a new stance's shift
    STANCE_LEVELS = (1.0, 0.95, 0.9, 0.85, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1)  # the fractions of the tilt tried

    def stance_for(self, ground, gait: Gait, vel=(0.0, 0.0)) -> Stance | None:
        """The stance on ground tilted by ``ground`` (roll, pitch rad against level, walk frame)
        for walking ``gait`` at ``vel`` (x, y mm/s; zero: standing), None on level ground.

        The body is turned against the ground by as much of the tilt as can be taken (all of it,
        else 95 %, 90 % and so on: ``level``), at the body height (at most the description's stance
        height, searched downward mm by mm) at which every leg's base capsule and the body's box
        stay above the ground, and each foot's neutral place is the one nearest the description's
        (moved along the ground's x and in or out of its leg) from which the foot reaches,
        unclamped, the ends and the middle of its stance stride (the feasibility check's stride)
        and the top of its swing, and a steady walk at ``vel`` is feasible (`feasible`) from them. Gravity projects the mass centre downhill of the point under it:
        the body's origin is moved uphill by as much (``shift``)."""
        gr, gp = (float(v) for v in ground)
        if not (math.isfinite(gr) and math.isfinite(gp)) or (gr == 0.0 and gp == 0.0):
            return None
        speed = math.hypot(*(float(v) for v in vel[:2]))
        key = self._stance_key(ground, gait, vel)
        if key in self._stance_cache:
            return self._stance_cache[key]
        ux, uy = (float(vel[0]) / speed, float(vel[1]) / speed) if speed > 1e-9 else (1.0, 0.0)
        half = 0.5 * 1.15 * gait.duty * gait.period_s * speed  # `feasible`'s margin on the speed
        step = 1.05 * self.step_height
        along, inner, outer = self.STANCE_REACH_MM
        da, de = self.STANCE_STEPS_MM
        cands = np.array([(a, e) for a in np.arange(-along, along + 1e-9, da) for e in np.arange(inner, outer + 1e-9, de)])
        cands = cands[np.argsort(np.abs(cands).sum(axis=1), kind="stable")]  # the nearest first
        pts = [(0.0, 0.0, 0.0), (0.0, 0.0, step)] + ([(half * ux, half * uy, 0.0), (-half * ux, -half * uy, 0.0)] if half else [])
        pts = np.array(pts)
        g = np.array(rpy_rotation(gr, gp, 0.0))
        u = g.T @ np.array([0.0, 0.0, -1.0])  # gravity in the ground's frame
        com3 = np.asarray(self.robot.body.com_mm, dtype=float)
        h0, (h_lo, _) = self.robot.stance_height_mm, self.height_range
        for k in self.STANCE_LEVELS:
            lr, lp = -k * gr, -k * gp
            R = rpy_rotation(lr, lp, 0.0)  # the body in the ground's frame
            best = None
            for h in np.arange(h0, h_lo - 1e-9, -1.0):
                if self._ground_clearance(R, h) < 0:
                    continue
                c = R @ com3
                shift = -c[:2] + (R[:2, :2] @ self.com_body) + (h + c[2]) * u[:2] / u[2]
                origin = self.com_body - R[:2, :2] @ self.com_body + shift  # the body's origin from the walk frame's centre
                placed = [self._foot_places(n, cands, pts, R, origin, h) for n in LEGS]
                if all(len(p) for p in placed):
                    cost = sum(abs(p[0][0] - self._neutral_f[n][0]) + abs(p[0][1] - self._neutral_f[n][1]) for n, p in zip(LEGS, placed))
                    if best is None or cost < best[0] - 1e-9:
                        best = (cost, float(h), placed, (float(shift[0]), float(shift[1])))
                    if cost == 0.0:  # the description's own places: nothing lower does better
                        break
            if best is None:
                continue
            # a walk: the first places whose steady cycle the legs follow (a leg that does not
            # takes its next place)
            pick = dict.fromkeys(LEGS, 0)
            for _ in range(self.STANCE_TRIES if half else 1):
                out = Stance((gr, gp), (float(lr), float(lp)), best[1],
                             tuple(tuple(map(float, best[2][i][pick[n]])) for i, n in enumerate(LEGS)), best[3])
                # (at its level, and with none: the body levels only as far as its feet reach)
                v3 = np.array([float(vel[0]), float(vel[1]), 0.0])
                failing = sorted({n for o in (out, replace(out, level=(0.0, 0.0)))
                                  for n in self.failing_legs(gait, v3, out.height, self.step_height, o)}) if half else []
                if not failing:
                    break
                for n in failing:
                    pick[n] += 1
                if any(pick[n] >= len(best[2][LEGS.index(n)]) for n in failing):
                    break
            if not failing:
                break
        else:
            out = Stance((gr, gp), (0.0, 0.0), h0, tuple(self._neutral_f[n] for n in LEGS))
        if len(self._stance_cache) > 256:
            self._stance_cache.clear()
        self._stance_cache[key] = out
        return out

    STANCE_TRIES = 12  # a walk's stance: how many places per leg are tried for its steady cycle

    @staticmethod
    def _stance_key(ground, gait: Gait, vel) -> tuple:
        return (round(float(ground[0]), 4), round(float(ground[1]), 4), gait.name,
                round(math.hypot(float(vel[0]), float(vel[1])), 1), round(math.atan2(float(vel[1]), float(vel[0])), 3))

    def _foot_places(self, leg: str, cands: np.ndarray, pts: np.ndarray, R: np.ndarray, origin: np.ndarray,
                     h: float) -> np.ndarray:
        """The candidates (along the ground's x, out of the leg) whose places, with pts
        (offsets in the ground's frame) about them, the leg reaches unclamped (with the body
        turned by R against the ground and with it parallel to the ground), in their order:
        (k, 2) places (x, y) under the walk frame."""
        mt = self.robot.mounts[leg]
        out = np.array([math.cos(mt.yaw), math.sin(mt.yaw)])
        places = self.neutral_body[leg][:2] + cands[:, :1] * np.array([1.0, 0.0]) + cands[:, 1:] * out
        rel = np.concatenate([np.broadcast_to((places - origin)[:, None, :], (len(places), len(pts), 2)),
                              np.full((len(places), len(pts), 1), -h)], axis=-1) + pts
        ok = np.ones(len(places), dtype=bool)
        for turn in (R, np.eye(3)):  # levelled, and not yet (the body levels once the feet are there)
            r = self.robot.legs[leg].inverse(mt.to_leg((rel @ turn).reshape(-1, 3)))  # R^T: the ground's frame to the body's
            ok &= (r.ok & ~r.clamped).reshape(len(places), len(pts)).all(axis=1)
        return places[ok]

    def _ground_clearance(self, R: np.ndarray, h: float) -> float:
        """How far above the ground (mm) the lowest point of the legs' base capsules and of the
        body's box is, the body at height h turned by R against the ground."""
        low = math.inf
        for n in LEGS:
            cap = self.robot.legs[n].envelope.base
            if cap is not None:
                ends = self.robot.mounts[n].to_body(np.array([cap.p0, cap.p1], dtype=float)) @ R.T
                low = min(low, float(ends[:, 2].min()) + h - cap.radius)
        lo, hi = self.robot.body.box_lo, self.robot.body.box_hi
        corners = np.array([(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]) @ R.T
        return min(low, float(corners[:, 2].min()) + h)

    def nominal_com(self, st: PlannerState, odom=None) -> np.ndarray:
        """Where the mass centre is with no sway: over the walk frame's centre."""
        x, y, yaw = _floats(st.odom if odom is None else odom)
        dx, dy = _turn(yaw, *self._com_body_f)
        return np.array([x + dx, y + dy])

    def touchdown(self, st: PlannerState, leg: str, t_left: float, gait: Gait) -> np.ndarray:
        """World point where the foot should land so that it passes under its neutral
        position at mid-stance, assuming the current velocity holds."""
        vel = _stepped(st.vel, gait)
        ox, oy, oyaw = _advance_f(st.odom, vel, t_left)
        half = gait.duty * gait.period_s / 2
        ax, ay, ayaw = _advance_f((0.0, 0.0, 0.0), vel, half)
        nx, ny = _turn(ayaw, *self.neutral_xy(st, leg))
        x, y = _turn(oyaw, ax + nx, ay + ny)
        return np.array([ox + x, oy + y, 0.0])

    # -- limits --------------------------------------------------------------------------------

    def _max_leg_speed(self) -> float:
        """The fastest mean speed (mm/s) of a single-leg move that the servos follow: the move's
        minimum-jerk profile peaks at 1.875 times its mean speed, and a joint turning at 80 % of
        its rated speed moves the foot at least that times the shorter link (the lever of the
        elbow, and the shortest the shoulder can have), so no joint is asked for more."""
        return min(0.8 * k.rated_speed * min(k.planar.l1, k.planar.l2) / 1.875 for k in self.robot.legs.values())

    def _height_range(self) -> tuple[float, float]:
        """Body heights at which every neutral foot is reachable as it is."""
        hs = np.linspace(20, 200, 361)
        h0 = self.robot.stance_height_mm
        ok = np.ones(len(hs), dtype=bool)
        for n in LEGS:  # every height at once, one leg at a time
            feet = self.neutral_body[n] + np.outer(h0 - hs, [0.0, 0.0, 1.0])
            r = self.robot.legs[n].inverse(self.robot.mounts[n].to_leg(feet))
            ok &= r.ok & ~r.clamped
        if not ok.any():
            raise ValueError("no body height puts every neutral foot in reach")
        return float(hs[ok].min()), float(hs[ok].max())

    def steady_cycle(self, gait: Gait, vel: np.ndarray, height: float, step_height: float, n: int = 96,
                     stance: Stance | None = None):
        """Every foot over one cycle of a steady walk at vel, in each leg's base frame:
        (n, 4, 3) mm at phases k/n, as the planner would place them (Raibert touch-down,
        minimum-jerk swing, the crawl's sway), computed in closed form; on a slope's
        ``stance``, from its neutral feet, its body turned by its level and shifted.

        A foot in stance at time tau after touch-down sits, in the walk frame, at
        A(beta T / 2 - tau) n (A: the body's motion over a time, n: the neutral foot)."""
        T, duty = gait.period_s, gait.duty
        t_sw = (1 - duty) * T
        zero = np.zeros(3)

        def moved(t, p):  # A(t) applied to a point (x, y)
            o = _advance(zero, vel, t)
            return o[:2] + _rot2(o[2]) @ p

        def back(t, p):  # A(t)^-1 applied to a point
            o = _advance(zero, vel, t)
            return _rot2(-o[2]) @ (p - o[:2])

        phases = np.arange(n) / n
        walk = np.zeros((n, 4, 3))  # feet in the walk frame (ground z = 0)
        down = np.zeros((n, 4), dtype=bool)
        for j, leg in enumerate(LEGS):
            nb = self.neutral_body[leg][:2] if stance is None else np.array(stance.neutral[j])
            lift = moved(-duty * T / 2, nb)  # in the walk frame at lift-off
            td = moved(t_sw + duty * T / 2, nb)  # touch-down, in the same frame
            for i, ph in enumerate(phases):
                psi = gait.leg_phase(ph, leg)
                if psi < duty:
                    walk[i, j, :2] = moved(duty * T / 2 - psi * T, nb)
                    down[i, j] = True
                else:
                    u = (psi - duty) / (1 - duty)
                    world = lift + _min_jerk(u) * (td - lift)
                    walk[i, j, :2] = back(u * t_sw, world)
                    walk[i, j, 2] = step_height * (1 - math.cos(2 * math.pi * u)) / 2
        sway = np.zeros((n, 2))
        if gait.margin_mm is not None:
            c = self.com_body
            for i in range(n):
                if down[i].sum() == 3:
                    tri = walk[i, down[i], :2]
                    sway[i] = support.nearest_with_margin(tri, c, gait.margin_mm)[0] - c
            # four feet down: the planner blends between the neighbouring swings' sway
            for i in range(n):
                if down[i].sum() == 4:
                    a = next(k for k in range(1, n) if down[(i - k) % n].sum() == 3)
                    b = next(k for k in range(1, n) if down[(i + k) % n].sum() == 3)
                    f = _smoothstep(a / (a + b))
                    sway[i] = sway[(i - a) % n] + f * (sway[(i + b) % n] - sway[(i - a) % n])
        body = walk.copy()
        body[..., :2] -= sway[:, None, :]
        body[..., 2] -= height
        if stance is not None:
            R = rpy_rotation(*stance.level, 0.0)
            body[..., :2] -= self.com_body - R[:2, :2] @ self.com_body + np.array(stance.shift)
            body = body @ R  # R^T: the ground's frame to the body's
        return np.stack([self.robot.mounts[leg].to_leg(body[:, j]) for j, leg in enumerate(LEGS)], axis=1), sway

    def feasible(self, gait: Gait, vel: np.ndarray, height: float, step_height: float, stance: Stance | None = None) -> bool:
        return not self.failing_legs(gait, vel, height, step_height, stance)

    def failing_legs(self, gait: Gait, vel: np.ndarray, height: float, step_height: float,
                     stance: Stance | None = None) -> list[str]:
        """Would a steady walk at vel keep every foot, all cycle long, in reach as it is, with
        joint speeds under 80% of the rated servo speed? Checked on `steady_cycle` with 5% to
        spare on the speed and the step height. (The first cycle after a start, from feet at
        neutral, differs from the steady one; `step` therefore reaches a new speed over at
        least one period.)"""
        n = 96
        feet, _ = self.steady_cycle(gait, np.asarray(vel) * 1.15, height, step_height * 1.05, n, stance)
        dt = gait.period_s / n
        out = []
        for j, leg in enumerate(LEGS):
            k = self.robot.legs[leg]
            r = k.inverse(feet[:, j], current=k.inverse(self.robot.stance_foot_mm).angles)
            if not np.all(r.ok & ~r.clamped):
                out.append(leg)
                continue
            dq = np.abs(np.diff(np.concatenate([r.angles, r.angles[:1]]), axis=0)).max()
            if dq / dt > 0.8 * k.rated_speed:
                out.append(leg)
        return out

    def accel_for(self, gait: Gait, target, vel) -> np.ndarray:
        """Acceleration limits (mm/s^2, mm/s^2, rad/s^2) of a ramp from vel to target: the
        configured limits, slowed so that the change takes at least one gait period (the feet
        that stay down from a start until their first swing then drift no further than in a
        steady stride)."""
        d = np.abs(np.asarray(target, dtype=float) - np.asarray(vel, dtype=float))
        lin = min(self.max_accel, max(d[0], d[1], 1.0) / gait.period_s)
        ang = min(self.max_yaw_accel, max(d[2], 0.01) / gait.period_s)
        return np.array([lin, lin, ang])

    def scale_for(self, gait: Gait, cmd_vel: np.ndarray, height: float, stance: Stance | None = None) -> float:
        """The largest factor in (0, 1] by which the command can be walked (bisection), on a
        slope's stance if given (its height then)."""
        if stance is not None:
            height = stance.height
        exact = (gait.name, *np.asarray(cmd_vel, dtype=float).tolist(), height, stance)
        last = self._scale_last  # (one read: the node's bus thread asks too)
        if last is not None and last[0] == exact:  # a walk asks the same every tick
            return last[1]
        key = (gait.name, *np.round(cmd_vel, 3), round(height, 2), stance)
        if key in self._feasible_cache:
            self._scale_last = (exact, self._feasible_cache[key])
            return self._feasible_cache[key]
        if not np.any(cmd_vel) or self.feasible(gait, cmd_vel, height, self.step_height, stance):
            s = 1.0
        else:
            lo, hi = 0.0, 1.0
            for _ in range(10):
                mid = 0.5 * (lo + hi)
                if self.feasible(gait, cmd_vel * mid, height, self.step_height, stance):
                    lo = mid
                else:
                    hi = mid
            s = lo
        if len(self._feasible_cache) > 4096:
            self._feasible_cache.clear()
        self._feasible_cache[key] = s
        self._scale_last = (exact, s)
        return s

    # -- the step ------------------------------------------------------------------------------

    def step(self, state: PlannerState, cmd: Command, dt: float) -> tuple[PlannerState, Tick]:
        """Advance by dt seconds under cmd. Pure: state is not modified."""
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {dt}")
        st = state.copy()
        events: list[tuple[str, str, str, dict]] = []
        st.t += dt
        st.height_held = False
        if cmd.freeze:
            if st.halted != cmd.freeze:
                events.append(("halt", "warning", f"planner holds still: {cmd.freeze}", {}))
            st.halted, st.mode, st.vel = cmd.freeze, "halt", np.zeros(3)
            if cmd.land:
                self._set_down(st)
                self._descend(st, dt)
            return st, self._tick(st, self.gaits[st.gait], events)
        cmd = self._leases(st, cmd, events)

        # halt: stop where we stand, set every foot in the air down (a swing, a single-leg move);
        # a halt lasts until they have landed
        landing = any(sw.descend_from is not None for sw in st.swings.values())
        if cmd.halt and not st.halted:
            events.append(("halt", "warning", f"planner halts: {cmd.halt}", {}))
        if not cmd.halt and st.halted and not landing:
            events.append(("resume", "info", "planner resumes", {}))
            # every foot is down: the cycle goes on from a four-foot window, as after a resync
            # (from where it halted, a swing the halt set down would start again part-way,
            # its foot jumping to where that swing would be)
            st.phase, st.window_start = self._window_phase(st.gait), None
        st.halted = cmd.halt or (st.halted if landing else "")
        if st.halted:
            self._set_down(st)

        h_req = self._height_request(state, st, cmd, events)  # (it moves below, once the gait of this tick is known)
        requested = cmd.gait if cmd.gait in (*self.gaits, "stand") else st.gait
        want_stand = requested == "stand" or st.halted
        h_req = self._stance_step(st, cmd, requested, want_stand, h_req, dt)
        self._pose_step(state, st, cmd, requested, h_req, dt, events)
        target, gait = self._velocity_step(state, st, cmd, requested, want_stand, h_req, dt, events)

        # the body height: while walking on (a commanded velocity, whose limits were worked out
        # for that height) or standing at rest; a robot coming to a stop takes its last steps at
        # the height it walked at
        target_f = target.tolist()
        if (st.paused and not st.swings) or any(target_f):
            st.height += min(max(h_req - st.height, -40 * dt), 40 * dt)
            # (the body's stance shift too: stepping in place to a stance, the feet step first)
            goal = (0.0, 0.0) if st.stance is None else st.stance.shift
            d = self.SHIFT_RATE_MM_S * dt
            st.shift = tuple(c + min(max(g - c, -d), d) for c, g in zip(st.shift, goal))

        # a guard for what the steady-state limits do not see (a start, a gait change: feet
        # not where a steady stride puts them): brake hard while a foot in stance would leave
        # its leg's reach within GUARD_S at the current velocity
        if st.vel.any() and not st.halted:
            foot = self._leaving_reach(st, self.GUARD_S)
            if foot is not None:
                st.vel *= 0.5
                if st.braked_for != tuple(target):  # say it once per command
                    events.append(("scaled", "warning", f"braking: the {foot} foot would leave its reach", {"leg": foot}))
                st.braked_for = tuple(target)

        # gait change: once at rest (see above)
        if st.pending_gait and st.paused and not st.swings and not st.vel.any():
            new = self.gaits[st.pending_gait]
            st.gait, st.pending_gait = new.name, None
            st.phase = self._window_phase(new.name)
            st.window_start = None  # the crawl's blend starts from here
            events.append(("gait", "info", f"gait changed to {new.name}", {}))
            gait = new

        # pause / resume the cycle
        moving = any(abs(v) > 1e-6 for v in st.vel.tolist()) or any(abs(v) > 1e-6 for v in target_f)
        if st.restep and ((st.paused and self._at_rest(st)) or any(abs(v) > 1e-6 for v in target_f)):
            st.restep = False  # (walking, the feet land at the new places anyway)
        if st.paused and (moving or (st.restep and st.leg_move is None and cmd.leg_target is None)) and not st.halted:
            st.paused = False
        if not st.paused and not st.swings and not moving and self._at_rest(st):
            st.paused, st.restep = True, False
        if st.halted and not st.swings:
            st.paused = True

        # odometry; the mass centre rides along with the walk frame unless placed otherwise
        old = st.odom
        trimmed = cmd.yaw_trim and not st.paused and not st.halted and math.isfinite(cmd.yaw_trim)
        vel = _stepped(st.vel, gait)
        st.odom = _advance(st.odom, vel + (0.0, 0.0, cmd.yaw_trim) if trimmed else vel, dt)
        st.com_world = _carried(st.com_world, old, st.odom)

        if st.halted and st.swings:
            self._descend(st, dt)
        elif st.leg_move is not None or (want_stand and st.paused and cmd.leg_target is not None and not st.halted):
            self._leg_move_step(st, cmd, dt, events)
        elif not st.paused:
            self._gait_step(st, gait, dt, events)
        else:
            self._hold_com(st, dt)

        # (a height asked for is within the neutral feet's range; feet that stopped a little
        # off their neutral places may not reach at its ends)
        if (st.stance is not None or st.rpy[:2].any() or st.height != state.height) and not st.halted:
            self._keep_reach(state, st)
        st.mode = "halt" if st.halted else ("walk" if not st.paused or st.swings else "stand")
        return st, self._tick(st, gait, events)

    def _stance_step(self, st: PlannerState, cmd: Command, requested: str, want_stand: bool, h_req: float, dt: float) -> float:
        """On tilted ground (the command's ``ground``) the stance for it (`stance_for`; kept
        while halted): a new one makes the feet step to its neutral places, standing too (the
        body goes to its height and shift once they are down, or walking). Returns the body
        height to go to: the stance's."""
        if not st.halted:
            ground = cmd.ground if all(map(math.isfinite, cmd.ground)) else (0.0, 0.0)
            vel = (cmd.vx, cmd.vy) if not want_stand and requested in self.gaits and st.leg_move is None else (0.0, 0.0)
            stance = self.stance_for(ground, self.gaits[st.gait], self.stance_velocity(*vel))
            if stance != st.stance:
                st.stance, st.restep = stance, True
        return h_req if st.stance is None else st.stance.height

    @staticmethod
    def stance_velocity(vx: float, vy: float) -> tuple[float, float]:
        """The walking velocity a slope's stance is planned for: the speed rounded up to whole
        10 mm/s (a stance is a search: a few of them, not one per command)."""
        sp = math.hypot(vx, vy) if math.isfinite(vx) and math.isfinite(vy) else 0.0
        speed = math.ceil(sp / 10.0) * 10.0
        return (speed * vx / sp, speed * vy / sp) if sp > 0 else (0.0, 0.0)

    def has_stance(self, ground, gait: str, vel) -> bool:
        """Whether `stance_for` has this stance worked out (a tick that needs it finds it)."""
        return not any(ground) or self._stance_key(ground, self.gaits[gait], vel) in self._stance_cache

    def _height_request(self, state: PlannerState, st: PlannerState, cmd: Command, events) -> float:
        """The body height asked for, clamped to what every neutral foot reaches (said once);
        halted, the height it has (the feet are set down where they are, not at neutral)."""
        h_req = st.height if cmd.height is None or st.halted else float(cmd.height)
        h_lo, h_hi = self.height_range
        if not math.isfinite(h_req):
            h_req = st.height
        if not h_lo <= h_req <= h_hi:
            h_clamped = min(h_hi, max(h_lo, h_req))
            if state.height_for != h_req:  # say it once per request
                events.append(("scaled", "warning", f"body height {h_req:.1f} mm is outside {h_lo:.1f}..{h_hi:.1f} mm; using {h_clamped:.1f}", {"height": h_req}))
            st.height_for = h_req
            h_req = h_clamped
        return h_req

    def _pose_step(self, state: PlannerState, st: PlannerState, cmd: Command, requested: str, h_req: float, dt: float,
                   events) -> None:
        """The body's attitude while standing: towards the commanded roll, pitch and yaw, scaled
        to keep every foot in reach, rate-limited."""
        # (the scalar work of a tick is done on floats: numpy's overhead on 3-vectors made
        # most of its cost; the state keeps its arrays)
        pose = (cmd.roll, cmd.pitch, cmd.yaw) if requested == "stand" and not st.halted else (0.0, 0.0, 0.0)
        if not all(map(math.isfinite, pose)):
            pose = (0.0, 0.0, 0.0)
        rpy_goal = np.array(pose, dtype=float)
        if st.swings or not st.paused:  # the feet step: a pose checked before is checked again at rest
            st.pose_for = None
        if any(pose):
            key = (tuple(rpy_goal), h_req)
            # checked for the feet where they stand once the robot is at rest: a trot coming to
            # a stop has all four feet down between its last steps, whose feet land elsewhere
            if state.pose_for != key and st.paused and not st.swings and st.leg_move is None:
                k = self.pose_scale_for(st, rpy_goal, h_req)
                if k < 1.0:
                    events.append(("scaled", "warning", f"body pose (roll {rpy_goal[0]:.2f}, pitch {rpy_goal[1]:.2f}, yaw {rpy_goal[2]:.2f} rad) "
                                   f"scaled by {k:.2f} to keep every foot in reach", {"scale": k}))
                st.pose_scale, st.pose_for = k, key
            # a pose not yet checked (feet still stepping) waits where the body is
            rpy_goal = rpy_goal * st.pose_scale if st.pose_for == key else st.rpy.copy()
        level = cmd.level if not st.halted and all(map(math.isfinite, cmd.level)) else (0.0, 0.0)
        if st.stance is not None:  # no more than its stance is planned for
            level = tuple(min(max(v, -abs(s)), abs(s)) for v, s in zip(level, st.stance.level))
        if any(level):
            rpy_goal[:2] += level
        if any(pose) or any(level) or st.rpy.any():
            st.rpy += np.clip(rpy_goal - st.rpy, -0.5 * dt, 0.5 * dt)

    def _velocity_step(self, state: PlannerState, st: PlannerState, cmd: Command, requested: str, want_stand: bool,
                       h_req: float, dt: float, events) -> tuple[np.ndarray, Gait]:
        """The velocity in use: the commanded one (none while standing, moving a leg or changing
        gait), scaled to what the legs can do, ramped. Returns the target and this tick's gait."""
        # velocity: target, ramp, scale to what the legs can do
        want = (0.0, 0.0, 0.0) if want_stand or st.leg_move is not None else (cmd.vx, cmd.vy, cmd.yaw_rate)
        target = np.array(want if all(map(math.isfinite, want)) else (0.0, 0.0, 0.0), dtype=float)
        # A gait change stops first: the robot comes to rest with every foot at neutral, then
        # starts the new gait from there, so the new gait starts as from standing (which the
        # start ramp covers) and never inherits the old one's feet mid-stride.
        if requested in self.gaits and requested != st.gait:
            st.pending_gait = requested
        elif requested == st.gait:
            st.pending_gait = None
        if st.pending_gait:
            target = np.zeros(3)
        # from standing, a walk starts once the body is at the height asked for: its limits are
        # that height's, and a foot lifted at another (the lowest: the knee at its limit) may not reach
        # (unless the height is held back where it is: the walk's steps bring the feet back in)
        if st.paused and not st.swings and abs(st.height - h_req) > 0.5 and not state.height_held:
            target = np.zeros(3)
        gait_name = st.gait
        gait = self.gaits[st.gait]
        scale = self.scale_for(self.gaits[gait_name], target, h_req, st.stance)  # the height asked for: constant while it ramps
        if scale < 1.0 and (state.scale != scale or state.scaled_for != tuple(target)):
            events.append(("scaled", "warning",
                           f"velocity ({target[0]:.0f} mm/s, {target[1]:.0f} mm/s, {target[2]:.2f} rad/s) scaled by {scale:.2f} "
                           f"to stay within the legs' workspace and servo speed", {"scale": scale}))
        st.scale = scale
        if scale < 1.0:
            st.scaled_for = tuple(target)
        target = target * scale
        if st.halted:
            st.vel = np.zeros(3)
        else:
            key = (gait_name, *map(float, target))
            if st.accel_for != key:  # a new target: a new ramp, at constant acceleration
                st.accel, st.accel_for = self.accel_for(self.gaits[gait_name], target, st.vel), key
            vel = [v + min(max(t - v, -a * dt), a * dt) for v, t, a in zip(st.vel.tolist(), target.tolist(), st.accel.tolist())]
            st.vel = np.array(vel)
        return target, gait

    HALT_DESCENT_S = 0.25
    GUARD_S = 0.2

    def resync(self, state: PlannerState, feet_leg: dict[str, np.ndarray]) -> PlannerState:
        """The state that stands where the feet are (each in its own leg's base frame, as the
        legs say), the body where it was: nothing moves when the planner goes on from it. No
        swing, no single-leg move, no velocity; the cycle paused in a four-foot window; the
        walk frame under the body as it is (so the mass centre need not move to stand)."""
        st = state.copy()
        origin, R = self.body_pose(st)
        for n in LEGS:
            st.feet[n] = self.robot.mounts[n].to_body(np.asarray(feet_leg[n], dtype=float)) @ R.T + origin
        st.swings, st.leg_move, st.pending_gait, st.window_start = {}, None, None, None
        st.vel, st.accel, st.accel_for, st.paused = np.zeros(3), np.zeros(3), None, True
        st.phase = self._window_phase(st.gait)
        st.odom = np.array([*(st.com_world - _rot2(st.odom[2]) @ self.com_body), st.odom[2]])
        return st

    def lapsed(self, t: float, cmd: Command) -> list[str]:
        """The parts of cmd (of LEASED) whose lease has run out at planner time t."""
        return [part for part in LEASED
                if (at := getattr(cmd, f"{part}_at")) is not None and t - at > self.command_lease_s]

    def _leases(self, st: PlannerState, cmd: Command, events) -> Command:
        """cmd with its lapsed parts replaced by standing still: no velocity (the gait kept, so
        the robot comes to rest as from any stop), a level body, a lifted leg put down; a
        lapse not yet said goes into events, once."""
        parts = self.lapsed(st.t, cmd)
        now = tuple((part, getattr(cmd, f"{part}_at")) for part in parts)
        # said when the lapse changes what the robot does (a commander gone quiet after its stop: not)
        asked = {"velocity": cmd.vx != 0.0 or cmd.vy != 0.0 or cmd.yaw_rate != 0.0,
                 "pose": cmd.roll != 0.0 or cmd.pitch != 0.0 or cmd.yaw != 0.0,
                 "leg": cmd.leg_target is not None and cmd.leg_target[1] is not None}
        new = [part for part, at in now if (part, at) not in st.lapsed and asked[part]]
        st.lapsed = now
        if new:
            events.append(("command_expired", "warning",
                           f"no {' / '.join(new)} command for {self.command_lease_s:g} s (its lease): coming to a stand",
                           {"commands": new, "lease_s": self.command_lease_s}))
        if "velocity" in parts:
            cmd = replace(cmd, vx=0.0, vy=0.0, yaw_rate=0.0)
        if "pose" in parts:
            cmd = replace(cmd, roll=0.0, pitch=0.0, yaw=0.0)
        if "leg" in parts and cmd.leg_target is not None:
            cmd = replace(cmd, leg_target=(cmd.leg_target[0], None))
        return cmd

    def _leaving_reach(self, st: PlannerState, horizon_s: float) -> str | None:
        """The first leg whose stance foot would be out of reach (or clamped) after the body
        moves on for horizon_s at the current velocity, or until the foot lifts if that is
        sooner (walking, a foot at the end of its stance lifts before the body takes it out of
        reach: the steady cycle's stride has its margin, not horizon_s more)."""
        stance = [n for n in LEGS if n not in st.swings]
        if not stance:
            return None
        def pose(h: float):
            odom = _advance(st.odom, st.vel, h)
            return self._pose_floats(st.rpy, float(odom[2]), _carried(st.com_world, st.odom, odom), st.height, st.shift)

        origin, R = pose(horizon_s)
        gait = self.gaits[st.gait]
        while stance:  # (the horizon's pose for every foot; the lift-off's only for those it takes out)
            foot = self._out_of_reach(st, stance, origin, R)
            if foot is None:
                return None
            lift = horizon_s if st.paused else max(0.0, (gait.duty - gait.leg_phase(st.phase, foot)) * gait.period_s)
            if lift >= horizon_s or self._out_of_reach(st, [foot], *pose(lift)) is not None:
                return foot
            stance = stance[stance.index(foot) + 1:]
        return None

    def _out_of_reach(self, st: PlannerState, legs, origin, R) -> str | None:
        """The first of legs whose foot (where it is) is out of reach or clamped, the body at
        (origin, R) from `_pose_floats`."""
        for n in legs:
            k = self.robot.legs[n]
            foot = self._to_leg(n, st.feet[n], origin, R)
            # the scalar IK answers the plain case (solved, nothing clamped); else the batch IK
            if k.inverse_checked_one(*foot, k.home.tolist()) is None:
                r = k.inverse(np.array(foot))
                if not (r.ok and not r.clamped):
                    return n
        return None

    def _set_down(self, st: PlannerState) -> None:
        """Halted: a single-leg move ends where it is (its foot, if in the air, comes down as a
        swinging foot does), and a foot in the air that is not swinging (a resync from legs
        held with a foot up) comes down too."""
        lm = st.leg_move
        if lm is not None:
            st.leg_move = None
            if lm.stage in ("move", "hold", "return") and lm.leg not in st.swings:
                st.swings[lm.leg] = Swing(st.feet[lm.leg].copy(), st.feet[lm.leg] * np.array([1.0, 1.0, 0.0]))
        for n in LEGS:
            if n not in st.swings and st.feet[n][2] > self.LANDED_MM:
                st.swings[n] = Swing(st.feet[n].copy(), st.feet[n] * np.array([1.0, 1.0, 0.0]))

    LANDED_MM = 0.01  # a foot this close to the ground is on it

    def descent_s(self, z: float) -> float:
        """How long a foot z mm up takes to go straight down: HALT_DESCENT_S, longer when the
        descent's peak speed (pi/2 times its mean, for its cosine profile) would be more than a
        single-leg move's fastest peak, which the servos follow (`_max_leg_speed`)."""
        return max(self.HALT_DESCENT_S, math.pi / 2 * abs(z) / (1.875 * self.max_leg_speed))

    def _descend(self, st: PlannerState, dt: float) -> None:
        """Halted: every swinging foot goes straight down where it is, and lands."""
        for n in list(st.swings):
            sw = st.swings[n]
            if sw.descend_from is None:
                sw.descend_from = st.feet[n].copy()
                sw.descend_t = 0.0
            sw.descend_t += dt
            s = min(1.0, sw.descend_t / self.descent_s(sw.descend_from[2]))
            z = sw.descend_from[2] * (1 + math.cos(math.pi * s)) / 2
            st.feet[n] = np.array([sw.descend_from[0], sw.descend_from[1], z if s < 1.0 else 0.0])
            if s >= 1.0:
                del st.swings[n]

    def _all_reach(self, st: PlannerState) -> bool:
        origin, R = self._pose_floats(st.rpy, float(st.odom[2]), st.com_world, st.height, st.shift)
        return self._out_of_reach(st, LEGS, origin, R) is None

    def _keep_reach(self, state: PlannerState, st: PlannerState) -> None:
        """A level body, a slope's stance or a change of height: a move of the body (its
        attitude, height, shift) that would leave a foot out of reach (or clamped) is not taken
        this tick."""
        st.height_held = False
        if self._all_reach(st):
            return
        moved = (st.rpy.copy(), st.height, st.shift)
        st.rpy, st.height, st.shift = state.rpy.copy(), state.height, state.shift
        st.height_held = st.height != moved[1]
        if not self._all_reach(st):  # the feet's own move does not reach either: the body's was not the cause
            st.rpy, st.height, st.shift = moved
            st.height_held = False

    def level_bound(self, st: PlannerState) -> tuple[float, float] | None:
        """The largest roll and pitch of a level the slope's stance is planned for (None on level
        ground): a levelling controller's bound, so that it does not wind up beyond it."""
        return None if st.stance is None else tuple(abs(v) for v in st.stance.level)

    @staticmethod
    def steady(st: PlannerState) -> bool:
        """Whether the planner walks at the velocity it ramps to (not zero): the walk a slope's
        stance was checked for (its steady cycle), not the ramp of a start or a stop (a levelling
        controller's gate)."""
        return st.accel_for is not None and any(st.accel_for[1:]) and st.vel.tolist() == list(st.accel_for[1:])

    def reaches(self, st: PlannerState, rpy) -> bool:
        """Whether every foot, where it is, stays in its leg's reach (unclamped) with the body
        turned to rpy (a levelling controller's bound)."""
        trial = st.copy()
        trial.rpy = np.asarray(rpy, dtype=float)
        feet = self.feet_in_legs(trial)
        return all(r.ok and not r.clamped for r in (self.robot.legs[n].inverse(feet[n]) for n in LEGS))

    def pose_scale_for(self, st: PlannerState, rpy: np.ndarray, height: float) -> float:
        """The largest factor in [0, 1] of a body pose (roll, pitch, yaw) at which every foot,
        where it stands, stays in reach (checked at the pose and on the way to it)."""
        def ok(k: float) -> bool:
            # height and attitude move at their own rates: try the combinations on the way
            for f, g in ((f, g) for f in np.linspace(0.0, 1.0, 5) for g in np.linspace(0.0, 1.0, 5)):
                trial = st.copy()
                trial.rpy = st.rpy + (rpy * k - st.rpy) * f
                trial.height = st.height + (height - st.height) * g
                feet = self.feet_in_legs(trial)
                for n in LEGS:
                    r = self.robot.legs[n].inverse(feet[n])
                    if not (r.ok and not r.clamped):
                        return False
            return True

        if ok(1.0):
            return 1.0
        lo, hi = 0.0, 1.0
        for _ in range(8):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ok(mid) else (lo, mid)
        return lo

    def _at_rest(self, st: PlannerState) -> bool:
        """Every foot within 1 mm (horizontally) of its neutral place in the world."""
        ox, oy, yaw = st.odom.tolist()
        c, s = math.cos(yaw), math.sin(yaw)
        for n in LEGS:
            bx, by = self.neutral_xy(st, n)
            fx, fy, _ = st.feet[n].tolist()
            if not math.hypot(fx - (ox + (c * bx - s * by)), fy - (oy + (s * bx + c * by))) < 1.0:
                return False
        return True

    def _neutral_world(self, st: PlannerState, leg: str) -> np.ndarray:
        xy = st.odom[:2] + _rot2(st.odom[2]) @ np.array(self.neutral_xy(st, leg))
        return np.array([xy[0], xy[1], 0.0])

    def _gait_step(self, st: PlannerState, gait: Gait, dt: float, events) -> None:
        old = st.phase
        st.phase = (st.phase + dt / gait.period_s) % 1.0
        for n in LEGS:
            was = gait.leg_phase(old, n)
            now = gait.leg_phase(st.phase, n)
            wrapped = now < was  # crossed the end of the cycle: touch-down
            if n in st.swings:
                sw = st.swings[n]
                if wrapped:
                    st.feet[n] = sw.target.copy()
                    del st.swings[n]
                    continue
                s = (now - gait.duty) / (1 - gait.duty)
                t_left = (1 - now) * gait.period_s
                sw.target = self.touchdown(st, n, t_left, gait)
                m = _min_jerk(s)
                (x0, y0, _), (x1, y1, _) = sw.start.tolist(), sw.target.tolist()
                z = self.step_height * (1 - math.cos(2 * math.pi * s)) / 2
                st.feet[n] = np.array([x0 + m * (x1 - x0), y0 + m * (y1 - y0), z])
            elif was < gait.duty <= now and not st.halted:
                t_left = (1 - now) * gait.period_s
                st.swings[n] = Swing(st.feet[n].copy(), self.touchdown(st, n, t_left, gait))
        self._place_com(st, gait, dt)

    def _place_com(self, st: PlannerState, gait: Gait, dt: float) -> None:
        # (dt: the tick, to know where the phase was when a blend starts)
        """Crawl: sway so the mass centre keeps the margin in the coming support triangle.
        Other gaits: the mass centre goes back over the walk frame's centre."""
        nominal = self.nominal_com(st)
        if gait.margin_mm is None:
            d = 100 * dt
            st.com_world = np.array([c + min(max(g - c, -d), d) for c, g in zip(st.com_world.tolist(), nominal.tolist())])
            return
        swinging = list(st.swings)
        if swinging:
            tri = np.array([st.feet[n][:2] for n in LEGS if n not in swinging])
            if len(tri) == 3:
                st.com_world, _ = support.nearest_with_margin(tri, nominal, gait.margin_mm)
            st.window_start = None
            return
        # four feet down: blend toward the point for the next swing
        nxt = self._next_swinger(st, gait)
        tri = np.array([st.feet[n][:2] for n in LEGS if n != nxt])
        goal, _ = support.nearest_with_margin(tri, nominal, gait.margin_mm)
        a, b = self._window_containing(gait, st.phase)
        if st.window_start is None:
            # the blend begins now (at the start of the window, or mid-window when the walk
            # starts or the gait changes), from where the mass centre is
            st.window_start = st.com_world.copy()
            st.window_phase = (st.phase - dt / gait.period_s) % 1.0
        span = (b - st.window_phase) % 1.0 or 1.0
        s = ((st.phase - st.window_phase) % 1.0) / span
        st.com_world = st.window_start + _smoothstep(s) * (goal - st.window_start)

    def _next_swinger(self, st: PlannerState, gait: Gait) -> str:
        return min(LEGS, key=lambda n: (gait.offsets[n] + gait.duty - st.phase) % 1.0)

    def _window_containing(self, gait: Gait, phase: float) -> tuple[float, float]:
        for a, b in gait.all_down_windows():
            if a - 1e-9 <= phase <= b + 1e-9:
                return a, b
        return phase, phase + 1e-9

    def _hold_com(self, st: PlannerState, dt: float) -> None:
        """Standing: keep the mass centre where it is, or move it back over the centre of
        the support polygon."""
        goal = self.nominal_com(st)
        st.com_world += np.clip(goal - st.com_world, -50 * dt, 50 * dt)

    def _leg_move_step(self, st: PlannerState, cmd: Command, dt: float, events) -> None:
        """Stand mode, one leg: shift the body over the other three, lift and move the foot to
        the target (its leg frame, converted once the body has stopped), hold it there, put it
        back down on request, and shift the body back."""
        lm = st.leg_move
        req = cmd.leg_target
        if lm is None:
            if req is None or req[1] is None:
                return
            leg, target = req
            tri = np.array([st.feet[n][:2] for n in LEGS if n != leg])
            goal, _ = support.nearest_with_margin(tri, self.nominal_com(st), 20.0)
            dist = float(np.linalg.norm(goal - st.com_world))
            speed = cmd.leg_speed if math.isfinite(cmd.leg_speed) and cmd.leg_speed > 0 else LegMove.speed
            if speed > self.max_leg_speed:
                events.append(("scaled", "warning", f"leg {leg} moves at {self.max_leg_speed:.0f} mm/s, not {speed:.0f}: "
                               f"the fastest its servos follow", {"leg": leg, "speed": speed}))
                speed = self.max_leg_speed
            st.leg_move = lm = LegMove(leg, np.asarray(target, dtype=float), "shift", st.com_world.copy(), goal, 0.0,
                                       max(0.3, dist / 30.0), speed)
            events.append(("leg_move", "info", f"shifting the body {dist:.0f} mm to lift {leg}", {"leg": leg}))
        lm.t += dt
        s = min(1.0, lm.t / lm.duration)
        if lm.stage in ("shift", "unshift"):
            st.com_world = lm.start + _smoothstep(s) * (lm.goal - lm.start)
        elif lm.stage in ("move", "return"):
            a, b = lm.start, lm.goal
            xy = a[:2] + _min_jerk(s) * (b[:2] - a[:2])
            # lift at least the step height off the ground on the way, no more than that
            bump = max(0.0, self.step_height - max(a[2], b[2])) * (1 - math.cos(2 * math.pi * s)) / 2
            z = a[2] + _min_jerk(s) * (b[2] - a[2]) + bump
            st.feet[lm.leg] = np.array([xy[0], xy[1], z])
        if s >= 1.0:
            if lm.stage == "shift" and (req is None or req[0] != lm.leg or req[1] is None):
                # withdrawn (put down, or its command lapsed) before the foot left the ground
                st.leg_move = replace(lm, stage="unshift", start=st.com_world.copy(), goal=self.nominal_com(st), t=0.0, duration=0.5)
            elif lm.stage == "shift":
                self._start_foot_move(st, lm, self._leg_to_world(st, lm.leg, lm.target_leg))
            elif lm.stage == "move":
                st.leg_move = replace(lm, stage="hold", t=0.0)
            elif lm.stage == "return":
                st.feet[lm.leg][2] = 0.0
                st.leg_move = replace(lm, stage="unshift", start=st.com_world.copy(), goal=self.nominal_com(st), t=0.0, duration=0.5)
            elif lm.stage == "unshift":
                st.leg_move = None
                return
        lm = st.leg_move
        if lm.stage in ("move", "hold") and req is not None and req[0] == lm.leg:
            if req[1] is None:
                st.leg_move = replace(lm, stage="return")
                self._start_foot_move(st, st.leg_move, self._neutral_world(st, lm.leg), stage="return")
            elif np.linalg.norm(np.asarray(req[1], dtype=float) - lm.target_leg) > 1e-9:
                st.leg_move = replace(lm, target_leg=np.asarray(req[1], dtype=float))
                self._start_foot_move(st, st.leg_move, self._leg_to_world(st, lm.leg, st.leg_move.target_leg))

    def _leg_to_world(self, st: PlannerState, leg: str, p_leg: np.ndarray) -> np.ndarray:
        origin, R = self.body_pose(st)
        return self.robot.mounts[leg].to_body(p_leg) @ R.T + origin

    def _start_foot_move(self, st: PlannerState, lm: LegMove, goal: np.ndarray, stage: str = "move") -> None:
        start = st.feet[lm.leg].copy()
        st.leg_move = replace(lm, stage=stage, start=start, goal=goal, t=0.0,
                              duration=max(0.4, float(np.linalg.norm(goal - start)) / lm.speed))

    # -- output --------------------------------------------------------------------------------

    def _tick(self, st: PlannerState, gait: Gait, events) -> Tick:
        # (a foot in the air is not in contact, swinging or not: after a resync from legs held with a foot up)
        contact = {n: n not in st.swings and st.feet[n][2] <= self.LANDED_MM
                   and not (st.leg_move is not None and st.leg_move.leg == n and st.leg_move.stage in ("move", "hold", "return")) for n in LEGS}
        stance_xy = [st.feet[n].tolist()[:2] for n in LEGS if contact[n]]
        marg = support.margin(stance_xy, st.com_world) if len(stance_xy) else -math.inf
        origin, R = self._pose_floats(st.rpy, float(st.odom[2]), st.com_world, st.height, st.shift)
        roll, pitch, yaw = st.rpy.tolist()
        return Tick(
            feet_leg={n: np.array(self._to_leg(n, st.feet[n], origin, R)) for n in LEGS},
            feet_world={n: st.feet[n].copy() for n in LEGS},
            contact=contact,
            phase=st.phase,
            leg_phase={n: gait.leg_phase(st.phase, n) for n in LEGS},
            margin_mm=float(marg),
            com_xy=st.com_world.copy(),
            body_xyz=np.array(origin),
            body_rpy=np.array([roll, pitch, float(st.odom[2]) + yaw]),
            velocity=st.vel.copy(),
            gait=st.gait,
            mode=st.mode,
            events=events,
        )
