"""The seed's demo done right: write a text with a pen on the tool tip.

The seed wrote inside x = 60..100, y = 0..20 mm with the pen down at z = -70 and up at
z = -50. With the joints limited to +-90 degrees, z = -50 is out of reach over most of that
area (the forearm would have to fold past 90 degrees; the seed's servo writes silently
saturated at 180). `pen_up_ceiling` finds, for every point, the highest pen-up height that
stays reachable; the planner lifts the pen to the lower of the requested height and that
ceiling over the whole text, and refuses the text when even a small lift is impossible.

Every move is a straight line of `leg.motion.plan_line`: solved, envelope-checked and timed
under the servo speed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import font
from .kinematics import LegKinematics
from .motion import MotionError, Trajectory, plan_line


@dataclass(frozen=True)
class WritingArea:
    x_mm: tuple[float, float] = (60.0, 100.0)
    y_mm: tuple[float, float] = (0.0, 20.0)
    pen_down_z_mm: float = -70.0
    pen_up_z_mm: float = -50.0
    min_lift_mm: float = 3.0
    min_char_height_mm: float = 3.0
    max_char_height_mm: float = 12.0


@dataclass
class WritingPlan:
    """The timed trajectory, a pen-down flag per sample, and what the planner decided."""

    text: str
    trajectory: Trajectory
    pen_down: np.ndarray
    pen_up_z_mm: float
    char_height_mm: float
    strokes_mm: list[np.ndarray]
    notes: list[str] = field(default_factory=list)


class WritingError(ValueError):
    """The text cannot be written: what is wrong and what is allowed."""


def pen_up_ceiling(k: LegKinematics, xy, z_down: float, z_up: float, iters: int = 40) -> np.ndarray:
    """For points xy (..., 2): the highest z in [z_down, z_up] that the tip reaches there
    within limits and envelope, found by bisection (NaN where even z_down is out of reach).
    Reachability in z is an interval at fixed (x, y) for this arm, so bisection is exact."""
    xy = np.asarray(xy, dtype=float)

    def ok(z):
        p = np.concatenate([xy, np.broadcast_to(z, xy.shape[:-1])[..., None]], axis=-1)
        r = k.inverse(p)
        return r.ok & ~r.clamped

    lo = np.full(xy.shape[:-1], z_down)
    hi = np.full(xy.shape[:-1], z_up)
    top_ok = ok(hi)
    base_ok = ok(lo)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        m = ok(mid)
        lo = np.where(m, mid, lo)
        hi = np.where(m, hi, mid)
    out = np.where(top_ok, z_up, lo)
    return np.where(base_ok, out, np.nan)


def layout(text: str, area: WritingArea) -> tuple[list[np.ndarray], float]:
    """Strokes of text (lists of (N, 2) points in mm) fitted into the area, and the
    character height. Raises WritingError for characters the font lacks or a text too long."""
    if not text.strip():
        raise WritingError("nothing to write: the text is empty")
    text = text.upper()  # the font writes upper case; count what it draws (sz -> SS)
    bad = font.unsupported(text)
    if bad:
        raise WritingError(f"the stroke font cannot write {''.join(bad)!r}; it has A-Z, 0-9, space and {font_punctuation()}")
    (x0, x1), (y0, y1) = area.x_mm, area.y_mm
    unit = min((y1 - y0) / font.HEIGHT, (x1 - x0) / font.advance(len(text)), area.max_char_height_mm / font.HEIGHT)
    height = unit * font.HEIGHT
    if height < area.min_char_height_mm:
        most = int(((x1 - x0) / (area.min_char_height_mm / font.HEIGHT) + 1.5) // (font.WIDTH + 1.5))
        raise WritingError(
            f"{text!r} ({len(text)} characters) does not fit the writing area {x1 - x0:g} x {y1 - y0:g} mm "
            f"at {area.min_char_height_mm:g} mm character height: at most {most} characters"
        )
    ox = x0 + 0.5 * ((x1 - x0) - unit * font.advance(len(text)))
    oy = y0 + 0.5 * ((y1 - y0) - height)
    return [np.array(s) * unit + (ox, oy) for s in font.strokes(text)], height


def font_punctuation() -> str:
    return " ".join(c for c in font.GLYPHS if not c.isalnum() and c != " ")


def plan_writing(k: LegKinematics, text: str, area: WritingArea = WritingArea(), start_q=None,
                 draw_speed_mm_s: float = 20.0, travel_speed_mm_s: float = 60.0, rate_hz: float = 50.0) -> WritingPlan:
    """Plan the strokes of text from ``start_q`` (default: home), pen lifts included."""
    strokes, height = layout(text, area)
    notes = []
    pts = np.concatenate(strokes)
    (bx0, by0), (bx1, by1) = pts.min(0), pts.max(0)
    gx, gy = np.meshgrid(np.linspace(bx0, bx1, 41), np.linspace(by0, by1, 21))
    grid = np.stack([gx, gy], -1)
    ceiling = pen_up_ceiling(k, grid, area.pen_down_z_mm, area.pen_up_z_mm)
    if np.isnan(ceiling).any():
        i = np.unravel_index(np.nanargmax(np.isnan(ceiling)), ceiling.shape)
        p = (*grid[i], area.pen_down_z_mm)
        raise WritingError(f"the pen cannot touch down at ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm: {k.inverse(p).reasons.item()}")
    lowest = float(ceiling.min())
    # where the requested height is out of reach somewhere, stay a little inside the reachable set
    z_up = area.pen_up_z_mm if lowest >= area.pen_up_z_mm - 1e-9 else lowest - 0.2
    if z_up - area.pen_down_z_mm < area.min_lift_mm:
        raise WritingError(
            f"the pen can be lifted only {z_up - area.pen_down_z_mm:.1f} mm over this text within the joint limits "
            f"(at least {area.min_lift_mm:g} mm needed); write it further out in x"
        )
    if z_up < area.pen_up_z_mm - 1e-9:
        notes.append(
            f"pen up at z = {z_up:.1f} mm instead of {area.pen_up_z_mm:g} mm: {area.pen_up_z_mm:g} mm is out of reach "
            f"within the joint limits over {where_unreachable(k, area)} of the writing area"
        )

    parts: list[tuple[Trajectory, bool]] = []
    q = k.home if start_q is None else np.asarray(start_q, dtype=float)

    def go(target, speed, down):
        nonlocal q
        try:
            tr = plan_line(k, q, target, speed, rate_hz)
        except MotionError as e:
            raise WritingError(f"cannot write {text!r}: {e}") from None
        parts.append((tr, down))
        q = tr.angles[-1]

    for s in strokes:
        go((*s[0], z_up), travel_speed_mm_s, False)
        go((*s[0], area.pen_down_z_mm), draw_speed_mm_s, False)
        for p in s[1:]:
            go((*p, area.pen_down_z_mm), draw_speed_mm_s, True)
        go((*s[-1], z_up), draw_speed_mm_s, False)
    traj = Trajectory.concat([t for t, _ in parts])
    pen = np.concatenate([np.full(len(t.t_s), d) if i == 0 else np.full(len(t.t_s) - 1, d) for i, (t, d) in enumerate(parts)])
    # the first sample of a pen-down segment already touches the paper
    touching = np.abs(traj.points[:, 2] - area.pen_down_z_mm) < 1e-6
    return WritingPlan(text, traj, pen | touching, z_up, height, strokes, notes + traj.notes)


def where_unreachable(k: LegKinematics, area: WritingArea) -> str:
    """Describe where in the area the requested pen-up height is out of reach."""
    gx, gy = np.meshgrid(np.linspace(*area.x_mm, 81), np.linspace(*area.y_mm, 41))
    z = np.full(gx.shape, area.pen_up_z_mm)
    r = k.inverse(np.stack([gx, gy, z], -1))
    bad = ~r.ok
    if not bad.any():
        return "none"
    frac = bad.mean()
    return f"{100 * frac:.0f}% (x {gx[bad].min():.1f}..{gx[bad].max():.1f} mm)"


def to_rows(k: LegKinematics, plan: WritingPlan) -> tuple[list[str], np.ndarray]:
    """CSV header and rows (N, 11): time, joint and servo degrees, tip mm, pen flag."""
    tr = plan.trajectory
    header = ["t_s", "t1_deg", "t2_deg", "t3_deg", "servo1_deg", "servo2_deg", "servo3_deg", "x_mm", "y_mm", "z_mm", "pen_down"]
    rows = np.column_stack([tr.t_s, np.degrees(tr.angles), k.servo_deg(tr.angles), tr.points, plan.pen_down.astype(float)])
    return header, rows
