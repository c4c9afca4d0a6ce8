"""quadarm/imu from the chip to the bus: the real firmware in simavr with the harness's MPU-6050,
the real SerialLink and BridgeNode of the leg whose board the robot description's [imu] names,
the samples in the body frame (the chip's rotation applied), a chip unplugged and back as
messages and events, and the topic recorded to MCAP like every other."""

from __future__ import annotations

import dataclasses
import math
import threading

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from bridge import protocol as p
from bridge.imu import ImuReader, body_sample
from bridge.node import BridgeNode
from bridge.serial_link import LinkSettings, SerialLink
from bridge.sim import SimLeg, build
from core import messages as m
from core.bus import BusOptions, Node, open_session
from core.spec import COMMAND_EXCHANGE_BYTES, DEFAULT_ROBOT, IMU_EXCHANGE_BYTES, DescriptionError, loads
from gait.robot import Robot
from recordings.recorder import Recorder
from tests.test_bus import wait_until

IMU_TABLE = """
[imu]
leg = "fl"
address = 0x69
rate_hz = 100
rpy_deg = [0.0, 0.0, 90.0]   # the chip turned a quarter left: its x is the body's y
"""


@pytest.fixture(scope="module")
def built():
    build()


@pytest.fixture
def imu_robot(tmp_path) -> Robot:
    path = tmp_path / "robot.toml"
    path.write_text(DEFAULT_ROBOT.read_text() + IMU_TABLE)
    return Robot.load(path)


def test_the_description_without_imu_has_none_and_a_bad_imu_table_is_refused_with_one_line():
    assert Robot.load().spec.imu is None
    base = DEFAULT_ROBOT.read_text()
    spec = loads(base + IMU_TABLE, source="r.toml").imu
    assert (spec.leg, spec.address, spec.rate_hz, spec.fall_tilt_deg) == ("fl", 0x69, 100, 55.0)
    for table, says in (('leg = "xx"', "leg 'xx' is not one of the robot's legs"), ('leg = "fl"\naddress = 0x70', "address 112"),
                        ('leg = "fl"\nrate_hz = 90', "rate_hz 90 is not one the firmware reads at: 100, 125, 200, 250"),
                        ('leg = "fl"\nfall_tilt_deg = 190', "fall_tilt_deg must be between 0 and 180"),
                        ('leg = "fl"\naccel_noise_m_s2 = -0.1', "accel_noise_m_s2 must not be negative"),
                        ('leg = "fl"\nrate = 100', "unknown key 'rate'"),
                        ('leg = "fl"\nrate_hz = 250', "needs 12250 bytes/s of the leg's line, more than 90% of 115200 baud")):
        with pytest.raises(DescriptionError, match=says) as e:
            loads(base + "\n[imu]\n" + table, source="r.toml")
        assert "\n" not in str(e.value) and str(e.value).startswith("r.toml: [imu]:")


def test_the_line_budget_counts_the_frames_the_protocol_sends_and_a_faster_line_takes_250_hz():
    assert IMU_EXCHANGE_BYTES == len(p.encode(p.ImuReq(), 1)) + len(p.encode(p.Imu((-1,) * 3, (-1,) * 3, 2**32 - 1, 65535, 2), 1))
    assert COMMAND_EXCHANGE_BYTES == len(p.encode(p.SetPulses((1500,) * 3), 1)) + len(p.encode(p.Status((1500,) * 3, 3, 0, 0, 0, 0, 0, 1), 1))
    fast = DEFAULT_ROBOT.read_text().replace("baud = 115200", "baud = 250000") + '\n[imu]\nleg = "fl"\nrate_hz = 250\n'
    assert loads(fast).imu.rate_hz == 250


def test_a_frame_in_the_chips_axes_becomes_a_body_frame_sample():
    spec = loads(DEFAULT_ROBOT.read_text() + IMU_TABLE).imu
    frame = p.Imu((8192, 0, 8192), (0, round(65.5 * 57.29578), 0), 1230, 7, p.ImuState.OK)
    msg = body_sample(spec, "fl", frame)
    assert msg.status == "ok" and (msg.sample_ms, msg.count) == (1230, 7)
    assert msg.accel == pytest.approx((0.0, 9.80665, 9.80665), abs=1e-9)  # chip x -> body y
    assert msg.gyro == pytest.approx((-1.0, 0.0, 0.0), abs=1e-4)  # chip y -> body -x
    assert body_sample(spec, "fl", dataclasses.replace(frame, state=p.ImuState.MISSING)).status == "missing"


