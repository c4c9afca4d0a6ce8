"""quadarm web: the page in a real browser (Debian's chromium driven by Playwright) against a
walking robot on virtual servos. The robot runs in this process (planner, four leg nodes, four
bridges); `quadarm web` is the real command in a subprocess; a recorder session on the bus sees
what the page puts there. On the locked bus the router is `quadarm router --secure` and each
node its own identity's session.

Run as a script (``.venv/bin/python -m tests.test_web``) it writes docs/web-phone.png, the
README's picture of the page on a phone."""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import os
import signal
import socket
import ssl
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import NamedTuple

import aiohttp
import pytest

from bridge.node import BridgeNode
from core import messages as m
from core.bus import BusOptions, Node, open_session
from gait.node import GaitNode
from gait.robot import Robot
from leg.node import LegNode
from tests.conftest import _free_port, robot_variant
from tests.test_bus import InProcRobot, Recorder, wait_until

QUADARM = Path(sys.executable).parent / "quadarm"
CHROMIUM = "/usr/bin/chromium"
# Debian's chromium as root, headless, talking to nothing but this machine's loopback
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]
PHONE = {"viewport": {"width": 390, "height": 844}, "device_scale_factor": 2, "is_mobile": True, "has_touch": True}
LAPTOP = {"viewport": {"width": 1280, "height": 800}}
LEASE_S = 0.5  # the seed robot's command_lease_s: the robot stops within it
VEL, TARGETS = m.CMD_VELOCITY.key, m.GAIT_TARGETS.key


