"""Bus messages as rerun data: one `RerunLogger` for a recording (`replay_to_rerun`, MCAP ->
.rrd or a viewer) and for the live bus (`LiveView`).

What a user sees (all lengths mm, angles rad, as on the bus):

- ``world``: the ground (z up, the planner's odometry frame), ``world/support`` the support
  polygon (convex hull of the feet in stance, on the ground), ``world/com`` the mass centre's
  ground projection; ``world/robot`` moves with the body pose of the latest foot targets and
  holds ``body`` (the box), ``legs/{leg}`` (each leg's links, from its servo command's joint
  angles), ``feet/{leg}`` (the foot those angles reach) and ``targets`` (the four foot targets).
- with the physics world (``quadarm walk --world mujoco``): ``world/sim/body`` the body where
  the physics has it (ground truth, quadarm/sim/state), ``world/sim/feet`` its feet (in the leg's
  colour when in contact, grey in the air), and ``world/paths/planned`` beside
  ``world/paths/achieved``: the planner's body path and the body's real one, on the ground;
  ``plots/body/measured_margin_mm`` the measured static margin beside the planner's.
- ``plots/{leg}/joint_rad/t1..t3``, ``plots/{leg}/servo_deg/t1..t3``, ``plots/{leg}/rtt_ms``
  (bridge round trip, when the bridge measures one) and ``plots/body/margin_mm`` (static
  stability margin).
- ``log/events`` (quadarm/events, and payloads the viewer could not decode),
  ``log/legs/{leg}`` (a leg refusing its targets: unreachable, collision, estop, invalid, and
  when it is back to ok), ``log/commands`` (velocity, pose and leg commands, estops).

Several robots (a class, each in its own namespace: rex/quadarm/...) are each shown under their
own name: ``rex/world/robot``, ``rex/plots/fl/...``, one tab per robot (`RobotsLogger`); the
robot with no namespace stays at the top (``world``, ``plots``, ``log``).

Timelines: ``time`` (seconds since the recording's first message) and ``log_time`` (the
arrival wall clock). Rows are buffered per entity and sent with `rerun.send_columns`: one
`rr.log` call costs ~60 us here, which would make a 100 Hz robot replay at ~10x real time.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import Counter

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from core import messages as m
from core.bus import SESSION_NAMESPACE, Node
from core import spec
from core.messages import LEGS
from core.transforms import rpy_quaternions
from gait.robot import Robot
from recordings.recorder import time_window
from recordings.scene import BODY_COLOR, COM_COLOR, LEG_COLORS, SUPPORT_COLOR, RobotScene

TIME = "time"
LOG_TIME = "log_time"
JOINT_NAMES = ("t1", "t2", "t3")
_LEVELS = {"info": rr.TextLogLevel.INFO, "warning": rr.TextLogLevel.WARN, "error": rr.TextLogLevel.ERROR}
_REFUSED = ("unreachable", "collision", "estop", "invalid", "planner_lost")
NO_SUPPORT_MM = -1e9  # the margin gait/node.py sends with no foot on the ground (JSON has no -inf): not plotted
PATH_PERIOD_NS = 100_000_000  # the paths get a point (and a row) every 0.1 s
PATH_MAX_POINTS = 2000  # beyond this a path keeps every other point (a long recording stays small)
_PATH_COLORS = {"planned": (200, 200, 200), "achieved": (255, 60, 160)}


def blueprint(robots=(None,)) -> rrb.Blueprint:
    """The layout: the 3D view over the stability margin and the text log on the left; per leg,
    its joint angles, servo commands and bridge round trips on the right. Several robots
    (namespaces; None: the robot with no namespace): one such layout per robot, in tabs."""
    layouts = [_layout(_prefix(ns), ns or "robot") for ns in robots]
    body = layouts[0] if len(layouts) == 1 else rrb.Tabs(*layouts)
    return rrb.Blueprint(body, rrb.TimePanel(timeline=TIME), collapse_panels=False)


def _prefix(namespace: str | None) -> str:
    """Where a robot's entities are: at the top for the robot with no namespace, else NAME/."""
    return "" if namespace is None else f"{namespace}/"


