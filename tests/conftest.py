"""Shared fixtures: the default robot, a fresh loopback endpoint per test, and a builder of
foot-targets messages shaped the way gait/node.py builds them."""

from __future__ import annotations

import fcntl
import itertools
import os
import random
import socket

import numpy as np
import pytest

import sim  # noqa: F401 (sets MUJOCO_GL for offscreen rendering before any test module imports mujoco)
from core import messages as m
from core.bus import BusOptions, open_session
from gait.node import GaitNode
from gait.robot import Robot


# --- how many workers ------------------------------------------------------------------------------
# `-n auto` (make test) starts one worker more than pytest-xdist's own count of the cores this
# process may use: most tests spend their time waiting (on a subprocess, the bus, simavr paced to
# real time, a browser), so a worker per core leaves the cores idle for much of the run. Tests
# that measure against the wall clock run alone (below), whatever the number of workers.
# PYTEST_XDIST_AUTO_NUM_WORKERS, when set, is taken as it is.
def pytest_xdist_auto_num_workers(config):
    from xdist.plugin import pytest_xdist_auto_num_workers as cores

    n = cores(config)
    return n if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS") else n + 1


# --- tests that run alone -----------------------------------------------------------------------
# `make test` runs the suite in pytest-xdist workers, side by side. A test marked `alone` measures
# against the wall clock (the simulated microcontroller paced to real time, a replay's timing) and
# a busy neighbour on a 2-core machine shows in what it measures; so it runs while no other test
# of the run does. A readers-writer lock across the workers, in the run's temporary directory
# (the workers' own are in it): every test holds the run lock shared, an `alone` test holds it
# alone; asking for it goes through the gate lock, which an `alone` test keeps, so a waiting one
# is let in before the next shared one.
@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    if not os.environ.get("PYTEST_XDIST_WORKER"):  # one process: nothing beside it
        yield
        return
    alone = item.get_closest_marker("alone") is not None
    run_dir = item.config._tmp_path_factory.getbasetemp().parent
    with open(run_dir / "tests.gate", "a") as gate, open(run_dir / "tests.run", "a") as run:
        fcntl.flock(gate, fcntl.LOCK_EX)
        fcntl.flock(run, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        if not alone:
            fcntl.flock(gate, fcntl.LOCK_UN)
        yield  # (closing the files releases both locks)


@pytest.fixture(scope="session")
def robot() -> Robot:
    return Robot.load()


# Each pytest process (an xdist worker, or the one process of a serial run) hands out ports from
# a block of its own below the kernel's ephemeral range, every other port in turn, each one
# checked free. In the ephemeral range the kernel picks the local port of every outgoing
# connection (a zenoh client dialling its router) and of every bind to port 0, so a port found
# free there can be taken by another worker's connection before the test listens on it. Blocks
# of 1000 from 20000 by worker number; a random start keeps two runs at once (two checkouts)
# apart; every other port, since a test may take port + 1 too (tests/test_foxglove.py).
_PORT_BASE, _PORT_BLOCK = 20000, 1000


def _port_block() -> range | None:
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as f:
            low = int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return None
    blocks = (low - _PORT_BASE) // _PORT_BLOCK
    if blocks < 1:
        return None  # the ephemeral range starts too low for blocks: ask the kernel (bind to 0)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")[2:]
    start = _PORT_BASE + (int(worker) if worker.isdigit() else 0) % blocks * _PORT_BLOCK
    return range(start, start + _PORT_BLOCK)


_ports = _port_block()
_next_port = itertools.count(random.randrange(0, _PORT_BLOCK, 2), 2)


def _is_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))  # no SO_REUSEADDR: a port still in TIME_WAIT is not free
        except OSError:
            return False
    return True


def _free_port() -> int:
    """A loopback TCP port nobody listens on right now, never 7447 (see above)."""
    if _ports is None:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        return port if port != 7447 else _free_port()
    for _ in range(len(_ports)):
        port = _ports[next(_next_port) % len(_ports)]
        if _is_free(port):
            return port
    raise RuntimeError(f"no free loopback port in {_ports}")


@pytest.fixture
def free_port() -> int:
    """A TCP port nobody listens on right now (never the zenoh default 7447)."""
    return _free_port()


@pytest.fixture
def endpoint(free_port) -> str:
    return f"tcp/127.0.0.1:{free_port}"


def foot_targets(feet: dict[str, object], seq: int = 0, stamp_ns: int | None = None, mode: str = "stand",
                 contact: dict[str, bool] | None = None) -> m.FootTargets:
    """A FootTargets message as the planner node builds it (feet in each leg's base frame, mm)."""
    contact = contact or {n: True for n in m.LEGS}
    return m.FootTargets(
        seq=seq, stamp_ns=stamp_ns if stamp_ns is not None else 1_000_000 + seq,
        gait="trot", mode=mode,
        feet=m.PerLeg3(*(tuple(float(v) for v in np.asarray(feet[n], dtype=float)) for n in m.LEGS)),
        contact=m.PerLegBool(*(bool(contact[n]) for n in m.LEGS)),
        phase=0.0, leg_phase=m.PerLegFloat(0.0, 0.0, 0.0, 0.0), margin_mm=20.0,
        com_xy=(0.0, 0.0), body_xyz=(0.0, 0.0, 70.0), body_rpy=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0),
    )


# A reply may take a loaded test machine longer than the robot's 100 ms (wall clock: a fake leg
# in Python or a simulated microcontroller answering on a busy machine). The tests of what goes
# over the line, not of how fast, use this robot: its links wait 2 s for each reply. The
# timeout itself is tested on its own (tests/test_serial_link.py).
PATIENT_LINKS = (("reply_timeout_ms = 100 ", "reply_timeout_ms = 2000"),)


@pytest.fixture
def patient_robot(tmp_path) -> str:
    """The path of the seed robot, its calibration files beside it, with links that wait 2 s for
    each reply (``--robot`` of a command)."""
    import shutil

    from core.spec import DEFAULT_ROBOT

    shutil.copytree(DEFAULT_ROBOT.parent / "calibration", tmp_path / "calibration")
    robot_variant(tmp_path, PATIENT_LINKS)
    return str(tmp_path / "robot.toml")


# The seed's chain with joint signs and a constant offset (``-t1 + 5``, ``t2 - 85``, ``-t3``):
# a model or an export must fold them into origins and axes, not assume the seed's.
SIGNS_AND_OFFSETS = (('["rot_z", "t1"]', '["rot_z", "-t1 + 5"]'), ('["rot_y", "t2 - 90"]', '["rot_y", "t2 - 85"]'),
                     ('["rot_y", "t3"]', '["rot_y", "-t3"]'))


def robot_variant(directory, replacements) -> Robot:
    """The default robot description with text replaced ((old, new) pairs, each must occur),
    written to directory/robot.toml and loaded."""
    from core.spec import DEFAULT_ROBOT

    text = DEFAULT_ROBOT.read_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new)
    path = directory / "robot.toml"
    path.write_text(text)
    return Robot.load(path)


@pytest.fixture
def planner_node(robot, endpoint):
    """A planner node on its own session that walks without leg nodes; a test calls its
    handlers and its tick() itself, on the planner's clock."""
    session = open_session(BusOptions(listen=[endpoint]))
    n = GaitNode(session, robot, require_legs=False)
    try:
        yield n
    finally:
        n.close()
        session.close()


@pytest.fixture
def make_targets():
    return foot_targets
