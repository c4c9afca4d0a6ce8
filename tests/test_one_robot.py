"""One planner per robot: a robot's node (planner, leg, bridge, world) refuses to start when one of
the same name is alive in the same robot on the bus, before it starts anything; the robot already
running notices nothing. A second robot with a name of its own (--namespace) runs beside it.
Fresh loopback ports; the second walk connects to the first, as on the default endpoint."""

from __future__ import annotations

import _thread
import subprocess
import threading
import time

import pytest

from bridge.node import BridgeNode
from core import messages as m
from core.bus import Alive, AlreadyAlive, BusOptions, Node, open_session
from gait.planner import Command
from leg.node import LegNode
from quadarm.cli import main
from quadarm.launch import walk
from tests.test_bus import QUADARM

def test_a_second_walk_is_refused_and_the_first_walks_as_if_alone(robot, endpoint):
    """Walk A runs in this process until the two others are done (then a Ctrl-C ends it, as a
    person would); walk B of the same robot connects to it and is refused; walk C, a robot with
    a name of its own, walks beside it."""
    done: dict = {}

    def others() -> None:  # while A walks
        try:
            run = [str(QUADARM), "walk", "--connect", endpoint, "--duration", "1", "--no-record", "--quiet"]
            procs = {"b": subprocess.Popen([*run, "--vx", "-40"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True),
                     "c": subprocess.Popen([*run, "--namespace", "two"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)}
            for k, p in procs.items():
                out, err = p.communicate(timeout=120)
                done[k] = (p.returncode, out, err)
        finally:
            _thread.interrupt_main()  # A's Ctrl-C

    s = walk(robot, Command(vx=40), None, bus=BusOptions(listen=[endpoint]), progress=False,
             on_start=lambda session: threading.Thread(target=others, daemon=True).start())
    # the second walk of the same robot: one line naming what is there and how to run a second robot
    code, out, err = done["b"]
    assert code == 2, (out, err)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 2, err  # the walk's first line, then the refusal
    refusal = err.strip().splitlines()[-1]
    assert "planner" in refusal and "leg/fl" in refusal and "bridge/rr" in refusal and "--namespace" in refusal, refusal
    assert "ticks" not in out
    # a second robot with a name of its own walks beside the first
    code, out, err = done["c"]
    assert code == 0 and "ticks" in out, (out, err)
    # the first noticed nothing: each leg answered each of its own planner's ticks once, each bridge
    # took one command per tick, nothing was said on its events
    assert s.ticks > 0
    assert sum(s.states.values()) == 4 * s.ticks, (s.states, s.ticks)
    assert s.commands == 4 * s.ticks, (s.commands, s.ticks)
    assert s.events == {}, s.events


@pytest.fixture
def bus(endpoint):
    session = open_session(BusOptions(listen=[endpoint]))
    try:
        yield session
    finally:
        session.close()


class Quiet:
    """Everything said on the bus (messages and liveliness tokens of every robot) while the with block runs."""

    def __init__(self, session):
        self.session, self.heard = session, []

    def __enter__(self):
        self.alive = Alive(self.session, all_robots=True, on_change=lambda ns, node, up: self.heard.append((ns, node, up)))
        time.sleep(0.1)
        self.heard.clear()  # the tokens there already
        self.subs = [self.session.declare_subscriber(k, lambda s: self.heard.append(str(s.key_expr)))
                     for k in m.keys_in(None, "quadarm/**", all_robots=True)]
        return self

    def __exit__(self, *exc):
        time.sleep(0.2)
        for s in self.subs:
            s.undeclare()
        self.alive.close()


def test_a_leg_node_and_a_bridge_of_a_leg_already_alive_are_refused(robot, bus, endpoint, capsys):
    leg = LegNode(bus, robot, "rr")
    bridge = BridgeNode(bus, robot, "rl")
    try:
        connect = ["--connect", endpoint, "--duration", "1"]
        with Quiet(bus) as quiet:
            assert main(["node", "leg", "rr", *connect]) == 2
            err = capsys.readouterr().err
            assert "leg/rr" in err and "already alive" in err and "--namespace" in err, err
            assert main(["node", "bridge", "rl", *connect]) == 2
            err = capsys.readouterr().err
            assert "bridge/rl" in err and "leg/rr" not in err, err
            assert main(["node", "legs", "fl,rr", *connect]) == 2  # one of them is there: none starts
            err = capsys.readouterr().err
            assert "leg/rr" in err and "leg/fl" not in err, err
        # the nodes there noticed nothing: no token came, nothing was said but the bridge's own telemetry
        assert [h for h in quiet.heard if h != m.BRIDGE_TELEMETRY.of("rl")] == [], quiet.heard
        assert leg.counts == {} and bridge.received == 0
        # the same leg of another robot, and another leg of this one, start
        assert main(["node", "leg", "rr", "--namespace", "two", *connect]) == 0
        assert main(["node", "bridge", "fr", *connect]) == 0
        assert "running" in capsys.readouterr().err
    finally:
        bridge.close()
        leg.close()


def test_a_walk_on_microcontrollers_is_refused_before_it_opens_them(robot, bus, endpoint, tmp_path, capsys):
    leg = LegNode(bus, robot, "rl")
    try:
        # files that are there but are no serial devices: opening one as a port would fail
        ports = ",".join(str(tmp_path / f"tty-{n}") for n in m.LEGS)
        for n in m.LEGS:
            (tmp_path / f"tty-{n}").touch()
        assert main(["walk", "--mcu", ports, "--connect", endpoint, "--no-record", "--quiet", "--duration", "1"]) == 2
        err = capsys.readouterr().err
        assert "leg/rl of the robot with no namespace is already alive" in err and "tty-" not in err, err
    finally:
        leg.close()


def test_a_planner_already_alive_refuses_a_planner_node(robot, bus, endpoint, capsys):
    from gait.node import GaitNode

    planner = GaitNode(bus, robot, require_legs=False)
    try:
        assert main(["node", "gait", "--connect", endpoint, "--duration", "1"]) == 2
        assert "planner of the robot with no namespace is already alive" in capsys.readouterr().err
    finally:
        planner.close()


def test_a_world_node_already_alive_refuses_a_walk_in_the_world(robot, bus, endpoint):
    pytest.importorskip("mujoco")
    world = Node(bus, "sim")  # what a world node is on the bus: its token (sim.node.WorldNode's name)
    try:
        with pytest.raises(AlreadyAlive, match=r"^sim of the robot with no namespace is already alive"):
            walk(robot, Command(), 1.0, bus=BusOptions(connect=[endpoint]), progress=False, world="mujoco")
    finally:
        world.close()
