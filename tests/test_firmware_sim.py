"""The real leg firmware (firmware/quadarm_leg) in the simulator (firmware/sim/harness.c), spoken
to over the harness's pseudo-terminal in raw protocol frames (firmware/PROTOCOL.md).

Every timing check uses the simulated time the harness writes (t_ms of pulse and rx_frame lines),
never the wall clock: the harness paces simulated time to the wall clock, so the firmware's
500 ms silence takes half a second here too, but the checks do not depend on it. The frames
are made with bridge/protocol.py's raw encoder (so that also frames the bridge would refuse to
send can be sent), and the limits are those the bridge derives from the robot description.
"""

from __future__ import annotations

import dataclasses
import json
import math
import random
import signal
import struct
import subprocess
import time
from pathlib import Path

import pytest
import serial

from bridge import protocol as proto
from bridge.serial_link import LinkSettings, leg_configure
from bridge.sim import ELF, HARNESS, SimLeg, build
from gait.robot import Robot
from tests.test_bus import wait_until

# the harness paces simulated time to the wall clock and these tests measure in it: under make test
# (pytest-xdist) each runs while no other test does (tests/conftest.py)
pytestmark = pytest.mark.alone

REPO = Path(__file__).resolve().parents[1]
FIRMWARE = REPO / "firmware"
BUILD = FIRMWARE / "build"

# the robot description the firmware's compiled-in defaults come from: each servo's pulse range
# (firmware/gen_config.py) and the slew rate the bridge also configures
ROBOT = Robot.load()
JOINTS = ROBOT.legs["fl"].servos.joints
PINS = [j.pin for j in JOINTS]
MIN_US = [math.ceil(j.pulse_min_us) for j in JOINTS]
MAX_US = [math.floor(j.pulse_max_us) for j in JOINTS]
SLEW_US_S = list(leg_configure(ROBOT.legs["fl"], LinkSettings.from_spec(ROBOT.spec)).slew_us_s)
FRAME_MS = 20.0
TOL_US = 5.0  # the tolerance; with the UART idle the widths are exact to a CPU cycle
RAM_BUDGET = 640  # bytes of RAM, variables and the deepest stack (issue 20; 512 before the IMU driver)

HELLO, PING, SET_PULSES, RELAX, CONFIGURE, SET_BAUD, STATUS_REQ = (c.TYPE for c in (
    proto.Hello, proto.Ping, proto.SetPulses, proto.Relax, proto.Configure, proto.SetBaud, proto.StatusReq))
HELLO_REPLY, PONG, STATUS = proto.HelloReply.TYPE, proto.Pong.TYPE, proto.Status.TYPE
F = proto.Flags
DRIVING, CONFIGURED, HOLD, RELAXED, WATCHDOG_RESET, SLEWING = (
    F.DRIVING, F.CONFIGURED, F.HOLD, F.RELAXED, F.WATCHDOG_RESET, F.SLEWING)
OUT_OF_LIMITS, BAD_CONFIG, BAD_BAUD = proto.LastError.OUT_OF_LIMITS, proto.LastError.BAD_CONFIG, proto.LastError.BAD_BAUD


# --- raw frames: bridge/protocol.py's codec, with room for frames the bridge would not send -------


def encode(type_: int, seq: int, payload: bytes = b"", crc_xor: int = 0) -> bytes:
    body = proto.HEADER.pack(type_, seq) + payload
    return proto.encode_raw(type_, seq, payload, crc=proto.crc16(body) ^ crc_xor)


def classify(wire: bytes) -> str | None:
    """What the firmware must do with the bytes before one 0x00: None (a lone 0x00: nothing),
    "ok", "crc" or "frame" (the counter it lands in), in PROTOCOL.md's order of checks."""
    if not wire:
        return None
    try:
        frame = proto.decode_frame(wire)
    except proto.FrameError as e:
        return e.reason
    return "frame" if frame.type >= HELLO_REPLY else "ok"  # a reply type is no command for the firmware


def pulses_payload(us) -> bytes:
    return struct.pack("<3H", *(int(u) for u in us))  # raw: also the widths the bridge refuses to send