def _layout(p: str, name: str):
    legs = rrb.Grid(*[rrb.Vertical(
        rrb.TimeSeriesView(name=f"{leg} joint angles (rad)", origin=f"{p}plots/{leg}/joint_rad"),
        rrb.TimeSeriesView(name=f"{leg} servo commands (deg)", origin=f"{p}plots/{leg}/servo_deg"),
        rrb.TimeSeriesView(name=f"{leg} bridge round trip (ms)", origin=f"{p}plots/{leg}/rtt_ms"),
        name=leg) for leg in LEGS], grid_columns=2)
    left = rrb.Vertical(
        rrb.Spatial3DView(name=name, origin=f"{p}world", line_grid=True),
        rrb.TimeSeriesView(name="stability margin (mm)", origin=f"{p}plots/body"),
        rrb.TimeSeriesView(name="body attitude (deg)", origin=f"{p}plots/attitude"),
        rrb.TextLogView(name="events", origin=f"{p}log"),
        row_shares=[4, 1, 1, 2])
    return rrb.Horizontal(left, legs, column_shares=[3, 2], name=name)


class _Rows:
    """Rows of one kind waiting to be sent: their log times and one list per field."""

    __slots__ = ("t", "cols")

    def __init__(self, *fields: str):
        self.t: list[int] = []
        self.cols: dict[str, list] = {f: [] for f in fields}

    def add(self, t: int, *values) -> None:
        self.t.append(t)
        for col, v in zip(self.cols.values(), values):
            col.append(v)

    def take(self) -> tuple[np.ndarray, dict[str, list]]:
        t, cols = np.asarray(self.t, dtype=np.int64), self.cols
        self.t, self.cols = [], {f: [] for f in cols}
        return t, cols

    def __len__(self) -> int:
        return len(self.t)


class _Path:
    """A body's path on the ground, one point per PATH_PERIOD_NS; each point adds a row holding
    the path so far."""

    def __init__(self):
        self.points: list[tuple[float, float, float]] = []
        self.stride = 1
        self.rows = _Rows("strip")
        self._next = None
        self._n = 0

    def add(self, t: int, xyz) -> None:
        if self._next is not None and t < self._next:
            return
        self._next = t + PATH_PERIOD_NS
        self._n += 1
        if self._n % self.stride == 0:
            self.points.append((float(xyz[0]), float(xyz[1]), 1.0))
        if len(self.points) > PATH_MAX_POINTS:
            self.points, self.stride = self.points[::2], 2 * self.stride
        self.rows.add(t, np.asarray(self.points, dtype=np.float32))


