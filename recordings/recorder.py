"""Recording the bus to MCAP, its robot in 3D for Foxglove, and rescuing a recording that was cut off.

One channel per key expression (topic = the key), ``message_encoding`` json, the JSON Schema
of the key's message type as the channel's schema (from `core.messages`, the one
definition), payload bytes unchanged; log time = arrival (wall clock, ns since the epoch),
publish time = the message's own ``stamp_ns`` (CLOCK_MONOTONIC of the publishing machine).
The robot description, the calibration files, the software version and the command line go
in as metadata and attachments, so a recording is self-contained.

Beside the bus's channels, the robot in 3D for Foxglove (`recordings.foxglove_scene`: transforms,
shapes, support polygon, the events as a log), so that a recording dropped into Foxglove shows the
robot walking. They are computed from the recorded bus messages by one thing, `Foxglove3D`, in
windows of the messages' log time (``WINDOW_NS``): the same bus messages give the same 3D
messages whenever and wherever they are computed. Two places use it:

- `finish` (``quadarm record --finish``, `recover`, and what `quadarm walk` and `quadarm record`
  run when a recording closes, in a process of its own at the lowest priority): a recording of the
  bus channels only, rewritten with its 3D channels into a temporary file that then replaces it.
  The robot's tick never pays for them; a finish that is killed leaves the recording as it was.
- `McapLog` with ``foxglove_3d`` (``quadarm record --live-3d``, a recorder on a laptop): while
  recording, off the subscriber's thread.

A recording of several robots (each in its namespace) has each one's 3D channels under its name,
with its own frames (rex/foxglove/transforms, rex/world, rex/base_link, ...).

Small zstd chunks, flushed at least every ``flush_s`` (0.5 s): after a SIGKILL at most that
much is lost, and `recover` rewrites what survived into a valid file (with its 3D channels).
While recording, the file gets every index but the messages' (so that the writer's memory does
not grow with the recording's length); `finish` and `recover` write every index.
"""

from __future__ import annotations

import json
import os
import socket
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import zenoh
from mcap.stream_reader import StreamReader
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, IndexType, Writer

from core import __version__
from core import messages as m
from core import spec
from core.spec import RobotSpec

CHUNK_BYTES = 64 * 1024
PROFILE = "quadarm"
MCAP_MAGIC = b"\x89MCAP0\r\n"  # the first 8 bytes of every MCAP file
WINDOW_NS = 100_000_000  # the 3D channels are made 0.1 s of log time at a time (ten planner ticks)


class _Stamp(msgspec.Struct):
    """Just the header fields of any quadarm message (the rest is ignored)."""

    seq: int = 0
    stamp_ns: int = 0


_stamp_decoder = msgspec.json.Decoder(_Stamp)


def header_of(payload: bytes) -> tuple[int, int]:
    """(seq, stamp_ns) of a payload, (0, 0) when it has none (a malformed one is still recorded)."""
    try:
        h = _stamp_decoder.decode(payload)
        return max(0, int(h.seq)) & 0xFFFFFFFF, max(0, int(h.stamp_ns))
    except (msgspec.DecodeError, msgspec.ValidationError, OverflowError):
        return 0, 0


def schema_name(type_: type[m.Message]) -> str:
    """The schema name of a quadarm message type, in recordings and live: quadarm.FootTargets."""
    return f"quadarm.{type_.__name__}"


def schema_json(type_: type[m.Message]) -> bytes:
    return json.dumps(m.schema(type_), sort_keys=True).encode()


