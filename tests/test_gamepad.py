"""quadarm teleop --gamepad: evdev input events through the same code the device uses (the
mapping, PadMapper, PadReader, drive and the keyboard teleop's Commander), with fake pads: this
machine has no /dev/input. Time is a fake clock; the repeat rate is counted in publishes."""

from __future__ import annotations

import errno
import math
from pathlib import Path

import evdev
import pytest
from evdev import ecodes as e

from quadarm import gamepad as gp
from core import messages as m
from quadarm.teleop import QUIET_AFTER_S, Commander, TeleopState, drive_keys

HEIGHTS = gp.Heights(70.0, 53.5, 72.0)
XBOX = {e.ABS_X: (-32768, 32767), e.ABS_Y: (-32768, 32767), e.ABS_RX: (-32768, 32767), e.ABS_RY: (-32768, 32767),
        e.ABS_Z: (0, 1023), e.ABS_RZ: (0, 1023), e.ABS_HAT0X: (-1, 1), e.ABS_HAT0Y: (-1, 1)}
DS4 = {e.ABS_X: (0, 255), e.ABS_Y: (0, 255), e.ABS_RX: (0, 255), e.ABS_RY: (0, 255), e.ABS_HAT0X: (-1, 1), e.ABS_HAT0Y: (-1, 1)}
PAD_KEYS = [e.BTN_SOUTH, e.BTN_EAST, e.BTN_NORTH, e.BTN_WEST, e.BTN_TL, e.BTN_TR, e.BTN_SELECT, e.BTN_START, e.BTN_MODE]


def ev(etype: int, code: int, value: int, t: float = 0.0) -> evdev.InputEvent:
    return evdev.InputEvent(int(t), int((t % 1) * 1e6), etype, code, value)


def frame(*changes: tuple[int, int, int]) -> list[evdev.InputEvent]:
    """Events as the kernel sends them: the changes, then SYN_REPORT."""
    return [ev(*c) for c in changes] + [ev(e.EV_SYN, e.SYN_REPORT, 0)]


def key(code: int, down: bool) -> tuple[int, int, int]:
    return (e.EV_KEY, code, int(down))


def axis(code: int, value: int) -> tuple[int, int, int]:
    return (e.EV_ABS, code, value)


