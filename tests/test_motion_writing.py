"""Behaviour of leg.motion (straight-line moves), leg.writing (the pen demo), leg.workspace
and leg.plots, on the seed arm that ships with quadarm."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from leg import LegKinematics
from leg.motion import MotionError, Trajectory, line_deviation, plan_line, seed_joint_interpolation
from leg.writing import WritingArea, WritingError, layout, pen_up_ceiling, plan_writing
from leg import workspace
from leg.plots import draw_workspace, draw_writing
from core.spec import DEFAULT_ROBOT

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
LINE_TOL_MM = 0.01
SPEED_TOL = 1e-9  # relative, on the rated joint speed


@pytest.fixture(scope="module")
def k() -> LegKinematics:
    return LegKinematics()


@pytest.fixture(scope="module")
def hello(k):
    return plan_writing(k, "HELLO")


def _solve(k, p, current=None):
    r = k.inverse(p, current=current)
    assert r.ok and not r.clamped, f"test setup: {p} should be reachable as it is"
    return r.angles


def _point_in(message: str) -> np.ndarray:
    """The point a MotionError names after 'at (...) mm'."""
    m = re.search(r"at \(([^)]*)\) mm", message)
    assert m, f"no point named in: {message}"
    return np.array([float(v) for v in m.group(1).split(",")])


def _check_line(k, tr: Trajectory, q0, target, rate_hz):
    tip = k.forward(tr.angles)
    p0 = k.forward(q0)
    target = np.asarray(target, dtype=float)
    # the points the trajectory reports are the tip where its angles put it
    np.testing.assert_allclose(tr.points, tip, atol=1e-9)
    # on the straight line, from FK(start) to the target exactly
    assert line_deviation(tip, p0, target).max() < LINE_TOL_MM
    np.testing.assert_allclose(tip[0], p0, atol=1e-9)
    np.testing.assert_allclose(tip[-1], target, atol=1e-9)
    np.testing.assert_allclose(tr.angles[0], q0, atol=1e-12)
    # every sample within the joint limits
    assert k.within_limits(tr.angles).all()
    # never faster than the rated servo speed
    assert np.abs(tr.joint_speed()).max() <= k.rated_speed * (1 + SPEED_TOL)
    # sampled at 1/rate, the last interval possibly shorter
    dt = np.diff(tr.t_s)
    assert tr.t_s[0] == 0.0
    np.testing.assert_allclose(dt[:-1], 1.0 / rate_hz, rtol=0, atol=1e-9)
    assert 0.0 < dt[-1] <= 1.0 / rate_hz + 1e-9
    # the tip progresses monotonically along the line (no back and forth)
    d = target - p0
    progress = (tip - p0) @ d / (d @ d)
    assert np.all(np.diff(progress) >= -1e-9)


# --- plan_line ------------------------------------------------------------------------------


def test_plan_line_home_to_writing_point(k):
    target = (80.0, 10.0, -70.0)
    tr = plan_line(k, k.home, target, speed_mm_s=50.0, rate_hz=50.0)
    _check_line(k, tr, k.home, target, 50.0)
    assert tr.notes == []


def _random_reachable(k, rng, n):
    pts = rng.uniform([55.0, -50.0, -72.0], [130.0, 50.0, 0.0], size=(4 * n, 3))
    r = k.inverse(pts)
    good = pts[r.ok & ~r.clamped]
    assert len(good) >= n
    return good[:n]


def test_plan_line_random_pairs_straight_and_under_rated_speed(k):
    rng = np.random.default_rng(20240607)
    starts, targets = _random_reachable(k, rng, 60), _random_reachable(k, rng, 60)
    planned = 0
    for a, b in zip(starts, targets):
        q0 = _solve(k, a)
        try:
            tr = plan_line(k, q0, b, speed_mm_s=80.0, rate_hz=50.0)
        except MotionError as e:
            # a refusal must name where the line fails, and that point must really be a problem
            assert "cannot be followed" in str(e) or "elbow branch" in str(e), str(e)
            continue
        planned += 1
        _check_line(k, tr, q0, b, 50.0)
        # a tip speed of 80 mm/s or less: the duration is at least length / speed
        length = float(np.linalg.norm(b - k.forward(q0)))
        assert tr.duration_s >= length / 80.0 - 1e-9
    assert planned >= 20, f"only {planned} of the random lines were planned"


def test_plan_line_servo_speed_is_the_limit_at_high_requested_speed(k):
    """5000 mm/s with no acceleration limit: the servos limit the motion, and the limiter must
    actually use (most of) their speed, never more."""
    cases = [
        ((60.0, -40.0, -66.0), (100.0, 40.0, -70.0)),
        ((101.0, -32.0, -49.0), (87.0, 17.0, -67.0)),
        ((125.0, -36.0, -43.0), (124.0, 16.0, -57.0)),
    ]
    for a, b in cases:
        q0 = _solve(k, a)
        q1 = _solve(k, b, current=q0)
        for rate in (50.0, 1000.0):
            tr = plan_line(k, q0, b, speed_mm_s=5000.0, rate_hz=rate, accel_mm_s2=None)
            _check_line(k, tr, q0, b, rate)
            peak = np.abs(tr.joint_speed()).max()
            assert peak <= k.rated_speed * (1 + SPEED_TOL)
            assert peak > 0.8 * k.rated_speed, f"{a} -> {b} at {rate} Hz: peak {math.degrees(peak):.0f} deg/s"
            # no joint can cover its travel faster than the rated speed
            assert tr.duration_s >= np.abs(q1 - q0).max() / k.rated_speed - 1e-9
            # and the line is not needlessly slow: 5000 mm/s would take far less than this
            assert tr.duration_s < 4 * np.abs(q1 - q0).max() / k.rated_speed


def test_plan_line_duration_follows_requested_speed(k):
    target = (70.0, 15.0, -70.0)
    length = float(np.linalg.norm(np.subtract(target, k.forward(k.home))))
    tr = plan_line(k, k.home, target, speed_mm_s=10.0, rate_hz=50.0, accel_mm_s2=None)
    assert tr.duration_s == pytest.approx(length / 10.0, rel=1e-6)
    _check_line(k, tr, k.home, target, 50.0)
    # with the acceleration limit it starts and ends at rest, so it takes a little longer
    tr_a = plan_line(k, k.home, target, speed_mm_s=10.0, rate_hz=50.0, accel_mm_s2=100.0)
    assert length / 10.0 < tr_a.duration_s < length / 10.0 + 2 * 10.0 / 100.0
    _check_line(k, tr_a, k.home, target, 50.0)


def test_seed_joint_interpolation_strays_from_the_line(k):
    """The seed interpolated joint angles in 30 steps, so its tip did not move on a line;
    the line planner between the same two poses does."""
    a, b = (60.0, -40.0, -66.0), (100.0, 40.0, -70.0)
    q0 = _solve(k, a)
    q1 = _solve(k, b, current=q0)
    seed = seed_joint_interpolation(k, q0, q1)
    assert len(seed.t_s) == 31 and seed.duration_s == pytest.approx(1.5)
    np.testing.assert_allclose(seed.angles[[0, -1]], [q0, q1], atol=1e-12)
    p0 = k.forward(q0)
    seed_dev = line_deviation(seed.points, p0, b).max()
    tr = plan_line(k, q0, b, speed_mm_s=50.0)
    line_dev = line_deviation(k.forward(tr.angles), p0, b).max()
    assert seed_dev > 1.0, f"the seed's move strays only {seed_dev:.3f} mm"
    assert line_dev < LINE_TOL_MM
    # both end at the same pose
    np.testing.assert_allclose(tr.angles[-1], q1, atol=1e-9)


def test_plan_line_refuses_target_out_of_reach(k):
    q0 = _solve(k, (60.0, 0.0, -70.0))
    with pytest.raises(MotionError) as e:
        plan_line(k, q0, (60.0, 0.0, -50.0), 40.0)
    assert "(60, 0, -50)" in str(e.value)
    with pytest.raises(MotionError) as e:
        plan_line(k, k.home, (250.0, 0.0, -60.0), 40.0)
    assert "(250, 0, -60)" in str(e.value) and "out of reach" in str(e.value)


@pytest.mark.parametrize(
    "a, b",
    [
        ((66.0, -45.0, -61.0), (66.0, 45.0, -61.0)),  # dips under the reachable ceiling near x = 60
        ((0.0, 90.0, -65.0), (0.0, -90.0, -65.0)),  # across the base
    ],
)
def test_plan_line_refuses_line_through_unreachable_region(k, a, b):
    q0 = _solve(k, a)
    _solve(k, b, current=q0)  # both ends are fine on their own
    with pytest.raises(MotionError) as e:
        plan_line(k, q0, b, 40.0)
    msg = str(e.value)
    assert "cannot be followed" in msg
    bad = _point_in(msg)
    # the named point is on the line, strictly between the ends, and really unreachable
    assert line_deviation(bad[None], a, b)[0] < 1e-3
    assert 1.0 < np.linalg.norm(bad - np.asarray(a)) < np.linalg.norm(np.subtract(b, a)) - 1.0
    r = k.inverse(bad, current=q0)
    assert not (r.ok and not r.clamped)


def test_plan_line_refuses_nan_target(k):
    with pytest.raises(MotionError) as e:
        plan_line(k, k.home, (float("nan"), 0.0, -60.0), 40.0)
    assert "nan" in str(e.value).lower()
    assert "(nan, 0, -60)" in str(e.value)


@pytest.mark.parametrize("speed", [0.0, -5.0, float("nan")])
def test_plan_line_refuses_non_positive_speed(k, speed):
    with pytest.raises(MotionError) as e:
        plan_line(k, k.home, (80.0, 10.0, -70.0), speed)
    assert "speed" in str(e.value)


def test_plan_line_refuses_bad_rate_and_start(k):
    with pytest.raises(MotionError):
        plan_line(k, k.home, (80.0, 10.0, -70.0), 40.0, rate_hz=0.0)
    with pytest.raises(MotionError) as e:
        plan_line(k, np.radians([0.0, 0.0, 120.0]), (80.0, 10.0, -70.0), 40.0)
    assert "joint limits" in str(e.value)


def test_plan_line_clamps_target_under_the_floor(k):
    floor = k.envelope.floor_z
    assert floor == -72.0
    tr = plan_line(k, k.home, (80.0, 0.0, -80.0), 40.0)
    np.testing.assert_allclose(k.forward(tr.angles[-1]), (80.0, 0.0, floor), atol=1e-9)
    assert k.forward(tr.angles)[:, 2].min() >= floor - 1e-9
    assert len(tr.notes) == 1
    assert "floor" in tr.notes[0] and "-80" in tr.notes[0] and "-72" in tr.notes[0]
    _check_line(k, tr, k.home, (80.0, 0.0, floor), 50.0)


@pytest.mark.parametrize("length", [1e-6, 0.06, 0.2, 0.25, 0.26, 0.5])
def test_plan_line_over_a_fraction_of_a_millimetre_takes_its_accelerated_time(k, length):
    """A line shorter than the path's sampling step (a foot 0.2 mm above the ground, put down
    when the planner is lost): accelerating from rest and braking to rest, it takes
    2 sqrt(length / accel) (a triangle of speed), not the ages a line with no speed on it
    would, and ends on the target."""
    p0 = k.forward(k.home)
    target = p0 - np.array([0.0, 0.0, length])
    tr = plan_line(k, k.home, target, 40.0, 100.0, accel_mm_s2=2000.0)
    assert tr.duration_s <= 2 * math.sqrt(length / 2000.0) * 1.05 + 1e-9
    np.testing.assert_allclose(tr.points[-1], target, atol=1e-6)
    _check_line(k, tr, k.home, target, 100.0)


def test_plan_line_refuses_a_start_pose_the_envelope_refuses(k):
    """A start whose links cross the protection envelope (the base turned to its limit, the
    forearm folded back past the shoulder): its own tip solves to another pose, half a turn of
    the base away, which the line's first sample would jump to. Refused, naming the pose."""
    q0 = np.array([-math.pi / 2, 1.3744467859455345, 1.0799224746714913])
    assert k.within_limits(q0) and not k.envelope.links_clear_one(*k.points_one(*q0))
    with pytest.raises(MotionError, match=r"start pose \[-90.0, 78.75, 61.87\] deg is not the pose .* envelope"):
        plan_line(k, q0, k.forward(q0) - np.array([0.0, 0.0, 1.0]), 40.0)


