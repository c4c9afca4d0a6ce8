"""The robot's plates, drawn from its description: DXF for a laser cutter, STL for a 3D printer,
and an assembly sheet (docs/hardware.md, "The parts").

    quadarm hardware parts --out parts/

Every leg is the same four plates (the legs differ only by their mount's yaw): a turret turned
by the hip servo t1, a shoulder plate that holds the shoulder servo t2 under the turret, the
upper link (t2's horn to the elbow servo t3, a4 apart on the seed) and the forearm (t3's horn
to the foot, a5). The body plate holds the four hip servos with their shafts on the mounts,
four Nanos underneath, a Pi-class board on top, and slots for the cables. The lengths come from
the leg's planar model (leg/geometry.py): the shoulder's offset and height, the two link
lengths; the plate thickness, the fit added to pockets and holes, and the wall left around
them from ``[parts]``.

Each part is an outline and its cut-outs as exact shapes (circles stay circles in the DXF), in
the part's own plane, mm. A DXF has three layers: CUT (what the laser cuts), MARK (the joint
axes, a point and a cross each, to engrave or ignore) and NOTE (what the part is, how many).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import ezdxf
import numpy as np
import trimesh
from ezdxf import units
from shapely.geometry import MultiPoint, Point, Polygon, box
from shapely.ops import unary_union

from core import messages as m
from core.spec import PartsSpec
from leg.geometry import chain_frames, cut_chain, planar_from_chain
from quadarm.hardware import wiring

# An SG90-class servo (TowerPro's drawing; clones are within a few tenths): the body that goes
# through a pocket, the shaft off-centre along its length, the tabs with their screw holes.
SG90_BODY_MM = (22.8, 12.2)  # length, width of the pocket before the fit
SG90_SHAFT_FROM_END_MM = 6.1  # the shaft's axis from the body's near end, on its centre line
SG90_TAB_HOLE_PITCH_MM = 27.8  # the two screw holes in the tabs, centre to centre
SG90_TAB_HOLE_MM = 2.0  # for the M2 screws that come with the servo
SG90_HORN_TOP_MM = 12.5  # the horn's top face over the tabs' underside (shaft 10.7, horn 1.8)
# where a link meets a horn: a centre hole for the horn's screw and the screwdriver, and two
# holes for M2 screws through the link and the first holes of a long two-arm horn (opened to 2 mm)
HORN_CENTRE_HOLE_MM = 5.5
HORN_PILOT_MM = 2.0
HORN_PILOT_RADIUS_MM = 8.0
FOOT_HOLE_MM = 3.2  # an M3 screw holds the rubber foot
TAB_LENGTH_MM = 8.0  # each of the shoulder plate's two tabs into the turret's slots
# the boards, by their mounting holes: an Arduino Nano (M2 screws, its 1.8 mm holes opened to
# 2 mm) and a Raspberry Pi 4/5 (M2.5)
NANO_MM = (43.2, 18.5)
NANO_HOLES_MM = (40.64, 15.24)
NANO_HOLE_MM = 2.0
PI_MM = (85.0, 56.0)
PI_HOLES_MM = (58.0, 49.0)
PI_HOLE_MM = 2.75
LEAD_SLOT_MM = (5.0, 12.0)  # the three servo leads of a leg, plugs first (a plug is 8 x 3 mm)
USB_SLOT_MM = (6.0, 22.0)  # two boards' USB cables from the Pi above to the Nanos below
MIN_GAP_MM = 1.5  # between two cut-outs

_CIRCLE_SEGMENTS = 16  # per quarter circle, in the STL and the previews


class PartsError(ValueError):
    """The description gives plates that cannot be cut: cut-outs overlap or leave no wall."""


# --- the shapes ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Hole:
    x: float
    y: float
    d: float  # diameter as cut, mm (the fit included)
    label: str


@dataclass(frozen=True)
class Rect:
    """A rectangular cut-out (a pocket's body, a slot): centre, size along and across, and the
    angle of its length from the part's x axis, radians."""

    x: float
    y: float
    length: float
    width: float
    angle: float
    label: str

    def corners(self) -> list[tuple[float, float]]:
        c, s = math.cos(self.angle), math.sin(self.angle)
        hl, hw = self.length / 2, self.width / 2
        return [(self.x + u * c - v * s, self.y + u * s + v * c) for u, v in ((-hl, -hw), (hl, -hw), (hl, hw), (-hl, hw))]


@dataclass(frozen=True)
class Pocket:
    """An SG90 in a plate: the body through the pocket, the tabs screwed down. ``angle`` points
    from the shaft along the body's long side (the end with the lead)."""

    shaft: tuple[float, float]
    angle: float
    fit: float  # [parts] kerf_mm
    label: str

    @property
    def body_offset(self) -> float:
        """The body's centre from the shaft, along ``angle``."""
        return SG90_BODY_MM[0] / 2 - SG90_SHAFT_FROM_END_MM

    def _along(self, u: float) -> tuple[float, float]:
        return self.shaft[0] + u * math.cos(self.angle), self.shaft[1] + u * math.sin(self.angle)

    def rect(self) -> Rect:
        cx, cy = self._along(self.body_offset)
        return Rect(cx, cy, SG90_BODY_MM[0] + self.fit, SG90_BODY_MM[1] + self.fit, self.angle, self.label)

    def holes(self) -> list[Hole]:
        return [Hole(*self._along(self.body_offset + s * SG90_TAB_HOLE_PITCH_MM / 2), SG90_TAB_HOLE_MM + self.fit,
                     f"{self.label} tab screw") for s in (-1, 1)]


@dataclass
class Part:
    """One plate: its outline (a closed polygon), its cut-outs, the joint axes marked on it, and
    notes. ``quantity`` is how many the robot needs."""

    name: str
    title: str
    quantity: int
    outline: list[tuple[float, float]]
    holes: list[Hole] = field(default_factory=list)
    rects: list[Rect] = field(default_factory=list)
    axes: dict[str, tuple[float, float]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    thickness: float = 3.0
    free_edge: float | None = None  # y of an edge that another plate covers: no wall asked there

    def add_pocket(self, p: Pocket) -> None:
        self.rects.append(p.rect())
        self.holes.extend(p.holes())
        self.axes[p.label] = p.shaft

    def cutouts(self):
        """The cut-outs as shapely polygons (circles as 64-gons)."""
        return ([Point(h.x, h.y).buffer(h.d / 2, quad_segs=_CIRCLE_SEGMENTS) for h in self.holes]
                + [Polygon(r.corners()) for r in self.rects])

    def solid(self):
        """The plate as a shapely polygon: the outline less every cut-out."""
        return Polygon(self.outline).difference(unary_union(self.cutouts()))

    def volume_cm3(self, height: float | None = None) -> float:
        """The plate's volume (its area by its thickness, or by ``height``), for the mass budget."""
        return self.solid().area * (self.thickness if height is None else height) / 1000.0

    def size(self) -> tuple[float, float]:
        xs, ys = zip(*self.outline)
        return max(xs) - min(xs), max(ys) - min(ys)

    def check(self, wall: float) -> None:
        """Every cut-out inside the outline with ``wall`` to spare and none within MIN_GAP_MM of
        another; raises PartsError naming the two."""
        outline = Polygon(self.outline)
        edges = outline.exterior
        named = [(h.label, c) for h, c in zip(self.holes + self.rects, self.cutouts())]
        for label, c in named:
            clear = c.distance(edges) if outline.contains(c) else -1.0
            if self.free_edge is not None and outline.contains(c):
                x0, _, x1, y1 = outline.bounds
                rest = edges.difference(box(x0 - 1, self.free_edge - 1e-6, x1 + 1, y1 + 1))
                clear = c.distance(rest) if c.distance(edges) >= 1.0 else -1.0
            if clear < wall - 1e-6:
                raise PartsError(f"{self.title}: {label} leaves {max(clear, 0):.1f} mm of plate to the edge; "
                                 f"[parts] wall_mm asks {wall:g} mm: the plate's geometry has no room for it")
        for i, (la, a) in enumerate(named):
            for lb, b in named[i + 1:]:
                same_servo = la.removesuffix(" tab screw") == lb.removesuffix(" tab screw")  # a pocket and its tabs' holes
                if not same_servo and a.distance(b) < MIN_GAP_MM:
                    raise PartsError(f"{self.title}: {la} and {lb} are {a.distance(b):.1f} mm apart (at least "
                                     f"{MIN_GAP_MM:g} mm wanted): the description's lengths leave no room for both")


def _circle(x: float, y: float, r: float, n: int = 4 * _CIRCLE_SEGMENTS) -> list[tuple[float, float]]:
    """An outline's arc as a polygon around the circle (its edges touch it: no wall is lost)."""
    r /= math.cos(math.pi / n)
    return [(x + r * math.cos(2 * math.pi * k / n), y + r * math.sin(2 * math.pi * k / n)) for k in range(n)]


def _hull(points) -> list[tuple[float, float]]:
    return [tuple(map(float, p)) for p in MultiPoint(points).convex_hull.exterior.coords[:-1]]


def _rect_outline(x0, y0, x1, y1) -> list[tuple[float, float]]:
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def _horn(part: Part, x: float, y: float, fit: float, label: str) -> None:
    """The holes where a link sits on a servo's horn, the joint's axis through the centre one."""
    part.holes.append(Hole(x, y, HORN_CENTRE_HOLE_MM + fit, f"{label} horn"))
    part.holes += [Hole(x + s * HORN_PILOT_RADIUS_MM, y, HORN_PILOT_MM + fit, f"{label} horn pilot") for s in (-1, 1)]
    part.axes[label] = (x, y)


def _horn_radius(parts: PartsSpec) -> float:
    return HORN_PILOT_RADIUS_MM + (HORN_PILOT_MM + parts.kerf_mm) / 2 + parts.wall_mm


# --- the leg ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LegGeometry:
    """What the plates need of the leg's chain: the shoulder axis ``shoulder_r_mm`` out from the
    hip axis and ``shoulder_z_mm`` above the base, the first horizontal arm ``arm_z_mm`` above the
    base (a1 on the seed), the upper link and the forearm lengths (a4, a5)."""

    shoulder_r_mm: float
    shoulder_z_mm: float
    arm_z_mm: float
    upper_mm: float
    forearm_mm: float

    @classmethod
    def of(cls, spec) -> "LegGeometry":
        planar = planar_from_chain(spec.leg.chain, f"{spec.source}: [leg].chain")
        _, joints, _ = cut_chain(spec.leg.chain)
        # the highest point of the hip's link below the shoulder joint: where the turret is
        z0 = float(joints[0].origin[2, 3])
        arm_z = max([planar.z0, *(z0 + float(end[2]) for _, end in joints[0].segments)])
        return cls(planar.r0, planar.z0, arm_z, planar.l1, planar.l2)


def leg_parts(spec) -> list[Part]:
    """The four plates of one leg (each needed once per leg)."""
    g, ps = LegGeometry.of(spec), spec.parts
    fit, wall, t = ps.kerf_mm, ps.wall_mm, ps.plate_thickness_mm
    n = len(spec.legs)
    horn_r = _horn_radius(ps)
    # the plates stack across the leg's plane: shoulder plate, upper link (in the plane), forearm
    stack = SG90_HORN_TOP_MM + t
    tab_hole_r = SG90_TAB_HOLE_PITCH_MM / 2 + (SG90_BODY_MM[0] / 2 - SG90_SHAFT_FROM_END_MM) + (SG90_TAB_HOLE_MM + fit) / 2
    near_end = SG90_TAB_HOLE_PITCH_MM / 2 - (SG90_BODY_MM[0] / 2 - SG90_SHAFT_FROM_END_MM) + (SG90_TAB_HOLE_MM + fit) / 2
    half_w = (SG90_BODY_MM[1] + fit) / 2 + wall

    upper = Part("upper-link", "upper link (t2 horn to the elbow servo t3)", n, [], thickness=t)
    _horn(upper, 0.0, 0.0, fit, "t2")
    upper.add_pocket(Pocket((g.upper_mm, 0.0), math.pi, fit, "t3"))
    upper.outline = _hull(_circle(0, 0, horn_r) + _rect_outline(g.upper_mm - tab_hole_r - wall, -half_w,
                                                                  g.upper_mm + near_end + wall, half_w))
    upper.notes.append(f"t2 axis to t3 axis {g.upper_mm:.2f} mm (the upper link); the t3 servo's tabs on the face away from t2's horn")

    fore = Part("forearm", "forearm (t3 horn to the foot)", n, [], thickness=t)
    _horn(fore, 0.0, 0.0, fit, "t3")
    fore.holes.append(Hole(g.forearm_mm, 0.0, FOOT_HOLE_MM + fit, "foot"))
    fore.axes["foot"] = (g.forearm_mm, 0.0)
    fore.outline = _hull(_circle(0, 0, horn_r) + _circle(g.forearm_mm, 0, (FOOT_HOLE_MM + fit) / 2 + wall))
    fore.notes.append(f"t3 axis to the foot {g.forearm_mm:.2f} mm (the forearm); the foot sits {stack:.1f} mm "
                      "beside the leg's plane (the plates' stack)")

    # the shoulder plate: vertical, in the leg's plane (x out from the hip axis, y up), the t2
    # servo through it with its shaft on the shoulder axis, its top edge under the turret
    sh = Part("shoulder", "shoulder plate (holds t2 under the turret)", n, [], thickness=t, free_edge=g.arm_z_mm)
    sh.add_pocket(Pocket((g.shoulder_r_mm, g.shoulder_z_mm), math.pi, fit, "t2"))
    x0, x1 = g.shoulder_r_mm - tab_hole_r - wall, g.shoulder_r_mm + near_end + wall
    bottom = g.shoulder_z_mm - half_w
    tabs = (x0 + wall + (TAB_LENGTH_MM + fit) / 2, x1 - wall - (TAB_LENGTH_MM + fit) / 2)
    top = g.arm_z_mm
    outline = [(x0, bottom), (x1, bottom), (x1, top)]
    for tx in reversed(tabs):
        outline += [(tx + TAB_LENGTH_MM / 2, top), (tx + TAB_LENGTH_MM / 2, top + t), (tx - TAB_LENGTH_MM / 2, top + t),
                    (tx - TAB_LENGTH_MM / 2, top)]
    sh.outline = outline + [(x0, top)]
    wall_top = top - g.shoulder_z_mm - (SG90_BODY_MM[1] + fit) / 2
    sh.notes.append(f"shoulder axis {g.shoulder_r_mm:.2f} mm out from the hip axis and {top - g.shoulder_z_mm:.2f} mm "
                    f"under the turret; its two tabs go up into the turret's slots ({wall_top:.1f} mm of plate over "
                    "the pocket: the turret closes it)")
    if wall_top < 1.0:
        raise PartsError(f"shoulder plate: the shoulder axis is {top - g.shoulder_z_mm:.2f} mm under the arm; an SG90 "
                         f"pocket needs {(SG90_BODY_MM[1] + fit) / 2 + 1:.1f} mm there")

    # the turret: horizontal at the arm's height, on the hip servo's horn through a spacer
    tur = Part("turret", "turret (on the hip servo t1, carries the shoulder plate)", n, [], thickness=t)
    _horn(tur, 0.0, 0.0, fit, "t1")
    ys = -stack  # the shoulder plate's middle, across the leg's plane
    for tx in tabs:
        tur.rects.append(Rect(tx, ys, TAB_LENGTH_MM + fit, t + fit, 0.0, f"slot for the shoulder plate's tab at {tx:.1f}"))
    tur.outline = _hull(_circle(0, 0, horn_r) + _rect_outline(x0, ys - (t + fit) / 2 - wall, x1, horn_r))
    gap = g.arm_z_mm - SG90_HORN_TOP_MM
    tur.notes.append(f"under it, on t1's horn: a spacer {gap:.2f} mm high (printed hip-spacer.stl, or "
                     f"{max(1, round(gap / t))} discs of hip-spacer.dxf), so that it sits {g.arm_z_mm:.2f} mm over the base")

    spacer = Part("hip-spacer", "hip spacer disc (between t1's horn and the turret)", n * max(1, round(gap / t)), [],
                  thickness=t)
    _horn(spacer, 0.0, 0.0, fit, "t1")
    spacer.outline = _circle(0, 0, horn_r)
    spacer.notes.append(f"{max(1, round(gap / t))} per leg glued in a stack ({max(1, round(gap / t)) * t:.1f} mm for "
                        f"the {gap:.2f} mm the turret needs), or the STL printed {gap:.2f} mm high")
    return [tur, sh, upper, fore, spacer]


# --- the body -----------------------------------------------------------------------------------


def body_part(spec) -> Part:
    """The body plate, seen from above (x forward, y left): a hip servo with its shaft on each
    leg's mount, a Nano under it near each leg, a Pi-class board on top in the middle, a slot
    for each leg's servo leads and two for the USB cables."""
    ps, b = spec.parts, spec.body
    fit, wall = ps.kerf_mm, ps.wall_mm
    length, width = b.size_mm[0], b.size_mm[1]
    part = Part("body", "body plate", 1, [], thickness=ps.plate_thickness_mm)
    for n, mount in spec.legs.items():
        mx, my = mount.mount_mm[0], mount.mount_mm[1]
        sx, sy = math.copysign(1.0, mx or 1.0), math.copysign(1.0, my or 1.0)
        p = Pocket((mx, my), math.pi if sx > 0 else 0.0, fit, f"t1 {n}")  # the servo's body points inwards
        part.add_pocket(p)
        inner = p.body_offset + SG90_TAB_HOLE_PITCH_MM / 2 + (SG90_TAB_HOLE_MM + fit) / 2 + MIN_GAP_MM  # past the tab's screw
        part.rects.append(Rect(mx - sx * (inner + LEAD_SLOT_MM[0] / 2), my, LEAD_SLOT_MM[0], LEAD_SLOT_MM[1], 0.0,
                               f"lead slot {n}"))
        nx, ny = mx - sx * (NANO_MM[0] / 2 - 0.6), my - sy * (NANO_MM[1] / 2 + 18.75)
        part.holes += [Hole(nx + u * NANO_HOLES_MM[0] / 2, ny + v * NANO_HOLES_MM[1] / 2, NANO_HOLE_MM + fit, f"Nano {n}")
                       for u in (-1, 1) for v in (-1, 1)]
        if my > 0:  # between this Nano and the one across: the two boards' USB cables up to the Pi
            part.rects.append(Rect(nx, 0.0, USB_SLOT_MM[0], USB_SLOT_MM[1], 0.0, f"USB slot {n}"))
    part.holes += [Hole(u * PI_HOLES_MM[0] / 2, v * PI_HOLES_MM[1] / 2, PI_HOLE_MM + fit, "Pi") for u in (-1, 1) for v in (-1, 1)]
    # the outline: the body's box, grown where a cut-out would leave less than the wall
    cuts = part.cutouts()
    x0 = min([-length / 2] + [c.bounds[0] - wall for c in cuts])
    y0 = min([-width / 2] + [c.bounds[1] - wall for c in cuts])
    x1 = max([length / 2] + [c.bounds[2] + wall for c in cuts])
    y1 = max([width / 2] + [c.bounds[3] + wall for c in cuts])
    part.outline = _rect_outline(x0, y0, x1, y1)
    grown = (x1 - x0, y1 - y0) != (length, width)
    part.notes.append(f"the body is {length:g} x {width:g} mm ([body] size_mm); "
                      + (f"the plate is {x1 - x0:.1f} x {y1 - y0:.1f} mm and encloses it: the hip servos' shafts sit on the "
                         f"mounts at the body's corners, and their pockets need {wall:g} mm of plate around them"
                         if grown else "the plate is the body"))
    part.notes.append("Nanos underneath (M2 x 12 screws, 5 mm spacers, nuts), the Pi on top (M2.5 x 6 screws into 10 mm standoffs)")
    return part


def parts_of(spec) -> list[Part]:
    """Every plate of the robot, each checked: the body first, then one leg's."""
    out = [body_part(spec), *leg_parts(spec)]
    for p in out:
        p.check(spec.parts.wall_mm)
    return out


# --- the files ----------------------------------------------------------------------------------


def write_dxf(part: Part, path: str | Path) -> None:
    """The part for a laser cutter: DXF R2010 in millimetres, cut lines on layer CUT (the
    outline and each pocket as closed polylines, each hole as a circle), each joint axis on MARK
    (a point, a cross and its name), what it is on NOTE."""
    doc = ezdxf.new("R2010", setup=True)
    doc.units = units.MM
    doc.header["$INSUNITS"] = units.MM
    doc.layers.add("CUT", color=1)
    doc.layers.add("MARK", color=5)
    doc.layers.add("NOTE", color=7)
    msp = doc.modelspace()
    msp.add_lwpolyline(part.outline, close=True, dxfattribs={"layer": "CUT"})
    for r in part.rects:
        msp.add_lwpolyline(r.corners(), close=True, dxfattribs={"layer": "CUT"})
    for h in part.holes:
        msp.add_circle((h.x, h.y), h.d / 2, dxfattribs={"layer": "CUT"})
    for name, (x, y) in part.axes.items():
        msp.add_point((x, y), dxfattribs={"layer": "MARK"})
        msp.add_line((x - 2, y), (x + 2, y), dxfattribs={"layer": "MARK"})
        msp.add_line((x, y - 2), (x, y + 2), dxfattribs={"layer": "MARK"})
        msp.add_text(f"{name} axis", height=2.0, dxfattribs={"layer": "MARK"}).set_placement((x + 1.5, y + 1.5))
    xs, ys = zip(*part.outline)
    lines = [f"{part.title}: cut {part.quantity} from {part.thickness:g} mm sheet", *part.notes]
    for i, line in enumerate(lines):
        msp.add_text(line, height=2.5, dxfattribs={"layer": "NOTE"}).set_placement((min(xs), min(ys) - 6 - 4 * i))
    doc.saveas(Path(path))


def mesh(part: Part):
    """The part as a trimesh mesh: the plate extruded to its thickness (z 0 up)."""
    return trimesh.creation.extrude_polygon(part.solid(), part.thickness)


def write_stl(part: Part, path: str | Path, height: float | None = None) -> None:
    """The part for a 3D printer, binary STL in mm; ``height`` prints it thicker than the sheet
    (the hip spacer in one piece)."""
    m_ = mesh(part) if height is None else trimesh.creation.extrude_polygon(part.solid(), height)
    m_.export(Path(path), file_type="stl")


def write(robot, out: str | Path) -> tuple[list[Part], list[Path]]:
    """Every file of `quadarm hardware parts` into ``out``: NAME.dxf and NAME.stl per plate,
    parts.svg (the plates side by side) and assembly.svg (the leg, the body and the servos).
    Returns the plates and the files."""
    spec = robot.spec
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    parts = parts_of(spec)
    files = []
    for p in parts:
        write_dxf(p, out / f"{p.name}.dxf")
        height = LegGeometry.of(spec).arm_z_mm - SG90_HORN_TOP_MM if p.name == "hip-spacer" else None
        write_stl(p, out / f"{p.name}.stl", height)
        files += [out / f"{p.name}.dxf", out / f"{p.name}.stl"]
    draw_parts(parts, out / "parts.svg")
    draw_assembly(robot, parts, out / "assembly.svg")
    return parts, files + [out / "parts.svg", out / "assembly.svg"]


# --- the pictures -------------------------------------------------------------------------------


def _save(fig, out: Path) -> None:
    import matplotlib.pyplot as plt

    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, metadata={"Date": None} if out.suffix == ".svg" else None, bbox_inches="tight")
    plt.close(fig)


def _plot_part(ax, part: Part, dx: float = 0.0, dy: float = 0.0, labels: bool = True) -> None:
    from matplotlib.patches import Polygon as Patch

    ax.add_patch(Patch([(x + dx, y + dy) for x, y in part.outline], closed=True, facecolor="#e8dcc4", edgecolor="#a02020"))
    for c in part.cutouts():
        ax.add_patch(Patch([(x + dx, y + dy) for x, y in c.exterior.coords], closed=True, facecolor="white",
                           edgecolor="#a02020", linewidth=0.8))
    for name, (x, y) in part.axes.items():
        ax.plot([x + dx], [y + dy], "+", color="#2050c0", markersize=8)
        if labels:
            ax.text(x + dx + 1.5, y + dy + 1.5, name, color="#2050c0", fontsize=7)


def draw_parts(parts: list[Part], out: str | Path) -> None:
    """The plates side by side to scale, each with its name, quantity and size."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with plt.rc_context({"svg.fonttype": "none", "svg.hashsalt": "quadarm-parts", "font.size": 8}):
        fig, axes = plt.subplots(1, 2, figsize=(14, 6), gridspec_kw={"width_ratios": [1.25, 1]})
        body, legs = parts[0], parts[1:]
        axes[0].set_gid("body")
        _plot_part(axes[0], body)
        w, h = body.size()
        axes[0].set_title(f"{body.title}: {w:.1f} x {h:.1f} mm, {body.thickness:g} mm sheet", fontsize=10)
        axes[1].set_gid("leg")
        y = 0.0
        for p in legs:
            xs, ys = zip(*p.outline)
            _plot_part(axes[1], p, -min(xs), y - max(ys))
            pw, ph = p.size()
            axes[1].text(-3, y - ph / 2, f"{p.name} x{p.quantity}\n{pw:.1f} x {ph:.1f}", ha="right", va="center", fontsize=8)
            y -= ph + 8
        axes[1].set_title("one leg's plates (cut each as many times as it says)", fontsize=10)
        for ax in axes:
            ax.set_aspect("equal")
            ax.autoscale_view()
            ax.axis("off")
        axes[1].set_xlim(-45, 150)
        _save(fig, Path(out))


def draw_assembly(robot, parts: list[Part], out: str | Path) -> None:
    """The assembly sheet: the leg from the side at its home pose (a1-a5, each joint's axis and
    which way it turns positive), and the body from above with each leg's frame, its servos'
    numbers and pins (the wiring of `quadarm hardware wiring`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with plt.rc_context({"svg.fonttype": "none", "svg.hashsalt": "quadarm-assembly", "font.size": 8}):
        fig, (side, top) = plt.subplots(1, 2, figsize=(15, 7), gridspec_kw={"width_ratios": [1, 1.3]})
        _draw_leg_side(side, robot)
        _draw_body_top(top, robot, parts[0], wiring(robot))
        _save(fig, Path(out))


def _draw_leg_side(ax, robot) -> None:
    """The leg in its own x-z plane at home_deg, the seed's names on its chain's translations."""
    spec = robot.spec
    ax.set_gid("leg")
    home = np.radians(spec.leg.home_deg)
    frames = chain_frames(spec.leg.chain, home)
    pts = [f[:3, 3] for f in frames]  # frames[0] is the base
    k = 0
    for step, p0, p1 in zip(spec.leg.chain, pts[:-1], pts[1:]):
        if step.op.startswith("trans") and abs(step.const) > 0:
            k += 1
            ax.plot([p0[0], p1[0]], [p0[2], p1[2]], color="#555555", linewidth=4, solid_capstyle="round")
            mid = (p0 + p1) / 2
            ax.text(mid[0] + 2, mid[2] + 2, f"a{k} {abs(step.const):.2f}", fontsize=8, color="#803000")
    g = LegGeometry.of(spec)
    # joint axes: t1 vertical through the base, t2 and t3 across the page at the shoulder and elbow
    pts_j = robot.legs[m.LEGS[0]].points(home)  # shoulder, elbow, tip in the base frame
    ax.plot([0, 0], [-25, g.arm_z_mm + 15], color="#2050c0", linestyle="-.", linewidth=1)
    ax.annotate("", xy=(12, g.arm_z_mm + 12), xytext=(-12, g.arm_z_mm + 12),
                arrowprops={"arrowstyle": "->", "connectionstyle": "arc3,rad=-0.4", "color": "#2050c0"})
    planar = robot.legs[m.LEGS[0]].planar
    ax.text(2, g.arm_z_mm + 17, f"t1 axis (z): positive turns x toward {'' if planar.s1 > 0 else '-'}y, seen from above",
            color="#2050c0", fontsize=8)
    for name, p, s in (("t2", pts_j[0], planar.s2), ("t3", pts_j[1], planar.s3)):
        ax.plot([p[0]], [p[2]], "o", markersize=9, markerfacecolor="white", markeredgecolor="#2050c0")
        ax.plot([p[0]], [p[2]], ".", color="#2050c0")
        # positive: the angle in the x-z plane grows with s (counter-clockwise on the page for s > 0)
        a0, a1 = (0.9, -0.9) if s < 0 else (-0.9, 0.9)
        ax.annotate("", xy=(p[0] + 9 * math.cos(a1), p[2] + 9 * math.sin(a1)),
                    xytext=(p[0] + 9 * math.cos(a0), p[2] + 9 * math.sin(a0)),
                    arrowprops={"arrowstyle": "->", "connectionstyle": f"arc3,rad={0.5 if s > 0 else -0.5}", "color": "#2050c0"})
        ax.text(p[0] + 11, p[2] - 12, f"{name} axis (y)\npositive {'counter-' if s > 0 else ''}clockwise here",
                color="#2050c0", fontsize=8)
    tip = pts_j[2]
    ax.plot([tip[0]], [tip[2]], "o", color="#333333")
    ax.text(tip[0] + 3, tip[2] - 6, f"tip ({tip[0]:.1f}, {tip[1]:.1f}, {tip[2]:.1f}) mm", fontsize=8)
    hd = spec.leg.home_deg
    pulses = np.asarray(robot.legs[m.LEGS[0]].pulse_us(home)).round().astype(int).tolist()
    ax.set_title(f"one leg from the side (its x out, z up), at the home pose the calibration holds:\n"
                 f"t1, t2, t3 = {hd[0]:g}, {hd[1]:g}, {hd[2]:g} deg (pulses {pulses[0]}, {pulses[1]}, {pulses[2]} us "
                 "with no trim): fit each horn so its link is nearest this", fontsize=9)
    ax.axhline(0, color="#999999", linewidth=0.8)
    ax.text(-28, 1, "base (body plate top)", fontsize=7, color="#666666")
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.axis("off")


def _draw_body_top(ax, robot, body: Part, wires) -> None:
    """Top view, forward up: the page's (u, v) is the body frame's (-y, x)."""
    from matplotlib.patches import Polygon as Patch

    ax.set_gid("body")
    rot = lambda x, y: (-y, x)  # noqa: E731
    ax.add_patch(Patch([rot(x, y) for x, y in body.outline], closed=True, facecolor="#e8dcc4", edgecolor="#a02020"))
    for c in body.cutouts():
        ax.add_patch(Patch([rot(x, y) for x, y in c.exterior.coords], closed=True, facecolor="white", edgecolor="#a02020",
                           linewidth=0.6))
    ax.annotate("", xy=(0, 40), xytext=(0, 0), arrowprops={"arrowstyle": "->", "color": "#333333"})
    ax.text(2, 30, "body x (forward)", fontsize=8)
    number = 1
    for n in m.LEGS:
        mt = robot.mounts[n]
        x, y = float(mt.xyz[0]), float(mt.xyz[1])
        u, v = rot(x, y)
        for axis, color, name in ((np.array([1.0, 0, 0]), "#c02020", "x"), (np.array([0, 1.0, 0]), "#20a020", "y")):
            d = mt.rotation @ axis * 30
            du, dv = rot(d[0], d[1])
            ax.annotate("", xy=(u + du, v + dv), xytext=(u, v), arrowprops={"arrowstyle": "->", "color": color, "linewidth": 1.5})
            ax.text(u + du * 1.1, v + dv * 1.1, f"{name}", color=color, fontsize=8, ha="center", va="center")
        side = 1 if u > 0 else -1
        lines = [f"leg {n} (yaw {math.degrees(mt.yaw):+.0f} deg)"]
        for s in wires.legs[n]:
            lines.append(f"servo {number}: {s.joint} {s.role}, pin D{s.pin}")
            number += 1
        ax.text(u + side * 45, v + (35 if v > 0 else -35), "\n".join(lines), ha="left" if side > 0 else "right",
                va="center", fontsize=8, bbox={"facecolor": "white", "edgecolor": "#999999"})
    ax.set_title("the body from above (forward up): each leg's base frame at its mount, the hip servo's shaft on it;\n"
                 "servo numbers and the board pins of each leg's Nano", fontsize=9)
    ax.set_aspect("equal")
    ax.autoscale_view()
    x0, y0, x1, y1 = (min(u for u, _ in (rot(*p) for p in body.outline)), min(v for _, v in (rot(*p) for p in body.outline)),
                      max(u for u, _ in (rot(*p) for p in body.outline)), max(v for _, v in (rot(*p) for p in body.outline)))
    ax.set_xlim(x0 - 170, x1 + 170)
    ax.set_ylim(y0 - 70, y1 + 70)
    ax.axis("off")
