"""The `quadarm` command line, against the contract in quadarm/cli.py's docstring.

Mostly in-process through `quadarm.cli.main(argv)`; a few runs go through the installed
console script, to prove the entry point and the exit status as a shell sees them."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from leg import LegKinematics
from quadarm.cli import main
from core.spec import DEFAULT_ROBOT

QUADARM = Path(sys.executable).parent / "quadarm"
IK_HEADER = ["t1", "t2", "t3", "servo1", "servo2", "servo3", "ok", "reason"]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def run(capsys, *argv, stdin: str | None = None, monkeypatch=None):
    if stdin is not None:
        monkeypatch.setattr(sys, "stdin", io.StringIO(stdin))
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def run_script(*argv, stdin: str | None = None):
    assert QUADARM.exists(), f"console script {QUADARM} is not installed"
    p = subprocess.run([str(QUADARM), *argv], input=stdin, capture_output=True, text=True, timeout=120)
    return p.returncode, p.stdout, p.stderr


def table(out: str) -> tuple[list[str], list[list[str]]]:
    rows = list(csv.reader(io.StringIO(out)))
    return rows[0], rows[1:]


def no_traceback(err: str):
    assert "Traceback" not in err
    assert "Error:" not in err.replace("error:", "")  # no bare "SomethingError: ..." from Python


# --- fk ---------------------------------------------------------------------------------------


def test_fk_zero_pose(capsys):
    code, out, err = run(capsys, "leg", "fk", "0", "0", "0")
    assert code == 0
    header, rows = table(out)
    assert header == ["x", "y", "z"]
    assert len(rows) == 1
    np.testing.assert_allclose([float(v) for v in rows[0]], [171.45, 0.0, 30.34], atol=1e-6)


def test_fk_radians(capsys):
    code, out, _ = run(capsys, "leg", "fk", "0", "0.3", "1.2", "--rad")
    assert code == 0
    _, rows = table(out)
    np.testing.assert_allclose([float(v) for v in rows[0]], [89.61, 0.0, -68.17], atol=0.01)
    # degrees are the default: the same numbers in degrees are another pose
    _, out_deg, _ = run(capsys, "leg", "fk", "0", "0.3", "1.2")
    assert table(out_deg)[1][0] != rows[0]


def test_fk_json_lines(capsys):
    code, out, _ = run(capsys, "leg", "fk", "0", "0", "0", "--json")
    assert code == 0
    lines = out.strip().splitlines()
    assert len(lines) == 1
    rec = json.loads(lines[0])
    assert set(rec) == {"x", "y", "z"}
    assert rec["x"] == pytest.approx(171.45, abs=1e-9) and rec["z"] == pytest.approx(30.34, abs=1e-9)


def test_fk_stdin_batch(capsys, monkeypatch):
    code, out, _ = run(capsys, "leg", "fk", "-", stdin="t1,t2,t3\n0 0 0\n0, 17.19, 68.75\n", monkeypatch=monkeypatch)
    assert code == 0
    header, rows = table(out)
    assert header == ["x", "y", "z"] and len(rows) == 2


# --- ik ---------------------------------------------------------------------------------------


def test_ik_solved(capsys):
    code, out, err = run(capsys, "leg", "ik", "89.61", "0", "-68.17")
    assert code == 0
    header, rows = table(out)
    assert header == IK_HEADER
    assert len(rows) == 1
    row = rows[0]
    t = [float(v) for v in row[:3]]
    s = [float(v) for v in row[3:6]]
    assert row[6] == "true"
    np.testing.assert_allclose(s, np.add(t, 90.0), atol=1e-6)
    np.testing.assert_allclose(t, [0.0, 17.19, 68.75], atol=0.01)
    k = LegKinematics()
    np.testing.assert_allclose(k.forward(np.radians(t)), [89.61, 0.0, -68.17], atol=1e-4)


def test_ik_json(capsys):
    code, out, _ = run(capsys, "leg", "ik", "80", "10", "-70", "--json")
    assert code == 0
    rec = json.loads(out.strip())
    assert list(rec) == IK_HEADER
    assert rec["ok"] is True
    assert rec["servo2"] == pytest.approx(rec["t2"] + 90.0)


def test_ik_out_of_reach(capsys):
    code, out, err = run(capsys, "leg", "ik", "130", "0", "-72")
    assert code == 2
    header, rows = table(out)
    assert header == IK_HEADER and len(rows) == 1
    assert rows[0][6] == "false"
    assert rows[0][:6] == [""] * 6  # no angles for a target that was not solved
    assert "out of reach" in rows[0][7]
    assert "out of reach" in err and "(130, 0, -72)" in err


def test_ik_joint_limit_and_no_limits(capsys):
    code, out, err = run(capsys, "leg", "ik", "120", "0", "60")
    assert code == 2
    _, rows = table(out)
    assert rows[0][6] == "false"
    assert "t3" in rows[0][7] and "t3" in err

    code, out, err = run(capsys, "leg", "ik", "120", "0", "60", "--no-limits")
    assert code == 0
    _, rows = table(out)
    assert rows[0][6] == "true"
    t = rows[0][:3]
    assert max(abs(float(v)) for v in t) > 90.0  # it does need a joint past the limits
    code, _, err = run(capsys, "leg", "fk", *t)
    assert code == 2 and "outside the joint limits" in err  # fk checks the limits too
    code, out, _ = run(capsys, "leg", "fk", *t, "--no-limits")
    assert code == 0
    np.testing.assert_allclose([float(v) for v in table(out)[1][0]], [120.0, 0.0, 60.0], atol=1e-3)


def test_ik_stdin_batch(capsys, monkeypatch):
    text = "x,y,z\n89.61, 0, -68.17\n\n# a comment line\n80 10 -70   # trailing comment\n130,0,-72\n 100 , 0 , -60\n"
    code, out, err = run(capsys, "leg", "ik", "-", stdin=text, monkeypatch=monkeypatch)
    assert code == 2  # one row failed
    header, rows = table(out)
    assert header == IK_HEADER
    assert len(rows) == 4
    assert [r[6] for r in rows] == ["true", "true", "false", "true"]
    assert "out of reach" in rows[2][7]
    for r in (rows[0], rows[1], rows[3]):
        np.testing.assert_allclose([float(v) for v in r[3:6]], np.add([float(v) for v in r[:3]], 90.0), atol=1e-6)
    no_traceback(err)


def test_ik_stdin_all_solved_exits_0(capsys, monkeypatch):
    code, out, _ = run(capsys, "leg", "ik", "-", stdin="80 10 -70\n90 0 -65\n", monkeypatch=monkeypatch)
    assert code == 0
    assert len(table(out)[1]) == 2


def test_ik_stdin_header_after_leading_comment(capsys, monkeypatch):
    """The contract skips comments and a header line of the column names; a file that opens
    with a comment and then the header is still a header."""
    code, out, err = run(capsys, "leg", "ik", "-", stdin="# targets\nx,y,z\n80 10 -70\n", monkeypatch=monkeypatch)
    assert code == 0, err
    assert len(table(out)[1]) == 1


def test_ik_stdin_malformed(capsys, monkeypatch):
    text = "x y z\n80 10 -70\n80 10\n\nhello 1 2\n90 0 -65\n"
    code, out, err = run(capsys, "leg", "ik", "-", stdin=text, monkeypatch=monkeypatch)
    assert code == 2
    assert "line 3" in err and "line 5" in err
    assert "line 2" not in err and "line 6" not in err
    assert "hello" in err
    no_traceback(err)
    assert out == ""  # nothing solved from malformed input


def test_ik_stdin_malformed_via_script():
    code, out, err = run_script("leg", "ik", "-", stdin="80 10 -70\n1 2\nabc 0 0\n")
    assert code == 2
    assert "line 2" in err and "line 3" in err
    no_traceback(err)


def test_wrong_number_of_arguments(capsys):
    for argv in (["leg", "fk", "1", "2"], ["leg", "ik", "1", "2", "3", "4"]):
        code, out, err = run(capsys, *argv)
        assert code == 2
        assert "expected 3 numbers" in err
        no_traceback(err)
    code, _, err = run(capsys, "leg", "ik", "1", "two", "3")
    assert code == 2 and "'two'" in err
    # move takes exactly three too
    code, _, err = run(capsys, "leg", "move", "1", "2")
    assert code == 2 and "expected 3 numbers" in err
    no_traceback(err)


def test_fk_non_finite(capsys):
    code, _, err = run(capsys, "leg", "fk", "nan", "0", "0")
    assert code == 2 and "finite" in err


# --- robot description ------------------------------------------------------------------------


def test_robot_missing_file(capsys, tmp_path):
    missing = tmp_path / "nope.toml"
    code, out, err = run(capsys, "leg", "fk", "0", "0", "0", "--robot", str(missing))
    assert code == 2
    assert "nope.toml" in err and "does not exist" in err
    assert out == ""
    no_traceback(err)


def test_robot_invalid_toml(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \"x\"\n[leg\na1_mm = 3\n")
    code, out, err = run(capsys, "leg", "ik", "80", "10", "-70", "--robot", str(bad))
    assert code == 2
    assert "bad.toml" in err and "not valid TOML" in err
    no_traceback(err)


def test_robot_invalid_toml_via_script(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("= = =\n")
    code, _, err = run_script("leg", "fk", "0", "0", "0", "--robot", str(bad))
    assert code == 2
    assert "not valid TOML" in err
    no_traceback(err)


def test_robot_without_leg_table(capsys, tmp_path):
    f = tmp_path / "noleg.toml"
    f.write_text('name = "x"\n')
    code, _, err = run(capsys, "leg", "fk", "0", "0", "0", "--robot", str(f))
    assert code == 2 and "[leg]" in err
    no_traceback(err)


def test_robot_copy_works(capsys, tmp_path):
    f = tmp_path / "copy.toml"
    f.write_text(DEFAULT_ROBOT.read_text())
    code, out, _ = run(capsys, "leg", "fk", "0", "0", "0", "--robot", str(f))
    assert code == 0
    np.testing.assert_allclose([float(v) for v in table(out)[1][0]], [171.45, 0.0, 30.34], atol=1e-6)


# --- console script -----------------------------------------------------------------------------


def test_console_script_entry_point():
    code, out, err = run_script("leg", "fk", "0", "0", "0")
    assert code == 0, err
    header, rows = table(out)
    assert header == ["x", "y", "z"]
    np.testing.assert_allclose([float(v) for v in rows[0]], [171.45, 0.0, 30.34], atol=1e-6)
    code, out, err = run_script("leg", "ik", "130", "0", "-72")
    assert code == 2
    assert "out of reach" in err
    no_traceback(err)


# --- move, write, workspace, demo ---------------------------------------------------------------


def _read_csv(path: Path) -> tuple[list[str], list[dict]]:
    with open(path, newline="") as f:
        r = csv.DictReader(f)
        return list(r.fieldnames), list(r)


def test_move_writes_csv(capsys, tmp_path):
    out = tmp_path / "move.csv"
    code, stdout, err = run(capsys, "leg", "move", "80", "10", "-70", "--out", str(out))
    assert code == 0, err
    assert out.exists()
    header, rows = _read_csv(out)
    assert header[:4] == ["t_s", "t1_deg", "t2_deg", "t3_deg"]
    assert {"servo1_deg", "pulse1_us", "x_mm", "y_mm", "z_mm"} <= set(header)
    assert len(rows) >= 2
    t = np.array([float(r["t_s"]) for r in rows])
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    last = [float(rows[-1][c]) for c in ("x_mm", "y_mm", "z_mm")]
    np.testing.assert_allclose(last, [80.0, 10.0, -70.0], atol=1e-5)
    # the speed is the default 50 mm/s: about length / 50 s (the ends accelerate)
    k = LegKinematics()
    length = float(np.linalg.norm(np.subtract((80.0, 10.0, -70.0), k.forward(k.home))))
    assert length / 50.0 <= t[-1] < length / 50.0 + 0.1
    assert str(out) in err
    assert stdout == ""


def test_move_refuses_unreachable(capsys, tmp_path):
    out = tmp_path / "move.csv"
    code, _, err = run(capsys, "leg", "move", "60", "0", "-50", "--out", str(out))
    assert code == 2
    assert "(60, 0, -50)" in err
    assert not out.exists()
    no_traceback(err)


def test_move_to_stdout_and_floor_note(capsys):
    code, out, err = run(capsys, "leg", "move", "80", "0", "-80")
    assert code == 0
    header, rows = table(out)
    assert header[0] == "t_s"
    assert float(rows[-1][header.index("z_mm")]) == pytest.approx(-72.0, abs=1e-5)
    assert "floor" in err


def test_write_csv_and_png(capsys, tmp_path):
    f_csv, f_png = tmp_path / "f.csv", tmp_path / "f.png"
    code, _, err = run(capsys, "leg", "write", "HI", "--out", str(f_csv), "--png", str(f_png))
    assert code == 0, err
    header, rows = _read_csv(f_csv)
    assert "pen_down" in header and "t_s" in header
    t = np.array([float(r["t_s"]) for r in rows])
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    pen = [r["pen_down"] for r in rows]
    assert set(pen) == {"true", "false"}
    z_down = [float(r["z_mm"]) for r in rows if r["pen_down"] == "true"]
    np.testing.assert_allclose(z_down, -70.0, atol=1e-5)
    data = f_png.read_bytes()
    assert data[:8] == PNG_SIGNATURE and len(data) > 10_000
    assert "pen up" in err  # the note that -50 mm had to be lowered


def test_write_unsupported_character(capsys, tmp_path):
    f_csv = tmp_path / "f.csv"
    code, out, err = run(capsys, "leg", "write", "HI~", "--out", str(f_csv))
    assert code == 2
    assert "~" in err
    assert not f_csv.exists()
    no_traceback(err)


def test_write_too_long(capsys):
    code, _, err = run(capsys, "leg", "write", "A" * 40)
    assert code == 2 and "at most" in err


def test_workspace_png(capsys, tmp_path):
    png = tmp_path / "ws.png"
    code, out, err = run(capsys, "leg", "workspace", "--png", str(png))
    assert code == 0, err
    data = png.read_bytes()
    assert data[:8] == PNG_SIGNATURE and len(data) > 10_000
    assert str(png) in out and "cm2" in out


def test_demo(capsys, tmp_path):
    d = tmp_path / "demo"
    code, out, err = run(capsys, "leg", "demo", "--out-dir", str(d), "--text", "HI")
    assert code == 0, err
    for name in ("workspace.png", "write.png"):
        data = (d / name).read_bytes()
        assert data[:8] == PNG_SIGNATURE and len(data) > 10_000
    header, rows = _read_csv(d / "write.csv")
    assert "pen_down" in header and len(rows) > 10
    assert "refused" in out  # the seed's unreachable targets are reported, not solved
    assert "strays" in out


def test_node_legs_refuses_a_bad_list_and_the_locked_bus(capsys, tmp_path):
    for spec, why in (("fl,xx", "no leg 'xx'"), ("fl,fl", "a leg is given twice"), ("", "no leg ''")):
        code, out, err = run(capsys, "node", "legs", spec, "--duration", "0.1")
        assert code == 2 and why in err and "give legs from fl, fr, rl, rr" in err, err
        no_traceback(err)
    code, out, err = run(capsys, "node", "legs", "--secure", str(tmp_path / "profile"), "--duration", "0.1")
    assert code == 2 and "its own identity" in err and "quadarm node leg NAME" in err, err
    no_traceback(err)
