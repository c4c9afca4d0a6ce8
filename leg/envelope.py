"""The protection envelope of the paper, as data: where the tip may go, and where the links
may not. Applied to every target; every change or refusal is reported, never silent.

Two stages:
- on the target (before IK): the floor (the table under the leg) and keep-out boxes, each
  either clamping the target onto its boundary or rejecting it;
- on the solved pose (after IK): the links, as capsules, must keep clear of the leg's own
  base, and the elbow must stay above the floor. This is what the paper's clamps could not
  see: a target can be fine while the forearm sweeps through the servo stack to reach it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from core.spec import EnvelopeSpec

from .capsules import segment_distance, segment_distance_one


@dataclass(frozen=True)
class Box:
    name: str
    lo: np.ndarray
    hi: np.ndarray
    action: str


@dataclass(frozen=True)
class Capsule:
    p0: np.ndarray
    p1: np.ndarray
    radius: float


@dataclass(frozen=True)
class TargetCheck:
    """What the target stage did: the targets to solve, and per target which rule acted
    (-1 none, 0 the floor, k + 1 keep-out box k) and whether it rejected."""

    targets: np.ndarray
    rule: np.ndarray
    rejected: np.ndarray

    @property
    def clamped(self) -> np.ndarray:
        return (self.rule >= 0) & ~self.rejected


@dataclass(frozen=True)
class Envelope:
    floor_z: float = -np.inf
    floor_action: str = "clamp"
    boxes: tuple[Box, ...] = ()
    base: Capsule | None = None
    link_radius: float = 0.0

    @classmethod
    def from_spec(cls, e: EnvelopeSpec) -> "Envelope":
        """The envelope of a robot specification's ``[leg.envelope]``, as arrays."""
        c = e.base_capsule
        return cls(
            floor_z=-np.inf if e.floor_z_mm is None else e.floor_z_mm,
            floor_action=e.floor_action,
            boxes=tuple(Box(b.name, np.array(b.min_mm), np.array(b.max_mm), b.action) for b in e.keep_out),
            base=None if c is None else Capsule(np.array(c.p0_mm), np.array(c.p1_mm), c.radius_mm),
            link_radius=e.link_radius_mm,
        )

    def rule_name(self, rule: int) -> str:
        return "the floor" if rule == 0 else f"keep-out box {self.boxes[rule - 1].name!r}"

    def check_targets(self, p: np.ndarray) -> TargetCheck:
        """Apply the floor and the boxes to targets (..., 3) mm."""
        out = np.array(p, dtype=float, copy=True)
        rule = np.full(out.shape[:-1], -1, dtype=np.int16)
        rejected = np.zeros(out.shape[:-1], dtype=bool)
        below = out[..., 2] < self.floor_z
        if below.any():
            rule[below] = 0
            if self.floor_action == "reject":
                rejected |= below
            else:
                out[below, 2] = self.floor_z
        for k, box in enumerate(self.boxes):
            inside = np.all((out > box.lo) & (out < box.hi), axis=-1) & ~rejected
            if not inside.any():
                continue
            rule[inside] = k + 1
            if box.action == "reject":
                rejected |= inside
            else:
                out[inside] = _push_out(out[inside], box)
        # a box's push can move a target under the floor or into another box: a target that
        # no longer keeps every rule is rejected, never solved
        broken = ~rejected & (out[..., 2] < self.floor_z)
        for box in self.boxes:
            broken |= ~rejected & np.all((out > box.lo) & (out < box.hi), axis=-1)
        rejected |= broken
        return TargetCheck(out, rule, rejected)

    def link_problems(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For poses given as shoulder/elbow/tip points (..., 3, 3): a code per pose (0 clear,
        1 a link inside the base capsule, 2 the elbow below the floor) and the clearance (mm,
        negative = penetration) of the worst offence."""
        code = np.zeros(points.shape[:-2], dtype=np.int8)
        clearance = np.full(points.shape[:-2], np.inf)
        if self.base is not None:
            need = self.base.radius + self.link_radius
            todo = np.ones(code.shape, dtype=bool)
            if np.abs(self.base.p0[:2]).max() < 1e-12 and np.abs(self.base.p1[:2]).max() < 1e-12:
                # the base axis is the z axis, and a leg's links lie in a vertical plane through
                # it: a link whose two ends are on one side of the axis, each at least `need`
                # from it, stays that far from it all along (a cheap exact pre-test)
                xy = points[..., :2]
                rad = np.hypot(xy[..., 0], xy[..., 1])
                same_side = np.einsum("...i,...i", xy[..., :-1, :], xy[..., 1:, :]) >= 0
                clear = np.all((rad[..., :-1] >= need) & (rad[..., 1:] >= need) & same_side, axis=-1)
                todo = ~clear
            if todo.any():
                pts = points[todo]
                d = np.minimum(
                    segment_distance(pts[:, 0], pts[:, 1], self.base.p0, self.base.p1),
                    segment_distance(pts[:, 1], pts[:, 2], self.base.p0, self.base.p1),
                ) - need
                hit = d < 0
                sub_code = np.where(hit, 1, 0).astype(np.int8)
                code[todo] = sub_code
                clearance[todo] = np.where(hit, d, np.inf)
        elbow_gap = points[..., 1, 2] - self.floor_z
        low = (elbow_gap < -1e-9) & (code == 0)
        code[low] = 2
        clearance = np.where(low, elbow_gap, clearance)
        return code, clearance


    # -- the scalar fast paths (one target, one pose: a leg node's tick) ------------------------------

    @cached_property
    def _scalar(self):
        """The envelope as plain floats: the boxes' bounds, the base capsule's ends, the
        clearance a link needs from its axis, and whether that axis is the z axis."""
        boxes = tuple((tuple(map(float, b.lo)), tuple(map(float, b.hi))) for b in self.boxes)
        if self.base is None:
            return boxes, None, None, 0.0, False
        b0, b1 = tuple(map(float, self.base.p0)), tuple(map(float, self.base.p1))
        on_z = max(abs(b0[0]), abs(b0[1]), abs(b1[0]), abs(b1[1])) < 1e-12
        return boxes, b0, b1, float(self.base.radius + self.link_radius), on_z

    def acts_on_one(self, x: float, y: float, z: float) -> bool:
        """Whether any target rule (the floor, a keep-out box) would clamp or reject the
        target: `check_targets` of one target changes or refuses it exactly when this is true."""
        if z < self.floor_z:
            return True
        for (lx, ly, lz), (hx, hy, hz) in self._scalar[0]:
            if lx < x < hx and ly < y < hy and lz < z < hz:
                return True
        return False

    def links_clear_one(self, shoulder, elbow, tip) -> bool:
        """Scalar fast path of `link_problems` for one pose (three 3-tuples): True exactly when
        its code is 0 (no link in the base capsule, the elbow above the floor)."""
        if elbow[2] - self.floor_z < -1e-9:
            return False
        _, b0, b1, need, on_z = self._scalar
        if b0 is None:
            return True
        if on_z:  # the cheap exact pre-test of `link_problems`
            ok = True
            for a, b in ((shoulder, elbow), (elbow, tip)):
                if (math.hypot(a[0], a[1]) < need or math.hypot(b[0], b[1]) < need
                        or a[0] * b[0] + a[1] * b[1] < 0):
                    ok = False
                    break
            if ok:
                return True
        d = min(segment_distance_one(shoulder, elbow, b0, b1), segment_distance_one(elbow, tip, b0, b1)) - need
        return not d < 0


def _push_out(p: np.ndarray, box: Box) -> np.ndarray:
    """Move points inside a box to the nearest face."""
    d_lo, d_hi = p - box.lo, box.hi - p
    d = np.concatenate([d_lo, d_hi], axis=-1)
    face = np.argmin(d, axis=-1)
    out = p.copy()
    rows = np.arange(len(p))
    axis = face % 3
    out[rows, axis] = np.where(face < 3, box.lo[axis], box.hi[axis])
    return out
