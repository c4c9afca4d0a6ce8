"""The closed loop over the bus in the physics world: planner, four leg nodes and four bridges
whose backends are the world's servos, and the world node stepping one planner tick per
targets message. An estop stops the robot where it stands; a leg node killed mid-walk makes the
planner set the live legs down, and the robot comes to rest upright."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gait.planner import Command
from core import messages as m
from sim.world import World
from tests.test_bus import InProcRobot, observe, put, sessions, wait_until  # noqa: F401 (fixture)

SIM = m.SIM_STATE.key


class InProcWorld(InProcRobot):
    """The whole robot on one session with the physics world in place of the servos."""

    def __init__(self, robot, endpoint: str, command: Command):
        super().__init__(robot, endpoint, command, world=World(robot))

    def sim_time(self) -> float:
        last = self.world_node.last
        return last.t_s if last is not None else 0.0

    def wait_sim(self, t_s: float, timeout: float = 30.0) -> bool:
        return bool(wait_until(lambda: self.sim_time() >= t_s, timeout))


def _tilt_deg(s: m.SimState) -> float:
    return math.degrees(max(abs(s.body_rpy_rad[0]), abs(s.body_rpy_rad[1])))


def _walked_off(bot: InProcWorld, rec, min_mm: float = 40.0) -> None:
    assert wait_until(lambda: bot.world_node.last is not None and bot.world_node.last.body_xyz_mm[0] > min_mm, 30), \
        f"the robot did not walk {min_mm} mm in the world: {bot.world_node.last}"
    assert rec.msgs(SIM), "no ground truth on the bus"


@pytest.mark.alone  # counts the ticks the world waited out: a late leg node on a busy machine is one
def test_the_world_steps_with_the_planner_and_publishes_ground_truth(robot, endpoint, sessions):
    with InProcWorld(robot, endpoint, Command(gait="trot", vx=80.0)) as bot:
        s, rec = observe(sessions, endpoint)
        _walked_off(bot, rec)
        states = rec.msgs(SIM)
        targets = {t.seq for t in rec.msgs(m.GAIT_TARGETS.key)}
        # simulated time advances one planner tick per targets message, in order
        dt = 1.0 / bot.planner.rate_hz
        t = np.array([st.t_s for st in states])
        # (the observing session may miss a message: then a gap of whole ticks)
        steps = np.diff(t) / dt
        assert np.all(steps >= 1 - 1e-6) and np.allclose(steps, np.round(steps), atol=1e-6)
        assert bot.world_node.ticks == pytest.approx(bot.sim_time() / dt, abs=1e-6)
        assert {st.targets_seq for st in states} & targets
        tel = rec.msgs(m.BRIDGE_TELEMETRY.of("fl"))
        assert tel and all(x.backend == "mujoco" for x in tel)
        # nearly every tick had its four commands (a loaded machine may miss a few, most of them
        # while the nodes start: seen 6 of 85 once on an idle machine)
        assert bot.world_node.waited_out <= max(10, bot.world_node.ticks // 10)
        last = states[-1]
        assert _tilt_deg(last) < 10 and last.body_xyz_mm[2] > 65
        assert sum(getattr(last.foot_contact, n) for n in m.LEGS) >= 2


def test_estop_stops_the_robot_where_it_stands(robot, endpoint, sessions):
    with InProcWorld(robot, endpoint, Command(gait="trot", vx=80.0)) as bot:
        s, rec = observe(sessions, endpoint)
        _walked_off(bot, rec)
        t_stop = bot.sim_time()
        put(s, m.ESTOP_ENGAGE.key, m.Estop(source="test", reason="pytest"))
        assert bot.wait_sim(t_stop + 2.0), "the world stopped stepping during the estop"
        states = [st for st in rec.msgs(SIM) if st.t_s >= t_stop]
        xy = np.array([st.body_xyz_mm[:2] for st in states])
        # it stops within a short way (what the commands already in flight and the momentum
        # carry), then stays put
        assert np.linalg.norm(xy - xy[0], axis=1).max() < 25.0
        late = np.array([st.body_xyz_mm for st in states if st.t_s >= t_stop + 1.5])
        assert len(late) > 10 and np.ptp(late[:, 0]) < 1.0 and np.ptp(late[:, 1]) < 1.0
        assert max(_tilt_deg(st) for st in states) < 15.0
        assert all(st.body_xyz_mm[2] > 55 for st in states)


def test_a_killed_leg_node_halts_and_the_robot_comes_to_rest_upright(robot, endpoint, sessions):
    with InProcWorld(robot, endpoint, Command(gait="trot", vx=80.0)) as bot:
        s, rec = observe(sessions, endpoint)
        _walked_off(bot, rec)
        t_kill = bot.sim_time()
        bot.legs["fr"].close()
        assert wait_until(lambda: bot.planner.last is not None and bot.planner.last.mode == "halt", 5), "the planner did not halt"
        assert bot.wait_sim(t_kill + 2.5), "the world stopped stepping without the dead leg's commands"
        # the planner sets every live leg down
        halted = [t for t in rec.msgs(m.GAIT_TARGETS.key) if t.mode == "halt"]
        assert halted and all(getattr(halted[-1].contact, n) for n in ("fl", "rl", "rr"))
        states = [st for st in rec.msgs(SIM) if st.t_s >= t_kill]
        late = [st for st in states if st.t_s >= t_kill + 1.5]
        assert len(late) > 10
        xyz = np.array([st.body_xyz_mm for st in late])
        assert np.ptp(xyz[:, 0]) < 2.0 and np.ptp(xyz[:, 1]) < 2.0 and np.ptp(xyz[:, 2]) < 2.0, "not at rest"
        assert max(_tilt_deg(st) for st in states) < 15.0
        assert bot.world_node.waited_out > 0  # it stepped on without the dead leg


def test_walk_in_the_world_records_ground_truth_and_replays_it_beside_the_plan(robot, free_port, tmp_path):
    """`quadarm walk --world mujoco --record F --video P`: the recording holds quadarm/sim/state
    (with its schema), the replay shows the body in the world and both paths, the video exists."""
    from mcap.reader import make_reader

    from core.bus import BusOptions
    from quadarm.launch import walk
    from recordings.rerun_view import replay_to_rerun
    from tests.test_rerun import column, read_rrd, rows

    rec, png = tmp_path / "walk.mcap", tmp_path / "walk.png"
    summary = walk(robot, Command(gait="trot", vx=80.0), duration_s=2.5, bus=BusOptions(listen=[f"tcp/127.0.0.1:{free_port}"]),
                   progress=False, record=str(rec), world="mujoco", video=str(png))
    assert any(line.startswith("world (mujoco)") for line in summary.lines())
    assert png.stat().st_size > 1000 and png.read_bytes()[:4] == b"\x89PNG"
    with open(rec, "rb") as f:
        reader = make_reader(f)
        schemas = [schema for schema, _, _ in reader.iter_messages(topics=[SIM])]
    assert len(schemas) > 100
    assert b"body_xyz_mm" in schemas[0].data  # the schema travels with the recording
    result = replay_to_rerun(rec, robot, rrd=str(tmp_path / "walk.rrd"), progress=False)
    chunks = read_rrd(tmp_path / "walk.rrd")
    assert rows(chunks, "/world/sim/body") == result["per_topic"][SIM]
    assert rows(chunks, "/world/paths/achieved") > 10 and rows(chunks, "/world/paths/planned") > 10
    _, strips = column(chunks, "/world/paths/achieved", "LineStrips3D:strips")
    _, planned = column(chunks, "/world/paths/planned", "LineStrips3D:strips")
    end, plan_end = np.asarray(strips[-1][0])[-1], np.asarray(planned[-1][0])[-1]
    assert end[0] > 40.0  # it walked forward in the world
    assert abs(end[0] - plan_end[0]) < 0.25 * plan_end[0]  # about as far as the planner meant


def test_walk_world_cli(free_port, tmp_path):
    from tests.test_cli import run_script

    bus = ["--listen", f"tcp/127.0.0.1:{free_port}"]
    code, out, err = run_script("walk", "--world", "mujoco", "--gait", "crawl", "--vx", "30", "--duration", "1.5", "--quiet",
                                "--no-record", *bus)
    assert code == 0, err
    assert "world (mujoco): the body moved to" in out
    # a video needs a world, and a format it can write; both refused before anything runs
    code, _, err = run_script("walk", "--video", str(tmp_path / "a.gif"), "--duration", "1", "--no-record", *bus)
    assert code == 2 and "--world mujoco" in err
    code, _, err = run_script("walk", "--world", "mujoco", "--video", str(tmp_path / "a.mp4"), "--duration", "1", "--no-record", *bus)
    assert code == 2 and ".gif" in err and not (tmp_path / "a.mp4").exists()
