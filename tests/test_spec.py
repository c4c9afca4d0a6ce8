"""The robot specification (`core/spec.py`): the description read once into typed parts, every
default in one place, every derived number one method, and one error for a bad description in
every part alike (the CLI, the firmware build, the physics world)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bridge.serial_link import LinkSettings, leg_configure
from bridge.virtual import VirtualServos
from core import spec
from core.spec import DEFAULT_ROBOT, DescriptionError
from gait.planner import Planner
from gait.robot import Robot
from quadarm.cli import main
from sim.model import SimParams, to_mjcf

GEN_CONFIG = Path(__file__).resolve().parents[1] / "firmware" / "gen_config.py"
SEED = DEFAULT_ROBOT.read_text()


def variant(tmp_path: Path, *edits: tuple[str, str]) -> Path:
    """The seed's description with each (old, new) replaced once (old must occur), beside copies
    of its calibration files."""
    text = SEED
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new, 1)
    cal = tmp_path / "calibration"
    cal.mkdir(exist_ok=True)
    for f in (DEFAULT_ROBOT.parent / "calibration").glob("*.toml"):
        (cal / f.name).write_bytes(f.read_bytes())
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


# --- one error, everywhere ------------------------------------------------------------------------


@pytest.mark.parametrize("old, new, says", [
    ("pulse_min_us = 500.0", 'pulse_min_us = "fast"', "[leg].joints[0]: 'pulse_min_us' must be a finite number, got 'fast'"),
    ("servo_pin = 6", "servo_pin = 5", "[leg]: two joints share a servo_pin: [5, 5, 3]; each servo needs its own pin"),
    ("duty = 0.85", "duty = 0.7", "[gait].crawl: duty 0.7: a crawl needs 0.75 < duty < 1 (one leg at a time, with four-foot phases to sway)"),
    ("friction = 0.8 ", "friction = -0.8 ", "[physics]: friction must be positive, got -0.8"),
], ids=["not a number", "shared pin", "crawl duty", "physics"])
def test_a_bad_description_gets_the_same_message_from_the_cli_the_firmware_build_and_the_physics_world(tmp_path, capsys, old, new, says):
    bad = variant(tmp_path, (old, new))

    code = main(["walk", "--robot", str(bad), "--duration", "0.1"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("quadarm: error: "), err
    from_cli = err.removeprefix("quadarm: error: ").strip()

    r = subprocess.run([sys.executable, str(GEN_CONFIG), str(bad), "-o", str(tmp_path / "config.h")], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.startswith("gen_config: "), r.stderr
    from_firmware = r.stderr.removeprefix("gen_config: ").strip()
    assert not (tmp_path / "config.h").exists()

    with pytest.raises(DescriptionError) as e:
        to_mjcf(Robot.load(bad))
    from_physics = str(e.value)

    assert from_cli == from_firmware == from_physics == f"{bad}: {says}"
    assert "Traceback" not in err + r.stderr


def test_a_missing_table_is_named_when_a_part_needs_it(tmp_path):
    """Only [leg] is required (one arm); the quadruped's tables when a part asks for them."""
    leg_only = tmp_path / "arm.toml"
    leg_only.write_text(SEED[:SEED.index("# --- the quadruped")])
    s = spec.load(leg_only)
    assert s.leg.rated_speed_deg_s == 600.0
    for what, table in ((lambda: s.body, "body"), (lambda: s.legs, "legs"), (lambda: s.gait, "gait"),
                        (lambda: s.stance_foot_mm, "stance"), (lambda: s.physics, "physics"), (lambda: Robot.from_spec(s), "legs")):
        with pytest.raises(DescriptionError, match=rf"arm.toml: has no \[{table}\] table"):
            what()


# --- every default in one place --------------------------------------------------------------------