class RerunLogger:
    """Turns bus messages into rerun rows on ``stream``. Not thread-safe (LiveView locks).

    ``t0_ns``: log time of the ``time`` timeline's zero (default: the first message's).
    Rows are sent when ``flush_rows`` are pending or ``flush_s`` seconds (wall clock) have
    passed since the last send (None: only by count), and by `flush`."""

    def __init__(self, robot, stream: rr.RecordingStream, t0_ns: int | None = None, flush_rows: int = 8192,
                 flush_s: float | None = None):
        self.robot = robot
        self.stream = stream
        self.t0_ns = t0_ns
        self.flush_rows = flush_rows
        self.flush_s = flush_s
        self.counts: Counter[str] = Counter()  # messages per key
        self.malformed: Counter[str] = Counter()  # payloads that did not decode, per key
        self.unknown: Counter[str] = Counter()  # keys that are no quadarm topic
        self.scene = RobotScene(robot)
        self._servo = {n: _Rows("q", "deg") for n in LEGS}
        self._rtt = {n: _Rows("ms") for n in LEGS}
        self._targets = _Rows("msg")
        self._sim = _Rows("xyz", "rpy", "feet", "contact", "margin")
        self._attitude = _Rows("pose")  # x, y, z (the planner's body), roll, pitch (estimated), yaw (the planner's)
        self._body = ((0.0, 0.0, 0.0), 0.0)  # the planner's last body position and heading
        self._sim_started = False
        self._paths = {k: _Path() for k in _PATH_COLORS}
        self._text: dict[str, _Rows] = {}
        self._leg_status: dict[str, tuple[str, str]] = {}
        self._refused: dict[str, int] = {}  # leg -> targets seq of its first refusal in a row
        self._last_cmd: dict[str, object] = {}
        self._pending = 0
        self._last_flush = time.monotonic()
        self._log_static()

    # -- static things -------------------------------------------------------------------------

    def _log_static(self) -> None:
        s, robot = self.stream, self.robot
        s.send_blueprint(blueprint())
        s.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        b = robot.body
        s.log("world/robot/body", rr.Boxes3D(centers=[b.box_center_mm], half_sizes=[b.size_mm / 2], colors=[BODY_COLOR],
                                              fill_mode="solid"), static=True)
        s.log("world/robot/body/com", rr.Points3D([b.com_mm], colors=[(255, 255, 255)], radii=3.0), static=True)
        s.log("world/robot/targets", rr.Points3D.from_fields(colors=[(255, 255, 255)] * 4, radii=2.5, labels=list(LEGS),
                                                             show_labels=False), static=True)
        for n in LEGS:
            s.log(f"world/robot/legs/{n}", rr.LineStrips3D.from_fields(colors=[LEG_COLORS[n]], radii=robot.legs[n].envelope.link_radius or 2.0),
                  static=True)
            s.log(f"world/robot/feet/{n}", rr.Points3D.from_fields(colors=[LEG_COLORS[n]], radii=5.0), static=True)
            for q in ("joint_rad", "servo_deg"):
                for j in JOINT_NAMES:
                    s.log(f"plots/{n}/{q}/{j}", rr.SeriesLines(names=f"{n} {j}"), static=True)
            s.log(f"plots/{n}/rtt_ms", rr.SeriesLines(names=f"{n} round trip", colors=[LEG_COLORS[n]]), static=True)
        s.log("plots/body/margin_mm", rr.SeriesLines(names="margin (mm)", colors=[SUPPORT_COLOR]), static=True)
        s.log("world/support", rr.LineStrips3D.from_fields(colors=[SUPPORT_COLOR], radii=1.0), static=True)
        # the body's frame as the IMU's attitude turns it (roll, pitch; the heading is the planner's)
        s.log("world/attitude/axes", rr.Arrows3D(vectors=[[60, 0, 0], [0, 60, 0], [0, 0, 60]],
                                                 colors=[(230, 60, 60), (60, 200, 60), (60, 100, 230)]), static=True)
        for a in ("roll", "pitch"):
            s.log(f"plots/attitude/{a}_deg", rr.SeriesLines(names=f"{a} (deg)"), static=True)
        s.log("world/com", rr.Points3D.from_fields(colors=[COM_COLOR], radii=4.0), static=True)

    # -- one message ---------------------------------------------------------------------------

    def log(self, key: str, payload: bytes, log_time_ns: int) -> None:
        """Decode one bus message (its key, its JSON payload, when it arrived) and queue its rows.
        A payload that does not decode is counted and reported in ``log/events``, not raised."""
        if self.t0_ns is None:
            self.t0_ns = log_time_ns
        self.counts[key] += 1
        topic, leg = m.topic_and_leg(key)
        if topic is None:
            self.unknown[key] += 1
            return
        try:
            msg = m.decode(payload, topic.type)
        except m.DecodeError as e:
            self.malformed[key] += 1
            if self.malformed[key] <= 3:
                self._text_row("log/events", log_time_ns, f"viewer: dropped a malformed payload on {key}: {e}", rr.TextLogLevel.WARN)
            return
        t = log_time_ns
        if topic is m.LEG_SERVO:
            self._servo[leg].add(t, msg.joint_rad, msg.servo_deg)
        elif topic is m.GAIT_TARGETS:
            self._targets.add(t, msg)
            self._paths["planned"].add(t, msg.body_xyz)
            self._body = (msg.body_xyz, msg.body_rpy[2])
        elif topic is m.ATTITUDE:
            self._attitude.add(t, (*self._body[0], msg.roll, msg.pitch, self._body[1]))
        elif topic is m.IMU:
            pass  # the raw samples: their attitude is drawn
        elif topic is m.SIM_STATE:
            f, c = msg.foot_xyz_mm, msg.foot_contact
            self._sim.add(t, msg.body_xyz_mm, msg.body_rpy_rad, (f.fl, f.fr, f.rl, f.rr), (c.fl, c.fr, c.rl, c.rr),
                          msg.support_margin_mm)
            self._paths["achieved"].add(t, msg.body_xyz_mm)
        elif topic is m.LEG_STATE:
            self._on_state(t, leg, msg)
        elif topic is m.BRIDGE_TELEMETRY:
            if msg.rtt_ms is not None:
                self._rtt[leg].add(t, msg.rtt_ms)
        elif topic is m.EVENTS:
            self._text_row("log/events", t, f"{msg.source}: [{msg.kind}] {msg.message}", _LEVELS.get(msg.level, rr.TextLogLevel.INFO))
        elif topic is m.ESTOP_ENGAGE or topic is m.ESTOP_RELEASE:
            engaged = topic is m.ESTOP_ENGAGE
            self._text_row("log/commands", t, f"estop {'engaged' if engaged else 'released'} by {msg.source or '?'}"
                           + (f": {msg.reason}" if msg.reason else ""), rr.TextLogLevel.WARN if engaged else rr.TextLogLevel.INFO)
        else:  # the commands: say each once, when it changes
            self._on_command(t, topic, msg)
        self._pending += 1
        if self._pending >= self.flush_rows or (self.flush_s is not None and time.monotonic() - self._last_flush >= self.flush_s):
            self.flush()

    def _on_state(self, t: int, leg: str, st: m.LegState) -> None:
        # A leg publishes its state on every change and otherwise now and then, so the refused
        # targets are counted by targets seq: from its first refusal to the first ok again.
        prev = self._leg_status.get(leg, ("ok", ""))
        if st.status in _REFUSED:
            self._refused.setdefault(leg, st.targets_seq)
            if (st.status, st.reason) != prev:
                level = rr.TextLogLevel.ERROR if st.status == "invalid" else rr.TextLogLevel.WARN
                self._text_row(f"log/legs/{leg}", t, f"{leg}: {st.status}" + (f": {st.reason}" if st.reason else ""), level)
            self._leg_status[leg] = (st.status, st.reason)
        elif prev[0] in _REFUSED:
            first = self._refused.pop(leg, st.targets_seq)
            n = st.targets_seq - first if st.targets_seq >= first >= 0 else "some"
            self._text_row(f"log/legs/{leg}", t, f"{leg}: {st.status} again after {n} refused targets", rr.TextLogLevel.INFO)
            self._leg_status[leg] = (st.status, "")

    def _on_command(self, t: int, topic: m.Topic, msg: m.Message) -> None:
        fields = {f: getattr(msg, f) for f in msg.__struct_fields__ if f not in ("seq", "stamp_ns")}
        if self._last_cmd.get(topic.key) == fields:
            return
        self._last_cmd[topic.key] = fields
        text = ", ".join(f"{k} {v}" for k, v in fields.items() if v not in (None, "", {}))
        self._text_row("log/commands", t, f"{topic.key.rsplit('/', 1)[-1]}: {text}", rr.TextLogLevel.INFO)

    def _text_row(self, entity: str, t: int, text: str, level: str) -> None:
        rows = self._text.get(entity)
        if rows is None:
            rows = self._text[entity] = _Rows("text", "level")
        rows.add(t, text, level)

    # -- sending -------------------------------------------------------------------------------

    def _times(self, t: np.ndarray) -> list[rr.TimeColumn]:
        return [rr.TimeColumn(TIME, duration=(t - self.t0_ns).astype("timedelta64[ns]")),
                rr.TimeColumn(LOG_TIME, timestamp=t.astype("datetime64[ns]"))]

    def flush(self) -> None:
        """Send every pending row."""
        s = self.stream
        for n in LEGS:
            rows = self._servo[n]
            if len(rows):
                t, c = rows.take()
                idx = self._times(t)
                q, deg = np.asarray(c["q"], dtype=float), np.asarray(c["deg"], dtype=float)
                strips = self.scene.legs[n].strips(q).astype(np.float32)
                s.send_columns(f"world/robot/legs/{n}", idx, rr.LineStrips3D.columns(strips=strips))
                s.send_columns(f"world/robot/feet/{n}", idx, rr.Points3D.columns(positions=strips[:, -1]))
                for j, name in enumerate(JOINT_NAMES):
                    s.send_columns(f"plots/{n}/joint_rad/{name}", idx, rr.Scalars.columns(scalars=q[:, j]))
                    s.send_columns(f"plots/{n}/servo_deg/{name}", idx, rr.Scalars.columns(scalars=deg[:, j]))
            rows = self._rtt[n]
            if len(rows):
                t, c = rows.take()
                s.send_columns(f"plots/{n}/rtt_ms", self._times(t), rr.Scalars.columns(scalars=np.asarray(c["ms"], dtype=float)))
        if len(self._targets):
            self._send_targets(*self._targets.take())
        if len(self._sim):
            self._send_sim(*self._sim.take())
        if len(self._attitude):
            t, c = self._attitude.take()
            idx = self._times(t)
            pose = np.asarray(c["pose"], dtype=float)
            s.send_columns("world/attitude", idx, rr.Transform3D.columns(translation=pose[:, :3], quaternion=rpy_quaternions(pose[:, 3:])))
            s.send_columns("plots/attitude/roll_deg", idx, rr.Scalars.columns(scalars=np.degrees(pose[:, 3])))
            s.send_columns("plots/attitude/pitch_deg", idx, rr.Scalars.columns(scalars=np.degrees(pose[:, 4])))
        for name, path in self._paths.items():
            if len(path.rows):
                t, c = path.rows.take()
                s.send_columns(f"world/paths/{name}", self._times(t), rr.LineStrips3D.columns(strips=c["strip"]))
        for entity, rows in self._text.items():
            if len(rows):
                t, c = rows.take()
                s.send_columns(entity, self._times(t), rr.TextLog.columns(text=c["text"], level=c["level"]))
        self._pending = 0
        self._last_flush = time.monotonic()

    def _send_sim(self, t: np.ndarray, c: dict[str, list]) -> None:
        s = self.stream
        if not self._sim_started:  # the physics world's things, once there is a world
            self._sim_started = True
            b = self.robot.body
            s.log("world/sim/body", rr.Boxes3D(centers=[b.box_center_mm], half_sizes=[b.size_mm / 2], colors=[(255, 60, 160)],
                                               fill_mode="majorwireframe"), static=True)
            s.log("world/sim/feet", rr.Points3D.from_fields(radii=5.0, labels=list(LEGS), show_labels=False), static=True)
            for name, color in _PATH_COLORS.items():
                s.log(f"world/paths/{name}", rr.LineStrips3D.from_fields(colors=[color], radii=1.5), static=True)
            s.log("plots/body/measured_margin_mm", rr.SeriesLines(names="measured margin (mm)", colors=[(255, 60, 160)]), static=True)
        idx = self._times(t)
        n = len(t)
        xyz, rpy = np.asarray(c["xyz"], dtype=float), np.asarray(c["rpy"], dtype=float)
        s.send_columns("world/sim/body", idx, rr.Transform3D.columns(translation=xyz, quaternion=rpy_quaternions(rpy)))
        contact = np.asarray(c["contact"], dtype=bool)
        colors = np.where(contact[..., None], np.array([LEG_COLORS[leg] for leg in LEGS])[None], 150).astype(np.uint8)
        s.send_columns("world/sim/feet", idx, rr.Points3D.columns(positions=np.asarray(c["feet"], dtype=float).reshape(-1, 3),
                                                                  colors=colors.reshape(-1, 3)).partition(np.full(n, 4)))
        margin = np.asarray(c["margin"], dtype=float)
        ok = margin > NO_SUPPORT_MM / 2
        if ok.any():
            s.send_columns("plots/body/measured_margin_mm", self._times(t[ok]), rr.Scalars.columns(scalars=margin[ok]))

    def _send_targets(self, t: np.ndarray, c: dict[str, list]) -> None:
        s = self.stream
        idx = self._times(t)
        n = len(t)
        body = self.scene.body(c["msg"])
        s.send_columns("world/robot", idx, rr.Transform3D.columns(translation=body.xyz, quaternion=body.quaternion))
        s.send_columns("world/robot/targets", idx, rr.Points3D.columns(positions=body.targets.reshape(-1, 3)).partition(np.full(n, 4)))
        s.send_columns("world/support", idx, rr.LineStrips3D.columns(strips=body.support.astype(np.float32)))
        s.send_columns("world/com", idx, rr.Points3D.columns(positions=body.com))
        ok = np.isfinite(body.margin) & (body.margin > NO_SUPPORT_MM / 2)
        if ok.any():
            s.send_columns("plots/body/margin_mm", self._times(t[ok]), rr.Scalars.columns(scalars=body.margin[ok]))


