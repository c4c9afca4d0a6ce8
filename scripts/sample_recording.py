"""Make the sample recording that ships in recordings/: the default robot trots forward for
3.5 s, then changes to a crawl for 3.5 s, on virtual servos. Run, from the
repository root: .venv/bin/python scripts/sample_recording.py"""

from __future__ import annotations

import threading
import time
from pathlib import Path

from gait.planner import Command
from core import messages as m
from core.bus import BusOptions, Node, Repeater
from quadarm.launch import walk
from gait.robot import Robot

OUT = Path(__file__).resolve().parents[1] / "recordings" / "sample.mcap"


def main(out: Path = OUT, listen: str = "tcp/127.0.0.1:7449") -> None:
    robot = Robot.load()
    holder = {}

    def on_start(session) -> None:
        node = holder["node"] = Node(session, "sample")
        holder["repeat"] = Repeater(node)

        def later():
            time.sleep(3.5)
            holder["repeat"].set(m.CMD_VELOCITY.key, m.VelocityCommand(vx=30.0, gait="crawl"))  # repeated: a lease

        threading.Thread(target=later, daemon=True).start()

    def on_stop() -> None:
        holder["repeat"].close()
        holder["node"].close()

    summary = walk(robot, Command(vx=60.0, gait="trot"), 7.0, bus=BusOptions(listen=[listen]), progress=False,
                   on_start=on_start, record=str(out), on_stop=on_stop)
    print("\n".join(summary.lines()))


if __name__ == "__main__":
    main()
