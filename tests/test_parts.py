"""quadarm hardware parts: the plates read back from the files the command writes (DXF with
ezdxf, STL with trimesh) agree with the robot description: the body's size, the hip servos'
shafts on the mounts, the links' joint holes their lengths apart, watertight meshes, and a
length changed in the description changing the part by that length."""

from __future__ import annotations

import contextlib
import io
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import ezdxf
import pytest
import trimesh

from quadarm import cli
from quadarm import parts as P
from tests.conftest import robot_variant

REPO = Path(__file__).resolve().parent.parent
LEGS = ("fl", "fr", "rl", "rr")
SEED = {"a4": 43.05, "a5": 86.0, "kerf": 0.2, "thickness": 3.0}
PLATES = ("body", "turret", "shoulder", "upper-link", "forearm", "hip-spacer")


def run_parts(out: Path, robot: Path | None = None) -> tuple[int, str, str]:
    """`quadarm hardware parts --out OUT [--robot ROBOT]`: its exit status, stdout, stderr."""
    argv = ["hardware", "parts", "--out", str(out)] + (["--robot", str(robot)] if robot else [])
    o, e = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        code = cli.main(argv)
    return code, o.getvalue(), e.getvalue()


class Drawing:
    """A part's DXF as ezdxf reads it: the outline (the largest closed polyline on CUT), the
    other closed polylines (pockets, slots), the circles, the marked axes and the notes."""

    def __init__(self, path: Path):
        doc = ezdxf.readfile(path)
        assert doc.units == ezdxf.units.MM
        msp = doc.modelspace()
        polys = [[(v[0], v[1]) for v in e.get_points("xy")] for e in msp.query("LWPOLYLINE[layer=='CUT']") if e.closed]
        polys.sort(key=lambda pts: -abs(_area(pts)))
        self.outline, self.rects = polys[0], polys[1:]
        self.circles = [(e.dxf.center.x, e.dxf.center.y, 2 * e.dxf.radius) for e in msp.query("CIRCLE[layer=='CUT']")]
        points = [(e.dxf.location.x, e.dxf.location.y) for e in msp.query("POINT[layer=='MARK']")]
        self.axes = {}
        for t in msp.query("TEXT[layer=='MARK']"):
            x, y = t.dxf.insert.x, t.dxf.insert.y
            self.axes[t.dxf.text.removesuffix(" axis")] = min(points, key=lambda p: math.dist(p, (x - 1.5, y - 1.5)))
        self.notes = " ".join(t.dxf.text for t in msp.query("TEXT[layer=='NOTE']"))

    def bbox(self) -> tuple[float, float, float, float]:
        xs, ys = zip(*self.outline)
        return min(xs), min(ys), max(xs), max(ys)

    def size(self) -> tuple[float, float]:
        x0, y0, x1, y1 = self.bbox()
        return x1 - x0, y1 - y0

    def circle_at(self, p, d: float | None = None):
        near = [c for c in self.circles if math.dist(c[:2], p) < 0.1 and (d is None or abs(c[2] - d) < 1e-6)]
        assert len(near) == 1, f"no single circle at {p}: {near}"
        return near[0]

    def pockets(self) -> list[tuple[tuple[float, float], tuple[float, float], float, float]]:
        """Each SG90-sized rectangle: its two candidate shaft points (the shaft is off the
        body's centre along its length), its length and width."""
        out = []
        for r in self.rects:
            (ax, ay), (bx, by), (cx, cy) = r[0], r[1], r[2]
            la, lb = math.dist(r[0], r[1]), math.dist(r[1], r[2])
            ux, uy = ((bx - ax) / la, (by - ay) / la) if la > lb else ((cx - bx) / lb, (cy - by) / lb)
            length, width = max(la, lb), min(la, lb)
            if abs(length - width - (P.SG90_BODY_MM[0] - P.SG90_BODY_MM[1])) > 1e-6:
                continue  # a slot
            mx, my = (ax + cx) / 2, (ay + cy) / 2
            off = P.SG90_BODY_MM[0] / 2 - P.SG90_SHAFT_FROM_END_MM
            out.append(((mx + off * ux, my + off * uy), (mx - off * ux, my - off * uy), length, width))
        return out

    def shaft_near(self, p) -> tuple[float, float]:
        """The shaft of the pocket whose shaft is nearest ``p``, read from the rectangle."""
        shafts = [s for pk in self.pockets() for s in pk[:2]]
        return min(shafts, key=lambda s: math.dist(s, p))


