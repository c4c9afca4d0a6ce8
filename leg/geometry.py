"""The leg's geometry: the transform chain of the robot description, and the planar model
that the fast kinematics uses, derived from that chain and checked against it.

The seed arm (docs/seed.md) is a yaw joint t1 followed by two parallel pitch joints t2, t3.
Any chain of that shape reduces to a planar two-link arm in the vertical plane at azimuth
``psi = o1 + s1*t1``, with the shoulder at (r0, z0) in that plane and link directions

    phi1 = o2 + s2*t2            (upper link, angle from the horizontal, up positive)
    phi2 = phi1 + o3 + s3*t3     (forearm)

For the seed: r0 = a2 = 42.40, z0 = a1 - a3 = 30.34, l1 = a4, l2 = a5, s2 = s3 = -1 (positive
joint angles point the links down), all offsets 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.spec import DescriptionError, Step
from core.transforms import AXES, rotation, translation, wrap_angle


def _elementary(step: Step, q: np.ndarray) -> np.ndarray:
    """The 4x4 transform of one step for a batch of joint vectors q (..., 3)."""
    amount = np.full(q.shape[:-1], step.const)
    if step.joint is not None:
        amount = amount + step.scale * q[..., step.joint]
    m = np.zeros(q.shape[:-1] + (4, 4))
    m[..., range(4), range(4)] = 1.0
    axis = "xyz".index(step.op[-1])
    if step.op.startswith("trans"):
        m[..., axis, 3] = amount
        return m
    c, s = np.cos(amount), np.sin(amount)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]  # rotation in the (i, j) plane
    m[..., i, i] = c
    m[..., j, j] = c
    m[..., i, j] = -s
    m[..., j, i] = s
    return m


def chain_frames(steps: tuple[Step, ...], q) -> list[np.ndarray]:
    """Every intermediate frame of the chain, (..., 4, 4) each: frames[k] is the product of
    the first k steps (frames[0] is the identity, frames[-1] the tip)."""
    q = np.asarray(q, dtype=float)
    m = np.broadcast_to(np.eye(4), q.shape[:-1] + (4, 4)).copy()
    frames = [m]
    for step in steps:
        m = m @ _elementary(step, q)
        frames.append(m)
    return frames


def chain_forward(steps: tuple[Step, ...], q) -> np.ndarray:
    """Tip position (..., 3) mm of the generic chain: slow, exact, the reference for the rest."""
    return chain_frames(steps, q)[-1][..., :3, 3]


@dataclass(frozen=True)
class PlanarLeg:
    """The yaw + two-pitch arm as numbers (see the module docstring)."""

    r0: float
    z0: float
    l1: float
    l2: float
    s1: float
    o1: float
    s2: float
    o2: float
    s3: float
    o3: float

    @property
    def reach_mm(self) -> tuple[float, float]:
        """Distance from the shoulder that the bare geometry can reach: |l1 - l2| .. l1 + l2."""
        return abs(self.l1 - self.l2), self.l1 + self.l2


def planar_from_chain(steps: tuple[Step, ...], where: str = "chain") -> PlanarLeg:
    """Derive the planar model from a chain and check it against the chain on random poses.

    Raises DescriptionError when the chain is not a yaw joint followed by two parallel
    pitch joints in one vertical plane through the yaw axis."""
    first = {j: next(k for k, s in enumerate(steps) if s.joint == j) for j in range(3)}
    if not first[0] < first[1] < first[2]:
        raise DescriptionError(f"{where}: joints must appear in the order t1, t2, t3")

    def points(q):
        frames = chain_frames(steps, np.array(q, dtype=float))
        return frames[first[1]][:3, 3], frames[first[2]][:3, 3], frames[-1][:3, 3]

    shoulder, elbow, tip = points([0.0, 0.0, 0.0])
    ref = shoulder if math.hypot(shoulder[0], shoulder[1]) > 1e-6 else tip
    o1 = math.atan2(ref[1], ref[0])
    ux, uy = math.cos(o1), math.sin(o1)

    def plane(p):  # (r, z) of a point in the plane at azimuth o1
        return p[0] * ux + p[1] * uy, p[2]

    r0, z0 = (float(v) for v in plane(shoulder))
    er, ez, tr, tz = (float(v) for v in (*plane(elbow), *plane(tip)))
    l1, l2 = math.hypot(er - r0, ez - z0), math.hypot(tr - er, tz - ez)
    phi1 = math.atan2(ez - z0, er - r0)
    phi2 = math.atan2(tz - ez, tr - er)
    d = 0.1
    s_el, e_el, t_el = points([0.0, d, 0.0])
    s2 = math.copysign(1.0, wrap_angle(math.atan2(plane(e_el)[1] - z0, plane(e_el)[0] - r0) - phi1))
    _, e3, t3 = points([0.0, 0.0, d])
    s3 = math.copysign(1.0, wrap_angle(math.atan2(plane(t3)[1] - plane(e3)[1], plane(t3)[0] - plane(e3)[0]) - phi2))
    _, _, t_yaw = points([d, 0.0, 0.0])
    s1 = math.copysign(1.0, wrap_angle(math.atan2(t_yaw[1], t_yaw[0]) - math.atan2(tip[1], tip[0])))
    # offsets within 1e-12 rad of zero are the rounding of the chain's products (the seed's are
    # 1e-17): zero, so that the kinematics need not wrap the angles they offset
    o1, o2, o3 = (0.0 if abs(o) < 1e-12 else o for o in (o1, phi1, wrap_angle(phi2 - phi1)))
    leg = PlanarLeg(r0, z0, l1, l2, s1, o1, s2, o2, s3, o3)

    rng = np.random.default_rng(1)
    q = rng.uniform(-math.pi, math.pi, (64, 3))
    err = np.abs(chain_forward(steps, q) - planar_forward(leg, q)).max()
    if not err < 1e-9 * max(1.0, l1 + l2 + abs(r0)):
        raise DescriptionError(
            f"{where}: not a yaw joint followed by two parallel pitch joints in a plane through "
            f"the yaw axis (the planar model differs from the chain by {err:.3g} mm); "
            "quadarm's closed-form kinematics needs that shape"
        )
    return leg


def _forward(cos, sin):
    """The planar model's forward kinematics (the module docstring), written once and made twice:
    for floats with math's cos and sin (`LegKinematics.forward_one` is it, bound to a leg), for
    arrays with numpy's (`planar_forward`, `planar_points`). Returns the tip (x, y, z); with
    ``with_elbow`` also the azimuth's cos and sin and the elbow's (r, z) in the leg's plane."""

    def forward(leg: PlanarLeg, t1, t2, t3, with_elbow: bool = False):
        phi1 = leg.o2 + leg.s2 * t2
        phi2 = phi1 + leg.o3 + leg.s3 * t3
        r_elbow = leg.r0 + leg.l1 * cos(phi1)
        z_elbow = leg.z0 + leg.l1 * sin(phi1)
        r = r_elbow + leg.l2 * cos(phi2)
        psi = leg.o1 + leg.s1 * t1
        if with_elbow:
            c, s = cos(psi), sin(psi)
            return r * c, r * s, z_elbow + leg.l2 * sin(phi2), c, s, r_elbow, z_elbow
        return r * cos(psi), r * sin(psi), z_elbow + leg.l2 * sin(phi2)

    return forward