def configure_payload(min_us=MIN_US, max_us=MAX_US, slew=(6667, 6667, 6667), hold_ms=500, relax_ms=2000) -> bytes:
    return struct.pack("<11H", *min_us, *max_us, *slew, hold_ms, relax_ms)


# --- the simulator -----------------------------------------------------------------------------


class Sim(SimLeg):
    """One harness process with the firmware (bridge/sim.py's SimLeg, which reads its JSON lines)
    and a pyserial port on its pty for raw frames."""

    def __init__(self, tmp_path: Path, *args: str, elf: Path = ELF):
        super().__init__(args, elf=elf)
        self.rx_events = "--no-rx-events" not in args
        self.start()
        self.port = serial.Serial(self.pty, 115200, timeout=2)
        self.seq = 0

    def sync(self):
        """The first bytes after start can be lost: ping until a pong comes back."""
        self.port.timeout = 0.2
        for _ in range(20):
            seq = self.send(PING, lead=b"\0")
            try:
                if self.recv() == (PONG, seq, self.last_payload):
                    break
            except AssertionError:
                self.port.reset_input_buffer()
        else:
            raise AssertionError("the firmware never answered a PING")
        self.port.timeout = 2

    def send(self, type_: int, payload: bytes = b"", lead: bytes = b"", crc_xor: int = 0) -> int:
        self.seq = (self.seq + 1) & 0xFFFF
        self.port.write(lead + encode(type_, self.seq, payload, crc_xor))
        return self.seq

    def recv(self) -> tuple[int, int, bytes]:
        wire = self.port.read_until(b"\0")
        assert wire.endswith(b"\0"), f"no reply within {self.port.timeout} s (got {wire.hex()})"
        try:
            frame = proto.decode_frame(wire[:-1])
        except proto.FrameError as e:
            raise AssertionError(f"a reply that is no good frame ({e}): {wire.hex()}") from None
        self.last_payload = frame.payload
        return frame.type, frame.seq, frame.payload

    def request(self, type_: int, payload: bytes = b"") -> tuple[int, bytes]:
        """Send a frame and take its reply; with the harness's rx_frame lines on, return once the
        line of the frame's delimiter has been read too. The reply comes on the pty, the line on
        the harness's stdout: the reply can be read first, and a line read right after it would
        then be the frame before's."""
        n = len(self.events("rx_frame"))
        seq = self.send(type_, payload)
        rtype, rseq, rpayload = self.recv()
        assert rseq == seq, f"the reply to seq {seq} carries seq {rseq}"
        if self.rx_events:
            assert self.wait_for(lambda: len(self.events("rx_frame")) > n, 2.0), \
                f"the firmware answered seq {seq}, but the harness said no rx_frame for it within 2 s"
        return rtype, rpayload

    def status(self, type_: int = STATUS_REQ, payload: bytes = b"") -> dict:
        rtype, p = self.request(type_, payload)
        assert rtype == STATUS, f"type {type_:#x} was answered with {rtype:#x}, not STATUS"
        return parse_status(p)

    def seen(self) -> list[dict]:
        """Every line the harness has written so far."""
        with self._cv:
            return list(self.lines)

    def pulses(self, pin: int, after_ms: float = -1.0) -> list[tuple[float, float]]:
        return [(t, w) for t, w in super().pulses(pin, after_ms) if t > after_ms]

    def last_rx_frame_ms(self) -> float:
        return self.events("rx_frame")[-1]["t_ms"]

    def wait_pulses(self, n: int, after_ms: float = -1.0, timeout: float = 5.0):
        ok = wait_until(lambda: all(len(self.pulses(p, after_ms)) >= n for p in PINS), timeout)
        assert ok, f"fewer than {n} pulses on each of the pins {PINS} after t = {after_ms} ms"

    def close(self) -> int:
        """SIGTERM, then the exit code; what the harness said on stderr is kept in ``stderr``."""
        self.port.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=5)
        if not self.proc.stderr.closed:  # (a test may close it before the fixture does)
            self.stderr = self.proc.stderr.read()
        return self.stop()


