"""The robot as a MuJoCo model (MJCF), generated from the robot description.

Nothing here is a robot number. The legs are cut at their joints exactly as the URDF is
(`leg.geometry.cut_chain`): per joint, the fixed steps before it give the child body's pose,
its axis and sign give the hinge axis, and the chain's translations are the link capsules
(``[leg.envelope].link_radius_mm`` thick). Joint ranges are the leg's servo limits (with its
calibration trims). Masses: each servo ``servo_mass_kg`` rides on the link before its joint,
the links weigh ``link_mass_kg_per_m``, and the body box carries the rest of ``[body].mass_kg``
(the whole robot). Each servo is a position actuator (docs/physics.md): gain ``kp``, torque
capped at the stall torque, joint damping = stall torque / rated speed (the torque-speed line),
armature and friction loss from ``[leg.servo_model]``; contacts and solver from ``[physics]``.

Units: quadarm's millimetres become metres here and only here (``MM``). Frames: the world has
z up and the ground at z = 0; the body starts with its frame's x along world x.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.messages import LEGS
from core.spec import JOINTS, DescriptionError, PhysicsSpec, ServoModelSpec
from core.transforms import axis_rotations, matrix_quaternions
from leg.geometry import cut_chain
from sim.urdf import MM, fmt_num, fmt_vec


@dataclass(frozen=True)
class SimParams:
    """What the physics world takes from the robot specification: the servo model
    (``[leg.servo_model]``), the world's settings (``[physics]``) and the servos' rated speed."""

    servo: ServoModelSpec
    physics: PhysicsSpec
    rated_speed_rad_s: float

    @property
    def damping_nm_s_per_rad(self) -> float:
        """The motor's torque-speed line as viscous damping: stall torque at zero speed, zero
        torque at the no-load (rated) speed."""
        return self.servo.stall_torque_nm / self.rated_speed_rad_s

    @classmethod
    def from_robot(cls, robot) -> "SimParams":
        spec = robot.spec
        if spec.leg.servo_model is None:
            raise DescriptionError(f"{spec.source}: the physics world needs a [leg.servo_model] table "
                                   "(stall_torque_nm, kp_nm_per_rad, ...): see core/robots/seed.toml")
        return cls(spec.leg.servo_model, spec.physics, math.radians(spec.leg.rated_speed_deg_s))


def _quat(R: np.ndarray) -> str:
    """MuJoCo's w x y z quaternion of a rotation matrix."""
    x, y, z, w = matrix_quaternions(R)
    return fmt_vec((w, x, y, z))


def leg_masses_kg(robot, servo: ServoModelSpec) -> float:
    """Mass of one leg (its three servos and its links, those before its first joint included), kg."""
    base_segments, joints, _ = cut_chain(robot.legs[LEGS[0]].chain)
    segments = base_segments + [s for j in joints for s in j.segments]
    length_mm = sum(float(np.linalg.norm(b - a)) for a, b in segments)
    return 3 * servo.servo_mass_kg + servo.link_mass_kg_per_m * length_mm * MM


def stance_angles(robot) -> dict[str, np.ndarray]:
    """Each leg's joint angles (rad) at the neutral stance foot."""
    return {n: np.asarray(robot.legs[n].inverse(robot.stance_foot_mm).angles, dtype=float) for n in LEGS}


def start_height_mm(robot, params: SimParams) -> float:
    """Height of the body frame above the ground at the start: standing on the feet's spheres."""
    return robot.stance_height_mm + params.physics.foot_radius_mm


def floor_rotation(slope_rad: float = 0.0, slope_yaw_rad: float = 0.0) -> np.ndarray:
    """The floor's rotation in the world: tilted by slope_rad, rising towards the world's
    direction slope_yaw_rad from x (0: the robot, which starts facing x, faces uphill)."""
    if not (math.isfinite(slope_rad) and math.isfinite(slope_yaw_rad) and abs(slope_rad) < math.radians(45)):
        raise ValueError(f"a slope is a finite angle under 45 degrees, got {math.degrees(slope_rad):g} degrees")
    axis = np.array([-math.sin(slope_yaw_rad), math.cos(slope_yaw_rad), 0.0])  # level, across the slope
    return axis_rotations(axis, np.array([-slope_rad]))[0, :3, :3]