def test_plan_line_to_where_it_already_is(k):
    tr = plan_line(k, k.home, k.forward(k.home), 40.0)
    assert len(tr.t_s) == 1 and tr.duration_s == 0.0
    np.testing.assert_allclose(tr.angles[0], k.home, atol=1e-9)


# --- writing -------------------------------------------------------------------------------


def test_writing_hello_samples_within_joint_limits_and_speed(k, hello):
    tr = hello.trajectory
    assert len(tr.t_s) == len(hello.pen_down) == len(tr.angles)
    assert k.within_limits(tr.angles).all()
    assert np.all(np.diff(tr.t_s) > 0)
    assert np.abs(tr.joint_speed()).max() <= k.rated_speed * (1 + SPEED_TOL)
    np.testing.assert_allclose(tr.angles[0], k.home, atol=1e-12)
    # a servo command for every sample exists (inside the servo range)
    assert np.all(np.isfinite(k.pulse_us(tr.angles)))


def test_writing_hello_pen_down_on_the_paper_inside_the_area(k, hello):
    tip = k.forward(hello.trajectory.angles)
    down = hello.pen_down
    assert down.any() and not down.all()
    assert np.abs(tip[down, 2] - (-70.0)).max() < 1e-6
    assert tip[down, 0].min() >= 60.0 - 1e-9 and tip[down, 0].max() <= 100.0 + 1e-9
    assert tip[down, 1].min() >= 0.0 - 1e-9 and tip[down, 1].max() <= 20.0 + 1e-9
    # pen up means off the paper: at least the minimum lift above it somewhere in every gap
    up = ~down
    assert np.all(tip[up, 2] > -70.0 + 1e-6)
    # between two strokes the pen goes all the way up to the planned pen-up height
    edges = np.flatnonzero(np.diff(down.astype(np.int8)))
    runs = np.split(np.arange(len(down)), edges + 1)
    up_runs = [r for r in runs if not down[r[0]]][1:-1]  # not the first travel nor the last lift
    assert len(up_runs) == len(hello.strokes_mm) - 1
    for r in up_runs:
        assert tip[r, 2].max() == pytest.approx(hello.pen_up_z_mm, abs=1e-6)
    assert tip[-1, 2] == pytest.approx(hello.pen_up_z_mm, abs=1e-6)  # ends with the pen up


