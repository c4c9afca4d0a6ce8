"""quadarm hardware: the wiring picture agrees with the robot description and the firmware's
pins, the udev rules, and `walk --mcu` taking the stable names those rules make."""

from __future__ import annotations

import importlib.util
import os
import pty
import re
import select
import socket
import threading
from pathlib import Path

import pytest

from quadarm import hardware as hw
from gait.robot import Robot
from tests.fake_leg import FakeLeg

# make test (pytest-xdist): these tests share one drawing of the wiring, so one worker runs them all
pytestmark = pytest.mark.xdist_group("hardware")

REPO = Path(__file__).resolve().parent.parent
SEED = REPO / "core" / "robots" / "seed.toml"
PICTURE = REPO / "docs" / "wiring.svg"
LEGS = ("fl", "fr", "rl", "rr")


def firmware_pins(toml: Path) -> list[int]:
    """The pins firmware/gen_config.py compiles into config.h (t1, t2, t3)."""
    spec = importlib.util.spec_from_file_location("gen_config", REPO / "firmware" / "gen_config.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    return gen.derive(gen.spec.load(toml))["pins"]


def leg_pins(labels: list[str]) -> list[tuple[int, str]]:
    """(pin, joint) pairs of a leg panel, in the order drawn."""
    pins = [int(t[1:]) for t in labels if re.fullmatch(r"D\d+", t)]
    joints = [t.split()[0] for t in labels if re.fullmatch(r"t\d \(\w+\)", t)]
    return list(zip(pins, joints, strict=True))


@pytest.fixture(scope="module")
def redrawn(tmp_path_factory):
    """quadarm hardware wiring, run now: the picture and what the command printed."""
    import contextlib
    import io

    from quadarm import cli

    out = tmp_path_factory.mktemp("wiring") / "sub" / "wiring.svg"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert cli.main(["hardware", "wiring", "--out", str(out)]) == 0
    return out, printed.getvalue()


def test_the_committed_wiring_picture_is_what_the_description_draws(redrawn):
    fresh, printed = redrawn
    assert hw.svg_labels(PICTURE) == hw.svg_labels(fresh), "docs/wiring.svg is stale: run quadarm hardware wiring --out docs/wiring.svg"
    assert "12 servos, pins fl D5 t1  D6 t2  D3 t3" in printed
    labels = hw.svg_labels(PICTURE)
    pins = firmware_pins(SEED)
    for n in LEGS:
        assert leg_pins(labels[f"leg-{n}"]) == list(zip(pins, ("t1", "t2", "t3")))  # the firmware's pins, per joint
        assert f"board /dev/quadarm-{n}" in labels[f"leg-{n}"]
        assert "  ".join(f"D{p} t{i + 1}" for i, p in enumerate(pins)) in labels["robot"]
    assert "servo supply 4.8-6 V, >= 8 A" in labels["power"] and "(12 servos x 650 mA stalled = 7.8 A)" in labels["power"]


def test_the_picture_follows_the_description(tmp_path):
    """Another description (t3 on pin 9): another picture, and the firmware agrees with it."""
    text = SEED.read_text()
    assert text.count("servo_pin = 3") == 1
    other = tmp_path / "robot.toml"
    other.write_text(text.replace("servo_pin = 3", "servo_pin = 9"))
    png, svg = tmp_path / "w.png", tmp_path / "w.svg"
    w = hw.wiring(Robot.load(other))
    hw.draw(w, svg)
    hw.draw(w, png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    labels = hw.svg_labels(svg)
    assert firmware_pins(other) == [5, 6, 9]
    for n in LEGS:
        assert leg_pins(labels[f"leg-{n}"]) == [(5, "t1"), (6, "t2"), (9, "t3")]


# --- udev -----------------------------------------------------------------------------------------


def test_udev_rules_one_per_board_by_serial(tmp_path, capsys):
    from quadarm import cli

    f = tmp_path / "serials.toml"
    f.write_text('fl = "A10KZ3"\nfr = "A10KZ4"\nrl = "A10KZ5"\nrr = "old"\n')
    assert cli.main(["hardware", "udev", "--serials", str(f), "--serial", "rr=85036313530351D0B1E1"]) == 0
    out = capsys.readouterr()
    rules = [ln for ln in out.out.splitlines() if not ln.startswith("#")]
    assert rules == [f'SUBSYSTEM=="tty", ATTRS{{serial}}=="{s}", SYMLINK+="quadarm-{n}", MODE="0660", GROUP="dialout"'
                     for n, s in zip(LEGS, ("A10KZ3", "A10KZ4", "A10KZ5", "85036313530351D0B1E1"))]
    assert "# then: quadarm walk --mcu fl=/dev/quadarm-fl,fr=/dev/quadarm-fr,rl=/dev/quadarm-rl,rr=/dev/quadarm-rr" in out.out
    assert out.err == ""
    # a table [serials] works too, and --out writes the file; a missing leg is said, not guessed
    f.write_text('[serials]\nfl = "A10KZ3"\n')
    dest = tmp_path / "99-quadarm.rules"
    assert cli.main(["hardware", "udev", "--serials", str(f), "--out", str(dest)]) == 0
    assert 'ATTRS{serial}=="A10KZ3", SYMLINK+="quadarm-fl"' in dest.read_text() and "walk --mcu" not in dest.read_text()
    assert "no serial number for leg fr, rl, rr" in capsys.readouterr().err


@pytest.mark.parametrize("args, says", [
    (["--serial", "fx=A1"], "give LEG=VALUE with LEG one of fl, fr, rl, rr"),
    (["--serial", "A1"], "give LEG=VALUE"),
    (["--serial", "fl=A1", "--serial", "fl=A2"], "leg fl is given twice"),
    (["--serial", 'fl=A"1'], "is not one udev can match"),
    (["--serial", "fl=A1", "--serial", "fr=A1"], "two boards have the serial number A1"),
    ([], "no serial numbers"),
])
def test_udev_refuses_what_cannot_work(args, says, capsys):
    from quadarm import cli

    assert cli.main(["hardware", "udev", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("quadarm: error: ") and says in err, err


def test_udev_serials_file_errors(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('front = "A1"\n')
    with pytest.raises(hw.HardwareError, match="front: not a leg"):
        hw.read_serials(f)
    f.write_text("fl = 12\n")
    with pytest.raises(hw.HardwareError, match="must be a string"):
        hw.read_serials(f)
    with pytest.raises(hw.HardwareError, match="cannot read"):
        hw.read_serials(tmp_path / "none.toml")


# --- walk --mcu /dev/quadarm-fl,... ---------------------------------------------------------------


class PtyToSocket:
    """A pseudo-terminal whose other end is a FakeLeg: what a USB board looks like to the
    bridge (a tty device path), with the stand-in firmware behind it."""

    def __init__(self, leg: FakeLeg):
        self.master, self.slave = pty.openpty()
        self.path = os.ttyname(self.slave)
        self.sock = socket.create_connection(("127.0.0.1", leg.port))
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._relay, daemon=True)
        self._t.start()

    def _relay(self):
        while not self._stop.is_set():
            r, _, _ = select.select([self.master, self.sock], [], [], 0.05)
            try:
                if self.master in r:
                    self.sock.sendall(os.read(self.master, 4096))
                if self.sock in r:
                    data = self.sock.recv(4096)
                    if not data:
                        return
                    os.write(self.master, data)
            except OSError:
                return

    def close(self):
        self._stop.set()
        self._t.join(2)
        self.sock.close()
        os.close(self.master)
        os.close(self.slave)


def test_walk_mcu_takes_the_udev_names(tmp_path):
    """The names the rules make (/dev/quadarm-fl: a symlink to the board's tty) are plain
    paths, which pyserial opens as it opens any URL: four legs connect through them."""
    from quadarm.launch import leg_backends, parse_mcu

    names = [f"/dev/quadarm-{n}" for n in LEGS]
    assert parse_mcu(",".join(names)) == dict(zip(LEGS, names))
    assert parse_mcu(",".join(f"{n}=/dev/quadarm-{n}" for n in reversed(LEGS))) == dict(zip(LEGS, names))
    legs = [FakeLeg() for _ in LEGS]
    ptys = [PtyToSocket(leg) for leg in legs]
    try:
        for n, p in zip(LEGS, ptys):
            (tmp_path / f"quadarm-{n}").symlink_to(p.path)  # what SYMLINK+="quadarm-fl" makes in /dev
        spec = ",".join(str(tmp_path / f"quadarm-{n}") for n in LEGS)
        with leg_backends(Robot.load(), spec, connect_timeout_s=10) as links:
            for n, leg in zip(LEGS, legs):
                assert links[n].connected.is_set() and links[n].url == str(tmp_path / f"quadarm-{n}")
                assert leg.configs  # handshake and CONFIGURE went through the symlinked tty
    finally:
        for p in ptys:
            p.close()
        for leg in legs:
            leg.close()
