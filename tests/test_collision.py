"""Collisions as capsules (leg.collision) and the leg node's decisions (leg.node.LegDecider),
without the bus: constructed capsules with hand-computed distances, then the default robot's
legs fed hand-built FootTargets messages."""

from __future__ import annotations

import math

import numpy as np
import pytest

from leg.collision import PART_NAMES, Capsules, box_clearance, describe_pair, leg_capsules, leg_clearances
from leg.node import LegDecider
from core import messages as m
from gait.robot import Mount, Robot

# --- constructed capsules -----------------------------------------------------------------------


def caps(*legs, radius=4.0, base_radius=10.0, names=None) -> Capsules:
    """Capsules of legs given as (upper link, forearm, base) segments, each ((x, y, z), (x, y, z))."""
    segs = np.array([[np.array(s, dtype=float) for s in leg] for leg in legs])
    radii = np.array([[radius, radius, base_radius] for _ in legs])
    return Capsules(tuple(names or [f"l{i}" for i in range(len(legs))]), segs, radii)


# Leg A: upper link along x at the origin, forearm straight down from its end, base far below.
LEG_A = (((0, 0, 0), (100, 0, 0)), ((100, 0, 0), (100, 0, -50)), ((0, 0, -30), (0, 0, -20)))


def leg_b(z: float):
    """Leg B: upper link across A's upper link (along y, at x = 50) at height z, forearm down
    from its end at y = 20, base far away at x = 300."""
    return (((50, -20, z), (50, 20, z)), ((50, 20, z), (50, 20, z - 50)), ((300, 0, -30), (300, 0, 30)))


def test_crossing_links_apart_have_the_hand_computed_clearance():
    # the links cross 10 mm apart (segment to segment): surfaces 10 - 4 - 4 = 2 mm apart
    c = caps(LEG_A, leg_b(10.0), names=("a", "b"))
    d, which = leg_clearances(c)
    assert d[0, 1] == pytest.approx(2.0, abs=1e-9)
    assert describe_pair(c, which[0, 1]) == "a upper link / b upper link"
    assert d[0, 1] > 0  # apart: no collision


def test_crossing_links_that_overlap_have_negative_clearance():
    # 6 mm between the segments: the 4 mm capsules overlap by 2 mm
    c = caps(LEG_A, leg_b(6.0), names=("a", "b"))
    d, which = leg_clearances(c)
    assert d[0, 1] == pytest.approx(-2.0, abs=1e-9)
    assert describe_pair(c, which[0, 1]) == "a upper link / b upper link"
    # the segments touch: -8 mm (both radii)
    d0, _ = leg_clearances(caps(LEG_A, leg_b(0.0)))
    assert d0[0, 1] == pytest.approx(-8.0, abs=1e-9)


def test_a_link_against_another_legs_base():
    # A's forearm (x = 100, z -50..0) against B's base (vertical at x = 130, y = 0, z -40..-10,
    # r 10): 30 - 4 - 10 = 16 mm; A's upper link ends at (100, 0, 0), hypot(30, 10) from the base
    b = (((300, 0, 100), (300, 50, 100)), ((300, 50, 100), (300, 50, 60)), ((130, 0, -40), (130, 0, -10)))
    c = caps(LEG_A, b, names=("a", "b"))
    d, which = leg_clearances(c)
    assert d[0, 1] == pytest.approx(16.0, abs=1e-9)
    assert describe_pair(c, which[0, 1]) == "a forearm / b base"


