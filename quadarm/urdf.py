"""The robot as URDF, derived from the robot description (nothing here is a robot number).

Per leg, the description's transform chain (``[leg].chain``: rot_z "t1", trans_z a1, ...) is cut
at its joints: the fixed steps before a joint become that joint's origin (a joint's constant
offset, as in "t2 - 90", is folded into the origin), the joint's own axis and sign become its
axis, and the steps after the last joint become the fixed joint to the foot. The translations
of the chain are the links: one cylinder per translation step, in the frame it is taken in.

URDF units are SI: metres and radians (quadarm's millimetres are divided by 1000). Joint limits
are the leg's (`LegKinematics.lo`/``hi``, with its calibration), the velocity limit is the
servo's rated speed. The description has no servo torque, so ``effort`` is 0 (unknown).

Frames: ``base_link`` is the body frame (x forward, y left, z up, origin in the plane of the
leg bases); ``{leg}_base`` is that leg's base frame (the frame of ``LegKinematics``).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np

from leg.geometry import JOINTS
from quadarm.messages import LEGS

MM = 1e-3  # metres per millimetre
_AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}
_COLORS = {"body": (0.30, 0.33, 0.38, 1.0), "base": (0.55, 0.55, 0.58, 1.0), "link": (0.95, 0.60, 0.10, 1.0),
           "foot": (0.15, 0.45, 0.85, 1.0)}
FOOT_RADIUS_FACTOR = 1.5  # the foot sphere is drawn this much thicker than the links (display only)


# --- 4x4 transforms -----------------------------------------------------------------------------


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


# --- the chain, cut at its joints ---------------------------------------------------------------


class LegJoint:
    """One revolute joint of a leg: origin (4x4, mm) in the previous link's frame, unit axis,
    and the segments (start, end) mm of the link it moves, in that link's frame."""

    def __init__(self, index: int, origin: np.ndarray, axis: np.ndarray):
        self.index = index
        self.origin = origin
        self.axis = axis
        self.segments: list[tuple[np.ndarray, np.ndarray]] = []


def cut_chain(chain) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[LegJoint], np.ndarray]:
    """Split a leg chain (`leg.geometry.Step` list) into URDF terms: the segments of the leg's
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
                nxt = T @ translation(_AXES[axis] * step.const)
                if abs(step.const) > 0:
                    segments.append((T[:3, 3].copy(), nxt[:3, 3].copy()))
                T = nxt
            else:
                T = T @ rotation(axis, step.const)
            continue
        if not step.op.startswith("rot"):
            raise ValueError(f"joint step {step}: only rotations can be joints (revolute)")
        j = LegJoint(step.joint, T @ rotation(axis, step.const), _AXES[axis] * (1.0 if step.scale >= 0 else -1.0))
        joints.append(j)
        segments = j.segments
        T = np.eye(4)
    return base_segments, joints, T


# --- XML ----------------------------------------------------------------------------------------


def _num(v: float) -> str:
    v = float(v)
    if abs(v) < 1e-12:
        v = 0.0
    return f"{v:.15g}"


def _vec(v) -> str:
    return " ".join(_num(x) for x in v)


def _origin(parent: ET.Element, T: np.ndarray, scale: float = MM) -> None:
    ET.SubElement(parent, "origin", xyz=_vec(T[:3, 3] * scale), rpy=_vec(matrix_to_rpy(T[:3, :3])))


def _visual(link: ET.Element, T: np.ndarray, material: str, shape: str, **size) -> None:
    vis = ET.SubElement(link, "visual")
    _origin(vis, T)
    geo = ET.SubElement(vis, "geometry")
    ET.SubElement(geo, shape, **{k: _num(v) if not isinstance(v, str) else v for k, v in size.items()})
    ET.SubElement(vis, "material", name=material)


def _segment_frame(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The frame of a URDF cylinder (centred, along its z) that joins a and b."""
    d = b - a
    z = d / np.linalg.norm(d)
    # rotate z onto d: about the axis z x d
    axis = np.cross([0.0, 0.0, 1.0], z)
    s, c = np.linalg.norm(axis), z[2]
    if s < 1e-12:
        R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        k = axis / s
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R = np.eye(3) + s * K + (1 - c) * K @ K
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = (a + b) / 2
    return T


