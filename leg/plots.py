"""Pictures for a report: the workspace of a leg, and the strokes a writing plan traces.

matplotlib is imported here only, with the file-only Agg backend, so the rest of `leg`
never needs it and nothing needs a screen.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import workspace
from .kinematics import LegKinematics


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _draw_leg(ax, k: LegKinematics, q, color="k", label=None):
    pts = k.points(q)
    r = np.hypot(pts[:, 0], pts[:, 1]) * np.sign(pts[:, 0] + 1e-12)
    ax.plot([0, 0, r[0]], [0, k.planar.z0 + 0.0, pts[0, 2]], color=color, lw=3, alpha=0.5, solid_capstyle="round")
    ax.plot(r, pts[:, 2], "-o", color=color, lw=2.5, ms=4, label=label)


def draw_workspace(k: LegKinematics, path: str | Path, z_slice_mm: float | None = None, step_mm: float = 0.5) -> dict:
    """Write a PNG of the workspace: a side section with the leg, the floor, the base and
    the keep-out boxes, and a top slice at the writing height. Returns the figures drawn."""
    plt = _plt()
    sec = workspace.section(k, step_mm)
    z_slice = z_slice_mm if z_slice_mm is not None else (k.envelope.floor_z + 2.0 if np.isfinite(k.envelope.floor_z) else 0.0)
    x, y, top = workspace.top_slice(k, z_slice, step_mm)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 6), gridspec_kw={"width_ratios": [1.15, 1]})
    ext = [sec.r_mm[0], sec.r_mm[-1], sec.z_mm[0], sec.z_mm[-1]]
    ax1.contourf(sec.r_mm, sec.z_mm, sec.geometric.astype(float), levels=[0.5, 1.5], colors=["#dde6f2"])
    ax1.contourf(sec.r_mm, sec.z_mm, sec.reachable.astype(float), levels=[0.5, 1.5], colors=["#4c8bd6"])
    env = k.envelope
    if np.isfinite(env.floor_z):
        ax1.axhline(env.floor_z, color="#8a5a2b", lw=2)
        ax1.fill_between(ext[:2], ext[2], env.floor_z, color="#c8a47e", alpha=0.5)
        ax1.text(ext[0] + 3, env.floor_z - 6, f"floor z = {env.floor_z:g} mm ({env.floor_action})", color="#5b3a1a")
    if env.base is not None:
        b = env.base
        rad = b.radius
        ax1.add_patch(plt.Rectangle((-rad, min(b.p0[2], b.p1[2]) - rad), 2 * rad, abs(b.p1[2] - b.p0[2]) + 2 * rad,
                                    color="#777", alpha=0.45, label="base capsule (links keep out)"))
    for box in env.boxes:
        if box.lo[1] <= 0 <= box.hi[1]:
            ax1.add_patch(plt.Rectangle((box.lo[0], box.lo[2]), box.hi[0] - box.lo[0], box.hi[2] - box.lo[2],
                                        hatch="//", fill=False, color="#b03030", label=f"keep-out: {box.name}"))
    _draw_leg(ax1, k, k.home, label="home pose")
    lo_d, hi_d = k.limited_reach_mm()
    ax1.set_title(f"{k.name}: side section (y = 0)\nreachable with limits + envelope: {sec.reachable.sum() * sec.cell_mm2 / 100:.0f} cm², "
                  f"bare geometry {sec.geometric.sum() * sec.cell_mm2 / 100:.0f} cm²", fontsize=10)
    ax1.set_xlabel("x (mm)")
    ax1.set_ylabel("z (mm)")
    ax1.set_aspect("equal")
    ax1.set_xlim(ext[:2])
    ax1.set_ylim(ext[2:])
    ax1.grid(alpha=0.3)
    from matplotlib.patches import Patch

    handles, _ = ax1.get_legend_handles_labels()
    handles += [Patch(color="#4c8bd6", label="reachable (joint limits, envelope)"),
                Patch(color="#dde6f2", label="bare geometry only")]
    ax1.legend(handles=handles, loc="upper left", fontsize=8)
    ax2.contourf(x, y, top.astype(float), levels=[0.5, 1.5], colors=["#4c8bd6"])
    ax2.add_patch(plt.Rectangle((60, 0), 40, 20, fill=False, color="#d08000", lw=2, label="the seed's writing area"))
    ax2.plot([0], [0], "k+", ms=12)
    ax2.set_title(f"top slice at z = {z_slice:g} mm\nshoulder distance {lo_d:.1f}..{hi_d:.1f} mm within the limits", fontsize=10)
    ax2.set_xlabel("x (mm)")
    ax2.set_ylabel("y (mm)")
    ax2.set_aspect("equal")
    ax2.grid(alpha=0.3)
    ax2.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"section_cm2": float(sec.reachable.sum() * sec.cell_mm2 / 100), "slice_z_mm": z_slice,
            "slice_cm2": float(top.sum() * step_mm * step_mm / 100)}


def draw_writing(k: LegKinematics, plan, path: str | Path) -> None:
    """Write a PNG of a writing plan: the tip path from forward kinematics of the planned
    angles (top view, pen down solid), and the tip height over time."""
    plt = _plt()
    tr = plan.trajectory
    tip = k.forward(tr.angles)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 7.5), gridspec_kw={"height_ratios": [1.5, 1]})
    down = plan.pen_down
    ax1.plot(tip[:, 0], tip[:, 1], color="#bbb", lw=0.8, ls="--", label="pen up (travel)")
    # one line per run of pen-down samples
    edges = np.flatnonzero(np.diff(np.r_[0, down.astype(np.int8), 0]))
    for i, (a, b) in enumerate(zip(edges[::2], edges[1::2])):
        ax1.plot(tip[a:b, 0], tip[a:b, 1], color="#1f4e9c", lw=2.2, label="pen down" if i == 0 else None)
    ax1.add_patch(plt.Rectangle((60, 0), 40, 20, fill=False, color="#d08000", lw=1.5, label="writing area"))
    ax1.set_aspect("equal")
    ax1.set_xlabel("x (mm)")
    ax1.set_ylabel("y (mm)")
    ax1.set_title(f"{plan.text!r}: tip path through forward kinematics, {plan.char_height_mm:.1f} mm letters", fontsize=10)
    ax1.legend(fontsize=8, loc="upper right")
    ax1.grid(alpha=0.3)
    ax2.plot(tr.t_s, tip[:, 2], color="#1f4e9c")
    ax2.axhline(plan.pen_up_z_mm, color="#d08000", ls=":", label=f"pen up z = {plan.pen_up_z_mm:.1f} mm")
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("tip z (mm)")
    ax2.set_title(f"{tr.duration_s:.1f} s, {len(tr.t_s)} samples", fontsize=10)
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