class _Under:
    """A rerun stream whose entity paths are all under one robot's (``prefix``: NAME/); the
    layout is the `RobotsLogger`'s, so a robot's logger sends none of its own."""

    def __init__(self, stream: rr.RecordingStream, prefix: str):
        self.stream, self.prefix = stream, prefix

    def log(self, entity: str, *args, **kwargs) -> None:
        self.stream.log(self.prefix + entity, *args, **kwargs)

    def send_columns(self, entity: str, *args, **kwargs) -> None:
        self.stream.send_columns(self.prefix + entity, *args, **kwargs)

    def send_blueprint(self, *args, **kwargs) -> None:
        pass

    def flush(self, *args, **kwargs) -> None:
        self.stream.flush(*args, **kwargs)


class RobotsLogger:
    """Bus messages of any number of robots into rerun: one `RerunLogger` per namespace, each
    under its own entity path (`_prefix`), on one timeline (``t0_ns``: the first message's of
    all). ``robots``: the namespaces to show from the start (a recording's, the view's own
    robot); others are added as their messages arrive. Keys that are no quadarm topic are
    counted in ``unknown``."""

    def __init__(self, robot, stream: rr.RecordingStream, t0_ns: int | None = None, flush_rows: int = 8192,
                 flush_s: float | None = None, robots=(None,)):
        self.robot, self.stream, self.t0_ns = robot, stream, t0_ns
        self.flush_rows, self.flush_s = flush_rows, flush_s
        self.loggers: dict[str | None, RerunLogger] = {}
        self._route: dict[str, RerunLogger | None] = {}
        self._unknown: Counter[str] = Counter()
        for ns in robots:
            self._add(ns)

    def _add(self, namespace: str | None) -> RerunLogger:
        if not self.loggers:  # one robot with no namespace: the layout of a single robot, sent as it always was
            self.stream.send_blueprint(blueprint((namespace,)))
        lg = self.loggers[namespace] = RerunLogger(self.robot, _Under(self.stream, _prefix(namespace)), self.t0_ns,
                                                   self.flush_rows, self.flush_s)
        if len(self.loggers) > 1:
            self.stream.send_blueprint(blueprint(sorted(self.loggers, key=lambda ns: (ns is not None, ns or ""))))
        return lg

    def log(self, key: str, payload: bytes, log_time_ns: int) -> None:
        """One bus message, to its robot's logger (`RerunLogger.log`)."""
        if self.t0_ns is None:
            self.t0_ns = log_time_ns
        lg = self._route.get(key, False)
        if lg is False:
            if m.topic_for_key(key) is None:
                lg = None
            else:
                ns = m.split_key(key)[0]
                lg = self.loggers.get(ns) or self._add(ns)
            self._route[key] = lg
        if lg is None:
            self._unknown[key] += 1
            return
        if lg.t0_ns is None:
            lg.t0_ns = self.t0_ns
        lg.log(key, payload, log_time_ns)

    def flush(self) -> None:
        for lg in self.loggers.values():
            lg.flush()

    def _sum(self, what: str) -> Counter[str]:
        out: Counter[str] = Counter()
        for lg in self.loggers.values():
            out.update(getattr(lg, what))
        return out

    @property
    def counts(self) -> Counter[str]:
        """Messages per key (as on the bus), every robot's and the unknown keys'."""
        return self._sum("counts") + self._unknown

    @property
    def malformed(self) -> Counter[str]:
        return self._sum("malformed")

    @property
    def unknown(self) -> Counter[str]:
        return Counter(self._unknown)


