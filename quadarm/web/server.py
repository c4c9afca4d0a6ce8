"""The HTTP and WebSocket server of `quadarm web` (aiohttp): the page and its modules from
static/, one WebSocket per open page.

What goes over the WebSocket is JSON, one object per message, with ``t`` saying which:

- page to server: ``login`` {token} (the locked bus only), ``cmd`` {vx, vy, yaw_rate, gait,
  height} 20 times a second while the stick is held, ``stop`` when it is let go, ``visible``
  {v}, ``estop``, ``release``;
- server to page: ``login`` (a password is needed), ``denied`` {why}, ``hello`` {page, rights,
  config}, ``status`` (ten times a second: the robot as `Status.snapshot` has it, and
  ``driver``: "you", the page that drives, or ""), ``said`` {text} (why something was not done).

On the locked bus a page gets nothing, and can put nothing on the bus, before its password is
right; a wrong one is answered after a second (guessing is slow) and the socket is closed.
"""

from __future__ import annotations

import asyncio
import hmac
import itertools
import json
import math
import signal
import ssl
import sys
from dataclasses import replace
from pathlib import Path
from typing import Callable

from aiohttp import WSMsgType, web

from core import messages as m
from core import secure
from core.bus import BusOptions, Node, open_session
from quadarm.gamepad import heights_for, load_mapping
from quadarm.teleop import Commander, TeleopState

from .controls import ALL_RIGHTS, WATCH_AND_STOP, WATCHDOG_S, Controls, Page
from .status import Status, body_outline

STATIC = Path(__file__).with_name("static")
STATUS_HZ = 10.0
DENIED_DELAY_S = 1.0
MAX_MESSAGE = 4096  # bytes: a page's messages are a few dozen


class Access:
    """Who gets which rights. ``tokens`` None: the open bus, every page gets them all; else
    token -> rights, and a page without a right token gets nothing."""

    def __init__(self, tokens: dict[str, frozenset[str]] | None = None, all_rights: frozenset[str] = frozenset()):
        self.tokens, self.all_rights = tokens, all_rights

    @property
    def open(self) -> bool:
        return self.tokens is None

    def rights(self, token: object) -> frozenset[str] | None:
        if self.tokens is None:
            return self.all_rights
        if not isinstance(token, str):
            return None
        found = None
        for t, rights in self.tokens.items():  # compared in constant time, every one
            if hmac.compare_digest(t.encode(), token.encode()):
                found = rights
        return found


def parse_command(msg: dict, config: dict) -> TeleopState:
    """A page's ``cmd`` as a TeleopState: velocities clamped to the page's maxima, the height
    to what the planner lets every foot reach. Raises ValueError saying what was wrong."""
    out = {}
    for name in ("vx", "vy", "yaw_rate"):
        v = msg.get(name, 0.0)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{name} must be a finite number, got {v!r}")
        top = config["max"][name]
        out[name] = max(-top, min(top, float(v)))
    gait = msg.get("gait", "trot")
    if gait not in m.GAITS:
        raise ValueError(f"gait must be one of {', '.join(m.GAITS)}, got {gait!r}")
    h = msg.get("height")
    if h is not None:
        if isinstance(h, bool) or not isinstance(h, (int, float)) or not math.isfinite(h):
            raise ValueError(f"height must be a finite number of mm or null, got {h!r}")
        h = max(config["height"]["lo"], min(config["height"]["hi"], float(h)))
    return TeleopState(gait=gait, body_height=h, **out)