# --- the browser -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists():
        if os.environ.get("CI") == "true":
            pytest.fail(f"{CHROMIUM} is missing: scripts/setup installs Debian's chromium")
        pytest.skip(f"{CHROMIUM} is missing (Debian: apt-get install chromium; scripts/setup does it)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        try:
            yield b
        finally:
            b.close()


class Web:
    """`quadarm web` in a subprocess, its output in a log file."""

    def __init__(self, tmp: Path, *args: str):
        self.port = _free_port()
        self.log = tmp / f"web-{self.port}.log"
        with open(self.log, "wb") as f:
            self.proc = subprocess.Popen([str(QUADARM), "web", "--port", str(self.port), *args], stdout=f,
                                         stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                         env=dict(os.environ, PYTHONUNBUFFERED="1"))
        if not wait_until(lambda: "quadarm web: " in self.text() or self.proc.poll() is not None, 30) or self.proc.poll() is not None:
            self.stop()
            raise AssertionError(f"quadarm web did not start: {self.text()}")

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def stop(self) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait(10)


def open_page(browser, url: str, device: dict = PHONE, init_script: str | None = None, **kw):
    ctx = browser.new_context(**device, **kw)
    if init_script:
        ctx.add_init_script(init_script)
    page = ctx.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.errors = errors
    page.requests = []
    page.on("request", lambda r: page.requests.append(r.url))
    page.goto(url)
    return page


def says(page, text: str, timeout: float = 10.0) -> bool:
    return bool(wait_until(lambda: text in page.get_by_test_id("status").inner_text(), timeout))


class Finger:
    """A finger on the page's joystick (pointer events, as a touch gives them)."""

    def __init__(self, page):
        self.page = page
        box = page.get_by_test_id("joystick").bounding_box()
        self.x, self.y, self.r = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2, box["width"] / 2

    def down(self, up: float = 0.6, right: float = 0.0) -> None:
        self.page.mouse.move(self.x, self.y)
        self.page.mouse.down()
        self.page.mouse.move(self.x + right * self.r, self.y - up * self.r, steps=4)

    def lift(self) -> None:
        self.page.mouse.up()


# --- the robot on the open bus -------------------------------------------------------------------


@pytest.fixture(scope="module")
def open_robot(tmp_path_factory):
    """A walking robot on virtual servos, the recorder session, and `quadarm web` connected to it."""
    tmp = tmp_path_factory.mktemp("web")
    ep = f"tcp/127.0.0.1:{_free_port()}"
    with InProcRobot(patient_legs(tmp), ep) as bot:
        obs = open_session(BusOptions(mode="client", connect=[ep]))
        rec = Recorder()
        obs.declare_subscriber("quadarm/**", rec)
        hand = Node(obs, "pytest")
        web = Web(tmp, "--connect", ep)
        try:
            yield {"bot": bot, "rec": rec, "web": web, "url": f"http://127.0.0.1:{web.port}/", "ep": ep, "hand": hand}
        finally:
            assert web.stop() == 0, web.text()
            hand.close()
            obs.close()


def patient_legs(directory: Path) -> Robot:
    """The seed robot whose legs wait 2 s for the planner's targets, not 0.2 s, before they call it
    lost: these tests run a robot, a browser and a server on a machine others share, and are
    about who may do what, not how fast the planner is."""
    return robot_variant(directory, [("targets_timeout_s = 0.2 ", "targets_timeout_s = 2.0 ")])


@pytest.fixture
def robot_at_rest(open_robot):
    """The robot standing, its estop released, before and after a test."""
    rec = open_robot["rec"]

    def at_rest():
        t = rec.msgs(TARGETS, time.monotonic() - 0.3)
        return t and all(x.velocity == (0.0, 0.0, 0.0) and x.mode != "halt" for x in t)

    if not wait_until(at_rest, 3):  # an estop left engaged, or a planner waiting for a fresh command
        hand = open_robot["hand"]
        hand.publish(m.ESTOP_RELEASE.key, m.Estop(source="pytest", reason="before a test"))
        for _ in range(10):
            hand.publish(VEL, m.VelocityCommand())
            time.sleep(0.05)
        assert wait_until(at_rest, 10), "the robot did not come to rest before the test"
    yield open_robot


def run_async(coro):
    """asyncio.run in a thread of its own (Playwright's sync API keeps a loop running in this one)."""
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        return pool.submit(asyncio.run, coro).result()


class Sent(NamedTuple):
    t: float  # when it was put on the bus (its stamp: the bus clock is this machine's monotonic clock)
    msg: m.Message


def sent(rec: Recorder, key: str, since: float) -> list[Sent]:
    """The messages on key put on the bus at or after since, by their stamps: when a message
    arrived here says more about this busy test process than about the sender."""
    out = [Sent(r.msg.stamp_ns / 1e9, r.msg) for r in rec.get(key)]
    return [s for s in out if s.t >= since]


def web_commands(rec: Recorder, since: float) -> list[Sent]:
    return sent(rec, VEL, since)


def test_the_start_says_where_it_listens_and_that_it_is_localhost_only(open_robot):
    text = open_robot["web"].text()
    assert f"http://127.0.0.1:{open_robot['web'].port}/ drives the robot with no namespace" in text
    assert "localhost only" in text


def test_bad_options_and_a_taken_port_are_one_line_and_exit_2(tmp_path):
    r = subprocess.run([str(QUADARM), "web", "--port", "0"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "quadarm: error: --port 0: a TCP port is 1..65535" in r.stderr, r.stderr
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        r = subprocess.run([str(QUADARM), "web", "--port", str(port), "--listen", f"tcp/127.0.0.1:{_free_port()}"],
                           capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and f"quadarm: error: cannot serve on the default host:{port}" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    nobody = f"tcp/127.0.0.1:{_free_port()}"
    r = subprocess.run([str(QUADARM), "web", "--mode", "client", "--connect", nobody], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "quadarm: error: cannot open the bus: no router at" in r.stderr, r.stderr


def test_namespace_a_drives_robot_a(open_robot, tmp_path):
    """`--namespace a`: the page's commands go to robot a's keys, none to the robot with no namespace."""
    ep = open_robot["ep"]
    web = Web(tmp_path, "--namespace", "a", "--connect", ep)
    obs = open_session(BusOptions(mode="client", connect=[ep]))
    rec = Recorder()
    obs.declare_subscriber("a/quadarm/**", rec)
    try:
        assert "drives robot a" in web.text()

        async def drive() -> dict:
            async with aiohttp.ClientSession() as http:
                async with http.ws_connect(f"ws://127.0.0.1:{web.port}/ws") as ws:
                    hello = await ws.receive_json()
                    for _ in range(10):
                        await ws.send_json({"t": "cmd", "vx": 30.0, "gait": "crawl"})
                        await asyncio.sleep(0.05)
                    await ws.send_json({"t": "stop"})
                    return hello

        t0 = time.monotonic()
        hello = run_async(drive())
        assert hello["config"]["namespace"] == "a"
        assert wait_until(lambda: [c.vx for c in rec.msgs("a/" + VEL, t0)][-1:] == [0.0], 5)
        assert any(c.vx == 30.0 and c.gait == "crawl" for c in rec.msgs("a/" + VEL, t0))
        assert open_robot["rec"].msgs(VEL, t0) == [], "robot a's commands reached the robot with no namespace"
    finally:
        obs.close()
        assert web.stop() == 0, web.text()


def test_drag_up_walks_forward_and_lifting_the_finger_stops_it(browser, robot_at_rest):
    rec = robot_at_rest["rec"]
    page = open_page(browser, robot_at_rest["url"])
    try:
        assert says(page, "You drive."), page.get_by_test_id("status").inner_text()
        finger = Finger(page)
        t0 = time.monotonic()
        finger.down(up=0.7)
        page.wait_for_timeout(1000)
        t_lift = time.monotonic()
        held = [r for r in web_commands(rec, t0) if r.t < t_lift]
        finger.lift()
        # (the finger lands at the centre, then moves up)
        moving = [r for r in held if r.msg.vx > 0]
        assert moving and all(r.msg.vx > 0 and r.msg.vy == 0 and r.msg.gait == "trot" for r in held if r.t >= moving[0].t), \
            [r.msg for r in held]
        assert len(moving) >= 12, f"{len(moving)} commands in the second the stick was held up: it repeats at 20 Hz"
        assert wait_until(lambda: any(t.velocity[0] > 0 and t.mode == "walk" for t in rec.msgs(TARGETS, t0)), 5), \
            "the planner's targets never showed vx > 0"
        assert says(page, "walk")
        # lifted: a stop on the bus within the lease, and nothing moving after it
        assert wait_until(lambda: any(r.msg.vx == 0 for r in web_commands(rec, t_lift)), 2)
        first_stop = next(r for r in web_commands(rec, t_lift) if r.msg.vx == 0)
        assert first_stop.t - t_lift < LEASE_S, f"the stop came {first_stop.t - t_lift:.3f} s after the finger lifted"
        assert all(r.msg.vx == 0 for r in web_commands(rec, first_stop.t)), "a command to move after the stop"
        assert not [e for e in rec.events(since=t0) if e.kind == "web_stop"], "the page's own stop did not come first"
        # the planner's targets turn down within the lease too, and ramp to a stand (gait/planner.py's
        # acceleration limit: 0.6 s or more in a trot), then stay there
        v_lift = [s.msg.velocity[0] for s in sent(rec, TARGETS, t0) if s.t < t_lift][-1]
        assert wait_until(lambda: any(s.msg.velocity[0] < v_lift for s in sent(rec, TARGETS, t_lift) if s.t < t_lift + LEASE_S), 2), \
            f"the planner's vx was not below {v_lift} mm/s within {LEASE_S} s of the finger lifting"
        assert wait_until(lambda: [t.velocity[0] for t in rec.msgs(TARGETS, time.monotonic() - 0.2)] and
                          all(t.velocity[0] == 0 for t in rec.msgs(TARGETS, time.monotonic() - 0.2)), 5)
        assert not page.errors
    finally:
        page.context.close()


@pytest.mark.parametrize("how", ["closed", "hidden"])
def test_a_page_closed_or_hidden_while_dragging_stops_the_robot_within_the_lease(browser, robot_at_rest, how):
    rec = robot_at_rest["rec"]
    page = open_page(browser, robot_at_rest["url"])
    try:
        assert says(page, "You drive.")
        t0 = time.monotonic()
        Finger(page).down(up=0.7)
        assert wait_until(lambda: len([r for r in web_commands(rec, t0) if r.msg.vx > 0]) >= 5, 5)
        t_gone = time.monotonic()
        if how == "closed":
            page.context.close()
        else:  # what a phone does when the screen turns off or another app comes up
            page.evaluate("""() => {
                for (const [k, v] of [["hidden", true], ["visibilityState", "hidden"]])
                    Object.defineProperty(document, k, {value: v, configurable: true});
                document.dispatchEvent(new Event("visibilitychange"));
            }""")
        assert wait_until(lambda: any(r.msg.vx == 0 for r in web_commands(rec, t_gone)), 2)
        stop = next(r for r in web_commands(rec, t_gone) if r.msg.vx == 0)
        assert stop.t - t_gone < LEASE_S, f"the stop came {stop.t - t_gone:.3f} s after the page was {how}"
        time.sleep(0.5)
        assert all(r.msg.vx == 0 for r in web_commands(rec, stop.t)), "a command to move after the stop"
        said = [e.message for e in rec.events("web_stop", t_gone)]
        assert not [s for s in said if "went silent" in s], said  # the page's stop, not the server's watchdog
    finally:
        if not page.is_closed():
            page.context.close()


@pytest.mark.parametrize("how", ["silent", "closed"])
def test_a_socket_gone_silent_or_closed_without_a_stop_is_stopped_by_the_server(robot_at_rest, how):
    """A page whose socket goes silent without closing (a phone that lost the Wi-Fi): the server
    stops the robot when no command came for its watchdog, and publishes nothing more for it.
    One whose socket closes with no stop first (a page killed): the server stops it at once."""
    rec, port = robot_at_rest["rec"], robot_at_rest["web"].port

    async def drive_then_go() -> tuple[float, float]:
        async with aiohttp.ClientSession() as http:
            async with http.ws_connect(f"ws://127.0.0.1:{port}/ws") as ws:
                hello = await ws.receive_json()
                assert hello["t"] == "hello" and "drive" in hello["rights"]
                t0 = time.monotonic()
                for _ in range(20):
                    await ws.send_json({"t": "cmd", "vx": 50.0, "vy": 0, "yaw_rate": 0, "gait": "trot", "height": None})
                    await asyncio.sleep(0.05)
                t_gone = time.monotonic()
                if how == "closed":
                    await ws.close()
                else:
                    await asyncio.sleep(1.5)  # open, and silent
        await asyncio.sleep(1.0)
        return t0, t_gone

    t0, t_gone = run_async(drive_then_go())
    cmds = web_commands(rec, t0)
    assert any(r.msg.vx == 50.0 for r in cmds)
    stop = next(r for r in cmds if r.t >= t_gone and r.msg.vx == 0)
    assert stop.t - t_gone < LEASE_S, f"the server stopped it {stop.t - t_gone:.3f} s after the socket {how}"
    assert [r for r in cmds if r.t > stop.t + 0.05] == [], f"the server went on publishing for a page whose socket {how}"
    said = [e.message for e in rec.events("web_stop", t_gone)]
    assert any(("went silent for 0.3 s" if how == "silent" else "closed while it drove") in s for s in said), said


def test_estop_holds_the_legs_and_release_lets_them_go(browser, robot_at_rest):
    rec = robot_at_rest["rec"]
    page = open_page(browser, robot_at_rest["url"])
    try:
        assert says(page, "You drive.")
        assert not page.get_by_test_id("release").is_visible()
        t0 = time.monotonic()
        page.get_by_test_id("estop").click()
        assert wait_until(lambda: all(any(s.status == "estop" for s in rec.msgs(m.LEG_STATE.of(n), t0)) for n in m.LEGS), 5)
        assert wait_until(lambda: any(t.mode == "halt" for t in rec.msgs(TARGETS, t0)), 5)
        assert any(e.source == "web" for e in rec.msgs(m.ESTOP_ENGAGE.key, t0))
        assert wait_until(lambda: page.get_by_test_id("release").is_visible(), 5)
        assert "ESTOP ENGAGED" in page.get_by_test_id("estop").inner_text()
        # the stick does nothing while it is engaged, nor after the release until it is let go
        t1 = time.monotonic()
        finger = Finger(page)
        finger.down()
        page.wait_for_timeout(500)
        robot_at_rest["bot"].planner.publish(m.ESTOP_RELEASE.key, m.Estop(source="pytest", reason="released under a finger"))
        assert wait_until(lambda: not page.get_by_test_id("release").is_visible(), 5)
        page.wait_for_timeout(500)
        assert all(r.msg.vx == 0 for r in web_commands(rec, t1)), "a stick held through the estop moved the robot"
        assert "let go of the stick first" in page.locator("#said").inner_text()
        finger.lift()
        t2 = time.monotonic()
        finger.down()
        assert wait_until(lambda: any(r.msg.vx > 0 for r in web_commands(rec, t2)), 5), "let go and held again, it did not move"
        finger.lift()
        # and the release button lets an estop go
        page.get_by_test_id("estop").click()
        assert wait_until(lambda: page.get_by_test_id("release").is_visible(), 5)
        t3 = time.monotonic()
        page.get_by_test_id("release").click()
        assert wait_until(lambda: any(e.source == "web" for e in rec.msgs(m.ESTOP_RELEASE.key, t3)), 5)
        assert wait_until(lambda: all(any(s.status == "ok" for s in rec.msgs(m.LEG_STATE.of(n), t3)) for n in m.LEGS), 5)
        assert wait_until(lambda: not page.get_by_test_id("release").is_visible(), 5)
    finally:
        page.context.close()


def test_two_pages_one_drives_and_the_other_is_told(browser, robot_at_rest):
    rec = robot_at_rest["rec"]
    first = open_page(browser, robot_at_rest["url"])
    second = None
    try:
        assert says(first, "You drive.")
        second = open_page(browser, robot_at_rest["url"], LAPTOP)
        assert says(second, "You do not drive: page "), second.get_by_test_id("status").inner_text()
        assert "(127.0.0.1) does." in second.get_by_test_id("status").inner_text()
        assert "off" in second.get_by_test_id("joystick").get_attribute("class")
        t0 = time.monotonic()
        finger = Finger(second)
        finger.down()
        second.wait_for_timeout(800)
        finger.lift()
        assert web_commands(rec, t0) == [], "the page that does not drive put commands on the bus"

        async def third_page() -> dict:  # one that sends commands all the same: the server refuses them
            async with aiohttp.ClientSession() as http:
                async with http.ws_connect(f"ws://127.0.0.1:{robot_at_rest['web'].port}/ws") as ws:
                    await ws.receive_json()
                    for _ in range(10):
                        await ws.send_json({"t": "cmd", "vx": 40.0})
                        await asyncio.sleep(0.05)
                    async for msg in ws:
                        data = json.loads(msg.data)
                        if data["t"] == "said":
                            return data

        t1 = time.monotonic()
        said = run_async(third_page())
        assert said["text"].startswith("page ") and said["text"].endswith("(127.0.0.1) drives"), said
        assert web_commands(rec, t1) == [], "a page that does not drive put commands on the bus"
        first.context.close()  # the driver leaves: the other one drives
        assert says(second, "You drive.")
        t2 = time.monotonic()
        Finger(second).down()
        assert wait_until(lambda: any(r.msg.vx > 0 for r in web_commands(rec, t2)), 5)
        Finger(second).lift()
        assert wait_until(lambda: any(r.msg.vx == 0 for r in web_commands(rec, t2)), 2)
    finally:
        for p in (first, second):
            if p is not None and not p.is_closed():
                p.context.close()


def test_gait_buttons_and_the_height_slider(browser, robot_at_rest):
    rec = robot_at_rest["rec"]
    page = open_page(browser, robot_at_rest["url"])
    try:
        assert says(page, "You drive.")
        t0 = time.monotonic()
        page.get_by_test_id("gait-crawl").click()
        assert wait_until(lambda: any(t.gait == "crawl" for t in rec.msgs(TARGETS, t0)), 10), "the planner never took the crawl"
        assert all(r.msg.vx == 0 and r.msg.gait == "crawl" for r in web_commands(rec, t0))
        assert wait_until(lambda: page.locator("#margin-box").is_visible(), 5), "no margin shown in a crawl"
        t1 = time.monotonic()
        page.get_by_test_id("height").fill("60")
        assert wait_until(lambda: any(r.msg.body_height == 60.0 for r in web_commands(rec, t1)), 5)
        page.get_by_test_id("gait-trot").click()
        assert wait_until(lambda: rec.msgs(TARGETS)[-1].gait == "trot", 10)
        # the stick sideways turns, or with "Sideways" chosen moves to the side (right: -vy)
        t2 = time.monotonic()
        finger = Finger(page)
        finger.down(up=0.0, right=0.7)
        page.wait_for_timeout(300)
        finger.lift()
        page.locator("#mode-side").click()
        t3 = time.monotonic()
        finger.down(up=0.0, right=0.7)
        page.wait_for_timeout(300)
        finger.lift()
        turned = [r.msg for r in web_commands(rec, t2) if r.t < t3]
        moved = [r.msg for r in web_commands(rec, t3)]
        assert any(c.yaw_rate < 0 and c.vy == 0 for c in turned) and all(c.vy == 0 for c in turned)
        assert any(c.vy < 0 and c.yaw_rate == 0 for c in moved) and all(c.yaw_rate == 0 for c in moved)
        assert not page.errors
    finally:
        page.context.close()


# A gamepad the test holds: navigator.getGamepads() answers with window.fakePad (null: none)
FAKE_PAD = """
window.fakePad = null;
navigator.getGamepads = () => [window.fakePad];
window.setPad = (axes, pressed) => {
  window.fakePad = {index: 0, id: "test pad", connected: true, axes,
                    buttons: Array.from({length: 17}, (_, i) => ({pressed: pressed.includes(i), value: pressed.includes(i) ? 1 : 0}))};
};
"""


def test_a_gamepad_drives_only_while_its_dead_man_is_held(browser, robot_at_rest):
    rec = robot_at_rest["rec"]
    page = open_page(browser, robot_at_rest["url"], init_script=FAKE_PAD)
    try:
        assert says(page, "You drive.")
        t0 = time.monotonic()
        page.evaluate("setPad([0, -1, 0, 0], [4])")  # appears with the stick up and LB already down
        page.wait_for_timeout(600)
        assert web_commands(rec, t0) == [], "a pad that appeared with the dead-man down started the robot"
        page.evaluate("setPad([0, -1, 0, 0], [])")
        page.wait_for_timeout(150)
        t1 = time.monotonic()
        page.evaluate("setPad([0, -1, 0, 0], [4])")  # pressed: armed
        assert wait_until(lambda: any(r.msg.vx == 100.0 for r in web_commands(rec, t1)), 5), \
            [r.msg for r in web_commands(rec, t1)]
        t2 = time.monotonic()
        page.evaluate("setPad([0, -1, 0, 0], [])")  # let go of the dead-man: stop
        assert wait_until(lambda: any(r.msg.vx == 0 for r in web_commands(rec, t2)), 2)
        stop = next(r for r in web_commands(rec, t2) if r.msg.vx == 0)
        page.wait_for_timeout(400)
        assert all(r.msg.vx == 0 for r in web_commands(rec, stop.t))
        t3 = time.monotonic()
        page.evaluate("setPad([0, 0, 0, 0], [1])")  # B: the estop
        assert wait_until(lambda: rec.msgs(m.ESTOP_ENGAGE.key, t3), 5)
        page.evaluate("setPad([0, 0, 0, 0], [])")
        page.evaluate("setPad([0, 0, 0, 0], [9])")  # Start: release
        assert wait_until(lambda: rec.msgs(m.ESTOP_RELEASE.key, t3), 5)
    finally:
        page.context.close()


@pytest.mark.parametrize("device", ["phone", "laptop"])
def test_the_controls_fit_a_phone_held_in_one_hand_and_a_laptop(browser, open_robot, tmp_path, device):
    page = open_page(browser, open_robot["url"], PHONE if device == "phone" else LAPTOP)
    try:
        assert says(page, "You drive."), page.get_by_test_id("status").inner_text()
        vw, vh = page.viewport_size["width"], page.viewport_size["height"]
        for tid in ("status", "joystick", "estop", "gait-trot", "gait-crawl", "height"):
            b = page.get_by_test_id(tid).bounding_box()
            assert b and b["x"] >= 0 and b["y"] >= 0 and b["x"] + b["width"] <= vw and b["y"] + b["height"] <= vh, \
                f"{tid} is not all on the {device}'s screen ({vw}x{vh}): {b}"
        estop = page.get_by_test_id("estop").bounding_box()
        assert estop["height"] >= 60 and estop["width"] >= 0.4 * min(vw, 800), "the estop is not big"
        elsewhere = [u for u in page.requests if not u.startswith((open_robot["url"], "ws://127.0.0.1:" + str(open_robot["web"].port)))]
        assert elsewhere == [], f"the page fetched {elsewhere}: everything comes from quadarm web"
        assert {u.rsplit("/", 1)[-1] for u in page.requests} >= {"app.js", "stick.js", "pad.js", "view.js", "style.css"}
        shot = tmp_path / f"web-{device}.png"
        page.screenshot(path=str(shot))
        assert shot.stat().st_size > 10_000
        assert not page.errors
    finally:
        page.context.close()


# --- the locked bus ------------------------------------------------------------------------------


def quadarm(*args: str) -> subprocess.CompletedProcess:
    r = subprocess.run([str(QUADARM), *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return r


@pytest.fixture(scope="module")
def locked_robot(tmp_path_factory):
    """A profile, its router, the robot's nodes each on its own identity's session, a recorder
    session, and `quadarm web --secure`."""
    tmp = tmp_path_factory.mktemp("locked")
    prof = tmp / "prof"
    quadarm("secure", "init", str(prof), "--endpoint", f"tls/127.0.0.1:{_free_port()}")
    router = subprocess.Popen([str(QUADARM), "router", "--secure", str(prof)], stdout=open(tmp / "router.log", "wb"),
                              stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    sessions, nodes, web = [], [], None

    def session(identity: str):
        s = None
        end = time.monotonic() + 20
        while s is None:
            try:
                s = open_session(BusOptions(mode="client", secure=str(prof), identity=identity))
            except Exception:
                if time.monotonic() > end:
                    raise
                time.sleep(0.3)
        sessions.append(s)
        return s

    try:
        robot = patient_legs(tmp)  # (and nine TLS sessions in this process)
        for n in m.LEGS:
            nodes.append(LegNode(session(f"leg-{n}"), robot, n))
            nodes.append(BridgeNode(session(f"bridge-{n}"), robot, n, None))
        planner = GaitNode(session("planner"), robot)
        nodes.append(planner)
        planner.start()
        rec = Recorder()
        session("recorder").declare_subscriber("quadarm/**", rec)
        web = Web(tmp, "--secure", str(prof))
        creds = dict(line.split(":", 1) for line in (prof / "credentials").read_text().splitlines())
        yield {"prof": prof, "rec": rec, "web": web, "url": f"https://127.0.0.1:{web.port}/", "creds": creds,
               "ca": prof / "ca.pem"}
    finally:
        if web is not None:
            web.stop()
        for n in reversed(nodes):
            if hasattr(n, "stop"):
                n.stop()
            n.close()
        for s in sessions:
            s.close()
        router.send_signal(signal.SIGTERM)
        router.wait(10)


def test_on_the_locked_bus_the_page_is_served_over_tls_with_the_robots_certificate(locked_robot):
    text = locked_robot["web"].text()
    assert f"https://127.0.0.1:{locked_robot['web'].port}/" in text and "log in with the password of teleop" in text
    ctx = ssl.create_default_context(cafile=str(locked_robot["ca"]))  # the profile's CA, and nothing else, vouches for it
    with urllib.request.urlopen(locked_robot["url"], context=ctx, timeout=10) as r:
        assert r.status == 200 and b'data-testid="joystick"' in r.read()
    with pytest.raises(Exception, match="CERTIFICATE_VERIFY_FAILED"):
        urllib.request.urlopen(locked_robot["url"], context=ssl.create_default_context(), timeout=10)


def test_a_wrong_password_gets_nothing_onto_the_bus(browser, locked_robot):
    rec, port = locked_robot["rec"], locked_robot["web"].port
    t0 = time.monotonic()
    page = open_page(browser, locked_robot["url"], ignore_https_errors=True)
    try:
        assert wait_until(lambda: page.get_by_test_id("token").is_visible(), 10), "no password asked for"
        page.get_by_test_id("token").fill("not-the-password")
        page.get_by_test_id("login").click()
        assert wait_until(lambda: "wrong password" in page.locator("#login-said").inner_text(), 10)
    finally:
        page.context.close()

    async def wrong_then_everything() -> list[dict]:
        got = []
        ctx = ssl.create_default_context(cafile=str(locked_robot["ca"]))
        async with aiohttp.ClientSession() as http:
            async with http.ws_connect(f"wss://127.0.0.1:{port}/ws", ssl=ctx) as ws:
                got.append(await ws.receive_json())
                await ws.send_json({"t": "login", "token": locked_robot["creds"]["teleop"][:-1] + "x"})
                for msg in ({"t": "estop"}, {"t": "cmd", "vx": 50.0}, {"t": "release"}):
                    await ws.send_json(msg)
                async for reply in ws:
                    got.append(json.loads(reply.data))
        return got

    got = run_async(wrong_then_everything())
    assert [g["t"] for g in got] == ["login", "denied"], got
    time.sleep(0.5)
    put = [r.key for r in rec.snapshot() if r.t >= t0 and m.topic_for_key(r.key) in (m.CMD_VELOCITY, m.ESTOP_ENGAGE, m.ESTOP_RELEASE)]
    assert put == [], f"a wrong password put {put} on the bus"


def test_on_the_locked_bus_the_viewer_stops_the_robot_and_only_teleop_releases_it(browser, locked_robot):
    rec, creds = locked_robot["rec"], locked_robot["creds"]

    def log_in(password: str):
        page = open_page(browser, locked_robot["url"], ignore_https_errors=True)
        assert wait_until(lambda: page.get_by_test_id("token").is_visible(), 10)
        page.get_by_test_id("token").fill(password)
        page.get_by_test_id("login").click()
        return page

    viewer = log_in(creds["viewer"])
    teleop = None
    try:
        assert says(viewer, "You watch"), viewer.get_by_test_id("status").inner_text()
        t0 = time.monotonic()
        Finger(viewer).down()
        viewer.wait_for_timeout(500)
        Finger(viewer).lift()
        assert web_commands(rec, t0) == [], "the viewer's page drove the robot"
        viewer.get_by_test_id("estop").click()
        assert wait_until(lambda: all(any(s.status == "estop" for s in rec.msgs(m.LEG_STATE.of(n), t0)) for n in m.LEGS), 10), \
            ({r.key for r in rec.snapshot() if r.t >= t0}, {n: {s.status for s in rec.msgs(m.LEG_STATE.of(n), t0)} for n in m.LEGS})
        assert wait_until(lambda: viewer.get_by_test_id("release").is_visible(), 5)
        assert viewer.get_by_test_id("release").is_disabled()
        viewer.evaluate("document.getElementById('release').disabled = false")  # and if the page is not kind:
        viewer.get_by_test_id("release").click()
        assert wait_until(lambda: "needs teleop's rights" in viewer.locator("#said").inner_text(), 5)
        time.sleep(0.5)
        t1 = time.monotonic()
        time.sleep(0.3)
        assert not rec.msgs(m.ESTOP_RELEASE.key, t0)
        assert all({s.status for s in rec.msgs(m.LEG_STATE.of(n), t1)} == {"estop"} for n in m.LEGS)

        teleop = log_in(creds["teleop"])
        assert says(teleop, "You drive."), teleop.get_by_test_id("status").inner_text()
        t2 = time.monotonic()
        teleop.get_by_test_id("release").click()
        assert wait_until(lambda: all(any(s.status == "ok" for s in rec.msgs(m.LEG_STATE.of(n), t2)) for n in m.LEGS), 10)
        t3 = time.monotonic()
        Finger(teleop).down(up=0.7)
        assert wait_until(lambda: any(t.velocity[0] > 0 for t in rec.msgs(TARGETS, t3)), 10), "teleop's page did not drive"
        Finger(teleop).lift()
        assert wait_until(lambda: any(r.msg.vx == 0 for r in web_commands(rec, t3)), 2)
    finally:
        for p in (viewer, teleop):
            if p is not None:
                p.context.close()


def test_in_a_class_the_page_drives_its_own_robot_with_its_teleops_password(tmp_path):
    """A class's locked bus (robots rex and ada): `quadarm web --namespace rex` commands as
    rex/teleop, onto rex's keys; ada's teleop password gets nothing."""
    prof = tmp_path / "class"
    quadarm("secure", "init", str(prof), "--robots", "rex,ada", "--endpoint", f"tls/127.0.0.1:{_free_port()}")
    creds = dict(line.split(":", 1) for line in (prof / "credentials").read_text().splitlines())
    router = subprocess.Popen([str(QUADARM), "router", "--secure", str(prof)], stdout=open(tmp_path / "router.log", "wb"),
                              stderr=subprocess.STDOUT)
    web, obs = None, None
    try:
        end = time.monotonic() + 20
        while obs is None:
            try:
                obs = open_session(BusOptions(mode="client", secure=str(prof), identity="recorder"))
            except Exception:
                if time.monotonic() > end:
                    raise
                time.sleep(0.3)
        rec = Recorder()
        obs.declare_subscriber("*/quadarm/**", rec)
        web = Web(tmp_path, "--secure", str(prof), "--namespace", "rex")
        assert "drives robot rex" in web.text() and "identity rex/teleop" in web.text(), web.text()
        ca = ssl.create_default_context(cafile=str(prof / "ca.pem"))

        async def drive(password: str) -> list[str]:
            seen = []
            async with aiohttp.ClientSession() as http:
                async with http.ws_connect(f"wss://127.0.0.1:{web.port}/ws", ssl=ca) as ws:
                    seen.append((await ws.receive_json())["t"])
                    await ws.send_json({"t": "login", "token": password})
                    seen.append((await ws.receive_json())["t"])
                    if seen[-1] == "hello":
                        for _ in range(10):
                            await ws.send_json({"t": "cmd", "vx": 20.0})
                            await asyncio.sleep(0.05)
                        await ws.send_json({"t": "stop"})
                        await asyncio.sleep(0.3)
            return seen

        t0 = time.monotonic()
        assert run_async(drive(creds["ada/teleop"])) == ["login", "denied"]
        time.sleep(0.5)
        assert [r.key for r in rec.snapshot() if r.t >= t0 and "/cmd/" in r.key] == []
        assert run_async(drive(creds["rex/teleop"])) == ["login", "hello"]
        assert wait_until(lambda: any(c.vx == 20.0 for c in rec.msgs("rex/" + VEL, t0)), 5)
        assert {r.key for r in rec.snapshot() if r.t >= t0 and "/cmd/" in r.key} == {"rex/" + VEL}
    finally:
        if web is not None:
            web.stop()
        if obs is not None:
            obs.close()
        router.send_signal(signal.SIGTERM)
        router.wait(10)


# --- the README's picture --------------------------------------------------------------------------


def phone_screenshot(out: Path) -> None:
    """The page on a phone while it drives the robot forward, written to out."""
    from playwright.sync_api import sync_playwright

    import tempfile

    ep = f"tcp/127.0.0.1:{_free_port()}"
    tmp = Path(tempfile.mkdtemp())
    with InProcRobot(patient_legs(tmp), ep), sync_playwright() as p:
        web = Web(tmp, "--connect", ep)
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        try:
            page = open_page(b, f"http://127.0.0.1:{web.port}/")
            says(page, "You drive.")
            page.get_by_test_id("gait-crawl").click()
            page.wait_for_timeout(4000)
            finger = Finger(page)
            finger.down(up=0.55, right=0.15)
            page.wait_for_timeout(4000)
            status = page.get_by_test_id("status").inner_text()
            assert "walk" in status and "crawl" in status and "planner_lost" not in page.locator("#legs").inner_text(), status
            page.screenshot(path=str(out))
            finger.lift()
        finally:
            b.close()
            web.stop()


if __name__ == "__main__":
    phone_screenshot(Path(__file__).resolve().parents[1] / "docs" / "web-phone.png")
    print("wrote docs/web-phone.png")


class _Said:
    """Where Controls puts its messages (the bus node's publish), with the time each was put."""

    def __init__(self, clock):
        self.clock, self.put = clock, []

    def publish(self, key, msg):
        self.put.append((self.clock(), key, msg))


def test_the_estop_button_is_said_three_times_50_ms_apart_like_quadarm_estop():
    from core.bus import ESTOP_GAP_S, ESTOP_SENDS
    from quadarm.teleop import Commander
    from quadarm.web.controls import ALL_RIGHTS, Controls, Page

    now = [100.0]
    clock = lambda: now[0]  # noqa: E731
    bus = _Said(clock)
    c = Controls(Commander(bus, clock=clock, source="web"), {"drive": bus, "estop": bus}, clock=clock)
    c.join(Page(1, "127.0.0.1", ALL_RIGHTS))
    assert c.engage(1) == ""
    for _ in range(10):  # the server's ticks, 20 a second
        now[0] += 1.0 / m.COMMAND_REPEAT_HZ
        c.tick()
    engages = [t for t, key, _ in bus.put if key == m.ESTOP_ENGAGE.key]
    assert len(engages) == ESTOP_SENDS, bus.put
    assert all(b - a >= ESTOP_GAP_S - 1e-9 for a, b in zip(engages, engages[1:])), engages
    # a release stops an engage still being said again (it would undo the release)
    bus.put.clear()
    c.engage(1)
    c.release(1)
    for _ in range(5):
        now[0] += 1.0 / m.COMMAND_REPEAT_HZ
        c.tick()
    assert [key for _, key, _ in bus.put] == [m.ESTOP_ENGAGE.key, m.ESTOP_RELEASE.key]


def test_a_command_held_when_the_estop_comes_is_not_repeated_after_its_release():
    """The driver's last command is repeated on the ticks while its page holds the stick; an
    estop stops it, and a release soon after (within the watchdog) must not repeat it: the
    planner would take the repeat as the fresh command it waits for."""
    from quadarm.teleop import Commander, TeleopState
    from quadarm.web.controls import ALL_RIGHTS, Controls, Page

    now = [100.0]
    clock = lambda: now[0]  # noqa: E731
    bus = _Said(clock)
    c = Controls(Commander(bus, clock=clock, source="web"), {"drive": bus, "estop": bus}, clock=clock)
    c.join(Page(1, "127.0.0.1", ALL_RIGHTS))
    assert c.command(1, TeleopState(vx=50.0)) == ""
    t_estop = now[0] = now[0] + 0.05
    c.estop_changed(True)  # engaged by anyone (here: what the bus said)
    now[0] += 0.05
    assert c.command(1, TeleopState(vx=50.0)) == "estop engaged"
    now[0] += 0.05
    c.estop_changed(False)  # released, 0.1 s later: the watchdog (0.3 s) has not run out
    for _ in range(10):
        now[0] += 1.0 / m.COMMAND_REPEAT_HZ
        c.tick()
    moving = [(t, msg) for t, key, msg in bus.put if key == m.CMD_VELOCITY.key and t >= t_estop and msg.vx != 0]
    assert not moving, moving
    assert "let go of the stick first" in c.command(1, TeleopState(vx=50.0))
