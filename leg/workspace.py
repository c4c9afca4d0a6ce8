"""The reachable set of one leg: where the tip can go within the joint limits and the
protection envelope (a target that the envelope would clamp counts as not reachable).

Computed on grids through the batched IK, so it is exactly the set that `inverse` accepts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kinematics import LegKinematics


@dataclass
class Section:
    """A vertical section through the base axis at azimuth 0: r (columns), z (rows) in mm,
    and masks of where the tip reaches, with all checks and with the bare geometry."""

    r_mm: np.ndarray
    z_mm: np.ndarray
    reachable: np.ndarray
    geometric: np.ndarray

    @property
    def cell_mm2(self) -> float:
        return float((self.r_mm[1] - self.r_mm[0]) * (self.z_mm[1] - self.z_mm[0]))


def reachable(k: LegKinematics, p) -> np.ndarray:
    """Mask (...) of targets the leg accepts as they are: solved, nothing clamped."""
    r = k.inverse(p)
    return r.ok & ~r.clamped


def _extent(k: LegKinematics) -> float:
    L = k.planar
    return abs(L.r0) + L.l1 + L.l2 + 5.0


def section(k: LegKinematics, step_mm: float = 1.0) -> Section:
    """The section in the plane y = 0 (x = r, both signs)."""
    e = _extent(k)
    r = np.arange(-e, e + step_mm, step_mm)
    z = np.arange(k.planar.z0 - e, k.planar.z0 + e + step_mm, step_mm)
    rr, zz = np.meshgrid(r, z)
    p = np.stack([rr, np.zeros_like(rr), zz], -1)
    geo = k.inverse(p, limits=False, envelope=False).ok
    return Section(r, z, reachable(k, p), geo)


def top_slice(k: LegKinematics, z_mm: float, step_mm: float = 1.0):
    """Horizontal slice at height z: x, y axes (mm) and the reachable mask (rows y, cols x)."""
    e = _extent(k)
    x = np.arange(-e, e + step_mm, step_mm)
    xx, yy = np.meshgrid(x, x)
    p = np.stack([xx, yy, np.full_like(xx, z_mm)], -1)
    return x, x, reachable(k, p)


def volume_cm3(k: LegKinematics, step_mm: float = 2.0) -> float:
    """Volume of the reachable set, counted on a cubic grid."""
    e = _extent(k)
    a = np.arange(-e, e + step_mm, step_mm)
    total = 0
    for z in np.arange(k.planar.z0 - e, k.planar.z0 + e + step_mm, step_mm):
        xx, yy = np.meshgrid(a, a)
        total += int(reachable(k, np.stack([xx, yy, np.full_like(xx, z)], -1)).sum())
    return total * step_mm ** 3 / 1000.0
