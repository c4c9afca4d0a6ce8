"""The bus: zenoh sessions configured for a machine with loopback only (or many machines),
and the small Node base that every quadarm node is.

A node is handed an open session; it declares its liveliness token, its publishers and its
subscribers, and nothing else. A launcher decides whether nodes share a process and a session.

Default session (no options): peer mode, multicast scouting off (it finds nothing
on loopback), listening on tcp/127.0.0.1:7447; when that port is taken (another quadarm
process listens there) the session connects to it instead. So any number of quadarm
processes on one machine find each other with no configuration.

Namespaces (a class of robots on one network): a session opened with ``namespace`` (``--namespace
NAME``) is that robot's, and every Node on it puts its keys and its liveliness token under the
name (`core.messages.key_in`): NAME/quadarm/gait/targets, NAME/quadarm/alive/planner. The nodes'
own code never sees it: keys come back to their handlers as the robot with no namespace has them.

Who is alive: every Node declares a liveliness token (quadarm/alive/NAME); `Alive` follows them per
robot, `refuse_alive` keeps a second node of a name out of a robot (one planner per robot).
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import os
import re
import sys
import threading
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

import zenoh

from core import messages as m
from core import secure

log = logging.getLogger("core.bus")

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MODES = ("peer", "client", "router")

# A thread woken for its deadline (the planner's tick; a message delivered by zenoh) waits for the
# interpreter lock until the thread that holds it lets go, and CPython asks that thread to after
# the switch interval: 5 ms by default, half a tick. The recorder's thread computing a batch of
# 3D channels, or a viewer's, then delays the tick by up to that much. The robot's processes
# ask after 0.5 ms.
SWITCH_INTERVAL_S = 0.0005


def set_switch_interval(seconds: float = SWITCH_INTERVAL_S) -> None:
    """How soon a thread holding the interpreter lock is asked to hand it to one that waits
    (``sys.setswitchinterval``), for this whole process: every quadarm command sets it."""
    sys.setswitchinterval(seconds)


# --realtime: the robot's processes on the real-time scheduler (SCHED_FIFO) at this priority, so a
# tick's wake-ups (the planner's timer, zenoh's threads taking a message off the socket, the node's
# callback) run as soon as they are due, before any process of the normal scheduler (a recorder, a
# web page, a build). Low among real-time priorities (1-99): the kernel's own threads stay above.
REALTIME_PRIORITY = 10


class RealtimeError(RuntimeError):
    """This process may not use the real-time scheduler (--realtime); the message says what would let it."""


def set_realtime(priority: int = REALTIME_PRIORITY) -> int:
    """Put every thread of this process on the real-time scheduler (SCHED_FIFO at ``priority``);
    the threads it starts later (zenoh's, a node's) inherit it, so call it before opening a
    session. Each such thread still sleeps between messages and ticks: the kernel keeps 5 % of
    every second for the normal scheduler (sched_rt_runtime_us) even if one spun. Returns how
    many threads were changed; raises `RealtimeError` when the process may not."""
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
        raise RealtimeError("--realtime needs Linux's real-time scheduler (SCHED_FIFO), which this system does not offer")
    param = os.sched_param(priority)
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    done = 0
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
        except ProcessLookupError:  # a thread that ended meanwhile
            continue
        except PermissionError:
            raise RealtimeError(f"--realtime: this process may not use the real-time scheduler (SCHED_FIFO {priority}): run it "
                                f"as root, give it CAP_SYS_NICE, or allow the user real-time priorities (`ulimit -r {priority}`, "
                                f"or LimitRTPRIO={priority} in its systemd unit)") from None
        done += 1
    return done


_heap_frozen = False


def freeze_heap() -> None:
    """The end of a process's start-up (the first call; later ones do nothing): collect what
    the imports and the set-up left, then move every object alive now out of the collector's
    reach (``gc.freeze``). The imports (numpy, zenoh, the robot's limits) leave objects that never
    go away, and every full collection walked them all at once, in the middle of a tick; after
    this a collection sees only what the running nodes made since. Once only: a frozen object
    that later becomes garbage in a cycle is never collected (a process that runs robot after
    robot, a test run, would keep them all)."""
    global _heap_frozen
    if _heap_frozen:
        return
    _heap_frozen = True
    gc.collect()
    gc.freeze()


@dataclass
class BusOptions:
    """What every command takes: --mode, --listen, --connect, --zenoh-config, and --secure DIR
    --identity NAME (the locked bus: core/secure.py)."""

    mode: str = "peer"
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    config_file: str | None = None
    secure: str | None = None  # a profile directory (quadarm secure init): client over mTLS only
    identity: str | None = None  # with secure: which of the profile's identities this session is
    namespace: str | None = None  # the robot this session is (its keys under NAME/); None: no namespace

    def __post_init__(self):
        if self.namespace is not None:
            m.check_namespace(self.namespace)

    @classmethod
    def from_args(cls, args) -> "BusOptions":
        secure = getattr(args, "secure", None)
        return cls(getattr(args, "mode", None) or ("client" if secure else "peer"), list(getattr(args, "listen", None) or []),
                   list(getattr(args, "connect", None) or []), getattr(args, "zenoh_config", None),
                   secure, getattr(args, "identity", None), getattr(args, "namespace", None))


class BusError(zenoh.ZError):
    """The session could not be opened as the options say: no router at a --connect endpoint, a
    --listen endpoint taken, a config zenoh refused. The message says which and what to do; a
    ZError still (callers that retry until a router is up catch that)."""


# zenoh's own endpoint protocols; those before the split take HOST:PORT
ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial", "vsock")
_HOST_PORT_PROTOCOLS = ENDPOINT_PROTOCOLS[:5]
ENDPOINT_SHAPE = "PROTOCOL/HOST:PORT, e.g. tcp/192.168.1.20:7447 or tcp/[::1]:7447"


def check_endpoint(text: str) -> str:
    """A zenoh endpoint as --listen and --connect take it (``tcp/HOST:PORT``, any zenoh
    protocol, ``?metadata`` and ``#config`` after it); raises ValueError saying what one looks like.

    >>> check_endpoint("tcp/192.168.1.20:7447")
    'tcp/192.168.1.20:7447'
    """
    proto, slash, rest = text.partition("/")
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if not slash or not proto or not address:
        hint = f" (did you mean tcp/{text}?)" if re.fullmatch(r"[\w.\-\[\]:]+:\d+", text) else ""
        raise ValueError(f"{text!r} is not a zenoh endpoint{hint}: an endpoint is {ENDPOINT_SHAPE}")
    if proto not in ENDPOINT_PROTOCOLS:
        raise ValueError(f"{text!r}: no zenoh protocol {proto!r} (allowed: {', '.join(ENDPOINT_PROTOCOLS)}); "
                         f"an endpoint is {ENDPOINT_SHAPE}")
    host, colon, port = address.rpartition(":")
    if proto in _HOST_PORT_PROTOCOLS and not (colon and host and port.isdigit() and int(port) <= 65535):
        raise ValueError(f"{text!r}: a {proto} endpoint is {proto}/HOST:PORT with a port 0..65535, e.g. {proto}/192.168.1.20:7447")
    return text


def _endpoint_arg(text: str) -> str:
    try:
        return check_endpoint(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _namespace_arg(text: str) -> str:
    try:
        return m.check_namespace(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_bus_arguments(parser, namespace: bool = True) -> None:
    g = parser.add_argument_group("bus (zenoh)")
    g.add_argument("--mode", choices=MODES, help="zenoh session mode (default peer; client with --secure)")
    g.add_argument("--listen", action="append", metavar="ENDPOINT", type=_endpoint_arg, help=f"listen on ENDPOINT (repeatable; default {DEFAULT_ENDPOINT} if free)")
    g.add_argument("--connect", action="append", metavar="ENDPOINT", type=_endpoint_arg, help="connect to ENDPOINT (repeatable; e.g. tcp/192.168.1.10:7447)")
    g.add_argument("--zenoh-config", metavar="FILE", help="a zenoh JSON5 config file; the options above override it")
    g.add_argument("--secure", metavar="DIR", help="the locked bus: a profile from `quadarm secure init DIR` (client over mutual TLS only)")
    g.add_argument("--identity", metavar="NAME", help="with --secure: the identity to run as (planner, leg-fl, ..., recorder, viewer, teleop)")
    if not namespace:  # the router serves every robot
        return
    g.add_argument("--namespace", metavar="NAME", type=_namespace_arg,
                   help="the robot's name on a shared bus: its keys are NAME/quadarm/... (default: the robot description's "
                   "namespace, else none: quadarm/...)")


def make_config(opts: BusOptions, listen: list[str] | None = None, connect: list[str] | None = None) -> zenoh.Config:
    cfg = zenoh.Config.from_file(opts.config_file) if opts.config_file else zenoh.Config()
    cfg.insert_json5("mode", json.dumps(opts.mode))
    if not opts.config_file:
        cfg.insert_json5("scouting/multicast/enabled", "false")
    if listen is not None:
        cfg.insert_json5("listen/endpoints", json.dumps(listen))
    if connect is not None:
        cfg.insert_json5("connect/endpoints", json.dumps(connect))
    return cfg


class NamespacedSession:
    """A zenoh session that knows which robot it is (``namespace``): what `open_session` returns
    for options with a namespace. It only carries the name; everything else is the session's."""

    __slots__ = ("_session", "namespace")

    def __init__(self, session: zenoh.Session, namespace: str):
        self._session = session
        self.namespace = m.check_namespace(namespace)

    def __getattr__(self, name):
        return getattr(self._session, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._session.close()


def namespace_of(session) -> str | None:
    """The robot a session is (None: a plain session, the robot with no namespace)."""
    return getattr(session, "namespace", None)


def open_session(opts: BusOptions | None = None) -> zenoh.Session:
    """Open a session as the options say; with neither --listen nor --connect, listen on the
    default endpoint, or connect to it when another process already listens there. With a
    namespace, the session is a `NamespacedSession`."""
    opts = opts or BusOptions()
    namespace = secure.session_namespace(opts) if opts.secure else opts.namespace
    try:
        session = _open(opts)
    except zenoh.ZError as e:
        raise BusError(open_problem(opts, e)) from None
    return session if namespace is None else NamespacedSession(session, namespace)


def open_problem(opts: BusOptions, e: Exception) -> str:
    """What a ZError from opening a session means, in one line (zenoh's own text, without
    the Rust source location, when it is none of the known ones)."""
    text = re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(e)).strip()
    if "Unable to connect" in text:
        where = ", ".join(opts.connect) or DEFAULT_ENDPOINT
        return (f"no router at {where}: nothing answered there (start one with `quadarm router` on that machine, "
                "or check the address and --connect)")
    if "listener" in text.lower() or "Address already in use" in text:
        where = ", ".join(opts.listen) or DEFAULT_ENDPOINT
        return f"cannot listen on {where}: {text} (another process has that port? give another --listen)"
    return f"the bus could not be opened{f' with --zenoh-config {opts.config_file}' if opts.config_file else ''}: {text}"


def _open(opts: BusOptions) -> zenoh.Session:
    if opts.secure:
        return zenoh.open(secure.client_config(opts))  # refuses any mode but client (the router: quadarm.launch.run_router)
    if opts.listen or opts.connect or opts.config_file:
        return zenoh.open(make_config(opts, opts.listen or ([] if opts.mode == "client" else None), opts.connect or None))
    if opts.mode == "client":
        return zenoh.open(make_config(opts, [], [DEFAULT_ENDPOINT]))
    try:
        return zenoh.open(make_config(opts, [DEFAULT_ENDPOINT], []))
    except zenoh.ZError:
        return zenoh.open(make_config(opts, [], [DEFAULT_ENDPOINT]))


SESSION_NAMESPACE = object()  # a Node's default namespace: its session's

# The publishers of an urgent topic (the tick's path, the estop) put at zenoh's highest data
# priority: its own queue on every link, sent before the DATA priority's (a burst of states, events
# or a recorder's traffic queued on the same link does not delay a tick). Not express: an express
# message takes a batch of its own, a link's queue holds two batches per priority, and when zenoh's
# sending thread is late (a loaded machine) a tick's four servo commands to one subscriber then
# wait and are dropped (measured: a fifth of the ticks incomplete); batched, they share one.
# Congestion control stays zenoh's default (drop): a servo command that cannot be sent is
# replaced by the next tick's, never blocks the tick.
URGENT_QOS = {"priority": zenoh.Priority.REAL_TIME}

ALIVE_ROOT = m.ALIVE.format(node="")  # quadarm/alive/: a token's key is this and the node's name
PLANNER = "planner"  # the planner's node name (gait.node.GaitNode): one per robot

# A session just opened learns who else is on the bus as its links come up: the peer it connects
# to tells it at once, a peer found through that one is connected 10-15 ms after open (measured
# here, on loopback). What is alive is read after this long; a session with no peer and no router
# at all is alone on the bus and reads it at once.
SETTLE_S = 0.3

# A stop must get through: the estop is said this many times, ESTOP_GAP_S apart (the CLI's estop
# and teleop's estop key alike).
ESTOP_SENDS = 3
ESTOP_GAP_S = 0.05


def settle(session, settle_s: float = SETTLE_S) -> None:
    """Give a newly opened session the time to hear from the bus who is there (and its new
    subscribers the time to reach the publishers), unless it is alone on the bus."""
    info = session.info
    if info.peers_zid() or info.routers_zid():
        time.sleep(settle_s)


class Alive:
    """The nodes alive on the bus, from their liveliness tokens, kept up to date until `close`:
    one robot's (``namespace``, default the session's; None the robot with no namespace) or, with
    ``all_robots``, every robot's. ``on_change(namespace, node, alive)`` is called for each token
    that comes or goes (zenoh's thread). Not a Node: it has no token of its own."""

    def __init__(self, session, namespace: str | None | object = SESSION_NAMESPACE, all_robots: bool = False,
                 on_change: Callable[[str | None, str, bool], None] | None = None):
        self.namespace = namespace_of(session) if namespace is SESSION_NAMESPACE else namespace
        self._lock = threading.Lock()
        self._nodes: dict[str | None, set[str]] = {}
        self._on_change = on_change
        self._subs = [session.liveliness().declare_subscriber(k, self._on_sample, history=True)
                      for k in m.keys_in(self.namespace, m.ALIVE.format(node="**"), all_robots)]

    def _on_sample(self, sample) -> None:
        ns, local = m.split_key(str(sample.key_expr))
        node, alive = local[len(ALIVE_ROOT):], sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            nodes = self._nodes.setdefault(ns, set())
            changed = (node not in nodes) if alive else (node in nodes)
            (nodes.add if alive else nodes.discard)(node)
        if changed and self._on_change is not None:
            self._on_change(ns, node, alive)

    def nodes(self, namespace: str | None | object = SESSION_NAMESPACE) -> set[str]:
        """The nodes alive now in one robot (default: the one this watches): planner, leg/fl, ..."""
        ns = self.namespace if namespace is SESSION_NAMESPACE else namespace
        with self._lock:
            return set(self._nodes.get(ns, ()))

    def robots(self) -> dict[str | None, set[str]]:
        """Every robot with a node alive now: its namespace -> its nodes."""
        with self._lock:
            return {ns: set(nodes) for ns, nodes in self._nodes.items() if nodes}

    def close(self) -> None:
        undeclare(self._subs)


def undeclare(declared: list) -> None:
    """Undeclare each subscriber, queryable or token of a list, and empty it (one already gone
    with its session is no error)."""
    for d in declared:
        try:
            d.undeclare()
        except Exception:
            pass
    declared.clear()


def robot_name(namespace: str | None) -> str:
    """A robot as a person calls it: "robot rex", "the robot with no namespace"."""
    return f"robot {namespace}" if namespace else "the robot with no namespace"


SECOND_ROBOT = ("a second would drive the same legs; to run a second robot here, give it a name of its own: "
                "--namespace NAME")


class AlreadyAlive(RuntimeError):
    """Nodes that were to start (or that a command would fight) are alive on the bus already,
    in the same robot; ``why`` says what that would do and what to do instead."""

    def __init__(self, nodes, namespace: str | None, why: str = SECOND_ROBOT):
        self.nodes, self.namespace = sorted(nodes), namespace
        super().__init__(f"{', '.join(self.nodes)} of {robot_name(namespace)} {'is' if len(self.nodes) == 1 else 'are'} "
                         f"already alive on this bus: {why}")


def refuse_alive(session, names, namespace: str | None | object = SESSION_NAMESPACE, why: str = SECOND_ROBOT,
                 settle_s: float = SETTLE_S) -> None:
    """Raise `AlreadyAlive` when any node of ``names`` (planner, leg/fl, ...) is alive in the
    robot (default: the session's) after the bus had ``settle_s`` to say so. Declares nothing:
    the nodes already there notice nothing."""
    alive = Alive(session, namespace)
    try:
        settle(session, settle_s)
        taken = alive.nodes() & set(names)
    finally:
        alive.close()
    if taken:
        raise AlreadyAlive(taken, alive.namespace, why)



class Node:
    """Base of every node: a name, a liveliness token, sequence numbers per key, strict
    decoding with counted drops, and events on quadarm/events.

    ``namespace`` (default: the session's, see `NamespacedSession`; None: none) puts every key the node
    publishes, subscribes to, latches or watches under that robot's name; the keys a node is
    given and hands its handlers are the robot's own (quadarm/...), whatever its name."""

    def __init__(self, session: zenoh.Session, name: str, namespace: str | None | object = SESSION_NAMESPACE):
        self.session = session
        self.name = name
        self.namespace = namespace_of(session) if namespace is SESSION_NAMESPACE else \
            (m.check_namespace(namespace) if namespace is not None else None)
        self._prefix = m.key_in(self.namespace, "")
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._subs: list = []
        self._pub_lock = threading.Lock()  # the subclasses' own locks are theirs
        self._hot: dict[str, tuple] = {}  # publish: key -> (publisher, its lock, [its next seq])
        self.dropped: Counter[str] = Counter()  # malformed payloads, per key
        self.handler_errors = 0
        self.errors_by_what: Counter[str] = Counter()
        self._token = session.liveliness().declare_token(self.key(m.ALIVE.format(node=name)))
        self._closed = False

    def key(self, key: str) -> str:
        """The key (or expression) as it is on the bus: under this node's namespace."""
        return m.key_in(self.namespace, key)

    def local_key(self, key: str) -> str:
        """A key from the bus as this robot has it with no namespace (rex/quadarm/x -> quadarm/x)."""
        if self.namespace is None:
            return key
        if key.startswith(self._prefix):  # the robot's own key (not an expression for every robot: */quadarm/estop)
            return key[len(self._prefix):]
        return m.split_key(key)[1]

    # -- publishing ----------------------------------------------------------------------------

    def declare(self, *keys: str) -> None:
        """Declare the publishers of keys now (a node's hot keys: `publish` would otherwise
        declare each on its first message, inside whatever callback sends it)."""
        with self._pub_lock:
            for key in keys:
                if key not in self._pubs:
                    self._pubs[key] = self._declare_publisher(key)

    def _declare_publisher(self, key: str) -> zenoh.Publisher:
        """The publisher of a key, with its topic's QoS: an urgent topic's (`core.messages.Topic.urgent`)
        go at zenoh's REAL_TIME priority; the others at its default (DATA). Both batched."""
        topic = m.topic_for_key(key)
        qos = URGENT_QOS if topic is not None and topic.urgent else {}
        return self.session.declare_publisher(self.key(key), **qos)

    def publish(self, key: str, msg: m.Message) -> m.Message:
        """Stamp msg with this node's next seq for key and the bus clock, and put it.
        After close() nothing is sent (late callbacks of a closing node).

        The seq, the stamp and the put are taken under the key's own lock, so messages on a key
        go out in the order of their seqs whatever thread sends them (events come from several).
        A lock per key, not per node: a planner's targets put (which carries the legs' work when
        they share its session) never holds up its events. Reentrant: a put's direct subscribers
        in this thread may publish on this node again."""
        if self._closed:
            return msg
        hot = self._hot.get(key)  # (publisher, lock, [next seq]) once the key has been published on
        if hot is None:
            hot = self._hot_key(key)
        pub, lock, seq = hot
        with lock:
            msg.seq = seq[0]
            seq[0] += 1
            msg.stamp_ns = m.now_ns()
            pub.put(m.encode(msg))
        return msg

    def _hot_key(self, key: str) -> tuple:
        """The publisher, the lock and the next seq of a key, made on its first message and
        then read without the node's lock (a dict lookup: `publish` runs several times a tick)."""
        with self._pub_lock:
            hot = self._hot.get(key)
            if hot is None:
                pub = self._pubs.get(key)
                if pub is None:
                    pub = self._pubs[key] = self._declare_publisher(key)
                hot = self._hot[key] = (pub, threading.RLock(), [0])
        return hot

    def event(self, kind: str, message: str, level: str = "info", **detail) -> None:
        log.log(logging.WARNING if level != "info" else logging.INFO, "%s: %s", self.name, message)
        self.publish_event(kind, message, level, **detail)

    def publish_event(self, kind: str, message: str, level: str = "info", **detail) -> None:
        """An event on quadarm/events only (for one that was already told to a person)."""
        self.publish(m.EVENTS.key, m.Event(source=self.name, kind=kind, level=level, message=message, detail=detail))

    def report_error(self, what: str, exc: BaseException, **detail) -> None:
        """An exception that a node's callback or worker caught so as to keep running: counted,
        logged with its traceback (the first of each kind, then every 100th, so a bug on every
        tick cannot flood the log) and said on quadarm/events with where it was raised.
        Never raises itself."""
        self.handler_errors += 1
        self.errors_by_what[what] += 1
        n = self.errors_by_what[what]
        try:
            tb = traceback.extract_tb(exc.__traceback__)
            where = f" at {tb[-1].filename}:{tb[-1].lineno}" if tb else ""
            if n == 1 or n % 100 == 0:
                log.error("%s: %s failed (%d so far)", self.name, what, n, exc_info=exc)
                self.publish_event("error", f"{what} failed: {type(exc).__name__}: {exc}{where}", "error", count=n, **detail)
        except Exception:  # the bus may be closing: the count stays
            pass

    # -- subscribing ---------------------------------------------------------------------------

    def subscribe(self, topic: m.Topic, handler: Callable[[str, m.Message], None], key: str | None = None,
                  direct: bool = False) -> None:
        """Call handler(key, message) for every valid message on key (default: the topic's
        key, with {leg} as a wildcard; under the node's namespace). Malformed payloads are
        dropped, counted and reported; an exception in the handler is counted and reported; the
        node keeps running.

        ``direct``: the handler runs in the thread that delivers the message instead of a
        thread of its own (zenoh-python's default hands every sample to a Python thread per
        subscriber). From a publisher in the same session that is the publisher's own thread,
        inside its put: a planner tick then carries its message through leg nodes and bridges
        of its process with no thread hand-off. From another process it is zenoh's receiving
        thread. For the hot path only: such a handler must be short and must not block."""
        expr = self.key(key or topic.wildcard)
        m.decoder(topic.type)  # made now, not on the first message

        def on_sample(sample) -> None:
            k = str(sample.key_expr)
            try:
                msg = m.decode(sample.payload.to_bytes(), topic.type)
            except m.DecodeError as e:
                self.dropped[k] += 1
                n = self.dropped[k]
                if n <= 3 or n % 100 == 0:  # say it, without flooding the bus
                    self.event("malformed", f"dropped a payload on {k}: {e}", "warning", key=k, dropped=n)
                return
            try:
                handler(self.local_key(k), msg)
            except Exception as e:  # a bug must not kill the node; it must be seen
                self.report_error(f"handler for {k}", e, key=k)

        self._subs.append(self.session.declare_subscriber(expr, zenoh.handlers.Callback(on_sample, indirect=False)
                                                          if direct else on_sample))

    def latch(self, engage: m.Topic, release: m.Topic, handler: Callable[[bool, m.Message], None],
              timeout_s: float = 0.3) -> None:
        """Follow a latched state (the estop) set by messages on one topic and cleared by
        messages on another, so that late joiners learn it: handler(engaged, message) for
        each. While it is engaged this node answers queries on the engage key with the
        message that engaged it, and at start it asks the others: any answer engages it (the
        safe side: a node that missed a release keeps a newcomer stopped until the next
        release). Only an engage is ever latched, so an answer can never release."""
        bus_key = self.key(engage.key)
        last: dict[str, bytes] = {}

        def on_engage(k: str, msg: m.Message) -> None:
            last["engaged"] = m.encode(msg)
            handler(True, msg)

        def on_release(k: str, msg: m.Message) -> None:
            last.pop("engaged", None)
            handler(False, msg)

        def on_query(query) -> None:
            data = last.get("engaged")
            if data is not None:
                query.reply(bus_key, data)

        self.subscribe(engage, on_engage)
        self.subscribe(release, on_release)
        self._subs.append(self.session.declare_queryable(bus_key, on_query))
        for reply in self.session.get(bus_key, timeout=timeout_s):
            if reply.ok is None:
                continue
            try:
                msg = m.decode(reply.ok.payload.to_bytes(), engage.type)
            except m.DecodeError:
                continue
            on_engage(engage.key, msg)
            break

    def on_liveliness(self, expr: str, handler: Callable[[str, bool], None]) -> None:
        """handler(key, alive) for each liveliness token matching expr (under the node's
        namespace), past ones included."""
        def on_sample(sample) -> None:
            handler(self.local_key(str(sample.key_expr)), sample.kind == zenoh.SampleKind.PUT)

        self._subs.append(self.session.liveliness().declare_subscriber(self.key(expr), on_sample, history=True))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        try:
            self._token.undeclare()
        except Exception:
            pass


class Repeater:
    """Publishes a node's current command again and again, so that it holds on the robot (a
    command from the bus lapses after the robot description's ``command_lease_s``, 0.5 s by
    default, unless repeated): ``set(key, message)`` replaces what is repeated (and sends it at
    once), ``clear()`` stops repeating it (the robot comes to a stand when the lease runs out).
    Several keys may be repeated at once (a pose is a velocity and a pose command)."""

    def __init__(self, node: Node, rate_hz: float = m.COMMAND_REPEAT_HZ):
        if not rate_hz >= 10.0:
            raise ValueError(f"a command is repeated at 10 Hz at least (its lease is 0.5 s by default), got {rate_hz}")
        self.node = node
        self.period_s = 1.0 / rate_hz
        self.sent = 0
        self._current: dict[str, m.Message] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"repeat {node.name}", daemon=True)
        self._thread.start()

    def set(self, key: str, msg: m.Message) -> None:
        with self._lock:
            self._current[key] = msg
            self._send(key, msg)

    def clear(self, key: str | None = None) -> None:
        with self._lock:
            if key is None:
                self._current.clear()
            else:
                self._current.pop(key, None)

    def _send(self, key: str, msg: m.Message) -> None:
        self.node.publish(key, msg)
        self.sent += 1

    def _run(self) -> None:
        nxt = time.monotonic()
        while True:
            nxt += self.period_s
            if self._stop.wait(max(0.0, nxt - time.monotonic())):
                return
            nxt = max(nxt, time.monotonic() - self.period_s)  # after a stall: on from now, no burst
            with self._lock:
                for key, msg in self._current.items():
                    try:
                        self._send(key, msg)
                    except Exception as e:  # a closing session: the command ends with it
                        log.warning("%s: repeating %s failed: %s", self.node.name, key, e)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