def test_two_fixed_bases_that_overlap_are_not_a_collision():
    # the bases intersect (they are fixed: the description's business), the links are far apart
    a = (((0, 0, 0), (0, 100, 0)), ((0, 100, 0), (0, 100, -50)), ((0, 0, -30), (0, 0, 30)))
    b = (((5, 0, 0), (5, -100, 0)), ((5, -100, 0), (5, -100, -50)), ((5, 0, -30), (5, 0, 30)))
    c = caps(a, b, radius=1.0, base_radius=10.0)
    d, which = leg_clearances(c)
    # closest moving part: a's upper link starts at (0, 0, 0), inside b's base: 5 - 1 - 10 = -6;
    # never the base/base pair at -15
    assert d[0, 1] == pytest.approx(-6.0, abs=1e-9)
    assert "upper link" in describe_pair(c, which[0, 1])
    far_a = (((0, 50, 0), (0, 100, 0)), ((0, 100, 0), (0, 100, -50)), ((0, 0, -30), (0, 0, 30)))
    far_b = (((5, -50, 0), (5, -100, 0)), ((5, -100, 0), (5, -100, -50)), ((5, 0, -30), (5, 0, 30)))
    d2, _ = leg_clearances(caps(far_a, far_b, radius=1.0, base_radius=10.0))
    # a's upper link from (0, 50, 0) to b's base axis (x = 5, y = 0): sqrt(5^2 + 50^2) - 1 - 10
    assert d2[0, 1] == pytest.approx(math.hypot(5, 50) - 11.0, abs=1e-9)
    assert d2[0, 1] > 0


def test_clearance_matrix_is_symmetric_with_infinite_diagonal():
    third = (((0, 300, 0), (100, 300, 0)), ((100, 300, 0), (100, 300, -50)), ((0, 300, -30), (0, 300, -20)))
    c = caps(LEG_A, leg_b(10.0), third)
    d, which = leg_clearances(c)
    assert d.shape == (3, 3) and which.shape == (3, 3)
    assert np.array_equal(d, d.T)
    assert np.array_equal(which, which.T)
    assert np.all(np.isinf(np.diag(d))) and np.all(np.diag(d) > 0)
    assert np.all(np.diag(which) == -1)
    # leg 2 is 300 mm along y from A. Its upper link to A's upper link: 300 - 4 - 4; but A's
    # base (x = y = 0, z -30..-20, r 10) to leg 2's upper link (y = 300, z = 0) is closer:
    # hypot(300, 20) - 10 - 4
    assert d[0, 2] == pytest.approx(math.hypot(300, 20) - 14.0, abs=1e-9)
    # B's forearm (x = 50, y = 20, z -40..10) to leg 2's base (x = 0, y = 300, z -30..-20):
    # hypot(50, 280) - 4 - 10, nearer than to leg 2's upper link (280 - 8)
    assert d[1, 2] == pytest.approx(math.hypot(50, 280) - 14.0, abs=1e-9)


def test_leg_capsules_of_two_real_legs_mounted_close_collide_and_far_do_not(robot):
    k = robot.legs["fl"]
    q = k.inverse(robot.stance_foot_mm).angles
    # two legs side by side, both facing +x: 10 mm apart their links overlap
    close = [Mount(np.array([0.0, 0.0, 0.0]), 0.0), Mount(np.array([0.0, 6.0, 0.0]), 0.0)]
    c = leg_capsules(("a", "b"), [k, k], close, np.array([q, q]))
    d, which = leg_clearances(c)
    # the links are parallel copies 6 mm apart (4 mm radius each); the bases overlap but are fixed
    assert d[0, 1] == pytest.approx(6.0 - 2 * k.envelope.link_radius, abs=1e-9)
    assert d[0, 1] < 0
    far = [Mount(np.array([0.0, 0.0, 0.0]), 0.0), Mount(np.array([0.0, 200.0, 0.0]), 0.0)]
    d2, _ = leg_clearances(leg_capsules(("a", "b"), [k, k], far, np.array([q, q])))
    # a's base (axis x = y = 0, r 22) to b's shoulder at (a2, 200, a1 - a3): beyond everything else
    assert d2[0, 1] == pytest.approx(math.hypot(42.4, 200.0) - 22.0 - 4.0, abs=1e-6)
    assert d2[0, 1] > 100