forward_in_plane = _forward(np.cos, np.sin)
forward_in_plane_one = _forward(math.cos, math.sin)


def planar_forward(leg: PlanarLeg, q) -> np.ndarray:
    """Tip positions (..., 3) mm for joint angles q (..., 3) rad.

    >>> from leg import LegKinematics
    >>> planar_forward(LegKinematics().planar, [0.0, 0.3, 1.2]).round(2)
    array([ 89.61,   0.  , -68.17])
    """
    q = np.asarray(q, dtype=float)
    out = np.empty(q.shape)
    _in_passes(_tips, leg, q, out)
    return out


def planar_points(leg: PlanarLeg, q) -> np.ndarray:
    """Shoulder, elbow and tip (..., 3, 3) mm: the ends of the two moving links."""
    q = np.asarray(q, dtype=float)
    out = np.empty(q.shape[:-1] + (3, 3))
    _in_passes(_points, leg, q, out)
    return out


def _tips(leg: PlanarLeg, q: np.ndarray, out: np.ndarray) -> None:
    out[..., 0], out[..., 1], out[..., 2] = forward_in_plane(leg, q[..., 0], q[..., 1], q[..., 2])


def _points(leg: PlanarLeg, q: np.ndarray, out: np.ndarray) -> None:
    out[..., 2, 0], out[..., 2, 1], out[..., 2, 2], c, s, r_elbow, z_elbow = \
        forward_in_plane(leg, q[..., 0], q[..., 1], q[..., 2], with_elbow=True)
    out[..., 0, 0] = leg.r0 * c
    out[..., 0, 1] = leg.r0 * s
    out[..., 0, 2] = leg.z0
    out[..., 1, 0] = r_elbow * c
    out[..., 1, 1] = r_elbow * s
    out[..., 1, 2] = z_elbow