# --- a recording ----------------------------------------------------------------------------


def robot_from_mcap(reader):
    """The robot a recording carries (its robot.toml attachment, with the calibration files
    attached beside it), loaded; None when it carries none."""
    files = {a.name: a.data for a in reader.iter_attachments()}
    if "robot.toml" not in files:
        return None
    cals = {n.removeprefix("calibration/").removesuffix(".toml"): data for n, data in files.items() if n.startswith("calibration/")}
    return Robot.from_spec(spec.loads(files["robot.toml"], "the robot.toml attached to the recording", cals))


def messages_in_log_time_order(reader, file, starting_at: int | None = None, ending_before: int | None = None):
    """(channel, message) of an MCAP reader (of the seekable ``file``) in log-time order, like ``reader.iter_messages(
    log_time_order=True)`` (ties in file order), with less work per message: chunks whose time
    ranges overlap are read together and sorted in one go, instead of one heap operation per
    message. Falls back to the library's iteration when the file has no chunk index."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    summary = reader.get_summary()
    if summary is None or not summary.chunk_indexes:
        for _, channel, message in reader.iter_messages(log_time_order=True, starting_at=starting_at, ending_before=ending_before):
            yield channel, message
        return
    chunks = [c for c in summary.chunk_indexes
              if (starting_at is None or c.message_end_time >= starting_at) and (ending_before is None or c.message_start_time < ending_before)]
    chunks.sort(key=lambda c: (c.message_start_time, c.chunk_start_offset))
    lo = starting_at if starting_at is not None else -1
    hi = ending_before if ending_before is not None else 1 << 64
    channels = summary.channels
    i = 0
    while i < len(chunks):
        group, end = [chunks[i]], chunks[i].message_end_time
        i += 1
        while i < len(chunks) and chunks[i].message_start_time <= end:  # overlaps the group: sort together
            group.append(chunks[i])
            end = max(end, chunks[i].message_end_time)
            i += 1
        records = []
        for c in sorted(group, key=lambda c: c.chunk_start_offset):
            file.seek(c.chunk_start_offset + 1 + 8)  # past the opcode and the record length
            records += [r for r in breakup_chunk(Chunk.read(ReadDataStream(file))) if isinstance(r, Message) and lo <= r.log_time < hi]
        records.sort(key=lambda r: r.log_time)
        for r in records:
            yield channels[r.channel_id], r


def replay_to_rerun(path, robot=None, rrd: str | None = None, spawn: bool = False, speed: float | None = None,
                    start_s: float | None = None, end_s: float | None = None, progress: bool = True) -> dict:
    """Replay an MCAP recording of the bus into rerun: into an .rrd file (``rrd``), a viewer
    (``spawn``), or both. ``speed``: play at that multiple of real time (None: as fast as
    possible). ``start_s``/``end_s``: seconds from the recording's first message. ``robot``
    None: the robot attached to the recording, else the default one.

    Returns the counts: messages, per_topic, malformed, unknown, not_bus (channels that are not
    the bus's: the 3D channels for Foxglove, skipped), seconds (of data replayed), wall_s and
    realtime_x (seconds of data per second of replay)."""
    from mcap.reader import make_reader

    if rrd is None and not spawn:
        raise ValueError("replay_to_rerun needs an .rrd path to write or spawn=True (or both)")
    if speed is not None and not speed > 0:
        raise ValueError(f"speed must be positive, got {speed}")
    wall0 = time.monotonic()
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
        except Exception as e:  # no footer (cut off by a kill or a full disk), or no MCAP at all
            raise ValueError(f"{path}: not a readable MCAP file ({type(e).__name__}: {e}); a recording that was "
                             "cut off can be rewritten with recordings.recorder.recover") from None
        stats = summary.statistics if summary is not None else None
        if robot is None:
            robot = robot_from_mcap(reader) or Robot.load()
        stream = rr.RecordingStream("quadarm")
        if spawn and rrd:
            stream.spawn(connect=False)
            stream.set_sinks(rr.FileSink(str(rrd)), rr.GrpcSink())
        elif spawn:
            stream.spawn()
        else:
            stream.save(str(rrd))
        t_first = stats.message_start_time if stats is not None and stats.message_count else None
        t_last = stats.message_end_time if stats is not None and stats.message_count else None
        logger = RobotsLogger(robot, stream, t0_ns=t_first, flush_s=0.05 if speed is not None else None,
                              robots=robots_in(summary))
        kwargs = time_window(t_first, start_s, end_s)
        bar = None
        if progress:
            from tqdm import tqdm

            lo = (start_s or 0.0) if t_first is not None else 0.0
            hi = min(end_s, (t_last - t_first) / 1e9) if end_s is not None and t_last is not None else \
                ((t_last - t_first) / 1e9 if t_last is not None else None)
            bar = tqdm(total=None if hi is None else max(0.0, hi - lo), unit="s", file=sys.stderr, leave=False,
                       desc="replay to rerun", bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s of data [{elapsed}]")
        first = last = None
        play0 = None
        log = logger.log
        derived: Counter[str] = Counter()  # messages of channels that are not the bus's (the 3D channels for Foxglove)
        for i, (channel, message) in enumerate(messages_in_log_time_order(reader, f, **kwargs)):
            if channel.message_encoding != "json":
                derived[channel.topic] += 1
                continue
            t = message.log_time
            if first is None:
                first, play0 = t, time.monotonic_ns()
            last = t
            if speed is not None:
                ahead = play0 + (t - first) / speed - time.monotonic_ns()
                if ahead > 1e6:
                    time.sleep(ahead / 1e9)
            log(channel.topic, message.data, t)
            if bar is not None and i % 512 == 0:
                bar.n = (t - (t_first or first)) / 1e9 - (start_s or 0.0)
                bar.refresh()
        logger.flush()
        if bar is not None:
            if last is not None:
                bar.n = (last - (t_first or first)) / 1e9 - (start_s or 0.0)
            bar.close()
    stream.flush()
    if rrd:
        stream.disconnect()  # closes the file
    wall = time.monotonic() - wall0
    seconds = (last - first) / 1e9 if first is not None else 0.0
    return {
        "messages": sum(logger.counts.values()),
        "per_topic": dict(logger.counts),
        "malformed": dict(logger.malformed),
        "unknown": dict(logger.unknown),
        "not_bus": dict(derived),
        "seconds": seconds,
        "wall_s": wall,
        "realtime_x": seconds / wall if wall > 0 else math.inf,
        "rrd": str(rrd) if rrd else None,
        "robot": robot.name,
        "robots": [ns for ns in logger.loggers if ns is not None],
    }


def robots_in(summary) -> list[str | None]:
    """The namespaces of the robots a recording holds (None: the robot with no namespace),
    from its channels; the robot with no namespace when it has none to say."""
    if summary is None or not summary.channels:
        return [None]
    found = {m.split_key(c.topic)[0] for c in summary.channels.values() if m.topic_for_key(c.topic) is not None}
    return sorted(found, key=lambda ns: (ns is not None, ns or "")) or [None]


# --- the live bus ---------------------------------------------------------------------------


class LiveView(Node):
    """Every message of a robot on the bus (``quadarm/**`` in the session's namespace), or with
    ``all_robots`` of every robot, raw, into a `RobotsLogger`: for `quadarm view` and `walk
    --rerun`. Rows are sent at least every ``flush_s`` seconds."""

    def __init__(self, session, robot, stream: rr.RecordingStream, key: str = "quadarm/**", flush_s: float = 0.05,
                 all_robots: bool = False):
        super().__init__(session, "viewer", namespace=None if all_robots else SESSION_NAMESPACE)
        self.logger = RobotsLogger(robot, stream, flush_s=flush_s, robots=() if all_robots else (self.namespace,))
        self._lock = threading.Lock()
        self._stop = threading.Event()
        for k in m.keys_in(self.namespace, key, all_robots):
            self._subs.append(session.declare_subscriber(k, self._on_sample))
        self._flusher = threading.Thread(target=self._flush_loop, args=(flush_s,), name="rerun-flush", daemon=True)
        self._flusher.start()

    def _on_sample(self, sample) -> None:
        payload, key, now = sample.payload.to_bytes(), str(sample.key_expr), time.time_ns()
        with self._lock:
            if self._stop.is_set():
                return
            try:
                self.logger.log(key, payload, now)
            except Exception as e:  # never raised into zenoh: counted, logged, said
                self.report_error(f"showing {key}", e, key=key)

    def _flush_loop(self, period: float) -> None:
        while not self._stop.wait(period):
            with self._lock:
                try:
                    self.logger.flush()
                except Exception as e:
                    self.report_error("flushing to rerun", e)

    def close(self) -> None:
        super().close()
        self._stop.set()
        self._flusher.join(timeout=2.0)
        with self._lock:
            self.logger.flush()
        self.logger.stream.flush()
