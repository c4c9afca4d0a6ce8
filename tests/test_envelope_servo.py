"""Servo mapping, joint limits, the robot description's effect on them, and the protection
envelope (floor, keep-out boxes, the links against the leg's own base) of the `leg` package."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import leg
from leg import kinematics as kin
from leg.capsules import segment_distance
from core.spec import DescriptionError

SEED_REF = Path(__file__).resolve().parent / "data" / "seed_reference"
HALF = math.pi / 2
TOL_MM = 1e-9

K = leg.LegKinematics()  # the seed arm of the default robot description

PROP = settings(max_examples=200, deadline=None)


# --- a robot description written by the test ------------------------------------------------


def seed_robot() -> dict:
    """The seed arm as a robot description (the values of docs/seed.md), as a dict."""
    joint = {"direction": 1, "offset_deg": 90.0, "servo_min_deg": 0.0, "servo_max_deg": 180.0,
             "pulse_min_us": 500.0, "pulse_max_us": 2500.0}
    return {
        "name": "test-arm",
        "leg": {
            "a1_mm": 39.45, "a2_mm": 42.40, "a3_mm": 9.11, "a4_mm": 43.05, "a5_mm": 86.0,
            "chain": [
                ["rot_z", "t1"], ["trans_z", "a1"], ["rot_y", 90],
                ["trans_z", "a2"], ["rot_y", 90], ["trans_z", "a3"],
                ["rot_y", "t2 - 90"], ["trans_z", "a4"],
                ["rot_y", "t3"], ["trans_z", "a5"],
            ],
            "home_deg": [0.0, 10.0, 70.0],
            "rated_speed_deg_s": 600.0,
            "joints": [dict(joint, name=n, servo_pin=p) for n, p in (("t1", 5), ("t2", 6), ("t3", 3))],
            "envelope": {
                "floor_z_mm": -72.0,
                "floor_action": "clamp",
                "link_radius_mm": 4.0,
                "base_capsule": {"p0_mm": [0.0, 0.0, -30.0], "p1_mm": [0.0, 0.0, 39.45], "radius_mm": 22.0},
                "keep_out": [{"name": "rear support", "min_mm": [-120.0, -40.0, -80.0],
                              "max_mm": [-51.0, 40.0, 10.0], "action": "reject"}],
            },
            "calibration": {"file": "calibration/test-arm.toml"},
        },
    }


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(v)


def _is_table_array(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def to_toml(d: dict, prefix: str = "") -> str:
    """Enough of a TOML writer for robot descriptions: scalars, inline lists, tables,
    arrays of tables."""
    lines = []
    for k, v in d.items():
        if not isinstance(v, dict) and not _is_table_array(v):
            lines.append(f"{k} = {_value(v)}")
    for k, v in d.items():
        name = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            lines.append(f"\n[{name}]")
            lines.append(to_toml(v, name))
        elif _is_table_array(v):
            for item in v:
                lines.append(f"\n[[{name}]]")
                lines.append(to_toml(item, name))
    return "\n".join(lines)


def write_robot(tmp_path: Path, robot: dict, trims: dict | None = None) -> Path:
    path = tmp_path / "robot.toml"
    path.write_text(to_toml(robot) + "\n")
    if trims is not None:
        cal = tmp_path / "calibration" / "test-arm.toml"
        cal.parent.mkdir(exist_ok=True)
        cal.write_text("trim_deg = " + _value(trims) + "\n")
    return path


def test_written_seed_description_is_the_default_leg(tmp_path):
    k = leg.LegKinematics.from_file(write_robot(tmp_path, seed_robot()))
    assert k.name == "test-arm"
    rng = np.random.default_rng(0)
    q = rng.uniform(-math.pi, math.pi, (200, 3))
    np.testing.assert_allclose(k.forward(q), K.forward(q), rtol=0, atol=1e-9)
    np.testing.assert_allclose(k.lo, K.lo, rtol=0, atol=0)
    np.testing.assert_allclose(k.hi, K.hi, rtol=0, atol=0)
    np.testing.assert_allclose(k.servo_deg(q), K.servo_deg(q), rtol=0, atol=1e-12)
    np.testing.assert_allclose(k.home, np.radians([0.0, 10.0, 70.0]), rtol=0, atol=1e-15)


# --- servo mapping of the seed --------------------------------------------------------------------


def test_seed_servo_mapping_points():
    np.testing.assert_allclose(K.servo_deg([HALF, 0.0, 0.0]), [180.0, 90.0, 90.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(K.servo_deg([-HALF, HALF, -HALF]), [0.0, 180.0, 0.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(K.servo_deg(np.radians([10.0, -20.0, 30.0])), [100.0, 70.0, 120.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(K.pulse_us([0.0, 0.0, 0.0]), [1500.0] * 3, rtol=0, atol=1e-9)
    np.testing.assert_allclose(K.pulse_us([-HALF, 0.0, HALF]), [500.0, 1500.0, 2500.0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(K.servos.pulse_us([0.0, 90.0, 180.0]), [500.0, 1500.0, 2500.0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(K.servos.pulse_us([45.0, 135.0, 18.0]), [1000.0, 2000.0, 700.0], rtol=0, atol=1e-9)


def test_seed_servo_commands_match_ik_ref():
    with open(SEED_REF / "ik_ref.csv", newline="") as f:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    q = np.array([[r["t1_rad"], r["t2_rad"], r["t3_rad"]] for r in rows])
    servo = np.array([[r["servo1"], r["servo2"], r["servo3"]] for r in rows])
    np.testing.assert_allclose(K.servo_deg(q), servo, rtol=0, atol=1e-6)


def test_pulse_outside_the_servo_range_raises():
    for s in ([181.0, 90.0, 90.0], [90.0, -1.0, 90.0], [90.0, 90.0, 270.0]):
        with pytest.raises(ValueError):
            K.servos.pulse_us(s)
    with pytest.raises(ValueError):
        K.pulse_us([0.0, 0.0, 1.7])  # 97.4 degrees of t3: past the servo's end


servo_cmd = st.floats(0.0, 180.0, allow_nan=False)
joint = st.floats(-2 * math.pi, 2 * math.pi, allow_nan=False)


@PROP
@given(st.tuples(servo_cmd, servo_cmd, servo_cmd))
def test_pulse_is_linear_over_the_servo_range(s):
    np.testing.assert_allclose(K.servos.pulse_us(s), 500.0 + np.array(s) * 2000.0 / 180.0, rtol=0, atol=1e-9)


@PROP
@given(st.tuples(joint, joint, joint), st.tuples(servo_cmd, servo_cmd, servo_cmd))
def test_joint_rad_inverts_servo_deg(q, s):
    np.testing.assert_allclose(K.servos.joint_rad(K.servo_deg(q)), q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(K.servo_deg(K.servos.joint_rad(s)), s, rtol=0, atol=1e-9)
    np.testing.assert_allclose(K.servo_deg(q), np.degrees(q) + 90.0, rtol=0, atol=1e-9)


def test_servo_mapping_batches():
    q = np.random.default_rng(1).uniform(-HALF, HALF, (4, 5, 3))
    s = K.servo_deg(q)
    assert s.shape == (4, 5, 3)
    np.testing.assert_allclose(K.servos.joint_rad(s), q, rtol=0, atol=1e-12)
    assert K.pulse_us(q).shape == (4, 5, 3)


def test_command_one_equals_servo_deg_then_pulse_us():
    from gait.robot import Robot

    rng = np.random.default_rng(4)
    for k in [K, *Robot.load().legs.values()]:  # the seed, and the robot's calibrated legs
        for q in rng.uniform(k.lo, k.hi, (300, 3)):
            servo, pulse = k.servos.command_one(q)
            assert servo == tuple(k.servo_deg(q).tolist()) and pulse == tuple(k.pulse_us(q).tolist())
    with pytest.raises(ValueError, match="outside the servo range"):
        K.servos.command_one([HALF + 0.1, 0.0, 0.0])


def test_seed_joint_limits_follow_from_the_servo_range():
    np.testing.assert_allclose(K.lo, [-HALF] * 3, rtol=0, atol=1e-12)
    np.testing.assert_allclose(K.hi, [HALF] * 3, rtol=0, atol=1e-12)
    lo, hi = K.servos.limits_rad
    np.testing.assert_allclose(lo, K.lo, rtol=0, atol=0)
    np.testing.assert_allclose(hi, K.hi, rtol=0, atol=0)
    np.testing.assert_allclose(K.servo_deg(K.lo), [0.0] * 3, rtol=0, atol=1e-9)
    np.testing.assert_allclose(K.servo_deg(K.hi), [180.0] * 3, rtol=0, atol=1e-9)
    assert K.within_limits([HALF, -HALF, 0.0])
    assert not K.within_limits([0.0, 0.0, HALF + 1e-6])
    assert K.within_limits(np.array([[0.0, 0.0, 0.0], [0.0, -1.6, 0.0]])).tolist() == [True, False]


# --- the description changes the mapping and the limits ---------------------------------------


def test_direction_offset_narrowed_limit_and_trim(tmp_path):
    robot = seed_robot()
    j1, j2, j3 = robot["leg"]["joints"]
    j2["direction"] = -1
    j2["offset_deg"] = 100.0
    j3["limit_max_deg"] = 45.0
    j3["pulse_min_us"], j3["pulse_max_us"] = 600.0, 2400.0
    robot["leg"]["home_deg"] = [0.0, 10.0, 40.0]
    k = leg.LegKinematics.from_file(write_robot(tmp_path, robot, trims={"t1": 2.5, "t2": 1.0}))

    # servo_deg = direction * joint_deg + offset_deg + trim_deg
    q = np.radians([10.0, 20.0, 30.0])
    np.testing.assert_allclose(k.servo_deg(q), [10.0 + 92.5, -20.0 + 101.0, 30.0 + 90.0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(k.servo_deg([0.0, 0.0, 0.0]), [92.5, 101.0, 90.0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(k.servos.joint_rad(k.servo_deg(q)), q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(k.servos.pulse_us([90.0, 90.0, 90.0]), [1500.0, 1500.0, 1500.0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(k.servos.pulse_us([0.0, 0.0, 0.0]), [500.0, 500.0, 600.0], rtol=0, atol=1e-9)

    # limits: the servo range 0..180 mapped back, t3 narrowed to 45 degrees
    np.testing.assert_allclose(np.degrees(k.lo), [-92.5, -79.0, -90.0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.degrees(k.hi), [87.5, 101.0, 45.0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(k.servo_deg(k.lo)[:2], [0.0, 180.0], rtol=0, atol=1e-9)  # t2 reversed
    np.testing.assert_allclose(k.servo_deg(k.hi)[:2], [180.0, 0.0], rtol=0, atol=1e-9)

    # the geometry is the seed's; the IK respects the new limits
    rng = np.random.default_rng(2)
    qs = rng.uniform(-HALF, HALF, (3000, 3))
    np.testing.assert_allclose(k.forward(qs), K.forward(qs), rtol=0, atol=1e-9)
    r = k.inverse(K.forward(qs), envelope=False)
    assert k.within_limits(r.angles[r.ok]).all()
    assert (r.angles[r.ok, 2] <= math.radians(45.0) + 1e-9).all()
    inside = k.within_limits(qs)
    assert r.ok[inside].all()  # a pose within the new limits is always found again
    np.testing.assert_allclose(k.forward(r.angles[r.ok]), K.forward(qs)[r.ok], rtol=0, atol=TOL_MM)

    # (0, 0.3, 1.2) needs t3 = 68.75 degrees: fine for the seed, not within 45
    p = K.forward([0.0, 0.3, 1.2])
    assert bool(K.inverse(p).ok)
    bad = k.inverse(p)
    assert not bool(bad.ok) and isinstance(bad.reasons[()], leg.JointLimit)
    # a joint limit reason quotes the limits of this robot
    reason = bad.reasons[()]
    lo, hi = reason.limit_rad
    idx = ("t1", "t2", "t3").index(reason.joint)
    assert (lo, hi) == pytest.approx((k.lo[idx], k.hi[idx]), abs=1e-12)


def test_calibration_file_trims(tmp_path):
    robot = seed_robot()
    path = write_robot(tmp_path, robot, trims={"t1": 2.5, "t3": -1.5})
    k = leg.LegKinematics.from_file(path)
    np.testing.assert_allclose(k.servo_deg([0.0, 0.0, 0.0]), [92.5, 90.0, 88.5], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.degrees(k.lo), [-92.5, -90.0, -88.5], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.degrees(k.hi), [87.5, 90.0, 91.5], rtol=0, atol=1e-9)
    q = np.radians([12.0, -7.0, 33.0])
    np.testing.assert_allclose(k.servos.joint_rad(k.servo_deg(q)), q, rtol=0, atol=1e-12)

    # an explicit calibration file overrides the one the description names
    other = tmp_path / "other.toml"
    other.write_text("trim_deg = { t2 = -3.0 }\n")
    k2 = leg.LegKinematics.from_file(path, calibration=other)
    np.testing.assert_allclose(k2.servo_deg([0.0, 0.0, 0.0]), [90.0, 87.0, 90.0], rtol=0, atol=1e-9)

    # a named file that is missing means no trim; an explicit one that is missing is an error
    (tmp_path / "nocal").mkdir()
    path2 = write_robot(tmp_path / "nocal", robot)  # names calibration/test-arm.toml, not written
    k3 = leg.LegKinematics.from_file(path2)
    np.testing.assert_allclose(k3.servo_deg([0.0, 0.0, 0.0]), [90.0, 90.0, 90.0], rtol=0, atol=1e-9)
    with pytest.raises(DescriptionError):
        leg.LegKinematics.from_file(path, calibration=tmp_path / "no-such-file.toml")


def test_calibration_of_a_named_leg(tmp_path):
    """A quadruped description names a calibration file per leg ([legs.NAME]); picking a leg
    takes its trims."""
    robot = seed_robot()
    del robot["leg"]["calibration"]
    robot["legs"] = {"fl": {"mount_mm": [80.0, 50.0, 0.0], "mount_yaw_deg": 45.0, "calibration": "cal/fl.toml"},
                     "fr": {"mount_mm": [80.0, -50.0, 0.0], "mount_yaw_deg": -45.0, "calibration": "cal/fr.toml"}}
    path = write_robot(tmp_path, robot)
    (tmp_path / "cal").mkdir()
    (tmp_path / "cal" / "fl.toml").write_text("trim_deg = { t1 = 4.0 }\n")
    (tmp_path / "cal" / "fr.toml").write_text("trim_deg = { t3 = -2.0 }\n")
    fl = leg.LegKinematics.from_file(path, leg="fl")
    fr = leg.LegKinematics.from_file(path, leg="fr")
    np.testing.assert_allclose(fl.servo_deg([0.0, 0.0, 0.0]), [94.0, 90.0, 90.0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(fr.servo_deg([0.0, 0.0, 0.0]), [90.0, 90.0, 88.0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.degrees(fl.lo[0]), -94.0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(leg.LegKinematics.from_file(path).servo_deg([0.0, 0.0, 0.0]), [90.0] * 3, rtol=0, atol=1e-9)
    with pytest.raises(DescriptionError, match="xx"):
        leg.LegKinematics.from_file(path, leg="xx")


def test_bad_calibration_trim_names_the_key(tmp_path):
    path = write_robot(tmp_path, seed_robot(), trims={"t2": 60.0})
    with pytest.raises(DescriptionError, match="t2"):
        leg.LegKinematics.from_file(path)
    path = write_robot(tmp_path, seed_robot(), trims={"t9": 1.0})
    with pytest.raises(DescriptionError, match="trim_deg"):
        leg.LegKinematics.from_file(path)


def _broken(edit):
    robot = seed_robot()
    edit(robot["leg"])
    return robot


@pytest.mark.parametrize("edit, key", [
    (lambda L: L.pop("a5_mm"), "a5_mm"),
    (lambda L: L.update(a4_mm="long"), "a4_mm"),
    (lambda L: L.update(a2_mm=True), "a2_mm"),
    (lambda L: L["chain"].__setitem__(3, ["rot_w", 10]), "chain"),
    (lambda L: L["chain"].__setitem__(6, ["rot_y", "t7 - 90"]), "chain"),
    (lambda L: L["joints"][1].update(direction=2), "direction"),
    (lambda L: L["joints"][0].update(offset_deg="ninety"), "offset_deg"),
    (lambda L: L["envelope"].update(floor_action="bounce"), "floor_action"),
    (lambda L: L.update(home_deg=[0.0, 10.0, 100.0]), "home_deg"),
], ids=["missing-a5_mm", "a4_mm-not-a-number", "a2_mm-bool", "chain-bad-op", "chain-bad-joint",
        "direction-2", "offset_deg-not-a-number", "floor_action-unknown", "home-outside-limits"])
def test_bad_description_names_the_key(tmp_path, edit, key):
    path = write_robot(tmp_path, _broken(edit))
    with pytest.raises(DescriptionError) as e:
        leg.LegKinematics.from_file(path)
    assert key in str(e.value)


def test_bad_chain_op_message_names_the_step(tmp_path):
    path = write_robot(tmp_path, _broken(lambda L: L["chain"].__setitem__(3, ["rot_w", 10])))
    with pytest.raises(DescriptionError) as e:
        leg.LegKinematics.from_file(path)
    assert "chain[3]" in str(e.value) and "rot_w" in str(e.value)


def test_missing_description_file(tmp_path):
    with pytest.raises(DescriptionError):
        leg.LegKinematics.from_file(tmp_path / "nothing.toml")


# --- the envelope: floor and keep-out boxes ------------------------------------------------------


def test_below_the_floor_is_clamped_and_reported():
    p = np.array([90.0, 5.0, -80.0])
    r = K.inverse(p)
    assert bool(r.ok) and bool(r.clamped)
    np.testing.assert_allclose(r.targets, [90.0, 5.0, -72.0], rtol=0, atol=0)
    np.testing.assert_allclose(r.requested, p, rtol=0, atol=0)
    np.testing.assert_allclose(K.forward(r.angles), [90.0, 5.0, -72.0], rtol=0, atol=TOL_MM)
    note = r.notes[()]
    assert note is not None and "floor" in note
    assert r.reasons[()] is None
    # without the envelope the target is solved where it is
    bare = K.inverse(p, envelope=False)
    assert bool(bare.ok) and not bool(bare.clamped)
    np.testing.assert_allclose(K.forward(bare.angles), p, rtol=0, atol=TOL_MM)


def test_the_seeds_pen_down_is_admitted_unclamped():
    for p in ([60.0, 0.0, -72.0], [80.0, 10.0, -72.0], [100.0, 20.0, -72.0], [90.0, 5.0, -70.0]):
        r = K.inverse(p)
        assert bool(r.ok), r.reasons[()]
        assert not bool(r.clamped)
        assert r.notes[()] is None
        np.testing.assert_allclose(r.targets, p, rtol=0, atol=0)
        np.testing.assert_allclose(K.forward(r.angles), p, rtol=0, atol=TOL_MM)


def test_clamp_in_a_batch():
    p = np.array([[90.0, 0.0, -100.0], [90.0, 0.0, -72.0], [90.0, 0.0, -72.0 - 1e-9], [90.0, 0.0, -60.0]])
    r = K.inverse(p)
    assert r.ok.all()
    assert r.clamped.tolist() == [True, False, True, False]
    np.testing.assert_allclose(r.targets[:, 2], [-72.0, -72.0, -72.0, -60.0], rtol=0, atol=0)
    assert ["floor" in n if n is not None else None for n in r.notes] == [True, None, True, None]


def test_keep_out_box_rejects():
    for p in ([-60.0, 0.0, -20.0], [-100.0, 30.0, -70.0], [-52.0, -39.0, 9.0]):
        for limits in (True, False):
            r = K.inverse(p, limits=limits)
            assert not bool(r.ok)
            assert int(r.status) == kin.ENVELOPE
            assert np.isnan(r.angles).all()
            reason = r.reasons[()]
            assert isinstance(reason, leg.EnvelopeRejected)
            assert "rear support" in reason.rule and "rear support" in str(reason)
    # the bare geometry reaches (-60, 0, -20) with the limits lifted: the box is what refuses it
    bare = K.inverse([-60.0, 0.0, -20.0], limits=False, envelope=False)
    assert bool(bare.ok)
    np.testing.assert_allclose(K.forward(bare.angles), [-60.0, 0.0, -20.0], rtol=0, atol=TOL_MM)
    # just outside the box, and on its face: not the box's business
    for p in ([-50.0, 0.0, -20.0], [-51.0, 0.0, -20.0]):
        r = K.inverse(p, limits=False)
        assert bool(r.ok), r.reasons[()]
        np.testing.assert_allclose(K.forward(r.angles), p, rtol=0, atol=TOL_MM)


def test_floor_reject_action(tmp_path):
    robot = seed_robot()
    robot["leg"]["envelope"]["floor_action"] = "reject"
    k = leg.LegKinematics.from_file(write_robot(tmp_path, robot))
    r = k.inverse([90.0, 5.0, -80.0])
    assert not bool(r.ok) and not bool(r.clamped)
    assert int(r.status) == kin.ENVELOPE
    assert np.isnan(r.angles).all()
    reason = r.reasons[()]
    assert isinstance(reason, leg.EnvelopeRejected)
    assert "floor" in reason.rule
    ok = k.inverse([90.0, 5.0, -72.0])
    assert bool(ok.ok) and not bool(ok.clamped)


def test_keep_out_box_with_clamp_action(tmp_path):
    robot = seed_robot()
    robot["leg"]["envelope"]["keep_out"] = [{"name": "front block", "min_mm": [80.0, -10.0, -80.0],
                                             "max_mm": [100.0, 10.0, -50.0], "action": "clamp"}]
    k = leg.LegKinematics.from_file(write_robot(tmp_path, robot))
    r = k.inverse([98.0, 0.0, -65.0])  # nearest face: x = 100
    assert bool(r.ok) and bool(r.clamped)
    np.testing.assert_allclose(r.targets, [100.0, 0.0, -65.0], rtol=0, atol=0)
    np.testing.assert_allclose(k.forward(r.angles), [100.0, 0.0, -65.0], rtol=0, atol=TOL_MM)
    assert "front block" in r.notes[()]


# --- capsules: segment distances ------------------------------------------------------------------


_P = pytest.param
SEGMENT_CASES = [
    _P([0, 0, 0], [10, 0, 0], [0, 3, 0], [10, 3, 0], 3.0, id="parallel-side-by-side"),
    _P([0, 0, 0], [10, 0, 0], [5, 2, 0], [15, 2, 0], 2.0, id="parallel-overlapping"),
    _P([0, 0, 0], [10, 0, 0], [12, 4, 0], [20, 4, 0], math.sqrt(20.0), id="parallel-apart"),
    _P([0, 0, 0], [1, 0, 0], [3, 0, 0], [5, 0, 0], 2.0, id="collinear-apart"),
    _P([0, 0, 0], [10, 0, 0], [4, 0, 0], [6, 0, 0], 0.0, id="collinear-overlapping"),
    _P([-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], 0.0, id="crossing"),
    _P([0, 0, 0], [10, 0, 0], [5, -5, 3], [5, 5, 3], 3.0, id="crossing-skew"),
    _P([0, 0, 0], [2, 2, 2], [0, 2, 2], [2, 0, 0], 0.0, id="crossing-diagonals"),
    _P([0, 0, 0], [1, 0, 0], [2, 1, 0], [3, 5, 0], math.sqrt(2.0), id="endpoint-endpoint"),
    _P([0, 0, 0], [1, 0, 0], [4, 4, 0], [9, 9, 9], 5.0, id="endpoint-endpoint-far"),
    _P([0, 0, 0], [0, 0, 10], [3, 0, 5], [9, 0, 5], 3.0, id="endpoint-interior"),
    _P([1, 2, 3], [1, 2, 3], [4, 6, 3], [4, 6, 3], 5.0, id="point-point"),
    _P([5, 5, 0], [5, 5, 0], [0, 0, 0], [10, 0, 0], 5.0, id="point-segment-interior"),
    _P([15, 0, 0], [15, 0, 0], [0, 0, 0], [10, 0, 0], 5.0, id="point-segment-beyond-end"),
    _P([0, 0, 0], [10, 0, 0], [5, 5, 0], [5, 5, 0], 5.0, id="segment-point-interior"),
    _P([0, 0, 0], [10, 0, 0], [-3, 4, 0], [-3, 4, 0], 5.0, id="segment-point-before-start"),
]


@pytest.mark.parametrize("p0, p1, q0, q1, d", SEGMENT_CASES)
def test_segment_distance_hand_cases(p0, p1, q0, q1, d):
    assert float(segment_distance(p0, p1, q0, q1)) == pytest.approx(d, abs=1e-12)
    assert float(segment_distance(q0, q1, p0, p1)) == pytest.approx(d, abs=1e-12)  # symmetric
    assert float(segment_distance(p1, p0, q1, q0)) == pytest.approx(d, abs=1e-12)  # either direction


def _brute(p0, p1, q0, q1, n=201):
    s = np.linspace(0.0, 1.0, n)
    a = p0 + (p1 - p0) * s[:, None]
    b = q0 + (q1 - q0) * s[:, None]
    return float(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1).min())


pt = st.tuples(*[st.floats(-50, 50, allow_nan=False)] * 3).map(np.array)


@PROP
@given(pt, pt, pt, pt, st.booleans(), st.booleans())
def test_segment_distance_is_the_minimum_over_the_segments(p0, p1, q0, q1, p_point, q_point):
    if p_point:
        p1 = p0
    if q_point:
        q1 = q0
    d = float(segment_distance(p0, p1, q0, q1))
    brute = _brute(p0, p1, q0, q1)
    lp, lq = np.linalg.norm(p1 - p0), np.linalg.norm(q1 - q0)
    step = 0.5 / 200 * (lp + lq)
    # the closed form treats segments under ~1e-6 mm as points and segments within ~1e-6 rad
    # of parallel as parallel: exact to 1e-6 of the lengths, far below any capsule radius
    slack = 1e-9 + 1e-6 * (lp + lq) + (lp if lp < 2e-6 else 0.0) + (lq if lq < 2e-6 else 0.0)
    assert d <= brute + slack  # a sampled pair can never beat the true minimum
    assert d >= brute - step - 1e-9  # and the samples are dense enough to come close


def test_segment_distance_batches():
    rng = np.random.default_rng(4)
    p0, p1, q0, q1 = rng.normal(size=(4, 6, 7, 3))
    d = segment_distance(p0, p1, q0, q1)
    assert d.shape == (6, 7)
    assert d[2, 3] == pytest.approx(float(segment_distance(p0[2, 3], p1[2, 3], q0[2, 3], q1[2, 3])), abs=1e-12)
    # broadcasting one fixed segment against many, as the base capsule is used
    d = segment_distance(p0[0], p1[0], [0.0, 0.0, -30.0], [0.0, 0.0, 39.45])
    assert d.shape == (7,)


# --- the links against the leg's own base ---------------------------------------------------------


def _link_problems_reference(env, pts):
    """The envelope's link test written out: both links against the base capsule, then the
    elbow against the floor."""
    base = env.base
    need = base.radius + env.link_radius
    d = np.minimum(segment_distance(pts[..., 0, :], pts[..., 1, :], base.p0, base.p1),
                   segment_distance(pts[..., 1, :], pts[..., 2, :], base.p0, base.p1)) - need
    code = np.where(d < 0, 1, np.where(pts[..., 1, 2] - env.floor_z < -1e-9, 2, 0))
    return code, d


def test_link_problems_matches_capsule_distances_over_the_joint_space():
    rng = np.random.default_rng(21)
    q = rng.uniform(-math.pi, math.pi, (40_000, 3))
    pts = K.points(q)
    code, clearance = K.envelope.link_problems(pts)
    ref_code, d = _link_problems_reference(K.envelope, pts)
    np.testing.assert_array_equal(code, ref_code)
    hit = ref_code == 1
    assert hit.sum() > 1000 and (ref_code == 0).sum() > 1000  # (the seed's elbow never reaches z = -72)
    np.testing.assert_allclose(clearance[hit], d[hit], rtol=0, atol=1e-9)
    # the scalar path of one pose says clear exactly where the batch says code 0
    one = [K.envelope.links_clear_one(*map(tuple, x)) for x in pts[:5000]]
    assert one == (code[:5000] == 0).tolist()
    # a forearm crossing the base axis above the base with both ends well away from it
    phi2 = math.atan2(-46.4, -72.4)
    q_cross = np.array([0.0, -HALF, -(phi2 - HALF) - 2 * math.pi])
    p = K.points(q_cross)
    assert np.hypot(p[1, 0], p[1, 1]) > 30 and np.hypot(p[2, 0], p[2, 1]) > 26 and p[1, 0] * p[2, 0] < 0
    c, gap = K.envelope.link_problems(p)
    assert int(c) == 1 and float(gap) < 0
    assert not K.envelope.links_clear_one(*map(tuple, p))


def test_target_reached_only_through_the_base_is_refused():
    p = np.array([5.0, 0.0, -60.0])  # under the base, near its axis
    bare = K.inverse(p, envelope=False)
    assert bool(bare.ok)
    np.testing.assert_allclose(K.forward(bare.angles), p, rtol=0, atol=TOL_MM)
    code, clearance = K.envelope.link_problems(K.points(bare.angles))
    assert int(code) == 1 and float(clearance) < 0  # the unguarded solution crosses the base
    cand, exists = K.solutions(p)
    usable = exists & K.within_limits(cand)
    codes, _ = K.envelope.link_problems(K.points(cand))
    assert usable.any() and (codes[usable] == 1).all()  # so does every other usable one

    r = K.inverse(p)
    assert not bool(r.ok)
    assert int(r.status) == kin.ENVELOPE
    assert np.isnan(r.angles).all()
    reason = r.reasons[()]
    assert isinstance(reason, leg.EnvelopeRejected)
    assert "base" in reason.rule and "base" in str(reason)
    with pytest.raises(leg.IKError):
        r.raise_if_failed()


def _grid():
    xs = np.arange(-30.0, 31.0, 5.0)
    zs = np.arange(-72.0, -29.0, 6.0)
    g = np.stack(np.meshgrid(xs, np.array([-10.0, 0.0, 10.0]), zs, indexing="ij"), -1)
    return g.reshape(-1, 3)


def test_base_capsule_on_a_grid_under_the_base():
    """Every target near the base axis: the envelope refuses it for the base exactly when
    every usable candidate of the bare geometry puts a link into the base capsule, and what
    it solves is clear of the base and exact."""
    g = _grid()
    bare = K.inverse(g, envelope=False)
    r = K.inverse(g)
    cand, exists = K.solutions(g)
    usable = exists & K.within_limits(cand)
    codes, _ = K.envelope.link_problems(K.points(cand))
    clear = usable & (codes == 0)
    through_base = usable.any(-1) & (np.where(usable, codes, 1) == 1).all(-1)
    assert through_base.sum() >= 5  # the grid does find such targets
    assert (bare.ok[through_base]).all()
    assert not r.ok[through_base].any()
    for reason in r.reasons[through_base]:
        assert isinstance(reason, leg.EnvelopeRejected) and "base" in str(reason)
    # where a clear usable candidate exists, the envelope solves the target with a clear pose
    assert r.ok[clear.any(-1)].all()
    ok_codes, _ = K.envelope.link_problems(K.points(r.angles[r.ok]))
    assert (ok_codes == 0).all()
    np.testing.assert_allclose(K.forward(r.angles[r.ok]), g[r.ok], rtol=0, atol=TOL_MM)
    # the envelope never solves what the bare geometry within the limits cannot
    assert not (r.ok & ~bare.ok).any()


def test_envelope_takes_the_closest_clear_candidate():
    """With the limits lifted there are up to four candidates: where the one closest to
    `current` sweeps a link through the base and another is clear, the envelope takes the
    closest clear one instead of refusing the target."""
    xs = np.arange(-40.0, 41.0, 5.0)
    g = np.stack(np.meshgrid(xs, np.array([-10.0, 0.0, 10.0]), np.arange(-72.0, -20.0, 6.0), indexing="ij"), -1).reshape(-1, 3)
    cand, exists = K.solutions(g)
    codes, _ = K.envelope.link_problems(K.points(cand))
    bare = K.inverse(g, limits=False, envelope=False)
    first_hits = bare.ok & (K.envelope.link_problems(K.points(bare.angles))[0] > 0)
    clear = exists & (codes == 0)
    rescued = first_hits & clear.any(-1)
    assert rescued.sum() >= 10
    r = K.inverse(g, limits=False)
    assert r.ok[rescued].all()
    assert (r.branch[rescued] != bare.branch[rescued]).all()
    np.testing.assert_allclose(K.forward(r.angles[rescued]), g[rescued], rtol=0, atol=TOL_MM)
    for i in np.nonzero(rescued)[0]:
        b = int(r.branch[i])
        assert clear[i, b]
        np.testing.assert_allclose(r.angles[i], cand[i, b], rtol=0, atol=1e-12)
        cost = ((cand[i] - K.home) ** 2).sum(-1)
        assert cost[b] <= cost[clear[i]].min() + 1e-12
    # nothing clear: refused for the base
    none_clear = first_hits & ~clear.any(-1)
    assert none_clear.any()
    assert (r.status[none_clear] == kin.ENVELOPE).all()
    assert all("base" in str(x) for x in r.reasons[none_clear])


def test_floor_clamped_target_refused_for_the_base_names_the_base():
    """A target below the floor is clamped onto it; if the clamped target can then only be
    reached through the leg's base, the reason must say so (not blame the floor)."""
    on_floor = np.array([-19.0, -5.0, -72.0])
    r = K.inverse(on_floor)
    assert int(r.status) == kin.ENVELOPE and "base" in str(r.reasons[()])
    below = np.array([-19.0, -5.0, -90.0])  # clamps to on_floor
    r = K.inverse(below)
    assert not bool(r.ok) and int(r.status) == kin.ENVELOPE
    np.testing.assert_allclose(r.targets, on_floor, rtol=0, atol=0)
    reason = r.reasons[()]
    assert isinstance(reason, leg.EnvelopeRejected)
    assert "base" in str(reason), str(reason)


