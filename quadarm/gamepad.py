"""Gamepad teleoperation: a Linux gamepad (evdev) drives the robot through the keyboard
teleop's state and publisher (quadarm/teleop.py: `TeleopState`, `Commander`).

Three layers, each testable alone:
- the mapping (`Mapping`, `load_mapping`): which stick and button does what; the default is
  quadarm/gamepad.toml, a file given with --mapping overrides it;
- `PadMapper`, pure: evdev input events -> the pad's state -> a TeleopState (axes normalised
  from the device's own ranges, deadzones, the dead-man, gait, height and estop buttons);
- `PadReader` and `drive`: the device, opened again when it comes back after an unplug, and the
  loop that feeds the mapper and the commander, which repeats the command at >= 10 Hz.

The robot walks only while the dead-man is held, and only after it was pressed since the pad
(re)appeared and since the last estop press: a pad plugged back in with the button already down,
or a dead-man held through an estop and its release, does not start the robot.
"""

from __future__ import annotations

import math
import os
import select
import sys
import time
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Iterable

import evdev
from evdev import ecodes

from core.bus import Node
from gait.planner import Planner
from quadarm.teleop import RATE_HZ, Commander, TeleopState, status_line, stopped, watch_robot

DEFAULT_MAPPING = Path(__file__).with_name("gamepad.toml")
STICKS = ("vx", "vy", "yaw_rate")
ACTIONS = ("deadman", "stand", "crawl", "trot", "estop", "release", "height_up", "height_down")
_GAITS = ("stand", "crawl", "trot")
STEPS = 20  # stick commands move in 5 % steps: noise around a position is not a new command each frame


class GamepadError(ValueError):
    """A gamepad that cannot be used, said so that a person can fix it."""


class MappingError(GamepadError):
    """A mapping file that cannot be used: says the file, the key and what is allowed."""


# --- the mapping ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Stick:
    axis: int  # an EV_ABS code
    invert: bool
    max: float  # the command at full deflection (mm/s, rad/s)


@dataclass(frozen=True)
class Control:
    """A button (EV_KEY code, sign 0), or an axis pushed past half its range towards sign."""

    name: str
    code: int
    sign: int = 0

    def active(self, axes: dict[int, float], keys: set[int]) -> bool:
        if self.sign == 0:
            return self.code in keys
        return axes.get(self.code, 0.0) * self.sign > 0.5


@dataclass(frozen=True)
class Mapping:
    sticks: dict[str, Stick]
    buttons: dict[str, tuple[Control, ...]]
    deadzone: float
    height_step_mm: float
    source: str = str(DEFAULT_MAPPING)

    def names(self, action: str) -> str:
        return " or ".join(c.name for c in self.buttons[action]) or "(nothing)"


def _axis_names() -> list[str]:
    return sorted((n for n in ecodes.ecodes if n.startswith("ABS_") and n not in ("ABS_MAX", "ABS_CNT")),
                  key=lambda n: ecodes.ecodes[n])


def _button_allowed(name: str) -> bool:
    return name.startswith(("BTN_", "KEY_")) and name in ecodes.ecodes and not name.endswith(("_MAX", "_CNT"))


_BUTTONS_HINT = ("a BTN_ or KEY_ name (BTN_SOUTH, BTN_EAST, BTN_NORTH, BTN_WEST, BTN_TL, BTN_TR, BTN_TL2, BTN_TR2, "
                 "BTN_SELECT, BTN_START, BTN_MODE, BTN_THUMBL, BTN_THUMBR, BTN_DPAD_UP, ...) or an axis name with "
                 "+ or - (ABS_HAT0Y- is the d-pad up, ABS_Z+ a trigger); `quadarm teleop --gamepad-test` shows "
                 "what your pad sends")


def load_mapping(path: str | Path | None = None) -> Mapping:
    """The default mapping, with what the TOML file at path overrides. Raises MappingError
    naming the file, the key and what is allowed."""
    base = _read_toml(DEFAULT_MAPPING)
    if path is None:
        return _parse(base, str(DEFAULT_MAPPING))
    over = _read_toml(Path(path))
    where = str(path)
    _check_keys(over, ("deadzone", "sticks", "buttons", "height"), where, "")
    for table in ("sticks", "buttons", "height"):
        if table in over and not isinstance(over[table], dict):
            raise MappingError(f"{where}: {table} must be a table ([{table}]), got {over[table]!r}")
    merged = {"deadzone": over.get("deadzone", base["deadzone"]),
              "sticks": {**base["sticks"]},
              "buttons": {**base["buttons"], **over.get("buttons", {})},
              "height": {**base["height"], **over.get("height", {})}}
    for name, entry in over.get("sticks", {}).items():
        if not isinstance(entry, dict):
            raise MappingError(f"{where}: [sticks] {name} must be a table like {{ axis = \"ABS_Y\", invert = true, max = 100.0 }}, got {entry!r}")
        merged["sticks"][name] = {**base["sticks"].get(name, {}), **entry}
    return _parse(merged, where)


