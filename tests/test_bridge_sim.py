"""The real leg firmware in simavr (bridge/sim.py runs firmware/sim/harness.c) through the real
bridge (bridge/serial_link.py) on the harness's pty: pulse widths measured by the harness for
commanded joint angles, the firmware's own limits, floods of garbage, silence (hold, relax), a
thousand commands in a row, a harness killed and restarted under the bridge, and the whole
robot walking on four simulated microcontrollers. Time on the MCU side is the harness's
simulated time (t_ms); nothing assumes how fast the simulator runs against the wall clock:
every wait is for something the harness reports."""

from __future__ import annotations

import dataclasses
import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import serial

from bridge import protocol as p
from bridge.serial_link import LinkSettings, SerialLink
from bridge.sim import SimLeg, build
from tests.test_bus import wait_until

QUADARM = Path(sys.executable).parent / "quadarm"
PINS = (5, 6, 3)
TOL_US = 5.0  # measured in simavr: the UART interrupt can delay a pulse edge by ~4 us under load


@pytest.fixture(scope="module")
def built():
    build()


@pytest.fixture
def sim(built):
    s = SimLeg().start()
    yield s
    s.stop()


# simavr runs slower than the wall clock when the machine is loaded: a reply can take longer than
# the robot's 100 ms. These tests are about what the firmware answers, so they allow 2 s for it
# (the timeout itself is tested against the virtual leg in test_serial_link.py).
REPLY_TIMEOUT_S = 2.0


def _link(url, robot, settings: LinkSettings | None = None, **kw):
    events = []
    settings = dataclasses.replace(settings or LinkSettings.from_spec(robot.spec), reply_timeout_s=REPLY_TIMEOUT_S)
    link = SerialLink.for_leg(url, robot, "fl", on_event=lambda *a: events.append(a), settings=settings, **kw).start()
    link.events = events
    assert link.wait_connected(10), events
    return link


def _settled(sim, want_us, since_ms, tol=TOL_US, timeout=10.0):
    """Wait until every pin's latest pulse (after since_ms) is within tol of want; the widths."""
    def last():
        got = [sim.pulses(pin, since_ms) for pin in PINS]
        return [g[-1][1] for g in got] if all(got) else None

    def ok():
        v = last()
        return v is not None and all(abs(a - b) <= tol for a, b in zip(v, want_us))

    sim.wait_for(ok, timeout)
    return last()


def test_commanded_angles_give_the_right_pulse_widths(sim, robot):
    k = robot.legs["fl"]
    link = _link(sim.pty, robot)
    try:
        for q_deg in ([0.0, 10.0, 70.0], [-30.0, 45.0, -20.0], [60.0, -15.0, 85.0]):
            want = k.pulse_us(np.radians(q_deg))
            t = sim.now_ms
            link.command(want, 1)
            got = _settled(sim, want, t)
            assert got is not None and np.allclose(got, want, atol=TOL_US), (q_deg, got, want.tolist())
            # and the firmware reports what it drives
            st = link.request(p.StatusReq())
            assert np.allclose(st.pulse_us, want, atol=0.5) and "DRIVING" in st.flag_names
    finally:
        link.close()


