"""Rotations and rigid transforms, one place for the whole project: 4x4 homogeneous rotations
about an axis and translations, roll-pitch-yaw (URDF's convention: R = Rz(yaw) Ry(pitch) Rx(roll))
to a matrix and back. Millimetres and radians, as everywhere inside quadarm.

>>> import numpy as np
>>> R = rpy_matrix((0.1, -0.2, 0.3))
>>> np.allclose(matrix_to_rpy(R), (0.1, -0.2, 0.3))
True
"""

from __future__ import annotations

import math

import numpy as np

AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}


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


def rpy_matrix(rpy) -> np.ndarray:
    """3x3 rotation of URDF's rpy: Rz(yaw) @ Ry(pitch) @ Rx(roll) (one of `rpy_rotations`)."""
    return rpy_rotations(np.asarray(rpy, dtype=float)[None])[0]


def matrix_to_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw of a rotation matrix (the inverse of `rpy_matrix`). At pitch +-90 deg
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
    err = np.abs(rpy_matrix(rpy) - R[:3, :3]).max()
    if err > 1e-9:
        raise ValueError(f"not a rotation matrix (rpy round trip off by {err:.3g})")
    return rpy


# --- batches: (n, ...) arrays, for the viewers ------------------------------------------------


def rpy_rotations(rpy) -> np.ndarray:
    """(n, 3, 3) world-from-body rotations Rz(yaw) Ry(pitch) Rx(roll) of (n, 3) roll, pitch, yaw:
    the planner's body rotation."""
    cr, cp, cy = np.cos(rpy).T
    sr, sp, sy = np.sin(rpy).T
    return np.stack([
        np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
        np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
        np.stack([-sp, cp * sr, cp * cr], -1)], axis=-2)


def rpy_quaternions(rpy) -> np.ndarray:
    """xyzw (n, 4) of Rz(yaw) Ry(pitch) Rx(roll), the same rotations as `rpy_rotations`."""
    h = 0.5 * np.asarray(rpy, dtype=float)
    cr, cp, cy = np.cos(h).T
    sr, sp, sy = np.sin(h).T
    return np.stack([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy], axis=-1)


def matrix_quaternions(R) -> np.ndarray:
    """xyzw (..., 4) of rotation matrices (..., 3, 3), w >= 0.

    >>> matrix_quaternions(rpy_rotations(np.array([[0.0, 0.0, np.pi / 2]]))).round(4).tolist()
    [[0.0, 0.0, 0.7071, 0.7071]]
    """
    R = np.asarray(R, dtype=float)
    d0, d1, d2 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    w = 0.5 * np.sqrt(np.maximum(0.0, 1.0 + d0 + d1 + d2))
    x = 0.5 * np.sqrt(np.maximum(0.0, 1.0 + d0 - d1 - d2))
    y = 0.5 * np.sqrt(np.maximum(0.0, 1.0 - d0 + d1 - d2))
    z = 0.5 * np.sqrt(np.maximum(0.0, 1.0 - d0 - d1 + d2))
    # magnitudes from the diagonal, signs from the antisymmetric part (w taken >= 0)
    x = np.copysign(x, R[..., 2, 1] - R[..., 1, 2])
    y = np.copysign(y, R[..., 0, 2] - R[..., 2, 0])
    z = np.copysign(z, R[..., 1, 0] - R[..., 0, 1])
    return np.stack([x, y, z, w], axis=-1)


def axis_rotations(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(n, 4, 4) rotations about a unit axis (3,) by angles (n,) (Rodrigues)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    out = np.zeros((len(angle), 4, 4))
    out[:, :3, :3] = np.eye(3) + s * k + (1.0 - c) * (k @ k)
    out[:, 3, 3] = 1.0
    return out
