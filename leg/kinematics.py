"""Forward and inverse kinematics of one leg, exact and batched.

Inverse kinematics in closed form. For a target (x, y, z) the base can face it (t1 from
``atan2(y, x)``) or face away with the arm reaching back over the axis (t1 + 180 degrees, the
"flipped base"); for each, the two-link problem in the vertical plane has two elbow branches:
four candidate solutions. A target is *reachable* when its distance D from the shoulder lies
in |l1 - l2| .. l1 + l2 for some base; the chosen solution is the candidate within the joint
limits (and, with the envelope on, whose links clear the leg's base) closest to the current
angles. The seed's "drop the integer part" fallback has no equivalent here: a ratio outside
[-1, 1] means out of reach, and that is what is reported.

Angles are radians, lengths millimetres. Arrays are (..., 3); one target is a batch of one,
or the scalar fast paths ``forward_one`` / ``inverse_one``, which are tested against the batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np

from core.spec import JOINTS, DescriptionError, RobotSpec, Step, read_trims
from core.spec import load as load_spec
from core.transforms import TAU, remainder

from .envelope import Envelope
from .geometry import PlanarLeg, chain_forward, forward_in_plane_one, planar_forward, planar_from_chain, planar_points
from .servo import ServoMap

# Order of the four candidates returned by `solutions`.
BRANCHES = ("front, elbow up", "front, elbow down", "flipped base, elbow up", "flipped base, elbow down")

# Status codes of IKResult.status
OK, OUT_OF_REACH, JOINT_LIMIT, ENVELOPE, INVALID = 0, 1, 2, 3, 4
STATUS_NAMES = ("ok", "out of reach", "joint limit", "envelope", "invalid")

_REACH_TOL = 1e-12  # on the law-of-cosines ratio: rounding at the exact edge of reach
# rad: a pose at a joint limit solved back from its own tip. Near the straight arm the elbow's
# acos loses digits (1 - cos t3 under a few eps), and the shoulder angle that compensates it
# comes out up to about 1e-8 rad off while the tip is exact: a limit held to 1e-9 refused such
# a pose (t2 = -pi/2 - 1.2e-9 for the tip of (0, -pi/2, -3e-7)). 1e-7 rad is far below a servo's
# resolution (about 1.6e-3 rad per microsecond of pulse).
_LIMIT_TOL = 1e-7


def _closed_form(sqrt, acos, atan2, clip, remainder):
    """The closed-form inverse kinematics (the module docstring), written once and made twice:
    for floats with math's functions (the scalar fast path) and for arrays with numpy's (the
    batch and `solutions`). Both run the same operations in the same order, so they agree but
    for the few ulps by which math's and numpy's functions differ. ``K`` is
    `LegKinematics._consts`; angles are wrapped by `core.transforms.wrap_angle`'s convention.

    ``bases(K, x, y, z)``: for the base facing the target (front) and the one facing away
    (flipped, which sees the target at -w in the leg's plane, w its distance from the yaw axis):
    the base angle t1, the shoulder-to-target vector (u, v) in the leg's plane, and the cosine c
    of the elbow angle (law of cosines; beyond +-1, with `_REACH_TOL`, out of that base's reach).
    ``elbows(K, u, v, c)``: (t2, t3) of the two elbows of a base, gamma = +g and gamma = -g
    (g = acos c)."""

    def bases(K, x, y, z):
        r0, z0, l1, l2, s1, o1, s2, o2, s3, o3, l11_22, k = K
        t1 = s1 * (atan2(y, x) - o1)
        if o1:  # with no offset, s1 * atan2 already lies in [-pi, pi]
            t1 = remainder(t1, TAU)
        w = sqrt(x * x + y * y)
        v = z - z0
        u, u_flip = w - r0, -w - r0
        return (t1, u, (u * u + v * v - l11_22) * k,
                remainder(t1 + math.pi, TAU), u_flip, (u_flip * u_flip + v * v - l11_22) * k, v)

    def elbows(K, u, v, c):
        r0, z0, l1, l2, s1, o1, s2, o2, s3, o3, l11_22, k = K
        c = clip(c)
        g = acos(c)
        beta = atan2(l2 * sqrt(1.0 - c * c), l1 + l2 * c)
        phi = atan2(v, u) - o2
        t3_pos, t3_neg = s3 * (g - o3), s3 * (-g - o3)
        if o3:  # with no offset, s3 * (+-g) already lies in [-pi, pi]
            t3_pos, t3_neg = remainder(t3_pos, TAU), remainder(t3_neg, TAU)
        return remainder(s2 * (phi - beta), TAU), t3_pos, remainder(s2 * (phi + beta), TAU), t3_neg

    return bases, elbows


def _clip_one(c: float) -> float:
    return 1.0 if c > 1.0 else (-1.0 if c < -1.0 else c)


_bases, _elbows = _closed_form(np.sqrt, np.arccos, np.arctan2, lambda c: np.clip(c, -1.0, 1.0), remainder)
_bases_one, _elbows_one = _closed_form(math.sqrt, math.acos, math.atan2, _clip_one, math.remainder)


def _branch(flipped, sign):
    """The index into BRANCHES of the candidate gamma = sign * g on a base: elbow up is gamma < 0
    in front and gamma > 0 on the flipped base (the plane seen from behind)."""
    return 2 * flipped + ((sign > 0) != flipped)


def _fmt(p) -> str:
    return "(" + ", ".join(f"{v:.6g}" for v in np.asarray(p, dtype=float).ravel()) + ")"


# --- failures: one typed reason per target that was not solved --------------------------


@dataclass(frozen=True)
class Failure:
    """Why a target was not solved. ``str()`` gives the message for a person."""

    target: tuple[float, float, float]
    status = -1

    @property
    def kind(self) -> str:
        return STATUS_NAMES[self.status]


@dataclass(frozen=True)
class OutOfReach(Failure):
    distance_mm: float
    reach_mm: tuple[float, float]
    limited_reach_mm: tuple[float, float] | None
    status = OUT_OF_REACH

    def __str__(self) -> str:
        lo, hi = self.reach_mm
        s = (
            f"target {_fmt(self.target)} mm is out of reach: {self.distance_mm:.2f} mm from the shoulder, "
            f"the leg reaches {lo:.2f}..{hi:.2f} mm"
        )
        if self.limited_reach_mm is not None:
            s += f" ({self.limited_reach_mm[0]:.2f}..{self.limited_reach_mm[1]:.2f} mm within the joint limits)"
        return s


@dataclass(frozen=True)
class JointLimit(Failure):
    """Reachable, but every solution needs a joint outside its limits. ``joint``/``needed_rad``
    are the worst violation of the candidate that comes closest."""

    joint: str
    needed_rad: float
    limit_rad: tuple[float, float]
    branch: str
    status = JOINT_LIMIT

    @property
    def excess_rad(self) -> float:
        lo, hi = self.limit_rad
        return max(lo - self.needed_rad, self.needed_rad - hi)

    def __str__(self) -> str:
        lo, hi = (math.degrees(v) for v in self.limit_rad)
        return (
            f"target {_fmt(self.target)} mm is reachable only outside the joint limits: "
            f"{self.joint} would need {math.degrees(self.needed_rad):.2f} deg ({self.branch}), "
            f"its limits are {lo:.2f}..{hi:.2f} deg ({math.degrees(self.excess_rad):.2f} deg beyond)"
        )


@dataclass(frozen=True)
class EnvelopeRejected(Failure):
    rule: str
    detail: str
    status = ENVELOPE

    def __str__(self) -> str:
        return f"target {_fmt(self.target)} mm is refused by the protection envelope ({self.rule}): {self.detail}"


@dataclass(frozen=True)
class InvalidTarget(Failure):
    detail: str
    status = INVALID

    def __str__(self) -> str:
        return f"target {_fmt(self.target)} is invalid: {self.detail}"


class IKError(ValueError):
    """Raised by the single-target API; carries the typed `Failure`."""

    def __init__(self, failure: Failure):
        super().__init__(str(failure))
        self.failure = failure


# --- the result of a batch ------------------------------------------------------------------


@dataclass
class IKResult:
    """Solutions of a batch of targets of shape (...).

    ``angles`` (..., 3) rad (NaN where not solved), ``ok`` (...), ``status`` (...) codes,
    ``branch`` (...) index into BRANCHES (-1 where not solved), ``targets`` (..., 3) the
    targets actually solved (after envelope clamps), ``clamped`` (...). ``reasons`` is an
    object array (...) holding a `Failure` per unsolved target and None elsewhere;
    ``notes`` holds what a clamp did. Both are built on first access: a million targets
    cost nothing until someone reads why.
    """

    angles: np.ndarray
    ok: np.ndarray
    status: np.ndarray
    branch: np.ndarray
    requested: np.ndarray
    targets: np.ndarray
    clamped: np.ndarray
    _kin: "LegKinematics" = field(repr=False)
    _rule: np.ndarray | None = field(default=None, repr=False)
    _link_code: np.ndarray | None = field(default=None, repr=False)
    _link_clearance: np.ndarray | None = field(default=None, repr=False)
    _limits: bool = field(default=True, repr=False)
    _rejected: np.ndarray | None = field(default=None, repr=False)
    _reasons: np.ndarray | None = field(default=None, repr=False)

    @property
    def reasons(self) -> np.ndarray:
        if self._reasons is None:
            out = np.full(self.ok.shape, None, dtype=object)
            for idx in map(tuple, np.argwhere(~self.ok)):
                out[idx] = self._failure(idx)
            self._reasons = out
        return self._reasons

    @property
    def notes(self) -> np.ndarray:
        """Per target: None, or a sentence saying how the envelope moved it."""
        out = np.full(self.ok.shape, None, dtype=object)
        for idx in map(tuple, np.argwhere(self.clamped)):
            rule = self._kin.envelope.rule_name(int(self._rule[idx]))
            out[idx] = f"clamped by {rule}: {_fmt(self.requested[idx])} -> {_fmt(self.targets[idx])} mm"
        return out

    def raise_if_failed(self) -> None:
        """Raise IKError for the first unsolved target, if any."""
        bad = np.argwhere(~self.ok)
        if len(bad):
            raise IKError(self.reasons[tuple(bad[0])])

    def _failure(self, idx) -> Failure:
        kin = self._kin
        target = tuple(float(v) for v in self.requested[idx])
        status = int(self.status[idx])
        if status == INVALID:
            return InvalidTarget(target, "coordinates must be finite numbers (mm)")
        if status == ENVELOPE:
            if self._rejected is not None and self._rejected[idx]:
                rule = kin.envelope.rule_name(int(self._rule[idx]))
                return EnvelopeRejected(target, rule, "the target lies inside it")
            code = int(self._link_code[idx])
            gap = float(self._link_clearance[idx])
            if code == 1:
                return EnvelopeRejected(target, "base capsule", f"a link would pass {-gap:.2f} mm into the leg's own base on every solution within the limits")
            return EnvelopeRejected(target, "the floor", f"the elbow would be {-gap:.2f} mm below the floor on every solution within the limits")
        return kin._explain_failure(np.asarray(self.targets[idx]), self._limits)


def _frozen(value, dtype) -> np.ndarray:
    a = np.array(value, dtype=dtype)
    a.setflags(write=False)
    return a


# What the batch path holds for a target solved as it is (shape ()): ok, status OK, not clamped
# nor rejected, no envelope rule (-1), link code 0 with an unbounded clearance. The scalar path
# of `inverse` shares these read-only arrays between its results.
_ONE_OK = (_frozen(True, bool), _frozen(OK, np.int8), _frozen(False, bool), _frozen(-1, np.int16),
           _frozen(0, np.int8), _frozen(np.inf, float))


# --- the leg --------------------------------------------------------------------------------


@dataclass(frozen=True)
class LegModel:
    """One leg of a robot specification, as arrays: its chain and the planar model derived from
    it, its servo map (with the leg's trims), its envelope, home pose and rated speed."""

    name: str
    spec: RobotSpec
    chain: tuple[Step, ...]
    planar: PlanarLeg
    servos: ServoMap
    envelope: Envelope
    home_rad: np.ndarray
    rated_speed_rad_s: float

    @classmethod
    def from_spec(cls, spec: RobotSpec, leg: str | None = None, calibration: str | Path | None = None) -> "LegModel":
        """The ``[leg]`` of a specification. ``leg`` names one of the robot's legs (``[legs.NAME]``:
        its trims); ``calibration`` names a trims file directly, which must exist."""
        if calibration is not None:
            cal = Path(calibration)
            if not cal.exists():
                raise DescriptionError(f"calibration file {cal} does not exist")
            trims = read_trims(cal)
        else:
            trims = spec.trims_of(leg)
        t = spec.leg
        return cls(
            name=spec.name if leg is None else f"{spec.name}/{leg}",
            spec=spec,
            chain=t.chain,
            planar=planar_from_chain(t.chain, f"{spec.source}: [leg].chain"),
            servos=ServoMap(t.joints).with_trims(trims),
            envelope=Envelope.from_spec(t.envelope),
            home_rad=np.radians(t.home_deg),
            rated_speed_rad_s=math.radians(t.rated_speed_deg_s),
        )


class LegKinematics:
    """Kinematics of one leg, built from a robot description.

    >>> k = LegKinematics()
    >>> k.forward([0.0, 0.0, 0.0]).round(2).tolist()
    [171.45, 0.0, 30.34]
    >>> r = k.inverse([89.61, 0.0, -68.17])
    >>> bool(r.ok), np.degrees(r.angles).round(1).tolist()
    (True, [0.0, 17.2, 68.8])
    """

    def __init__(self, model: "LegModel | None" = None):
        m = model if model is not None else LegModel.from_spec(load_spec())
        self.model = m
        self.name = m.name
        self.planar, self.chain, self.servos, self.envelope = m.planar, m.chain, m.servos, m.envelope
        self.home = m.home_rad
        self.rated_speed = m.rated_speed_rad_s
        self.lo, self.hi = m.servos.limits_rad
        self._lo_l, self._hi_l = self.lo.tolist(), self.hi.tolist()
        # for the scalar path: plain floats, the tolerance folded into the limits
        L = self.planar
        self._consts = (L.r0, L.z0, L.l1, L.l2, L.s1, L.o1, L.s2, L.o2, L.s3, L.o3,
                        L.l1 * L.l1 + L.l2 * L.l2, 1.0 / (2.0 * L.l1 * L.l2))
        self._home_l = tuple(self.home.tolist())
        # forward_one(t1, t2, t3) -> (x, y, z): the scalar fast path of `forward`, the same planar
        # kinematics on floats, bound to this leg (one call: no method frame around it)
        self.forward_one = partial(forward_in_plane_one, self.planar)
        self._lims = tuple(v - _LIMIT_TOL for v in self._lo_l) + tuple(v + _LIMIT_TOL for v in self._hi_l)
        self._no_lims = (-math.inf,) * 3 + (math.inf,) * 3
        if not self.within_limits(self.home):
            raise DescriptionError(f"{m.name}: home_deg {np.degrees(self.home).round(3).tolist()} is outside the joint limits")

    @classmethod
    def from_file(cls, path: str | Path | None = None, calibration: str | Path | None = None,
                  leg: str | None = None) -> "LegKinematics":
        """The leg of a robot description (None: the one that ships with quadarm). ``leg``
        picks one of the robot's legs (its calibration file); ``calibration`` names a file."""
        return cls(LegModel.from_spec(load_spec(path), leg, calibration))

    # -- forward ---------------------------------------------------------------------------

    def forward(self, q) -> np.ndarray:
        """Tip position (..., 3) mm for joint angles (..., 3) rad."""
        return planar_forward(self.planar, q)

    def forward_chain(self, q) -> np.ndarray:
        """Tip by multiplying the description's 4x4 chain: slow, the reference."""
        return chain_forward(self.chain, q)

    def points(self, q) -> np.ndarray:
        """Shoulder, elbow, tip (..., 3, 3) mm."""
        return planar_points(self.planar, q)

    def within_limits(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        return np.all((q >= self.lo - _LIMIT_TOL) & (q <= self.hi + _LIMIT_TOL), axis=-1)

    # -- inverse ---------------------------------------------------------------------------

    def solutions(self, p) -> tuple[np.ndarray, np.ndarray]:
        """All four closed-form candidates: angles (..., 4, 3) rad in BRANCHES order, and
        whether each exists (the target within reach for that base), (..., 4).
        Candidates that do not exist hold the nearest stretched/folded pose."""
        p = np.asarray(p, dtype=float)
        K = self._consts
        t1_front, u_front, c_front, t1_flip, u_flip, c_flip, v = _bases(K, p[..., 0], p[..., 1], p[..., 2])
        q = np.empty(p.shape[:-1] + (4, 3))
        exists = np.empty(p.shape[:-1] + (4,), dtype=bool)
        for flipped, t1, u, c in ((0, t1_front, u_front, c_front), (1, t1_flip, u_flip, c_flip)):
            within = np.abs(c) <= 1.0 + _REACH_TOL
            t2_pos, t3_pos, t2_neg, t3_neg = _elbows(K, u, v, c)
            for sign, t2, t3 in ((1.0, t2_pos, t3_pos), (-1.0, t2_neg, t3_neg)):
                j = _branch(flipped, sign)
                q[..., j, 0], q[..., j, 1], q[..., j, 2] = t1, t2, t3
                exists[..., j] = within
        return q, exists

    def inverse(self, p, current=None, limits: bool = True, envelope: bool = True) -> IKResult:
        """Solve targets (..., 3) mm. ``current`` (3,) or (..., 3) rad: the pose to stay
        closest to (default: the home pose). ``limits=False`` lifts the joint limits,
        ``envelope=False`` the protection envelope (both off: the bare geometry)."""
        req = np.asarray(p, dtype=float)
        if req.shape[-1:] != (3,):
            raise ValueError(f"targets must have shape (..., 3), got {req.shape}")
        cur = self.home if current is None else np.asarray(current, dtype=float)
        if req.shape == (3,) and limits and envelope and cur.ndim == 1:
            found = self._inverse_checked_one_result(req, cur)
            if found is not None:
                return found
        shape = req.shape[:-1]
        flat = req.reshape(-1, 3)
        if cur.ndim > 1:
            cur = np.broadcast_to(cur, shape + (3,)).reshape(-1, 3)
        finite = np.all(np.isfinite(flat), axis=-1)
        rule = rejected = None
        targets = np.where(finite[:, None], flat, 0.0)
        if envelope:
            chk = self.envelope.check_targets(targets)
            targets, rule, rejected = chk.targets, chk.rule, chk.rejected
        angles, branch, reach = self._best(targets, cur, limits)
        status = np.where(branch >= 0, OK, np.where(reach, JOINT_LIMIT, OUT_OF_REACH)).astype(np.int8)
        link_code = link_clear = None
        if envelope:
            status[rejected] = ENVELOPE
            link_code, link_clear = self._link_check(targets, angles, branch, cur, status, limits)
        status[~finite] = INVALID
        ok = status == OK
        angles[~ok] = np.nan
        branch[~ok] = -1
        clamped = (rule >= 0) & ~rejected & ok if envelope else np.zeros(ok.shape, dtype=bool)

        def sh(a, extra=()):
            return None if a is None else a.reshape(shape + extra)

        return IKResult(sh(angles, (3,)), sh(ok), sh(status), sh(branch), req, sh(targets, (3,)), sh(clamped),
                        self, sh(rule), sh(link_code), sh(link_clear), limits, sh(rejected))

    def _inverse_checked_one_result(self, req: np.ndarray, cur: np.ndarray) -> "IKResult | None":
        """`inverse` of one target (3,) with limits and envelope on, for the common case that
        `inverse_checked_points_one` covers (solved as it is, no rule acting, links clear):
        the same IKResult the batch path builds, without its array passes; None otherwise
        (the batch path then finds the answer and its reason)."""
        x, y, z = req.tolist()
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)) or self.envelope.acts_on_one(x, y, z):
            return None
        c1, c2, c3 = cur.tolist()
        best, b, _ = self._best_one(x, y, z, c1, c2, c3, True)
        if best is None or not self.envelope.links_clear_one(*self.points_one(*best)):
            return None
        yes, ok, no, no_rule, clear, unbounded = _ONE_OK
        return IKResult(np.array(best), yes, ok, np.array(b, dtype=np.int8), req, req.copy(), no, self, no_rule,
                        clear, unbounded, True, no)

    _CHUNK = 32768  # targets per pass: keeps the temporaries in cache
    SCALAR_MAX = 16  # up to this many targets, `inverse` solves them one by one in plain Python (the scalar path)

    def _best(self, p: np.ndarray, cur: np.ndarray, limits: bool):
        """The limit-aware choice for flat targets (N, 3): angles (N, 3), branch index (N,)
        (-1: no usable candidate) and whether any base reaches the target (N,)."""
        n = len(p)
        angles = np.full((n, 3), np.nan)
        branch = np.full(n, -1, dtype=np.int8)
        reach = np.zeros(n, dtype=bool)
        if n <= self.SCALAR_MAX:  # a few targets (a leg node's tick): the scalar path is faster
            cur_rows = np.broadcast_to(cur, (n, 3)).tolist()
            for i, ((x, y, z), (c1, c2, c3)) in enumerate(zip(p.tolist(), cur_rows)):
                best, b, reach[i] = self._best_one(x, y, z, c1, c2, c3, limits)
                if best is not None:
                    angles[i], branch[i] = best, b
            return angles, branch, reach
        for s in range(0, n, self._CHUNK):
            e = min(n, s + self._CHUNK)
            c = cur if cur.ndim == 1 else cur[s:e]
            self._best_chunk(p[s:e], c, limits, angles[s:e], branch[s:e], reach[s:e])
        return angles, branch, reach

    def _best_chunk(self, p, cur, limits, angles, branch, reach):
        K = self._consts
        lo, hi = self.lo - _LIMIT_TOL, self.hi + _LIMIT_TOL
        c1, c2, c3 = (cur[0], cur[1], cur[2]) if cur.ndim == 1 else (cur[:, 0], cur[:, 1], cur[:, 2])
        t1_front, u_front, c_front, t1_flip, u_flip, c_flip, v = _bases(K, p[:, 0], p[:, 1], p[:, 2])
        reach_front, reach_flip = np.abs(c_front) <= 1.0 + _REACH_TOL, np.abs(c_flip) <= 1.0 + _REACH_TOL
        reach |= reach_front | reach_flip
        if limits:
            front_ok = reach_front & (t1_front >= lo[0]) & (t1_front <= hi[0])
            flip_ok = reach_flip & (t1_flip >= lo[0]) & (t1_flip <= hi[0])
        else:
            front_ok, flip_ok = reach_front, reach_flip
        if limits and hi[0] - lo[0] < math.pi:
            # the t1 limits span less than half a turn: at most one base can face the target
            # within them, so one planar solve per target does (this halves the cost)
            f = flip_ok & ~front_ok
            passes = [(f, np.where(f, t1_flip, t1_front), np.where(f, u_flip, u_front), np.where(f, c_flip, c_front), front_ok | flip_ok)]
        else:
            passes = [(False, t1_front, u_front, c_front, front_ok), (True, t1_flip, u_flip, c_flip, flip_ok)]
        n = len(p)
        best_cost = np.full(n, np.inf)
        b1, b2, b3 = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
        for flipped, t1, u, c, usable in passes:
            d1 = (t1 - c1) ** 2
            t2_pos, t3_pos, t2_neg, t3_neg = _elbows(K, u, v, c)
            for sign, t2, t3 in ((1.0, t2_pos, t3_pos), (-1.0, t2_neg, t3_neg)):
                ok = usable
                if limits:
                    ok = ok & (t2 >= lo[1]) & (t2 <= hi[1]) & (t3 >= lo[2]) & (t3 <= hi[2])
                cost = d1 + (t2 - c2) ** 2 + (t3 - c3) ** 2
                better = ok & (cost < best_cost)
                np.copyto(best_cost, cost, where=better)
                np.copyto(b1, t1, where=better)
                np.copyto(b2, t2, where=better)
                np.copyto(b3, t3, where=better)
                np.copyto(branch, np.asarray(_branch(flipped, sign), dtype=np.int8), where=better)
        angles[:, 0], angles[:, 1], angles[:, 2] = b1, b2, b3

    @staticmethod
    def _choose(q: np.ndarray, usable: np.ndarray, cur: np.ndarray):
        d = q - cur[..., None, :]
        cost = np.einsum("...ij,...ij->...i", d, d)
        cost[~usable] = np.inf
        branch = np.argmin(cost, axis=-1)
        angles = np.take_along_axis(q, branch[..., None, None], axis=-2)[..., 0, :]
        return angles, branch.astype(np.int8), usable.any(-1)

    def _link_check(self, targets, angles, branch, cur, status, limits):
        """Where the chosen pose puts a link into the base or the elbow under the floor, take
        the next closest candidate that is clear; with none, the target becomes ENVELOPE.
        Returns the first offence per target (code, clearance) for the reasons."""
        code, clear = self.envelope.link_problems(self.points(angles))
        idx = np.nonzero((code > 0) & (status == OK))[0]
        if len(idx):
            q, exists = self.solutions(targets[idx])
            usable = exists & (self.within_limits(q) if limits else True)
            c_idx = cur if cur.ndim == 1 else cur[idx]
            for _ in range(4):
                a, b, anyu = self._choose(q, usable, c_idx)
                c2, _ = self.envelope.link_problems(self.points(a))
                bad = anyu & (c2 > 0)
                if not bad.any():
                    break
                usable[np.nonzero(bad)[0], b[bad]] = False
            fine = anyu & ~bad
            angles[idx] = a
            branch[idx] = np.where(fine, b, -1)
            status[idx] = np.where(fine, OK, ENVELOPE)
        return code, clear

    def inverse_one(self, x: float, y: float, z: float, current=None) -> tuple[float, float, float]:
        """Scalar fast path of ``inverse(..., envelope=False)``: the limit-aware choice for one
        target, returned as (t1, t2, t3) rad; raises IKError (with the typed reason)."""
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            raise IKError(InvalidTarget((x, y, z), "coordinates must be finite numbers (mm)"))
        c1, c2, c3 = self._home_l if current is None else current
        best, _, _ = self._best_one(x, y, z, c1, c2, c3, True)
        if best is None:
            raise IKError(self._explain_failure(np.array([x, y, z]), True))
        return best

    def inverse_checked_one(self, x: float, y: float, z: float, current) -> tuple[float, float, float] | None:
        """Scalar fast path of ``inverse(p, current)`` (joint limits and envelope on) for its
        common case: the angles (t1, t2, t3) rad when the target is solved as it is, with no
        envelope rule acting on it and the chosen pose's links clear; None in every other
        case (invalid, clamped, refused, out of reach, beyond the limits, or a pose whose links
        make `inverse` look at the other candidates): then `inverse` has the answer and its
        reason. Where this returns angles, `inverse` returns the same ones, ok and unclamped."""
        found = self.inverse_checked_points_one(x, y, z, current)
        return None if found is None else found[0]

    def inverse_checked_points_one(self, x: float, y: float, z: float, current):
        """`inverse_checked_one`, with the pose's shoulder, elbow and tip (`points_one`), which
        its link check computed anyway: (angles, points) or None."""
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)) or self.envelope.acts_on_one(x, y, z):
            return None
        c1, c2, c3 = current
        best, _, _ = self._best_one(x, y, z, c1, c2, c3, True)
        if best is None:
            return None
        pts = self.points_one(*best)
        return (best, pts) if self.envelope.links_clear_one(*pts) else None

    def points_one(self, t1: float, t2: float, t3: float):
        """Scalar fast path of `points`: shoulder, elbow and tip as three 3-tuples (mm)."""
        L = self.planar
        x, y, z, c, s, r_elbow, z_elbow = forward_in_plane_one(L, t1, t2, t3, with_elbow=True)
        return (L.r0 * c, L.r0 * s, L.z0), (r_elbow * c, r_elbow * s, z_elbow), (x, y, z)

    def _best_one(self, x, y, z, c1, c2, c3, limits: bool):
        """The scalar form of `_best_chunk`, candidate for candidate in the same order (so exact
        ties go the same way): (angles or None, branch index, whether any base reaches)."""
        K = self._consts
        lo1, lo2, lo3, hi1, hi2, hi3 = self._lims if limits else self._no_lims
        t1_front, u_front, c_front, t1_flip, u_flip, c_flip, v = _bases_one(K, x, y, z)
        best, branch, reach = None, -1, False
        best_cost = math.inf
        for flipped, t1, u, c in ((0, t1_front, u_front, c_front), (1, t1_flip, u_flip, c_flip)):
            if c > 1.0 + _REACH_TOL or c < -1.0 - _REACH_TOL:
                continue
            reach = True
            if not lo1 <= t1 <= hi1:
                continue
            d1 = (t1 - c1) ** 2
            t2_pos, t3_pos, t2_neg, t3_neg = _elbows_one(K, u, v, c)
            for sign, t2, t3 in ((1.0, t2_pos, t3_pos), (-1.0, t2_neg, t3_neg)):
                if lo2 <= t2 <= hi2 and lo3 <= t3 <= hi3:
                    cost = d1 + (t2 - c2) ** 2 + (t3 - c3) ** 2
                    if cost < best_cost:
                        best_cost, best, branch = cost, (t1, t2, t3), _branch(flipped, sign)
        return best, branch, reach

    # -- reasons ---------------------------------------------------------------------------

    def shoulder_distance(self, p) -> np.ndarray:
        """Distance (...) mm from the shoulder (with the base facing the target) to p."""
        p = np.asarray(p, dtype=float)
        L = self.planar
        return np.hypot(np.hypot(p[..., 0], p[..., 1]) - L.r0, p[..., 2] - L.z0)

    def limited_reach_mm(self) -> tuple[float, float]:
        """Shoulder distances the forearm angle allows within the t3 limits."""
        L = self.planar
        t3 = np.linspace(self.lo[2], self.hi[2], 4001)
        d = np.sqrt(L.l1 ** 2 + L.l2 ** 2 + 2 * L.l1 * L.l2 * np.cos(L.o3 + L.s3 * t3))
        return float(d.min()), float(d.max())

    def _explain_failure(self, target: np.ndarray, limits: bool) -> Failure:
        t = tuple(float(v) for v in target)
        q, exists = self.solutions(target)
        if not exists.any():
            return OutOfReach(t, float(self.shoulder_distance(target)), self.planar.reach_mm,
                              self.limited_reach_mm() if limits else None)
        best = None
        for j in np.nonzero(exists)[0]:
            over = np.maximum(self.lo - q[j], q[j] - self.hi)
            worst = int(np.argmax(over))
            total = float(np.clip(over, 0, None).sum())
            if best is None or total < best[0]:
                best = (total, j, worst)
        _, j, worst = best
        return JointLimit(t, JOINTS[worst], float(q[j, worst]), (float(self.lo[worst]), float(self.hi[worst])), BRANCHES[j])

    # -- servo edge --------------------------------------------------------------------------

    def servo_deg(self, q) -> np.ndarray:
        return self.servos.servo_deg(q)

    def pulse_us(self, q) -> np.ndarray:
        return self.servos.pulse_us(self.servos.servo_deg(q))