def test_default_robot_standing_clearances_by_hand(robot):
    """Standing, the legs point sideways (mount yaw +-90 deg); each leg's nearest moving part
    to another leg's base is that leg's shoulder: a2 = 42.4 mm out from its base axis, at
    z = a1 - a3 = 30.34 mm, inside the base capsule's height (-30..39.45 mm, radius 22)."""
    q = [robot.legs[n].inverse(robot.stance_foot_mm).angles for n in m.LEGS]
    c = leg_capsules(m.LEGS, [robot.legs[n] for n in m.LEGS], [robot.mounts[n] for n in m.LEGS], q)
    shoulder = {n: robot.mounts[n].to_body([42.4, 0.0, 30.34]) for n in m.LEGS}
    assert shoulder["fr"] == pytest.approx([80.0, -92.4, 30.34])
    d, which = leg_clearances(c)
    assert np.array_equal(d, d.T) and np.all(np.isinf(np.diag(d)))

    def base_to_shoulder(a, b):  # a's base axis (vertical through its mount) to b's shoulder
        return math.hypot(*(shoulder[b][:2] - robot.mounts[a].xyz[:2])) - 22.0 - 4.0

    i = {n: j for j, n in enumerate(m.LEGS)}
    assert d[i["fl"], i["fr"]] == pytest.approx(base_to_shoulder("fl", "fr"), abs=1e-6)
    assert d[i["fl"], i["fr"]] == pytest.approx(142.4 - 26.0, abs=1e-6)
    assert d[i["fl"], i["rl"]] == pytest.approx(math.hypot(160.0, 42.4) - 26.0, abs=1e-6)
    assert d[i["fl"], i["rr"]] == pytest.approx(math.hypot(160.0, 142.4) - 26.0, abs=1e-6)
    assert d[i["rl"], i["rr"]] == pytest.approx(116.4, abs=1e-6)
    assert d[i["fr"], i["rl"]] == pytest.approx(d[i["fl"], i["rr"]], abs=1e-9)
    assert "base" in describe_pair(c, which[i["fl"], i["fr"]])


# --- the body box ---------------------------------------------------------------------------------


def one_leg(upper, forearm, radius=1.0) -> Capsules:
    return caps((upper, forearm, ((0, 0, 0), (0, 0, 0))), radius=radius, base_radius=0.0)


def test_box_clearance_link_inside_the_box():
    lo, hi = (-10, -10, -10), (10, 10, 10)
    # the upper link crosses the centre (10 mm from every face), the forearm is far outside
    c = one_leg(((-5, 0, 0), (5, 0, 0)), ((5, 0, 0), (60, 0, 0)))
    assert box_clearance(c, lo, hi)[0] == pytest.approx(-10.0 - 1.0, abs=1e-9)
    # a link just inside one face: 2 mm deep plus the radius
    c2 = one_leg(((8, -3, 0), (8, 3, 0)), ((8, 3, 0), (8, 40, 0)))
    assert box_clearance(c2, lo, hi)[0] == pytest.approx(-2.0 - 1.0, abs=1e-9)


def test_box_clearance_link_outside_the_box():
    lo, hi = (-10, -10, -10), (10, 10, 10)
    # nearest point (13, 14, 0): 3 mm beyond x = 10 and 4 beyond y = 10 -> 5 mm, minus the radius
    c = one_leg(((13, 14, 0), (13, 40, 0)), ((13, 40, 0), (50, 40, 0)))
    assert box_clearance(c, lo, hi)[0] == pytest.approx(5.0 - 1.0, abs=1e-9)
    # a link whose surface touches a face: 4 mm from x = 10 with a 4 mm radius
    c2 = one_leg(((14, -5, 0), (14, 5, 0)), ((14, 5, 0), (30, 5, 0)), radius=4.0)
    assert box_clearance(c2, lo, hi)[0] == pytest.approx(0.0, abs=1e-9)


def test_box_clearance_per_leg_and_default_robot(robot):
    lo, hi = (-10, -10, -10), (10, 10, 10)
    inside = (((-5, 0, 0), (5, 0, 0)), ((5, 0, 0), (60, 0, 0)), ((0, 0, 0), (0, 0, 0)))
    outside = (((13, 14, 0), (13, 40, 0)), ((13, 40, 0), (50, 40, 0)), ((0, 0, 0), (0, 0, 0)))
    b = box_clearance(caps(inside, outside, radius=1.0, base_radius=0.0), lo, hi)
    assert b == pytest.approx([-11.0, 4.0], abs=1e-9)
    # standing robot: each shoulder is 42.4 mm beside the body box (|y| = 50) at z = 30.34
    # (inside the box's 5..35 mm), less the 4 mm link radius
    q = [robot.legs[n].inverse(robot.stance_foot_mm).angles for n in m.LEGS]
    c = leg_capsules(m.LEGS, [robot.legs[n] for n in m.LEGS], [robot.mounts[n] for n in m.LEGS], q)
    assert box_clearance(c, robot.body.box_lo, robot.body.box_hi) == pytest.approx([38.4] * 4, abs=1e-6)