def test_the_firmware_enforces_its_limits_whatever_the_host_sends(sim, robot):
    # bypass the bridge: raw frames on the pty, before any CONFIGURE (the compiled-in limits)
    port = serial.serial_for_url(sim.pty, timeout=0.05)
    dec = p.Decoder()

    def ask(msg, seq):
        port.write(p.encode(msg, seq))
        end = time.monotonic() + 5
        while time.monotonic() < end:
            for f in dec.feed(port.read(64)):
                if f.seq == seq:
                    return f.message
        raise AssertionError(f"no reply to {msg}")

    try:
        port.write(b"\x00")
        assert isinstance(ask(p.Ping(), 1), p.Pong)  # in sync
        st = ask(p.SetPulses((3000, 1500, 1500)), 2)
        assert st.error is p.LastError.OUT_OF_LIMITS and st.pulse_us == (0, 0, 0)  # no pulse at all yet
        assert ask(p.SetPulses((1500, 1500, 1500)), 3).last_error == 0
        st = ask(p.Configure((1000,) * 3, (2000,) * 3, (60000,) * 3, 500, 2000), 4)
        assert st.last_error == 0 and "CONFIGURED" in st.flag_names
        t = sim.now_ms
        st = ask(p.SetPulses((2100, 1500, 1500)), 5)  # inside 500..2500, outside the new 1000..2000
        assert st.error is p.LastError.OUT_OF_LIMITS and st.pulse_us == (1500, 1500, 1500) and st.rejected == 2
        bad = ask(p.Configure((1000,) * 3, (3000,) * 3, (100,) * 3, 500, 2000), 6)  # past the absolute 2600 us
        assert bad.error is p.LastError.BAD_CONFIG
        assert ask(p.SetBaud(9600), 7).error is p.LastError.BAD_BAUD
        sim.wait_for(lambda: sim.now_ms > t + 200, 10)
        assert all(abs(us - 1500) <= TOL_US for pin in PINS for _, us in sim.pulses(pin, t))
    finally:
        port.close()


def test_garbage_and_bad_crc_floods_keep_the_last_good_pulses(sim, robot):
    link = _link(sim.pty, robot)
    want = (1400.0, 1600.0, 1700.0)
    try:
        link.command(want, 1)
        assert wait_until(lambda: link.acked_seq == 1, 5)
        assert _settled(sim, want, 0) is not None
        t = sim.now_ms
        rng = random.Random(7)
        raw = serial.serial_for_url(sim.pty, timeout=0)  # a second writer on the same line: the flood
        good = p.encode(p.SetPulses((2400, 600, 600)), 999)
        flood = b"".join(bytes(rng.randrange(1, 256) for _ in range(rng.randrange(1, 60))) + b"\x00" for _ in range(60))
        bad_crc = b"".join(good[:-3] + bytes([good[-3] ^ 0xFF]) + good[-2:] for _ in range(100))
        raw.write(flood + bad_crc)
        raw.close()
        # ~4 kB is ~0.4 s of line at 115200 baud: wait until the MCU has taken all of it
        assert sim.wait_for(lambda: len(sim.events("rx_frame", t)) >= 160, 20)
        st = link.request(p.StatusReq(), timeout=10)
        assert st.crc_errors >= 100 and st.frame_errors >= 30, st
        assert st.pulse_us == want
        off = [(pin, tt, us) for pin, w in zip(PINS, want) for tt, us in sim.pulses(pin, t) if abs(us - w) > TOL_US]
        assert not off and all(len(sim.pulses(pin, t)) > 10 for pin in PINS), off[:5]
        link.command((1500, 1500, 1500), 2)  # and it still takes commands
        assert _settled(sim, (1500, 1500, 1500), sim.now_ms) is not None
        assert link.telemetry()["crc_errors"] >= 100
    finally:
        link.close()


