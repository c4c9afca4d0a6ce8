"""quadarm plot: the gait timing diagram and the margin plot of a recording, made from
recordings/sample.mcap (7 s of trot, then crawl) through the CLI."""

from __future__ import annotations

import contextlib
import io
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from quadarm import cli
from recordings import plots

SAMPLE = Path(__file__).resolve().parent.parent / "recordings" / "sample.mcap"


def run(*argv: str) -> tuple[int, str, str]:
    o, e = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        code = cli.main(["plot", *argv])
    return code, o.getvalue(), e.getvalue()


def test_the_command_makes_both_pictures_from_the_sample(tmp_path):
    code, out, err = run(str(SAMPLE), "--out", str(tmp_path / "p"))
    assert code == 0, err
    for name in ("gait-timing.png", "margin.png"):
        data = (tmp_path / "p" / name).read_bytes()
        assert data.startswith(b"\x89PNG") and len(data) > 10_000, name
    assert "676 planner ticks over 7.0 s (trot 0.0-4.5 s, stand 4.5-4.6 s, crawl 4.6-7.0 s)" in out


def test_the_svg_timing_diagram_draws_each_legs_stance_from_the_targets(tmp_path):
    code, _, err = run(str(SAMPLE), "--out", str(tmp_path), "--format", "svg")
    assert code == 0, err
    ns = "{http://www.w3.org/2000/svg}"
    labels = ["".join(t.itertext()) for t in ET.parse(tmp_path / "gait-timing.svg").getroot().iter(f"{ns}text")]
    assert {"fl", "fr", "rl", "rr", "trot", "crawl"} <= set(labels)
    assert (tmp_path / "margin.svg").exists()


def test_the_walk_read_from_the_sample_is_a_trot_then_a_crawl():
    walk = plots.read_walk(SAMPLE)
    spans = walk.gait_spans()
    assert [g for g, _, _ in spans] == ["trot", "stand", "crawl"]
    trot = (walk.t_s > 1.0) & (walk.t_s < 4.0)
    crawl = walk.t_s > 5.0
    # the trot's diagonal pairs share their contact; the crawl never lifts two feet at once
    c = walk.contact
    legs = {n: i for i, n in enumerate(("fl", "fr", "rl", "rr"))}
    assert np.array_equal(c[trot, legs["fl"]], c[trot, legs["rr"]])
    assert np.array_equal(c[trot, legs["fr"]], c[trot, legs["rl"]])
    assert c[crawl].sum(axis=1).min() >= 3
    # the crawl keeps its 10 mm margin; a trot on two feet has none
    assert walk.margin_mm[crawl].min() >= 10.0 - 1e-6
    assert walk.margin_mm[trot].min() < 0
    runs = walk.stance_runs(legs["fl"])
    assert all(d > 0 for _, d in runs) and len(runs) >= 8


def test_a_file_that_is_no_recording_is_refused_in_one_line(tmp_path):
    bad = tmp_path / "notes.mcap"
    bad.write_text("not a recording")
    code, _, err = run(str(bad), "--out", str(tmp_path))
    assert code == 2 and "is not an MCAP recording" in err and err.count("\n") == 1, err
    code, _, err = run(str(tmp_path / "missing.mcap"), "--out", str(tmp_path))
    assert code == 2 and "does not exist" in err
    code, _, err = run(str(SAMPLE), "--out", str(tmp_path), "--source", "rex")
    assert code == 2 and "holds no foot targets of robot rex" in err
    assert not (tmp_path / "gait-timing.png").exists()
