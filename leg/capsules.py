"""Distances between line segments, batched: the primitive behind every capsule test
(a link against the leg's own base here, a link against another leg's link in the gait layer).

A capsule is a segment with a radius; two capsules touch when the distance between their
segments is at most the sum of the radii.
"""

from __future__ import annotations

import math

import numpy as np


def segment_distance(p0, p1, q0, q1) -> np.ndarray:
    """Shortest distance between segments p0-p1 and q0-q1; all inputs (..., 3), output (...).

    Closed form of Ericson, *Real-Time Collision Detection* 5.1.9, with both parameters
    clamped to [0, 1] and degenerate (zero-length) segments handled.

    >>> float(segment_distance([0, 0, 0], [10, 0, 0], [5, -5, 3], [5, 5, 3]))
    3.0
    """
    p0, p1, q0, q1 = (np.asarray(a, dtype=float) for a in (p0, p1, q0, q1))
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.einsum("...i,...i", d1, d1)
    e = np.einsum("...i,...i", d2, d2)
    f = np.einsum("...i,...i", d2, r)
    c = np.einsum("...i,...i", d1, r)
    b = np.einsum("...i,...i", d1, d2)
    eps = 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        a_ok, e_ok = a > eps, e > eps
        denom = a * e - b * b
        # both proper segments: the closest points of the two lines, s clamped first
        s = np.where(denom > eps * np.maximum(a * e, eps), np.clip((b * f - c * e) / denom, 0.0, 1.0), 0.0)
        t = np.where(e_ok, (b * s + f) / e, 0.0)
        # t outside [0, 1]: clamp it and recompute s for that end of q
        s = np.where(t < 0.0, np.clip(-c / a, 0.0, 1.0), s)
        s = np.where(t > 1.0, np.clip((b - c) / a, 0.0, 1.0), s)
        t = np.clip(t, 0.0, 1.0)
        # q degenerates to a point: the closest point of p to it
        s = np.where(~e_ok, np.clip(-c / a, 0.0, 1.0), s)
        t = np.where(~e_ok, 0.0, t)
        # p degenerates to a point: the closest point of q to it (both points: s = t = 0)
        s = np.where(~a_ok, 0.0, s)
        t = np.where(~a_ok, np.where(e_ok, np.clip(f / e, 0.0, 1.0), 0.0), t)
    closest_p = p0 + d1 * s[..., None]
    closest_q = q0 + d2 * t[..., None]
    return np.linalg.norm(closest_p - closest_q, axis=-1)


def segment_distance_one(p0, p1, q0, q1) -> float:
    """Scalar fast path of `segment_distance` for one pair of segments, each end a 3-tuple of
    floats: the same closed form, branch for branch, in plain floats (a leg node's tick checks
    a few dozen pairs; numpy's per-call overhead is most of their cost).

    >>> segment_distance_one((0, 0, 0), (10, 0, 0), (5, -5, 3), (5, 5, 3))
    3.0
    """
    d1x, d1y, d1z = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    d2x, d2y, d2z = q1[0] - q0[0], q1[1] - q0[1], q1[2] - q0[2]
    rx, ry, rz = p0[0] - q0[0], p0[1] - q0[1], p0[2] - q0[2]
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    eps = 1e-12
    if a <= eps:  # p is a point: the closest point of q to it (both points: s = t = 0)
        s = 0.0
        t = min(1.0, max(0.0, f / e)) if e > eps else 0.0
    else:
        c = d1x * rx + d1y * ry + d1z * rz
        if e <= eps:  # q is a point: the closest point of p to it
            s, t = min(1.0, max(0.0, -c / a)), 0.0
        else:
            b = d1x * d2x + d1y * d2y + d1z * d2z
            denom = a * e - b * b
            s = min(1.0, max(0.0, (b * f - c * e) / denom)) if denom > eps * max(a * e, eps) else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                s, t = min(1.0, max(0.0, -c / a)), 0.0
            elif t > 1.0:
                s, t = min(1.0, max(0.0, (b - c) / a)), 1.0
    dx = p0[0] + d1x * s - (q0[0] + d2x * t)
    dy = p0[1] + d1y * s - (q0[1] + d2y * t)
    dz = p0[2] + d1z * s - (q0[2] + d2z * t)
    return math.sqrt(dx * dx + dy * dy + dz * dz)