def test_writing_hello_pen_up_height_is_reachable_and_lowered(k, hello):
    z_up = hello.pen_up_z_mm
    assert z_up < -50.0
    assert z_up >= -70.0 + WritingArea().min_lift_mm
    # the seed's -50 is out of reach near x = 60 within the +-90 deg joints; the plan's height is not
    assert not k.inverse((60.0, 0.0, -50.0)).ok
    assert k.inverse((60.0, 0.0, z_up)).ok
    # reachable over every stroke start and end, where the pen goes up and down
    ends = np.array([s[[0, -1]] for s in hello.strokes_mm]).reshape(-1, 2)
    p = np.column_stack([ends, np.full(len(ends), z_up)])
    r = k.inverse(p)
    assert r.ok.all() and not r.clamped.any()
    # the notes say the pen-up height was lowered, and from what
    text = " ".join(hello.notes)
    assert "-50" in text and "out of reach" in text and f"{z_up:.1f}" in text


def test_writing_hello_traces_the_font_layout(k, hello):
    strokes, height = layout("HELLO", WritingArea())
    assert height == pytest.approx(hello.char_height_mm)
    assert len(strokes) == len(hello.strokes_mm)
    for a, b in zip(strokes, hello.strokes_mm):
        np.testing.assert_allclose(a, b)
    # H has 3 strokes, E 2, L 1, L 1, O 1
    assert len(hello.strokes_mm) == 3 + 2 + 1 + 1 + 1
    tip = k.forward(hello.trajectory.angles)[hello.pen_down]
    for s in hello.strokes_mm:
        for v in s:
            d = np.linalg.norm(tip[:, :2] - v, axis=1).min()
            assert d < 1e-6, f"stroke vertex {v} not visited with the pen down ({d:.3g} mm)"
    # and the pen-down path between vertices stays on the strokes' segments
    segs = [(s[i], s[i + 1]) for s in hello.strokes_mm for i in range(len(s) - 1)]
    for p in tip[:, :2]:
        best = min(line_deviation(p[None], a, b)[0] for a, b in segs)
        assert best < LINE_TOL_MM