class WebApp:
    def __init__(self, controls: Controls, status: Status, access: Access, config: dict):
        self.controls, self.status, self.access, self.config = controls, status, access, config
        self._ids = itertools.count(1)
        self._sockets: dict[int, web.WebSocketResponse] = {}
        self._notes: dict[int, str] = {}
        self._tasks: list[asyncio.Task] = []

    def app(self) -> web.Application:
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._ws)
        app.router.add_static("/static", STATIC)
        app.on_startup.append(self._start)
        app.on_shutdown.append(self._shutdown)
        return app

    async def _index(self, request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})

    # -- the loops ---------------------------------------------------------------------------

    async def _start(self, app) -> None:
        loop = asyncio.get_running_loop()
        # the estop as the bus says it is: handed from the bus's thread to this loop
        self.status.on_estop = lambda engaged: loop.call_soon_threadsafe(self.controls.estop_changed, engaged)
        if self.status.estop is not None:
            self.controls.estop_changed(True)
        self._tasks = [asyncio.create_task(self._every(1.0 / m.COMMAND_REPEAT_HZ, self.controls.tick)),
                       asyncio.create_task(self._every(1.0 / STATUS_HZ, self._push_status))]

    async def _shutdown(self, app) -> None:
        for t in self._tasks:
            t.cancel()
        self.controls.close()
        for ws in list(self._sockets.values()):
            await ws.close()

    @staticmethod
    async def _every(period_s: float, fn: Callable[[], object]) -> None:
        loop = asyncio.get_running_loop()
        nxt = loop.time()
        while True:
            nxt = max(nxt + period_s, loop.time())
            await asyncio.sleep(nxt - loop.time())
            r = fn()
            if asyncio.iscoroutine(r):
                await r

    async def _push_status(self) -> None:
        if not self._sockets:
            return
        snap = self.status.snapshot()
        for pid, ws in list(self._sockets.items()):
            page = self.controls.pages.get(pid)
            if page is None:
                continue
            data = dict(snap, t="status", driver=self.controls.driver_for(page), note=self._notes.get(pid, ""))
            try:
                await ws.send_str(json.dumps(data))
            except (ConnectionError, RuntimeError):
                pass

    # -- one page ----------------------------------------------------------------------------

    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(max_msg_size=MAX_MESSAGE, heartbeat=5.0)
        await ws.prepare(request)
        peer = request.remote or "?"
        rights = self.access.rights(None) if self.access.open else None
        if rights is None:
            await ws.send_json({"t": "login"})
            rights = await self._login(ws)
            if rights is None:
                await ws.close()
                return ws
        page = Page(next(self._ids), peer, rights)
        self.controls.join(page)
        self._sockets[page.id] = ws
        try:
            await ws.send_json({"t": "hello", "page": page.id, "rights": sorted(rights), "config": self.config})
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                note = self._handle(page, msg.data)
                if note is not None and note != self._notes.get(page.id):
                    self._notes[page.id] = note
                    if note:
                        await ws.send_json({"t": "said", "text": note})
        finally:
            self._sockets.pop(page.id, None)
            self._notes.pop(page.id, None)
            self.controls.leave(page.id)
        return ws

    async def _login(self, ws: web.WebSocketResponse) -> frozenset[str] | None:
        async for msg in ws:
            if msg.type != WSMsgType.TEXT:
                continue
            try:
                data = json.loads(msg.data)
            except ValueError:
                data = {}
            rights = self.access.rights(data.get("token") if isinstance(data, dict) and data.get("t") == "login" else None)
            if rights is not None:
                return rights
            await asyncio.sleep(DENIED_DELAY_S)
            await ws.send_json({"t": "denied", "why": "wrong password"})
            return None
        return None

    def _handle(self, page: Page, text: str) -> str | None:
        """One message of a page: what to tell it ("" all well), None for nothing new."""
        try:
            msg = json.loads(text)
        except ValueError:
            return "not JSON"
        kind = msg.get("t") if isinstance(msg, dict) else None
        c = self.controls
        if kind == "cmd":
            try:
                s = parse_command(msg, self.config)
            except ValueError as e:
                return f"command refused: {e}"
            return c.command(page.id, s)
        if kind == "stop":
            c.stop(page.id)
            return None
        if kind == "visible":
            c.set_visible(page.id, bool(msg.get("v")))
            return None
        if kind == "estop":
            return c.engage(page.id)
        if kind == "release":
            return c.release(page.id)
        return f"unknown message {kind!r} (cmd, stop, visible, estop, release)"


def tls_context(cert: Path, key: Path) -> ssl.SSLContext:
    ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    ctx.load_cert_chain(str(cert), str(key))
    return ctx


async def _serve(app: web.Application, host: str, port: int, ssl_context, ready: Callable[[], None],
                 duration_s: float | None) -> None:
    runner = web.AppRunner(app, handle_signals=False)
    await runner.setup()
    try:
        site = web.TCPSite(runner, host, port, ssl_context=ssl_context)
        await site.start()
        ready()
        done = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, done.set)
        try:
            await asyncio.wait_for(done.wait(), duration_s)
        except asyncio.TimeoutError:
            pass
    finally:
        await runner.cleanup()


def serve(webapp: WebApp, host: str, port: int, ssl_context: ssl.SSLContext | None = None,
          ready: Callable[[], None] = lambda: None, duration_s: float | None = None) -> None:
    """Serve until Ctrl-C or SIGTERM (or duration_s); the robot is told to stop as it ends."""
    asyncio.run(_serve(webapp.app(), host, port, ssl_context, ready, duration_s))


# --- the command ---------------------------------------------------------------------------------

LOCALHOST = "127.0.0.1"
NODE_NAME = "cli/web"  # its liveliness token: quadarm/alive/cli/web (the locked bus lets teleop declare cli/*)
VIEWER = "viewer"  # the identity that reads the status on the locked bus


