"""Collisions of the legs with each other and with the body they hang from, as capsules.

Every leg is, for this purpose, three capsules in the body frame: its base (the servo stack,
fixed), its upper link (shoulder-elbow) and its forearm (elbow-tip). Two legs collide when any
capsule of one comes closer than the clearance to a capsule of the other; a leg hits the body
when a moving link comes closer than the clearance to the body box.

Everything is computed for all legs at once, from their joint angles and mounts (anything with
``to_body(points)``), so each leg node can check itself against its neighbours with the links
it computes from the same targets message. `LegShape` and the functions after it are the
scalar fast paths of the same checks for one tick of a leg node (plain floats, pairs of legs
that cannot touch skipped by a bounding-box test), tested against the batch functions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .capsules import segment_distance, segment_distance_one
from .kinematics import LegKinematics

PART_NAMES = ("upper link", "forearm", "base")


@dataclass(frozen=True)
class Capsules:
    """Capsules of several legs in the body frame: segments (L, 3, 2, 3), radii (L, 3);
    capsule 2 of each leg is its fixed base."""

    names: tuple[str, ...]
    segments: np.ndarray
    radii: np.ndarray


def leg_capsules(names, legs: list[LegKinematics], mounts, q) -> Capsules:
    """Capsules of legs ``names`` at joint angles q (L, 3)."""
    q = np.asarray(q, dtype=float)
    segs = np.empty((len(names), 3, 2, 3))
    radii = np.empty((len(names), 3))
    for i, (k, mount) in enumerate(zip(legs, mounts)):
        pts = mount.to_body(k.points(q[i]))  # shoulder, elbow, tip
        segs[i, 0] = pts[[0, 1]]
        segs[i, 1] = pts[[1, 2]]
        b = k.envelope.base
        segs[i, 2] = mount.to_body(np.stack([b.p0, b.p1])) if b is not None else pts[[0, 0]]
        radii[i] = (k.envelope.link_radius, k.envelope.link_radius, b.radius if b is not None else 0.0)
    return Capsules(tuple(names), segs, radii)


@lru_cache(maxsize=8)
def _pairs(n_legs: int):
    """Index arrays of every capsule pair between two different legs with a moving part."""
    out = []
    for a in range(n_legs):
        for b in range(a + 1, n_legs):
            for ca in range(3):
                for cb in range(3):
                    if ca < 2 or cb < 2:
                        out.append((a, ca, b, cb))
    return tuple(np.array(out).T)


def leg_clearances(c: Capsules) -> tuple[np.ndarray, np.ndarray]:
    """Surface-to-surface clearance (mm, negative = overlap) between every two legs, (L, L)
    (inf on the diagonal), and for each pair the index of its closest capsule pair."""
    a, ca, b, cb = _pairs(len(c.names))
    d = segment_distance(c.segments[a, ca, 0], c.segments[a, ca, 1], c.segments[b, cb, 0], c.segments[b, cb, 1])
    d = d - c.radii[a, ca] - c.radii[b, cb]
    n = len(c.names)
    out = np.full((n, n), np.inf)
    which = np.full((n, n), -1)
    pair = a * n + b
    order = np.lexsort((d, pair))  # by leg pair, closest first
    first = order[np.r_[True, pair[order][1:] != pair[order][:-1]]]
    out[a[first], b[first]] = out[b[first], a[first]] = d[first]
    which[a[first], b[first]] = which[b[first], a[first]] = first
    return out, which


def describe_pair(c: Capsules, which: int) -> str:
    a, ca, b, cb = (int(v[which]) for v in _pairs(len(c.names)))
    return describe_parts(c.names[a], ca, c.names[b], cb)


def describe_parts(leg_a: str, part_a: int, leg_b: str, part_b: int) -> str:
    return f"{leg_a} {PART_NAMES[part_a]} / {leg_b} {PART_NAMES[part_b]}"


def box_clearance(c: Capsules, lo, hi, samples: int = 17) -> np.ndarray:
    """Per leg (L,): smallest distance (mm, negative = inside) from its moving links'
    surfaces to a box, measured on points along each link."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    t = np.linspace(0.0, 1.0, samples)[:, None]
    seg = c.segments[:, :2]  # (L, 2, 2, 3)
    p = seg[:, :, None, 0] + t * (seg[:, :, None, 1] - seg[:, :, None, 0])  # (L, 2, S, 3)
    outside = np.maximum(np.maximum(lo - p, p - hi), 0.0)
    d_out = np.linalg.norm(outside, axis=-1)
    d_in = np.min(np.minimum(p - lo, hi - p), axis=-1)
    d = np.where(d_out > 0, d_out, -d_in) - c.radii[:, :2, None]
    return d.min(axis=(1, 2))


# --- scalar fast paths: one tick of a leg node ---------------------------------------------------