def test_writing_lower_case_is_upper_case(k):
    a, ha = layout("hello", WritingArea())
    b, hb = layout("HELLO", WritingArea())
    assert ha == hb and all(np.allclose(x, y) for x, y in zip(a, b))


def test_pen_up_ceiling_is_the_highest_reachable_height(k):
    xy = np.array([[60.0, 0.0], [70.0, 5.0], [80.0, 10.0], [60.0, 20.0], [100.0, 20.0], [90.0, 0.0]])
    z_down, z_cap = -70.0, -50.0
    c = pen_up_ceiling(k, xy, z_down, z_cap)
    assert c.shape == (len(xy),)
    assert np.all(np.isfinite(c)) and np.all((c >= z_down) & (c <= z_cap))
    for (x, y), z in zip(xy, c):
        assert workspace.reachable(k, (x, y, z)), (x, y, z)
        if z < z_cap:
            assert not workspace.reachable(k, (x, y, z + 0.5)), (x, y, z)
        else:
            assert workspace.reachable(k, (x, y, z_cap))
    assert c[0] < z_cap  # near x = 60 the cap is out of reach
    # where even the pen-down height cannot be reached: NaN
    far = pen_up_ceiling(k, np.array([[200.0, 0.0]]), z_down, z_cap)
    assert np.isnan(far).all()