_CHUNK = 8192  # targets per pass of a large batch: the temporaries of a pass stay in cache


def _in_passes(fill, leg: PlanarLeg, q: np.ndarray, out: np.ndarray) -> None:
    """``fill(leg, q, out)`` over a batch of joint angles (..., 3), `_CHUNK` targets at a time."""
    if q.size <= 3 * _CHUNK:
        return fill(leg, q, out)
    flat_q, flat_out = q.reshape(-1, 3), out.reshape((-1,) + out.shape[q.ndim - 1:])
    for i in range(0, len(flat_q), _CHUNK):
        fill(leg, flat_q[i:i + _CHUNK], flat_out[i:i + _CHUNK])


# --- the chain, cut at its joints (URDF, MJCF) ---------------------------------------------


class LegJoint:
    """One revolute joint of a leg: origin (4x4, mm) in the previous link's frame, unit axis,
    and the segments (start, end) mm of the link it moves, in that link's frame."""

    def __init__(self, index: int, origin: np.ndarray, axis: np.ndarray):
        self.index = index
        self.origin = origin
        self.axis = axis
        self.segments: list[tuple[np.ndarray, np.ndarray]] = []


def cut_chain(chain) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[LegJoint], np.ndarray]:
    """Split a leg chain (`core.spec.Step` list) into URDF terms: the segments of the leg's
    base link (fixed steps before the first joint), the joints in chain order, and the foot's
    fixed origin in the last link's frame. Lengths in mm, angles in rad.

    The product ``origin_1 @ R(axis_1, q1) @ ... @ origin_foot`` equals the chain for every q:
    rot(c + s*q) about an axis is rot(c) @ rot(s*q), so the constant goes to the origin and the
    sign s to the axis."""
    T = np.eye(4)
    base_segments: list[tuple[np.ndarray, np.ndarray]] = []
    segments = base_segments
    joints: list[LegJoint] = []
    for step in chain:
        axis = step.op[-1]
        if step.joint is None:
            if step.op.startswith("trans"):
                nxt = T @ translation(AXES[axis] * step.const)
                if abs(step.const) > 0:
                    segments.append((T[:3, 3].copy(), nxt[:3, 3].copy()))
                T = nxt
            else:
                T = T @ rotation(axis, step.const)
            continue
        if not step.op.startswith("rot"):
            raise ValueError(f"joint step {step}: only rotations can be joints (revolute)")
        j = LegJoint(step.joint, T @ rotation(axis, step.const), AXES[axis] * (1.0 if step.scale >= 0 else -1.0))
        joints.append(j)
        segments = j.segments
        T = np.eye(4)
    return base_segments, joints, T