# --- the leg node's decisions ----------------------------------------------------------------------


@pytest.fixture
def deciders(robot):
    LegDecider._shared.clear()
    return {n: LegDecider(robot, n) for n in m.LEGS}


def stance(robot, **feet):
    out = {n: robot.stance_foot_mm for n in m.LEGS}
    out.update(feet)
    return out


def q_of(robot, leg, foot, current=None):
    r = robot.legs[leg].inverse(np.asarray(foot, dtype=float), current=current)
    assert r.ok and not r.clamped, f"{leg}: {foot} should be a plain reachable foot"
    return np.asarray(r.angles, dtype=float)


def decide_all(deciders, msg):
    return {n: d.decide(msg) for n, d in deciders.items()}


def fl_foot_into_rl(robot) -> np.ndarray:
    """A foot for fl on rl's standing upper link: the body-frame point 30% of the way along
    it (from rl's shoulder), in fl's base frame."""
    k = robot.legs["rl"]
    pts = robot.mounts["rl"].to_body(k.points(k.inverse(robot.stance_foot_mm).angles))
    body = pts[0] + 0.3 * (pts[1] - pts[0])
    assert body[0] == pytest.approx(-80.0) and 95 < body[1] < 110  # beside the body, at rl
    foot = robot.mounts["fl"].to_leg(body)
    r = robot.legs["fl"].inverse(foot)
    assert r.ok and not r.clamped, "fl must reach the point, or the test proves nothing"
    return foot


def test_decider_rejects_an_unknown_leg(robot):
    with pytest.raises(ValueError):
        LegDecider(robot, "xx")


def test_neutral_stance_every_leg_ok(robot, deciders, make_targets):
    out = decide_all(deciders, make_targets(stance(robot), seq=0))
    for n, (state, q) in out.items():
        assert state.status == "ok", state.reason
        assert state.leg == n and state.targets_seq == 0 and state.reason == ""
        assert state.foot_mm == pytest.approx(tuple(robot.stance_foot_mm))
        assert q is not None
        np.testing.assert_allclose(q, q_of(robot, n, robot.stance_foot_mm), atol=1e-9)
        np.testing.assert_allclose(state.joint_rad, q, atol=1e-12)
        # the joint angles put the foot where it was asked
        np.testing.assert_allclose(robot.legs[n].forward(q), robot.stance_foot_mm, atol=1e-6)


def test_fl_reaching_into_rl_both_refuse_and_hold(robot, deciders, make_targets):
    moved = np.array([95.0, 5.0, -68.0])  # a safe first move, so "last safe pose" is not the start
    first = decide_all(deciders, make_targets(stance(robot, fl=moved), seq=0))
    assert all(s.status == "ok" for s, _ in first.values())
    q_fl_safe = q_of(robot, "fl", moved)
    q_rl_safe = q_of(robot, "rl", robot.stance_foot_mm)

    foot = fl_foot_into_rl(robot)
    # rl steps a little too, so that its refused pose differs from its held one
    rl_foot = np.array([92.0, -3.0, -69.0])
    bad = make_targets(stance(robot, fl=foot, rl=rl_foot), seq=1)
    out = decide_all(deciders, bad)
    for n in ("fl", "rl"):
        state, q = out[n]
        assert state.status == "collision", (n, state.status, state.reason)
        assert q is None, f"{n} must hold"
        assert "fl" in state.reason and "rl" in state.reason, state.reason
        assert state.targets_seq == 1
        assert state.foot_mm == pytest.approx(tuple(getattr(bad.feet, n)))
    np.testing.assert_allclose(out["fl"][0].joint_rad, q_fl_safe, atol=1e-9)
    np.testing.assert_allclose(out["rl"][0].joint_rad, q_rl_safe, atol=1e-9)
    for n in ("fr", "rr"):
        assert out[n][0].status == "ok" and out[n][1] is not None
    # every decider's model keeps the last safe pose of the refusing legs
    for n, d in deciders.items():
        np.testing.assert_allclose(d.q["fl"], q_fl_safe, atol=1e-9, err_msg=f"decider {n}, model of fl")
        np.testing.assert_allclose(d.q["rl"], q_rl_safe, atol=1e-9, err_msg=f"decider {n}, model of rl")

    # the same bad message again: still refused (no state leaks from the first refusal)
    again = decide_all(deciders, make_targets(stance(robot, fl=foot, rl=rl_foot), seq=2))
    assert again["fl"][0].status == again["rl"][0].status == "collision"

    # the next safe message is accepted again
    nxt = decide_all(deciders, make_targets(stance(robot), seq=3))
    for n, (state, q) in nxt.items():
        assert state.status == "ok", (n, state.reason)
        assert q is not None
    np.testing.assert_allclose(nxt["fl"][1], q_of(robot, "fl", robot.stance_foot_mm), atol=1e-9)


