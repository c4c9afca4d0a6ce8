"""The firmware's frame codec (firmware/quadarm_leg/proto.c) compiled for the host: the shared
test vectors byte for byte, a long random test, and libFuzzer (clang)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from bridge.sim import build

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"
BUILD = FIRMWARE / "build"
VECTORS = FIRMWARE / "vectors.txt"


@pytest.fixture(scope="module")
def built():
    build(("host", "fuzz", "build/fuzz-seeds/.stamp"))  # one make at a time (test workers run in parallel)


def count(kind: str, text: str) -> int:
    return sum(1 for line in text.splitlines() if line.startswith(kind + " "))


def test_the_codec_decodes_and_encodes_every_shared_vector_byte_for_byte(built):
    r = subprocess.run([str(BUILD / "test_proto"), str(VECTORS)], capture_output=True, text=True, timeout=30)
    text = VECTORS.read_text()
    assert r.returncode == 0, r.stderr
    assert f"vectors: {count('ok', text)} ok, {count('bad', text)} bad, 0 failures" in r.stdout, r.stdout


def test_the_vectors_hold_the_worked_example_of_protocol_md():
    spec = (FIRMWARE / "PROTOCOL.md").read_text()
    wire = re.search(r"^\s+wire\s+((?:[0-9a-f]{2} )+00)$", spec, re.M).group(1).replace(" ", "")
    assert re.search(rf"^ok \S+ {wire} 03 1 dc05dc05dc05 pulse_us=1500/1500/1500$", VECTORS.read_text(), re.M), wire


def test_a_wrong_vector_is_caught_and_named(built, tmp_path):
    lines = VECTORS.read_text().splitlines()
    i = next(n for n, line in enumerate(lines) if line.startswith("ok set_pulses_1500 "))
    lines[i] = lines[i].replace("dc05dc05dc05cbf2", "dc05dc05dc05cbf3", 1)  # the wire's CRC, not the payload's
    wrong = tmp_path / "vectors.txt"
    wrong.write_text("\n".join(lines) + "\n")
    r = subprocess.run([str(BUILD / "test_proto"), str(wrong)], capture_output=True, text=True, timeout=30)
    assert r.returncode == 1 and "set_pulses_1500" in r.stderr, (r.returncode, r.stderr)


def test_random_frames_survive_round_trips_and_mutants_are_refused(built):
    r = subprocess.run([str(BUILD / "test_proto"), "--random", "300000"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "0 failures" in r.stdout, r.stdout + r.stderr


def test_libfuzzer_finds_no_fault_in_the_decoder(built, tmp_path):
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    r = subprocess.run([str(BUILD / "fuzz_proto"), "-runs=1000000", "-max_total_time=20", "-max_len=96", "-seed=1",
                        f"-artifact_prefix={tmp_path}/", str(corpus), str(BUILD / "fuzz-seeds")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-3000:]
    done = re.search(r"^Done (\d+) runs", r.stderr, re.M)
    assert done and int(done.group(1)) >= 100_000, r.stderr[-1000:]