def _area(pts) -> float:
    return 0.5 * sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1]))


@pytest.fixture(scope="module")
def seed_parts(tmp_path_factory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("parts")
    code, printed, err = run_parts(out)
    assert code == 0, err
    return out, printed


def test_the_command_writes_a_dxf_and_an_stl_of_every_plate_and_the_sheets(seed_parts):
    out, printed = seed_parts
    for name in PLATES:
        assert (out / f"{name}.dxf").stat().st_size > 0 and (out / f"{name}.stl").stat().st_size > 0
        assert f"{name}: " in printed
    assert (out / "parts.svg").exists() and (out / "assembly.svg").exists()
    assert "upper-link: upper link (t2 horn to the elbow servo t3), x4," in printed


def test_the_body_plate_encloses_the_body_and_says_why(seed_parts):
    d = Drawing(seed_parts[0] / "body.dxf")
    x0, y0, x1, y1 = d.bbox()
    assert x0 <= -80 and x1 >= 80 and y0 <= -50 and y1 >= 50, "the plate must hold the 160 x 100 mm body"
    assert (x1 - x0, y1 - y0) != pytest.approx((160, 100), abs=0.1)
    assert "the body is 160 x 100 mm ([body] size_mm)" in d.notes
    assert "encloses it: the hip servos' shafts sit on the mounts at the body's corners" in d.notes


def test_a_body_with_room_for_its_servos_is_cut_at_its_size(tmp_path):
    # a body larger than the mounts' rectangle: the pockets fit inside it
    robot_variant(tmp_path, [("size_mm = [160.0, 100.0, 30.0]", "size_mm = [200.0, 130.0, 30.0]")])
    code, _, err = run_parts(tmp_path / "out", tmp_path / "robot.toml")
    assert code == 0, err
    d = Drawing(tmp_path / "out" / "body.dxf")
    assert d.size() == pytest.approx((200.0, 130.0), abs=0.1)
    assert d.bbox() == pytest.approx((-100.0, -65.0, 100.0, 65.0), abs=0.1)
    assert "the plate is the body" in d.notes


def test_each_hip_servo_has_its_shaft_on_its_mount(seed_parts, robot):
    d = Drawing(seed_parts[0] / "body.dxf")
    pockets = d.pockets()
    assert len(pockets) == 4
    for _, _, length, width in pockets:
        assert (length, width) == pytest.approx((22.8 + SEED["kerf"], 12.2 + SEED["kerf"]), abs=1e-6)
    for n in LEGS:
        mount = tuple(float(v) for v in robot.mounts[n].xyz[:2])
        assert math.dist(d.shaft_near(mount), mount) < 0.1, n
        assert math.dist(d.axes[f"t1 {n}"], mount) < 0.1, n
    # each pocket's two tab screws on its long axis, 27.8 mm apart about the body's centre
    m2 = [c for c in d.circles if c[2] == pytest.approx(2.0 + SEED["kerf"])]  # the M2 holes
    tabs = set()
    for a, b, _, _ in pockets:
        centre = ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2)
        ux, uy = (a[0] - b[0]) / math.dist(a, b), (a[1] - b[1]) / math.dist(a, b)
        for s in (-1, 1):
            p = (centre[0] + s * P.SG90_TAB_HOLE_PITCH_MM / 2 * ux, centre[1] + s * P.SG90_TAB_HOLE_PITCH_MM / 2 * uy)
            tabs.add(d.circle_at(p, 2.0 + SEED["kerf"]))
    # the rest: four Nanos, each four holes on a 40.64 x 15.24 mm rectangle
    nano = [c for c in m2 if c not in tabs]
    assert (len(tabs), len(nano)) == (8, 16)
    xs, ys = sorted({round(abs(c[0]), 2) for c in nano}), sorted({round(abs(c[1]), 2) for c in nano})
    assert (xs[1] - xs[0], ys[1] - ys[0]) == pytest.approx((40.64, 15.24), abs=1e-6)
    pi = sorted((round(c[0], 3), round(c[1], 3)) for c in d.circles if c[2] == pytest.approx(P.PI_HOLE_MM + SEED["kerf"]))
    assert pi == [(-29.0, -24.5), (-29.0, 24.5), (29.0, -24.5), (29.0, 24.5)]


