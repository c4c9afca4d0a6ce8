"""Every command over a table of bad input: exit status 2, a message on standard error that says
what was wrong, and no Python traceback (docs/hardware.md promises 0 or 2). In-process through
`quadarm.cli.main`; one run through the console script shows the same as a shell sees it.
Nothing here reaches a robot: each input is refused before a bus, a port or a viewer opens, and
the bus addresses are free loopback ports where nothing listens."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from core.spec import DEFAULT_ROBOT
from quadarm import cli
from quadarm.cli import info as info_cli
from quadarm.cli import main

QUADARM = Path(sys.executable).parent / "quadarm"
SAMPLE = Path(__file__).resolve().parents[1] / "recordings" / "sample.mcap"
NO_ROUTER = ["--mode", "client", "--connect", "tcp/127.0.0.1:{port}"]


def _variant(directory: Path, name: str, old: str, new: str) -> None:
    text = DEFAULT_ROBOT.read_text()
    assert old in text, old
    (directory / name).write_text(text.replace(old, new))


@pytest.fixture
def bad_files(tmp_path) -> Path:
    """Robot descriptions, calibration files and recordings that are each wrong in one way."""
    _variant(tmp_path, "a5_zero.toml", "a5_mm = 86.0", "a5_mm = 0.0")
    _variant(tmp_path, "a5_negative.toml", "a5_mm = 86.0", "a5_mm = -86")
    _variant(tmp_path, "body_negative.toml", "size_mm = [160.0,", "size_mm = [-160.0,")
    _variant(tmp_path, "typo.toml", "step_height_mm = 14.0", "step_heigth_mm = 14.0")
    _variant(tmp_path, "top_typo.toml", 'name = "quadarm-seed"', 'name = "quadarm-seed"\nnamepsace = "rex"')
    _variant(tmp_path, "missing_typo.toml", "mass_kg = 0.40", "mass_kgg = 0.40")
    cal = tmp_path / "cal"
    (cal / "calibration").mkdir(parents=True)
    _variant(cal, "robot.toml", "", "")
    for leg in ("fl", "fr", "rl", "rr"):
        (cal / "calibration" / f"{leg}.toml").write_text("trim_deg = { t1 = 0.0 }\n")
    (cal / "calibration" / "fr.toml").write_text("trimdeg = { t1 = 1.0 }\n")
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "text.mcap").write_text("not a recording\n")
    (tmp_path / "half.mcap").write_bytes(SAMPLE.read_bytes()[:20000])
    return tmp_path


# (id, argv with {tmp} for the bad files' folder and {port} for a free port, text expected on stderr)
CASES = [
    # leg
    ("fk-outside-limits", ["leg", "fk", "0", "1000", "0"], "outside the joint limits"),
    ("fk-degrees-as-radians", ["leg", "fk", "0", "17", "68", "--rad"], "read as radians"),
    ("fk-minus-inf", ["leg", "fk", "-inf", "0", "0"], "finite"),
    ("fk-two-numbers", ["leg", "fk", "1", "2"], "expected 3 numbers"),
    ("ik-huge", ["leg", "ik", "1e308", "0", "0"], "within +-1e+06"),
    ("ik-minus-inf", ["leg", "ik", "-inf", "0", "0"], "finite numbers"),
    ("ik-minus-exponent", ["leg", "ik", "-1e309", "0", "0"], "finite numbers"),
    ("ik-word", ["leg", "ik", "1", "two", "3"], "must be a number"),
    ("workspace-suffix", ["leg", "workspace", "--png", "{tmp}/ws.jpgx"], ".png, .svg, .pdf, .jpg"),
    ("move-no-port", ["leg", "move", "80", "10", "-70", "--port", "{tmp}/ttyUSB9"], "no such device"),
    ("move-huge", ["leg", "move", "1e9", "0", "0"], "within +-1e+06"),
    ("move-on-robot-no-router", ["leg", "move", "80", "10", "-70", "--leg", "fl", *NO_ROUTER], "no router at"),
    ("write-suffix", ["leg", "write", "HI", "--png", "{tmp}/hi.gifx"], ".png, .svg"),
    ("write-character", ["leg", "write", "HI~"], "~"),
    ("calibrate-no-leg", ["leg", "calibrate", "--port", "sim"], "needs --leg"),
    ("calibrate-no-port", ["leg", "calibrate", "--leg", "fl", "--port", "{tmp}/ttyUSB9"], "no such device"),
    ("demo-zero-link", ["leg", "demo", "--robot", "{tmp}/a5_zero.toml", "--out-dir", "{tmp}/demo"], "a5_mm must be positive"),
    # the robot description and the calibration files, as any command reads them
    ("robot-zero-link", ["leg", "fk", "0", "0", "0", "--robot", "{tmp}/a5_zero.toml"], "a5_mm must be positive"),
    ("robot-negative-link", ["walk", "--robot", "{tmp}/a5_negative.toml", "--duration", "1"], "a5_mm must be positive"),
    ("robot-negative-body", ["walk", "--robot", "{tmp}/body_negative.toml", "--duration", "1"], "size_mm must be positive"),
    ("robot-unknown-key", ["leg", "ik", "80", "0", "-70", "--robot", "{tmp}/typo.toml"],
     "unknown key 'step_heigth_mm' (did you mean 'step_height_mm'?)"),
    ("robot-unknown-top-key", ["urdf", "--robot", "{tmp}/top_typo.toml"], "unknown key 'namepsace' (did you mean 'namespace'?)"),
    ("robot-typo-of-required", ["urdf", "--robot", "{tmp}/missing_typo.toml"], "missing number 'mass_kg' ('mass_kgg' is there"),
    ("calibration-unknown-key", ["leg", "fk", "0", "0", "0", "--robot", "{tmp}/cal/robot.toml"],
     "unknown key 'trimdeg' (did you mean 'trim_deg'?)"),
    # running the robot
    ("walk-duration", ["walk", "--duration", "0"], "--duration must be positive"),
    ("walk-bad-ports", ["walk", "--duration", "3", "--mcu", "{tmp}/u0,{tmp}/u1,{tmp}/u2,{tmp}/u3"],
     "no such device: {tmp}/u0 (fl), {tmp}/u1 (fr), {tmp}/u2 (rl), {tmp}/u3 (rr)"),
    ("walk-two-ports", ["walk", "--mcu", "a,b"], "one per leg"),
    ("walk-endpoint", ["walk", "--connect", "192.168.1.20:7447"], "did you mean tcp/192.168.1.20:7447?"),
    ("walk-no-router", ["walk", "--duration", "1", "--no-record", *NO_ROUTER], "no router at"),
    ("node-no-name", ["node", "leg"], "needs a leg name"),
    ("node-no-router", ["node", "gait", "--duration", "1", *NO_ROUTER], "no router at"),
    ("router-listen", ["router", "--listen", "garbage"], "PROTOCOL/HOST:PORT"),
    ("router-port", ["router", "--listen", "tcp/127.0.0.1:99999"], "port 0..65535"),
    ("estop-endpoint", ["estop", "--connect", "192.168.1.20:7447"], "is not a zenoh endpoint"),
    ("estop-no-router", ["estop", *NO_ROUTER], "no router at tcp/127.0.0.1:{port}"),
    ("pose-duration", ["pose", "--duration", "0"], "--duration must be positive"),
    ("pose-no-router", ["pose", "--duration", "1", *NO_ROUTER], "no router at"),
    ("teleop-no-router", ["teleop", *NO_ROUTER], "no router at tcp/127.0.0.1:{port}"),
    ("walk-slope-no-world", ["walk", "--slope-deg", "10", "--duration", "1"], "add --world mujoco"),
    ("walk-slope-steep", ["walk", "--world", "mujoco", "--slope-deg", "60", "--duration", "1"], "under 45 degrees"),
    ("walk-world-real-boards", ["walk", "--world", "mujoco", "--mcu", "{tmp}/u0,{tmp}/u1,{tmp}/u2,{tmp}/u3", "--duration", "1"],
     "not by real boards: drop --mcu"),
    # sim
    ("sim-push-two-numbers", ["sim", "push", "--force", "1,2"], "three finite numbers"),
    ("sim-push-huge", ["sim", "push", "--force", "1e3,0,0"], "at most 50 N"),
    ("sim-push-duration", ["sim", "push", "--force", "1,0,0", "--duration", "0"], "positive number of seconds"),
    ("sim-push-no-router", ["sim", "push", "--force", "1,0,0", *NO_ROUTER], "no router at"),
    ("teleop-no-gamepad", ["teleop", "--gamepad", "{tmp}/event99"], "no gamepad at"),
    ("robots-wait", ["robots", "--wait", "0"], "--wait must be positive"),
    ("robots-no-router", ["robots", *NO_ROUTER], "no router at"),
    ("secure-no-profile", ["secure", "show", "{tmp}/none"], "is not a secure profile"),
    # recordings
    ("record-split", ["record", "--split-size", "0"], "--split-size must be positive"),
    ("record-no-router", ["record", "--duration", "1", "--out", "{tmp}/r.mcap", *NO_ROUTER], "no router at"),
    ("recover-missing", ["recover", "{tmp}/none.mcap", "{tmp}/fixed.mcap"], "does not exist"),
    ("recover-not-mcap", ["recover", "{tmp}/text.mcap", "{tmp}/fixed.mcap"], "is not an MCAP file"),
    ("replay-cut-off", ["replay", "{tmp}/half.mcap", "--rrd", "{tmp}/x.rrd"], "quadarm recover {tmp}/half.mcap"),
    ("replay-cut-off-to-bus", ["replay", "{tmp}/half.mcap", "--to-bus", *NO_ROUTER], "quadarm recover {tmp}/half.mcap"),
    ("replay-empty", ["replay", "{tmp}/empty.mcap", "--rrd", "{tmp}/x.rrd"], "is empty"),
    ("replay-empty-to-bus", ["replay", "{tmp}/empty.mcap", "--to-bus", *NO_ROUTER], "is empty"),
    ("replay-not-mcap", ["replay", "{tmp}/text.mcap", "--rrd", "{tmp}/x.rrd"], "is not an MCAP recording"),
    ("replay-not-mcap-to-bus", ["replay", "{tmp}/text.mcap", "--to-bus", *NO_ROUTER], "is not an MCAP recording"),
    ("replay-missing", ["replay", "{tmp}/none.mcap", "--rrd", "{tmp}/x.rrd"], "does not exist"),
    ("replay-speed-zero", ["replay", str(SAMPLE), "--speed", "0", "--rrd", "{tmp}/x.rrd"], "--speed must be a positive multiple"),
    ("replay-speed-negative", ["replay", str(SAMPLE), "--speed", "-1", "--to-bus", *NO_ROUTER], "--speed must be a positive multiple"),
    ("replay-no-router", ["replay", str(SAMPLE), "--to-bus", *NO_ROUTER], "no router at"),
    ("view-port", ["view", "--foxglove", "--port", "70000"], "--port must be 0..65535"),
    ("view-no-router", ["view", "--foxglove", "--port", "0", "--duration", "1", *NO_ROUTER], "no router at"),
    # the rest
    ("urdf-zero-link", ["urdf", "--robot", "{tmp}/a5_zero.toml"], "a5_mm must be positive"),
    ("topics-unknown-option", ["topics", "--schemas"], "unrecognized arguments"),
    ("firmware-sim-duration", ["firmware", "sim", "--duration", "0"], "--duration must be positive"),
    ("hardware-parts-out-file", ["hardware", "parts", "--out", "{tmp}/text.mcap"], "--out {tmp}/text.mcap is a file: give a folder"),
    ("hardware-parts-out-under-file", ["hardware", "parts", "--out", "{tmp}/text.mcap/parts"], "cannot make the folder"),
    ("demo-out-under-file", ["leg", "demo", "--out-dir", "{tmp}/text.mcap/demo"], "cannot make the folder"),
    ("plot-out-under-file", ["plot", str(SAMPLE), "--out", "{tmp}/text.mcap/plots"], "cannot make the folder"),
    ("hardware-parts-zero-link", ["hardware", "parts", "--robot", "{tmp}/a5_zero.toml", "--out", "{tmp}/parts"], "a5_mm"),
    # web
    ("web-port", ["web", "--port", "99999"], "a TCP port is 1..65535"),
    ("web-no-router", ["web", "--port", "{port}", *NO_ROUTER], "no router at"),
    # ros2 (the same with or without the extra)
    ("ros2-namespace", ["ros2", "--namespace", "bad name"], "a robot's name is one zenoh key chunk"),
    # plot
    ("plot-not-mcap", ["plot", "{tmp}/text.mcap", "--out", "{tmp}/plots"], "is not an MCAP recording"),
    ("plot-cut-off", ["plot", "{tmp}/half.mcap", "--out", "{tmp}/plots"], "quadarm recover"),
    ("hardware-wiring-suffix", ["hardware", "wiring", "--out", "{tmp}/w.txt"], "one of .svg, .png, .pdf"),
    ("hardware-udev-serial", ["hardware", "udev", "--serial", "fl"], "give LEG=VALUE"),
]


def run_main(capsys, argv: list[str]) -> tuple[int, str, str]:
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's own errors (exit 2 with usage and one error line)
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("argv, expected", [pytest.param(a, e, id=i) for i, a, e in CASES])
def test_bad_input_is_one_message_and_exit_2(capsys, bad_files, free_port, argv, expected):
    fill = {"tmp": str(bad_files), "port": str(free_port)}
    argv = [a.format(**fill) for a in argv]
    code, _, err = run_main(capsys, argv)
    assert code == 2, (argv, code, err)
    assert "Traceback" not in err, err
    assert expected.format(**fill) in err, err
    assert not (bad_files / "x.rrd").exists() and not (bad_files / "fixed.mcap").exists()  # nothing was written


def test_every_command_is_in_the_table():
    """A new command gets its bad input in CASES too."""
    parser = cli.build_parser()
    commands = parser._subparsers._group_actions[0].choices
    tried = {argv[0] for _, argv, _ in CASES}
    assert set(commands) <= tried, set(commands) - tried


def test_a_description_without_its_calibration_files_says_so_once(capsys, tmp_path):
    (tmp_path / "robot.toml").write_text(DEFAULT_ROBOT.read_text())  # copied without calibration/
    code, out, err = run_main(capsys, ["leg", "fk", "0", "0", "0", "--robot", str(tmp_path / "robot.toml")])
    assert code == 0 and out.startswith("x,y,z")
    warnings = [line for line in err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "no calibration file for leg fl, fr, rl, rr" in warnings[0], err
    code, _, err = run_main(capsys, ["leg", "fk", "0", "0", "0"])  # the default robot has its files
    assert code == 0 and "warning" not in err


def test_output_folders_are_made(capsys, tmp_path, endpoint):
    png = tmp_path / "nodir" / "hi.png"
    code, _, err = run_main(capsys, ["leg", "write", "HI", "--png", str(png)])
    assert code == 0 and png.exists(), err
    rrd = tmp_path / "nodir2" / "x.rrd"
    code, _, err = run_main(capsys, ["replay", str(SAMPLE), "--rrd", str(rrd), "--quiet"])
    assert code == 0 and rrd.stat().st_size > 0, err
    rrd = tmp_path / "nodir3" / "walk.rrd"
    code, _, err = run_main(capsys, ["walk", "--duration", "0.5", "--no-record", "--quiet", "--rrd", str(rrd), "--listen", endpoint])
    assert code == 0 and rrd.stat().st_size > 0, err


def test_fk_no_limits_computes_outside_the_limits(capsys):
    code, out, err = run_main(capsys, ["leg", "fk", "0", "1000", "0", "--no-limits"])
    assert code == 0 and len(out.splitlines()) == 2, err


def test_debug_shows_the_traceback(capsys, bad_files, monkeypatch):
    argv = ["leg", "fk", "0", "0", "0", "--robot", str(bad_files / "a5_zero.toml")]
    code, _, err = run_main(capsys, ["--debug", *argv])
    assert code == 2 and "Traceback" in err and "a5_mm must be positive" in err.splitlines()[-1]
    monkeypatch.setenv("QUADARM_DEBUG", "1")
    code, _, err = run_main(capsys, argv)
    assert code == 2 and "Traceback" in err


def test_an_unforeseen_error_is_one_line_exit_1(capsys, monkeypatch):
    """The last resort: an exception no command foresaw (a bug) is named in one line, exit 1;
    with --debug it is raised as it is."""
    def broken(robot):
        raise KeyError("joint t4")

    monkeypatch.setattr(info_cli, "to_urdf", broken)  # a bug below the command, not the handler under test
    code, _, err = run_main(capsys, ["urdf"])
    assert code == 1 and "Traceback" not in err
    assert err.strip().splitlines() == [err.strip()] and "internal error: KeyError: 'joint t4'" in err and "--debug" in err
    with pytest.raises(KeyError):
        main(["--debug", "urdf"])


def test_the_console_script_exits_2_without_a_traceback(free_port):
    assert QUADARM.exists(), f"console script {QUADARM} is not installed"
    p = subprocess.run([str(QUADARM), "estop", "--mode", "client", "--connect", f"tcp/127.0.0.1:{free_port}"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr and "no router at" in p.stderr, p.stderr
