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
    """3x3 rotation of URDF's rpy: Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    r, p, y = rpy
    return (rotation("z", y) @ rotation("y", p) @ rotation("x", r))[:3, :3]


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
