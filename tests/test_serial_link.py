"""The serial backend (bridge/serial_link.py) against a stand-in leg on socket:// (tests/fake_leg.py)
and pyserial's loop://: handshake and configuration derived from the description, commands that
never block, timeouts, refusals with the reason, and a lost connection that comes back by itself."""

from __future__ import annotations

import logging
import random
import threading
import time

import numpy as np
import pytest
import serial

from bridge import protocol as p
from bridge.serial_link import LinkError, LinkSettings, SerialLink, leg_configure
from tests.fake_leg import FakeLeg
from tests.test_bus import sessions, wait_until  # noqa: F401 (fixture)

FAST = LinkSettings(reply_timeout_s=0.05, reconnect_s=0.05)


@pytest.fixture
def leg():
    f = FakeLeg()
    yield f
    f.close()


def _link(url, robot, events=None, **kw):
    ev = events if events is not None else []
    return SerialLink.for_leg(url, robot, "fl", settings=kw.pop("settings", FAST),
                              on_event=lambda kind, msg, level="info": ev.append((kind, msg)), **kw).start()


def test_handshake_configures_from_the_description_before_any_command(leg, robot):
    link = _link(leg.url, robot)
    try:
        link.command([1500, 1600, 1400], 7)  # before the handshake: waits for it
        assert link.wait_connected(5)
        assert wait_until(lambda: link.acked_seq == 7, 5)
        types = [f.type for f in leg.received]
        assert types[:3] == [p.Hello.TYPE, p.Configure.TYPE, p.SetPulses.TYPE]
        k = robot.legs["fl"]
        assert leg.configs == [leg_configure(k, FAST)]
        # the description's numbers: 500..2500 us, 600 deg/s * 2000 us / 180 deg, hold/relax of [bridge]
        assert leg.configs[0] == p.Configure((500,) * 3, (2500,) * 3, (6667,) * 3, 500, 2000)
        assert leg.pulses == (1500, 1600, 1400)
        assert np.array_equal(link.driven(), [1500, 1600, 1400])
        t = link.telemetry()
        assert t["connected"] and t["rtt_ms"] > 0 and "CONFIGURED" in t["flags"] and "DRIVING" in t["flags"]
    finally:
        link.close()


def test_commands_never_block_and_the_newest_wins(leg, robot):
    gate = threading.Event()  # set: the line takes bytes; clear: the writer hangs in write()
    gate.set()

    def gated_port(url, **kw):
        port = serial.serial_for_url(url, **kw)
        write = port.write
        port.write = lambda data: (gate.wait(), write(data))[1]
        return port

    link = _link(leg.url, robot, open_port=gated_port)
    try:
        assert link.wait_connected(5)
        gate.clear()
        link.command([1000, 1500, 1500], 0)
        assert wait_until(lambda: link._inflight or link._latest is None, 5)  # the writer took it and hangs
        caller = threading.Thread(target=lambda: [link.command([1000 + i % 1000, 1500, 1500], i) for i in range(1, 2000)])
        caller.start()
        caller.join(timeout=10)  # (a command that waited for the line would wait here for ever)
        assert not caller.is_alive(), "command() waited for a line that takes no bytes"
        gate.set()
        assert wait_until(lambda: link.acked_seq == 1999, 5)
        sent = [f.message.pulse_us[0] for f in leg.received if f.type == p.SetPulses.TYPE]
        assert sent[-1] == 1999 % 1000 + 1000 and len(sent) < 2000  # superseded commands were never sent
        assert link.command([float("nan"), 1500, 1500], 5000) is False and link.rejected == 1
        assert link.command([1500, 1500, 1e6], 5001) is False
    finally:
        link.close()


def test_unanswered_frames_are_timeouts_then_a_reconnect(leg, robot):
    events = []
    link = _link(leg.url, robot, events)
    try:
        assert link.wait_connected(5)
        leg.mute = True
        t0 = time.perf_counter()
        with pytest.raises(TimeoutError, match="no reply to Ping"):
            link.request(p.Ping(), timeout=2)
        assert time.perf_counter() - t0 < 1.0
        for i in range(5):
            link.command([1500, 1500, 1500], 100 + i)
            time.sleep(0.06)
        assert wait_until(lambda: link.timeouts >= 5, 3)
        assert wait_until(lambda: any(k == "serial_lost" for k, _ in events), 3), events
        leg.mute = False
        assert wait_until(lambda: link.connected.is_set() and link.reconnects >= 1, 5)
        link.command([1500, 1500, 1500], 200)
        assert wait_until(lambda: link.acked_seq == 200, 5)
    finally:
        link.close()