def test_writing_refuses_empty_text(k):
    for text in ("", "   "):
        with pytest.raises(WritingError) as e:
            plan_writing(k, text)
        assert "empty" in str(e.value)


def test_writing_refuses_unsupported_characters_and_names_them(k):
    with pytest.raises(WritingError) as e:
        plan_writing(k, "HI~@")
    msg = str(e.value)
    assert "~" in msg and "@" in msg
    assert "A-Z" in msg


def test_writing_refuses_too_long_text(k):
    with pytest.raises(WritingError) as e:
        plan_writing(k, "A" * 40)
    msg = str(e.value)
    assert "40 characters" in msg
    most = int(re.search(r"at most (\d+) characters", msg).group(1))
    # the limit it states is right: that many fit, one more does not
    _, h = layout("A" * most, WritingArea())
    assert h >= WritingArea().min_char_height_mm
    with pytest.raises(WritingError):
        layout("A" * (most + 1), WritingArea())


def test_writing_layout_stays_in_the_area_whatever_the_case_mapping():
    """Characters whose upper case is longer (German sharp s: 'ß' -> 'SS') must not push the
    strokes out of the writing area: either refused or fitted."""
    area = WritingArea()
    try:
        strokes, _ = layout("STRAßE", area)
    except WritingError:
        return
    pts = np.concatenate(strokes)
    assert pts[:, 0].min() >= area.x_mm[0] - 1e-9
    assert pts[:, 0].max() <= area.x_mm[1] + 1e-9, f"strokes reach x = {pts[:, 0].max():.1f} mm"


