"""Collisions of the legs with each other and with the body they hang from, as capsules.

Every leg is, for this purpose, three capsules in the body frame: its base (the servo stack,
fixed), its upper link (shoulder-elbow) and its forearm (elbow-tip). Two legs collide when any
capsule of one comes closer than the clearance to a capsule of the other; a leg hits the body
when a moving link comes closer than the clearance to the body box.

Everything is computed for all legs at once, from their joint angles and mounts (anything with
``to_body(points)``), so each leg node can check itself against its neighbours with the links
it computes from the same targets message.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .capsules import segment_distance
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
    return f"{c.names[a]} {PART_NAMES[ca]} / {c.names[b]} {PART_NAMES[cb]}"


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