def page_config(robot, mapping, heights, namespace: str | None) -> dict:
    """What the page is told at its start: the stick's maxima and deadzone (the gamepad
    mapping's, quadarm/gamepad.toml), the heights, the rate it sends at, the body seen from above."""
    return {"robot": robot.name, "namespace": namespace, "rate_hz": m.COMMAND_REPEAT_HZ,
            "max": {n: mapping.sticks[n].max for n in ("vx", "vy", "yaw_rate")}, "deadzone": mapping.deadzone,
            "height": {"start": round(heights.start_mm, 1), "lo": round(heights.lo_mm, 1), "hi": round(heights.hi_mm, 1),
                       "step": mapping.height_step_mm},
            "watchdog_s": WATCHDOG_S, "outline": body_outline(robot)}


def locked_access(opts: BusOptions) -> tuple[Access, ssl.SSLContext, str, str]:
    """The locked bus's side of the page, checked before anything opens: the rights of teleop's
    password (opts.identity's) and of the viewer's, TLS with the router's certificate, what to
    say at the start and the default host (the profile's endpoint's)."""
    prof = secure.Profile.load(opts.secure)
    ident = prof.check_identity(opts.identity)
    if ident.rpartition(secure.ROBOT_SEP)[2] not in m.ESTOP_RELEASE.publishers:
        raise secure.SecureError(f"quadarm web drives the robot: identity {ident} may not command it; give --identity "
                                 f"{secure.identity_of(secure.robot_of(ident), 'teleop')}")
    viewer = prof.check_identity(VIEWER)
    for p in (prof.cert(secure.ROUTER), prof.key(secure.ROUTER)):
        if not p.exists():
            raise secure.SecureError(f"quadarm web --secure serves the page over TLS with the router's certificate: {p} "
                                     "is missing (run it on the router's machine, with the profile's router key)")
    access = Access({prof.password(ident): ALL_RIGHTS, prof.password(viewer): WATCH_AND_STOP})
    how = (f"over TLS with the router's certificate (valid for {', '.join(secure.router_names(prof) or [])}; the phone "
           f"trusts it once {prof.ca} is installed as a certificate authority); log in with the password of {ident} "
           f"(drive, release the estop) or of viewer (watch, estop) from {prof.credentials}")
    return access, tls_context(prof.cert(secure.ROUTER), prof.key(secure.ROUTER)), how, secure.endpoint_host(prof.endpoint)


def run(robot, opts: BusOptions, host: str | None, port: int, duration_s: float | None = None,
        say: Callable[[str], None] = lambda text: print(text, file=sys.stderr, flush=True)) -> None:
    """quadarm web: open the bus as ``opts`` say and serve the page on host:port until Ctrl-C.
    On the locked bus (opts.secure) the commands go as opts.identity (teleop), the status is
    read as the viewer (teleop may not read the planner's targets)."""
    mapping = load_mapping()
    sessions, nodes = [], []
    try:
        if opts.secure:
            access, ctx, how, default_host = locked_access(opts)
            host = host or default_host
            sessions += [open_session(opts), open_session(replace(opts, identity=VIEWER))]
            nodes += [Node(sessions[0], NODE_NAME), Node(sessions[1], VIEWER)]
        else:
            access, ctx = Access(all_rights=ALL_RIGHTS), None
            host = host or LOCALHOST
            how = ("on localhost only: --host 0.0.0.0 (or the robot's address) serves the phones of the network"
                   if host in (LOCALHOST, "localhost", "::1") else
                   "to the network, with no password: anyone who reaches the page can drive the robot (the locked bus, "
                   "--secure DIR, adds TLS and a password)")
            sessions.append(open_session(opts))
            nodes.append(Node(sessions[0], NODE_NAME))
        cmd_node, status_node = nodes[0], nodes[-1]
        controls = Controls(Commander(cmd_node, source="web"), {"drive": cmd_node, "estop": status_node},
                            say=lambda kind, text: cmd_node.event(kind, f"web: {text}", "warning"))
        webapp = WebApp(controls, Status(status_node, robot), access,
                        page_config(robot, mapping, heights_for(robot), cmd_node.namespace))
        whose = f"robot {cmd_node.namespace}" if cmd_node.namespace else "the robot with no namespace"
        url = f"{'https' if ctx else 'http'}://{f'[{host}]' if ':' in host else host}:{port}/"
        serve(webapp, host, port, ctx, lambda: say(f"quadarm web: {url} drives {whose}, {how}"), duration_s)
    finally:
        for node in nodes:
            node.close()
        for s in sessions:
            s.close()
