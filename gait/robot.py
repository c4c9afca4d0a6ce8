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

from core.messages import LEGS
from core.spec import DescriptionError, GaitSpec, RobotSpec
from core.spec import load as load_spec
from core.transforms import rpy_rotation
from leg import LegKinematics, LegModel
from leg.kinematics import INVALID


@dataclass(frozen=True)
class Mount:
    xyz: np.ndarray  # mm, in the body frame
    yaw: float  # rad

    @property
    def rotation(self) -> np.ndarray:
        return rpy_rotation(0.0, 0.0, self.yaw)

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
    """A robot specification made arrays: the body, each leg's kinematics (with its own
    calibration), each leg's mount, the neutral foot. ``spec`` is what it was built from: the
    gait parameters, the servo, firmware, bridge and physics settings."""

    spec: RobotSpec
    body: Body
    legs: dict[str, LegKinematics]
    mounts: dict[str, Mount]
    stance_foot_mm: np.ndarray  # neutral foot in each leg's base frame

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def namespace(self) -> str | None:
        """Its name on a shared bus (keys NAME/quadarm/...); None: quadarm/..."""
        return self.spec.namespace

    @classmethod
    def load(cls, path: str | Path | None = None) -> "Robot":
        """The robot of a description file (None: the default)."""
        return cls.from_spec(load_spec(path))

    @classmethod
    def from_spec(cls, spec: RobotSpec) -> "Robot":
        if sorted(spec.legs) != sorted(LEGS):
            raise DescriptionError(f"{spec.source}: [legs] needs exactly the legs {', '.join(LEGS)}; has {', '.join(spec.legs) or 'none'}")
        legs = {n: LegKinematics(LegModel.from_spec(spec, n)) for n in LEGS}
        mounts = {n: Mount(np.array(spec.legs[n].mount_mm), math.radians(spec.legs[n].mount_yaw_deg)) for n in LEGS}
        b = spec.body
        body = Body(np.array(b.size_mm), np.array(b.box_center_mm), b.mass_kg, np.array(b.com_mm))
        stance = np.array(spec.stance_foot_mm)
        for name, k in legs.items():
            r = k.inverse(stance)
            if not r.ok or r.clamped:
                why = r.reasons.item() or r.notes.item()
                raise DescriptionError(f"{spec.source}: [stance] foot_mm is not a valid pose for leg {name}: {why}")
        spec.gait  # a robot walks: a description without [gait] is refused here, not at the planner's start
        return cls(spec, body, legs, mounts, stance)

    @property
    def gait(self) -> GaitSpec:
        return self.spec.gait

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