def test_collision_verdict_is_the_same_in_a_separate_process(robot, make_targets):
    """A leg node in its own process has its own robot: it must reach the same verdicts."""
    LegDecider._shared.clear()
    other = Robot.load()
    foot = fl_foot_into_rl(robot)
    msg = make_targets(stance(robot, fl=foot), seq=5)
    for leg in ("fl", "rl", "fr"):
        LegDecider._shared.clear()
        a, qa = LegDecider(robot, leg).decide(msg)
        LegDecider._shared.clear()
        b, qb = LegDecider(other, leg).decide(msg)
        assert (a.status, a.reason) == (b.status, b.reason)
        assert (qa is None) == (qb is None)
    # alone (no shared verdicts), rl still sees fl coming
    LegDecider._shared.clear()
    st, q = LegDecider(other, "rl").decide(msg)
    assert st.status == "collision" and q is None and "fl" in st.reason


def test_fl_into_the_body(robot, deciders, make_targets):
    # t1 = 90 deg: fl's links run back along the body's side (y = 50) at the height of the box
    foot = np.array([0.0, 130.0, -40.0])
    assert robot.legs["fl"].inverse(foot).ok
    out = decide_all(deciders, make_targets(stance(robot, fl=foot), seq=0))
    state, q = out["fl"]
    assert state.status == "collision" and q is None
    assert "body" in state.reason and "fl" in state.reason
    np.testing.assert_allclose(deciders["fl"].q["fl"], q_of(robot, "fl", robot.stance_foot_mm), atol=1e-9)
    assert all(out[n][0].status == "ok" for n in ("fr", "rl", "rr"))


def test_unreachable_foot_holds_with_the_ik_reason(robot, deciders, make_targets):
    decide_all(deciders, make_targets(stance(robot), seq=0))
    q_before = deciders["fl"].q["fl"].copy()
    far = np.array([300.0, 0.0, -70.0])
    out = decide_all(deciders, make_targets(stance(robot, fl=far), seq=1))
    state, q = out["fl"]
    assert state.status == "unreachable"
    assert q is None
    ik = robot.legs["fl"].inverse(far, current=q_before)
    assert not ik.ok
    assert state.reason == str(ik.reasons.item())
    assert "out of reach" in state.reason
    np.testing.assert_allclose(state.joint_rad, q_before, atol=1e-12)
    for n, d in deciders.items():
        np.testing.assert_allclose(d.q["fl"], q_before, atol=1e-12)
    assert all(out[n][0].status == "ok" for n in ("fr", "rl", "rr"))
    # a joint-limit refusal is "unreachable" too, with its own reason
    beyond = np.array([0.0, 110.0, 0.0])
    st2, q2 = deciders["fl"].decide(make_targets(stance(robot, fl=beyond), seq=2))
    assert st2.status == "unreachable" and q2 is None
    assert st2.reason == str(robot.legs["fl"].inverse(beyond, current=q_before).reasons.item())