def _robot_with_t3_max(tmp_path: Path, t3_max_deg: float) -> Path:
    text = DEFAULT_ROBOT.read_text()
    assert text.count('name = "t3"') == 1
    text = text.replace('name = "t3"', f'name = "t3"\nlimit_max_deg = {t3_max_deg}')
    # a calibration file named relative to the description would be missing in tmp_path
    # (a missing file means no trim); drop a [leg.calibration] table if there is one
    if "[leg.calibration]" in text:
        head, tail = text.split("[leg.calibration]", 1)
        rest = tail.split("\n[", 1)
        text = head + ("[" + rest[1] if len(rest) == 2 else "")
    path = tmp_path / "narrow.toml"
    path.write_text(text)
    return path


def test_writing_refuses_when_no_lift_is_possible(tmp_path):
    k = LegKinematics.from_file(_robot_with_t3_max(tmp_path, 83.0))
    assert math.degrees(k.hi[2]) == pytest.approx(83.0)
    with pytest.raises(WritingError) as e:
        plan_writing(k, "HELLO")
    msg = str(e.value)
    assert "lifted only" in msg and "3 mm" in msg


def test_writing_refuses_too_small_requested_lift(k):
    with pytest.raises(WritingError) as e:
        plan_writing(k, "HI", WritingArea(pen_down_z_mm=-70.0, pen_up_z_mm=-68.0))
    lift = float(re.search(r"lifted only (-?[\d.]+) mm", str(e.value)).group(1))
    assert lift <= 2.0 + 1e-9


def test_writing_no_note_when_pen_up_is_reachable(k):
    area = WritingArea(x_mm=(100.0, 120.0), y_mm=(0.0, 10.0))
    plan = plan_writing(k, "HI", area)
    assert plan.pen_up_z_mm == pytest.approx(-50.0)
    # nothing was lowered, so no note may claim -50 mm is out of reach
    assert not any("out of reach" in n for n in plan.notes), plan.notes
    tip = k.forward(plan.trajectory.angles)
    assert tip[:, 2].max() == pytest.approx(-50.0, abs=1e-6)


# --- workspace and plots ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def sec(k):
    return workspace.section(k)


def test_section_reachable_within_geometric(k, sec):
    assert sec.reachable.shape == sec.geometric.shape == (len(sec.z_mm), len(sec.r_mm))
    assert not (sec.reachable & ~sec.geometric).any()
    assert sec.reachable.sum() > 1000
    assert sec.reachable.sum() < sec.geometric.sum()  # the limits and envelope do cut
    assert sec.cell_mm2 == pytest.approx(1.0)


def test_section_reachable_points_solve(k, sec):
    rng = np.random.default_rng(7)
    zi, ri = np.nonzero(sec.reachable)
    pick = rng.choice(len(zi), size=400, replace=False)
    p = np.column_stack([sec.r_mm[ri[pick]], np.zeros(len(pick)), sec.z_mm[zi[pick]]])
    r = k.inverse(p)
    assert r.ok.all() and not r.clamped.any()
    np.testing.assert_allclose(k.forward(r.angles), p, atol=1e-9)
    # and points outside the geometric mask are refused by the bare geometry too
    zo, ro = np.nonzero(~sec.geometric)
    pick = rng.choice(len(zo), size=200, replace=False)
    p = np.column_stack([sec.r_mm[ro[pick]], np.zeros(len(pick)), sec.z_mm[zo[pick]]])
    assert not k.inverse(p, limits=False, envelope=False).ok.any()


def _assert_png(path: Path):
    data = Path(path).read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert len(data) > 10_000


def test_draw_workspace_writes_png(k, tmp_path):
    out = tmp_path / "ws.png"
    stats = draw_workspace(k, out, step_mm=1.0)
    _assert_png(out)
    assert stats["section_cm2"] > 0 and stats["slice_cm2"] > 0
    assert stats["slice_z_mm"] == pytest.approx(k.envelope.floor_z + 2.0)


def test_draw_writing_writes_png(k, hello, tmp_path):
    out = tmp_path / "hello.png"
    draw_writing(k, hello, out)
    _assert_png(out)