def test_silence_holds_then_relaxes(sim, robot):
    link = _link(sim.pty, robot)
    try:
        # a slow slew, so that HOLD is seen: the servos stop where they are, short of the target
        assert link.request(p.Configure((500,) * 3, (2500,) * 3, (1000,) * 3, 500, 2000)).last_error == 0
        assert link.request(p.SetPulses((1000, 1000, 1000))).last_error == 0
        _settled(sim, (1000,) * 3, 0)
        assert link.request(p.SetPulses((2500, 1000, 1000))).last_error == 0
        t_last = sim.events("rx_frame")[-1]["t_ms"]
        assert sim.wait_for(lambda: len(sim.events("stopped", t_last)) == 3, 15), "the pulses never stopped"
        stopped = [e["t_ms"] for e in sim.events("stopped", t_last)]
        # the harness says "stopped" three 20 ms frames after the last pulse it saw
        assert len(stopped) == 3 and all(t_last + 2000 <= t <= t_last + 2000 + 100 for t in stopped), (t_last, stopped)
        held = [us for t, us in sim.pulses(5, t_last + 560)]
        assert held and max(held) - min(held) <= TOL_US and 1400 <= held[0] <= 1600, held[:5]  # 1000 + 500 ms * 1 us/ms
        st = link.request(p.StatusReq())  # the reply to the frame that ends the silence says what it did
        assert {"RELAXED", "HOLD"} <= set(st.flag_names) and "DRIVING" not in st.flag_names and st.pulse_us == (0, 0, 0)
        tel = link.telemetry()
        assert "RELAXED" in tel["flags"] and tel["pulse_us"] == (0.0, 0.0, 0.0) and link.driven() is None
        t = sim.now_ms
        link.command((1500, 1000, 1000), 5)  # resumes from the last driven widths, at the slew rate
        assert sim.wait_for(lambda: sim.pulses(5, t), 10)
        assert abs(sim.pulses(5, t)[0][1] - held[-1]) < 60
        # a shorter silence: held, not relaxed
        assert wait_until(lambda: link.acked_seq == 5, 5)
        t_last = sim.events("rx_frame")[-1]["t_ms"]
        assert sim.wait_for(lambda: sim.now_ms > t_last + 800, 10)
        st = link.request(p.StatusReq())
        assert "HOLD" in st.flag_names and "RELAXED" not in st.flag_names and "DRIVING" in st.flag_names
        assert "HOLD" in link.telemetry()["flags"]
    finally:
        link.close()


def test_a_thousand_commands_in_a_row_are_all_acknowledged(sim, robot):
    link = _link(sim.pty, robot)
    try:
        n0 = len(sim.events("rx_frame"))
        futures = [link.submit(p.SetPulses((1000 + i, 1500, 2000 - i))) for i in range(1000)]
        replies = [f.result(timeout=60) for f in futures]
        assert all(isinstance(r, p.Status) and r.last_error == 0 for r in replies)
        assert [r.pulse_us[0] for r in replies][-1] == 1999 or replies[-1].flags & p.Flags.SLEWING
        st = replies[-1]
        assert st.crc_errors == st.frame_errors == st.rx_overruns == st.rejected == 0
        assert link.timeouts == 0 and link.decoder.crc_errors == link.decoder.frame_errors == 0
        assert sim.wait_for(lambda: len(sim.events("rx_frame")) - n0 >= 1000, 10)
    finally:
        link.close()


def test_a_harness_killed_and_restarted_is_found_again(built, robot, tmp_path):
    path = tmp_path / "leg-fl"  # a stable name, as udev gives a board (/dev/serial/by-id/...)
    first = SimLeg().start()
    os.symlink(first.pty, path)
    link = None
    second = None
    try:
        link = _link(str(path), robot, settings=LinkSettings(reconnect_s=0.1))
        link.command((1500, 1500, 1500), 1)
        assert wait_until(lambda: link.acked_seq == 1, 5)
        first.stop()  # the board is unplugged
        assert wait_until(lambda: not link.connected.is_set(), 5)
        second = SimLeg().start()  # plugged in again: a fresh MCU (no configuration, no pulses)
        tmp = tmp_path / "new"
        os.symlink(second.pty, tmp)
        os.replace(tmp, path)
        assert link.wait_connected(10), link.events
        link.command((1600, 1500, 1500), 2)
        assert wait_until(lambda: link.acked_seq == 2, 5)
        assert _settled(second, (1600, 1500, 1500), 0) is not None
        assert link.reconnects >= 1 and link.connects == 2
        kinds = [e[0] for e in link.events]
        assert "serial_lost" in kinds and kinds.count("serial_connected") == 2
        assert "CONFIGURED" in link.request(p.StatusReq()).flag_names  # configured again on the new MCU
    finally:
        if link is not None:
            link.close()
        first.stop()
        if second is not None:
            second.stop()