@dataclass(frozen=True)
class LegShape:
    """One leg for the scalar checks: its kinematics, its mount as plain floats (cos, sin of
    its yaw, its position) and its fixed base capsule in the body frame."""

    name: str
    k: LegKinematics
    cos: float
    sin: float
    xyz: tuple[float, float, float]
    base: tuple[tuple[float, float, float], tuple[float, float, float]] | None
    base_radius: float
    link_radius: float

    @classmethod
    def of(cls, name: str, k: LegKinematics, mount) -> "LegShape":
        b = k.envelope.base
        base = None if b is None else tuple(tuple(map(float, p)) for p in mount.to_body(np.stack([b.p0, b.p1])))
        return cls(name, k, math.cos(mount.yaw), math.sin(mount.yaw), tuple(map(float, mount.xyz)), base,
                   float(b.radius) if b is not None else 0.0, float(k.envelope.link_radius))

    def capsules(self, q, points=None) -> tuple:
        """Scalar `leg_capsules` of this leg at joint angles q: the segments (upper link,
        forearm, base), each a pair of 3-tuples in the body frame, their radii, the
        axis-aligned box (lo, hi) around the three capsules and the boxes of the two moving
        links' segments. ``points``: q's `points_one`, when the caller has them."""
        c, s, (tx, ty, tz) = self.cos, self.sin, self.xyz
        (x0, y0, z0), (x1, y1, z1), (x2, y2, z2) = points or self.k.points_one(*q)
        sh = (c * x0 - s * y0 + tx, s * x0 + c * y0 + ty, z0 + tz)
        el = (c * x1 - s * y1 + tx, s * x1 + c * y1 + ty, z1 + tz)
        tip = (c * x2 - s * y2 + tx, s * x2 + c * y2 + ty, z2 + tz)
        base = self.base if self.base is not None else (sh, sh)
        upper, fore = _bounds(sh, el, 0.0), _bounds(el, tip, 0.0)
        lr = self.link_radius
        lo, hi = _merge(_merge(_grow(upper, lr), _grow(fore, lr)), _bounds(*base, self.base_radius))
        return ((sh, el), (el, tip), base), (lr, lr, self.base_radius), (lo, hi), (upper, fore)


def _bounds(a, b, r: float):
    """The axis-aligned box (lo, hi) around points a and b, grown by r."""
    return ((a[0] if a[0] < b[0] else b[0]) - r, (a[1] if a[1] < b[1] else b[1]) - r, (a[2] if a[2] < b[2] else b[2]) - r), \
           ((a[0] if a[0] > b[0] else b[0]) + r, (a[1] if a[1] > b[1] else b[1]) + r, (a[2] if a[2] > b[2] else b[2]) + r)


def _grow(box, r: float):
    (l0, l1, l2), (h0, h1, h2) = box
    return (l0 - r, l1 - r, l2 - r), (h0 + r, h1 + r, h2 + r)


def _merge(a, b):
    """The box around two boxes (lo, hi)."""
    return _bounds(a[0], b[0], 0.0)[0], _bounds(a[1], b[1], 0.0)[1]


def _box_gap(lo_a, hi_a, lo_b, hi_b) -> float:
    """Distance between two axis-aligned boxes (0 when they overlap)."""
    g = 0.0
    for la, ha, lb, hb in zip(lo_a, hi_a, lo_b, hi_b):
        d = la - hb if la - hb > lb - ha else lb - ha
        if d > 0.0:
            g += d * d
    return math.sqrt(g)


def box_clearance_one(caps, lo, hi, samples: int = 17, enough: float = math.inf) -> float:
    """Scalar `box_clearance` of one leg's capsules (`LegShape.capsules`) against a box
    (lo, hi 3-tuples): the same points along each moving link, the same distances. A link
    whose bounding box keeps at least ``enough`` mm from the box is not sampled (none of its
    points can come closer): the result is then a lower bound, at least ``enough``."""
    segments, radii, _, link_boxes = caps
    best = math.inf
    for (p0, p1), r, (s_lo, s_hi) in zip(segments[:2], radii[:2], link_boxes):
        if _box_gap(s_lo, s_hi, lo, hi) - r >= enough:
            best = min(best, enough)
            continue
        for i in range(samples):
            t = i / (samples - 1)
            out2 = 0.0
            d_in = math.inf
            for a in range(3):
                p = p0[a] + t * (p1[a] - p0[a])
                o = max(max(lo[a] - p, p - hi[a]), 0.0)
                out2 += o * o
                d_in = min(d_in, min(p - lo[a], hi[a] - p))
            d_out = math.sqrt(out2)
            best = min(best, (d_out if d_out > 0 else -d_in) - r)
    return best


def pair_clearance_one(caps_a, caps_b, enough: float = math.inf) -> tuple[float, int, int]:
    """Scalar `leg_clearances` of two legs (each `LegShape.capsules`): the surface clearance
    of their closest capsule pair with a moving part and which parts those are (the first
    closest in `_pairs` order), or (a lower bound >= ``enough``, -1, -1) when the boxes
    around the two legs keep at least that far apart."""
    (segs_a, r_a, (lo_a, hi_a), _), (segs_b, r_b, (lo_b, hi_b), _) = caps_a, caps_b
    gap = _box_gap(lo_a, hi_a, lo_b, hi_b)
    if gap >= enough:
        return gap, -1, -1
    best, which = math.inf, (-1, -1)
    for ca in range(3):
        for cb in range(3):
            if ca < 2 or cb < 2:
                d = segment_distance_one(*segs_a[ca], *segs_b[cb]) - r_a[ca] - r_b[cb]
                if d < best:
                    best, which = d, (ca, cb)
    return best, which[0], which[1]
