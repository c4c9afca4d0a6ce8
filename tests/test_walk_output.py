"""What `quadarm walk` tells its user, through the installed command: the progress line (the
static margin only where there is one), and the summary (where it went, signed; what a scaled
command was scaled to; that a stand walks no speed; the developers' latency behind --verbose;
how to look at what it wrote)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

QUADARM = Path(sys.executable).parent / "quadarm"


def walk(endpoint, *argv, cwd=None) -> tuple[str, str]:
    r = subprocess.run([str(QUADARM), "walk", "--listen", endpoint, *argv], capture_output=True, text=True,
                       timeout=120, cwd=cwd)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout, r.stderr


def progress(err: str) -> list[str]:
    """The progress line's states, as drawn (tqdm redraws the line after a carriage return)."""
    return [s.strip() for s in re.split(r"[\r\n]", err) if re.search(r"(trot|crawl)/\w+ x ", s)]


def test_the_trot_progress_says_when_no_static_margin_applies_and_the_summary_walked_backwards_signed(endpoint):
    out, err = walk(endpoint, "--gait", "trot", "--vx", "-60", "--duration", "2", "--no-record")
    shown = progress(err)
    assert shown, err
    assert not [s for s in shown if "margin -" in s], "a negative margin reads as 'about to fall'"
    two = [s for s in shown if "2 feet down" in s]
    assert two and all(s.endswith("2 feet down, stepping (no static margin)") for s in two), shown
    walked = re.search(r"walked x (-?\d+) mm, y (-?\d+) mm", out)
    assert walked, out
    assert int(walked[1]) < -20 and abs(int(walked[2])) < 5, walked[0]  # backwards: x negative
    assert "targets -> servo command" not in out, "latency is for --verbose"


def test_the_crawl_progress_shows_its_margin(endpoint):
    _, err = walk(endpoint, "--gait", "crawl", "--vx", "30", "--duration", "2.5", "--no-record")
    margins = [re.search(r"([34]) feet down, margin (-?\d+) mm", s) for s in progress(err)]
    assert any(margins), progress(err)


def test_a_scaled_command_says_the_speed_it_was_scaled_to_and_verbose_shows_the_latency(endpoint):
    out, _ = walk(endpoint, "--vx", "1000", "--duration", "1.5", "--no-record", "--quiet", "--verbose")
    line = re.search(r"speed: asked vx 1000 mm/s.*; scaled by ([\d.]+) to vx (\d+) mm/s", out)
    assert line, out
    scale, vx = float(line[1]), int(line[2])
    assert 0 < scale < 1 and 0 < vx < 1000 and abs(vx - 1000 * scale) <= 5, line[0]
    assert re.search(r"targets -> servo command at the bridges: p50 [\d.]+ ms", out), out


def test_stand_says_it_ignores_the_speed_and_the_summary_says_how_to_view_what_it_wrote(endpoint, tmp_path):
    rrd, mcap = tmp_path / "w.rrd", tmp_path / "w.mcap"
    out, _ = walk(endpoint, "--gait", "stand", "--vx", "60", "--duration", "1", "--quiet", "--rrd", str(rrd),
                  "--record", str(mcap))
    assert "gait stand: the robot stands, the speed asked (vx 60 mm/s" in out and "is not walked" in out, out
    assert "walked x 0 mm, y 0 mm" in out, out
    view = [ln for ln in out.splitlines() if f"rerun {rrd}" in ln or f"open {mcap} in Foxglove" in ln]
    assert len(view) == 2, out
    viewer = view[0].split()[2]  # "view it: VIEWER FILE ..."
    assert Path(viewer).exists() and Path(viewer).name == "rerun", view[0]
    assert rrd.stat().st_size > 0 and mcap.stat().st_size > 0
