"""Playing a recording back onto the bus, with its original timing (like a ROS bag play).

By default only what *commands* the robot is replayed: the planner's foot targets and the
estop. Only the bus's own channels (JSON) can go back onto it: the 3D channels a recording holds
for Foxglove (protobuf, `recordings.foxglove_scene`) are never published. The leg nodes then solve and check every target again, and the bridges drive the
servos, real or simulated, with every safety check on. Recorded servo commands are not
replayed unless asked for (``--topics 'quadarm/leg/*/servo'``), because they would go
around the leg nodes' checks.

Each replayed message keeps its payload and its ``seq``; its ``stamp_ns`` is set to the
moment it is published again (the replayer is its publisher now), so that latencies measured
downstream stay true.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import zenoh
from mcap.reader import make_reader

from core import messages as m

from .recorder import time_window

DEFAULT_TOPICS = (m.GAIT_TARGETS.key, m.ESTOP_ENGAGE.key, m.ESTOP_RELEASE.key)


def _restamp(key: str, payload: bytes) -> bytes:
    topic = m.topic_for_key(key)
    if topic is None:
        return payload
    try:
        msg = m.decode(payload, topic.type)
    except m.DecodeError:
        return payload  # replayed as it was recorded: the nodes will drop and report it
    msg.stamp_ns = m.now_ns()
    return m.encode(msg)


def replay_to_bus(path: str | Path, session, topics: list[str] | None = None, speed: float = 1.0,
                  start_s: float | None = None, end_s: float | None = None, progress: bool = True) -> dict:
    """Publish the recorded messages whose topics match ``topics`` (key expressions; default
    DEFAULT_TOPICS) at their recorded log times, scaled by 1/speed. Returns counts and the
    timing error (how late each message went out against its schedule)."""
    if not speed > 0:
        raise ValueError(f"speed must be positive, got {speed}")
    exprs = [zenoh.KeyExpr(t) for t in (topics or DEFAULT_TOPICS)]
    replayed: dict[int, bool] = {}  # per channel id: is it replayed
    pubs: dict[str, zenoh.Publisher] = {}
    sent: dict[str, int] = {}
    late_ns: list[int] = []
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        t_first = summary.statistics.message_start_time if summary and summary.statistics else None
        kwargs = time_window(t_first, start_s, end_s)
        bar = None
        if progress:
            from tqdm import tqdm

            total = summary.statistics.message_count if summary and summary.statistics else None
            bar = tqdm(total=total, unit="msg", file=sys.stderr, leave=False, desc="replay to bus")
        t0_log = None
        t0_wall = None
        for _, channel, message in reader.iter_messages(log_time_order=True, **kwargs):
            if bar is not None:
                bar.update(1)
            key = channel.topic
            wanted = replayed.get(channel.id)
            if wanted is None:
                wanted = replayed[channel.id] = channel.message_encoding == "json" and any(e.intersects(zenoh.KeyExpr(key)) for e in exprs)
            if not wanted:
                continue
            if t0_log is None:
                t0_log, t0_wall = message.log_time, time.monotonic_ns()
            due = t0_wall + int((message.log_time - t0_log) / speed)
            now = time.monotonic_ns()
            if due > now:
                time.sleep((due - now) / 1e9)
            pub = pubs.get(key)
            if pub is None:
                pub = pubs[key] = session.declare_publisher(key)
            pub.put(_restamp(key, message.data))
            late_ns.append(time.monotonic_ns() - due)
            sent[key] = sent.get(key, 0) + 1
        if bar is not None:
            bar.close()
    for p in pubs.values():
        p.undeclare()
    late = sorted(late_ns)
    return {
        "messages": sum(sent.values()),
        "per_topic": sent,
        "late_ms_p50": late[len(late) // 2] / 1e6 if late else 0.0,
        "late_ms_max": late[-1] / 1e6 if late else 0.0,
    }
