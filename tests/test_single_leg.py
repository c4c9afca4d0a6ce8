"""One leg over its serial line without the bus (`quadarm leg move|write|calibrate --port URL`),
against the stand-in leg on socket://: what goes on the wire is the planner's checked
trajectory, a refused target sends nothing, and calibration driven by scripted keys saves the
file the description reads."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from bridge import protocol as p
from leg import LegKinematics
from leg.motion import plan_line
from core.spec import read_trims
from tests.fake_leg import FakeLeg
from tests.test_bus import wait_until

QUADARM = Path(sys.executable).parent / "quadarm"


def _run(*args, stdin: str = "", timeout: float = 60):
    return subprocess.run([str(QUADARM), *args], input=stdin, capture_output=True, text=True, timeout=timeout)


def test_leg_move_sends_the_checked_line_and_reports_the_acks(patient_robot):
    leg = FakeLeg()
    try:
        r = _run("leg", "move", "80", "10", "-70", "--port", leg.url, "--speed", "80", "--robot", patient_robot)
        assert r.returncode == 0, r.stderr
        assert "all acknowledged" in r.stdout and "timeouts 0" in r.stdout
        k = LegKinematics()
        want = np.rint(k.pulse_us(plan_line(k, k.home, (80.0, 10.0, -70.0), 80.0, 50.0).angles)).astype(int)
        sent = [f.message.pulse_us for f in leg.received if f.type == p.SetPulses.TYPE]
        assert tuple(sent[-1]) == tuple(want[-1])
        assert len(sent) >= len(want) // 2 and all(tuple(s) in set(map(tuple, want)) for s in sent)
    finally:
        leg.close()


def test_an_unreachable_target_moves_nothing():
    leg = FakeLeg()
    try:
        r = _run("leg", "move", "130", "0", "-72", "--port", leg.url)
        assert r.returncode == 2 and "out of reach" in r.stderr
        assert not any(f.type == p.SetPulses.TYPE for f in leg.received)
    finally:
        leg.close()


def test_calibrate_with_scripted_keys_saves_the_trims(tmp_path):
    leg = FakeLeg()
    cal = tmp_path / "fl.toml"
    try:
        keys = "1\n+\n+\n]\n2\n-\n[\n[\n3\n]\nx\n" + "+" * 50 + "\ns\nq\n"
        r = _run("leg", "calibrate", "--port", leg.url, "--leg", "fl", "--calibration", str(cal), stdin=keys)
        assert r.returncode == 0, r.stderr
        # t3 at home is 70 deg (servo 160): +45 deg would need a servo past 180 deg, refused
        assert "unknown key 'x'" in r.stderr and "saved" in r.stderr and "trim of t3 stays" in r.stderr
        trims = read_trims(cal)
        assert trims["t1"] == 2.1 and trims["t2"] == -1.2 and 19.0 <= trims["t3"] < 20.1
        # the leg was held at home with the trims: the last pulses sent are those of the saved file
        k = LegKinematics.from_file(None, cal)
        last = [f.message.pulse_us for f in leg.received if f.type == p.SetPulses.TYPE][-1]
        assert np.allclose(last, k.pulse_us(k.home), atol=0.5)
    finally:
        leg.close()


def test_calibrate_quit_without_saving_leaves_the_file(tmp_path):
    leg = FakeLeg()
    cal = tmp_path / "fl.toml"
    cal.write_text("trim_deg = { t1 = 1.5 }\n")
    try:
        r = _run("leg", "calibrate", "--port", leg.url, "--leg", "fl", "--calibration", str(cal), stdin="+\n+\nq\n")
        assert r.returncode == 0 and "unchanged" in r.stderr
        assert cal.read_text() == "trim_deg = { t1 = 1.5 }\n"
        states = [ln for ln in r.stderr.splitlines() if ln.startswith(">t1")]
        assert states[0].startswith(">t1 +1.5 deg") and states[-1].startswith(">t1 +3.5 deg")  # from the file's trims on
        last = [f.message.pulse_us for f in leg.received if f.type == p.SetPulses.TYPE][-1]
        servos = LegKinematics().servos.with_trims({"t1": 3.5})
        assert np.allclose(last, servos.pulse_us(servos.servo_deg(LegKinematics().home)), atol=0.5)
    finally:
        leg.close()


def test_a_port_that_is_no_url_says_so():
    r = _run("leg", "move", "80", "10", "-70", "--port", "nonsense://x")
    assert r.returncode == 2 and "is not a serial port URL pyserial can open" in r.stderr, r.stderr


def test_ctrl_c_or_sigterm_while_writing_or_connecting_exits_130_with_a_line_not_a_traceback(free_port):
    leg = FakeLeg()
    try:
        for sig, port in ((signal.SIGINT, leg.url), (signal.SIGTERM, leg.url), (signal.SIGINT, f"socket://127.0.0.1:{free_port}")):
            n = len(leg.received)
            pr = subprocess.Popen([str(QUADARM), "leg", "write", "HI", "--port", port], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)
            if port == leg.url:  # mid-stroke
                assert wait_until(lambda: sum(f.type == p.SetPulses.TYPE for f in leg.received[n:]) >= 5, 20)
            else:  # still trying to connect
                time.sleep(2.0)
            pr.send_signal(sig)
            out, err = pr.communicate(timeout=10)
            assert pr.returncode == 130 and "interrupted" in err and "Traceback" not in err, (sig, pr.returncode, err)
    finally:
        leg.close()