def parse_status(payload: bytes) -> dict:
    st = dataclasses.asdict(proto.Status.unpack(payload))
    return {**st, "pulse_us": list(st["pulse_us"])}


@pytest.fixture(scope="module")
def built():
    build(("firmware", "harness"))  # one make at a time (test workers run in parallel)


@pytest.fixture
def sim(built, tmp_path):
    s = Sim(tmp_path)
    s.sync()
    yield s
    rc = s.close()
    assert rc == 0, f"the harness exited with {rc} on SIGTERM: {s.stderr}"


def drive(sim: Sim, us) -> float:
    """Command pulses, check they are accepted, and return the simulated time they arrived."""
    st = sim.status(SET_PULSES, pulses_payload(us))
    assert st["last_error"] == 0, f"SET_PULSES {us} was refused: {st}"
    return sim.last_rx_frame_ms()


# --- tests -------------------------------------------------------------------------------------


def test_hello_names_the_pins_of_the_robot_description_and_ping_tells_simulated_uptime(sim):
    rtype, p = sim.request(HELLO)
    assert rtype == HELLO_REPLY
    protocol, _major, _minor, _patch, n_servos, *pins, mhz = p
    assert (protocol, n_servos, pins, mhz) == (proto.PROTOCOL_VERSION, 3, PINS, 16)
    rtype, p = sim.request(PING)
    assert rtype == PONG
    uptime_ms = struct.unpack("<I", p)[0]
    assert abs(uptime_ms - sim.last_rx_frame_ms()) <= 5, "uptime_ms is not the MCU's simulated time"
    st = sim.status()
    assert st["flags"] & (DRIVING | WATCHDOG_RESET | CONFIGURED) == 0, st


def test_no_pulse_before_the_first_command_then_commanded_angles_give_exact_widths(sim, robot):
    time.sleep(0.3)
    st = sim.status()
    assert st["pulse_us"] == [0, 0, 0] and not st["flags"] & DRIVING, st
    assert not [d for d in sim.seen() if "pulse_us" in d], "a pulse before the first SET_PULSES"

    servos = robot.legs["fl"].servos
    q = [math.radians(30.0), math.radians(-20.0), math.radians(45.0)]
    want = [round(u) for u in servos.pulse_us(servos.servo_deg(q)).tolist()]
    t_cmd = drive(sim, want)
    sim.wait_pulses(5, t_cmd)
    for pin, us in zip(PINS, want):
        got = sim.pulses(pin, t_cmd)
        # the first command is driven at once: no slew from anywhere (as with the Servo library)
        assert all(abs(w - us) <= TOL_US for _, w in got), f"pin {pin}: widths {got[:5]} for {us} us"
        rises = [t for t, _ in got]
        assert all(abs(b - a - FRAME_MS) < 0.01 for a, b in zip(rises, rises[1:])), f"pin {pin}: not a 20 ms frame: {rises}"
        assert got[0][0] - t_cmd <= FRAME_MS + 13, f"pin {pin}: the first pulse came {got[0][0] - t_cmd:.1f} ms after the command"
    st = sim.status()
    assert st["pulse_us"] == want and st["flags"] & DRIVING and not st["flags"] & SLEWING, st


