"""`quadarm node bridge --leg fl --port URL` on the bus (servo commands in, telemetry with the
link's counters out, a refusing MCU ends it with the reason) and `quadarm firmware sim` (the
pty first, then the measured pulses, until SIGTERM)."""

from __future__ import annotations

import json
import re
import signal
import subprocess

from bridge import protocol as p
from bridge.serial_link import SerialLink
from bridge.sim import build
from core import messages as m
from tests.fake_leg import FakeLeg
from tests.test_bus import QUADARM, observe, procs, put, sessions, wait_until  # noqa: F401 (fixtures)


def test_bridge_node_drives_its_leg_over_the_port_and_publishes_the_link(endpoint, sessions, procs, patient_robot):  # noqa: F811
    leg = FakeLeg()
    try:
        procs.start("bridge", "node", "bridge", "--leg", "fl", "--port", leg.url, "--listen", endpoint, "--robot", patient_robot)
        assert procs.wait_log("bridge", "node bridge/fl running", 20), procs.log("bridge")
        s, rec = observe(sessions, endpoint, retry_s=10)
        key = m.LEG_SERVO.of("fl")

        def acked():
            put(s, key, m.ServoCommand(seq=41, leg="fl", joint_rad=(0, 0, 0), servo_deg=(90, 90, 90),
                                       pulse_us=(1500.0, 1450.0, 1550.0), targets_seq=3))
            tel = rec.msgs(m.BRIDGE_TELEMETRY.of("fl"))
            return tel and tel[-1].acked_seq == 41 and tel[-1]

        tel = wait_until(acked, 15, interval=0.1)
        assert tel, procs.log("bridge")
        assert tel.backend == "serial" and tel.connected and tel.rtt_ms is not None and tel.rtt_ms > 0
        assert tel.pulse_us == (1500.0, 1450.0, 1550.0) and "DRIVING" in tel.flags and tel.timeouts == 0
        assert leg.pulses == (1500, 1450, 1550)
        assert any(e.kind == "serial_connected" for e in rec.events()) or "leg firmware 1.0.0" in procs.log("bridge")
        leg.drop()  # the cable: the node stays up and says so
        assert wait_until(lambda: any(not t.connected or t.reconnects for t in rec.msgs(m.BRIDGE_TELEMETRY.of("fl"))), 10)
        assert wait_until(lambda: rec.msgs(m.BRIDGE_TELEMETRY.of("fl"))[-1].reconnects == 1, 10)
        assert procs.terminate(["bridge"]) == {"bridge": 0}
    finally:
        leg.close()


def test_bridge_node_refused_by_its_mcu_exits_with_the_reason(endpoint, procs):  # noqa: F811
    leg = FakeLeg(protocol=7)
    try:
        pr = procs.start("bridge", "node", "bridge", "fl", "--port", leg.url, "--listen", endpoint)
        assert pr.wait(20) == 2
        assert "speaks leg protocol 7" in procs.log("bridge") and "error" in procs.log("bridge")
    finally:
        leg.close()


