"""quadarm teleop: the key mapping, and the real command in a pseudo-terminal publishing on the bus."""

from __future__ import annotations

import os
import pty
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from core import messages as m
from core.bus import BusOptions, Node, open_session
from quadarm.teleop import TeleopState, apply_key
from tests.conftest import _free_port


def test_keys_map_to_velocities():
    s = TeleopState()
    for k in ("w", "w", "\x1b[A"):
        s = apply_key(s, k)
    assert s.vx == 30.0
    s = apply_key(apply_key(s, "a"), "\x1b[D")
    assert s.vy == 20.0
    s = apply_key(apply_key(s, "d"), "\x1b[C")
    assert s.vy == 0.0
    s = apply_key(s, "Q")
    assert s.yaw_rate == pytest.approx(0.1)
    s = apply_key(apply_key(s, "e"), "e")
    assert s.yaw_rate == pytest.approx(-0.1)
    s = apply_key(s, "s")
    assert s.vx == 20.0
    s = apply_key(s, " ")
    assert (s.vx, s.vy, s.yaw_rate) == (0.0, 0.0, 0.0)
    assert apply_key(s, "1").gait == "crawl" and apply_key(s, "3").gait == "stand"
    assert apply_key(apply_key(s, "x"), "x").estop is False and apply_key(s, "x").estop is True
    assert apply_key(s, "z") == s  # unknown keys change nothing


def test_estop_key_stops_so_the_release_waits_for_a_fresh_command():
    # the commander repeats the state's velocity through the estop; were it kept, the planner
    # would take that repeat as the fresh command it waits for after the release and walk on
    s = apply_key(TeleopState(vx=40.0, vy=10.0, yaw_rate=0.2, gait="crawl"), "x")
    assert s.estop and (s.vx, s.vy, s.yaw_rate) == (0.0, 0.0, 0.0) and s.gait == "crawl"
    s = apply_key(s, "x")
    assert not s.estop and (s.vx, s.vy, s.yaw_rate) == (0.0, 0.0, 0.0)
    q = apply_key(TeleopState(vx=50.0), "\x1b")
    assert q.quit and q.vx == 0.0


def test_speeds_are_capped():
    s = TeleopState()
    for _ in range(100):
        s = apply_key(s, "w")
    assert s.vx == 200.0


def test_teleop_in_a_terminal_publishes_commands():
    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    session = open_session(BusOptions(listen=[ep]))
    got: list[m.VelocityCommand] = []
    estops: list[m.Estop] = []
    node = Node(session, "test")
    proc = None
    try:
        node.subscribe(m.CMD_VELOCITY, lambda k, msg: got.append(msg))
        node.subscribe(m.ESTOP_ENGAGE, lambda k, msg: estops.append(msg))
        master, slave = pty.openpty()
        exe = Path(sys.executable).parent / "quadarm"
        proc = subprocess.Popen([str(exe), "teleop", "--connect", ep], stdin=slave, stdout=slave, stderr=slave, close_fds=True)
        os.close(slave)
        out = bytearray()

        def drain():
            while True:
                try:
                    data = os.read(master, 1024)
                except OSError:
                    return
                if not data:
                    return
                out.extend(data)

        threading.Thread(target=drain, daemon=True).start()

        def wait_for(cond, timeout=10.0):
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                if cond():
                    return True
                time.sleep(0.05)
            return False

        assert wait_for(lambda: len(got) > 0), f"no velocity command from teleop; it printed {bytes(out)!r}"
        os.write(master, b"ww")
        assert wait_for(lambda: any(c.vx == 20.0 for c in got))
        os.write(master, b"\x1b[D")  # left arrow
        assert wait_for(lambda: any(c.vx == 20.0 and c.vy == 10.0 for c in got))
        os.write(master, b"1x")
        assert wait_for(lambda: any(c.gait == "crawl" for c in got))
        assert wait_for(lambda: any(e.source == "teleop" for e in estops))
        os.write(master, b" ")
        assert wait_for(lambda: got[-1].vx == 0.0 and got[-1].vy == 0.0)
        os.write(master, b"\x1b")
        proc.wait(timeout=10)
        assert proc.returncode == 0
        os.close(master)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        node.close()
        session.close()