def test_a_links_joint_holes_are_its_length_apart(seed_parts):
    upper = Drawing(seed_parts[0] / "upper-link.dxf")
    horn = upper.circle_at(upper.axes["t2"], P.HORN_CENTRE_HOLE_MM + SEED["kerf"])
    elbow = upper.shaft_near(upper.axes["t3"])
    assert math.dist(horn[:2], elbow) == pytest.approx(SEED["a4"], abs=0.1)
    fore = Drawing(seed_parts[0] / "forearm.dxf")
    horn = fore.circle_at(fore.axes["t3"], P.HORN_CENTRE_HOLE_MM + SEED["kerf"])
    foot = fore.circle_at(fore.axes["foot"], P.FOOT_HOLE_MM + SEED["kerf"])
    assert math.dist(horn[:2], foot[:2]) == pytest.approx(SEED["a5"], abs=0.1)
    # the shoulder servo's shaft is a2 out from the hip axis and a3 under the turret (a1)
    sh = Drawing(seed_parts[0] / "shoulder.dxf")
    assert sh.shaft_near(sh.axes["t2"]) == pytest.approx((42.40, 39.45 - 9.11), abs=0.1)
    assert sh.bbox()[3] == pytest.approx(39.45 + SEED["thickness"], abs=1e-6)  # the tabs into the turret


def test_every_stl_is_a_watertight_plate_of_the_sheets_thickness(seed_parts):
    for name in PLATES:
        mesh = trimesh.load(seed_parts[0] / f"{name}.stl")
        assert mesh.is_watertight, name
        assert mesh.volume > 0, name
        z = mesh.bounds[1][2] - mesh.bounds[0][2]
        if name == "hip-spacer":  # printed in one piece: from t1's horn up to the turret
            assert z == pytest.approx(39.45 - P.SG90_HORN_TOP_MM, abs=1e-3)
        else:
            assert z == pytest.approx(SEED["thickness"], abs=1e-3), name
            d = Drawing(seed_parts[0] / f"{name}.dxf")
            assert (mesh.bounds[1][:2] - mesh.bounds[0][:2]) == pytest.approx(d.size(), abs=1e-3), name  # STL is float32


def test_a_length_changed_in_the_description_changes_the_part_by_that_length(tmp_path, seed_parts):
    robot_variant(tmp_path, [("a4_mm = 43.05", "a4_mm = 53.05"), ("a5_mm = 86.0 ", "a5_mm = 76.0 "),
                             ("size_mm = [160.0, 100.0, 30.0]", "size_mm = [180.0, 100.0, 30.0]"),
                             ("mount_mm = [80.0, 50.0", "mount_mm = [90.0, 50.0"), ("mount_mm = [80.0, -50.0", "mount_mm = [90.0, -50.0"),
                             ("mount_mm = [-80.0, 50.0", "mount_mm = [-90.0, 50.0"), ("mount_mm = [-80.0, -50.0", "mount_mm = [-90.0, -50.0")])
    code, _, err = run_parts(tmp_path / "out", tmp_path / "robot.toml")
    assert code == 0, err
    seed, new = seed_parts[0], tmp_path / "out"
    for name, dx in (("upper-link", 10.0), ("forearm", -10.0), ("body", 20.0)):
        a, b = Drawing(seed / f"{name}.dxf"), Drawing(new / f"{name}.dxf")
        assert b.size()[0] - a.size()[0] == pytest.approx(dx, abs=1e-6), name
        assert b.size()[1] == pytest.approx(a.size()[1], abs=1e-6), name
        ma, mb = trimesh.load(seed / f"{name}.stl"), trimesh.load(new / f"{name}.stl")
        assert (mb.extents[0] - ma.extents[0]) == pytest.approx(dx, abs=1e-3), name
    upper = Drawing(new / "upper-link.dxf")
    assert math.dist(upper.axes["t2"], upper.shaft_near(upper.axes["t3"])) == pytest.approx(53.05, abs=0.1)
    body = Drawing(new / "body.dxf")
    assert math.dist(body.shaft_near((90.0, -50.0)), (90.0, -50.0)) < 0.1
    assert "the body is 180 x 100 mm" in body.notes