def test_the_firmware_refuses_commands_outside_its_own_limits_and_keeps_the_last_pulses(sim):
    t0 = drive(sim, [1500, 1500, 1500])
    refused = [[MAX_US[0] + 1, 1500, 1500], [1500, MIN_US[1] - 1, 1500], [1500, 1500, 65535], [0, 0, 0]]
    for n, us in enumerate(refused, 1):
        st = sim.status(SET_PULSES, pulses_payload(us))
        assert (st["last_error"], st["rejected"]) == (OUT_OF_LIMITS, n), f"{us}: {st}"
    st = sim.status(CONFIGURE, configure_payload(min_us=[1000] * 3, max_us=[2000] * 3))
    assert st["last_error"] == 0 and st["flags"] & CONFIGURED, st
    assert sim.status(SET_PULSES, pulses_payload([2100, 1500, 1500]))["last_error"] == OUT_OF_LIMITS
    bad_configs = [dict(min_us=[2100, 1000, 1000]), dict(min_us=[399, 1000, 1000]), dict(max_us=[2000, 2000, 2601]),
                   dict(slew=(6667, 0, 6667)), dict(hold_ms=600, relax_ms=500), dict(hold_ms=0)]
    for kw in bad_configs:
        st = sim.status(CONFIGURE, configure_payload(**{"min_us": [1000] * 3, "max_us": [2000] * 3, **kw}))
        assert st["last_error"] == BAD_CONFIG, f"CONFIGURE {kw} was not refused: {st}"
    # the refused configurations changed nothing: 2000 us is still the top
    assert sim.status(SET_PULSES, pulses_payload([2001, 1500, 1500]))["last_error"] == OUT_OF_LIMITS
    t1 = sim.last_rx_frame_ms()
    time.sleep(0.1)
    sim.wait_pulses(3, t1)
    for pin in PINS:
        off = [(t, w) for t, w in sim.pulses(pin, t0) if abs(w - 1500) > TOL_US]
        assert not off, f"pin {pin} moved on a refused command: {off}"
    st = sim.status()
    assert st["rejected"] == len(refused) + 2 + len(bad_configs) and st["crc_errors"] == st["frame_errors"] == 0, st


def test_bad_crc_and_garbage_floods_are_survived_counted_and_change_nothing(sim):
    want = [1200, 1600, 2000]
    t0 = drive(sim, want)
    n_bad_crc = 250
    sim.port.write(b"".join(encode(SET_PULSES, 100 + i, pulses_payload([2400] * 3), crc_xor=0x5A5A) for i in range(n_bad_crc)))
    st = sim.status()  # no reply to any of them: this reply is the one to STATUS_REQ
    assert (st["crc_errors"], st["frame_errors"], st["rx_overruns"]) == (n_bad_crc, 0, 0), st

    rng = random.Random(7)
    garbage, expect = bytearray(), {"crc": 0, "frame": 0}
    while len(garbage) < 3000:
        seg = bytes(rng.randrange(1, 256) for _ in range(rng.choice([0, 1, 4, 9, 13, 20, 31, 32, 33, 60])))
        kind = classify(seg)
        if kind == "ok":
            continue
        if kind:
            expect[kind] += 1
        garbage += seg + b"\0"
    sim.port.write(bytes(garbage))
    st = sim.status()
    assert st["crc_errors"] == n_bad_crc + expect["crc"] and st["frame_errors"] == expect["frame"], (st, expect)
    assert st["rx_overruns"] == 0 and st["pulse_us"] == want and st["last_error"] == 0, st
    t1 = sim.last_rx_frame_ms()
    for pin, us in zip(PINS, want):
        got = sim.pulses(pin, t0)
        assert got and got[-1][0] > t1 - 2 * FRAME_MS, f"pin {pin}: pulses stopped during the flood"
        assert all(abs(w - us) <= TOL_US for _, w in got), f"pin {pin}: {[w for _, w in got if abs(w - us) > TOL_US]} during the floods"