def to_mjcf(robot, params: SimParams | None = None, slope_rad: float = 0.0, slope_yaw_rad: float = 0.0) -> str:
    """The MJCF (XML text) of a `gait.robot.Robot` standing on a floor: a free body, per leg
    three hinges with position servos, a foot sphere and a ``{leg}_foot`` site at the tip. A
    ``slope_rad`` tilts the floor (`floor_rotation`) about the point under the body's start,
    and the robot starts standing on it, its body parallel to the floor."""
    p = params or SimParams.from_robot(robot)
    tilt = floor_rotation(slope_rad, slope_yaw_rad)
    start = tilt @ np.array([0.0, 0.0, start_height_mm(robot, p) * MM])
    sv, ph = p.servo, p.physics
    root = ET.Element("mujoco", model=robot.name)
    root.append(ET.Comment(f" generated by sim.model from {Path(robot.spec.source).name}; metres, radians, kilograms "))
    ET.SubElement(root, "compiler", angle="radian", autolimits="true", inertiafromgeom="true")
    ET.SubElement(root, "option", timestep=fmt_num(ph.timestep_s), integrator="implicitfast", cone="elliptic",
                  noslip_iterations=str(ph.noslip_iterations))
    ET.SubElement(root, "size", memory="8M")
    default = ET.SubElement(root, "default")
    # only the floor collides with the robot; legs and body do not collide with each other (the
    # leg nodes' capsule checks keep them apart)
    ET.SubElement(default, "geom", contype="1", conaffinity="0", condim="3", friction=f"{fmt_num(ph.friction)} 0.005 0.0001",
                  solref=f"{fmt_num(ph.contact_time_constant_s)} {fmt_num(ph.contact_damping_ratio)}")
    ET.SubElement(default, "joint", damping=fmt_num(p.damping_nm_s_per_rad), armature=fmt_num(sv.armature_kg_m2),
                  frictionloss=fmt_num(sv.frictionloss_nm))
    ET.SubElement(default, "position", kp=fmt_num(sv.kp_nm_per_rad), forcerange=f"{fmt_num(-sv.stall_torque_nm)} {fmt_num(sv.stall_torque_nm)}")
    asset = ET.SubElement(root, "asset")
    ET.SubElement(asset, "texture", name="grid", type="2d", builtin="checker", rgb1="0.82 0.84 0.86", rgb2="0.70 0.72 0.75",
                  width="256", height="256")
    ET.SubElement(asset, "material", name="grid", texture="grid", texrepeat="20 20", reflectance="0")

    world = ET.SubElement(root, "worldbody")
    ET.SubElement(world, "light", pos="0 0 1.5", dir="0 0 -1", directional="true", castshadow="false")  # shadow maps of a 10 m floor streak
    ET.SubElement(world, "geom", name="floor", type="plane", size="5 5 0.05", material="grid", contype="0", conaffinity="1",
                  quat=_quat(tilt))

    body = robot.body
    legs_kg = 4 * leg_masses_kg(robot, sv)
    body_kg = body.mass_kg - legs_kg
    if not body_kg > 0:
        raise DescriptionError(f"{robot.spec.source}: [body] mass_kg {body.mass_kg:g} (the whole robot) must exceed the four legs' "
                                    f"{legs_kg:.3f} kg (servo_mass_kg, link_mass_kg_per_m of [leg.servo_model])")
    b = ET.SubElement(world, "body", name="body", pos=fmt_vec(start))
    ET.SubElement(b, "freejoint", name="body")
    ET.SubElement(b, "geom", name="body", type="box", pos=fmt_vec(body.box_center_mm * MM), size=fmt_vec(body.size_mm * MM / 2),
                  mass=fmt_num(body_kg), rgba="0.30 0.33 0.38 1")
    ET.SubElement(b, "site", name="com", pos=fmt_vec(body.com_mm * MM), size="0.003")
    ET.SubElement(b, "camera", name="track", mode="trackcom", pos="0.25 -0.45 0.25", xyaxes="0.87 0.49 0 -0.2 0.36 0.91")

    actuators = ET.SubElement(root, "actuator")
    sensors = ET.SubElement(root, "sensor")
    for leg in LEGS:
        kin, mount = robot.legs[leg], robot.mounts[leg]
        base_segments, joints, foot = cut_chain(kin.chain)
        radius = (kin.envelope.link_radius or 4.0) * MM
        parent = ET.SubElement(b, "body", name=f"{leg}_base", pos=fmt_vec(mount.xyz * MM), quat=_quat(mount.rotation))
        _capsules(parent, base_segments, radius, sv)
        for n, j in enumerate(joints, start=1):
            # the servo that drives this joint sits on the link before it, at the joint
            ET.SubElement(parent, "geom", type="sphere", size=fmt_num(radius), pos=fmt_vec(j.origin[:3, 3] * MM), mass=fmt_num(sv.servo_mass_kg),
                          contype="0", conaffinity="0", group="3")
            child = ET.SubElement(parent, "body", name=f"{leg}_link{n}", pos=fmt_vec(j.origin[:3, 3] * MM), quat=_quat(j.origin[:3, :3]))
            name = f"{leg}_{JOINTS[j.index]}"
            ET.SubElement(child, "joint", name=name, type="hinge", axis=fmt_vec(j.axis),
                          range=f"{fmt_num(kin.lo[j.index])} {fmt_num(kin.hi[j.index])}")
            _capsules(child, j.segments, radius, sv)
            ET.SubElement(actuators, "position", name=name, joint=name, ctrlrange=f"{fmt_num(kin.lo[j.index])} {fmt_num(kin.hi[j.index])}")
            ET.SubElement(sensors, "actuatorfrc", name=f"{name}_torque", actuator=name)
            parent = child
        ET.SubElement(parent, "geom", name=f"{leg}_foot", type="sphere", size=fmt_num(p.physics.foot_radius_mm * MM),
                      pos=fmt_vec(foot[:3, 3] * MM), mass="0", rgba="0.15 0.45 0.85 1", condim="3")
        ET.SubElement(parent, "site", name=f"{leg}_foot", pos=fmt_vec(foot[:3, 3] * MM), size="0.002")
    imu = robot.spec.imu
    if imu is not None:  # the chip at the body's origin, turned as the description says: its sensors measure in its axes
        ET.SubElement(b, "site", name="imu", pos="0 0 0", quat=_quat(np.array(imu.rotation_rows())), size="0.004")
        ET.SubElement(sensors, "accelerometer", name="imu_accel", site="imu")
        ET.SubElement(sensors, "gyro", name="imu_gyro", site="imu")
    key = ET.SubElement(root, "keyframe")
    q0 = stance_angles(robot)
    qw, qx, qy, qz = (float(v) for v in _quat(tilt).split())
    qpos = [*map(float, start), qw, qx, qy, qz] + [float(v) for n in LEGS for v in q0[n]]
    ET.SubElement(key, "key", name="stance", qpos=fmt_vec(qpos), ctrl=fmt_vec([float(v) for n in LEGS for v in q0[n]]))
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def _capsules(body: ET.Element, segments, radius_m: float, sv: ServoModelSpec) -> None:
    for a, b in segments:
        length_m = float(np.linalg.norm(b - a)) * MM
        ET.SubElement(body, "geom", type="capsule", fromto=fmt_vec(np.concatenate([a, b]) * MM), size=fmt_num(radius_m),
                      mass=fmt_num(sv.link_mass_kg_per_m * length_m), rgba="0.95 0.60 0.10 1")


def build(robot, params: SimParams | None = None, slope_rad: float = 0.0, slope_yaw_rad: float = 0.0):
    """The compiled ``mujoco.MjModel`` of the robot."""
    import mujoco

    return mujoco.MjModel.from_xml_string(to_mjcf(robot, params, slope_rad, slope_yaw_rad))