class Foxglove3D:
    """The 3D channels of one recording's bus messages (`recordings.foxglove_scene`, imported
    here only: the foxglove SDK and the scene's numpy work stay out of a recorder that does not
    make them). `put` takes each bus message in the order it was recorded and gathers those the 3D
    channels use into windows of ``WINDOW_NS`` of log time; a window is complete when a message of a
    later one comes (`take`), or at the end (`take(final=True)`); `make` turns a complete window into
    (key, topic, protobuf bytes, log time, sequence). The windows, and so the 3D messages, depend on
    the recorded messages only, not on when `take` is called. ``one_robot``: the recording is one
    robot's (whatever its namespace), whose 3D channels are the plain ones (foxglove/transforms,
    frames world, base_link, ...); else each namespaced robot's are under its name
    (rex/foxglove/transforms, frames rex/world, ...)."""

    def __init__(self, robot, one_robot: bool = True, window_ns: int = WINDOW_NS):
        from recordings.foxglove_scene import ROBOT_PERIOD_NS, FoxgloveScene

        self._robot_period_ns = ROBOT_PERIOD_NS
        self._scene_type = FoxgloveScene
        self.robot = robot
        self.one_robot = one_robot
        self.window_ns = window_ns
        self._scenes: dict[str | None, FoxgloveScene] = {None: FoxgloveScene(robot)}
        self._wants = self._scenes[None].wants
        self._open: list[tuple[str, bytes, int]] = []
        self._open_end = 0
        self._done: list[list[tuple[str, bytes, int]]] = []
        self._robot_due: dict[str | None, int] = {}
        self._seq = 0
        self.schemas = FoxgloveScene.schemas()

    def put(self, key: str, payload: bytes, t: int) -> None:
        if not self._wants(key):
            return
        if self._open and t >= self._open_end:
            self._done.append(self._open)
            self._open = []
        if not self._open:
            self._open_end = (t // self.window_ns + 1) * self.window_ns
        self._open.append((key, payload, t))

    def take(self, final: bool = False) -> list[list[tuple[str, bytes, int]]]:
        """The complete windows since the last call (and with ``final`` the one still open)."""
        done, self._done = self._done, []
        if final and self._open:
            done.append(self._open)
            self._open = []
        return done

    def make(self, window: list[tuple[str, bytes, int]]) -> list[tuple[str, str, bytes, int, int]]:
        window = sorted(window, key=lambda s: s[2])
        robots: dict[str | None, list] = {}
        for sample in window:
            robots.setdefault(None if self.one_robot else m.split_key(sample[0])[0], []).append(sample)
        out = []
        for ns, samples in robots.items():
            scene = self._scenes.get(ns)
            if scene is None:  # each robot's frames under its name too: rex/world, rex/base_link, ...
                scene = self._scenes[ns] = self._scene_type(self.robot, frames=f"{ns}/")
            mine = []
            if samples[0][2] >= self._robot_due.get(ns, 0):  # the robot's shapes and fixed transforms, about once a second of data
                self._robot_due[ns] = samples[0][2] + self._robot_period_ns
                mine += scene.robot_messages(samples[0][2])
            for topic, data, t in mine + scene.encode(samples):
                out.append((m.key_in(ns, topic), topic, data, t, self._seq & 0xFFFFFFFF))
                self._seq += 1
        return out

    def write(self, w: Writer, channels: dict[str, int], out) -> int:
        """Write `make`'s messages on the writer, registering their channels (key -> id in
        ``channels``) as they first come. Returns how many."""
        for key, topic, data, t, seq in out:
            ch = channels.get(key)
            if ch is None:
                s = self.schemas[topic]
                ch = channels[key] = w.register_channel(key, s.encoding, w.register_schema(s.name, s.encoding, s.data))
            w.add_message(ch, log_time=t, data=data, publish_time=t, sequence=seq)
        return len(out)


@dataclass
class McapLog:
    """An MCAP file being written. Thread-safe; `add` is what a subscriber calls per sample.
    ``foxglove_3d`` False (the default: a recorder on the robot): the bus's channels only, to be
    completed by `finish`. True: `add` also keeps what the 3D channels need, which `write_3d`
    (another thread), `flush` and `finish` turn into them (`Foxglove3D`). ``one_robot``: see
    `Foxglove3D`; it is written into the file's metadata, for `finish`."""

    path: Path
    robot: RobotSpec | None = None  # its description and calibration files are attached
    command_line: list[str] = field(default_factory=lambda: list(sys.argv))
    chunk_bytes: int = CHUNK_BYTES
    foxglove_3d: bool = False
    one_robot: bool = True

    def __post_init__(self):
        self.path = Path(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        # every index but the messages': the writer keeps its indexes in memory until the file
        # closes, and a chunk's message indexes (an entry per channel) made that grow by about 1 KB
        # a flush for as long as the recording runs; readers (Foxglove, `finish`, replay) need only
        # the chunk indexes, and `finish` and `recover` write the file again with every index
        self._w = Writer(self._file, chunk_size=self.chunk_bytes, compression=CompressionType.ZSTD,
                         index_types=IndexType.CHUNK | IndexType.METADATA | IndexType.ATTACHMENT)
        self._w.start(profile=PROFILE, library=f"quadarm {__version__}")
        self._lock = threading.Lock()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.messages = 0
        self.bytes_in = 0
        self.start_ns = time.time_ns()
        self._w.add_metadata("quadarm", {
            "version": __version__,
            "command_line": json.dumps(self.command_line),
            "host": socket.gethostname(),
            "start_unix_ns": str(self.start_ns),
            "start_monotonic_ns": str(m.now_ns()),
            "clocks": "log_time: unix ns at arrival; publish_time: the message's stamp_ns (CLOCK_MONOTONIC of its machine)",
            "foxglove_3d": "live" if self.foxglove_3d else "at finish",
            "foxglove_3d_robots": "one" if self.one_robot else "each under its name",
        })
        if self.robot is not None:
            self._attach_robot(self.robot)
        self._finished = False
        self._3d = None
        if self.foxglove_3d:
            from gait.robot import Robot

            self._3d = Foxglove3D(Robot.from_spec(self.robot) if self.robot is not None else Robot.load(), self.one_robot)
        self._3d_lock = threading.Lock()  # one thread at a time turns the kept samples into 3D channels
        self._derived: dict[str, int] = {}

    def _attach_robot(self, robot: RobotSpec) -> None:
        """The files the robot specification was read from, as they are on disk (not parsed again)."""
        if robot.path is not None:
            self._w.add_attachment(self.start_ns, self.start_ns, "robot.toml", "application/toml", robot.path.read_bytes())
        for name, cal in robot.calibration_files().items():
            self._w.add_attachment(self.start_ns, self.start_ns, f"calibration/{name}.toml", "application/toml", cal.read_bytes())
        self._w.add_metadata("robot", {"name": robot.name, "file": robot.source})

    def _channel(self, key: str) -> int:
        ch = self._channels.get(key)
        if ch is not None:
            return ch
        topic = m.topic_for_key(key)
        schema_id = 0
        if topic is not None:
            name = schema_name(topic.type)
            schema_id = self._schemas.get(name)
            if schema_id is None:
                schema_id = self._schemas[name] = self._w.register_schema(name, "jsonschema", schema_json(topic.type))
        ch = self._channels[key] = self._w.register_channel(key, "json", schema_id)
        return ch

    def add(self, key: str, payload: bytes, log_time_ns: int | None = None) -> None:
        seq, stamp = header_of(payload)
        with self._lock:
            if self._finished:
                return
            t = time.time_ns() if log_time_ns is None else log_time_ns
            self._w.add_message(self._channel(key), log_time=t, data=payload, publish_time=stamp or t, sequence=seq)
            self.messages += 1
            self.bytes_in += len(payload)
            if self._3d is not None:
                self._3d.put(key, payload, t)

    def write_3d(self, final: bool = False) -> None:
        """The 3D channels of the windows completed since the last call (with ``final`` the last
        one too), computed outside the writer's lock (the subscriber keeps writing meanwhile);
        their log times are their sources'."""
        if self._3d is None:
            return
        with self._3d_lock:
            with self._lock:
                windows = self._3d.take(final)
            out = [x for window in windows for x in self._3d.make(window)]
            with self._lock:
                if not self._finished:
                    self._3d.write(self._w, self._derived, out)

    def flush(self) -> None:
        self.write_3d()
        with self._lock:
            if not self._finished:
                self._w.flush()

    def finish(self) -> None:
        self.write_3d(final=True)
        with self._lock:
            if self._finished:
                return
            self._finished = True
            self._w.finish()
            self._file.close()

    @property
    def size(self) -> int:
        return self._file.tell() if not self._file.closed else self.path.stat().st_size


class Recorder:
    """Subscribes to a key expression (default quadarm/**; or several: every robot's, see
    `core.messages.keys_in`) on an open session and writes every sample to MCAP, one channel
    per key as it is on the bus (rex/quadarm/gait/targets for robot rex), with optional
    rotation by size or duration (files NAME-000.mcap, -001 ...). ``foxglove_3d``: the 3D
    channels too, while recording (`McapLog`); without it the files are the bus's channels only,
    for `finish` (their ``files``) once closed.

    A sample is taken where it is delivered (a direct callback: in the publisher's own thread
    when the recorder shares its session) with its arrival time, and only queued; the
    recorder's thread writes the queue out (and the 3D channels of what it wrote) every
    ``write_s``: 0.1 s, ten ticks per batch. Taking the sample in the delivering thread
    spares the thread wake-up per message that a plain callback costs (it hands each sample to a
    thread of its own: several per planner tick, more than the writing itself).

    Not a `core.bus.Node`: it records raw payloads (malformed ones too: they are part of
    what happened) and publishes nothing."""

    def __init__(self, session, out: str | Path, keyexpr: str | tuple[str, ...] = "quadarm/**", robot: RobotSpec | None = None,
                 split_bytes: int | None = None, split_s: float | None = None, flush_s: float = 0.5,
                 chunk_bytes: int = CHUNK_BYTES, write_s: float = 0.1, foxglove_3d: bool = False, clock: bool = True):
        """``clock=False``: no thread of its own; the owner calls `pump` every ``write_s``, or
        `pump_due` more often (``quadarm walk``: the planner's thread, after each tick's messages)."""
        self.out = Path(out)
        self.foxglove_3d = foxglove_3d
        self.keyexpr = keyexpr
        self.robot = robot
        self.split_bytes = split_bytes
        self.split_s = split_s
        self.flush_s = flush_s
        self.write_s = min(write_s, flush_s)
        self.chunk_bytes = chunk_bytes
        exprs = (keyexpr,) if isinstance(keyexpr, str) else tuple(keyexpr)
        self._one_robot = len({m.split_key(k)[0] for k in exprs}) == 1 and m.split_key(exprs[0])[0] != m.ANY_ROBOT
        self.files: list[Path] = []
        self.messages = 0
        self._lock = threading.Lock()  # the log: writing, flushing, rotating
        self._queue: deque[tuple[zenoh.Sample, int]] = deque()
        self._queue_lock = threading.Lock()  # arrival times in queue order, whichever thread delivers
        self._log = self._open()
        self._stop = threading.Event()
        self._due = time.monotonic() + self.flush_s  # the next flush
        self._next_write = 0.0  # pump_due's next pump
        self._flusher = None
        if clock:
            self._flusher = threading.Thread(target=self._flush_loop, name="recorder-flush", daemon=True)
            self._flusher.start()
        self._subs = [session.declare_subscriber(k, zenoh.handlers.Callback(self._on_sample, indirect=False)) for k in exprs]

    def _name(self, i: int) -> Path:
        if self.split_bytes is None and self.split_s is None:
            return self.out
        return self.out.with_name(f"{self.out.stem}-{i:03d}{self.out.suffix or '.mcap'}")

    def _open(self) -> McapLog:
        p = self._name(len(self.files))
        self.files.append(p)
        self._opened = time.monotonic()
        return McapLog(p, self.robot, chunk_bytes=self.chunk_bytes, foxglove_3d=self.foxglove_3d, one_robot=self._one_robot)

    def _on_sample(self, sample) -> None:
        # the sample as it came, with its arrival time: its key and bytes are taken out by the
        # recorder's thread (two calls into zenoh per message fewer in the publisher's thread)
        if self._stop.is_set():
            return
        with self._queue_lock:
            self._queue.append((sample, time.time_ns()))

    def _write_queued(self) -> None:
        """Write what is queued (the caller holds self._lock)."""
        q = self._queue
        while q:
            sample, t = q.popleft()
            self._log.add(str(sample.key_expr), sample.payload.to_bytes(), t)
            self.messages += 1

    def _flush_loop(self) -> None:
        while not self._stop.wait(self.write_s):
            self.pump()

    def pump_due(self) -> None:
        """`pump` once ``write_s`` has passed since the last time (an owner that calls this
        every tick: the queue is written ten ticks at a time, where writing each tick's few
        messages on their own cost more CPU in all)."""
        now = time.monotonic()
        if now >= self._next_write:
            self._next_write = now + self.write_s
            self.pump()

    def pump(self) -> None:
        """Write what is queued; once ``flush_s`` has passed since the last flush, flush the
        file (and rotate it when due). The work comes in small pieces, the 3D channels too: a
        burst every flush (50 ticks' transforms at once) was what made a walk in a CPU-capped
        cgroup miss its deadlines."""
        with self._lock:
            if self._stop.is_set():
                return
            self._write_queued()
            log = self._log
        if time.monotonic() < self._due:
            log.write_3d()  # outside the lock: samples are queued on while the 3D channels are computed
            return
        self._due = time.monotonic() + self.flush_s
        log.flush()
        with self._lock:
            if self._stop.is_set():
                return
            self._write_queued()
            rotate = (self.split_bytes is not None and self._log.size >= self.split_bytes) or \
                     (self.split_s is not None and time.monotonic() - self._opened >= self.split_s)
            if rotate:
                self._log.finish()
                self._log = self._open()

    def close(self) -> list[Path]:
        """Stop and finalize (the summary section makes the file indexed and seekable)."""
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:
                pass
        with self._lock:
            self._stop.set()
            self._write_queued()
            self._log.finish()
        if self._flusher is not None:
            self._flusher.join(timeout=2.0)
        return self.files


def time_window(start_ns: int | None, start_s: float | None, end_s: float | None) -> dict:
    """iter_messages arguments for the part of a recording from start_s to end_s seconds
    after its first message (start_ns)."""
    out = {}
    if start_ns is not None and start_s is not None:
        out["starting_at"] = start_ns + int(start_s * 1e9)
    if start_ns is not None and end_s is not None:
        out["ending_before"] = start_ns + int(end_s * 1e9)
    return out


class UnreadableRecording(ValueError):
    """A file that is not a recording that can be read whole; ``cut_off``: an MCAP file whose
    end is missing or damaged (a kill, a full disk, still being written), which `recover` saves."""

    def __init__(self, message: str, cut_off: bool = False):
        super().__init__(message)
        self.cut_off = cut_off


def check_recording(path: str | Path) -> None:
    """Raise UnreadableRecording unless path is an MCAP file whose summary reads (what a
    replay needs first): missing, empty, not MCAP, or cut off, each said so."""
    from mcap.reader import make_reader

    p = Path(path)
    if not p.is_file():
        raise UnreadableRecording(f"{p} does not exist" if not p.exists() else f"{p} is not a file")
    if p.stat().st_size == 0:
        raise UnreadableRecording(f"{p} is empty (0 bytes): not a recording")
    with open(p, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise UnreadableRecording(f"{p} is not an MCAP recording (it does not start with the MCAP magic)")
        f.seek(0)
        try:
            make_reader(f).get_summary()
        except Exception:  # no footer, or a summary that ends early: the mcap library's errors have no common base
            raise UnreadableRecording(f"{p} is cut off or damaged: its end does not read (a recording killed, on a full disk, "
                                      "or still being written)", cut_off=True) from None


def robot_of_attachments(files: dict[str, bytes]):
    """The robot a recording carries (its robot.toml attachment, with the calibration files
    attached beside it), loaded; None when it carries none."""
    from gait.robot import Robot

    if "robot.toml" not in files:
        return None
    cals = {n.removeprefix("calibration/").removesuffix(".toml"): data for n, data in files.items() if n.startswith("calibration/")}
    return Robot.from_spec(spec.loads(files["robot.toml"], "the robot.toml attached to the recording", cals))


class _NoRobot(ValueError):
    pass


def _robot_for_3d(path, attached: dict[str, bytes], robot):
    from gait.robot import Robot

    try:
        return robot_of_attachments(attached) or robot or Robot.load()
    except spec.DescriptionError as e:
        raise _NoRobot(f"{path}: the robot description it carries does not load ({e})") from None


def is_3d_channel(channel: Channel) -> bool:
    """Whether a recorded channel is one of the 3D channels (any robot's: rex/foxglove/transforms)."""
    from recordings.foxglove_scene import TOPICS

    return channel.message_encoding == "protobuf" and any(channel.topic == t or channel.topic.endswith("/" + t) for t in TOPICS)


def recover(bad: str | Path, fixed: str | Path, foxglove_3d: bool = True, robot=None) -> dict:
    """Rewrite what survived of a cut-off MCAP file (no footer: a SIGKILL, a full disk) into a
    valid one: every schema, channel, message, metadata and attachment up to the first broken
    record. With ``foxglove_3d`` (the default) the 3D channels are made anew from the bus
    channels (`Foxglove3D`; any the input had are left out), for the robot the recording
    carries (``robot`` if it carries none; else the default robot). Returns counts
    (``messages`` written in all, ``derived`` of them the 3D channels')."""
    with open(bad, "rb") as f:
        if f.read(8) != MCAP_MAGIC:
            raise ValueError(f"{bad} is not an MCAP file (it does not start with the MCAP magic)")
    counts = {"messages": 0, "derived": 0, "channels": 0, "schemas": 0, "metadata": 0, "attachments": 0, "truncated": False}
    schemas: dict[int, int] = {0: 0}
    channels: dict[int, int] = {}
    topics: dict[int, str] = {}
    attached: dict[str, bytes] = {}
    one_robot = True
    three_d: Foxglove3D | None = None
    derived: dict[str, int] = {}
    with open(bad, "rb") as f_in, open(fixed, "wb") as f_out:
        w = Writer(f_out, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        w.start(profile=PROFILE, library=f"quadarm {__version__} (recovered)")

        def write_3d(final=False):
            for window in three_d.take(final):
                counts["derived"] += three_d.write(w, derived, three_d.make(window))

        try:
            for rec in StreamReader(f_in, skip_magic=False).records:
                if isinstance(rec, Schema):
                    if rec.id not in schemas:
                        schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                        counts["schemas"] += 1
                elif isinstance(rec, Channel):
                    if rec.id not in channels and not (foxglove_3d and is_3d_channel(rec)):
                        channels[rec.id] = w.register_channel(rec.topic, rec.message_encoding, schemas.get(rec.schema_id, 0),
                                                              dict(rec.metadata))
                        topics[rec.id] = rec.topic
                        counts["channels"] += 1
                elif isinstance(rec, Message):
                    if rec.channel_id in channels:
                        w.add_message(channels[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
                        counts["messages"] += 1
                        if foxglove_3d:
                            if three_d is None:  # the robot's files come before the first message
                                three_d = Foxglove3D(_robot_for_3d(bad, attached, robot), one_robot)
                            three_d.put(topics[rec.channel_id], rec.data, rec.log_time)
                            write_3d()
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, dict(rec.metadata))
                    counts["metadata"] += 1
                    if rec.name == "quadarm":
                        one_robot = rec.metadata.get("foxglove_3d_robots", "one") == "one"
                elif isinstance(rec, Attachment):
                    w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
                    counts["attachments"] += 1
                    attached[rec.name] = rec.data
        except _NoRobot:
            raise
        except Exception as e:  # the cut: a record or chunk that ends early, a bad CRC
            counts["truncated"] = True
            counts["stopped_at"] = f"{type(e).__name__}: {e}"
        if three_d is not None:
            write_3d(final=True)
        counts["messages"] += counts["derived"]
        w.finish()
    return counts


def finish(path: str | Path, robot=None) -> dict:
    """Complete a recording in place: `recover` it, with its 3D channels, into a temporary file
    beside it (``.NAME.finishing``), which then replaces it (an atomic rename). Until then the
    recording is as it was: a finish that is killed leaves a valid recording of the bus channels
    (and a temporary file, which the next finish writes over). Returns `recover`'s counts."""
    path = Path(path)
    tmp = finishing_path(path)
    try:
        counts = recover(path, tmp, True, robot)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return counts


def finishing_path(path: str | Path) -> Path:
    """The temporary file `finish` writes a recording's completed copy to."""
    path = Path(path)
    return path.with_name(f".{path.name}.finishing")
