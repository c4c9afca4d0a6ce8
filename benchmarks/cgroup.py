"""A CPU cap for one process tree: a cgroup that lets its processes use a share of one core
(the stand-in for a small board in `benchmarks/cpu.py`).

Two layouts exist. cgroup v2 (one hierarchy, ``cgroup.controllers`` at its root listing
``cpu``): the cap is ``cpu.max`` = "QUOTA PERIOD" (microseconds) and processes go into
``cgroup.procs``; the parent must delegate the controller (``+cpu`` in its
``cgroup.subtree_control``). cgroup v1 (a ``cpu`` controller mounted on its own, e.g.
``/sys/fs/cgroup/cpu``): ``cpu.cfs_period_us`` and ``cpu.cfs_quota_us``, processes into
``cgroup.procs`` (``tasks`` on kernels without it). Either way children inherit the cgroup,
and the folder is removed with rmdir once it is empty. Making one needs root (or a delegated
subtree): without it, `find_layout` and `CpuCap` say why in a `CgroupUnavailable`.

    with CpuCap(0.25) as cap:                      # 25 % of one core
        p = subprocess.Popen(cmd, preexec_fn=cap.join_self)
        ...
        print(cap.throttled())
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

CGROUP_ROOT = Path("/sys/fs/cgroup")
PERIOD_US = 100_000


class CgroupUnavailable(RuntimeError):
    """No CPU cap can be made here, and why (not root, no cpu controller, ...)."""


@dataclass(frozen=True)
class Layout:
    version: int  # 1 or 2
    base: Path  # the folder new cgroups are made in


def find_layout(root: Path = CGROUP_ROOT) -> Layout:
    """Where a CPU-capped cgroup can be made under ``root`` (a cgroup mount point), or
    CgroupUnavailable saying what was looked for."""
    root = Path(root)
    looked = []
    for base in (root, root / "unified"):  # pure v2, or the v2 half of a hybrid mount
        ctl = base / "cgroup.controllers"
        if ctl.exists():
            if "cpu" in ctl.read_text().split():
                return Layout(2, base)
            looked.append(f"{ctl} does not list cpu")
    for name in ("cpu", "cpu,cpuacct", "cpuacct,cpu"):
        base = root / name
        if (base / "cpu.cfs_quota_us").exists():
            return Layout(1, base)
    looked.append(f"no {root}/cpu/cpu.cfs_quota_us (cgroup v1)")
    raise CgroupUnavailable("no cgroup with a cpu controller: " + "; ".join(looked))


class CpuCap:
    """A cgroup capped at ``share`` of one core (0.25: 25 ms of CPU in every 100 ms period,
    whatever the number of cores). Made on __enter__ (or `create`), removed on __exit__."""

    def __init__(self, share: float, name: str | None = None, root: Path = CGROUP_ROOT, period_us: int = PERIOD_US,
                 weight: int | None = None):
        """``weight``: the group's CPU weight against the rest of the machine (v2 ``cpu.weight``,
        1..10000, default 100; v1 ``cpu.shares`` = weight x 1024 / 100); None: the kernel's default.
        The cap stays the cap; the weight only decides who runs first while both want a core."""
        if not 0 < share:
            raise ValueError(f"share must be positive, got {share}")
        if weight is not None and not 1 <= weight <= 10000:
            raise ValueError(f"weight is 1..10000 (cgroup v2's cpu.weight; the default is 100), got {weight}")
        self.weight = weight
        self.share = share
        self.period_us = int(period_us)
        self.quota_us = max(1000, int(round(share * self.period_us)))  # the kernel's minimum quota is 1 ms
        self.root = Path(root)
        self.name = name or f"quadarm-cap-{os.getpid()}"
        self.layout: Layout | None = None
        self.path: Path | None = None

    # -- making and removing ----------------------------------------------------------------------

    def settings(self) -> dict[str, str]:
        """The files to write in the new folder, in order, and what goes in each."""
        if self.layout is None:
            raise RuntimeError("no layout yet: create() first")
        w = {} if self.weight is None else \
            {"cpu.weight": str(self.weight)} if self.layout.version == 2 else {"cpu.shares": str(self.weight * 1024 // 100)}
        if self.layout.version == 2:
            return {"cpu.max": f"{self.quota_us} {self.period_us}", **w}
        return {"cpu.cfs_period_us": str(self.period_us), "cpu.cfs_quota_us": str(self.quota_us), **w}

    def create(self) -> "CpuCap":
        self.layout = find_layout(self.root)
        if os.geteuid() != 0 and not os.access(self.layout.base, os.W_OK):
            raise CgroupUnavailable(f"cgroups need root here: {self.layout.base} is not writable by uid {os.geteuid()}")
        if self.layout.version == 2:
            self._delegate_cpu(self.layout.base)
        path = self.layout.base / self.name
        try:
            path.mkdir()
        except FileExistsError:
            pass  # a leftover of an interrupted run: reuse it (its settings are written again)
        except OSError as e:
            raise CgroupUnavailable(f"cannot make the cgroup {path}: {e}") from None
        self.path = path
        try:
            for f, v in self.settings().items():
                (path / f).write_text(v)
        except OSError as e:
            self.remove()
            raise CgroupUnavailable(f"cannot set the CPU cap in {path}: {e}") from None
        return self

    @staticmethod
    def _delegate_cpu(base: Path) -> None:
        ctl = base / "cgroup.subtree_control"
        if "cpu" in ctl.read_text().split():
            return
        try:
            ctl.write_text("+cpu")
        except OSError as e:
            raise CgroupUnavailable(f"cannot enable the cpu controller for child cgroups ({ctl}: {e})") from None

    def procs_file(self) -> Path:
        if self.path is None:
            raise RuntimeError("no cgroup yet: create() first")
        procs = self.path / "cgroup.procs"
        return procs if procs.exists() or self.layout.version == 2 else self.path / "tasks"

    def join(self, pid: int) -> None:
        """Move a process (all its threads) into the cgroup; its children are born in it."""
        self.procs_file().write_text(str(pid))

    def join_self(self) -> None:
        """Move the calling process in: a ``preexec_fn`` puts a child in before it runs."""
        self.join(os.getpid())

    def members(self) -> list[int]:
        return [int(x) for x in self.procs_file().read_text().split()]

    def remove(self, timeout_s: float = 5.0) -> None:
        """rmdir the cgroup; it must be empty (a process just killed may take a moment to leave)."""
        if self.path is None:
            return
        end = time.monotonic() + timeout_s
        while True:
            try:
                self.path.rmdir()
                break
            except FileNotFoundError:
                break
            except OSError:
                if time.monotonic() >= end:
                    raise
                time.sleep(0.05)
        self.path = None

    # -- what it did --------------------------------------------------------------------------------

    def stat(self) -> dict[str, int]:
        """cpu.stat as numbers: v1 nr_periods, nr_throttled, throttled_time (ns); v2 the same
        counts with usage_usec and throttled_usec."""
        out = {}
        for line in (self.path / "cpu.stat").read_text().splitlines():
            k, _, v = line.partition(" ")
            if v.strip().lstrip("-").isdigit():
                out[k] = int(v)
        return out

    def throttled(self) -> tuple[int, int, float]:
        """(periods, periods throttled, seconds throttled) so far."""
        s = self.stat()
        secs = s["throttled_usec"] / 1e6 if "throttled_usec" in s else s.get("throttled_time", 0) / 1e9
        return s.get("nr_periods", 0), s.get("nr_throttled", 0), secs

    def describe(self) -> str:
        v = self.layout.version if self.layout else "?"
        return (f"cgroup v{v} {self.path}: {self.quota_us} us of CPU every {self.period_us} us "
                f"({100.0 * self.quota_us / self.period_us:g} % of one core)"
                + (f", weight {self.weight} (the default is 100)" if self.weight is not None else ""))

    def __enter__(self) -> "CpuCap":
        return self.create()

    def __exit__(self, *exc) -> None:
        self.remove()