def test_silence_holds_then_relaxes_and_the_next_command_resumes_from_the_held_widths(sim):
    slow = 200  # us/s on t1, so that it is still moving when the silence begins
    assert sim.status(CONFIGURE, configure_payload(slew=(slow, 6667, 6667), hold_ms=500, relax_ms=2000))["last_error"] == 0
    sim.wait_pulses(1, drive(sim, [1500, 1500, 1500]))  # driven, so that the next command slews
    t0 = drive(sim, [2500, 1500, 1500])
    pin = PINS[0]
    assert wait_until(lambda: [d for d in sim.seen() if d.get("event") == "stopped"], 4.0), "the pulses never stopped"
    time.sleep(0.1)
    got = sim.pulses(pin, t0)
    # a change of plan reaches the pulses at the next frame planned after it: up to 24 ms later
    late = 2 * FRAME_MS
    moving = [w for t, w in got if t < t0 + 500 - FRAME_MS]
    held = [w for t, w in got if t > t0 + 500 + late]
    # (+ 0.25 us: an edge measured a few CPU cycles early or late, as the held 1499.875 us seen once)
    assert all(0 < b - a <= slow * FRAME_MS / 1000 + 0.25 for a, b in zip(moving, moving[1:])), f"not slewing at {slow} us/s: {moving}"
    assert held and max(held) - min(held) < 0.1, f"t1 moved during HOLD: {sorted(set(held))}"
    assert abs(held[0] - (1500 + slow * 0.5)) <= 2 * slow * FRAME_MS / 1000, f"held at {held[0]} us, not where 500 ms of slewing got"
    last = max(t for t, _ in got)
    assert t0 + 2000 - FRAME_MS <= last <= t0 + 2000 + late, f"the last pulse at {last - t0:.1f} ms of silence, not 2000"
    for p in PINS:
        assert not sim.pulses(p, t0 + 2000 + late), f"pin {p} pulsed after the relax"
    st = sim.status()  # this frame ends the silence: its reply says so, the next one does not
    assert st["flags"] & (HOLD | RELAXED) == HOLD | RELAXED and not st["flags"] & DRIVING and st["pulse_us"] == [0, 0, 0], st
    assert sim.status()["flags"] & (HOLD | RELAXED) == RELAXED
    t2 = drive(sim, [1500, 1500, 1500])
    sim.wait_pulses(2, t2)
    first = sim.pulses(pin, t2)[0][1]
    assert abs(first - held[0]) <= slow * FRAME_MS / 1000 + 0.1, f"resumed at {first} us, not from the held {held[0]} us"


def test_a_configure_that_excludes_the_held_width_moves_that_servo_inside_and_holds_the_others(sim):
    t0 = drive(sim, [2400, 1500, 1500])  # the first command: driven at once
    sim.wait_pulses(1, t0)
    time.sleep(0.7)  # 500 ms of silence: HOLD
    assert sim.status()["flags"] & HOLD
    st = sim.status(CONFIGURE, configure_payload(min_us=[1000] * 3, max_us=[2000] * 3))
    assert st["last_error"] == 0, st
    t1 = sim.last_rx_frame_ms()
    assert wait_until(lambda: any(abs(w - 2000) < 0.1 for _, w in sim.pulses(PINS[0], t1)), 2.0), \
        f"t1 stayed outside the new limits: {sorted(set(w for _, w in sim.pulses(PINS[0], t1)))}"
    time.sleep(0.1)
    got = [w for t, w in sim.pulses(PINS[0], t1 + 2 * FRAME_MS)]
    step = SLEW_US_S[0] * FRAME_MS / 1000
    assert all(0 <= a - b <= step + 0.1 for a, b in zip(got, got[1:])) and got[-1] == 2000, got  # at the slew rate
    for pin in PINS[1:]:  # inside the new limits: still held
        assert all(abs(w - 1500) <= TOL_US for _, w in sim.pulses(pin, t0)), pin


def test_slew_rate_of_the_robot_description_is_respected(sim):
    t0 = drive(sim, [MIN_US[0], 1500, 1500])
    sim.wait_pulses(1, t0)
    t1 = drive(sim, [MAX_US[0], 1500, 1500])
    assert sim.status()["flags"] & SLEWING
    assert wait_until(lambda: any(w >= MAX_US[0] - 0.01 for _, w in sim.pulses(PINS[0], t1)), 3.0), "t1 never got there"
    got = [(t, w) for t, w in sim.pulses(PINS[0], t0)]
    step = SLEW_US_S[0] * FRAME_MS / 1000
    assert all(b - a <= step + 0.1 for (_, a), (_, b) in zip(got, got[1:])), f"faster than {SLEW_US_S[0]:.0f} us/s"
    t_start = next(t for t, w in got if w > MIN_US[0] + 0.01)
    t_end = next(t for t, w in got if w >= MAX_US[0] - 0.01)
    need_ms = (MAX_US[0] - MIN_US[0]) / SLEW_US_S[0] * 1000
    assert need_ms - FRAME_MS <= t_end - t_start <= need_ms + 2 * FRAME_MS, f"{t_end - t_start:.0f} ms for {need_ms:.0f} ms of travel"