def test_a_link_to_a_simulator_that_exited_never_opens_the_next_pty_given_its_number(built, robot):
    sim = SimLeg().start()
    link = _link(sim.pty, robot, settings=LinkSettings(reconnect_s=0.05), open_port=sim.open_port)
    master = slave = None
    try:
        sim.proc.kill()
        sim.proc.wait()
        assert wait_until(lambda: not link.connected.is_set(), 5)
        master, slave = os.openpty()  # the lowest free number: most likely the dead harness's (a new terminal, say)
        reused = os.ttyname(slave) == sim.pty
        time.sleep(0.5)  # ten reconnect periods
        os.set_blocking(master, False)
        try:
            got = os.read(master, 256)
        except BlockingIOError:
            got = b""
        assert got == b"", f"the link wrote {got.hex()} into {os.ttyname(slave)} (the dead harness's pty: {reused})"
        assert "is not running" in link.problem and not link.connected.is_set(), link.problem
    finally:
        link.close()
        sim.stop()
        for fd in (master, slave):
            if fd is not None:
                os.close(fd)


def test_walk_on_four_simulated_microcontrollers(built, endpoint, patient_robot):
    r = subprocess.run([str(QUADARM), "walk", "--mcu", "sim", "--gait", "trot", "--vx", "40", "--duration", "3", "--quiet",
                        "--no-record", "--listen", endpoint, "--robot", patient_robot], capture_output=True, text=True, timeout=90)
    assert r.returncode == 0, r.stderr[-2000:]
    out = r.stdout
    for n in ("fl", "fr", "rl", "rr"):
        line = next(ln for ln in out.splitlines() if ln.startswith(f"bridge {n} (serial)"))
        assert "timeouts 0" in line and "crc errors 0" in line and "rejected 0" in line and "DRIVING" in line, line
        sim_line = next(ln for ln in out.splitlines() if ln.startswith(f"simulated MCU {n}"))
        counts = [int(c) for c in sim_line.split(": ")[1].split(" ")[0].split("/")]
        assert all(c >= 3 for c in counts), sim_line  # --changes-only: the widths changed while walking
    assert "events: " in out and "serial_lost" not in out and "error" not in r.stderr.lower(), (out, r.stderr[-1000:])


def test_a_faster_line_rate_is_switched_to_after_the_handshake(sim, robot):
    def frame_line_ms(link):
        """How long the MCU's UART took to deliver a 13-byte SET_PULSES: from its first byte in
        the simulated UART to the firmware taking its delimiter (the rx_frame event)."""
        t = sim.now_ms
        for _ in range(20):
            assert link.request(p.SetPulses((1500, 1500, 1500))).last_error == 0
        assert sim.wait_for(lambda: len(sim.events("rx_frame", t)) >= 20, 10)
        return float(np.median([e["t_ms"] - e["t_in_ms"] for e in sim.events("rx_frame", t)[-20:]]))

    link = _link(sim.pty, robot)
    try:
        slow = frame_line_ms(link)
    finally:
        link.close()
    link = _link(sim.pty, robot, settings=LinkSettings(baud=1_000_000))  # HELLO and CONFIGURE at 115200, then SET_BAUD
    try:
        fast = frame_line_ms(link)
        assert link.timeouts == 0 and link.decoder.frame_errors == 0
    finally:
        link.close()
    # 13 bytes of 10 bits: 1.13 ms at 115200 baud, 0.13 ms at 1 Mbaud
    assert 1.0 < slow < 1.6 and 0.1 < fast < 0.3, (slow, fast)


