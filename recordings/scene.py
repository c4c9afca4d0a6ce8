"""The robot in 3D from bus messages, computed once for every viewer: the rerun view
(`recordings.rerun_view`) and the Foxglove channels (`recordings.foxglove_view`) draw what these
functions compute. Pure functions of batches of messages (arrays with a leading axis n); lengths
mm, angles rad, as on the bus.

Frames, named as `quadarm urdf` names them: ``world`` is the planner's odometry frame (z up, the
ground at z = 0); ``base_link`` the body, at the pose of the foot targets (``body_xyz``,
``body_rpy``); ``{leg}_base`` each leg's base frame (its mount on the body); ``{leg}_link1`` ..
``{leg}_link3`` the links its three joints turn and ``{leg}_foot`` the tip. The legs are the
description's chain cut at its joints (`leg.geometry.cut_chain`), the frames the URDF and the
physics model have.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core import messages as m
from core.messages import LEGS
from core.transforms import (axis_quaternions, axis_rotations, convex_hull, matrix_quaternions, quaternion_products,
                             rpy_quaternions, rpy_rotations)
from leg.geometry import cut_chain

LEG_COLORS = {"fl": (230, 90, 60), "fr": (60, 160, 230), "rl": (240, 190, 40), "rr": (120, 200, 90)}
BODY_COLOR = (90, 95, 110)
SUPPORT_COLOR = (40, 200, 120)
COM_COLOR = (255, 60, 60)
LEG_FRAMES = ("base", "link1", "link2", "link3", "foot")
POLYGON_POINTS = 5  # a closed quadrilateral; fewer feet repeat their last point (zero-length segments)


def frame_name(leg: str, frame: str) -> str:
    """``fl_link2``: a leg's frame as `quadarm urdf` names its link."""
    return f"{leg}_{frame}"


# --- one leg -------------------------------------------------------------------------------------


class LegLinks:
    """One leg's links, from its joint angles: the description's chain cut at its joints, on the
    leg's mount. Frames in `LEG_FRAMES` order (base, link1, link2, link3, foot)."""

    def __init__(self, kin, mount):
        base_segments, joints, foot = cut_chain(kin.chain)
        if len(joints) != 3:
            raise ValueError(f"a leg has three joints; this chain cuts into {len(joints)}")
        self.mount = np.eye(4)
        self.mount[:3, :3], self.mount[:3, 3] = mount.rotation, mount.xyz
        self.joints = [(j.origin, j.axis, j.index) for j in joints]
        self.foot = foot
        # the segments of each frame (base, link1..3; the foot has none), in that frame
        self.segments: list[list[tuple[np.ndarray, np.ndarray]]] = [list(base_segments)] + [list(j.segments) for j in joints] + [[]]
        # the links as one polyline: the leg's base, then where each segment ends (the chain's
        # translations follow one another, so each starts where the one before it ended)
        corners = [(0, np.zeros(3))] + [(k, b) for k, segs in enumerate(self.segments) for _, b in segs]
        self._corner_frame = np.array([k for k, _ in corners])
        self._corner_point = np.array([np.append(p, 1.0) for _, p in corners])
        self.link_radius_mm = kin.envelope.link_radius or 2.0
        # each joint's frame is its origin, then the turn about its axis: the translation is the
        # origin's whatever the angle, the rotation the origin's times the turn's
        self.joint_xyz = np.array([origin[:3, 3] for origin, _, _ in self.joints])  # (3, 3)
        self._joint_origin_q = matrix_quaternions(np.array([origin[:3, :3] for origin, _, _ in self.joints]))  # (3, 4)
        self._joint_axes = np.array([axis for _, axis, _ in self.joints], dtype=float)  # (3, 3)
        self._joint_index = [index for _, _, index in self.joints]

    def local(self, q) -> np.ndarray:
        """(n, 5, 4, 4) parent-from-frame transforms for joint angles (n, 3): base_link <- base
        (the mount), base <- link1, link1 <- link2, link2 <- link3, link3 <- foot."""
        q = np.asarray(q, dtype=float).reshape(-1, 3)
        n = len(q)
        out = np.empty((n, 5, 4, 4))
        out[:, 0] = self.mount
        for k, (origin, axis, index) in enumerate(self.joints, start=1):
            out[:, k] = origin @ axis_rotations(axis, q[:, index])
        out[:, 4] = self.foot
        return out

    def joint_quaternions(self, q) -> np.ndarray:
        """(n, 3, 4) quaternions x, y, z, w of the three joints' frames for joint angles (n, 3):
        the rotations of `local`'s base <- link1, link1 <- link2, link2 <- link3 (their
        translations are `joint_xyz`, which the angles do not move), without the matrices."""
        q = np.asarray(q, dtype=float).reshape(-1, 3)
        return quaternion_products(self._joint_origin_q, axis_quaternions(self._joint_axes, q[:, self._joint_index]))

    def in_body(self, q=None, local: np.ndarray | None = None) -> np.ndarray:
        """(n, 5, 4, 4) body-from-frame transforms (of ``local`` when given, else of q)."""
        local = self.local(q) if local is None else local
        out = np.empty_like(local)
        out[:, 0] = local[:, 0]
        for k in range(1, local.shape[1]):
            out[:, k] = out[:, k - 1] @ local[:, k]
        return out

    def strips(self, q=None, in_body: np.ndarray | None = None) -> np.ndarray:
        """(n, k, 3) the links as one polyline each, in the body frame: the leg's base, then the
        end of every link segment; the last point is the foot."""
        T = self.in_body(q) if in_body is None else in_body
        return np.einsum("nkij,kj->nki", T[:, self._corner_frame], self._corner_point)[..., :3]


