"""Keyboard teleoperation: velocity commands from the arrow keys or WASD.

    w / up      faster forward        s / down    faster backward
    a / left    faster to the left    d / right   faster to the right
    q / e       turn left / right     space       stop
    1 2 3       crawl, trot, stand    x           estop and stop (x again releases)
    Esc or Ctrl-C quits (and sends a stop).

The key handling is a pure function (`apply_key`), the terminal loop is around it. `Commander`
is the one place where a `TeleopState` becomes bus commands, for the keyboard and the gamepad
(quadarm/gamepad.py) alike.
"""

from __future__ import annotations

import os
import select
import sys
import termios
import time
import tty
from dataclasses import dataclass, replace
from typing import Callable

from core import messages as m
from core.bus import ESTOP_GAP_S, ESTOP_SENDS, Node, robot_name
from quadarm.roster import Hearers, nobody_hears

KEYS_HELP = "w/a/s/d or arrows: move, q/e: turn, space: stop, 1/2/3: crawl/trot/stand, x: estop, Esc: quit"

_ARROWS = {"\x1b[A": "w", "\x1b[B": "s", "\x1b[D": "a", "\x1b[C": "d"}

# Commands are leases: the planner stops a robot whose commander is quiet for command_lease_s
# (0.5 s by default), so a commander repeats its command well above 10 Hz.
RATE_HZ = m.COMMAND_REPEAT_HZ
# A commander asking for no velocity repeats that stop this long (twice the default lease: the
# planner has it), then goes quiet until its state changes: an idle teleop or gamepad left open
# must not keep saying "stand" over the phone page or ROS that drives the robot meanwhile.
QUIET_AFTER_S = 1.0


@dataclass(frozen=True)
class TeleopState:
    vx: float = 0.0
    vy: float = 0.0
    yaw_rate: float = 0.0
    gait: str = "trot"
    estop: bool = False
    quit: bool = False
    body_height: float | None = None  # mm; None keeps the planner's


def stopped(s: TeleopState) -> TeleopState:
    return replace(s, vx=0.0, vy=0.0, yaw_rate=0.0)


def status_line(s: TeleopState) -> str:
    height = f"  height {s.body_height:5.1f} mm" if s.body_height is not None else ""
    return (f"vx {s.vx:6.1f} mm/s  vy {s.vy:6.1f} mm/s  yaw {s.yaw_rate:5.2f} rad/s  {s.gait:5s}{height}"
            f"{'  ESTOP' if s.estop else '       '}")


def idle(s: TeleopState) -> bool:
    """No velocity asked for."""
    return s.vx == 0.0 and s.vy == 0.0 and s.yaw_rate == 0.0


class Commander:
    """Publishes a TeleopState: the estop whenever it changes (and again, ESTOP_SENDS times in
    all, ESTOP_GAP_S apart, as `quadarm estop` says it: a stop must get through), the velocity
    command on every change and again whenever 1/rate_hz has passed since the last one (`send`),
    a stop (`stop`). An idle state (no velocity) is repeated for QUIET_AFTER_S after it was
    first sent, then not again until the state changes (the planner's lease keeps a robot
    nobody commands standing). ``clock`` is the time source (a test passes a fake one)."""

    def __init__(self, node, rate_hz: float = RATE_HZ, clock: Callable[[], float] = time.monotonic, source: str = "teleop"):
        if not rate_hz >= 10.0:
            raise ValueError(f"a commander repeats at 10 Hz or more (commands are leases), got {rate_hz} Hz")
        self.node, self.period, self.clock, self.source = node, 1.0 / rate_hz, clock, source
        self.last: TeleopState | None = None
        self._last_t = -float("inf")
        self._since = -float("inf")  # when the state last sent was first sent
        self._estop = False
        self._estop_msg: m.Estop | None = None  # the estop change being said again, ESTOP_SENDS times in all
        self._estop_left = 0
        self._estop_t = -float("inf")

    def due_in(self) -> float:
        """Seconds until the command (or the estop being said again) must be repeated (0 when it is due)."""
        now = self.clock()
        due = now + self.period if self.quiet() else self._last_t + self.period
        if self._estop_left:
            due = min(due, self._estop_t + ESTOP_GAP_S)
        return max(0.0, due - now)

    def quiet(self) -> bool:
        """Idle, and that stop repeated for QUIET_AFTER_S: nothing to repeat."""
        return self.last is not None and idle(self.last) and self.clock() - self._since >= QUIET_AFTER_S

    def send(self, s: TeleopState, why: str = "") -> bool:
        """Publish s if it differs from the last one sent or the repeat is due; True if it did."""
        if s.estop != self._estop:
            self._estop, self._estop_left = s.estop, ESTOP_SENDS
            self._estop_msg, self._estop_t = m.Estop(source=self.source, reason=why), -float("inf")
        if self._estop_left and self.clock() >= self._estop_t + ESTOP_GAP_S:
            self.node.publish((m.ESTOP_ENGAGE if self._estop else m.ESTOP_RELEASE).key, self._estop_msg)
            self._estop_left -= 1
            self._estop_t = self.clock()
        if s == self.last and (self.quiet() or self.due_in() > 0):
            return False
        self.node.publish(m.CMD_VELOCITY.key, m.VelocityCommand(vx=s.vx, vy=s.vy, yaw_rate=s.yaw_rate,
                                                                body_height=s.body_height, gait=s.gait))
        if s != self.last:
            self._since = self.clock()
        self.last, self._last_t = s, self.clock()
        return True

    def stop(self, s: TeleopState | None = None) -> None:
        """Publish a stop now (the last state's gait and height, no velocity)."""
        s = s or self.last or TeleopState()
        self.last = None  # always sent
        self.send(stopped(s))