def test_the_bridge_of_the_leg_with_the_chip_publishes_body_frame_samples_and_says_when_the_chip_goes_and_comes_back(
        built, imu_robot, endpoint, tmp_path):
    sim = SimLeg(("--imu", "0x69", "--no-rx-events"), keep=False).start()
    session = open_session(BusOptions(listen=[endpoint]))
    got: list[m.Imu] = []
    events: list[m.Event] = []
    lock = threading.Lock()
    listener = Node(session, "test-listener")
    listener.subscribe(m.IMU, lambda k, msg: (lock.acquire(), got.append(msg), lock.release()))
    listener.subscribe(m.EVENTS, lambda k, e: events.append(e))
    rec = Recorder(session, tmp_path / "imu.mcap")
    settings = dataclasses.replace(LinkSettings.from_spec(imu_robot.spec), reply_timeout_s=2.0)  # a loaded machine
    link = SerialLink.for_leg(sim.pty, imu_robot, "fl", settings=settings, open_port=sim.open_port)
    bridge = BridgeNode(session, imu_robot, "fl", backend=link.start())
    other = BridgeNode(session, imu_robot, "fr")  # virtual servos, and not the board with the chip
    try:
        assert other.imu is None and bridge.imu is not None

        def latest(status: str, accel=None):
            with lock:
                for msg in reversed(got):
                    if msg.status == status and (accel is None or all(abs(a - b) < 0.01 for a, b in zip(msg.accel, accel))):
                        return msg
            return None

        sim.set_imu((1.0, 2.0, 9.5), (0.1, 0.2, 0.3))  # in the chip's axes
        assert wait_until(lambda: latest("ok", (-2.0, 1.0, 9.5)), 20.0), got[-3:]
        ok = latest("ok", (-2.0, 1.0, 9.5))
        assert ok.leg == "fl" and ok.gyro == pytest.approx((-0.2, 0.1, 0.3), abs=0.002)
        n = len(got)
        assert wait_until(lambda: len(got) >= n + 50, 20.0)
        with lock:
            fresh = [g for g in got[n:] if g.status == "ok"]
        counts = [g.count for g in fresh]
        assert counts == sorted(set(counts)), "a sample published twice or out of order"
        stamps = [g.sample_ms for g in fresh]
        # the firmware's stamps of consecutive samples are one period (10 ms) apart, or a whole number of them
        assert all(round((b - a) / 10) >= 1 and abs((b - a) - 10 * round((b - a) / 10)) <= 1 for a, b in zip(stamps, stamps[1:]))

        sim.imu_present(False)
        assert wait_until(lambda: latest("missing"), 20.0)
        assert wait_until(lambda: any(e.kind == "imu_lost" and e.detail.get("status") == "missing" for e in events), 5.0)
        sim.imu_present(True)
        n = len(got)
        assert wait_until(lambda: any(g.status == "ok" for g in got[n:]), 20.0)
        assert wait_until(lambda: any(e.kind == "imu_back" for e in events), 5.0)
        assert [e.kind for e in events if e.kind.startswith("imu_")] == ["imu_lost", "imu_back"]
    finally:
        other.close()
        bridge.close()
        rec.close()
        listener.close()
        session.close()
        sim.stop()
    with open(tmp_path / "imu.mcap", "rb") as f:
        reader = make_reader(f)
        recorded = [(ch.topic, sc.name) for sc, ch, _ in reader.iter_messages() if ch.topic == m.IMU.key]
    assert recorded and set(recorded) == {(m.IMU.key, "quadarm.Imu")}


def test_noise_and_bias_defaults_are_the_data_sheets_and_the_rotation_is_a_rotation():
    spec = loads(DEFAULT_ROBOT.read_text() + '[imu]\nleg = "rr"\nrpy_deg = [30, -20, 110]\n').imu
    assert spec.accel_noise_m_s2 > 0 and spec.gyro_noise_rad_s > 0 and spec.accel_bias_m_s2 == (0.0, 0.0, 0.0)
    rows = spec.rotation_rows()
    for i in range(3):
        for j in range(3):
            assert sum(rows[i][k] * rows[j][k] for k in range(3)) == pytest.approx(float(i == j))
    assert math.isclose(rows[2][0], -math.sin(math.radians(-20)))


