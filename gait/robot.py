"""The whole robot from its description: the body, the four legs (each a `LegKinematics`
with its own calibration) and where each leg's base frame sits on the body.

Body frame: x forward, y left, z up; origin in the plane of the leg bases. A leg's base frame
is the body frame moved to ``mount_mm`` and turned by ``mount_yaw`` about z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple
from pathlib import Path

import numpy as np

from leg import LegKinematics, LegModel
from leg.kinematics import INVALID
from core import description as desc
from core.messages import LEGS


@dataclass(frozen=True)
class Mount:
    xyz: np.ndarray  # mm, in the body frame
    yaw: float  # rad

    @property
    def rotation(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def to_body(self, p_leg) -> np.ndarray:
        """Points (..., 3) from the leg's base frame into the body frame."""
        return np.asarray(p_leg, dtype=float) @ self.rotation.T + self.xyz

    def to_leg(self, p_body) -> np.ndarray:
        """Points (..., 3) from the body frame into the leg's base frame."""
        return (np.asarray(p_body, dtype=float) - self.xyz) @ self.rotation


@dataclass(frozen=True)
class Body:
    size_mm: np.ndarray
    box_center_mm: np.ndarray
    mass_kg: float
    com_mm: np.ndarray

    @property
    def box_lo(self) -> np.ndarray:
        return self.box_center_mm - 0.5 * self.size_mm

    @property
    def box_hi(self) -> np.ndarray:
        return self.box_center_mm + 0.5 * self.size_mm


class FootSolution(NamedTuple):
    """One leg's answer to its foot target: ``status`` is ok / clamped (the envelope moved the
    target; ``reason`` says how) / unreachable / invalid (not a finite target); ``angles`` (3,)
    rad, NaN where not solved."""

    ok: bool
    status: str
    angles: np.ndarray
    reason: str


@dataclass(frozen=True)
class Robot:
    name: str
    path: Path
    body: Body
    legs: dict[str, LegKinematics]
    mounts: dict[str, Mount]
    stance_foot_mm: np.ndarray  # neutral foot in each leg's base frame
    gait: desc.Table  # the [gait] table, parsed by the planner
    namespace: str | None = None  # its name on a shared bus (keys NAME/quadarm/...); None: quadarm/...

    @classmethod
    def load(cls, path: str | Path | None = None) -> "Robot":
        robot = desc.load(path)
        legs_t = robot.table("legs")
        if sorted(legs_t.data) != sorted(LEGS):
            raise desc.DescriptionError(f"{legs_t.where}: needs exactly the legs {', '.join(LEGS)}; has {', '.join(legs_t.data) or 'none'}")
        leg_table = robot.table("leg")
        legs, mounts = {}, {}
        for name in LEGS:
            t = legs_t.sub(name)
            legs[name] = LegKinematics(LegModel.from_table(leg_table, t.path("calibration") or None, f"{robot.data.get('name', 'robot')}/{name}"))
            mounts[name] = Mount(np.array(t.numbers("mount_mm", 3)), math.radians(t.number("mount_yaw_deg")))
        b = robot.table("body")
        body = Body(np.array(b.numbers("size_mm", 3)), np.array(b.numbers("box_center_mm", 3, [0.0, 0.0, 0.0])),
                    b.number("mass_kg"), np.array(b.numbers("com_mm", 3, [0.0, 0.0, 0.0])))
        stance = np.array(robot.table("stance").numbers("foot_mm", 3))
        for name, k in legs.items():
            r = k.inverse(stance)
            if not r.ok or r.clamped:
                why = r.reasons.item() or r.notes.item()
                raise desc.DescriptionError(f"{robot.path}: [stance] foot_mm is not a valid pose for leg {name}: {why}")
        return cls(str(robot.data.get("name", "robot")), robot.path, body, legs, mounts, stance, robot.table("gait"),
                   robot.namespace)

    def solve_feet(self, feet, current) -> list["FootSolution"]:
        """IK of every leg's foot (4, 3) mm (each in its own base frame), each leg from its
        current angles (4, 3): a `FootSolution` per leg, in leg order. Legs whose limits are
        the same (no differing calibration) are solved in one batch."""
        feet = np.asarray(feet, dtype=float)
        current = np.asarray(current, dtype=float)
        out: list = [None] * len(LEGS)
        for idx in self._groups():
            r = self.legs[LEGS[idx[0]]].inverse(feet[idx], current=current[idx])
            for j, i in enumerate(idx):
                if r.ok[j]:
                    clamped = bool(r.clamped[j])
                    out[i] = FootSolution(True, "clamped" if clamped else "ok", r.angles[j], str(r.notes[j]) if clamped else "")
                else:
                    status = "invalid" if int(r.status[j]) == INVALID else "unreachable"
                    out[i] = FootSolution(False, status, r.angles[j], str(r.reasons[j]))
        return out

    def _groups(self) -> list[list[int]]:
        groups: dict[tuple, list[int]] = {}
        for i, n in enumerate(LEGS):
            k = self.legs[n]
            groups.setdefault((tuple(k.lo), tuple(k.hi)), []).append(i)
        return list(groups.values())

    @property
    def stance_height_mm(self) -> float:
        """Height of the body frame above the ground when standing on the neutral feet."""
        return float(-(self.stance_foot_mm[2] + self.mounts["fl"].xyz[2]))

    def neutral_feet_body(self) -> dict[str, np.ndarray]:
        """The standing feet in the body frame."""
        return {n: self.mounts[n].to_body(self.stance_foot_mm) for n in LEGS}