def test_nan_foot_is_invalid(robot, deciders, make_targets):
    decide_all(deciders, make_targets(stance(robot), seq=0))
    q_before = deciders["rr"].q["rr"].copy()
    out = decide_all(deciders, make_targets(stance(robot, rr=(math.nan, 0.0, -70.0)), seq=1))
    state, q = out["rr"]
    assert state.status == "invalid" and q is None
    assert state.reason
    np.testing.assert_allclose(state.joint_rad, q_before, atol=1e-12)
    assert all(out[n][0].status == "ok" for n in ("fl", "fr", "rl"))
    inf = decide_all(deciders, make_targets(stance(robot, fl=(90.0, math.inf, -70.0)), seq=2))
    assert inf["fl"][0].status == "invalid" and inf["fl"][1] is None
    # and back to normal
    assert all(s.status == "ok" for s, _ in decide_all(deciders, make_targets(stance(robot), seq=3)).values())


def test_clamped_foot_is_accepted_on_the_floor(robot, deciders, make_targets):
    below = np.array([90.0, 0.0, -75.0])  # under the envelope's floor (z = -72): moved up onto it
    out = decide_all(deciders, make_targets(stance(robot, fl=below), seq=0))
    state, q = out["fl"]
    assert state.status == "clamped"
    assert q is not None and "clamped" in state.reason
    np.testing.assert_allclose(robot.legs["fl"].forward(q), [90.0, 0.0, -72.0], atol=1e-6)
    np.testing.assert_allclose(deciders["rl"].q["fl"], q, atol=1e-12)


def model_clearances(robot, decider):
    L = m.LEGS
    c = leg_capsules(L, [robot.legs[n] for n in L], [robot.mounts[n] for n in L], [decider.q[n] for n in L])
    return leg_clearances(c)[0], box_clearance(c, robot.body.box_lo, robot.body.box_hi)


def test_a_move_into_a_refused_legs_held_pose_is_refused(robot, deciders, make_targets):
    """fl is refused (its new pose would hit the body), so it holds its standing pose. In the
    same message rl reaches forward into exactly where fl stands (clear of fl's refused pose).
    rl must be refused too: the legs' poses after the tick must never overlap."""
    fl_into_body = np.array([0.0, 60.0, -70.0])
    rl_forward = np.array([45.0, -165.0, 30.0])
    for leg, foot in (("fl", fl_into_body), ("rl", rl_forward)):
        r = robot.legs[leg].inverse(foot)
        assert r.ok and not r.clamped
    # rl's move alone, against fl standing: a collision of the two
    LegDecider._shared.clear()
    alone = LegDecider(robot, "rl").decide(make_targets(stance(robot, rl=rl_forward), seq=0))[0]
    assert alone.status == "collision" and "fl" in alone.reason and "rl" in alone.reason

    LegDecider._shared.clear()
    out = decide_all(deciders, make_targets(stance(robot, fl=fl_into_body, rl=rl_forward), seq=0))
    assert out["fl"][0].status == "collision" and "body" in out["fl"][0].reason
    np.testing.assert_allclose(deciders["rl"].q["fl"], q_of(robot, "fl", robot.stance_foot_mm), atol=1e-9)
    between, body = model_clearances(robot, deciders["rl"])
    assert between.min() >= deciders["rl"].clearance, (
        f"after the tick the legs' poses overlap ({between.min():.1f} mm): rl was {out['rl'][0].status!r}")
    assert out["rl"][0].status == "collision", "rl moved into fl's held pose"
    assert out["rl"][1] is None


def test_the_model_stays_collision_free_over_random_targets(robot, deciders, make_targets):
    """Whatever the targets, the poses the deciders accept never overlap or hit the body.
    The feet are drawn between each leg and its neighbour on the same side (fl and rl
    reach toward each other, fr and rr too), where collisions happen."""
    rng = np.random.default_rng(0)
    toward = {"fl": 1.0, "rl": -1.0, "fr": -1.0, "rr": 1.0}  # leg-frame y toward the neighbour
    clearance = deciders["fl"].clearance
    seen = set()
    for seq in range(300):
        feet = {n: np.array([rng.uniform(0, 90), toward[n] * rng.uniform(0, 170), rng.uniform(-70, 40)]) for n in m.LEGS}
        out = decide_all(deciders, make_targets(feet, seq=seq))
        seen |= {s.status for s, _ in out.values()}
        for d in deciders.values():
            for leg in m.LEGS:
                np.testing.assert_array_equal(d.q[leg], deciders["fl"].q[leg])  # one model for all
        between, body = model_clearances(robot, deciders["fl"])
        assert between.min() >= clearance - 1e-9, (
            f"tick {seq}: accepted poses {between.min():.1f} mm apart; verdicts "
            + str({n: (s.status, s.reason) for n, (s, _) in out.items()}))
        assert body.min() >= clearance - 1e-9, seq
    assert {"ok", "collision", "unreachable"} <= seen  # the draw exercised the checks


