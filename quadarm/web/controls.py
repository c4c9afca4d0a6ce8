"""Who may do what, who drives, and the watchdog: the page as a commander with a lease.

A page sends what it asks for (a `TeleopState`: velocity, gait, height) 20 times a second while
a finger or the gamepad's dead-man holds the stick, and a stop when it lets go. One page drives:
the first one open that may drive and is visible; the others are told which one does. The
driver's command goes on the bus through quadarm.teleop's `Commander`, repeated at
``COMMAND_REPEAT_HZ`` for as long as the page keeps sending; when the page goes quiet for
``WATCHDOG_S`` (a phone that lost the Wi-Fi: its WebSocket silent), closes or goes hidden, the
robot is told to stop at once and nothing more is published, so the planner's own lease
(``command_lease_s``, 0.5 s) ends anything a stop could not reach.

The estop button is said ESTOP_SENDS times, ESTOP_GAP_S apart, on the ticks (as `quadarm estop` says
it). A stick held through an estop does nothing until it is let go: a finger still down when the
estop is released does not start the robot (the gamepad's dead-man rule, quadarm/gamepad.py).

Rights (`RIGHTS`): ``watch`` (the status), ``estop`` (engage), ``drive``, ``release`` (the
estop). On the open bus every page has them all; on the locked bus a page has what its password
gives: teleop's password teleop's rights, the viewer's watching and the estop.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

from core import messages as m
from core.bus import ESTOP_GAP_S, ESTOP_SENDS
from quadarm.teleop import Commander, TeleopState

WATCHDOG_S = 0.3  # the driving page silent this long: stop (a page sends every 50 ms while it drives)
RIGHTS = ("watch", "estop", "drive", "release")
ALL_RIGHTS = frozenset(RIGHTS)
WATCH_AND_STOP = frozenset(("watch", "estop"))


@dataclass
class Page:
    """One open page (one WebSocket)."""

    id: int
    peer: str  # the address it connects from
    rights: frozenset[str]
    visible: bool = True
    state: TeleopState = field(default_factory=TeleopState)
    moving: bool = False  # its stick is held: its command goes on the bus
    last_s: float = -math.inf  # when its last command came
    armed: bool = True  # False from an estop until its stick is let go

    @property
    def name(self) -> str:
        return f"page {self.id} ({self.peer})"


class Controls:
    """The pages open and the robot's commander. Called from one thread (the server's event
    loop: the server hands it what the bus says, `estop_changed`)."""

    def __init__(self, commander: Commander, estop_nodes: dict[str, object], watchdog_s: float = WATCHDOG_S,
                 clock: Callable[[], float] = time.monotonic, say: Callable[[str, str], None] | None = None):
        """estop_nodes: the node that engages the estop for a page with "drive" rights
        ("drive") and for one with only "estop" rights ("estop"); say(kind, text): an event."""
        self.commander, self.estop_nodes, self.watchdog_s, self.clock = commander, estop_nodes, watchdog_s, clock
        self.say = say or (lambda kind, text: None)
        self.pages: dict[int, Page] = {}
        self.driver: Page | None = None
        self.estopped = False
        self._estop_again: tuple[object, m.Estop] | None = None  # an engage being said again (node, message)
        self._estop_left, self._estop_t = 0, -math.inf

    # -- pages -------------------------------------------------------------------------------

    def join(self, page: Page) -> None:
        self.pages[page.id] = page
        self._pick_driver()

    def leave(self, page_id: int) -> None:
        page = self.pages.pop(page_id, None)
        if page is not None:
            self._let_go(page, f"{page.name} closed")
            self._pick_driver()

    def set_visible(self, page_id: int, visible: bool) -> None:
        page = self.pages[page_id]
        page.visible = visible
        if not visible:
            self._let_go(page, f"{page.name} went hidden")
        self._pick_driver()

    def _pick_driver(self) -> None:
        """The driver keeps driving while it may; else the first page open that may drive and is visible."""
        d = self.driver
        if d is not None and (d.id in self.pages and d.visible):
            return
        self.driver = next((p for p in self.pages.values() if "drive" in p.rights and p.visible), None)

    def driver_for(self, page: Page) -> str:
        """What a page is told about who drives: "you", another page's name, or ""."""
        if self.driver is None:
            return ""
        return "you" if self.driver is page else self.driver.name

    # -- commands ----------------------------------------------------------------------------

    def command(self, page_id: int, s: TeleopState) -> str:
        """The page asks for s (its stick held): on the bus if it drives; else why not."""
        page = self.pages[page_id]
        if "drive" not in page.rights:
            return "this page may not drive (log in with teleop's password)"
        if self.driver is not page:
            return f"{self.driver.name} drives" if self.driver else "this page is hidden"
        if self.estopped:
            page.armed = False  # held during the estop: not taken after the release until let go
            return "estop engaged"
        if not page.armed:
            return "let go of the stick first (it was held through the estop)"
        page.state, page.moving, page.last_s = s, True, self.clock()
        self.commander.send(page.state)
        return ""

    def stop(self, page_id: int) -> None:
        """The page let go of its stick."""
        page = self.pages[page_id]
        page.armed = True
        self._let_go(page, "")

    def _let_go(self, page: Page, why: str) -> None:
        if page.moving:
            page.moving = False
            self.commander.stop(page.state)
            if why:
                self.say("web_stop", f"{why} while it drove: stopped")

    def tick(self) -> None:
        """Say an engage again when due; repeat the driver's command when due; stop it when its
        page went silent."""
        if self._estop_left and self.clock() >= self._estop_t + ESTOP_GAP_S:
            self._say_estop()
        d = self.driver
        if d is None or not d.moving:
            return
        if self.clock() - d.last_s > self.watchdog_s:
            self._let_go(d, f"{d.name} went silent for {self.watchdog_s:g} s")
        elif not self.estopped:
            self.commander.send(d.state)

    # -- the estop ---------------------------------------------------------------------------

    def engage(self, page_id: int) -> str:
        page = self.pages[page_id]
        if "estop" not in page.rights:
            return "this page may not use the estop"
        node = self.estop_nodes["drive" if "drive" in page.rights else "estop"]
        # a stop must get through: said now and again on the ticks, ESTOP_SENDS times in all,
        # ESTOP_GAP_S apart, as quadarm estop and teleop say it (this loop must not sleep)
        self._estop_again = (node, m.Estop(source="web", reason=f"estop button of {page.name}"))
        self._estop_left = ESTOP_SENDS
        self._say_estop()
        self.estop_changed(True)
        return ""

    def _say_estop(self) -> None:
        node, msg = self._estop_again
        node.publish(m.ESTOP_ENGAGE.key, msg)
        self._estop_left, self._estop_t = self._estop_left - 1, self.clock()

    def release(self, page_id: int) -> str:
        page = self.pages[page_id]
        if "release" not in page.rights:
            return "releasing the estop needs teleop's rights (log in with teleop's password)"
        self._estop_left = 0  # an engage still being said again would undo the release
        self.estop_nodes["drive"].publish(m.ESTOP_RELEASE.key, m.Estop(source="web", reason=f"release button of {page.name}"))
        return ""

    def estop_changed(self, engaged: bool) -> None:
        """The estop as the bus says it is (engaged by anyone, released by a commander)."""
        if engaged:
            for p in self.pages.values():
                if p.moving:  # stopped now: the tick must not repeat its command after the release
                    self._let_go(p, "")
                    p.armed = False
        self.estopped = engaged

    def close(self) -> None:
        for p in list(self.pages.values()):
            self._let_go(p, "")