def test_a_1000_command_flood_at_1_mbaud_loses_nothing(sim):
    assert sim.status(SET_BAUD, struct.pack("<I", 9600))["last_error"] == BAD_BAUD
    sim.status()
    before = sim.events("rx_frame")[-1]
    assert sim.status(SET_BAUD, struct.pack("<I", 1_000_000))["last_error"] == 0  # answered at the old rate
    sim.status()
    after = sim.events("rx_frame")[-1]
    # the same 6-byte STATUS_REQ frame: at 1 Mbaud a byte takes 10 us on the line instead of 85 us
    assert after["t_ms"] - after["t_in_ms"] < 0.35 < before["t_ms"] - before["t_in_ms"], (before, after)

    rng = random.Random(3)
    commands = [[rng.randrange(MIN_US[k], MAX_US[k] + 1) for k in range(3)] for _ in range(1000)]
    window, sent, answered = 4, {}, 0
    for us in commands:
        sent[sim.send(SET_PULSES, pulses_payload(us))] = us
        while len(sent) >= window:
            rtype, rseq, p = sim.recv()
            assert rtype == STATUS and rseq == min(sent), f"reply {rtype:#x} seq {rseq}, waiting for {min(sent)}"
            assert parse_status(p)["last_error"] == 0
            del sent[rseq]
            answered += 1
    while sent:
        rtype, rseq, _ = sim.recv()
        del sent[rseq]
        answered += 1
    st = sim.status()
    # rejected: the 9600 baud above
    assert answered == 1000 and (st["crc_errors"], st["frame_errors"], st["rx_overruns"], st["rejected"]) == (0, 0, 0, 1), st
    t_last = sim.last_rx_frame_ms()
    assert wait_until(lambda: all(any(abs(w - commands[-1][k]) < 0.1 for _, w in sim.pulses(p, t_last)) for k, p in enumerate(PINS)), 3.0), \
        "the pulses never reached the last command"
    # RAM <= 640 B (issue 20's budget) counts the stack too: the deepest it went (the harness watches SP at every step), here under a flood
    assert sim.close() == 0, sim.stderr
    stack = next(d["stack_bytes"] for d in sim.seen() if d.get("event") == "exit")
    sizes = subprocess.run(["avr-size", "-A", str(ELF)], capture_output=True, text=True, check=True).stdout.split()
    static = sum(int(sizes[sizes.index(sec) + 1]) for sec in (".data", ".bss", ".noinit") if sec in sizes)
    assert 0 < stack and static + stack <= RAM_BUDGET, f"{static} B of variables + {stack} B of stack"


def test_a_host_that_does_not_wait_loses_whole_frames_and_each_is_counted(sim):
    n = 60  # 60 commands at once: their replies take twice as long to send as the commands to arrive
    sim.port.write(b"".join(encode(SET_PULSES, 1000 + i, pulses_payload([1500, 1500, 1500])) for i in range(n)))
    sim.port.timeout = 0.5
    replies = []
    while True:
        wire = sim.port.read_until(b"\0")
        if not wire:
            break
        replies.append(wire)
    sim.port.timeout = 2
    st = sim.status()
    assert st["rx_overruns"] > 0, "no overrun: the test did not flood"
    assert len(replies) + st["rx_overruns"] == n and st["crc_errors"] == st["frame_errors"] == 0, (len(replies), st)


def test_the_harness_exits_non_zero_with_a_message_when_the_firmware_stops(built):
    r = subprocess.run([str(HARNESS), "--fast", str(BUILD / "stop.elf")], capture_output=True, text=True, timeout=10)
    assert r.returncode != 0 and "the firmware stopped" in r.stderr, (r.returncode, r.stderr)
    assert json.loads(r.stdout.splitlines()[0])["pty"].startswith("/dev/pts/")


