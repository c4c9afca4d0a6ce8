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
  its neutral place, then the cycle pauses with all feet down. A gait change waits for a
  moment when all four feet are down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from quadarm.messages import LEGS
from quadarm.robot import Robot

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

    def leg_phase(self, phase: float, leg: str) -> float:
        return (phase - self.offsets[leg]) % 1.0

    def in_stance(self, phase: float, leg: str) -> bool:
        return self.leg_phase(phase, leg) < self.duty

    def all_down_windows(self) -> list[tuple[float, float]]:
        """Phase intervals in which every leg is in stance."""
        grid = np.linspace(0, 1, 2001)[:-1]
        down = np.array([all(self.in_stance(p, l) for l in LEGS) for p in grid])
        out, start = [], None
        for p, d in zip(grid, down):
            if d and start is None:
                start = p
            if not d and start is not None:
                out.append((start, p))
                start = None
        if start is not None:
            out.append((start, 1.0))
        return out


def gaits_from_robot(robot: Robot) -> dict[str, Gait]:
    g = robot.gait
    crawl_t, trot_t = g.sub("crawl"), g.sub("trot")
    order = crawl_t.raw("order")
    if sorted(order) != sorted(LEGS):
        raise ValueError(f"{crawl_t.where}: order must list each of {', '.join(LEGS)} once")
    duty = crawl_t.number("duty")
    swing = 1.0 - duty
    gap = 0.25 - swing
    if gap <= 0:
        raise ValueError(f"{crawl_t.where}: a crawl needs duty > 0.75 (one leg at a time, with four-foot phases to sway)")
    # swing k starts at gap + k/4; stance starts where the swing ends
    crawl_off = {leg: (gap + k * 0.25 + swing) % 1.0 for k, leg in enumerate(order)}
    pairs = trot_t.raw("pairs")
    tduty = trot_t.number("duty")
    trot_off = {}
    for k, pair in enumerate(pairs):
        for leg in pair:
            trot_off[leg] = (k * 0.5) % 1.0
    if sorted(trot_off) != sorted(LEGS):
        raise ValueError(f"{trot_t.where}: pairs must hold each leg once")
    return {
        "crawl": Gait("crawl", crawl_t.number("period_s"), duty, crawl_off, crawl_t.number("margin_mm")),
        "trot": Gait("trot", trot_t.number("period_s"), tduty, trot_off),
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
    halt: str = ""  # non-empty: stop and set every foot down (estop, a lost leg), with the reason


@dataclass
class Swing:
    start: np.ndarray  # world position at lift-off
    target: np.ndarray  # predicted touch-down, updated every tick


@dataclass
class LegMove:
    """A stand-mode single-leg move: shift, lift and move, hold, put down, unshift."""

    leg: str
    target_world: np.ndarray | None
    stage: str  # shift | move | hold | return | unshift
    start: np.ndarray
    goal: np.ndarray
    t: float = 0.0
    duration: float = 1.0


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
    window_start: np.ndarray | None = None  # crawl: mass centre at the start of a four-foot phase
    pending_gait: str | None = None
    scale: float = 1.0
    scaled_for: tuple | None = None
    leg_move: LegMove | None = None
    halted: str = ""

    def copy(self) -> "PlannerState":
        return replace(
            self,
            odom=self.odom.copy(),
            vel=self.vel.copy(),
            rpy=self.rpy.copy(),
            com_world=self.com_world.copy(),
            feet={k: v.copy() for k, v in self.feet.items()},
            swings={k: Swing(s.start.copy(), s.target.copy()) for k, s in self.swings.items()},
            window_start=None if self.window_start is None else self.window_start.copy(),
            leg_move=None if self.leg_move is None else replace(self.leg_move),
        )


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


def _rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def _advance(odom: np.ndarray, vel: np.ndarray, dt: float) -> np.ndarray:
    """Integrate a body-frame velocity over dt (exact for constant velocity: an arc)."""
    x, y, yaw = odom
    vx, vy, w = vel
    if abs(w) < 1e-9:
        dx, dy = vx * dt, vy * dt
    else:
        a = w * dt
        s, c = math.sin(a), math.cos(a)
        dx = (vx * s - vy * (1 - c)) / w
        dy = (vx * (1 - c) + vy * s) / w
    c0, s0 = math.cos(yaw), math.sin(yaw)
    return np.array([x + c0 * dx - s0 * dy, y + s0 * dx + c0 * dy, yaw + w * dt])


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
        self.rate_hz = g.number("rate_hz", 100.0)
        self.step_height = g.number("step_height_mm", 20.0)
        self.max_accel = g.number("max_accel_mm_s2", 150.0)
        self.max_yaw_accel = g.number("max_yaw_accel_rad_s2", 1.0)
        self.gaits = gaits_from_robot(robot)
        self.neutral_body = robot.neutral_feet_body()  # body frame, z = -height
        self.com_body = robot.body.com_mm[:2].copy()
        self.height_range = self._height_range()
        self._feasible_cache: dict[tuple, float] = {}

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
        R = _rpy_matrix(st.rpy[0], st.rpy[1], st.odom[2] + st.rpy[2])
        com_offset = R[:2, :2] @ self.com_body
        xy = st.com_world - com_offset
        return np.array([xy[0], xy[1], st.height]), R

    def feet_in_legs(self, st: PlannerState, feet_world: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
        origin, R = self.body_pose(st)
        fw = st.feet if feet_world is None else feet_world
        return {n: self.robot.mounts[n].to_leg((fw[n] - origin) @ R) for n in LEGS}

    def nominal_com(self, st: PlannerState, odom=None) -> np.ndarray:
        """Where the mass centre is with no sway: over the walk frame's centre."""
        o = st.odom if odom is None else odom
        return o[:2] + _rot2(o[2]) @ self.com_body

    def touchdown(self, st: PlannerState, leg: str, t_left: float, gait: Gait) -> np.ndarray:
        """World point where the foot should land so that it passes under its neutral
        position at mid-stance, assuming the current velocity holds."""
        odom_td = _advance(st.odom, st.vel, t_left)
        half = gait.duty * gait.period_s / 2
        n = self.neutral_body[leg][:2]
        ahead = _advance(np.array([0.0, 0.0, 0.0]), st.vel, half)
        n_walk = ahead[:2] + _rot2(ahead[2]) @ n
        xy = odom_td[:2] + _rot2(odom_td[2]) @ n_walk
        return np.array([xy[0], xy[1], 0.0])

    # -- limits --------------------------------------------------------------------------------

    def _height_range(self) -> tuple[float, float]:
        """Body heights at which every neutral foot is reachable as it is."""
        hs = np.linspace(20, 200, 361)
        ok = []
        h0 = self.robot.stance_height_mm
        for h in hs:
            good = True
            for n in LEGS:
                p = self.robot.mounts[n].to_leg(self.neutral_body[n] + np.array([0, 0, h0 - h]))
                r = self.robot.legs[n].inverse(p)
                good &= bool(r.ok and not r.clamped)
            ok.append(good)
        ok = np.array(ok)
        if not ok.any():
            raise ValueError("no body height puts every neutral foot in reach")
        return float(hs[ok].min()), float(hs[ok].max())

    def feasible(self, gait: Gait, vel: np.ndarray, height: float, step_height: float) -> bool:
        """Would a steady walk at vel put every foot, all cycle long, in reach, with joint
        speeds under 80% of the rated servo speed? (A crawl's sway is counted as margin + 15 mm:
        any way for the feet in stance, away from the swinging leg for the swing.)"""
        T, duty = gait.period_s, gait.duty
        stance_s = np.linspace(-0.5, 0.5, 9) * duty * T  # time from mid-stance
        swing_s = np.linspace(0.0, 1.0, 25)
        # a crawl's sway: the mass centre sits on the diagonal of the neutral stance, so the
        # body moves by about the margin plus what the stride adds (seen: up to 23 mm)
        w = 0.0 if gait.margin_mm is None else gait.margin_mm + 15.0
        sway = [np.zeros(2)] + ([np.array(v) for v in ((w, 0), (-w, 0), (0, w), (0, -w))] if w else [])
        t_swing = (1 - duty) * T
        for n in LEGS:
            leg = self.robot.legs[n]
            mount = self.robot.mounts[n]
            nb = self.neutral_body[n][:2]
            # stance: the foot is the neutral point moved by -motion of the body since mid-stance
            pts = []
            for ts in stance_s:
                o = _advance(np.zeros(3), vel, ts)
                # foot fixed in world at neutral of mid-stance; body at o
                xy = _rot2(-o[2]) @ (nb - o[:2])
                pts.append(xy)
            pts = np.array(pts)
            lift, land = pts[-1], pts[0]
            # swing: minimum-jerk in the world from lift-off to touch-down while the body moves
            # on; expressed in the body frame of each instant (coordinates of the lift-off body)
            o_end = _advance(np.zeros(3), vel, t_swing)
            td = o_end[:2] + _rot2(o_end[2]) @ land
            sw = []
            for s in swing_s:
                o = _advance(np.zeros(3), vel, s * t_swing)
                world = lift + _min_jerk(s) * (td - lift)
                xy = _rot2(-o[2]) @ (world - o[:2])
                z = 1.05 * step_height * (1 - math.cos(2 * math.pi * s)) / 2  # 5% to spare
                sw.append((xy, z))
            q_neutral = leg.inverse(self.robot.stance_foot_mm).angles
            # while this leg swings, a crawl sways the body away from it (toward the other three)
            away = -w * mount.xyz[:2] / np.linalg.norm(mount.xyz[:2]) if gait.margin_mm is not None else np.zeros(2)
            swings = [np.array([[*(xy - a), z - height] for xy, z in sw]) for a in (np.zeros(2), away)]
            for k, off in enumerate(sway):
                stance_body = np.column_stack([pts - off, np.full(len(pts), -height)])
                checks = [(stance_body, False)] + ([(b, True) for b in swings] if k == 0 else [])
                for arr, check_speed in checks:
                    r = leg.inverse(mount.to_leg(arr), current=q_neutral)
                    if not np.all(r.ok & ~r.clamped):
                        return False
                    if check_speed:
                        dq = np.abs(np.diff(r.angles, axis=0)).max()
                        if dq / (t_swing / (len(swing_s) - 1)) > 0.8 * leg.rated_speed:
                            return False
        return True

    def scale_for(self, gait: Gait, cmd_vel: np.ndarray, height: float) -> float:
        """The largest factor in (0, 1] by which the command can be walked (bisection)."""
        key = (gait.name, *np.round(cmd_vel, 3), round(height, 2))
        if key in self._feasible_cache:
            return self._feasible_cache[key]
        if not np.any(cmd_vel) or self.feasible(gait, cmd_vel, height, self.step_height):
            s = 1.0
        else:
            lo, hi = 0.0, 1.0
            for _ in range(10):
                mid = 0.5 * (lo + hi)
                if self.feasible(gait, cmd_vel * mid, height, self.step_height):
                    lo = mid
                else:
                    hi = mid
            s = lo
        if len(self._feasible_cache) > 4096:
            self._feasible_cache.clear()
        self._feasible_cache[key] = s
        return s

    # -- the step ------------------------------------------------------------------------------

    def step(self, state: PlannerState, cmd: Command, dt: float) -> tuple[PlannerState, Tick]:
        """Advance by dt seconds under cmd. Pure: state is not modified."""
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {dt}")
        st = state.copy()
        events: list[tuple[str, str, str, dict]] = []
        st.t += dt

        # halt: stop where we stand, set swinging feet down
        if cmd.halt and not st.halted:
            events.append(("halt", "warning", f"planner halts: {cmd.halt}", {}))
        if not cmd.halt and st.halted:
            events.append(("resume", "info", "planner resumes", {}))
        st.halted = cmd.halt

        # height and body pose (stand), rate-limited
        h_req = st.height if cmd.height is None else float(cmd.height)
        h_lo, h_hi = self.height_range
        if not math.isfinite(h_req):
            h_req = st.height
        if not h_lo <= h_req <= h_hi:
            h_clamped = min(h_hi, max(h_lo, h_req))
            if state.scaled_for != ("height", h_req):
                events.append(("scaled", "warning", f"body height {h_req:.1f} mm is outside {h_lo:.1f}..{h_hi:.1f} mm; using {h_clamped:.1f}", {"height": h_req}))
            st.scaled_for = ("height", h_req)
            h_req = h_clamped
        st.height += float(np.clip(h_req - st.height, -40 * dt, 40 * dt))

        requested = cmd.gait if cmd.gait in (*self.gaits, "stand") else st.gait
        want_stand = requested == "stand" or st.halted
        rpy_goal = np.array([cmd.roll, cmd.pitch, cmd.yaw]) if requested == "stand" and not st.halted else np.zeros(3)
        rpy_goal = np.clip(rpy_goal, -0.25, 0.25)
        st.rpy += np.clip(rpy_goal - st.rpy, -0.5 * dt, 0.5 * dt)

        # velocity: target, ramp, scale to what the legs can do
        target = np.zeros(3) if want_stand or st.leg_move is not None else np.array([cmd.vx, cmd.vy, cmd.yaw_rate], dtype=float)
        if not np.all(np.isfinite(target)):
            target = np.zeros(3)
        gait_name = st.pending_gait or st.gait
        if requested in self.gaits and requested != st.gait:
            gait_name = requested
        gait = self.gaits[st.gait]
        scale = self.scale_for(self.gaits[gait_name], target, st.height)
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
            dv = np.array([self.max_accel, self.max_accel, self.max_yaw_accel]) * dt
            st.vel += np.clip(target - st.vel, -dv, dv)

        # gait change: only when all four feet are down
        if requested in self.gaits and requested != st.gait:
            st.pending_gait = requested
        if st.pending_gait and not st.swings:
            new = self.gaits[st.pending_gait]
            st.gait, st.pending_gait = new.name, None
            st.phase = self._window_phase(new.name)
            st.window_start = st.com_world.copy()
            events.append(("gait", "info", f"gait changed to {new.name}", {}))
            gait = new

        # pause / resume the cycle
        moving = np.any(np.abs(st.vel) > 1e-6) or np.any(np.abs(target) > 1e-6)
        at_rest = all(np.linalg.norm(st.feet[n][:2] - self._neutral_world(st, n)[:2]) < 1.0 for n in LEGS)
        if st.paused and moving and not st.halted:
            st.paused = False
        if not st.paused and not st.swings and not moving and at_rest:
            st.paused = True
        if st.halted and not st.swings:
            st.paused = True

        # odometry; the mass centre rides along with the walk frame unless placed otherwise
        old = st.odom
        st.odom = _advance(st.odom, st.vel, dt)
        st.com_world = st.odom[:2] + _rot2(st.odom[2]) @ (_rot2(-old[2]) @ (st.com_world - old[:2]))

        if st.leg_move is not None or (want_stand and st.paused and cmd.leg_target is not None):
            self._leg_move_step(st, cmd, dt, events)
        elif not st.paused:
            self._gait_step(st, gait, dt, events)
        else:
            self._hold_com(st, dt)

        st.mode = "halt" if st.halted else ("walk" if not st.paused or st.swings else "stand")
        return st, self._tick(st, gait, events)

    def _neutral_world(self, st: PlannerState, leg: str) -> np.ndarray:
        xy = st.odom[:2] + _rot2(st.odom[2]) @ self.neutral_body[leg][:2]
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
                xy = sw.start[:2] + m * (sw.target[:2] - sw.start[:2])
                z = self.step_height * (1 - math.cos(2 * math.pi * s)) / 2
                st.feet[n] = np.array([xy[0], xy[1], z])
            elif was < gait.duty <= now and not st.halted:
                t_left = (1 - now) * gait.period_s
                st.swings[n] = Swing(st.feet[n].copy(), self.touchdown(st, n, t_left, gait))
        self._place_com(st, gait, dt)

    def _place_com(self, st: PlannerState, gait: Gait, dt: float) -> None:
        """Crawl: sway so the mass centre keeps the margin in the coming support triangle.
        Other gaits: the mass centre goes back over the walk frame's centre."""
        nominal = self.nominal_com(st)
        if gait.margin_mm is None:
            st.com_world += np.clip(nominal - st.com_world, -100 * dt, 100 * dt)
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
        if st.window_start is None:
            st.window_start = st.com_world.copy()
        start_phase = (gait.offsets[nxt] + gait.duty) % 1.0
        a, b = self._window_containing(gait, st.phase)
        s = (st.phase - a) % 1.0 / max(1e-9, (b - a) % 1.0 or 1.0)
        st.com_world = st.window_start + _smoothstep(s) * (goal - st.window_start)
        if abs((start_phase - st.phase) % 1.0) < 1e-9:
            st.window_start = None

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
        lm = st.leg_move
        if lm is None:
            leg, target = cmd.leg_target
            if target is None:
                return
            origin, R = self.body_pose(st)
            tw = self.robot.mounts[leg].to_body(np.asarray(target, dtype=float)) @ R.T + origin
            tri = np.array([st.feet[n][:2] for n in LEGS if n != leg])
            goal, m = support.nearest_with_margin(tri, self.nominal_com(st), 20.0)
            dist = float(np.linalg.norm(goal - st.com_world))
            st.leg_move = LegMove(leg, tw, "shift", st.com_world.copy(), goal, 0.0, max(0.3, dist / 30.0))
            events.append(("leg_move", "info", f"shifting the body {dist:.0f} mm to lift {leg}", {"leg": leg}))
            lm = st.leg_move
        lm.t += dt
        s = min(1.0, lm.t / lm.duration)
        if lm.stage in ("shift", "unshift"):
            st.com_world = lm.start + _smoothstep(s) * (lm.goal - lm.start)
        else:
            a, b = lm.start, lm.goal
            xy = a[:2] + _min_jerk(s) * (b[:2] - a[:2])
            z = a[2] + _min_jerk(s) * (b[2] - a[2]) + self.step_height * (1 - math.cos(2 * math.pi * s)) / 2 * (lm.stage == "return" or a[2] < 1e-6)
            st.feet[lm.leg] = np.array([xy[0], xy[1], z])
        new_target = cmd.leg_target
        if s >= 1.0:
            if lm.stage == "shift":
                start = st.feet[lm.leg].copy()
                st.leg_move = replace(lm, stage="move", start=start, goal=lm.target_world, t=0.0,
                                      duration=max(0.4, float(np.linalg.norm(lm.target_world - start)) / 40.0))
            elif lm.stage == "move":
                st.leg_move = replace(lm, stage="hold", t=0.0)
            elif lm.stage == "return":
                st.feet[lm.leg][2] = 0.0
                goal = self.nominal_com(st)
                st.leg_move = replace(lm, stage="unshift", start=st.com_world.copy(), goal=goal, t=0.0, duration=0.5)
            elif lm.stage == "unshift":
                st.leg_move = None
                return
        if st.leg_move is not None and st.leg_move.stage == "hold" and new_target is not None and new_target[0] == lm.leg:
            if new_target[1] is None:
                start = st.feet[lm.leg].copy()
                goal = self._neutral_world(st, lm.leg)
                st.leg_move = replace(st.leg_move, stage="return", start=start, goal=goal, t=0.0,
                                      duration=max(0.4, float(np.linalg.norm(goal - start)) / 40.0))
            else:
                origin, R = self.body_pose(st)
                tw = self.robot.mounts[lm.leg].to_body(np.asarray(new_target[1], dtype=float)) @ R.T + origin
                if np.linalg.norm(tw - st.leg_move.target_world) > 1e-6:
                    start = st.feet[lm.leg].copy()
                    st.leg_move = replace(st.leg_move, stage="move", start=start, goal=tw, target_world=tw, t=0.0,
                                          duration=max(0.4, float(np.linalg.norm(tw - start)) / 40.0))

    # -- output --------------------------------------------------------------------------------

    def _tick(self, st: PlannerState, gait: Gait, events) -> Tick:
        contact = {n: n not in st.swings and not (st.leg_move is not None and st.leg_move.leg == n and st.leg_move.stage in ("move", "hold", "return")) for n in LEGS}
        stance_xy = np.array([st.feet[n][:2] for n in LEGS if contact[n]])
        marg = support.margin(stance_xy, st.com_world) if len(stance_xy) else -math.inf
        origin, R = self.body_pose(st)
        yaw = st.odom[2] + st.rpy[2]
        return Tick(
            feet_leg=self.feet_in_legs(st),
            feet_world={n: st.feet[n].copy() for n in LEGS},
            contact=contact,
            phase=st.phase,
            leg_phase={n: gait.leg_phase(st.phase, n) for n in LEGS},
            margin_mm=float(marg),
            com_xy=st.com_world.copy(),
            body_xyz=origin,
            body_rpy=np.array([st.rpy[0], st.rpy[1], yaw]),
            velocity=st.vel.copy(),
            gait=st.gait,
            mode=st.mode,
            events=events,
        )