def _cylinders(link: ET.Element, segments, radius_mm: float, material: str) -> None:
    for a, b in segments:
        _visual(link, _segment_frame(a, b), material, "cylinder", radius=radius_mm * MM, length=float(np.linalg.norm(b - a)) * MM)


def to_urdf(robot) -> str:
    """The URDF (XML text) of a `quadarm.robot.Robot`: the body box as ``base_link``, per leg a
    fixed mount joint, the three revolute joints of its chain and a fixed foot."""
    root = ET.Element("robot", name=robot.name)
    root.append(ET.Comment(f" generated by quadarm.urdf from {robot.path.name}; metres, radians "))
    for name, rgba in _COLORS.items():
        mat = ET.SubElement(root, "material", name=name)
        ET.SubElement(mat, "color", rgba=_vec(rgba))

    body = robot.body
    base = ET.SubElement(root, "link", name="base_link")
    _visual(base, translation(body.box_center_mm), "body", "box", size=_vec(body.size_mm * MM))
    inertial = ET.SubElement(base, "inertial")
    ET.SubElement(inertial, "origin", xyz=_vec(body.com_mm * MM), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=_num(body.mass_kg))
    sx, sy, sz = body.size_mm * MM
    k = body.mass_kg / 12.0  # the whole mass as a uniform box: an estimate, the description has no inertia
    ET.SubElement(inertial, "inertia", ixx=_num(k * (sy * sy + sz * sz)), iyy=_num(k * (sx * sx + sz * sz)),
                  izz=_num(k * (sx * sx + sy * sy)), ixy="0", ixz="0", iyz="0")

    for leg in LEGS:
        kin, mount = robot.legs[leg], robot.mounts[leg]
        base_segments, joints, foot = cut_chain(kin.chain)
        # the links are drawn as thick as the envelope's capsule test takes them (or a twentieth
        # of the longest link when the description gives no thickness)
        radius = kin.envelope.link_radius or max(float(np.linalg.norm(b - a)) for j in joints for a, b in j.segments) / 20

        lb = ET.SubElement(root, "link", name=f"{leg}_base")
        cap = kin.envelope.base
        if cap is not None and np.linalg.norm(cap.p1 - cap.p0) > 0:
            _cylinders(lb, [(cap.p0, cap.p1)], cap.radius, "base")
        _cylinders(lb, base_segments, radius, "link")
        mj = ET.SubElement(root, "joint", name=f"{leg}_mount", type="fixed")
        ET.SubElement(mj, "origin", xyz=_vec(mount.xyz * MM), rpy=_vec((0.0, 0.0, mount.yaw)))
        ET.SubElement(mj, "parent", link="base_link")
        ET.SubElement(mj, "child", link=f"{leg}_base")

        parent = f"{leg}_base"
        for n, j in enumerate(joints, start=1):
            child = f"{leg}_link{n}"
            link = ET.SubElement(root, "link", name=child)
            _cylinders(link, j.segments, radius, "link")
            jn = ET.SubElement(root, "joint", name=f"{leg}_{JOINTS[j.index]}", type="revolute")
            _origin(jn, j.origin)
            ET.SubElement(jn, "parent", link=parent)
            ET.SubElement(jn, "child", link=child)
            ET.SubElement(jn, "axis", xyz=_vec(j.axis))
            ET.SubElement(jn, "limit", lower=_num(kin.lo[j.index]), upper=_num(kin.hi[j.index]), effort="0",
                          velocity=_num(kin.rated_speed))
            parent = child

        lf = ET.SubElement(root, "link", name=f"{leg}_foot")
        _visual(lf, np.eye(4), "foot", "sphere", radius=FOOT_RADIUS_FACTOR * radius * MM)
        fj = ET.SubElement(root, "joint", name=f"{leg}_foot_joint", type="fixed")
        _origin(fj, foot)
        ET.SubElement(fj, "parent", link=parent)
        ET.SubElement(fj, "child", link=f"{leg}_foot")

    ET.indent(root)
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
