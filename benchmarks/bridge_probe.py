"""A bridge process for benchmarks/latency.py: ``quadarm node bridge ARGS`` that also keeps the
arrival of every servo command it is given (its targets seq, its targets stamp and the arrival,
CLOCK_MONOTONIC ns, as the bridge's own latency takes them) and writes them when it exits to the
file named by $QUADARM_BENCH_ARRIVALS (numpy .npy, one int64 row per command).

So the tick -> four servo commands latency is measured where the commands arrive, by the
processes they are for, with no other subscriber of the commands on the bus (a measuring session
subscribed to them makes the leg nodes send each command twice, and wakes a process more than
the robot's five times a tick on the same cores). The node code is whatever ``bridge.node`` imports as (PYTHONPATH:
this checkout, or a baseline's).

    QUADARM_BENCH_ARRIVALS=/tmp/fl.npy python benchmarks/bridge_probe.py node bridge fl --connect tcp/127.0.0.1:7447
"""

from __future__ import annotations

import atexit
import os
import sys

import numpy as np

from bridge.node import BridgeNode
from core import messages as m
from quadarm.cli import main

_rows: list[tuple[int, int, int]] = []
_on_servo = BridgeNode._on_servo


def _kept(self, key, msg):
    _rows.append((msg.targets_seq, msg.targets_stamp_ns, m.now_ns()))  # the bus clock, as the bridge's own
    _on_servo(self, key, msg)


def _write(path: str) -> None:
    np.save(path, np.array(_rows, dtype=np.int64).reshape(-1, 3))


if __name__ == "__main__":
    BridgeNode._on_servo = _kept
    atexit.register(_write, os.environ["QUADARM_BENCH_ARRIVALS"])
    sys.exit(main(sys.argv[1:]))