def test_a_clamping_box_that_pushes_a_target_under_the_floor_rejects_it():
    """The floor acts first and a clamping keep-out box after it: a box whose nearest face is
    below the floor used to push the target there, unchecked. Now it is rejected."""
    from leg.envelope import Box, Envelope

    env = Envelope(floor_z=-60.0, boxes=(Box("low shelf", np.array([50.0, -50.0, -62.0]), np.array([150.0, 50.0, -30.0]), "clamp"),))
    r = env.check_targets(np.array([[100.0, 0.0, -59.0], [100.0, 0.0, -35.0], [20.0, 0.0, -59.0]]))
    assert r.rejected.tolist() == [True, False, False]
    assert r.targets[1].tolist() == [100.0, 0.0, -30.0]  # pushed up out of the box, above the floor: fine
    assert r.rule.tolist() == [1, 1, -1]
    # two boxes side by side: pushed out of one into the other is rejected too
    two = Envelope(boxes=(Box("a", np.array([0.0, 0.0, 0.0]), np.array([10.0, 10.0, 10.0]), "clamp"),
                          Box("b", np.array([-10.0, 0.0, 0.0]), np.array([0.5, 10.0, 10.0]), "clamp")))
    assert two.check_targets(np.array([[1.0, 5.0, 5.0]])).rejected.tolist() == [True]
