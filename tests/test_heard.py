"""Say whether anyone heard: `quadarm estop`, `estop --release`, `pose`, `leg move --leg` and
`teleop` tell whether the robot's planner and legs heard them (their liveliness, and for the
estop the nodes' own word that it holds), and fail when nothing did: no robot on the bus, a
wrong --connect, a wrong --namespace. A robot in this process (planner, four legs, four bridges)
listens on a fresh loopback port; the commands connect to it."""

from __future__ import annotations

import subprocess
import threading
import time

import pytest

from core import messages as m
from gait.planner import Command
from quadarm.cli import main
from tests.test_bus import QUADARM, InProcRobot, wait_until

ALL = "the planner and legs fl, fr, rl, rr"


@pytest.fixture
def standing(robot, endpoint):
    with InProcRobot(robot, endpoint, Command(gait="stand")) as r:
        assert wait_until(lambda: r.planner.ticks > 0, 10)
        yield r


def run(capsys, *argv) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_estop_with_nobody_on_the_bus_says_so_and_fails(capsys, endpoint, free_port):
    for bus in (["--listen", endpoint], ["--connect", f"tcp/127.0.0.1:{free_port}"]):  # alone; a wrong --connect
        for release in ([], ["--release"]):
            code, out, err = run(capsys, "estop", *release, *bus)
            assert code == 2, (bus, release, out, err)
            assert "estop engaged" not in out and "estop released" not in out, out
            assert "nobody heard it" in err and "no planner or leg node of the robot with no namespace" in err, err
            assert "--connect" in err and "--namespace" in err and "Traceback" not in err


def test_estop_says_who_heard_it_and_that_it_holds(capsys, standing, endpoint):
    bus = ["--connect", endpoint]
    code, out, err = run(capsys, "estop", *bus)
    assert code == 0, err
    assert out.strip() == f"estop engaged: heard by {ALL}"
    assert standing.planner.estop is not None and all(leg.estop for leg in standing.legs.values())
    # another robot's name: nobody of that robot heard it, and this robot's estop is not touched
    code, out, err = run(capsys, "estop", "--release", "--namespace", "other", *bus)
    assert code == 2 and "no planner or leg node of robot other" in err and not out, (out, err)
    assert standing.planner.estop is not None
    code, out, err = run(capsys, "estop", "--release", *bus)
    assert code == 0 and out.strip() == f"estop released: heard by {ALL}", (out, err)
    assert standing.planner.estop is None and not any(leg.estop for leg in standing.legs.values())
    # a leg node gone: the others heard it, and it says which one is missing
    standing.legs["rr"].close()
    code, out, err = run(capsys, "estop", *bus)
    assert code == 0 and out.strip() == "estop engaged: heard by the planner and legs fl, fr, rl (no leg node rr)", out


def test_estop_fails_when_the_nodes_alive_do_not_hold(capsys, standing, endpoint):
    """A release that the robot's nodes do not take (they hold on: here another estop engages
    the robot again at once, as a second person would) is not said as released."""
    from core.bus import Node

    again = Node(standing.session, "other-estop")
    stop = threading.Event()

    def engage_again():
        while not stop.wait(0.01):
            again.publish(m.ESTOP_ENGAGE.key, m.Estop(source="someone", reason="hold it"))

    t = threading.Thread(target=engage_again, daemon=True)
    t.start()
    try:
        code, out, err = run(capsys, "estop", "--release", "--connect", endpoint)
    finally:
        stop.set()
        t.join(2)
        again.close()
    assert code == 2 and "estop released" not in out, (out, err)
    assert "estop release sent to the robot with no namespace" in err and "still holds" in err, err


def test_pose_needs_a_planner_and_says_who_heard_it_and_when_it_goes(capsys, robot, endpoint, free_port):
    code, out, err = run(capsys, "pose", "--roll-deg", "5", "--duration", "0.5", "--connect", f"tcp/127.0.0.1:{free_port}")
    assert code == 2 and "no planner of the robot with no namespace is alive" in err and not out, (out, err)
    with InProcRobot(robot, endpoint, Command(gait="stand")) as r:
        assert wait_until(lambda: r.planner.ticks > 0, 10)
        timer = threading.Timer(1.5, r.planner.close)  # the robot goes away while the pose holds
        timer.start()
        try:
            code, out, err = run(capsys, "pose", "--roll-deg", "5", "--duration", "3", "--connect", endpoint)
        finally:
            timer.cancel()
    assert code == 0, err
    assert f"heard by {ALL}" in err
    assert "planner of the robot with no namespace is gone: nothing hears the commands now" in err, err


def test_leg_move_needs_the_planner_and_the_leg(capsys, standing, endpoint):
    move = ["leg", "move", "100", "10", "-55", "--leg", "fr", "--connect", endpoint, "--hold", "0.3"]
    code, out, err = run(capsys, *move)
    assert code == 0 and "leg fr: " in out, (out, err)
    assert f"leg fr move sent to the robot with no namespace: heard by {ALL}" in err
    standing.legs["fr"].close()
    code, out, err = run(capsys, *move)
    assert code == 2 and "no leg node fr of the robot with no namespace is alive" in err, (out, err)
    standing.planner.close()
    code, out, err = run(capsys, *move)
    assert code == 2 and "no planner of the robot with no namespace is alive" in err, (out, err)


def test_teleop_says_who_hears_it_and_when_the_robot_goes(robot, endpoint, free_port):
    def teleop(bus: str, until_said: str | None = None, then=None) -> str:
        """quadarm teleop with its keys on a pipe: once it has said until_said, then(); then the
        end of its input (it stops and quits). Its standard error."""
        p = subprocess.Popen([str(QUADARM), "teleop", "--connect", bus], stdin=subprocess.PIPE, stderr=subprocess.PIPE,
                             stdout=subprocess.DEVNULL, text=True)
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(p.stderr), daemon=True)
        reader.start()
        try:
            if until_said is not None:
                assert wait_until(lambda: any(until_said in x for x in lines), 60), lines
                then()
                assert wait_until(lambda: any("is gone" in x for x in lines), 10), lines
            else:
                assert wait_until(lambda: any("teleop:" in x for x in lines), 60), lines
            p.stdin.close()
            assert p.wait(30) == 0
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
        reader.join(5)
        return "".join(lines)

    err = teleop(f"tcp/127.0.0.1:{free_port}")  # nobody there
    assert "teleop: nothing hears these commands yet: no planner or leg node of the robot with no namespace" in err, err
    with InProcRobot(robot, endpoint, Command(gait="stand")) as r:
        err = teleop(endpoint, f"heard by {ALL}", r.planner.close)
    assert "planner of the robot with no namespace is gone: nothing hears the commands now" in err, err
