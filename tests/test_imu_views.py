"""The body's attitude in the viewers: rerun draws the body's frame turned by quadarm/attitude
(roll and pitch estimated, the heading the planner's) and plots roll and pitch; the shipped
Foxglove layout plots them too."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from core import messages as m
from recordings.foxglove_view import LAYOUT_FILE, layout
from recordings.rerun_view import replay_to_rerun
from tests.test_rerun import DT, T0, McapOut, column, read_rrd, rows

ROOT = Path(__file__).resolve().parents[1]


def test_rerun_draws_the_body_frame_turned_by_the_attitude_and_plots_roll_and_pitch(tmp_path, robot):
    path = tmp_path / "attitude.mcap"
    out = McapOut(path)
    for i in range(20):
        t = T0 + i * DT
        out.msg(m.GAIT_TARGETS.key, m.FootTargets(
            gait="trot", mode="stand", feet=m.PerLeg3(*(tuple(map(float, robot.stance_foot_mm)),) * 4),
            contact=m.PerLegBool(True, True, True, True), phase=0.0, leg_phase=m.PerLegFloat(0, 0, 0, 0), margin_mm=5.0,
            com_xy=(0.0, 0.0), body_xyz=(10.0, 0.0, 70.0), body_rpy=(0.0, 0.0, 0.5), velocity=(0.0, 0.0, 0.0)), t)
        out.msg(m.ATTITUDE.key, m.Attitude(roll=math.radians(i), pitch=-0.1, yaw=0.0, rate=(0.0, 0.0, 0.0),
                                           tilt=0.1), t + 1_000_000)
    out.close()
    replay_to_rerun(path, robot, rrd=str(tmp_path / "a.rrd"), progress=False)
    chunks = read_rrd(tmp_path / "a.rrd")
    assert rows(chunks, "/world/attitude") == 20 and rows(chunks, "static:/world/attitude/axes") == 1
    _, roll = column(chunks, "/plots/attitude/roll_deg", "Scalars:scalars")
    _, pitch = column(chunks, "/plots/attitude/pitch_deg", "Scalars:scalars")
    assert [r[0] for r in roll] == pytest.approx(list(range(20))) and pitch[-1][0] == pytest.approx(math.degrees(-0.1))
    _, quat = column(chunks, "/world/attitude", "Transform3D:quaternion")
    x, y, z, w = quat[-1][0]  # roll 19 deg, pitch -0.1 rad, the planner's heading 0.5 rad
    assert z == pytest.approx(math.sin(0.25), abs=0.06) and not np.isclose(x, 0.0)
    _, commands = column(chunks, "/log/commands", "TextLog:text") if "/log/commands" in chunks else (None, [])
    assert not any("attitude" in c[0] for c in commands)  # not written out as a command


def test_the_shipped_foxglove_layout_plots_roll_and_pitch():
    shipped = json.loads((ROOT / LAYOUT_FILE).read_text())
    assert shipped == layout()
    paths = [p["value"] for p in shipped["configById"]["Plot!attitude"]["paths"]]
    assert paths == [f"{m.ATTITUDE.key}.roll", f"{m.ATTITUDE.key}.pitch"]
    assert "Plot!attitude" in json.dumps(shipped["layout"])