def test_a_killed_bridge_process_leaves_no_simulator_behind(built, tmp_path):
    import signal as sig

    pr = subprocess.Popen([str(QUADARM), "firmware", "sim"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        pty = json.loads(pr.stdout.readline())["pty"]
        children = [int(c) for c in Path(f"/proc/{pr.pid}/task/{pr.pid}/children").read_text().split()]
        assert len(children) == 1 and os.path.exists(pty)
        pr.send_signal(sig.SIGKILL)
        pr.wait(5)
        assert wait_until(lambda: not Path(f"/proc/{children[0]}").exists() or
                          "Z" in Path(f"/proc/{children[0]}/stat").read_text().split()[2], 5), "the harness outlived its parent"
    finally:
        if pr.poll() is None:
            pr.kill()
            pr.wait()
        pr.stdout.close()


def test_ctrl_c_on_walk_mcu_sim_closes_the_bridges_before_the_simulators(built, endpoint, tmp_path):
    import signal as sig

    log = tmp_path / "walk.err"
    with open(log, "w") as errf:
        pr = subprocess.Popen([str(QUADARM), "walk", "--mcu", "sim", "--quiet", "--no-record", "--listen", endpoint],
                              stdout=subprocess.PIPE, stderr=errf, text=True, start_new_session=True)
    try:
        # four links connected (the robot walks right after), then a second of walking
        assert wait_until(lambda: log.read_text().count("leg firmware") == 4 or pr.poll() is not None, 60), log.read_text()
        time.sleep(1.0)
        os.killpg(pr.pid, sig.SIGINT)  # what a terminal does on Ctrl-C: the whole foreground group
        out, _ = pr.communicate(timeout=30)
    finally:
        if pr.poll() is None:
            pr.kill()
            pr.communicate()
    err = log.read_text()
    assert pr.returncode == 0, err[-2000:]
    bridges = [ln for ln in out.splitlines() if ln.startswith("bridge ")]
    assert len(bridges) == 4 and all("reconnects 0" in ln for ln in bridges), out
    assert "port closed" not in err and "reconnecting" not in err, err[-2000:]


def test_the_bridge_refuses_exactly_the_configurations_the_firmware_refuses(sim, robot):
    """Configure.check (what the bridge refuses before sending) against the firmware's BAD_CONFIG,
    on valid configurations with one field moved to an edge or a random value."""
    link = _link(sim.pty, robot)
    rng = random.Random(11)
    edges = (0, 1, 399, 400, 401, 1500, 2599, 2600, 2601, 65535)
    try:
        seen = set()
        for _ in range(80):
            f = {"min_us": [500, 600, 700], "max_us": [2500, 2400, 2300], "slew_us_s": [6667, 100, 1], "hold_ms": 500,
                 "relax_ms": 2000}
            for _ in range(rng.randrange(0, 3)):
                key = rng.choice(list(f))
                value = rng.choice(edges + (rng.randrange(0, 65536),))
                if isinstance(f[key], list):
                    f[key][rng.randrange(3)] = value
                else:
                    f[key] = value
            cfg = p.Configure(**{k: tuple(v) if isinstance(v, list) else v for k, v in f.items()})
            try:
                cfg.check()
                ours = True
            except p.ProtocolError:
                ours = False
            st = link.request(cfg)
            assert ours == (st.error is not p.LastError.BAD_CONFIG), (cfg, st.error)
            seen.add(ours)
        assert seen == {True, False}
    finally:
        link.close()


def test_a_harness_that_hangs_before_its_pty_times_out_and_is_stopped(tmp_path):
    """SimLeg.start(timeout=...) used to wait forever for a harness that prints nothing."""
    from bridge.sim import SimError

    hang = tmp_path / "hang"
    hang.write_text("#!/bin/sh\nexec sleep 60\n")
    hang.chmod(0o755)
    leg = SimLeg(elf=hang, harness=hang)
    with pytest.raises(SimError, match="printed nothing in 0.5 s"):  # before the fix: after the 60 s sleep
        leg.start(timeout=0.5)
    assert leg.proc.poll() is not None  # stopped, not left running