def test_what_a_description_leaves_out_takes_the_specifications_default_in_every_part(tmp_path):
    path = variant(tmp_path, ("step_height_mm = 14.0\n", ""), ("rate_hz = 100.0\n", ""), ("hold_ms = 500\n", ""),
                   ("relax_ms = 2000\n", ""), ("baud = 115200\n", ""), ("rated_speed_deg_s = 600.0\n", ""))
    robot = Robot.load(path)
    g, fw, br = spec.GaitSpec, spec.FirmwareSpec, spec.BridgeSpec
    planner = Planner(robot)
    assert (planner.step_height, planner.rate_hz) == (g.step_height_mm, g.rate_hz) == (14.0, 100.0)
    settings = LinkSettings.from_spec(robot.spec)
    assert settings == LinkSettings() and (settings.hold_ms, settings.relax_ms, settings.baud) == (fw.hold_ms, fw.relax_ms, br.baud)
    assert robot.legs["fl"].rated_speed == math.radians(spec.LegSpec.rated_speed_deg_s)
    assert SimParams.from_robot(robot).rated_speed_rad_s == robot.legs["fl"].rated_speed


def test_the_seed_says_what_the_defaults_are():
    """Where the seed gives a value the specification also has a default for, they agree: a
    description that leaves the key out gets the seed's number."""
    s = spec.load()
    assert s.gait.step_height_mm == spec.GaitSpec.step_height_mm
    assert s.gait.rate_hz == spec.GaitSpec.rate_hz
    assert s.leg.rated_speed_deg_s == spec.LegSpec.rated_speed_deg_s
    assert s.firmware == spec.FirmwareSpec()
    assert (s.bridge.baud, s.bridge.reply_timeout_ms, s.bridge.reconnect_ms) == (115200, 100.0, 500.0) == \
        (spec.BridgeSpec.baud, spec.BridgeSpec.reply_timeout_ms, spec.BridgeSpec.reconnect_ms)


# --- every derived number one method ---------------------------------------------------------------


def test_the_slew_rate_is_derived_once_for_the_firmware_the_bridge_and_the_virtual_servos():
    robot = Robot.load()
    k = robot.legs["rr"]
    exact = robot.spec.leg.slew_us_s()
    assert exact == pytest.approx((600.0 * 2000.0 / 180.0,) * 3, abs=1e-9)
    assert leg_configure(k, LinkSettings()).slew_us_s == robot.spec.leg.firmware_slew_us_s() == (6667,) * 3
    np.testing.assert_array_equal(VirtualServos.for_leg(k).rate, exact)
    # the joint speed the servos move at is the rated speed, through the servo map
    assert math.degrees(k.rated_speed) * robot.spec.leg.joints[0].us_per_deg == pytest.approx(exact[0], abs=1e-12)


def test_pulse_limits_round_inwards_for_the_firmware_and_outwards_for_configure(tmp_path):
    path = variant(tmp_path, ("pulse_min_us = 500.0", "pulse_min_us = 500.4"), ("pulse_max_us = 2500.0", "pulse_max_us = 2499.6"))
    robot = Robot.load(path)
    j = robot.spec.leg.joints[0]
    assert j.pulse_range_us() == (501, 2499)  # the compiled-in range stays inside the servo's
    c = leg_configure(robot.legs["fl"], LinkSettings())
    assert (c.min_us[0], c.max_us[0]) == (500, 2500)  # a command at the limit, rounded, still fits


# --- calibrations ----------------------------------------------------------------------------------


def test_calibrations_are_read_with_the_description_or_given_as_text(tmp_path):
    path = variant(tmp_path)
    (tmp_path / "calibration" / "fr.toml").write_text("trim_deg = { t2 = -3.5 }\n")
    s = spec.load(path)
    assert s.trims_of("fr") == {"t2": -3.5} and s.trims_of("fl") == {"t1": 0.0, "t2": 0.0, "t3": 0.0}
    assert set(s.calibration_files()) == {"fl", "fr", "rl", "rr"}
    # a recording carries the texts: nothing is read from a disk
    t = spec.loads(path.read_text(), "attached", {"fr": "trim_deg = { t3 = 1.25 }\n"})
    assert t.source == "attached" and t.path is None
    assert t.trims_of("fr") == {"t3": 1.25} and t.trims_of("fl") == {}
    with pytest.raises(DescriptionError, match=r"calibration file of leg rl: trim_deg.t1 must be a number within \+-45 degrees"):
        spec.loads(path.read_text(), "attached", {"rl": "trim_deg = { t1 = 50.0 }\n"})