def apply_key(s: TeleopState, key: str, step_mm_s: float = 10.0, step_rad_s: float = 0.1,
              max_mm_s: float = 200.0, max_rad_s: float = 1.5) -> TeleopState:
    """The new state after one key (unknown keys change nothing).

    >>> apply_key(apply_key(TeleopState(), "w"), "\\x1b[A").vx
    20.0
    """
    key = _ARROWS.get(key, key).lower() if len(key) > 1 else key.lower()

    def clamp(v, lim):
        return max(-lim, min(lim, round(v, 6)))

    if key == "w":
        return replace(s, vx=clamp(s.vx + step_mm_s, max_mm_s))
    if key == "s":
        return replace(s, vx=clamp(s.vx - step_mm_s, max_mm_s))
    if key == "a":
        return replace(s, vy=clamp(s.vy + step_mm_s, max_mm_s))
    if key == "d":
        return replace(s, vy=clamp(s.vy - step_mm_s, max_mm_s))
    if key == "q":
        return replace(s, yaw_rate=clamp(s.yaw_rate + step_rad_s, max_rad_s))
    if key == "e":
        return replace(s, yaw_rate=clamp(s.yaw_rate - step_rad_s, max_rad_s))
    if key == " ":
        return stopped(s)
    if key in "123" and len(key) == 1:
        return replace(s, gait=("crawl", "trot", "stand")[int(key) - 1])
    if key == "x":  # engaging also stops: the commander's repeated velocity would be a fresh command after the release
        return replace(s, estop=False) if s.estop else stopped(replace(s, estop=True))
    if key in ("\x1b", "\x03"):
        return stopped(replace(s, quit=True))
    return s


def _read_key(fd: int, timeout: float) -> str | None:
    r, _, _ = select.select([fd], [], [], timeout)
    if not r:
        return None
    data = os.read(fd, 1).decode(errors="replace")
    if data == "\x1b":  # an escape sequence (arrow) or Esc alone
        r, _, _ = select.select([fd], [], [], 0.02)
        if r:
            data += os.read(fd, 2).decode(errors="replace")
    return data


def watch_robot(session, say: Callable[[str], None]) -> Hearers:
    """Say who hears the commands of the session's robot (its planner and legs alive), now and
    then whenever one of them goes or comes back; close() the result to stop."""
    hear = Hearers(session, say)
    who, where = hear.who(), robot_name(hear.namespace)
    say(f"teleop: {where}: heard by {who}" if who else f"teleop: nothing hears these commands yet: {nobody_hears(where)}")
    hear.watch()
    return hear


def _say(text: str) -> None:
    print("\r" + text, file=sys.stderr, flush=True)  # over the status line; the next key draws it again


def run(session, rate_hz: float = RATE_HZ, stream=None) -> TeleopState:
    """Read keys from the terminal and publish velocity commands (on every key, and repeated
    at rate_hz) until Esc / Ctrl-C, then a stop. Says who hears them (`watch_robot`). Returns
    the last state."""
    node = Node(session, "teleop")
    commander = Commander(node, rate_hz)
    stream = stream or sys.stdin
    fd = stream.fileno()
    is_tty = os.isatty(fd)
    old = termios.tcgetattr(fd) if is_tty else None
    hear = None
    try:
        if is_tty:
            tty.setcbreak(fd)
        print(KEYS_HELP, file=sys.stderr, flush=True)
        hear = watch_robot(session, _say)
        return drive_keys(commander, lambda timeout: _read_key(fd, timeout))
    finally:
        commander.stop()  # also after Ctrl-C: the robot is not left walking on the last command
        if hear is not None:
            hear.close()
        if old is not None:
            termios.tcsetattr(fd, termios.TCSADRAIN, old)
        node.close()
        print(file=sys.stderr)


def drive_keys(commander: Commander, read_key: Callable[[float], str | None]) -> TeleopState:
    """The keyboard loop: read_key(timeout) gives a key, None (nothing by then) or "" (end of
    input); every key goes through apply_key and the commander. Ends on quit."""
    s = TeleopState()
    commander.send(s)
    while not s.quit:
        key = read_key(commander.due_in())
        if key == "":
            new = stopped(replace(s, quit=True))
        else:
            new = s if key is None else apply_key(s, key)
        if new != s:
            print("\r" + status_line(new), end="", file=sys.stderr, flush=True)
        s = new
        commander.send(s, f"key {key}")
    return s