def test_the_wiring_picture_draws_the_imu_on_the_board_the_description_names(tmp_path):
    from quadarm import hardware as hw
    from tests.test_hardware import PICTURE

    committed = hw.svg_labels(PICTURE)  # the default robot has no [imu]: the option, dashed, under board fl
    assert any("optional IMU: MPU-6050 (GY-521)" in t for t in committed["leg-fl"])
    path = tmp_path / "robot.toml"
    path.write_text(DEFAULT_ROBOT.read_text() + IMU_TABLE.replace('leg = "fl"', 'leg = "rl"'))
    svg = tmp_path / "w.svg"
    hw.draw(hw.wiring(Robot.load(path)), svg)
    labels = hw.svg_labels(svg)
    wires = ["VCC 5V", "GND GND", "SDA A4", "SCL A5"]
    assert [t for t in labels["leg-rl"] if t in wires] == wires and "MPU-6050 (GY-521) at 0x69" in labels["leg-rl"]
    assert not any(t in wires or "MPU-6050" in t for n in ("fl", "fr", "rr") for t in labels[f"leg-{n}"])


class _Said:
    """A node's stand-in for an ImuReader: what it publishes and the events it says."""

    def __init__(self):
        self.published: list[m.Imu] = []
        self.events: list[str] = []

    def declare(self, key):
        pass

    def publish(self, key, msg):
        self.published.append(msg)

    def event(self, kind, text, level="info", **detail):
        self.events.append(kind)


POLL = st.sampled_from(["fresh", "fresh", "fresh", "same", "missing", "wrong_chip", "bus_error", "starting", "unknown", "reset",
                        "line_down"])


@settings(max_examples=300, deadline=None)
@given(polls=st.lists(POLL, max_size=30))
@example(polls=["fresh", "starting", "line_down"])  # the board reset, then the line down before it was ok again
def test_whatever_the_board_answers_imu_lost_and_imu_back_are_said_once_each_in_turn(polls):
    """The reader's polls as `ImuReader._run` takes them (a fresh sample, the one it had, the
    chip not ok in any way, a state this protocol does not have, the board reset, the line down):
    imu_lost is said once when the samples stop (not again while they stay stopped, whatever the
    status says meanwhile) and imu_back once when they come again; a fresh sample after any of
    it is published and the reader is ok."""
    node = _Said()
    spec = loads(DEFAULT_ROBOT.read_text() + IMU_TABLE).imu
    reader = ImuReader(node, link=None, spec=spec, leg="fl")
    count, now = 0, 0.0
    states = {"missing": p.ImuState.MISSING, "wrong_chip": p.ImuState.WRONG_CHIP, "bus_error": p.ImuState.BUS_ERROR,
              "starting": p.ImuState.STARTING, "unknown": 9}
    stopped = False  # the samples stopped since the last fresh one (what imu_lost says)

    def poll(what):
        nonlocal count, now
        now += reader.period_s
        if what == "line_down":
            reader._not_ok(m.Imu(leg="fl", status="lost", accel=reader._held("accel"), gyro=reader._held("gyro")), now)
            reader._count = None  # the line back: set up again
        elif what == "reset":
            reader._count, count = None, 0  # the firmware forgot its setup: IMU_SETUP again, its count from 0
        elif what in ("fresh", "same"):
            count = (count + (what == "fresh")) & 0xFFFF
            reader._fresh(body_sample(spec, "fl", p.Imu((0, 0, 8192), (1, 2, 3), 10 * count, count, p.ImuState.OK)), count)
        else:
            reader._not_ok(body_sample(spec, "fl", p.Imu((0, 0, 0), (0, 0, 0), 0, count, states[what])), now)

    for what in polls:
        fresh, had = reader._count is None or what == "fresh", reader.last is not None
        poll(what)
        said = [e for e in node.events if e in ("imu_lost", "imu_back")]
        assert all(a != b for a, b in zip(said, said[1:])) and said[:1] in ([], ["imu_lost"]), (polls, said)
        if what in ("fresh", "same") and fresh:
            stopped = False
        elif what in states and what != "starting" or (what == "line_down" and had):
            stopped = True
        assert said[-1:] == ["imu_lost"] if stopped else said[-1:] in ([], ["imu_back"]), (polls, said)
    n = len(node.published)
    poll("fresh")
    poll("fresh")
    said = [e for e in node.events if e in ("imu_lost", "imu_back")]
    assert reader.status == "ok" and node.published[n:] and node.published[-1].status == "ok"
    assert said[-1:] in ([], ["imu_back"]), (polls, said)
