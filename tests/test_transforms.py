"""core/transforms.py, the one owner of rotations, angle wrapping and the hull: every path of a
rotation agrees with the product of elementary rotations, the scalar fast path with the batch,
the quaternions with the matrices (half turns too), the wrap with its convention."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from core.transforms import (axis_quaternions, axis_rotations, convex_hull, matrix_quaternions, matrix_to_rpy,
                             quaternion_products, rotation, rpy_rotations, rpy_rotation, rpy_quaternions, wrap_angle)

PROP = settings(max_examples=300, deadline=None)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
rpy = st.tuples(angle, st.floats(-1.5, 1.5), angle)


def _quat_rotate(q, v):
    x, y, z, w = q
    u = np.array([x, y, z])
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


@PROP
@given(rpy)
def test_rpy_is_yaw_after_pitch_after_roll_in_every_path(a):
    r, p, y = a
    want = (rotation("z", y) @ rotation("y", p) @ rotation("x", r))[:3, :3]
    np.testing.assert_allclose(rpy_rotations(a), want, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(rpy_rotation(r, p, y), rpy_rotations(a))  # the scalar path is the same products
    np.testing.assert_allclose(matrix_to_rpy(want), a, rtol=0, atol=1e-12)
    q = rpy_quaternions(a)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-14
    for v in np.eye(3):
        np.testing.assert_allclose(_quat_rotate(q, v), want @ v, rtol=0, atol=1e-14)
    m = matrix_quaternions(want)
    np.testing.assert_allclose(m, q if q[3] >= 0 else -q, rtol=0, atol=1e-14)


def test_batches_are_row_by_row():
    rng = np.random.default_rng(3)
    a = rng.uniform(-math.pi, math.pi, (5, 7, 3))
    R, q = rpy_rotations(a), rpy_quaternions(a)
    assert R.shape == (5, 7, 3, 3) and q.shape == (5, 7, 4)
    np.testing.assert_array_equal(R[3, 2], rpy_rotations(a[3, 2]))
    np.testing.assert_allclose(np.abs(matrix_quaternions(R)), np.abs(q), rtol=0, atol=1e-14)


@PROP
@given(st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(lambda v: np.linalg.norm(v) > 0.1))
def test_a_half_turn_about_any_axis_gives_its_quaternion(axis):
    """At a half turn w = 0 and the antisymmetric part vanishes: the signs must come from the
    symmetric part, or the quaternion turns about a mirrored axis."""
    k = np.asarray(axis) / np.linalg.norm(axis)
    R = 2.0 * np.outer(k, k) - np.eye(3)
    q = matrix_quaternions(R)
    assert abs(q[3]) < 1e-12
    np.testing.assert_allclose(np.abs(q[:3] @ k), 1.0, rtol=0, atol=1e-12)
    for v in np.eye(3):
        np.testing.assert_allclose(_quat_rotate(q, v), R @ v, rtol=0, atol=1e-12)


@PROP
@given(rpy, st.tuples(angle, angle), angle)
def test_a_turn_about_an_axis_after_a_rotation_is_the_product_of_their_quaternions(a, direction, turn):
    """What the Foxglove channels compute for a joint's frame (its origin's rotation, then the
    joint's turn) without matrices agrees with the matrices, w >= 0 as they give it."""
    az, el = direction
    axis = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    origin = rpy_rotations(a)
    want = origin @ axis_rotations(axis, np.array([turn]))[0, :3, :3]
    turned = quaternion_products(matrix_quaternions(origin), axis_quaternions(axis, np.array([turn])))[0]
    assert turned[3] >= 0
    for v in np.eye(3):
        np.testing.assert_allclose(_quat_rotate(turned, v), want @ v, rtol=0, atol=1e-12)


@PROP
@given(st.floats(-100.0, 100.0, allow_nan=False))
def test_wrap_keeps_the_angle_and_lands_in_minus_pi_to_pi_for_floats_and_arrays_alike(a):
    w = wrap_angle(a)
    assert isinstance(w, float) and -math.pi <= w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-12) and math.isclose(math.sin(w), math.sin(a), abs_tol=1e-12)
    assert abs(wrap_angle(np.array([a, a]))[0] - w) <= 1e-15 * max(1.0, abs(a))  # the array path rounds a/2pi once


def test_wrap_convention_at_the_half_turn():
    """Both ends are kept (pi stays pi, -pi stays -pi): a joint at its +-180 degree limit is not
    moved to the other end by wrapping."""
    assert wrap_angle(math.pi) == math.pi and wrap_angle(-math.pi) == -math.pi
    np.testing.assert_array_equal(wrap_angle(np.array([math.pi, -math.pi])), [math.pi, -math.pi])


def test_convex_hull():
    square = np.array([[0, 0], [2, 0], [2, 2], [0, 2], [1, 1]], dtype=float)
    h = convex_hull(square)
    assert {tuple(p) for p in h} == {(0, 0), (2, 0), (2, 2), (0, 2)}
    (ax, ay), (bx, by) = h[1] - h[0], h[2] - h[1]
    assert ax * by - ay * bx > 0  # counter-clockwise
    assert len(convex_hull(square[:2])) == 2 and convex_hull(np.zeros((0, 2))).shape == (0, 2)
    # a point on an edge, or off it by less than the tolerance, is no corner
    on_edge = np.vstack([square, [[1.0, 0.0], [2.0 + 1e-14, 1.0]]])
    assert len(convex_hull(on_edge)) == 4
