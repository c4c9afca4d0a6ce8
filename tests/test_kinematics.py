"""Forward and inverse kinematics of one leg (the `leg` package) against the seed arm.

The references are independent of the code under test: the chain of docs/seed.md written
out here as a product of 4x4 matrices, the numbers quoted in docs/seed.md, and the tables
the seed's own MATLAB code produced (tests/data/seed_reference, with a README on how they were made).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import leg
from leg import kinematics as kin

SEED_REF = Path(__file__).resolve().parent / "data" / "seed_reference"

# Link constants of the built arm (docs/seed.md), mm.
A1, A2, A3, A4, A5 = 39.45, 42.40, 9.11, 43.05, 86.0
HALF = math.pi / 2
TOL_MM = 1e-9

K = leg.LegKinematics()  # the seed arm of the default robot description

PROP = settings(max_examples=200, deadline=None)


# --- the seed's chain, written out independently ---------------------------------------------


def rot(axis: str, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    if axis == "x":
        r = [[1, 0, 0], [0, c, -s], [0, s, c]]
    elif axis == "y":
        r = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    else:
        r = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    m = np.eye(4)
    m[:3, :3] = r
    return m


def trans(axis: str, d: float) -> np.ndarray:
    m = np.eye(4)
    m["xyz".index(axis), 3] = d
    return m


def seed_fk(t1: float, t2: float, t3: float) -> np.ndarray:
    """tip = (M01 * M12 * M23 * M34)[0:3, 3], exactly as in docs/seed.md."""
    m01 = rot("z", t1) @ trans("z", A1) @ rot("y", math.pi / 2)
    m12 = trans("z", A2) @ rot("y", math.pi / 2) @ trans("z", A3)
    m23 = rot("y", -math.pi / 2 + t2) @ trans("z", A4)
    m34 = rot("y", t3) @ trans("z", A5)
    return (m01 @ m12 @ m23 @ m34)[:3, 3]


def read_csv(name: str) -> list[dict[str, float]]:
    with open(SEED_REF / name, newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


FK_REF = read_csv("fk_ref.csv")
IK_REF = read_csv("ik_ref.csv")
IK_P = np.array([[r["x"], r["y"], r["z"]] for r in IK_REF])
IK_Q = np.array([[r["t1_rad"], r["t2_rad"], r["t3_rad"]] for r in IK_REF])
IK_SERVO3 = np.array([r["servo3"] for r in IK_REF])

angle = st.floats(-math.pi, math.pi, allow_nan=False, allow_infinity=False)
angle_wide = st.floats(-3 * math.pi, 3 * math.pi, allow_nan=False, allow_infinity=False)
angle_lim = st.floats(-HALF, HALF, allow_nan=False, allow_infinity=False)
joints_full = st.tuples(angle, angle, angle)
joints_wide = st.tuples(angle_wide, angle_wide, angle_wide)
joints_lim = st.tuples(angle_lim, angle_lim, angle_lim)
coord = st.floats(-160.0, 160.0, allow_nan=False, allow_infinity=False)
targets_box = st.tuples(coord, coord, coord)


def test_reference_tables_are_complete():
    assert len(FK_REF) == 343
    assert len(IK_REF) == 150


# --- 1. forward kinematics ---------------------------------------------------------------------


def test_fk_seed_notes_numbers():
    assert np.allclose(seed_fk(0, 0, 0), [171.45, 0.0, 30.34], atol=1e-12)  # the test's own chain
    np.testing.assert_allclose(K.forward([0.0, 0.0, 0.0]), [171.45, 0.0, 30.34], rtol=0, atol=TOL_MM)
    np.testing.assert_allclose(K.forward([0.0, 0.3, 1.2]), [89.61, 0.0, -68.17], rtol=0, atol=0.01)
    np.testing.assert_allclose(K.forward([0.0, 0.3, 1.2]), seed_fk(0.0, 0.3, 1.2), rtol=0, atol=TOL_MM)


@PROP
@given(joints_wide)
def test_fk_matches_independent_chain(q):
    expect = seed_fk(*q)
    np.testing.assert_allclose(K.forward(np.array(q)), expect, rtol=0, atol=TOL_MM)
    np.testing.assert_allclose(K.forward_chain(np.array(q)), expect, rtol=0, atol=TOL_MM)
    np.testing.assert_allclose(K.forward_one(*q), expect, rtol=0, atol=TOL_MM)


def test_fk_matches_every_row_of_fk_ref():
    q = np.array([[r["t1_rad"], r["t2_rad"], r["t3_rad"]] for r in FK_REF])
    xyz = np.array([[r["x"], r["y"], r["z"]] for r in FK_REF])
    # the radians columns are the degrees columns
    deg = np.array([[r["t1_deg"], r["t2_deg"], r["t3_deg"]] for r in FK_REF])
    np.testing.assert_allclose(np.radians(deg), q, rtol=0, atol=1e-15)
    np.testing.assert_allclose(K.forward(q), xyz, rtol=0, atol=TOL_MM)
    np.testing.assert_allclose(K.forward_chain(q), xyz, rtol=0, atol=TOL_MM)
    for qi, pi in zip(q, xyz):
        np.testing.assert_allclose(K.forward_one(*qi), pi, rtol=0, atol=TOL_MM)
        np.testing.assert_allclose(seed_fk(*qi), pi, rtol=0, atol=TOL_MM)


def test_fk_matches_ik_ref_fk_columns():
    fk = np.array([[r["fk_x"], r["fk_y"], r["fk_z"]] for r in IK_REF])
    np.testing.assert_allclose(K.forward(IK_Q), fk, rtol=0, atol=TOL_MM)


@PROP
@given(st.lists(joints_wide, min_size=1, max_size=12))
def test_forward_chain_equals_forward_and_forward_one(qs):
    q = np.array(qs)
    fast = K.forward(q)
    np.testing.assert_allclose(K.forward_chain(q), fast, rtol=0, atol=TOL_MM)
    for qi, pi in zip(q, fast):
        np.testing.assert_allclose(K.forward_one(*qi), pi, rtol=0, atol=1e-12)


def test_forward_batch_shapes():
    rng = np.random.default_rng(7)
    q = rng.uniform(-math.pi, math.pi, (4, 5, 3))
    for shaped in (q[0, 0], q[0], q):
        for f in (K.forward, K.forward_chain):
            out = f(shaped)
            assert out.shape == shaped.shape
        out = K.forward(shaped)
        flat_q, flat_p = shaped.reshape(-1, 3), out.reshape(-1, 3)
        for qi, pi in zip(flat_q, flat_p):
            np.testing.assert_allclose(pi, seed_fk(*qi), rtol=0, atol=TOL_MM)
    np.testing.assert_allclose(K.forward(q)[2, 3], K.forward(q[2, 3]), rtol=0, atol=0)
    # a list works like an array
    np.testing.assert_allclose(K.forward([0.1, 0.2, 0.3]), seed_fk(0.1, 0.2, 0.3), rtol=0, atol=TOL_MM)


def test_a_large_batch_is_solved_in_passes_that_give_the_numbers_of_a_small_one():
    """Batches of more than a few thousand targets are computed a cache-sized pass at a time: a
    pass boundary must not show in the numbers."""
    q = np.random.default_rng(8).uniform(-math.pi, math.pi, (9000, 4, 3))  # 36000 targets, several passes
    small = [slice(i, i + 700) for i in range(0, len(q), 700)]
    np.testing.assert_allclose(K.forward(q), np.concatenate([K.forward(q[s]) for s in small]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(K.points(q), np.concatenate([K.points(q[s]) for s in small]), rtol=0, atol=1e-12)
    r, parts = K.inverse(K.forward(q)), [K.inverse(K.forward(q[s])) for s in small]
    np.testing.assert_allclose(r.angles, np.concatenate([x.angles for x in parts]), rtol=0, atol=1e-12)


def test_points_end_at_the_tip_and_start_at_the_shoulder():
    rng = np.random.default_rng(3)
    q = rng.uniform(-math.pi, math.pi, (50, 3))
    pts = K.points(q)
    assert pts.shape == (50, 3, 3)
    np.testing.assert_allclose(pts[:, 2], K.forward(q), rtol=0, atol=TOL_MM)
    # the links have the seed's lengths
    np.testing.assert_allclose(np.linalg.norm(pts[:, 1] - pts[:, 0], axis=-1), A4, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(pts[:, 2] - pts[:, 1], axis=-1), A5, rtol=0, atol=1e-9)
    # the shoulder sits a2 out from the base axis and a1 - a3 up, on the arm's azimuth
    np.testing.assert_allclose(pts[:, 0, 2], A1 - A3, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.hypot(pts[:, 0, 0], pts[:, 0, 1]), A2, rtol=0, atol=1e-9)


# --- 2. inverse kinematics: round trips and the four branches ---------------------------------


@PROP
@given(joints_lim)
def test_ik_round_trip_within_limits(q):
    p = K.forward(np.array(q))
    r = K.inverse(p, envelope=False)
    assert bool(r.ok), r.reasons[()]
    assert int(r.status) == kin.OK
    assert bool(K.within_limits(r.angles))
    np.testing.assert_allclose(K.forward(r.angles), p, rtol=0, atol=TOL_MM)
    assert 0 <= int(r.branch) < 4


@PROP
@given(joints_full)
def test_ik_round_trip_bare_geometry_whole_joint_space(q):
    p = K.forward(np.array(q))
    r = K.inverse(p, limits=False, envelope=False)
    assert bool(r.ok), r.reasons[()]
    np.testing.assert_allclose(K.forward(r.angles), p, rtol=0, atol=TOL_MM)


def test_ik_round_trip_bare_geometry_dense_batch():
    rng = np.random.default_rng(11)
    q = rng.uniform(-math.pi, math.pi, (100_000, 3))
    p = K.forward(q)
    r = K.inverse(p, limits=False, envelope=False)
    assert r.ok.all()
    assert np.abs(K.forward(r.angles) - p).max() < TOL_MM
    r = K.inverse(K.forward(q / 2), envelope=False)  # within the +-90 degree limits
    assert r.ok.all()
    assert np.abs(K.forward(r.angles) - K.forward(q / 2)).max() < TOL_MM


@PROP
@given(joints_full)
def test_all_existing_candidates_round_trip_and_elbows_differ(q):
    p = K.forward(np.array(q))
    cand, exists = K.solutions(p)
    assert cand.shape == (4, 3) and exists.shape == (4,)
    assert exists.any()  # p came from a pose: some base reaches it
    assert exists[0] == exists[1] and exists[2] == exists[3]  # per base
    for j in np.nonzero(exists)[0]:
        np.testing.assert_allclose(K.forward(cand[j]), p, rtol=0, atol=TOL_MM)
    for up, down in ((0, 1), (2, 3)):
        if not exists[up]:
            continue
        assert cand[up, 0] == cand[down, 0]  # same base
        np.testing.assert_allclose(cand[up, 2], -cand[down, 2], rtol=0, atol=1e-12)  # mirrored elbow
        if abs(math.sin(cand[up, 2])) > 1e-6:  # not stretched or folded: two distinct poses
            assert np.abs(cand[up] - cand[down]).max() > 1e-7
    # the flipped base faces away: t1 differs by half a turn
    d = (cand[2, 0] - cand[0, 0]) % (2 * math.pi)
    assert abs(d - math.pi) < 1e-12


@PROP
@given(joints_full)
def test_elbow_up_has_the_elbow_above_the_shoulder_tip_line(q):
    """'elbow up' in BRANCHES: the elbow lies above the line from shoulder to tip (checked
    where that holds unambiguously: the flipped base always, the front base while the target
    is farther from the base axis than the shoulder)."""
    p = K.forward(np.array(q))
    cand, exists = K.solutions(p)
    pts = K.points(cand)
    w = math.hypot(p[0], p[1])
    for up, down, applies in ((0, 1, w > A2 + 1.0), (2, 3, True)):
        if exists[up] and applies:
            assert pts[up, 1, 2] >= pts[down, 1, 2] - 1e-9


def test_solutions_shapes():
    rng = np.random.default_rng(5)
    p = K.forward(rng.uniform(-1, 1, (3, 4, 3)))
    cand, exists = K.solutions(p)
    assert cand.shape == (3, 4, 4, 3) and exists.shape == (3, 4, 4)
    c1, e1 = K.solutions(p[1, 2])
    np.testing.assert_array_equal(cand[1, 2], c1)
    np.testing.assert_array_equal(exists[1, 2], e1)


def test_branch_names():
    assert leg.BRANCHES[0] == "front, elbow up"
    assert len(leg.BRANCHES) == 4 and len(set(leg.BRANCHES)) == 4


def test_seed_ik_branch_is_front_elbow_up_for_every_ik_ref_row():
    cand, exists = K.solutions(IK_P)
    assert exists[:, 0].all()
    np.testing.assert_allclose(cand[:, 0], IK_Q, rtol=0, atol=1e-9)
    # the seed's own round trip, and ours on every existing candidate
    for j in range(4):
        e = exists[:, j]
        np.testing.assert_allclose(K.forward(cand[e, j]), IK_P[e], rtol=0, atol=TOL_MM)
    # the degree columns are the radian columns, and the seed's fallback never fired here
    deg = np.array([[r["t1_deg"], r["t2_deg"], r["t3_deg"]] for r in IK_REF])
    np.testing.assert_allclose(np.degrees(IK_Q), deg, rtol=0, atol=1e-8)
    assert all(r["fallback_beta"] == 0 and r["fallback_gama"] == 0 for r in IK_REF)


def test_inverse_batch_shapes():
    rng = np.random.default_rng(9)
    q = rng.uniform(-1.2, 1.2, (2, 3, 3))
    p = K.forward(q)
    for shaped in (p[0, 0], p[0], p):
        r = K.inverse(shaped, envelope=False)
        shape = shaped.shape[:-1]
        assert r.angles.shape == shape + (3,)
        for a in (r.ok, r.status, r.branch, r.clamped, r.reasons):
            assert a.shape == shape
        assert r.targets.shape == shaped.shape
        assert r.ok.all()
        np.testing.assert_allclose(K.forward(r.angles), shaped, rtol=0, atol=TOL_MM)
    r = K.inverse(p, envelope=False)
    one = K.inverse(p[1, 2], envelope=False)
    np.testing.assert_allclose(r.angles[1, 2], one.angles, rtol=0, atol=0)
    with pytest.raises(ValueError):
        K.inverse(np.zeros((4, 2)))


# --- 3. the limit-aware choice ---------------------------------------------------------------


def _cost(a, c):
    return float(np.sum((np.asarray(a) - np.asarray(c)) ** 2))


@PROP
@given(joints_full, joints_lim, st.booleans())
def test_choice_is_usable_candidate_closest_to_current(q, current, limits):
    p = K.forward(np.array(q))
    cand, exists = K.solutions(p)
    usable = exists & (K.within_limits(cand) if limits else True)
    r = K.inverse(p, current=np.array(current), limits=limits, envelope=False)
    assert bool(r.ok) == bool(usable.any())
    if not usable.any():
        assert np.isnan(r.angles).all() and int(r.branch) == -1
        return
    best = min(_cost(cand[j], current) for j in np.nonzero(usable)[0])
    assert _cost(r.angles, current) <= best + 1e-9
    b = int(r.branch)
    assert usable[b]
    np.testing.assert_allclose(r.angles, cand[b], rtol=0, atol=1e-12)


def test_other_elbow_is_picked_when_current_is_near_it():
    # (0, 0.3, 1.2): both front elbows exist; only the elbow-up one is within +-90 degrees
    p = K.forward([0.0, 0.3, 1.2])
    cand, exists = K.solutions(p)
    assert exists[0] and exists[1]
    down = cand[1]
    for current in ([0.0, 0.3, 1.2], [0.1, 0.0, 0.9], K.home):
        r = K.inverse(p, current=current, limits=False, envelope=False)
        assert int(r.branch) == 0
        np.testing.assert_allclose(r.angles, [0.0, 0.3, 1.2], rtol=0, atol=1e-9)
    for current in (down, down + [0.05, -0.1, 0.1], [0.0, 2.0, -1.0], [0.0, math.pi / 2, -0.5]):
        r = K.inverse(p, current=current, limits=False, envelope=False)
        assert int(r.branch) == 1
        np.testing.assert_allclose(r.angles, down, rtol=0, atol=1e-9)
        np.testing.assert_allclose(K.forward(r.angles), p, rtol=0, atol=TOL_MM)
        # with the limits on, the out-of-limit elbow is never chosen, however near
        r = K.inverse(p, current=current, envelope=False)
        assert int(r.branch) == 0
        np.testing.assert_allclose(r.angles, [0.0, 0.3, 1.2], rtol=0, atol=1e-9)


def test_each_of_four_branches_is_picked_when_current_is_near_it():
    p = np.array([5.0, 0.0, -60.0])  # under the base: all four candidates exist
    cand, exists = K.solutions(p)
    assert exists.all()
    for j in range(4):
        for nudge in ([0, 0, 0], [0.03, -0.04, 0.05], [-0.05, 0.05, -0.02]):
            r = K.inverse(p, current=cand[j] + nudge, limits=False, envelope=False)
            assert int(r.branch) == j, (j, nudge)
            np.testing.assert_allclose(r.angles, cand[j], rtol=0, atol=1e-9)
            np.testing.assert_allclose(K.forward(r.angles), p, rtol=0, atol=TOL_MM)


def test_current_per_target_in_a_batch():
    p = K.forward([0.0, 0.3, 1.2])
    cand, _ = K.solutions(p)
    batch = np.stack([p, p])
    r = K.inverse(batch, current=np.stack([cand[0], cand[1]]), limits=False, envelope=False)
    assert r.branch.tolist() == [0, 1]
    np.testing.assert_allclose(r.angles, cand[:2], rtol=0, atol=1e-9)


def _batch(p, **kw) -> leg.IKResult:
    """`inverse` of one target through the batch path: as many copies as make it a batch; every
    row gets the same answer, row 0 is read."""
    r = K.inverse(np.tile(np.asarray(p, dtype=float), (K.SCALAR_MAX + 1, 1)), **kw)
    assert (r.branch == r.branch[0]).all()
    return r


@PROP
@given(joints_full, joints_lim, st.booleans())
@example((1.8868784796352636, 0.7717110200480581, 0.0), (0.0, 0.0, 0.0), False)  # stretched: the paths picked different elbows
def test_the_scalar_path_and_the_batch_are_one_derivation(q, current, limits):
    """The same reachable target through the scalar path (`inverse` of a few targets, which a
    leg node's tick is) and the batch: the same choice and the same angles to a few ulps, also
    next to the stretched arm, where a cosine rounded differently once moved the elbow by 1e-8
    rad. `solutions` (the four candidates, batched) holds the same angles."""
    p = K.forward(np.array(q))
    cur = np.array(current)
    one = K.inverse(p, current=cur, limits=limits, envelope=False)
    many = _batch(p, current=cur, limits=limits, envelope=False)
    assert bool(one.ok) == bool(many.ok[0])
    if not _stretched_twins(one.angles, many.angles[0]):
        assert int(one.branch) == int(many.branch[0])
        np.testing.assert_allclose(one.angles, many.angles[0], rtol=0, atol=1e-12)
    cand, exists = K.solutions(p)
    if one.ok:
        assert exists[int(one.branch)]
        np.testing.assert_allclose(cand[int(one.branch)], one.angles, rtol=0, atol=1e-12)
    if limits and one.ok:
        np.testing.assert_allclose(K.inverse_one(*p, current=current), one.angles, rtol=0, atol=0)


def _compare_one_with_batch(p, current=None, r=None, i=0):
    """inverse_one of p against the batch's answer: row i of r, a batch already solved with p in
    it (a grid), or by default a batch of copies of p."""
    r = _batch(p, current=current, envelope=False) if r is None else r
    try:
        a = K.inverse_one(*p, current=current)
    except leg.IKError as e:
        assert not bool(r.ok[i]), f"inverse_one failed where the batch solved {p}: {e}"
        assert isinstance(e.failure, leg.Failure)
        assert type(e.failure) is type(r.reasons[i])
        assert e.failure.status == int(r.status[i])
        assert str(e) == str(r.reasons[i])
        return False
    assert bool(r.ok[i]), f"inverse_one solved {p} where the batch failed: {r.reasons[i]}"
    assert isinstance(a, tuple) and len(a) == 3
    np.testing.assert_allclose(K.forward_one(*a), p, rtol=0, atol=TOL_MM)
    if not _stretched_twins(a, r.angles[i]):
        np.testing.assert_allclose(a, r.angles[i], rtol=0, atol=1e-12)
    return True


def _stretched_twins(a, b) -> bool:
    """Whether a and b are the two elbows of one base next to the stretched arm, where they are
    one pose (closer than the joint-limit tolerance, 1e-7 rad, far below a servo's step) and
    their distances to `current` tie but for the ulps by which math's and numpy's acos and atan2
    differ (numpy's SIMD builds differ from libm by one ulp on some CPUs): there either path may
    pick either. Anything else is not a twin and must match to 1e-12."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if np.allclose(a, b, rtol=0, atol=1e-12):
        return False
    L = K.planar
    gamma = [math.remainder(L.s3 * t[2] + L.o3, 2 * math.pi) for t in (a, b)]  # the elbow's bend
    return bool(np.allclose(a, b, rtol=0, atol=1e-7)) and all(abs(g) < 1e-7 for g in gamma)


@PROP
@given(targets_box)
def test_inverse_one_equals_batch_on_random_targets(p):
    _compare_one_with_batch(p)


@PROP
@given(joints_full, joints_lim)
@example((0.0, -0.9359423629056105, 0.0), (0.0, -0.9359423629056105, 0.0))  # stretched: a one-ulp tie picked differently
def test_inverse_one_equals_batch_on_reachable_targets(q, current):
    p = tuple(float(v) for v in K.forward(np.array(q)))
    _compare_one_with_batch(p)
    _compare_one_with_batch(p, current=current)


def _tie(a, b) -> np.ndarray:
    """A current pose exactly as far from candidate a as from b (two elbows of one base: the same
    t1, t3 = +-g): t3 = 0 and t2 halfway, moved by a few ulps until the costs are equal."""
    m = (a[1] + b[1]) / 2
    for _ in range(16):
        current = np.array([a[0], m, 0.0])
        d = _cost(a, current) - _cost(b, current)
        if d == 0:
            break
        m = np.nextafter(m, b[1] if d < 0 else a[1])
    return current


def test_inverse_one_breaks_exact_ties_like_the_batch():
    """Same target, same `current`, both elbows exactly equally close: the fast path must
    still return what the batch returns (it claims to be the same choice)."""
    for q in ([0.0, 0.2, 0.4], [0.3, 0.1, 0.6], [0.5, -0.2, 0.8]):
        p = K.forward(q)
        cand, exists = K.solutions(p)
        assert exists[0] and exists[1] and K.within_limits(cand[:2]).all()
        current = _tie(cand[0], cand[1])
        assert _cost(cand[0], current) == _cost(cand[1], current)  # an exact tie
        r = _batch(p, current=current, envelope=False)
        a = K.inverse_one(*p, current=current)
        np.testing.assert_allclose(a, r.angles[0], rtol=0, atol=1e-12, err_msg=f"q={q}: batch branch {int(r.branch[0])}")
    # the stretched arm: both elbows are 1e-8 rad from straight, a symmetric current ties them
    p = K.forward([0.0, 0.0, 0.0])
    r = _batch(p, current=[1.0, 0.0, 0.0], envelope=False)
    np.testing.assert_allclose(K.inverse_one(*p, current=[1.0, 0.0, 0.0]), r.angles[0], rtol=0, atol=1e-12)


def test_inverse_one_matches_batch_on_a_grid():
    g = np.stack(np.meshgrid(np.linspace(-140, 140, 15), np.linspace(-140, 140, 15),
                             np.linspace(-110, 110, 12), indexing="ij"), -1).reshape(-1, 3)
    r = K.inverse(g, envelope=False)  # the whole grid as one batch (its reasons made once, not per copy)
    solved = sum(_compare_one_with_batch(tuple(p), r=r, i=i) for i, p in enumerate(g))
    assert 0 < solved < len(g)  # both outcomes were exercised


def _compare_checked_with_batch(p, current) -> bool:
    """inverse_checked_one (limits and envelope on) returns angles exactly where the batch
    `inverse` solves the target unclamped, and the same angles; None everywhere else."""
    r = K.inverse(np.array(p), current=np.array(current))
    a = K.inverse_checked_one(*p, current)
    plain = bool(r.ok) and not bool(r.clamped)
    if a is None:
        # declined: the batch either failed or clamped, or moved to another candidate because
        # the closest one's links hit the base (then the fast path hands over to the batch)
        if plain:
            best, _, _ = K._best_one(*p, *current, True)
            assert best is not None and not K.envelope.links_clear_one(*K.points_one(*best)), (p, current)
        return False
    assert plain, f"inverse_checked_one solved {p} where the batch says {r.reasons[()] or r.notes[()]}"
    assert a == tuple(r.angles.tolist()), (a, r.angles)
    return True


def test_inverse_checked_one_matches_batch_on_a_grid():
    """Over a grid through the floor, the keep-out box and the base, from two current poses."""
    g = np.stack(np.meshgrid(np.linspace(-140, 140, 15), np.linspace(-140, 140, 15),
                             np.linspace(-90, 110, 12), indexing="ij"), -1).reshape(-1, 3)
    for current in ((0.0, 0.0, 0.0), (0.4, -0.6, 1.2)):
        solved = sum(_compare_checked_with_batch(tuple(p), current) for p in g)
        assert 0 < solved < len(g)


@PROP
@given(joints_lim, joints_lim)
def test_inverse_checked_one_matches_batch_on_reachable_targets(q, current):
    _compare_checked_with_batch(tuple(float(v) for v in K.forward(np.array(q))), current)


def test_inverse_checked_one_declines_what_the_envelope_acts_on():
    for p in ((90.0, 0.0, -75.0),  # under the floor: the batch clamps it
              (-60.0, 0.0, -30.0),  # inside the rear support box: refused
              (math.nan, 0.0, -60.0), (300.0, 0.0, -60.0)):
        assert K.inverse_checked_one(*p, (0.0, 0.0, 0.0)) is None, p
    assert K.inverse_checked_one(89.61, 0.0, -68.17, (0.0, 0.0, 0.0)) is not None


def _compare_one_target_with_batch(p, current) -> bool:
    """`inverse` of one target (its scalar path where it applies) against the same target as a
    batch of one: every field and every reason equal. True where the target was solved."""
    one = K.inverse(np.array(p), current)
    batch = K.inverse(np.array([p]), current)
    for name in ("ok", "status", "branch", "clamped", "requested", "targets"):
        a, b = getattr(one, name), getattr(batch, name)[0]
        assert a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), (name, p, a, b)
    np.testing.assert_array_equal(one.angles, batch.angles[0])
    assert str(one.reasons[()]) == str(batch.reasons[0]) and one.notes[()] == batch.notes[0], p
    return bool(one.ok)


def test_inverse_of_one_target_equals_the_batch_on_a_grid():
    """Through the floor, the keep-out box and the base, from the home pose and another."""
    g = np.stack(np.meshgrid(np.linspace(-140, 140, 11), np.linspace(-140, 140, 11),
                             np.linspace(-90, 110, 9), indexing="ij"), -1).reshape(-1, 3)
    for current in (None, (0.4, -0.6, 1.2)):
        solved = sum(_compare_one_target_with_batch(tuple(p), current) for p in g)
        assert 0 < solved < len(g)
    assert not _compare_one_target_with_batch((math.nan, 0.0, -60.0), None)


@PROP
@given(joints_lim, joints_lim)
def test_inverse_of_one_target_equals_the_batch_on_reachable_targets(q, current):
    _compare_one_target_with_batch(tuple(float(v) for v in K.forward(np.array(q))), current)


def test_points_one_equals_points():
    rng = np.random.default_rng(3)
    for q in rng.uniform(-math.pi, math.pi, (200, 3)):
        np.testing.assert_allclose(np.array(K.points_one(*q)), K.points(q), rtol=0, atol=1e-12)


# --- 4. the seed's failure cases ---------------------------------------------------------------


def test_out_of_reach_target_is_reported_not_bent():
    p = (130.0, 0.0, -72.0)
    r = K.inverse(p)
    assert not bool(r.ok)
    assert int(r.status) == kin.OUT_OF_REACH
    assert np.isnan(r.angles).all() and int(r.branch) == -1
    reason = r.reasons[()]
    assert isinstance(reason, leg.OutOfReach)
    assert reason.kind == "out of reach"
    assert reason.distance_mm == pytest.approx(134.71, abs=0.01)
    assert reason.distance_mm == pytest.approx(math.hypot(130 - A2, -72 - (A1 - A3)), abs=1e-9)
    lo, hi = reason.reach_mm
    assert lo == pytest.approx(A5 - A4, abs=1e-9) and hi == pytest.approx(A4 + A5, abs=1e-9)
    msg = str(reason)
    assert "134.71" in msg
    assert "42.95" in msg and "129.05" in msg
    # no candidate exists, with or without limits and envelope
    assert not K.solutions(p)[1].any()
    assert not bool(K.inverse(p, limits=False, envelope=False).ok)
    with pytest.raises(leg.IKError) as e:
        K.inverse_one(*p)
    assert isinstance(e.value.failure, leg.OutOfReach)
    with pytest.raises(leg.IKError):
        r.raise_if_failed()


def test_unreachable_targets_never_get_angles():
    rng = np.random.default_rng(13)
    d = rng.normal(size=(5000, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    p = d * rng.uniform(300, 1000, (5000, 1))  # far beyond a4 + a5 + a2 from the base
    r = K.inverse(p, limits=False, envelope=False)
    assert not r.ok.any()
    assert (r.status == kin.OUT_OF_REACH).all()
    assert np.isnan(r.angles).all()
    assert all(isinstance(x, leg.OutOfReach) for x in r.reasons.ravel())


@PROP
@given(st.floats(-math.pi, math.pi), st.floats(-HALF + 0.01, HALF - 0.01), st.floats(1e-7, 20.0))
def test_reach_edge_is_sharp(azimuth, elevation, delta):
    """Just beyond a4 + a5 from the shoulder: out of reach (no fallback bends it in);
    just inside: solved exactly."""
    far = A4 + A5
    for dist, reachable in ((far + delta, False), (far - delta, True)):
        r_plane = A2 + dist * math.cos(elevation)  # in front of the shoulder, r > 0
        p = (r_plane * math.cos(azimuth), r_plane * math.sin(azimuth), A1 - A3 + dist * math.sin(elevation))
        res = K.inverse(p, limits=False, envelope=False)
        assert bool(res.ok) == reachable, (dist, res.reasons[()])
        if reachable:
            np.testing.assert_allclose(K.forward(res.angles), p, rtol=0, atol=TOL_MM)
        else:
            assert isinstance(res.reasons[()], leg.OutOfReach)
            assert res.reasons[()].distance_mm == pytest.approx(dist, abs=1e-9)
            assert not K.solutions(p)[1].any()


def test_120_0_60_needs_a_joint_beyond_90_degrees():
    p = np.array([120.0, 0.0, 60.0])
    bare = K.inverse(p, limits=False, envelope=False)
    assert bool(bare.ok)
    np.testing.assert_allclose(K.forward(bare.angles), p, rtol=0, atol=TOL_MM)
    assert np.abs(bare.angles).max() > HALF
    cand, exists = K.solutions(p)
    assert exists.any()
    assert not (exists & K.within_limits(cand)).any()

    r = K.inverse(p)
    assert not bool(r.ok)
    assert int(r.status) == kin.JOINT_LIMIT
    reason = r.reasons[()]
    assert isinstance(reason, leg.JointLimit)
    assert reason.joint == "t3"
    assert abs(reason.needed_rad) > HALF
    assert reason.excess_rad > 0
    assert reason.branch in leg.BRANCHES
    msg = str(reason)
    assert "t3" in msg
    assert f"{math.degrees(reason.needed_rad):.2f}" in msg
    with pytest.raises(leg.IKError) as e:
        K.inverse_one(*p)
    assert isinstance(e.value.failure, leg.JointLimit) and e.value.failure.joint == "t3"


@pytest.mark.parametrize("bad", [
    (math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0, -math.inf), (math.nan, math.nan, math.nan),
])
def test_non_finite_targets_are_invalid(bad):
    for kwargs in ({}, {"limits": False, "envelope": False}, {"envelope": False}):
        r = K.inverse(bad, **kwargs)
        assert not bool(r.ok)
        assert int(r.status) == kin.INVALID
        assert np.isnan(r.angles).all()
        assert isinstance(r.reasons[()], leg.InvalidTarget)
        assert r.reasons[()].kind == "invalid"
        assert not bool(r.clamped)
    with pytest.raises(leg.IKError) as e:
        K.inverse_one(*bad)
    assert isinstance(e.value.failure, leg.InvalidTarget)


def test_mixed_batch():
    good = K.forward([0.2, 0.3, 1.2])
    batch = np.array([good, [math.nan, 0, 0], [130.0, 0.0, -72.0], [120.0, 0.0, 60.0], [90.0, 10.0, -70.0], [0, math.inf, 0]])
    r = K.inverse(batch)
    assert r.ok.tolist() == [True, False, False, False, True, False]
    assert r.status.tolist() == [kin.OK, kin.INVALID, kin.OUT_OF_REACH, kin.JOINT_LIMIT, kin.OK, kin.INVALID]
    assert np.isnan(r.angles[~r.ok]).all()
    assert (r.branch[~r.ok] == -1).all()
    assert np.isfinite(r.angles[r.ok]).all()
    np.testing.assert_allclose(K.forward(r.angles[r.ok]), batch[r.ok], rtol=0, atol=TOL_MM)
    for i in (0, 4):  # the same angles as solving each alone
        np.testing.assert_allclose(r.angles[i], K.inverse(batch[i]).angles, rtol=0, atol=0)
    kinds = [type(x) for x in r.reasons]
    assert kinds == [type(None), leg.InvalidTarget, leg.OutOfReach, leg.JointLimit, type(None), leg.InvalidTarget]
    with pytest.raises(leg.IKError) as e:
        r.raise_if_failed()
    assert isinstance(e.value.failure, leg.InvalidTarget)  # the first failed row
    K.inverse(batch[[0, 4]]).raise_if_failed()  # all solved: no exception


# --- 5. the seed's writing grid -----------------------------------------------------------------


def test_writing_grid_within_limits():
    fits = IK_SERVO3 <= 180.0
    assert fits.sum() == 90 and (~fits).sum() == 60  # as the seed-reference README says
    for envelope in (True, False):
        r = K.inverse(IK_P, envelope=envelope)
        assert r.ok[fits].all()
        np.testing.assert_allclose(K.forward(r.angles[fits]), IK_P[fits], rtol=0, atol=TOL_MM)
        # from the home pose the seed's own branch is the one chosen
        assert (r.branch[fits] == 0).all()
        np.testing.assert_allclose(r.angles[fits], IK_Q[fits], rtol=0, atol=1e-9)
        assert not r.clamped.any()

        assert not r.ok[~fits].any()
        assert (r.status[~fits] == kin.JOINT_LIMIT).all()
        for reason in r.reasons[~fits]:
            assert isinstance(reason, leg.JointLimit)
            lo, hi = reason.limit_rad
            assert not lo - 1e-9 <= reason.needed_rad <= hi + 1e-9
            assert abs(reason.needed_rad) > HALF


def test_writing_grid_beyond_servo_range_has_no_branch_within_limits():
    over = IK_SERVO3 > 180.0
    cand, exists = K.solutions(IK_P[over])
    assert exists[:, :2].all()  # reachable: the geometry is not the problem
    assert not (exists & K.within_limits(cand)).any()
    # and with the limits lifted they all solve exactly
    r = K.inverse(IK_P[over], limits=False, envelope=False)
    assert r.ok.all()
    np.testing.assert_allclose(K.forward(r.angles), IK_P[over], rtol=0, atol=TOL_MM)
    for p in IK_P[over]:
        with pytest.raises(leg.IKError) as e:
            K.inverse_one(*p)
        assert isinstance(e.value.failure, leg.JointLimit)
