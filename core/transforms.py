"""Rotations, angles and hulls, one place for the whole project: 4x4 homogeneous rotations about
an axis and translations; roll-pitch-yaw (URDF's convention, the planner's body rotation:
R = Rz(yaw) Ry(pitch) Rx(roll)) to matrices, to quaternions and back; matrices to quaternions;
rotations about any axis; angle wrapping; the convex hull of a few points in the plane.
Millimetres and radians, as everywhere inside quadarm.

The plural functions take batches (..., 3) and return (..., 3, 3) or (..., 4), one rotation
being a batch of one; `rpy_rotation` is the scalar fast path of `rpy_rotations` for a loop
that turns one body per tick.

>>> R = rpy_rotations((0.1, -0.2, 0.3))
>>> np.allclose(matrix_to_rpy(R), (0.1, -0.2, 0.3))
True
>>> np.allclose(rpy_quaternions((0.0, 0.0, np.pi / 2)), (0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)))
True
"""

from __future__ import annotations

import math

import numpy as np

TAU = 2.0 * math.pi
AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}
HULL_TOL_MM2 = 1e-12  # a point this close to the line of its neighbours (cross product, mm^2) is not a corner


def remainder(a: np.ndarray, period: float) -> np.ndarray:
    """``a`` less the whole periods nearest to it, for arrays: `math.remainder`'s convention (the
    nearest whole number of periods, ties to even), so that floats and arrays wrap alike (to the
    rounding of ``a / period``)."""
    return a - period * np.rint(a / period)


def wrap_angle(a):
    """An angle (a float or an array) brought into [-pi, pi] by whole turns; both ends are kept
    (pi stays pi). Floats stay floats: `math.remainder`, the array path `remainder`.

    >>> wrap_angle(3 * math.pi / 2), wrap_angle(np.array([math.pi, -math.pi, 7.0])).round(4).tolist()
    (-1.5707963267948966, [3.1416, -3.1416, 0.7168])
    """
    return math.remainder(a, TAU) if isinstance(a, float) else remainder(a, TAU)


def rotation(axis: str, angle: float) -> np.ndarray:
    """4x4 rotation about x, y or z by angle (rad)."""
    c, s = math.cos(angle), math.sin(angle)
    m = np.eye(4)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    m[i, i] = m[j, j] = c
    m[i, j], m[j, i] = -s, s
    return m


def translation(v) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = v
    return m


def rpy_rotations(rpy) -> np.ndarray:
    """Rotations (..., 3, 3) Rz(yaw) @ Ry(pitch) @ Rx(roll) of roll, pitch, yaw (..., 3): the
    planner's body rotation, world from body."""
    rpy = np.asarray(rpy, dtype=float)
    cr, cp, cy = np.cos(rpy[..., 0]), np.cos(rpy[..., 1]), np.cos(rpy[..., 2])
    sr, sp, sy = np.sin(rpy[..., 0]), np.sin(rpy[..., 1]), np.sin(rpy[..., 2])
    return np.stack([
        np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
        np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
        np.stack([-sp, cp * sr, cp * cr], -1)], axis=-2)


def rpy_rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """`rpy_rotations` of one rotation given as three floats (3, 3): the same products, without
    the batch machinery (the planner turns one body per tick)."""
    return np.array(rpy_rotation_rows(roll, pitch, yaw))