def mapper(ranges=XBOX, mapping=None, state=None) -> gp.PadMapper:
    rs = {c: gp.AxisRange(lo, hi) for c, (lo, hi) in ranges.items()}
    mp = gp.PadMapper(mapping or gp.load_mapping(), rs, HEIGHTS, state or TeleopState())
    centre = {c: (lo + hi) // 2 if lo < 0 else (lo + hi + 1) // 2 for c, (lo, hi) in ranges.items()}
    mp.sync(centre, [])
    return mp


def feed(mp: gp.PadMapper, *frames) -> TeleopState:
    for f in frames:
        for x in f:
            mp.feed(x)
    return mp.state


# --- sticks, deadzones, the dead-man --------------------------------------------------------------


def test_sticks_to_commands_with_deadzones_xbox_ranges():
    mp = mapper()
    s = feed(mp, frame(key(e.BTN_TL, True), axis(e.ABS_Y, -32768)))
    assert (s.vx, s.vy, s.yaw_rate) == (100.0, 0.0, 0.0)  # stick up, full: forward at the mapping's max
    s = feed(mp, frame(axis(e.ABS_Y, -4000)))  # 12 % of the half range: inside the 15 % deadzone
    assert s.vx == 0.0
    s = feed(mp, frame(axis(e.ABS_Y, 32767), axis(e.ABS_X, -32768), axis(e.ABS_RX, 32767)))
    assert (s.vx, s.vy, s.yaw_rate) == (-100.0, 24.0, -0.25)  # back, left (+vy), turning right (-yaw)
    # half way out of the deadzone: (0.575 - 0.15) / 0.85 = 0.5 of the max
    s = feed(mp, frame(axis(e.ABS_Y, round(-0.575 * 32768)), axis(e.ABS_X, 0), axis(e.ABS_RX, 0)))
    assert (s.vx, s.vy, s.yaw_rate) == (50.0, 0.0, 0.0)
    # an axis without its SYN_REPORT is not a command yet (a frame is read whole)
    mp.feed(ev(e.EV_ABS, e.ABS_Y, 32767))
    assert mp.state.vx == 50.0
    assert feed(mp, [ev(e.EV_SYN, e.SYN_REPORT, 0)]).vx == -100.0


def test_sticks_on_a_playstation_range_0_255():
    mp = mapper(DS4)
    s = feed(mp, frame(key(e.BTN_TL, True), axis(e.ABS_Y, 0), axis(e.ABS_RX, 0)))
    assert (s.vx, s.yaw_rate) == (100.0, 0.25)
    s = feed(mp, frame(axis(e.ABS_Y, 128), axis(e.ABS_RX, 140)))  # centre, and 10 % off: both in the deadzone
    assert (s.vx, s.yaw_rate) == (0.0, 0.0)


def test_stick_noise_does_not_make_a_new_command_each_frame():
    mp = mapper()
    feed(mp, frame(key(e.BTN_TL, True)))
    vs = {feed(mp, frame(axis(e.ABS_Y, -20000 + d))).vx for d in range(-150, 151, 10)}
    assert len(vs) == 1  # 5 % steps


def test_the_robot_walks_only_while_the_deadman_is_held():
    mp = mapper()
    s = feed(mp, frame(axis(e.ABS_Y, -32768), axis(e.ABS_RX, -32768)))
    assert (s.vx, s.yaw_rate) == (0.0, 0.0) and not mp.armed  # stick full, no dead-man: nothing
    s = feed(mp, frame(key(e.BTN_TL, True)))
    assert (s.vx, s.yaw_rate) == (100.0, 0.25) and mp.armed  # the stick as it is, once it is held
    s = feed(mp, frame((e.EV_KEY, e.BTN_TL, 2)))  # the kernel's auto-repeat changes nothing
    assert s.vx == 100.0
    s = feed(mp, frame(key(e.BTN_TL, False)))
    assert (s.vx, s.vy, s.yaw_rate) == (0.0, 0.0, 0.0) and not mp.armed  # letting go stops
    assert feed(mp, frame(key(e.BTN_TL, True))).vx == 100.0


def test_a_deadman_held_when_the_pad_appears_does_not_start_the_robot():
    rs = {c: gp.AxisRange(lo, hi) for c, (lo, hi) in XBOX.items()}
    mp = gp.PadMapper(gp.load_mapping(), rs, HEIGHTS)
    s = mp.sync({e.ABS_Y: -32768}, [e.BTN_TL])  # plugged in with the button down and the stick forward
    assert s.vx == 0.0 and not mp.armed
    s = feed(mp, frame(key(e.BTN_TL, False)), frame(key(e.BTN_TL, True)))
    assert s.vx == 100.0


def test_a_deadman_held_through_an_estop_walks_nothing_after_the_release_until_pressed_again():
    mp = mapper()
    assert feed(mp, frame(key(e.BTN_TL, True), axis(e.ABS_Y, -32768))).vx == 100.0
    s = feed(mp, frame(key(e.BTN_EAST, True)), frame(key(e.BTN_EAST, False)))  # the estop, the dead-man still held
    assert s.estop and s.vx == 0.0 and not mp.armed
    s = feed(mp, frame(key(e.BTN_START, True)), frame(key(e.BTN_START, False)))  # released, still held
    assert not s.estop and s.vx == 0.0
    assert feed(mp, frame(key(e.BTN_TL, False)), frame(key(e.BTN_TL, True))).vx == 100.0  # let go and pressed again


def test_buttons_gait_estop_height():
    mp = mapper()
    assert mp.state.gait == "trot" and mp.state.body_height is None
    assert feed(mp, frame(key(e.BTN_SOUTH, True)), frame(key(e.BTN_SOUTH, False))).gait == "stand"
    assert feed(mp, frame(axis(e.ABS_HAT0X, -1)), frame(axis(e.ABS_HAT0X, 0))).gait == "crawl"  # d-pad left
    assert feed(mp, frame(axis(e.ABS_HAT0X, 1))).gait == "trot"
    assert feed(mp, frame(axis(e.ABS_HAT0X, 1))).gait == "trot"  # held: one press, not a stream
    s = feed(mp, frame(key(e.BTN_EAST, True)))
    assert s.estop and mp.why == "gamepad BTN_EAST"
    assert feed(mp, frame(key(e.BTN_EAST, False))).estop  # the estop stays until released
    assert not feed(mp, frame(key(e.BTN_START, True))).estop
    # the d-pad up: the first press starts from the standing height; the planner's range caps it
    assert feed(mp, frame(axis(e.ABS_HAT0Y, -1)), frame(axis(e.ABS_HAT0Y, 0))).body_height == 72.0
    assert feed(mp, frame(axis(e.ABS_HAT0Y, -1)), frame(axis(e.ABS_HAT0Y, 0))).body_height == 72.0
    for _ in range(20):
        s = feed(mp, frame(axis(e.ABS_HAT0Y, 1)), frame(axis(e.ABS_HAT0Y, 0)))
    assert s.body_height == 53.5
    # a pad whose d-pad is buttons
    assert feed(mp, frame(key(e.BTN_DPAD_UP, True))).body_height == 55.5
    assert feed(mp, frame(key(e.BTN_DPAD_LEFT, True))).gait == "crawl"
    # buttons act with or without the dead-man; the sticks only with it
    assert feed(mp, frame(axis(e.ABS_Y, -32768))).vx == 0.0


def test_dropped_events_are_resynced_from_the_device_state():
    mp = mapper()
    feed(mp, frame(key(e.BTN_TL, True), axis(e.ABS_Y, -32768)))
    s = feed(mp, [ev(e.EV_SYN, e.SYN_DROPPED, 0), ev(e.EV_ABS, e.ABS_Y, 0), ev(e.EV_SYN, e.SYN_REPORT, 0)])
    assert mp.needs_sync and s.vx == 100.0  # what came with the drop is not trusted
    s = mp.sync({e.ABS_Y: 0}, [e.BTN_TL, e.BTN_EAST])  # the device now: stick centred, estop down
    assert s.vx == 0.0 and s.estop and not mp.armed  # a press lost in the drop still counts (and disarms)


def test_shape():
    assert gp.shape(0.15, 0.15) == 0.0 and gp.shape(-1.0, 0.15) == -1.0 and gp.shape(0.3, 0.0) == 0.3
    assert gp.AxisRange(-1, 1).normalise(0) == 0.0 and gp.AxisRange(5, 5).normalise(5) == 0.0


# --- the loop: a fake pad, a fake clock, a fake node ------------------------------------------------


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        assert dt >= 0
        self.t += dt


class FakePad:
    """An evdev device as PadReader and drive use it: script is [(time, events or an OSError)],
    each read() gives the next batch that is due."""

    def __init__(self, clock: Clock, script, ranges=XBOX, keys=PAD_KEYS, name="Fake X-Box pad", path="/dev/input/event7",
                 held=(), axes=None):
        self.clock, self.script, self.name, self.path = clock, list(script), name, path
        self.ranges, self.keys = ranges, keys
        self.values = dict(axes or {c: 0 for c in ranges})
        self.held = set(held)
        self.closed = False

    def capabilities(self, absinfo=True):
        return {e.EV_KEY: list(self.keys),
                e.EV_ABS: [(c, evdev.AbsInfo(self.values.get(c, 0), lo, hi, 0, 0, 0)) for c, (lo, hi) in self.ranges.items()]}

    def absinfo(self, code):
        lo, hi = self.ranges[code]
        return evdev.AbsInfo(self.values.get(code, 0), lo, hi, 0, 0, 0)

    def active_keys(self):
        return sorted(self.held)

    def due(self) -> bool:
        return bool(self.script) and self.script[0][0] <= self.clock.t

    def next_time(self) -> float:
        return self.script[0][0] if self.script else math.inf

    def read(self):
        if not self.due():
            raise BlockingIOError(errno.EAGAIN, "nothing")
        _, batch = self.script.pop(0)
        if isinstance(batch, OSError):
            raise batch
        for x in batch:  # the device's own state follows its events
            if x.type == e.EV_ABS:
                self.values[x.code] = x.value
            elif x.type == e.EV_KEY:
                (self.held.add if x.value else self.held.discard)(x.code)
        return iter(batch)

    def close(self):
        self.closed = True


class Plugs:
    """Which pad is plugged in when: [(from_time, pad or None)]; the opener and wait of a PadReader."""

    def __init__(self, clock: Clock, plan):
        self.clock, self.plan, self.opened = clock, plan, []

    def pad_now(self):
        cur = None
        for t, pad in self.plan:
            if t <= self.clock.t:
                cur = pad
        return cur

    def opener(self, path):
        pad = self.pad_now()
        if pad is not None:
            self.opened.append((self.clock.t, pad))
        return pad

    def wait(self, dev, timeout):
        if not dev.due():
            self.clock.t = min(self.clock.t + timeout, max(self.clock.t, dev.next_time()))
        return dev.due()


class FakeNode:
    def __init__(self, clock: Clock):
        self.clock, self.sent = clock, []

    def publish(self, key, msg):
        self.sent.append((self.clock.t, key, msg))
        return msg

    def velocities(self):
        return [(t, msg) for t, k, msg in self.sent if k == m.CMD_VELOCITY.key]


def run_pad(plan, until_s, mapping=None, node=None, clock=None):
    clock = clock or Clock()
    plugs = Plugs(clock, plan(clock) if callable(plan) else plan)
    node = node or FakeNode(clock)
    said = []
    reader = gp.PadReader(None, plugs.opener, plugs.wait, clock.sleep, clock)
    s = gp.drive(Commander(node, clock=clock), reader, mapping or gp.load_mapping(), HEIGHTS, said.append,
                 until=lambda s: clock.t >= until_s)
    return node, said, plugs, s


def walking(t0: float, vy=-32768):
    return [(t0, frame(key(e.BTN_TL, True), axis(e.ABS_Y, -32768), axis(e.ABS_X, vy)))]


def test_the_command_is_repeated_at_20_hz_while_nothing_changes():
    clock = Clock()
    pad = FakePad(clock, walking(0.5))
    node, said, _, _ = run_pad([(0.0, pad)], 3.0, clock=clock)
    vel = node.velocities()
    times = [t for t, _ in vel]
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert max(gaps) <= 1 / 20 + 1e-9  # never quiet for longer than a repeat period: >= 10 Hz with room
    assert len(vel) >= 3.0 * 20
    assert [msg.vx for t, msg in vel if t < 0.5] and all(msg.vx == 0.0 for t, msg in vel if t < 0.5)
    walk = [msg for t, msg in vel if t >= 0.5]
    assert walk[0].vx == 100.0 and walk[0].vy == 24.0 and all(msg.vx == 100.0 for msg in walk)
    assert any("Fake X-Box pad" in x and "BTN_TL" in x for x in said)


def typed(clock, keys: dict[float, str]):
    """A read_key for drive_keys: each key at its time on the fake clock."""

    def read_key(timeout):
        due = [t for t in keys if t <= clock.t + timeout]
        if due:
            clock.t = max(clock.t, min(due))
            return keys.pop(min(due))
        clock.t += timeout
        return None

    return read_key


def test_the_keyboard_teleop_repeats_at_20_hz_too():
    clock = Clock()
    node = FakeNode(clock)
    s = drive_keys(Commander(node, clock=clock), typed(clock, {1.0: "w", 1.01: "w", 2.0: "\x1b"}))
    vel = node.velocities()
    gaps = [b - a for (a, _), (b, _) in zip(vel, vel[1:])]
    assert s.quit and max(gaps) <= 1 / 20 + 1e-9 and len(vel) >= 2.0 * 20
    held = [msg.vx for t, msg in vel if 1.02 < t < 2.0]
    assert len(held) >= 19 and set(held) == {20.0}  # "w" twice, repeated while no key comes
    assert vel[-1][1].vx == 0.0  # Esc stops


def test_an_idle_commander_repeats_its_stop_then_goes_quiet_until_a_key_comes():
    """Left open with nothing asked, a teleop must not keep saying "stand" over the phone page or
    ROS that drives meanwhile: the stop is repeated for QUIET_AFTER_S, then nothing is sent (the
    loop does not spin either) until a key changes the state."""
    clock = Clock()
    node = FakeNode(clock)
    reads, keys = [], typed(clock, {1.0: "w", 1.5: " ", 6.0: "d", 6.5: "\x1b"})

    def read_key(timeout):
        reads.append(timeout)
        return keys(timeout)

    drive_keys(Commander(node, clock=clock), read_key)
    vel = node.velocities()
    assert [t for t, _ in vel if t < 1.0] and max(t for t, _ in vel if t < 1.0) <= QUIET_AFTER_S + 1e-9
    assert [msg.vx for t, msg in vel if 1.0 <= t < 1.5] and all(msg.vx == 10.0 for t, msg in vel if 1.0 <= t < 1.5)
    stops = [t for t, msg in vel if 1.5 <= t < 6.0]
    assert all(msg.vx == 0.0 for t, msg in vel if 1.5 <= t < 6.0)
    assert stops[0] == 1.5 and max(stops) <= 1.5 + QUIET_AFTER_S + 1e-9  # repeated, then quiet
    assert len(stops) >= QUIET_AFTER_S * 20
    assert [msg.vy for t, msg in vel if t >= 6.0][0] == -10.0  # the next key is sent at once
    assert min(reads) >= 0.0 and sum(1 for r in reads if r == 0.0) < 5  # no busy loop while quiet


def test_the_keyboard_estop_key_is_said_three_times_like_the_cli():
    clock = Clock()
    node = FakeNode(clock)
    drive_keys(Commander(node, clock=clock), typed(clock, {1.0: "x", 2.0: "x", 3.0: "\x1b"}))
    estops = [(round(t, 6), k) for t, k, msg in node.sent if k in (m.ESTOP_ENGAGE.key, m.ESTOP_RELEASE.key)]
    on, off = m.ESTOP_ENGAGE.key, m.ESTOP_RELEASE.key
    assert estops == [(1.0, on), (1.05, on), (1.1, on), (2.0, off), (2.05, off), (2.1, off)]


def test_a_commander_refuses_to_repeat_slower_than_10_hz():
    with pytest.raises(ValueError, match="10 Hz"):
        Commander(FakeNode(Clock()), rate_hz=5)


def test_estop_is_said_three_times_per_change_like_the_cli_with_the_button_as_reason():
    clock = Clock()
    pad = FakePad(clock, [(0.2, frame(key(e.BTN_EAST, True))), (0.3, frame(key(e.BTN_EAST, False))),
                          (0.6, frame(key(e.BTN_START, True)))])
    node, _, _, _ = run_pad([(0.0, pad)], 1.0, clock=clock)
    estops = [(round(t, 6), k, msg.reason) for t, k, msg in node.sent if k in (m.ESTOP_ENGAGE.key, m.ESTOP_RELEASE.key)]
    engage, release = (m.ESTOP_ENGAGE.key, "gamepad BTN_EAST"), (m.ESTOP_RELEASE.key, "gamepad BTN_START")
    assert estops == [(0.2, *engage), (0.25, *engage), (0.3, *engage), (0.6, *release), (0.65, *release), (0.7, *release)]


def test_unplugged_stops_waits_and_resumes_only_on_the_deadman():
    clock = Clock()
    gone = OSError(errno.ENODEV, "No such device")
    first = FakePad(clock, walking(0.2) + [(1.0, gone)])
    # plugged back at 2 s with the dead-man already down and the stick forward: must not walk
    second = FakePad(clock, [(2.8, frame(key(e.BTN_TL, False))), (3.0, frame(key(e.BTN_TL, True)))],
                     held=[e.BTN_TL], axes={e.ABS_Y: -32768}, path="/dev/input/event9")
    node, said, plugs, _ = run_pad([(0.0, first), (1.0, None), (2.0, second)], 3.5, clock=clock)
    vel = node.velocities()
    assert all(msg.vx == 100.0 for t, msg in vel if 0.2 <= t < 1.0)
    stop_t = min(t for t, msg in vel if t >= 1.0)
    assert stop_t == 1.0 and all(msg.vx == 0.0 for t, msg in vel if 1.0 <= t < 3.0)  # at once, and until pressed again
    assert [msg.vx for t, msg in vel if t >= 3.0][0] == 100.0
    gaps = [b - a for (a, _), (b, _) in zip(vel, vel[1:]) if b < 1.0 + QUIET_AFTER_S]
    assert max(gaps) <= 1 / 20 + 1e-9  # the stop is repeated while the pad is away, then quiet
    assert not [t for t, _ in vel if 1.0 + QUIET_AFTER_S + 1e-9 < t < 3.0]
    assert first.closed and [p for _, p in plugs.opened] == [first, second]
    assert 2.0 <= plugs.opened[1][0] <= 2.0 + 0.5 + 1e-9  # looked for every 0.5 s
    lost = [x for x in said if "gamepad lost" in x]
    assert len(lost) == 1 and "No such device" in lost[0] and "BTN_TL" in lost[0]


def test_the_reader_waits_for_a_pad_that_is_not_there_yet():
    clock = Clock()
    pad = FakePad(clock, walking(1.5))
    node, said, plugs, _ = run_pad([(0.0, None), (1.2, pad)], 2.0, clock=clock)
    assert any("waiting for a gamepad" in x for x in said)
    assert node.velocities()[-1][1].vx == 100.0 and 1.2 <= plugs.opened[0][0] <= 1.5


# --- the mapping file ---------------------------------------------------------------------------


def test_the_default_mapping_file_is_the_default():
    mp = gp.load_mapping()
    assert mp.sticks["vx"] == gp.Stick(e.ABS_Y, True, 100.0)
    assert [c.name for c in mp.buttons["deadman"]] == ["BTN_TL"]
    assert [(c.code, c.sign) for c in mp.buttons["height_up"]] == [(e.ABS_HAT0Y, -1), (e.BTN_DPAD_UP, 0)]


def test_a_mapping_file_overrides_what_it_names(tmp_path: Path):
    f = tmp_path / "pad.toml"
    f.write_text('deadzone = 0.3\n[sticks]\nvx = { max = 50.0 }\nyaw_rate = { axis = "ABS_Z", invert = false }\n'
                 '[buttons]\ndeadman = ["BTN_TR", "ABS_RZ+"]\nestop = "BTN_MODE"\n[height]\nstep_mm = 5\n')
    mp = gp.load_mapping(f)
    assert mp.source == str(f) and mp.deadzone == 0.3 and mp.height_step_mm == 5.0
    assert mp.sticks["vx"] == gp.Stick(e.ABS_Y, True, 50.0) and mp.sticks["yaw_rate"] == gp.Stick(e.ABS_Z, False, 0.25)
    assert [c.name for c in mp.buttons["stand"]] == ["BTN_SOUTH"]  # not named: the default
    pad = mapper(mapping=mp)
    s = feed(pad, frame(key(e.BTN_TL, True), axis(e.ABS_Y, -32768), axis(e.ABS_Z, 1023)))
    assert s.vx == 0.0  # BTN_TL is no longer the dead-man
    s = feed(pad, frame(key(e.BTN_TR, True)))
    assert (s.vx, s.yaw_rate) == (50.0, 0.25)
    s = feed(pad, frame(key(e.BTN_TR, False), axis(e.ABS_RZ, 1000)))  # the right trigger, pressed far: the dead-man too
    assert s.vx == 50.0
    s = feed(pad, frame(axis(e.ABS_RZ, 300)))
    assert s.vx == 0.0
    assert feed(pad, frame(key(e.BTN_MODE, True))).estop
    assert not feed(pad, frame(key(e.BTN_START, True))).estop
    assert not feed(pad, frame(key(e.BTN_EAST, True))).estop  # no longer the estop


@pytest.mark.parametrize("text, says", [
    ("deadzone = 1.5\n", ["deadzone = 1.5", "from 0 up to"]),
    ("[buttons]\ndeadman = \"BTN_LB\"\n", ["[buttons] deadman = 'BTN_LB'", "allowed:", "BTN_TL", "--gamepad-test"]),
    ("[buttons]\ndeadmann = \"BTN_TL\"\n", ["[buttons] deadmann", "unknown key", "allowed: deadman, stand, crawl, trot"]),
    ("[buttons]\ndeadman = []\n", ["deadman = []", "name a control"]),
    ("[buttons]\nstand = 3\n", ["[buttons] stand = 3", "control name"]),
    ("[sticks]\nvx = { axis = \"ABS_Q\" }\n", ["[sticks] vx.axis = 'ABS_Q'", "not an evdev axis", "ABS_X"]),
    ("[sticks]\nvx = { max = -5 }\n", ["[sticks] vx.max = -5", ">= 0"]),
    ("[sticks]\nvx = { invert = \"yes\" }\n", ["vx.invert", "true or false"]),
    ("[sticks]\nvz = { max = 5 }\n", ["[sticks] vz", "allowed: vx, vy, yaw_rate"]),
    ("[stick]\nvx = 3\n", ["stick", "allowed: deadzone, sticks, buttons, height"]),
    ("[height]\nstep_mm = 0\n", ["[height] step_mm = 0", "> 0"]),
    ("[buttons\n", ["not valid TOML", "line 1"]),
])
def test_a_bad_mapping_file_is_refused_with_the_file_the_key_and_what_is_allowed(tmp_path, text, says):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(gp.MappingError) as err:
        gp.load_mapping(f)
    msg = str(err.value)
    assert msg.startswith(f"{f}: ") and all(x in msg for x in says), msg


def test_a_bad_mapping_file_moves_nothing(tmp_path, monkeypatch, capsys):
    """quadarm teleop --gamepad --mapping BAD: an error, exit 2, before any pad or bus is opened."""
    from quadarm import cli
    from quadarm.cli import common

    def no(*a, **k):
        raise AssertionError("opened with a bad mapping")

    monkeypatch.setattr(common, "open_session", no)  # what bus_session opens
    monkeypatch.setattr(gp, "PadReader", no)
    f = tmp_path / "bad.toml"
    f.write_text("[buttons]\nestop = \"BTN_BIG_RED\"\n")
    assert cli.main(["teleop", "--gamepad", "--mapping", str(f)]) == 2
    err = capsys.readouterr().err
    assert f"quadarm: error: {f}: [buttons] estop = 'BTN_BIG_RED'" in err
    assert cli.main(["teleop", "--gamepad", "--mapping", str(tmp_path / "missing.toml")]) == 2
    assert "cannot read the gamepad mapping" in capsys.readouterr().err


def test_a_pad_without_the_mapped_axes_or_deadman_is_refused_and_missing_extras_are_warnings():
    clock = Clock()
    mp = gp.load_mapping()
    no_right_stick = FakePad(clock, [], ranges={e.ABS_X: (0, 255), e.ABS_Y: (0, 255), e.ABS_HAT0X: (-1, 1), e.ABS_HAT0Y: (-1, 1)})
    with pytest.raises(gp.MappingError, match=r"\[sticks\] yaw_rate.axis = 'ABS_RX': the pad 'Fake X-Box pad' has no such axis; it has ABS_X, ABS_Y"):
        gp.check_pad(mp, no_right_stick)
    with pytest.raises(gp.MappingError, match="deadman"):
        gp.check_pad(mp, FakePad(clock, [], keys=[e.BTN_SOUTH]))
    warns = gp.check_pad(mp, FakePad(clock, [], keys=[e.BTN_TL, e.BTN_SOUTH]))
    assert [w.split(" ")[0] for w in warns] == ["estop", "release"]  # the d-pad is a hat here: height and gaits are there


def test_what_counts_as_a_gamepad():
    pad = FakePad(Clock(), []).capabilities()
    touchpad = {e.EV_KEY: [e.BTN_TOUCH, e.BTN_LEFT], e.EV_ABS: [(e.ABS_X, evdev.AbsInfo(0, 0, 1000, 0, 0, 0)), (e.ABS_Y, evdev.AbsInfo(0, 0, 1000, 0, 0, 0))]}
    motion = {e.EV_ABS: [(c, evdev.AbsInfo(0, -32768, 32767, 0, 0, 0)) for c in (e.ABS_X, e.ABS_Y, e.ABS_Z)]}
    joystick = {e.EV_KEY: [e.BTN_TRIGGER, e.BTN_THUMB], e.EV_ABS: [e.ABS_X, e.ABS_Y]}
    assert gp.is_gamepad(pad) and gp.is_gamepad(joystick)
    assert not gp.is_gamepad(touchpad) and not gp.is_gamepad(motion)


def test_gamepad_test_prints_codes_values_and_what_they_do(capsys):
    clock = Clock()
    pad = FakePad(clock, [(0.1, frame(key(e.BTN_TL, True), axis(e.ABS_Y, -32768))),
                          (0.2, frame(axis(e.ABS_Y, -32700))),  # moved by less than 0.05: not printed
                          (0.3, frame(axis(e.ABS_HAT0Y, -1))), (0.4, OSError(errno.ENODEV, "No such device"))])
    plugs = Plugs(clock, [(0.0, pad), (0.4, None)])
    reader = gp.PadReader(None, plugs.opener, plugs.wait, clock.sleep, clock)
    import io

    out = io.StringIO()
    gp.show(reader, gp.load_mapping(), out, until=lambda: clock.t >= 1.0)
    lines = out.getvalue().splitlines()
    assert lines[1].startswith("/dev/input/event7  'Fake X-Box pad'  axes ABS_X[-32768..32767]")
    body = lines[2:]
    assert body[0].split() == ["BTN_TL", "pressed", "deadman"]
    assert body[1].split() == ["ABS_Y", "-32768", "-1.00", "vx"]
    assert body[2].split() == ["ABS_HAT0Y", "-1", "-1.00", "height_up"]
    assert "gamepad lost" in body[3] and len(body) == 4


def test_the_gamepad_commands_the_locked_bus_as_teleop(tmp_path):
    """--secure DIR --identity teleop: the gamepad's commands and estop get through the
    router's access list (a recorder on the locked bus sees them)."""
    from core.bus import Node
    from tests.conftest import _free_port
    from tests.test_bus import wait_until
    from tests.test_secure import Procs, Sessions, ident, quadarm, watch

    prof = tmp_path / "prof"
    quadarm("secure", "init", str(prof), "--endpoint", f"tls/127.0.0.1:{_free_port()}")
    procs, sessions = Procs(tmp_path), Sessions()
    try:
        procs.start("router", "router", "--secure", str(prof))
        assert procs.wait_log("router", "router listening", 20), procs.log("router")
        _, rec = watch(sessions, ident(prof, "recorder"))
        node = Node(sessions.open(ident(prof, "teleop"), 5), "teleop")
        try:
            def probe():
                node.publish(m.CMD_VELOCITY.key, m.VelocityCommand(vx=0.0))
                return rec.msgs(m.CMD_VELOCITY.key)

            assert wait_until(probe, 10, 0.1), "teleop's commands do not reach the recorder"
            clock = Clock()
            pad = FakePad(clock, walking(0.2) + [(0.5, frame(key(e.BTN_EAST, True)))])
            run_pad([(0.0, pad)], 1.0, node=node, clock=clock)
            assert wait_until(lambda: any(c.vx == 100.0 for c in rec.msgs(m.CMD_VELOCITY.key)), 10)
            assert wait_until(lambda: len(rec.msgs(m.ESTOP_ENGAGE.key)) == 3 and not rec.msgs(m.ESTOP_RELEASE.key), 10)  # said three times
        finally:
            node.close()
    finally:
        sessions.close()
        assert all(rc is not None for rc in procs.stop().values())