def test_a_late_reply_does_not_fail_the_frames_sent_after_it(leg, robot):
    link = _link(leg.url, robot, settings=LinkSettings(reply_timeout_s=0.2, reconnect_s=0.05))
    try:
        assert link.wait_connected(5)
        leg.delay_next_s = 0.5  # the next reply comes 0.3 s after its frame expired
        t0 = time.monotonic()
        with pytest.raises(TimeoutError):
            link.request(p.Ping(), timeout=2)
        time.sleep(max(0.0, t0 + 0.4 - time.monotonic()))
        # in flight when the late reply comes (0.1 s later), and answered right after it, in order
        pong = link.request(p.Ping(), timeout=2)
        assert isinstance(pong, p.Pong)
        assert link.timeouts == 1 and link.unexpected == 1  # the late reply is counted, nothing else failed
    finally:
        link.close()


def test_a_dropped_connection_is_reported_and_redone_with_a_new_handshake(leg, robot):
    events = []
    link = _link(leg.url, robot, events)
    try:
        link.command([1500, 1500, 1500], 1)
        assert wait_until(lambda: link.acked_seq == 1, 5)
        leg.mute = True  # so that it stays down until we have looked
        leg.drop()
        assert wait_until(lambda: not link.connected.is_set(), 5)
        t = link.telemetry()  # while it is down, the last STATUS says nothing about what is driven
        assert link.driven() is None and t["pulse_us"] == (0.0, 0.0, 0.0) and t["flags"] == [], t
        leg.mute = False
        leg.reset()  # and the board restarted meanwhile
        assert wait_until(lambda: leg.connections == 2 and link.connected.is_set(), 5)
        link.command([1510, 1500, 1500], 2)
        assert wait_until(lambda: link.acked_seq == 2, 5)
        assert link.reconnects == 1 and len(leg.configs) == 2  # configured again before the command
        kinds = [k for k, _ in events]
        assert kinds.count("serial_connected") == 2 and "serial_lost" in kinds
    finally:
        link.close()


def test_a_reset_mcu_is_configured_again(leg, robot):
    events = []
    link = _link(leg.url, robot, events)
    try:
        assert link.wait_connected(5)
        leg.reset()  # it lost its configuration without the line going down (a watchdog reset)
        link.command([1500, 1500, 1500], 3)
        assert wait_until(lambda: len(leg.configs) == 2, 5)
        assert any(k == "serial_reset" for k, _ in events)
    finally:
        link.close()


def test_a_port_that_appears_later_is_found(robot, free_port):
    events = []
    link = _link(f"socket://127.0.0.1:{free_port}", robot, events)
    try:
        assert wait_until(lambda: any(k == "serial_unavailable" for k, _ in events), 3)
        assert not link.connected.is_set()
        leg = FakeLeg(port=free_port)
        try:
            assert link.wait_connected(5)
        finally:
            link.close()
            leg.close()
    finally:
        link.close()


def test_a_device_that_does_not_open_is_tried_again_and_the_reason_kept(robot, tmp_path):
    events = []
    link = _link(str(tmp_path / "ttyUSB9"), robot, events)
    try:
        assert wait_until(lambda: "cannot open" in link.problem, 3), link.problem
        assert link.problem.endswith(": No such file or directory") and "Errno" not in link.problem  # the reason said once
        assert not link.wait_connected(0.3) and link.error is None  # not given up: a board may be plugged in
        assert [k for k, _ in events] == ["serial_unavailable"]  # said once, not every retry
    finally:
        link.close()


def test_a_port_where_nothing_answers_is_said_once_and_tried_until_it_answers(leg, robot):
    leg.mute = True
    events = []
    link = _link(leg.url, robot, events)
    try:
        assert wait_until(lambda: leg.connections >= 3, 10)  # it keeps trying
        assert [k for k, _ in events] == ["serial_no_answer"] and not link.connected.is_set()
        leg.mute = False
        assert link.wait_connected(5)
        assert link.reconnects == 0 and link.connects == 1  # the first connection, however many tries it took
        assert [k for k, _ in events] == ["serial_no_answer", "serial_connected"]
    finally:
        link.close()


def test_another_protocol_version_is_refused_with_the_reason(robot):
    other = p.PROTOCOL_VERSION + 1
    leg = FakeLeg(protocol=other)
    events = []
    link = _link(leg.url, robot, events)
    try:
        with pytest.raises(LinkError, match=f"speaks leg protocol {other} .* this bridge speaks {p.PROTOCOL_VERSION}: flash"):
            link.wait_connected(5)
        link.command([1500, 1500, 1500], 1)
        time.sleep(0.1)
        assert not any(f.type in (p.Configure.TYPE, p.SetPulses.TYPE) for f in leg.received)  # nothing moves
        assert events[-1][0] == "serial_refused"
    finally:
        link.close()
        leg.close()