# --- the scalar fast paths of a leg node's tick, against the batch functions -------------------------


def test_segment_distance_one_equals_the_batch():
    from leg.capsules import segment_distance, segment_distance_one

    rng = np.random.default_rng(5)
    p = rng.normal(size=(4000, 4, 3)) * 50
    p[:300, 1] = p[:300, 0]  # p a point
    p[300:600, 3] = p[300:600, 2]  # q a point
    p[600:700, 1], p[600:700, 3] = p[600:700, 0], p[600:700, 2]  # both points
    p[700:900, 2:] = p[700:900, :2] + np.array([1.0, 2.0, 3.0])  # parallel
    p[900:1000, 2:] = p[900:1000, :2]  # the same segment
    batch = segment_distance(p[:, 0], p[:, 1], p[:, 2], p[:, 3])
    one = [segment_distance_one(*map(tuple, x)) for x in p]
    np.testing.assert_allclose(one, batch, rtol=0, atol=1e-9)


def random_poses(robot, n, seed):
    """Joint angles of all four legs (n, 4, 3) within the limits, half of them near the stance."""
    rng = np.random.default_rng(seed)
    k = robot.legs["fl"]
    q = rng.uniform(k.lo, k.hi, (n, 4, 3))
    stand = np.array([robot.legs[x].inverse(robot.stance_foot_mm).angles for x in m.LEGS])
    q[: n // 2] = stand + rng.normal(size=(n // 2, 4, 3)) * 0.4
    return q


def test_scalar_capsules_and_clearances_equal_the_batch(robot):
    from leg.collision import LegShape, box_clearance_one, pair_clearance_one

    shapes = [LegShape.of(x, robot.legs[x], robot.mounts[x]) for x in m.LEGS]
    lo, hi = tuple(robot.body.box_lo.tolist()), tuple(robot.body.box_hi.tolist())
    close = 0
    for q in random_poses(robot, 400, 7):
        c = leg_capsules(m.LEGS, [robot.legs[x] for x in m.LEGS], [robot.mounts[x] for x in m.LEGS], q)
        one = [s.capsules(qi) for s, qi in zip(shapes, q)]
        for i, (segs, radii, (blo, bhi), links) in enumerate(one):
            np.testing.assert_allclose(np.array(segs), c.segments[i], rtol=0, atol=1e-9)
            assert radii == tuple(c.radii[i])
            pts = c.segments[i].reshape(-1, 3)
            assert np.all(pts - c.radii[i].repeat(2)[:, None] >= np.array(blo) - 1e-9)
            assert np.all(pts + c.radii[i].repeat(2)[:, None] <= np.array(bhi) + 1e-9)
            for seg, (llo, lhi) in zip(c.segments[i, :2], links):  # each moving link's own box
                np.testing.assert_allclose(llo, seg.min(axis=0), rtol=0, atol=1e-9)
                np.testing.assert_allclose(lhi, seg.max(axis=0), rtol=0, atol=1e-9)
        body = box_clearance(c, robot.body.box_lo, robot.body.box_hi)
        between, which = leg_clearances(c)
        for i in range(4):
            assert box_clearance_one(one[i], lo, hi) == pytest.approx(body[i], abs=1e-9)
            bound = box_clearance_one(one[i], lo, hi, enough=5.0)
            assert bound == pytest.approx(body[i], abs=1e-9) if body[i] < 5.0 else bound >= 5.0
            for j in range(i + 1, 4):
                d, pa, pb = pair_clearance_one(one[i], one[j])
                assert d == pytest.approx(between[i, j], abs=1e-9)
                # the same closest parts, but for a tie to rounding (a link and the next one,
                # closest at the joint they share: both are equally close)
                assert same_parts(describe_pair(c, which[i, j]), f"{m.LEGS[i]} {PART_NAMES[pa]} / {m.LEGS[j]} {PART_NAMES[pb]}"), \
                    (describe_pair(c, which[i, j]), pa, pb)
                d5, _, _ = pair_clearance_one(one[i], one[j], enough=5.0)
                assert d5 == pytest.approx(between[i, j], abs=1e-9) if between[i, j] < 5.0 else d5 >= 5.0
                close += between[i, j] < 5.0
    assert close > 0  # some pairs came close enough to be measured exactly


def same_parts(a: str, b: str) -> bool:
    """Two namings of the closest parts of a leg pair agree, or differ only where a link and
    the next one meet (upper link / forearm: their shared elbow is the closest point)."""
    norm = lambda t: t.replace("forearm", "link").replace("upper link", "link")  # noqa: E731
    return a == b or norm(a) == norm(b)


def batch_verdicts(robot, clearance, feet, current, held):
    """The leg node's verdicts as they were computed before the scalar path: the batch IK, the
    batch capsules and clearances, refusals held until no verdict changes (the reference)."""
    solved = robot.solve_feet(feet, current)
    verdict = {n: (s.status, s.reason) for n, s in zip(m.LEGS, solved)}
    poses = np.array([s.angles if s.ok else held[i] for i, s in enumerate(solved)])
    for _ in range(4):
        c = leg_capsules(m.LEGS, [robot.legs[n] for n in m.LEGS], [robot.mounts[n] for n in m.LEGS], poses)
        body = box_clearance(c, robot.body.box_lo, robot.body.box_hi) - clearance
        between, which = leg_clearances(c)
        changed = False
        for i, n in enumerate(m.LEGS):
            if verdict[n][0] not in ("ok", "clamped"):
                continue
            if body[i] < 0:
                verdict[n] = ("collision", f"{n} would hit the body ({-body[i]:.1f} mm inside the clearance)")
                changed = True
                continue
            j = int(np.argmin(between[i]))
            if between[i, j] < clearance:
                verdict[n] = ("collision", f"{describe_pair(c, which[i, j])} would come {between[i, j]:.1f} mm apart "
                                           f"(at least {clearance:g} mm)")
                changed = True
        for i, n in enumerate(m.LEGS):
            if verdict[n][0] not in ("ok", "clamped"):
                poses[i] = held[i]
        if not changed:
            break
    return verdict, poses


def test_the_deciders_verdicts_equal_the_batch_reference(robot, make_targets):
    """Every verdict, reason and accepted pose of `LegDecider` (scalar) is the batch one, over
    random feet that reach into each other, out of reach, under the floor and into the body."""
    d = LegDecider(robot, "fl")
    rng = np.random.default_rng(11)
    toward = {"fl": 1.0, "rl": -1.0, "fr": -1.0, "rr": 1.0}
    seen = set()
    for seq in range(600):
        kind = seq % 3
        if kind == 0:
            feet = {n: np.array([rng.uniform(0, 90), toward[n] * rng.uniform(0, 170), rng.uniform(-80, 40)]) for n in m.LEGS}
        elif kind == 1:
            feet = {n: robot.stance_foot_mm + rng.normal(size=3) * 15 for n in m.LEGS}
        else:
            feet = {n: rng.uniform([-150, -150, -100], [150, 150, 100]) for n in m.LEGS}
        msg = make_targets(feet, seq=seq)
        held = np.array([d.q[n] for n in m.LEGS])
        want, poses = batch_verdicts(robot, d.clearance, np.array([getattr(msg.feet, n) for n in m.LEGS]), held, held)
        got = dict(zip(m.LEGS, d.decide_legs(msg, m.LEGS)))
        for i, n in enumerate(m.LEGS):
            state, q = got[n]
            assert state.status == want[n][0] and same_parts(state.reason, want[n][1]), (seq, n, state.reason, want[n][1])
            np.testing.assert_allclose(d.q[n], poses[i], rtol=0, atol=1e-12)
            assert (q is None) == (want[n][0] not in ("ok", "clamped"))
            seen.add(state.status)
    assert {"ok", "clamped", "unreachable", "collision"} <= seen