def rpy_rotation_rows(roll: float, pitch: float, yaw: float) -> tuple[tuple[float, float, float], ...]:
    """`rpy_rotation` as three rows of plain floats (for a tick's arithmetic on floats)."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    return (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )


def rpy_quaternions(rpy) -> np.ndarray:
    """Quaternions x, y, z, w (..., 4) of the rotations `rpy_rotations` makes of (..., 3)."""
    h = 0.5 * np.asarray(rpy, dtype=float)
    cr, cp, cy = np.cos(h[..., 0]), np.cos(h[..., 1]), np.cos(h[..., 2])
    sr, sp, sy = np.sin(h[..., 0]), np.sin(h[..., 1]), np.sin(h[..., 2])
    return np.stack([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy], axis=-1)


def matrix_quaternions(R) -> np.ndarray:
    """Quaternions x, y, z, w (..., 4) of rotation matrices (..., 3, 3), w >= 0. Each is computed
    from the largest of |w|, |x|, |y|, |z| (Shepperd's method), so a half turn about any axis
    comes out right.

    >>> matrix_quaternions(rpy_rotations((math.pi, 0.0, 0.0))).round(6).tolist()
    [1.0, 0.0, 0.0, 0.0]
    >>> matrix_quaternions(rpy_rotations(np.array([[0.0, 0.0, np.pi / 2]]))).round(4).tolist()
    [[0.0, 0.0, 0.7071, 0.7071]]
    """
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    # 4 q_i^2 for w, x, y, z from the trace and the diagonal; the off-diagonal sums give the others
    sq = np.stack([1.0 + m00 + m11 + m22, 1.0 + m00 - m11 - m22, 1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22], -1)
    a21, a02, a10 = R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]
    s01, s02, s12 = R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1]
    rows = np.stack([  # 4 q_big * (w, x, y, z), one row per choice of the largest component
        np.stack([sq[..., 0], a21, a02, a10], -1),
        np.stack([a21, sq[..., 1], s01, s02], -1),
        np.stack([a02, s01, sq[..., 2], s12], -1),
        np.stack([a10, s02, s12, sq[..., 3]], -1)], -2)
    big = np.argmax(sq, axis=-1)
    wxyz = np.take_along_axis(rows, big[..., None, None], axis=-2)[..., 0, :]
    wxyz = wxyz / (2.0 * np.sqrt(np.take_along_axis(sq, big[..., None], axis=-1)))
    wxyz = np.where(wxyz[..., :1] < 0, -wxyz, wxyz)
    return np.concatenate([wxyz[..., 1:], wxyz[..., :1]], axis=-1)


def matrix_to_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw of a rotation matrix (the inverse of `rpy_rotations`). At pitch +-90 deg
    only roll -+ yaw is defined: yaw is set to 0 there."""
    cp = math.hypot(R[0, 0], R[1, 0])
    pitch = math.atan2(-R[2, 0], cp)
    if cp > 1e-12:
        roll, yaw = math.atan2(R[2, 1], R[2, 2]), math.atan2(R[1, 0], R[0, 0])
    elif R[2, 0] < 0:  # pitch +90: R = Ry(90) Rx(roll)
        roll, yaw = math.atan2(R[0, 1], R[1, 1]), 0.0
    else:  # pitch -90
        roll, yaw = math.atan2(-R[0, 1], R[1, 1]), 0.0
    rpy = (roll, pitch, yaw)
    err = np.abs(rpy_rotations(rpy) - R[:3, :3]).max()
    if err > 1e-9:
        raise ValueError(f"not a rotation matrix (rpy round trip off by {err:.3g})")
    return rpy


def axis_rotations(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(n, 4, 4) rotations about a unit axis (3,) by angles (n,) (Rodrigues)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    out = np.zeros((len(angle), 4, 4))
    out[:, :3, :3] = np.eye(3) + s * k + (1.0 - c) * (k @ k)
    out[:, 3, 3] = 1.0
    return out


def axis_quaternions(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Quaternions x, y, z, w (..., 4) of rotations about unit axes (..., 3) by angles (...): the
    rotations `axis_rotations` makes, without the matrices.

    >>> axis_quaternions(np.array([0.0, 0.0, 1.0]), np.array([np.pi / 2])).round(4).tolist()
    [[0.0, 0.0, 0.7071, 0.7071]]
    """
    h = 0.5 * np.asarray(angle, dtype=float)
    return np.concatenate([np.sin(h)[..., None] * np.asarray(axis, dtype=float), np.cos(h)[..., None]], axis=-1)


def quaternion_products(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products a b of quaternions x, y, z, w (..., 4), broadcast: the rotation of the
    matrix product A @ B, with w >= 0 as `matrix_quaternions` gives it."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                    aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], axis=-1)
    return np.where(out[..., 3:] < 0, -out, out)


def convex_hull(points) -> np.ndarray:
    """Counter-clockwise convex hull (m, 2) of a few points (n, 2) (Andrew's monotone chain);
    points on an edge (within `HULL_TOL_MM2`) are not corners.

    >>> convex_hull([[0, 0], [2, 0], [1, 0], [2, 2], [0, 2], [1, 1]]).tolist()
    [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]
    """
    pts = sorted(map(tuple, np.asarray(points, dtype=float).reshape(-1, 2).tolist()))
    if len(pts) <= 2:
        return np.array(pts, dtype=float).reshape(-1, 2)

    def half(seq):
        out: list = []
        for p in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])) <= HULL_TOL_MM2:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(reversed(pts))
    return np.array(lower[:-1] + upper[:-1], dtype=float)