def test_firmware_sim_prints_the_pty_then_streams_pulses(tmp_path, robot):
    build()
    out = tmp_path / "pulses.jsonl"
    pr = subprocess.Popen([str(QUADARM), "firmware", "sim", "--leg", "rr", "--pulses", str(out)], stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
    try:
        first = json.loads(pr.stdout.readline())
        assert first["leg"] == "rr" and first["pty"].startswith("/dev/pts/")
        link = SerialLink.for_leg(first["pty"], robot, "rr").start()
        try:
            assert link.wait_connected(10)
            assert link.request(p.SetPulses((1200, 1500, 1800))).last_error == 0

            def widths():
                lines = [json.loads(x) for x in out.read_text().splitlines()] if out.exists() else []
                return {d["pin"]: d["pulse_us"] for d in lines if "pulse_us" in d}

            assert wait_until(lambda: len(widths()) == 3 and abs(widths()[3] - 1800) < 1, 10), widths()
            assert abs(widths()[5] - 1200) < 1 and abs(widths()[6] - 1500) < 1
        finally:
            link.close()
        pr.send_signal(signal.SIGTERM)
        assert pr.wait(10) == 0
        assert all(json.loads(x)["leg"] == "rr" for x in out.read_text().splitlines())
    finally:
        if pr.poll() is None:
            pr.kill()
            pr.wait()
        pr.stdout.close()
        pr.stderr.close()


def test_firmware_sim_whose_reader_went_away_stops_quietly_and_a_bad_pulses_file_is_said(tmp_path, robot):
    build()
    pr = subprocess.Popen([str(QUADARM), "firmware", "sim", "--duration", "60"], stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
    try:
        pty = json.loads(pr.stdout.readline())["pty"]
        pr.stdout.close()  # as `quadarm firmware sim | head -1` does
        link = SerialLink.for_leg(pty, robot, "fl").start()
        try:
            assert link.wait_connected(10)
            link.command((1500, 1500, 1500), 1)  # pulses: lines with nowhere to go
            assert pr.wait(10) == 0
        finally:
            link.close()
        err = pr.stderr.read()
        assert "Traceback" not in err and "Exception" not in err, err
    finally:
        if pr.poll() is None:
            pr.kill()
            pr.wait()
        pr.stderr.close()
    r = subprocess.run([str(QUADARM), "firmware", "sim", "--pulses", str(tmp_path / "no" / "such.jsonl")], capture_output=True,
                       text=True, timeout=30)
    assert r.returncode == 2 and "cannot write the pulses to" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_leg_move_on_the_simulated_firmware_ends_at_the_planned_widths(robot, patient_robot):
    import numpy as np

    from leg import LegKinematics
    from leg.motion import plan_line

    build()
    r = subprocess.run([str(QUADARM), "leg", "move", "80", "10", "-70", "--port", "sim", "--speed", "80", "--robot", patient_robot],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "all acknowledged" in r.stdout and "timeouts 0" in r.stdout
    got = [float(v) for v in re.search(r"drives ([\d.]+)/([\d.]+)/([\d.]+) us", r.stdout).groups()]
    k = LegKinematics()
    want = k.pulse_us(plan_line(k, k.home, (80.0, 10.0, -70.0), 80.0, 50.0).angles[-1])
    assert np.allclose(got, want, atol=5.0), (got, want.tolist())


def test_leg_write_over_the_port_sends_every_stroke_sample():
    leg = FakeLeg()
    try:
        r = subprocess.run([str(QUADARM), "leg", "write", "I", "--port", leg.url, "--speed", "60"], capture_output=True,
                           text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        assert "writing 'I'" in r.stdout and "all acknowledged" in r.stdout
        n = int(re.search(r"(\d+) commands in", r.stdout).group(1))
        sent = [f for f in leg.received if f.type == p.SetPulses.TYPE]
        assert n > 20 and len(sent) >= n * 0.9  # at 50 Hz the newest-wins mailbox has no reason to drop any
    finally:
        leg.close()


def test_mcu_specs_in_leg_order_or_by_name_and_what_is_refused():
    import pytest

    from quadarm.launch import parse_mcu

    assert parse_mcu("virtual") == "virtual" and parse_mcu("sim") == "sim"
    assert parse_mcu("/dev/ttyUSB0,/dev/ttyUSB1,socket://pi:7000,rfc2217://pi:7001") == {
        "fl": "/dev/ttyUSB0", "fr": "/dev/ttyUSB1", "rl": "socket://pi:7000", "rr": "rfc2217://pi:7001"}
    assert list(parse_mcu("rr=d,rl=c,fr=b,fl=a").items()) == [("fl", "a"), ("fr", "b"), ("rl", "c"), ("rr", "d")]
    # pyserial URL options hold "=": in leg order as well as by name
    assert parse_mcu("a,b,c,socket://pi:7000?logging=debug")["rr"] == "socket://pi:7000?logging=debug"
    assert parse_mcu("fl=a,fr=b,rl=c,rr=socket://pi:7000?logging=debug")["rr"] == "socket://pi:7000?logging=debug"
    for bad, why in (("a,b,c", "3 URLs given, one per leg is needed"), ("a,b,c,d,e", "5 URLs given"),
                     ("fl=a,fr=b,rl=c", "no URL for leg rr"), ("fl=a,fr=b,rl=c,xx=d", "mixes URLs by leg name and in leg order"),
                     ("fl=a,fr=b,rl=c,rr=", "no URL for leg rr"), ("fl=a,b,c,d", "mixes"), ("a,,c,d", "URL 2 is empty"),
                     ("fl=a,fl=b,rl=c,rr=d", "leg fl is given twice")):
        with pytest.raises(ValueError, match=f"{why}.*; give virtual, sim, four serial URLs in the order fl,fr,rl,rr"):
            parse_mcu(bad)
    r = subprocess.run([str(QUADARM), "walk", "--mcu", "a,b", "--duration", "1", "--no-record"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "--mcu 'a,b'" in r.stderr


def test_walk_on_four_boards_given_by_url(endpoint, patient_robot):
    legs = [FakeLeg() for _ in range(4)]
    try:
        spec = ",".join(f"{n}={leg.url}" for n, leg in zip(("rr", "rl", "fr", "fl"), reversed(legs)))  # by name, any order
        r = subprocess.run([str(QUADARM), "walk", "--mcu", spec, "--vx", "40", "--duration", "2", "--quiet", "--no-record",
                            "--listen", endpoint, "--robot", patient_robot], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr[-2000:]
        for n, leg in zip(("fl", "fr", "rl", "rr"), legs):
            line = next(ln for ln in r.stdout.splitlines() if ln.startswith(f"bridge {n} (serial)"))
            assert "timeouts 0" in line and "rejected 0" in line, line
            sent = [f for f in leg.received if f.type == p.SetPulses.TYPE]
            assert len(sent) > 50 and leg.configs, (n, len(sent))  # ~100 Hz for 2 s, configured first
        assert r.stderr.count("leg firmware 1.0.0") == 4  # each link said it connected
    finally:
        for leg in legs:
            leg.close()