# --- the body, its targets and its support ----------------------------------------------------------


@dataclass
class BodyScene:
    """What a batch of n FootTargets shows: the body pose in the world, the four foot targets in
    the body frame, the support polygon and the mass centre on the ground."""

    xyz: np.ndarray  # (n, 3) body in the world, mm
    rpy: np.ndarray  # (n, 3)
    rotation: np.ndarray  # (n, 3, 3) world-from-body
    quaternion: np.ndarray  # (n, 4) xyzw, the same rotation
    targets: np.ndarray  # (n, 4, 3) the foot targets, body frame, LEGS order
    contact: np.ndarray  # (n, 4) bool, feet in stance
    support: np.ndarray  # (n, POLYGON_POINTS, 3) the hull of the stance feet on the ground (world), closed
    com: np.ndarray  # (n, 3) the mass centre's ground projection (world, z = 0)
    margin: np.ndarray  # (n,) the planner's static margin, mm


class RobotScene:
    """The scene of one robot (its mounts and legs), for batches of decoded messages."""

    def __init__(self, robot):
        self.robot = robot
        self.legs = {n: LegLinks(robot.legs[n], robot.mounts[n]) for n in LEGS}

    def body(self, targets: list[m.FootTargets]) -> BodyScene:
        n = len(targets)
        xyz = np.array([t.body_xyz for t in targets], dtype=float).reshape(n, 3)
        rpy = np.array([t.body_rpy for t in targets], dtype=float).reshape(n, 3)
        feet_leg = np.array([(t.feet.fl, t.feet.fr, t.feet.rl, t.feet.rr) for t in targets], dtype=float).reshape(n, 4, 3)
        contact = np.array([(t.contact.fl, t.contact.fr, t.contact.rl, t.contact.rr) for t in targets], dtype=bool).reshape(n, 4)
        com = np.array([t.com_xy for t in targets], dtype=float).reshape(n, 2)
        feet = np.stack([self.robot.mounts[leg].to_body(feet_leg[:, i]) for i, leg in enumerate(LEGS)], axis=1)
        R = rpy_rotations(rpy)
        world = np.einsum("nij,nkj->nki", R, feet) + xyz[:, None, :]
        return BodyScene(xyz, rpy, R, rpy_quaternions(rpy), feet, contact, support_polygons(world, contact, com),
                         np.column_stack([com, np.zeros(n)]), np.array([t.margin_mm for t in targets], dtype=float))


def support_polygons(feet_world: np.ndarray, contact: np.ndarray, com: np.ndarray) -> np.ndarray:
    """(n, POLYGON_POINTS, 3) closed polylines on the ground: the convex hull of the feet in
    stance ((n, 4, 3) world, (n, 4) bool), padded with its last point; with no foot in stance,
    the mass centre's projection (n, 2)."""
    n = len(feet_world)
    poly = np.zeros((n, POLYGON_POINTS, 3))
    for i in range(n):
        hull = convex_hull(feet_world[i, contact[i], :2])
        if len(hull) == 0:
            hull = com[i:i + 1]
        closed = np.vstack([hull, hull[:1]]) if len(hull) > 2 else hull
        poly[i, :len(closed), :2] = closed
        poly[i, len(closed):, :2] = closed[-1]
    return poly
