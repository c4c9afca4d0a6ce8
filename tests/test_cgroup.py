"""The CPU cap of benchmarks/cpu.py (benchmarks/cgroup.py): which cgroup layout it finds and
what it writes, on fake cgroup trees; then, as root, a real cap that throttles a busy child.
CI runs as root (CI=true): there a missing cgroup fails instead of skipping."""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location("bench_cgroup", Path(__file__).resolve().parents[1] / "benchmarks" / "cgroup.py")
cg = sys.modules["bench_cgroup"] = importlib.util.module_from_spec(_spec)  # (its dataclasses look their module up)
_spec.loader.exec_module(cg)


def fake_v1(root: Path) -> Path:
    cpu = root / "cpu"
    cpu.mkdir(parents=True)
    for f, v in (("cpu.cfs_period_us", "100000"), ("cpu.cfs_quota_us", "-1"), ("cgroup.procs", ""), ("tasks", "")):
        (cpu / f).write_text(v)
    return cpu


def fake_v2(root: Path, controllers: str = "cpuset cpu io memory pids") -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "cgroup.controllers").write_text(controllers + "\n")
    (root / "cgroup.subtree_control").write_text("")
    return root


def test_v1_layout_period_quota_and_procs(tmp_path):
    cpu = fake_v1(tmp_path)
    assert cg.find_layout(tmp_path) == cg.Layout(1, cpu)
    cap = cg.CpuCap(0.25, name="t", root=tmp_path).create()
    try:
        assert cap.path == cpu / "t"
        assert (cap.path / "cpu.cfs_period_us").read_text() == "100000"
        assert (cap.path / "cpu.cfs_quota_us").read_text() == "25000"
        (cap.path / "cgroup.procs").write_text("")  # the kernel makes it in a real cgroup
        cap.join(4242)
        assert (cap.path / "cgroup.procs").read_text() == "4242"
        assert "25 % of one core" in cap.describe()
    finally:
        shutil.rmtree(cap.path)


def test_v1_without_cgroup_procs_writes_tasks(tmp_path):
    fake_v1(tmp_path)
    cap = cg.CpuCap(0.5, name="t", root=tmp_path).create()
    try:
        assert cap.procs_file().name == "tasks"  # an old kernel: no cgroup.procs in the new folder
        assert (cap.path / "cpu.cfs_quota_us").read_text() == "50000"
    finally:
        shutil.rmtree(cap.path)


def test_v2_layout_delegates_cpu_and_writes_cpu_max(tmp_path):
    root = fake_v2(tmp_path / "cg")
    assert cg.find_layout(root) == cg.Layout(2, root)
    cap = cg.CpuCap(0.25, name="t", root=root).create()
    try:
        assert (root / "cgroup.subtree_control").read_text() == "+cpu"
        assert (cap.path / "cpu.max").read_text() == "25000 100000"
        assert cap.procs_file() == cap.path / "cgroup.procs"
    finally:
        shutil.rmtree(cap.path)


def test_a_weight_is_cpu_weight_in_v2_and_cpu_shares_in_v1_and_only_when_asked(tmp_path):
    root = fake_v2(tmp_path / "cg")
    cap = cg.CpuCap(0.25, name="t", root=root, weight=1000).create()
    try:
        assert (cap.path / "cpu.weight").read_text() == "1000" and (cap.path / "cpu.max").read_text() == "25000 100000"
        assert "weight 1000" in cap.describe()
    finally:
        shutil.rmtree(cap.path)
    fake_v1(tmp_path / "v1")
    cap = cg.CpuCap(0.25, name="t", root=tmp_path / "v1", weight=1000).create()
    try:
        assert (cap.path / "cpu.shares").read_text() == "10240"
    finally:
        shutil.rmtree(cap.path)
    cap = cg.CpuCap(0.25, name="u", root=tmp_path / "v1").create()
    try:
        assert not (cap.path / "cpu.shares").exists() and cap.describe().endswith("% of one core)")
    finally:
        shutil.rmtree(cap.path)
    with pytest.raises(ValueError, match="weight is 1..10000"):
        cg.CpuCap(0.25, weight=0)


def test_a_hybrid_mount_uses_whichever_half_has_the_cpu_controller(tmp_path):
    fake_v2(tmp_path / "a" / "unified", controllers="")  # this machine: cpu is bound to v1
    cpu = fake_v1(tmp_path / "a")
    assert cg.find_layout(tmp_path / "a") == cg.Layout(1, cpu)
    unified = fake_v2(tmp_path / "b" / "unified", controllers="cpu memory")
    fake_v1(tmp_path / "b")
    assert cg.find_layout(tmp_path / "b") == cg.Layout(2, unified)


def test_no_cpu_controller_says_what_was_looked_for(tmp_path):
    fake_v2(tmp_path, controllers="memory pids")
    with pytest.raises(cg.CgroupUnavailable, match="does not list cpu.*cgroup v1"):
        cg.find_layout(tmp_path)
    with pytest.raises(cg.CgroupUnavailable):
        cg.CpuCap(0.25, root=tmp_path).create()


def test_quota_has_the_kernels_minimum_and_a_share_must_be_positive():
    assert cg.CpuCap(0.001).quota_us == 1000
    assert cg.CpuCap(1.5).quota_us == 150000  # more than a core: more than one period per period
    with pytest.raises(ValueError):
        cg.CpuCap(0.0)


def test_a_real_cap_throttles_a_busy_child_and_is_removed():
    try:
        layout = cg.find_layout()
    except cg.CgroupUnavailable as e:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI runs as root with cgroups, and none was found: {e}")
        pytest.skip(f"no cgroup here: {e}")
    if os.geteuid() != 0 and not os.access(layout.base, os.W_OK):
        if os.environ.get("CI") == "true":
            pytest.fail("CI runs as root; this test needs root to make a cgroup")
        pytest.skip("making a cgroup needs root")
    with cg.CpuCap(0.05, name=f"quadarm-test-{os.getpid()}") as cap:  # 5 ms of CPU every 100 ms
        path = cap.path
        child = subprocess.Popen([sys.executable, "-c", "import time\nend = time.monotonic() + 0.6\nwhile time.monotonic() < end: pass"],
                                 preexec_fn=cap.join_self)
        try:
            mine = Path(f"/proc/{child.pid}/cgroup").read_text()
            assert cap.name in mine, mine
            assert child.pid in cap.members()
        finally:
            child.wait(30)
        periods, throttled, secs = cap.throttled()
        assert throttled > 0 and secs > 0, (periods, throttled, secs)  # the cap held it back
    assert not path.exists(), "the cgroup is removed on exit"
