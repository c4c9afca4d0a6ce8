"""Keyboard teleoperation: velocity commands from the arrow keys or WASD.

    w / up      faster forward        s / down    faster backward
    a / left    faster to the left    d / right   faster to the right
    q / e       turn left / right     space       stop
    1 2 3       crawl, trot, stand    x           estop (x again releases)
    Esc or Ctrl-C quits (and sends a stop).

The key handling is a pure function (`apply_key`), the terminal loop is around it.
"""

from __future__ import annotations

import os
import select
import sys
import termios
import time
import tty
from dataclasses import dataclass, replace

from core import messages as m
from core.bus import Node

KEYS_HELP = "w/a/s/d or arrows: move, q/e: turn, space: stop, 1/2/3: crawl/trot/stand, x: estop, Esc: quit"

_ARROWS = {"\x1b[A": "w", "\x1b[B": "s", "\x1b[D": "a", "\x1b[C": "d"}


@dataclass(frozen=True)
class TeleopState:
    vx: float = 0.0
    vy: float = 0.0
    yaw_rate: float = 0.0
    gait: str = "trot"
    estop: bool = False
    quit: bool = False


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
        return replace(s, vx=0.0, vy=0.0, yaw_rate=0.0)
    if key in "123" and len(key) == 1:
        return replace(s, gait=("crawl", "trot", "stand")[int(key) - 1])
    if key == "x":
        return replace(s, estop=not s.estop)
    if key in ("\x1b", "\x03"):
        return replace(s, quit=True, vx=0.0, vy=0.0, yaw_rate=0.0)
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


def run(session, rate_hz: float = 10.0, stream=None) -> TeleopState:
    """Read keys from the terminal and publish velocity commands at rate_hz (and on every
    key) until Esc / Ctrl-C. Returns the last state."""
    node = Node(session, "teleop")
    stream = stream or sys.stdin
    fd = stream.fileno()
    is_tty = os.isatty(fd)
    old = termios.tcgetattr(fd) if is_tty else None
    s = TeleopState()
    try:
        if is_tty:
            tty.setcbreak(fd)
        print(KEYS_HELP, file=sys.stderr, flush=True)
        last_pub = 0.0
        was_estop = False
        while not s.quit:
            key = _read_key(fd, 1.0 / rate_hz)
            changed = False
            if key == "":  # end of input
                s = replace(s, quit=True, vx=0.0, vy=0.0, yaw_rate=0.0)
            elif key is not None:
                new = apply_key(s, key)
                changed, s = new != s, new
            if s.estop != was_estop:
                node.publish(m.ESTOP.key, m.Estop(engaged=s.estop, source="teleop", reason="key x"))
                was_estop = s.estop
            now = time.monotonic()
            if changed or now - last_pub >= 1.0 / rate_hz:
                node.publish(m.CMD_VELOCITY.key, m.VelocityCommand(vx=s.vx, vy=s.vy, yaw_rate=s.yaw_rate, gait=s.gait))
                last_pub = now
                if changed:
                    print(f"\rvx {s.vx:6.1f} mm/s  vy {s.vy:6.1f} mm/s  yaw {s.yaw_rate:5.2f} rad/s  {s.gait:5s}"
                          f"{'  ESTOP' if s.estop else '       '}", end="", file=sys.stderr, flush=True)
        node.publish(m.CMD_VELOCITY.key, m.VelocityCommand(gait=s.gait))
    finally:
        if old is not None:
            termios.tcsetattr(fd, termios.TCSADRAIN, old)
        node.close()
        print(file=sys.stderr)
    return s
