"""Playing a recording back onto the bus, with its original timing (like a ROS bag play).

By default only what *commands* the robot is replayed: the planner's foot targets and the
estop's engage. A recorded estop release is never replayed unless asked for (``release_estop``,
``--release-estop``): replaying a recording must not let a live robot's estop go. Targets are
never replayed while a planner is alive in the robot replayed to: the two would fight for the
legs (the replay refuses, `core.bus.AlreadyAlive`), nor servo commands while that leg's node is. Only the bus's own channels (JSON) can go back onto it: the 3D channels a recording holds
for Foxglove (protobuf, `recordings.foxglove_scene`) are never published. The leg nodes then solve and check every target again, and the bridges drive the
servos, real or simulated, with every safety check on. Recorded servo commands are not
replayed unless asked for (``--topics 'quadarm/leg/*/servo'``), because they would go
around the leg nodes' checks.

Each replayed message keeps its payload and its ``seq``; its ``stamp_ns`` is set to the
moment it is published again (the replayer is its publisher now), so that latencies measured
downstream stay true.

Namespaces: the topics are chosen as a robot with no namespace has them (quadarm/...), whoever
was recorded, and go out as the session's robot's keys (`core.bus.NamespacedSession`): a
recording of robot rex replayed on a session of robot ada drives ada. A recording of several
robots needs ``source``, the one to replay.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import zenoh
from mcap.reader import make_reader

from core import messages as m
from core.bus import PLANNER, namespace_of, refuse_alive

from .recorder import time_window

DEFAULT_TOPICS = (m.GAIT_TARGETS.key, m.ESTOP_ENGAGE.key)
FIGHT = ("replayed foot targets would fight it for the legs; stop it first (the leg nodes alone follow a replay: "
         "quadarm node legs), or replay to another robot: --namespace NAME")
SERVO_FIGHT = ("replayed servo commands would reach its bridge beside that leg node's own; stop the leg node first, "
               "or replay to another robot: --namespace NAME")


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
                  start_s: float | None = None, end_s: float | None = None, progress: bool = True,
                  source: str | None = None, release_estop: bool = False) -> dict:
    """Publish the recorded messages whose topics match ``topics`` (key expressions of a robot
    with no namespace; default DEFAULT_TOPICS) at their recorded log times, scaled by 1/speed,
    on the session's robot's keys. ``source``: the recorded robot to replay (its namespace, ""
    for the one with none), needed when the recording holds several. ``release_estop``: replay
    the recorded estop releases too (never without it, whatever ``topics`` say). Raises
    `core.bus.AlreadyAlive` when the targets are to be replayed and a planner is alive in the
    session's robot. Returns counts and the timing error (how late each message went out against
    its schedule)."""
    if not speed > 0:
        raise ValueError(f"speed must be positive, got {speed}")
    exprs = [zenoh.KeyExpr(t) for t in (*(topics or DEFAULT_TOPICS), *([m.ESTOP_RELEASE.key] if release_estop else []))]
    release = zenoh.KeyExpr(m.ESTOP_RELEASE.key)
    namespace = namespace_of(session)
    replayed: dict[int, str | None] = {}  # per channel id: the key it is replayed on (None: it is not)

    def wanted(channel) -> bool:  # one of the bus's own (JSON) channels, on a topic asked for; a release only if told
        key = zenoh.KeyExpr(m.split_key(channel.topic)[1])
        return (channel.message_encoding == "json" and any(e.intersects(key) for e in exprs)
                and (release_estop or not release.intersects(key)))

    pubs: dict[str, zenoh.Publisher] = {}
    sent: dict[str, int] = {}
    late_ns: list[int] = []
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        recorded = sorted({m.split_key(c.topic)[0] or "" for c in (summary.channels.values() if summary else ()) if wanted(c)})
        if source is None and len(recorded) > 1:
            raise ValueError(f"{path} holds robots {', '.join(r or '(no namespace)' for r in recorded)}: say which to replay "
                             "(--from NAME; --from '' for the one with no namespace)")
        if source is not None and source not in recorded:
            raise ValueError(f"{path} holds no robot {source or '(no namespace)'!s} on these topics; it holds "
                             f"{', '.join(r or '(no namespace)' for r in recorded) or 'none'}")
        if any(e.intersects(zenoh.KeyExpr(m.GAIT_TARGETS.key)) for e in exprs):
            refuse_alive(session, [PLANNER], why=FIGHT)
        servo_legs = [n for n in m.LEGS if any(e.intersects(zenoh.KeyExpr(m.LEG_SERVO.of(n))) for e in exprs)]
        if servo_legs:  # recorded servo commands beside a live leg node: two sources for one bridge
            refuse_alive(session, [f"leg/{n}" for n in servo_legs], why=SERVO_FIGHT)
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
            if channel.id not in replayed:
                recorded_ns, local = m.split_key(channel.topic)
                ok = wanted(channel) and (source is None or (recorded_ns or "") == source)
                replayed[channel.id] = m.key_in(namespace, local) if ok else None
            key = replayed[channel.id]
            if key is None:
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