def test_other_pins_are_refused(robot):
    leg = FakeLeg(pins=(9, 10, 11))
    link = _link(leg.url, robot)
    try:
        with pytest.raises(LinkError, match="pins 9/10/11; the robot description has 3 on pins 5/6/3"):
            link.wait_connected(5)
    finally:
        link.close()
        leg.close()


def test_a_refused_configure_is_said_with_its_reason_also_for_an_unknown_code(robot):
    for code, reason in ((p.LastError.BAD_CONFIG, "BAD_CONFIG"), (9, f"error 9 .unknown to protocol {p.PROTOCOL_VERSION}.")):
        leg = FakeLeg()
        leg.configure_error = int(code)
        link = _link(leg.url, robot)
        try:
            with pytest.raises(LinkError, match=f"the MCU refused CONFIGURE .*: {reason}"):
                link.wait_connected(5)
            assert wait_until(lambda: not link._thread.is_alive(), 5)  # it gave up, with the reason, and nothing moves
            assert not any(f.type == p.SetPulses.TYPE for f in leg.received)
        finally:
            link.close()
            leg.close()


def test_the_mcu_refusal_keeps_the_ack_on_the_last_good_command(leg, robot):
    link = _link(leg.url, robot)
    try:
        link.command([1500, 1500, 1500], 1)
        assert wait_until(lambda: link.acked_seq == 1, 5)
        st = link.request(p.SetPulses((2600, 1500, 1500)))  # past the configured 2500 us
        assert st.error is p.LastError.OUT_OF_LIMITS and st.pulse_us == (1500, 1500, 1500)
        assert link.acked_seq == 1 and link.telemetry()["rejected"] == 1
    finally:
        link.close()


def test_frames_through_pyserial_loop_survive_any_chunking():
    port = serial.serial_for_url("loop://", timeout=0.05)
    rng = random.Random(3)
    msgs = [(p.SetPulses((rng.randrange(500, 2500), 1500, 1500)), i) for i in range(200)]
    data = b"".join(p.encode(mm, s) for mm, s in msgs)
    d, got, i = p.Decoder(), [], 0
    while i < len(data):
        n = rng.randrange(1, 64)
        port.write(data[i:i + n])
        i += n
        got += d.feed(port.read(port.in_waiting))
    port.close()
    assert [(f.message, f.seq) for f in got] == msgs


def test_settings_come_from_the_description(tmp_path):
    from core import spec

    s = LinkSettings.from_spec(spec.load())
    assert (s.baud, s.hold_ms, s.relax_ms, s.reply_timeout_s, s.reconnect_s) == (115200, 500, 2000, 0.1, 0.5)
    assert LinkSettings() == s  # the defaults are the specification's
    text = spec.DEFAULT_ROBOT.read_text()
    other = tmp_path / "robot.toml"
    other.write_text(text.replace("hold_ms = 500", "hold_ms = 300").replace("baud = 115200", "baud = 1000000"))
    s = LinkSettings.from_spec(spec.load(other))
    assert (s.baud, s.hold_ms, s.relax_ms) == (1000000, 300, 2000)
    other.write_text(text.replace("baud = 115200", "baud = 9600"))
    with pytest.raises(spec.DescriptionError, match="baud 9600 is not a rate the firmware offers: 115200, 250000, 500000, 1000000"):
        spec.load(other)
    other.write_text(text.replace("relax_ms = 2000", "relax_ms = 100"))
    with pytest.raises(spec.DescriptionError, match=r"\[firmware\] needs 0 < hold_ms <= relax_ms"):
        spec.load(other)


def test_a_bridge_node_puts_its_link_events_on_the_bus_and_says_each_once(leg, robot, endpoint, sessions, caplog):  # noqa: F811
    from bridge.node import BridgeNode
    from core import messages as m
    from core.bus import BusOptions

    told = []  # the link's own printer (the CLI's "quadarm: ..." lines)
    link = SerialLink.for_leg(leg.url, robot, "fl", settings=FAST, on_event=lambda *a: told.append(a))
    node = BridgeNode(sessions(BusOptions(listen=[endpoint])), robot, "fl", link)
    published = []
    real = node.publish
    node.publish = lambda key, msg: (published.append(msg) if key == m.EVENTS.key else None, real(key, msg))[1]
    try:
        with caplog.at_level(logging.INFO, logger="core.bus"):
            link.start()
            assert link.wait_connected(5)
            leg.drop()
            assert wait_until(lambda: sum(k == "serial_connected" for k, *_ in told) == 2, 5), told
    finally:
        node.close()
    kinds = [e.kind for e in published]
    assert kinds == [k for k, *_ in told] and "serial_lost" in kinds and kinds.count("serial_connected") == 2
    assert not [r.getMessage() for r in caplog.records if leg.url in r.getMessage()]  # told once, by the printer
