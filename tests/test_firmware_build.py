"""The firmware builds from Debian packages, fits the goal, builds the same in the Arduino IDE's
engine, and its compiled-in defaults are those of the robot description."""

from __future__ import annotations

import math
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from bridge.sim import build

REPO = Path(__file__).resolve().parents[1]
FIRMWARE = REPO / "firmware"
BUILD = FIRMWARE / "build"
SEED = REPO / "core" / "robots" / "seed.toml"
HEADER = FIRMWARE / "quadarm_leg" / "config.h"
FLASH_GOAL, RAM_GOAL = 8192, 512


def header_value(name: str, header: Path = HEADER):
    m = re.search(rf"^#define {name} (.+)$", header.read_text(), re.M)
    assert m, f"config.h has no {name}"
    return [int(v) for v in re.findall(r"\d+", m.group(1))]


def gen_config(*args: str):
    return subprocess.run([sys.executable, str(FIRMWARE / "gen_config.py"), *args], capture_output=True, text=True)


def test_the_checked_in_config_header_is_what_the_generator_makes_of_seed_toml():
    r = gen_config("--check")
    assert r.returncode == 0, r.stderr


def test_the_config_header_holds_the_pins_limits_and_rates_of_the_robot_description():
    leg = tomllib.loads(SEED.read_text())["leg"]
    joints = leg["joints"]
    assert header_value("QA_SERVO_PINS") == [j["servo_pin"] for j in joints] == [5, 6, 3]
    assert header_value("QA_MIN_US") == [math.ceil(j["pulse_min_us"]) for j in joints]
    assert header_value("QA_MAX_US") == [math.floor(j["pulse_max_us"]) for j in joints]
    # rated speed in servo degrees per second, times pulse microseconds per servo degree
    rates = [leg["rated_speed_deg_s"] * (j["pulse_max_us"] - j["pulse_min_us"]) / (j["servo_max_deg"] - j["servo_min_deg"]) for j in joints]
    assert header_value("QA_SLEW_US_S") == [round(r) for r in rates] == [6667] * 3
    assert (header_value("QA_HOLD_MS"), header_value("QA_RELAX_MS")) == ([500], [2000])


@pytest.mark.parametrize("old, new, message", [
    ("servo_pin = 5", "servo_pin = 1", "servo_pin 1 is not a digital pin 2..13"),
    ("servo_pin = 6", "servo_pin = 5", "two joints share a servo_pin"),
    ("pulse_min_us = 500.0", "pulse_min_us = 300.0", "inside the firmware's 400..2600 us"),
    ('rated_speed_deg_s = 600.0', "rated_speed_deg_s = 0.0", "rated_speed_deg_s must be positive"),
    ("rated_speed_deg_s = 600.0", "rated_speed_deg_s = 6000.0", "slew rate of 66667 us/s; allowed: 1..65535"),
])
def test_the_generator_says_what_is_wrong_with_a_robot_it_cannot_serve(tmp_path, old, new, message):
    bad = tmp_path / "robot.toml"
    bad.write_text(SEED.read_text().replace(old, new, 1))
    r = gen_config(str(bad), "-o", str(tmp_path / "config.h"))
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert not (tmp_path / "config.h").exists()


def test_a_joint_without_pulse_min_us_gets_the_default_the_bridge_configures_too(tmp_path):
    """The generator reads the description through the same specification as the bridge: a key
    left out takes the specification's default in the header and in CONFIGURE alike (it used to
    crash the generator with a KeyError)."""
    from bridge.serial_link import LinkSettings, leg_configure
    from gait.robot import Robot

    head, t1, t2, t3 = SEED.read_text().split("[[leg.joints]]")
    robot = tmp_path / "robot.toml"
    robot.write_text("[[leg.joints]]".join([head, t1, t2.replace("pulse_min_us = 500.0\n", "", 1), t3]))
    assert robot.read_text().count("pulse_min_us =") == 2
    header = tmp_path / "config.h"
    r = gen_config(str(robot), "-o", str(header))
    assert r.returncode == 0 and r.stderr == "", r.stderr
    configure = leg_configure(Robot.load(robot).legs["fl"], LinkSettings())
    assert header_value("QA_MIN_US", header) == list(configure.min_us) == [500, 500, 500]
    assert header_value("QA_SLEW_US_S", header) == list(configure.slew_us_s)


def test_a_stale_header_is_caught(tmp_path):
    stale = tmp_path / "config.h"
    stale.write_text(HEADER.read_text().replace("6667", "9999"))
    r = gen_config("--check", "-o", str(stale))
    assert r.returncode == 1 and "make -C firmware config" in r.stderr, r.stderr


@pytest.fixture(scope="module")
def elf():
    build(("firmware",))  # make -C firmware, one make at a time (test workers run in parallel)
    return BUILD / "quadarm_leg.elf"


def test_the_firmware_fits_in_8_kb_of_flash_and_512_bytes_of_ram(elf):
    sizes = {}
    for line in subprocess.run(["avr-size", "-A", str(elf)], capture_output=True, text=True, check=True).stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            sizes[parts[0]] = int(parts[1])
    flash = sizes[".text"] + sizes.get(".data", 0)
    ram = sizes.get(".data", 0) + sizes.get(".bss", 0) + sizes.get(".noinit", 0)
    assert flash <= FLASH_GOAL and ram <= RAM_GOAL, f"flash {flash} B (goal {FLASH_GOAL}), RAM {ram} B (goal {RAM_GOAL})"


def test_the_arduino_ide_engine_builds_the_sketch_into_the_same_hex(elf):
    out = build(("ide",))  # raises with make's last lines if arduino-builder failed
    assert "Sketch uses" in out, out
    assert (BUILD / "ide" / "quadarm_leg.ino.hex").read_bytes() == (BUILD / "quadarm_leg.hex").read_bytes(), \
        "the IDE's build and make's differ: the Makefile no longer builds what a student uploads"


def test_the_generator_docstring_example_holds():
    r = subprocess.run([sys.executable, "-m", "doctest", "-v", str(FIRMWARE / "gen_config.py")], capture_output=True, text=True)
    assert r.returncode == 0 and "0 failed" in r.stdout, r.stdout[-2000:]