def test_the_sheet_thickness_and_the_kerf_come_from_the_description(tmp_path):
    robot_variant(tmp_path, [("plate_thickness_mm = 3.0", "plate_thickness_mm = 4.0"), ("kerf_mm = 0.2", "kerf_mm = 0.3")])
    code, _, err = run_parts(tmp_path / "out", tmp_path / "robot.toml")
    assert code == 0, err
    d = Drawing(tmp_path / "out" / "upper-link.dxf")
    assert [pk[2:] for pk in d.pockets()] == [pytest.approx((23.1, 12.5), abs=1e-6)]
    assert trimesh.load(tmp_path / "out" / "forearm.stl").extents[2] == pytest.approx(4.0, abs=1e-3)
    assert "cut 4 from 4 mm sheet" in d.notes


@pytest.mark.parametrize("old, new, says", [
    ("kerf_mm = 0.2", "kerf_mm = 1.5", "[parts]: kerf_mm must be at least 0 and below 1 mm, got 1.5"),
    ("wall_mm = 4.0", "wall_mm = 0", "[parts]: wall_mm must be positive, got 0"),
    # the shoulder axis 2 mm under the arm: no SG90 pocket fits there
    ("a3_mm = 9.11", "a3_mm = 2.0", "shoulder plate: the shoulder axis is 2.00 mm under the arm"),
])
def test_a_description_the_plates_cannot_be_cut_from_is_refused_in_one_line(tmp_path, old, new, says):
    text = (REPO / "core" / "robots" / "seed.toml").read_text()
    assert old in text
    (tmp_path / "robot.toml").write_text(text.replace(old, new))
    code, printed, err = run_parts(tmp_path / "out", tmp_path / "robot.toml")
    assert code == 2
    assert says in err and err.count("\n") == 1, err
    assert not (tmp_path / "out" / "body.dxf").exists()


def svg_text(path: Path) -> list[str]:
    ns = "{http://www.w3.org/2000/svg}"
    return ["".join(t.itertext()) for t in ET.parse(path).getroot().iter(f"{ns}text")]


def test_the_assembly_sheet_labels_the_leg_and_the_servos(seed_parts):
    labels = svg_text(seed_parts[0] / "assembly.svg")
    for k, v in enumerate(("39.45", "42.40", "9.11", "43.05", "86.00"), start=1):
        assert f"a{k} {v}" in labels
    assert any("t1, t2, t3 = 0, 10, 70 deg (pulses 1500, 1611, 2278 us" in t for t in labels)
    for axis in ("t2", "t3"):  # a multi-line label is one text per line
        i = labels.index(f"{axis} axis (y)")
        assert labels[i + 1] == "positive clockwise here"  # the seed's t2 and t3 lower the foot as they grow
    for n, first in zip(LEGS, (1, 4, 7, 10)):
        i = next(k for k, t in enumerate(labels) if t.startswith(f"leg {n} "))
        assert labels[i + 1:i + 4] == [f"servo {first}: t1 base, pin D5", f"servo {first + 1}: t2 middle, pin D6",
                                       f"servo {first + 2}: t3 tip, pin D3"]


@pytest.mark.parametrize("name", ["parts.svg", "assembly.svg"])
def test_the_committed_pictures_are_what_the_description_draws(seed_parts, name):
    assert svg_text(REPO / "docs" / name) == svg_text(seed_parts[0] / name), (
        f"docs/{name} is stale: run quadarm hardware parts --out build/parts && cp build/parts/{name} docs/")
