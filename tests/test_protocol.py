"""The leg protocol (bridge/protocol.py) against PROTOCOL.md and its vector file: round trips,
the checked-in vectors, and byte streams (garbage, truncated, corrupted, split anywhere) that
must never crash the decoder nor give a frame whose CRC is wrong."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge import protocol as p

u16 = st.integers(0, 0xFFFF)
u8 = st.integers(0, 0xFF)
u32 = st.integers(0, 0xFFFFFFFF)
three = lambda s: st.tuples(s, s, s)  # noqa: E731

MESSAGES = st.one_of(
    st.just(p.Hello()), st.just(p.Ping()), st.just(p.Relax()), st.just(p.StatusReq()),
    st.builds(p.SetPulses, three(u16)),
    st.builds(p.Configure, three(u16), three(u16), three(u16), u16, u16),
    st.builds(p.SetBaud, u32),
    st.builds(p.HelloReply, u8, u8, u8, u8, u8, three(u8), u8),
    st.builds(p.Pong, u32),
    st.builds(p.Status, three(u16), u8, u8, u16, u16, u16, u16, u32),
)


@given(MESSAGES, u16)
def test_round_trip(msg, seq):
    wire = p.encode(msg, seq)
    assert wire[-1] == 0 and 0 not in wire[:-1]
    assert len(wire) - 1 <= p.MAX_ENCODED
    frames = p.Decoder().feed(wire)
    assert [(f.type, f.seq, f.message) for f in frames] == [(msg.TYPE, seq, msg)]


@given(st.binary(max_size=64))
def test_the_crc_is_the_standard_librarys_ccitt(data):
    import binascii

    assert p.crc16(data) == binascii.crc_hqx(data, 0xFFFF)  # CRC-CCITT (XModem polynomial) from 0xFFFF: IBM-3740


def test_worked_example_and_check_value():
    assert p.crc16(b"123456789") == 0x29B1
    assert p.encode(p.SetPulses((1500, 1500, 1500)), 1) == bytes.fromhex("03 03 01 09 dc 05 dc 05 dc 05 cb f2 00")


def _vectors():
    out = []
    for line in p.VECTORS.read_text().splitlines():
        if line and not line.startswith("#"):
            out.append(line.split(" "))
    return out


def test_checked_in_vectors_are_the_generated_ones():
    assert p.VECTORS.read_text() == "\n".join(p.vector_lines()) + "\n"


def test_vectors_cover_every_type_and_both_reasons():
    vs = _vectors()
    assert {int(v[3], 16) for v in vs if v[0] == "ok"} == set(p.PAYLOADS)
    assert {v[3] for v in vs if v[0] == "bad"} == {"crc", "frame"}
    assert any(v[0] == "ok" and v[4] == "65535" for v in vs) and any(v[0] == "ok" and "00" in v[5][::2] for v in vs)


@pytest.mark.parametrize("v", [v for v in _vectors() if v[0] == "ok"], ids=lambda v: v[1])
def test_ok_vector_decodes_to_its_meaning(v):
    _, name, wire_hex, type_hex, seq, payload_hex, fields = v
    wire = bytes.fromhex(wire_hex)
    d = p.Decoder()
    (f,) = d.feed(wire)
    assert (f.type, f.seq, f.payload) == (int(type_hex, 16), int(seq), b"" if payload_hex == "-" else bytes.fromhex(payload_hex))
    msg = f.message
    # the FIELDS column, parsed independently of Payload.text
    expect = {} if fields == "-" else dict(kv.split("=") for kv in fields.split(","))
    got = {}
    for fld in msg.LAYOUT:
        val = getattr(msg, fld[0])
        got[fld[0]] = "/".join(map(str, val)) if isinstance(val, tuple) else str(val)
    assert got == expect
    assert p.encode(msg, int(seq)) == wire
    assert d.crc_errors == d.frame_errors == 0


@pytest.mark.parametrize("v", [v for v in _vectors() if v[0] == "bad"], ids=lambda v: v[1])
def test_bad_vector_decodes_to_nothing_and_is_counted(v):
    _, name, wire_hex, reason = v
    d = p.Decoder()
    assert d.feed(bytes.fromhex(wire_hex)) == []
    assert (d.crc_errors, d.frame_errors) == ((1, 0) if reason == "crc" else (0, 1))
    # and the next good frame still comes through
    assert len(d.feed(p.encode(p.Ping(), 7))) == 1


def test_bad_values_are_refused_with_what_is_allowed():
    with pytest.raises(p.ProtocolError, match=r"pulse_us\[1\] = nan is not a finite"):
        p.SetPulses.from_us([1500, math.nan, 1500])
    with pytest.raises(p.ProtocolError, match=r"pulse_us\[2\] = 70000 us does not fit a u16: allowed 0..65535"):
        p.SetPulses.from_us([1500, 1500, 70000])
    with pytest.raises(p.ProtocolError, match=r"pulse_us\[0\] = -1 us"):
        p.SetPulses.from_us([-1, 1500, 1500])
    with pytest.raises(p.ProtocolError, match="must be 3 numbers"):
        p.SetPulses.from_us([1500, 1500])
    with pytest.raises(p.ProtocolError, match="must be an integer"):
        p.SetPulses((1500.0, 1500, 1500))
    with pytest.raises(p.ProtocolError, match="seq must be an integer 0..65535"):
        p.encode(p.Ping(), 65536)
    with pytest.raises(p.ProtocolError, match="hold_ms must be above 0"):
        p.Configure((500,) * 3, (2500,) * 3, (100,) * 3, 0, 400).check()
    with pytest.raises(p.ProtocolError, match="relax_ms"):
        p.Configure((500,) * 3, (2500,) * 3, (100,) * 3, 500, 400).check()
    with pytest.raises(p.ProtocolError, match="within the firmware's 400..2600"):
        p.Configure((300, 500, 500), (2500,) * 3, (100,) * 3, 500, 2000).check()
    assert p.SetPulses.from_us([1500.4, 1499.6, 500]).pulse_us == (1500, 1500, 500)


def test_status_flags_by_name():
    s = p.Status((0, 0, 0), int(p.Flags.HOLD | p.Flags.RELAXED), p.LastError.OUT_OF_LIMITS, 0, 0, 0, 1, 5)
    assert s.flag_names == ("HOLD", "RELAXED") and s.error is p.LastError.OUT_OF_LIMITS


# --- streams ---------------------------------------------------------------------------------


def _stream(rng: random.Random, n: int):
    msgs = [(p.SetPulses(tuple(rng.randrange(0, 65536) for _ in range(3))), rng.randrange(65536)) for _ in range(n)]
    return msgs, b"".join(p.encode(m, s) for m, s in msgs)


@settings(max_examples=60, deadline=None)
@given(st.randoms(use_true_random=False), st.lists(st.integers(1, 40), min_size=1, max_size=60))
def test_any_split_of_a_valid_stream_gives_every_frame(rng, cuts):
    msgs, data = _stream(rng, 30)
    d = p.Decoder()
    got, i = [], 0
    for c in cuts * (len(data) // sum(cuts) + 1):
        got += d.feed(data[i:i + c])
        i += c
        if i >= len(data):
            break
    assert [(f.message, f.seq) for f in got] == msgs
    assert d.crc_errors == d.frame_errors == 0


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=400))
def test_garbage_never_crashes_and_every_frame_has_a_good_crc(data):
    d = p.Decoder()
    for f in d.feed(data):
        body = p.HEADER.pack(f.type, f.seq) + f.payload
        # re-encoding what came out must reproduce a frame that was present in the input
        assert p.encode_raw(f.type, f.seq, f.payload)[:-1] in data
        assert f.type in p.PAYLOADS and len(f.payload) == p.PAYLOAD_SIZE[f.type] and len(body) >= 3
    assert len(d._buf) <= p.MAX_ENCODED


@settings(max_examples=80, deadline=None)
@given(st.randoms(use_true_random=False), st.integers(0, 30))
def test_corrupted_and_truncated_frames_are_dropped_and_resynced(rng, n_bad):
    msgs, data = _stream(rng, 20)
    buf = bytearray(data)
    for _ in range(n_bad):
        i = rng.randrange(len(buf))
        op = rng.choice(("flip", "cut", "insert", "zero"))
        if op == "flip":
            buf[i] ^= 1 << rng.randrange(8)
        elif op == "cut":
            del buf[i:i + rng.randrange(1, 8)]
        elif op == "insert":
            buf[i:i] = bytes(rng.randrange(1, 256) for _ in range(rng.randrange(1, 50)))
        else:
            buf[i] = 0
    d = p.Decoder()
    stream = bytes(buf)
    got = d.feed(stream)
    # nothing invented: every frame that comes out is in the stream as it arrived, CRC and all
    # (a damaged frame can pass CRC-16 with chance 2^-16: then it is in the stream too)
    assert all(p.encode_raw(f.type, f.seq, f.payload) in stream for f in got)
    # nothing good lost: every frame that arrived whole, right after a delimiter, comes out
    intact = [(mm, s) for mm, s in msgs if b"\x00" + p.encode(mm, s) in b"\x00" + stream]
    out = [(f.message, f.seq) for f in got]
    assert all(x in out for x in intact)
    if n_bad == 0:
        assert out == msgs
    assert d.feed(b"\x00" + p.encode(p.Ping(), 3))[-1].type == p.Ping.TYPE  # the 0x00 ends what a cut left open


@settings(max_examples=80, deadline=None)
@given(st.randoms(use_true_random=False))
def test_one_flipped_bit_costs_exactly_its_own_frame(rng):
    msgs, data = _stream(rng, 20)
    k = rng.randrange(len(msgs))
    starts = [0]
    for m, s in msgs:
        starts.append(starts[-1] + len(p.encode(m, s)))
    i = rng.randrange(starts[k], starts[k + 1] - 1)  # not the delimiter
    buf = bytearray(data)
    buf[i] ^= 1 << rng.randrange(8)
    d = p.Decoder()
    out = [(f.message, f.seq) for f in d.feed(bytes(buf))]
    others = msgs[:k] + msgs[k + 1:]
    assert [x for x in out if x in others] == others  # all the others, in order
    # the damaged one is dropped and counted (a flipped COBS code byte rearranges the body, which
    # CRC-16 then passes with chance 2^-16: it would come out as one extra frame)
    assert d.crc_errors + d.frame_errors >= 1 or len(out) == len(others) + 1


def test_an_endless_line_without_delimiter_keeps_the_buffer_bounded():
    d = p.Decoder()
    for _ in range(1000):
        d.feed(b"\x55" * 97)
    assert len(d._buf) <= p.MAX_ENCODED
    assert d.feed(b"\x00") == [] and d.frame_errors == 1
    assert d.feed(p.encode(p.Ping(), 1))[0].seq == 1


def test_the_crc_is_right_when_threads_compute_it_at_once():
    # a walk on four boards encodes and decodes in eight link threads at once
    import sys
    import threading

    data = [bytes(random.Random(i).randrange(256) for _ in range(25)) for i in range(8)]
    want = [p.crc16(d) for d in data]
    wrong = []

    def work(i):
        for _ in range(3000):
            if p.crc16(data[i]) != want[i]:
                wrong.append(i)

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        threads = [threading.Thread(target=work, args=(i,)) for i in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        sys.setswitchinterval(old)
    assert not wrong, f"{len(wrong)} wrong CRCs of 24000"
