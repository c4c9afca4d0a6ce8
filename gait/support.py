"""Static stability in the ground plane: the support polygon of the feet in stance, the
margin of the mass centre inside it, and where to put the mass centre to get a margin.
All 2-D, millimetres.
"""

from __future__ import annotations

import math

import numpy as np

from core.transforms import convex_hull


def _cross(o, a, b) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _point_segment(p, a, b):
    d = b - a
    n2 = float(d @ d)
    t = 0.0 if n2 == 0 else min(1.0, max(0.0, float((p - a) @ d) / n2))
    return a + t * d


def margin(feet_xy, c) -> float:
    """Signed distance (mm) from c to the edge of the support polygon of feet_xy (n, 2):
    positive inside, negative outside (with fewer than three feet, minus the distance to
    the segment or point they make).

    >>> margin([[0, 0], [100, 0], [0, 100]], [20, 20])
    20.0
    """
    # plain floats: it runs every planner tick on three or four points
    cx, cy = np.asarray(c, dtype=float).tolist()
    hull = [tuple(p) for p in convex_hull(feet_xy).tolist()]
    if len(hull) == 0:
        return -math.inf
    if len(hull) == 1:
        return -math.hypot(cx - hull[0][0], cy - hull[0][1])
    edges = list(zip(hull, hull[1:] + hull[:1])) if len(hull) > 2 else [(hull[0], hull[1])]
    if len(hull) == 2:
        return -_distance_to_segment(cx, cy, *edges[0])
    inside = True
    best = math.inf
    for (ax, ay), (bx, by) in edges:
        ex, ey = bx - ax, by - ay
        signed = (ex * (cy - ay) - ey * (cx - ax)) / math.hypot(ex, ey)
        inside &= signed >= 0
        best = min(best, abs(signed) if signed >= 0 else math.inf)
    if inside:
        return best
    return -min(_distance_to_segment(cx, cy, a, b) for a, b in edges)


def _distance_to_segment(px: float, py: float, a, b) -> float:
    dx, dy = b[0] - a[0], b[1] - a[1]
    n2 = dx * dx + dy * dy
    t = 0.0 if n2 == 0 else min(1.0, max(0.0, ((px - a[0]) * dx + (py - a[1]) * dy) / n2))
    return math.hypot(px - (a[0] + t * dx), py - (a[1] + t * dy))


def incircle(tri) -> tuple[np.ndarray, float]:
    """Centre and radius of the circle inscribed in a triangle (3, 2)."""
    a, b, c = np.asarray(tri, dtype=float)
    la, lb, lc = np.linalg.norm(b - c), np.linalg.norm(c - a), np.linalg.norm(a - b)
    s = la + lb + lc
    if s == 0:
        return a.copy(), 0.0
    centre = (la * a + lb * b + lc * c) / s
    area = abs(_cross(a, b, c)) / 2
    return centre, 2 * area / s


def nearest_with_margin(tri, p, m: float) -> tuple[np.ndarray, float]:
    """The point closest to p that lies inside triangle tri (3, 2) at least m from its
    edges, and the margin achieved there (less than m only when the triangle is too small:
    then its incentre)."""
    p = np.asarray(p, dtype=float)
    centre, r = incircle(tri)
    if r <= m:
        return centre, r
    inner = centre + (np.asarray(tri, dtype=float) - centre) * ((r - m) / r)
    if margin(inner, p) >= 0:
        return p.copy(), m + margin(inner, p)
    best = min((_point_segment(p, a, b) for a, b in zip(inner, np.roll(inner, -1, axis=0))),
               key=lambda q: float(np.linalg.norm(q - p)))
    return best, m