def test_the_harness_refuses_a_missing_elf_and_a_bad_pin_clearly(built, tmp_path):
    r = subprocess.run([str(HARNESS), str(tmp_path / "nothing.elf")], capture_output=True, text=True, timeout=10)
    assert r.returncode == 2 and "cannot read the firmware ELF" in r.stderr, r.stderr
    r = subprocess.run([str(HARNESS), "--pins", "5,42", str(ELF)], capture_output=True, text=True, timeout=10)
    assert r.returncode == 2 and "42 is not an Arduino Uno pin" in r.stderr, r.stderr


def test_changes_only_writes_changes_and_heartbeats_and_cpu_load_lines_count_interrupt_cycles(built, tmp_path):
    s = Sim(tmp_path, "--changes-only", "--heartbeat-ms", "200", "--cpu-load")
    try:
        s.sync()
        t0 = drive(s, [1500, 1500, 1500])
        s.wait_pulses(1, t0)
        t1 = drive(s, [1600, 1500, 1500])  # 100 us: less than one frame of slew at 6667 us/s
        assert wait_until(lambda: any(abs(w - 1600) < 0.1 for _, w in s.pulses(PINS[0], t1)), 2.0)
        time.sleep(0.5)
        end = s.seen()[-1]["t_ms"]
        assert end - t1 > 400, "the harness did not run on"
        # pin 6 never changed: its first pulse and one line per 200 ms since
        beats = [t for t, _ in s.pulses(PINS[1], t0)]
        assert abs(len(beats) - (1 + (beats[-1] - beats[0]) // 200)) <= 1 and len(beats) >= 3, beats
        assert all(190 <= b - a <= 210 for a, b in zip(beats, beats[1:])), beats
        cpu = [d for d in s.seen() if d.get("event") == "cpu"]
        assert len(cpu) >= 20 and all(abs(d["window_ms"] - FRAME_MS) < 0.1 for d in cpu[1:]), cpu[:3]
        # the pulse routine alone runs six times a frame: some cycles, and far from all of them
        assert all(0 < d["isr_cycles"] and d["load"] < 0.2 for d in cpu), max(d["load"] for d in cpu)
    finally:
        assert s.close() == 0, s.stderr


def test_a_hung_mcu_is_reset_by_the_watchdog_and_says_so_without_driving_again(built, tmp_path):
    hang_ms = 600.0  # late in a frame: no pulse is high when it hangs
    s = Sim(tmp_path, "--hang-at-ms", str(hang_ms))
    try:
        s.sync()
        t0 = drive(s, [1300, 1500, 1700])
        assert wait_until(lambda: any(d.get("event") == "reset" for d in s.seen()), 3.0), "the watchdog never reset the MCU"
        reset_ms = next(d["t_ms"] for d in s.seen() if d.get("event") == "reset")
        assert 100 <= reset_ms - hang_ms <= 160, f"reset {reset_ms - hang_ms:.1f} ms after the hang, not about 120"
        assert all(t < hang_ms for p in PINS for t, _ in s.pulses(p, t0)), "pulses while hung or after the reset"
        s.sync()
        st = s.status()
        assert st["flags"] & WATCHDOG_RESET and not st["flags"] & DRIVING and st["pulse_us"] == [0, 0, 0], st
        assert st["uptime_ms"] < 1000, st  # counted from the new reset
        t1 = drive(s, [1400, 1500, 1500])
        s.wait_pulses(1, t1)
        assert abs(s.pulses(PINS[0], t1)[0][1] - 1400) <= TOL_US, "after a reset the first command is driven at once"
    finally:
        assert s.close() == 0, s.stderr


def test_the_error_counters_saturate_at_65535(built, tmp_path):
    s = Sim(tmp_path, "--fast", "--no-rx-events")  # 65,600 frames: only the counter matters, not the clock
    try:
        s.sync()
        assert s.status(SET_BAUD, struct.pack("<I", 1_000_000))["last_error"] == 0
        s.status()
        bad = encode(PING, 7, crc_xor=1)
        n = 65_600
        for _ in range(n // 1600):
            s.port.write(bad * 1600)
        st = s.status()
        assert (st["crc_errors"], st["frame_errors"], st["rx_overruns"]) == (65535, 0, 0), st
    finally:
        assert s.close() == 0, s.stderr