def _read_toml(path: Path) -> dict:
    try:
        return tomllib.loads(path.read_text())
    except OSError as e:
        raise MappingError(f"cannot read the gamepad mapping {path}: {e.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise MappingError(f"{path}: not valid TOML: {e}") from None


def _check_keys(table: dict, allowed: Iterable[str], where: str, section: str) -> None:
    allowed = tuple(allowed)
    for k in table:
        if k not in allowed:
            raise MappingError(f"{where}: {section + ' ' if section else ''}{k}: unknown key; allowed: {', '.join(allowed)}")


def _number(v, where: str, key: str, ok: Callable[[float], bool], what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not ok(v):
        raise MappingError(f"{where}: {key} = {v!r}: must be {what}")
    return float(v)


def _parse(d: dict, where: str) -> Mapping:
    deadzone = _number(d.get("deadzone"), where, "deadzone", lambda v: 0 <= v < 1, "a number from 0 up to (not including) 1")
    _check_keys(d["sticks"], STICKS, where, "[sticks]")
    sticks = {}
    for name in STICKS:
        e = d["sticks"][name]
        key = f"[sticks] {name}"
        _check_keys(e, ("axis", "invert", "max"), where, key)
        axis = e.get("axis")
        if not isinstance(axis, str) or axis not in _axis_names():
            raise MappingError(f"{where}: {key}.axis = {axis!r}: not an evdev axis; allowed: {', '.join(_axis_names()[:12])}, ... "
                               "(`quadarm teleop --gamepad-test` shows what your pad sends)")
        invert = e.get("invert", False)
        if not isinstance(invert, bool):
            raise MappingError(f"{where}: {key}.invert = {invert!r}: must be true or false")
        top = _number(e.get("max"), where, f"{key}.max", lambda v: v >= 0, "a number >= 0 (mm/s, or rad/s for yaw_rate)")
        sticks[name] = Stick(ecodes.ecodes[axis], invert, top)
    _check_keys(d["buttons"], ACTIONS, where, "[buttons]")
    buttons = {}
    for action in ACTIONS:
        v = d["buttons"].get(action, [])
        names = [v] if isinstance(v, str) else v
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise MappingError(f"{where}: [buttons] {action} = {v!r}: must be a control name or a list of them; allowed: {_BUTTONS_HINT}")
        buttons[action] = tuple(_control(n, where, action) for n in names)
    if not buttons["deadman"]:
        raise MappingError(f"{where}: [buttons] deadman = []: the robot walks only while the dead-man is held; name a control for it")
    _check_keys(d["height"], ("step_mm",), where, "[height]")
    step = _number(d["height"].get("step_mm"), where, "[height] step_mm", lambda v: v > 0, "a number > 0 (mm)")
    return Mapping(sticks, buttons, deadzone, step, where)


def _control(name: str, where: str, action: str) -> Control:
    if name[-1:] in "+-" and name[:-1] in _axis_names():
        return Control(name, ecodes.ecodes[name[:-1]], 1 if name[-1] == "+" else -1)
    if _button_allowed(name):
        return Control(name, ecodes.ecodes[name])
    raise MappingError(f"{where}: [buttons] {action} = {name!r}: not an evdev button or axis direction; allowed: {_BUTTONS_HINT}")


# --- events -> pad state -> TeleopState (pure) ----------------------------------------------------


@dataclass(frozen=True)
class AxisRange:
    """An axis' range as the device reports it (absinfo); normalise maps it onto -1..1."""

    min: int
    max: int

    def normalise(self, value: int) -> float:
        """>>> AxisRange(0, 255).normalise(255), AxisRange(-32768, 32767).normalise(-32768)
        (1.0, -1.0)"""
        if self.max <= self.min:
            return 0.0
        half = (self.max - self.min) / 2
        return max(-1.0, min(1.0, (value - self.min - half) / half))


@dataclass(frozen=True)
class Heights:
    """Body heights the pad may ask for: the first press starts from start_mm; lo..hi is what
    the planner lets every foot reach (gait.planner.Planner.height_range)."""

    start_mm: float
    lo_mm: float
    hi_mm: float


def shape(v: float, deadzone: float) -> float:
    """A normalised stick value with the deadzone taken out (the rest rescaled to 0..1) and
    rounded to steps of 1 / STEPS.

    >>> shape(0.1, 0.15), shape(1.0, 0.15), shape(-0.575, 0.15)
    (0.0, 1.0, -0.5)
    """
    a = abs(v)
    if a <= deadzone:
        return 0.0
    a = min(1.0, (a - deadzone) / (1.0 - deadzone))
    return math.copysign(round(a * STEPS) / STEPS, v) + 0.0


@dataclass
class PadMapper:
    """Feeds on evdev events and keeps the TeleopState they mean (`state`). Button actions act
    on the press; sticks and the dead-man are read at each SYN_REPORT (a whole frame).
    `sync` sets the pad's state as read from the device (at connect, after SYN_DROPPED);
    `lost` stops (the device is gone)."""

    mapping: Mapping
    ranges: dict[int, AxisRange]
    heights: Heights
    state: TeleopState = field(default_factory=TeleopState)
    armed: bool = False  # the dead-man was pressed (since the pad appeared) and is held
    needs_sync: bool = False  # events were dropped: read the device's state and sync
    axes: dict[int, float] = field(default_factory=dict)
    keys: set[int] = field(default_factory=set)
    why: str = ""  # the control behind the last change (for the estop's reason)
    _pressed: frozenset[str] = frozenset()
    _dropping: bool = False
    _fresh: bool = True

    def __post_init__(self):
        self.state = stopped(self.state)

    def feed(self, ev: evdev.InputEvent) -> TeleopState:
        if ev.type == ecodes.EV_SYN:
            if ev.code == ecodes.SYN_DROPPED:
                self._dropping = True
            elif ev.code == ecodes.SYN_REPORT:
                if self._dropping:
                    self._dropping, self.needs_sync = False, True
                else:
                    self._frame(edges=True)
        elif self._dropping:
            pass
        elif ev.type == ecodes.EV_ABS and ev.code in self.ranges:
            self.axes[ev.code] = self.ranges[ev.code].normalise(ev.value)
        elif ev.type == ecodes.EV_KEY and ev.value in (0, 1):  # 2 is the kernel's auto-repeat
            (self.keys.add if ev.value else self.keys.discard)(ev.code)
        return self.state

    def sync(self, raw_axes: dict[int, int], keys: Iterable[int]) -> TeleopState:
        """The pad as the device says it is now. The first sync after the pad appeared acts on
        no button (what is held then was not pressed for us); a later one (after dropped
        events) acts on what went down meanwhile."""
        self.axes = {c: self.ranges[c].normalise(v) for c, v in raw_axes.items() if c in self.ranges}
        self.keys = set(keys)
        self.needs_sync = False
        self._frame(edges=not self._fresh)
        self._fresh = False
        return self.state

    def lost(self) -> TeleopState:
        self.axes, self.keys, self.armed, self._pressed = {}, set(), False, frozenset()
        self.state = stopped(self.state)
        return self.state

    def _frame(self, edges: bool) -> None:
        mp = self.mapping
        pressed = frozenset(a for a, controls in mp.buttons.items() if any(c.active(self.axes, self.keys) for c in controls))
        presses = pressed - self._pressed if edges else frozenset()
        self._pressed = pressed
        s = self.state
        if "deadman" in presses:
            self.armed = True
        if "deadman" not in pressed or "estop" in presses:
            # an estop disarms too: a dead-man held through it walks nothing after the release
            # (the planner would take the repeated command as the fresh one it waits for)
            self.armed = False
        for action in ACTIONS:  # in a fixed order: estop then release in one frame leaves it released
            if action not in presses:
                continue
            self.why = f"gamepad {mp.names(action)}"
            if action in _GAITS:
                s = replace(s, gait=action)
            elif action in ("estop", "release"):
                s = replace(s, estop=action == "estop")
            elif action in ("height_up", "height_down"):
                h = s.body_height if s.body_height is not None else self.heights.start_mm
                h += mp.height_step_mm if action == "height_up" else -mp.height_step_mm
                s = replace(s, body_height=round(min(self.heights.hi_mm, max(self.heights.lo_mm, h)), 3))
        if self.armed:
            v = {}
            for name, st in mp.sticks.items():
                x = shape(self.axes.get(st.axis, 0.0), mp.deadzone)
                v[name] = round((-x if st.invert else x) * st.max, 6) + 0.0
            s = replace(s, **v)
        else:
            s = stopped(s)
        self.state = s


# --- the device ---------------------------------------------------------------------------------

_PAD_BUTTONS = set(range(ecodes.BTN_JOYSTICK, ecodes.BTN_JOYSTICK + 16)) | set(range(ecodes.BTN_GAMEPAD, ecodes.BTN_GAMEPAD + 16))


def is_gamepad(caps: dict) -> bool:
    """A device with two stick axes and gamepad or joystick buttons (not a touchpad, not a
    pad's motion sensors, which have axes and no such buttons)."""
    axes = {c if isinstance(c, int) else c[0] for c in caps.get(ecodes.EV_ABS, [])}
    return {ecodes.ABS_X, ecodes.ABS_Y} <= axes and bool(_PAD_BUTTONS & set(caps.get(ecodes.EV_KEY, [])))


def _event_number(path: str) -> tuple[int, str]:
    tail = path.rsplit("event", 1)[-1]
    return (int(tail), path) if tail.isdigit() else (1 << 30, path)


def find_gamepads(input_dir: str = "/dev/input") -> list[evdev.InputDevice]:
    """The gamepads this user may read, open, in the order of their event numbers."""
    pads = []
    for path in sorted(evdev.list_devices(input_dir, writable=False), key=_event_number):
        try:
            dev = evdev.InputDevice(path, readonly=True)
        except OSError:
            continue
        if is_gamepad(dev.capabilities()):
            pads.append(dev)
        else:
            dev.close()
    return pads


def check_device(path: str | None) -> None:
    """Refuse a device path that does not exist (a typo, a pad not plugged in): the reader would
    wait for it forever. None or "": the first pad found, whenever it comes."""
    if path and not os.path.exists(path):
        raise GamepadError(f"no gamepad at {path}: no such device (`quadarm teleop --list-gamepads` lists the pads and "
                           "their paths; --gamepad alone takes the first one found)")


def open_pad(path: str | None = None) -> evdev.InputDevice | None:
    """The device at path, or the first gamepad; None when there is none (yet)."""
    if not path:
        pads = find_gamepads()
        for extra in pads[1:]:
            extra.close()
        return pads[0] if pads else None
    try:
        return evdev.InputDevice(path, readonly=True)
    except PermissionError:
        raise GamepadError(f"cannot read {path}: permission denied (reading /dev/input/event* needs the input group: "
                           "sudo usermod -aG input $USER, then log in again)") from None
    except OSError:  # not there (yet), or going away
        return None


def ranges_of(dev) -> dict[int, AxisRange]:
    return {code: AxisRange(info.min, info.max) for code, info in dev.capabilities(absinfo=True).get(ecodes.EV_ABS, [])}


def snapshot(dev) -> tuple[dict[int, int], list[int]]:
    """The device's axes and held keys as they are now (capabilities' absinfo is from the open)."""
    return {code: dev.absinfo(code).value for code in ranges_of(dev)}, dev.active_keys()


def check_pad(mapping: Mapping, dev) -> list[str]:
    """What of the mapping this pad cannot do. Missing stick axes or a dead-man the pad does not
    have raise MappingError (nothing could move, or nothing could stop it); other actions
    bound only to controls the pad lacks come back as warnings."""
    caps = dev.capabilities()
    have = {ecodes.EV_ABS: {c if isinstance(c, int) else c[0] for c in caps.get(ecodes.EV_ABS, [])},
            ecodes.EV_KEY: set(caps.get(ecodes.EV_KEY, []))}
    axes = ", ".join(_name(ecodes.EV_ABS, c) for c in sorted(have[ecodes.EV_ABS])) or "none"

    def has(c: Control) -> bool:
        return c.code in have[ecodes.EV_KEY if c.sign == 0 else ecodes.EV_ABS]

    for name, st in mapping.sticks.items():
        if st.axis not in have[ecodes.EV_ABS] and st.max > 0:
            raise MappingError(f"{mapping.source}: [sticks] {name}.axis = {ecodes.ABS[st.axis]!r}: the pad {dev.name!r} has no such "
                               f"axis; it has {axes} (`quadarm teleop --gamepad-test` shows what it sends)")
    if not any(has(c) for c in mapping.buttons["deadman"]):
        raise MappingError(f"{mapping.source}: [buttons] deadman = {mapping.names('deadman')!r}: the pad {dev.name!r} has no such "
                           "control; map the dead-man to one it has (`quadarm teleop --gamepad-test` shows them)")
    return [f"{a} ({mapping.names(a)}): the pad {dev.name!r} has none of these" for a in ACTIONS
            if mapping.buttons[a] and not any(has(c) for c in mapping.buttons[a])]


def _readable(dev, timeout: float) -> bool:
    return bool(select.select([dev], [], [], timeout)[0])


class PadReader:
    """One gamepad (the one at path, or the first found), opened again when it comes back.
    poll(timeout) waits at most timeout seconds and tells what happened, as (kind, value):
    ("connected", device), ("snapshot", (axes, keys)), ("events", [InputEvent, ...]),
    ("lost", OSError). Without a device it looks for one every retry_s."""

    def __init__(self, path: str | None = None, opener: Callable = open_pad, wait: Callable = _readable,
                 sleep: Callable[[float], None] = time.sleep, clock: Callable[[], float] = time.monotonic, retry_s: float = 0.5):
        self.path, self.opener, self.wait, self.sleep, self.clock, self.retry_s = path, opener, wait, sleep, clock, retry_s
        self.device = None
        self._next_try = -math.inf

    def poll(self, timeout: float) -> list[tuple[str, object]]:
        if self.device is None:
            now = self.clock()
            if now >= self._next_try:
                self.device = self.opener(self.path)
                self._next_try = now + self.retry_s
                if self.device is not None:
                    return self._guard([("connected", self.device)], lambda: [("snapshot", snapshot(self.device))])
            self.sleep(max(0.0, min(timeout, self._next_try - self.clock())))
            return []
        if not self.wait(self.device, timeout):
            return []

        def read():
            evs = list(self.device.read())
            out = [("events", evs)]
            if any(e.type == ecodes.EV_SYN and e.code == ecodes.SYN_DROPPED for e in evs):
                out.append(("snapshot", snapshot(self.device)))
            return out

        return self._guard([], read)

    def _guard(self, head: list, more: Callable[[], list]) -> list:
        try:
            return head + more()
        except BlockingIOError:  # readable, yet nothing to read
            return head
        except OSError as e:  # unplugged (ENODEV), or gone while we looked
            try:
                self.device.close()
            except OSError:
                pass
            self.device = None
            return head + [("lost", e)]

    def close(self) -> None:
        if self.device is not None:
            self.device.close()
            self.device = None


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def drive(commander: Commander, reader: PadReader, mapping: Mapping, heights: Heights,
          say: Callable[[str], None] = _say, until: Callable[[TeleopState], bool] = lambda s: False) -> TeleopState:
    """The gamepad loop: what the reader tells goes through a PadMapper, its state through
    the commander (which repeats it at its rate), until until(state) or Ctrl-C."""
    s = TeleopState()
    mapper: PadMapper | None = None
    commander.send(s)
    waiting_said = False
    while not until(s):
        events = reader.poll(commander.due_in())
        if mapper is None and not events and not waiting_said:
            say("waiting for a gamepad" + (f" at {reader.path}" if reader.path else "") + " ...")
            waiting_said = True
        for kind, value in events:
            new = s
            if kind == "connected":
                for w in check_pad(mapping, value):
                    say(f"gamepad: {w}")
                mapper = PadMapper(mapping, ranges_of(value), heights, s)
                say(f"gamepad: {value.name} ({value.path}); hold {mapping.names('deadman')} to walk")
            elif kind == "snapshot":
                new = mapper.sync(*value)
            elif kind == "events":
                for ev in value:
                    new = mapper.feed(ev)
            elif kind == "lost":
                new = mapper.lost()
                say(f"\ngamepad lost ({value}): the robot is stopped; waiting for it to come back, then press "
                    f"{mapping.names('deadman')} to walk")
            if new != s:
                print("\r" + status_line(new) + ("" if mapper and mapper.armed else "  (dead-man up)"),
                      end="", file=sys.stderr, flush=True)
            s = new
        commander.send(s, mapper.why if mapper else "")
    return s


# --- --list-gamepads, --gamepad-test ------------------------------------------------------------


def describe_pad(dev) -> str:
    ranges = ranges_of(dev)
    keys = dev.capabilities().get(ecodes.EV_KEY, [])
    axes = " ".join(f"{_name(ecodes.EV_ABS, c)}[{r.min}..{r.max}]" for c, r in sorted(ranges.items()))
    return f"{dev.path}  {dev.name!r}  axes {axes}  buttons {' '.join(_name(ecodes.EV_KEY, k) for k in sorted(keys))}"


def _name(etype: int, code: int) -> str:
    n = ecodes.bytype[etype].get(code, str(code))
    return "/".join(sorted(n)) if isinstance(n, (list, tuple)) else n


def describe_event(ev, ranges: dict[int, AxisRange], mapping: Mapping) -> str | None:
    """One line for --gamepad-test: the code, its value and what the mapping does with it."""
    if ev.type == ecodes.EV_KEY and ev.value in (0, 1):
        what = [a for a, cs in mapping.buttons.items() if any(c.sign == 0 and c.code == ev.code for c in cs)]
        return f"{_name(ecodes.EV_KEY, ev.code):24s} {'pressed' if ev.value else 'released':>8s}" + (f"   {', '.join(what)}" if what else "")
    if ev.type == ecodes.EV_ABS and ev.code in ranges:
        v = ranges[ev.code].normalise(ev.value)
        what = [n for n, st in mapping.sticks.items() if st.axis == ev.code]
        what += [a for a, cs in mapping.buttons.items() if any(c.sign and c.code == ev.code and v * c.sign > 0.5 for c in cs)]
        return f"{_name(ecodes.EV_ABS, ev.code):24s} {ev.value:8d} {v:+.2f}" + (f"   {', '.join(what)}" if what else "")
    return None


def show(reader: PadReader, mapping: Mapping, out=sys.stdout, until: Callable[[], bool] = lambda: False) -> None:
    """Print the pad's axes and buttons as they move (an axis when it moved by 0.05 or more),
    until Ctrl-C: what a user needs to write a mapping file."""
    ranges: dict[int, AxisRange] = {}
    shown: dict[int, float] = {}
    print("waiting for a gamepad ... (Ctrl-C quits)", file=out, flush=True)
    while not until():
        for kind, value in reader.poll(0.5):
            if kind == "connected":
                ranges, shown = ranges_of(value), {}
                print(describe_pad(value), file=out, flush=True)
            elif kind == "lost":
                print(f"gamepad lost ({value}); waiting for it to come back", file=out, flush=True)
            elif kind == "events":
                for ev in value:
                    if ev.type == ecodes.EV_ABS and ev.code in ranges:
                        v = ranges[ev.code].normalise(ev.value)
                        if abs(v - shown.get(ev.code, math.inf)) < 0.05 and abs(v) < 1:
                            continue
                        shown[ev.code] = v
                    line = describe_event(ev, ranges, mapping)
                    if line:
                        print(line, file=out, flush=True)


# --- the command ---------------------------------------------------------------------------------


def heights_for(robot) -> Heights:
    """The body heights of a Robot (gait/robot.py) the pad may ask for: its stance, and what
    the planner lets every foot reach."""
    return Heights(robot.stance_height_mm, *Planner(robot).height_range)


def list_gamepads(out=sys.stdout) -> int:
    """Print the gamepads found (path, name, axes with their ranges, buttons); how many."""
    pads = find_gamepads()
    for dev in pads:
        print(describe_pad(dev), file=out)
        dev.close()
    if not pads:
        print("quadarm: no gamepad found in /dev/input (reading /dev/input/event* needs the input group: "
              "sudo usermod -aG input $USER, then log in again)", file=sys.stderr)
    return len(pads)


def run(session, mapping: Mapping, heights: Heights, device: str | None = None, rate_hz: float = RATE_HZ) -> TeleopState:
    """quadarm teleop --gamepad: drive with the pad at device (default the first found) until
    Ctrl-C, then a stop. Returns the last state."""
    node = Node(session, "teleop")
    commander = Commander(node, rate_hz)
    reader = PadReader(device)
    hear = None
    try:
        hear = watch_robot(session, _say)
        return drive(commander, reader, mapping, heights)
    finally:
        commander.stop()
        if hear is not None:
            hear.close()
        reader.close()
        node.close()
        print(file=sys.stderr)
