"""The leg firmware's MPU-6050 driver, the real ELF in simavr against the harness's model of the
chip (firmware/sim/harness.c --imu), spoken to in raw frames over the pty: the setup the driver
writes, samples at the rate (in the firmware's and the harness's simulated time), a chip that
goes silent as a flag (and back), nothing on the bus without IMU_SETUP, and the servo pulses as
steady with the IMU read at its fastest under a frame flood as without it."""

from __future__ import annotations

import statistics

import pytest

from bridge import protocol as proto
from tests.test_bus import wait_until
from tests.test_firmware_sim import PINS, Sim, drive, pulses_payload
from tests.test_firmware_sim import built  # noqa: F401 (a fixture)

IMU_SETUP, IMU_REQ = proto.ImuSetup.TYPE, proto.ImuReq.TYPE
G = proto.STANDARD_GRAVITY
LSB_M_S2 = G / proto.ACCEL_LSB_PER_G  # one count of the accelerometer
LSB_RAD_S = 3.141592653589793 / 180 / proto.GYRO_LSB_PER_DEG_S


@pytest.fixture
def chip(built, tmp_path):  # noqa: F811 (built is a fixture)
    s = Sim(tmp_path, "--imu", "0x68")
    s.sync()
    yield s
    assert s.close() == 0, s.stderr


def setup(sim: Sim, address: int, rate_hz: int) -> dict:
    return sim.status(IMU_SETUP, proto.ImuSetup(address, rate_hz).pack())


def imu(sim: Sim) -> proto.Imu:
    rtype, p = sim.request(IMU_REQ)
    assert rtype == proto.Imu.TYPE, f"IMU_REQ was answered with {rtype:#x}"
    return proto.Imu.unpack(p)


def wait_state(sim: Sim, state: proto.ImuState, timeout: float = 5.0) -> proto.Imu:
    got = []
    assert wait_until(lambda: got.append(imu(sim)) or got[-1].state == state, timeout), f"never {state.name}: {got[-1]}"
    return got[-1]


def test_the_driver_wakes_the_chip_sets_its_rate_and_filter_and_reports_what_it_measures(chip):
    assert setup(chip, 0x68, 100)["last_error"] == 0
    wait_state(chip, proto.ImuState.OK)
    writes = [(d["reg"], d["value"]) for d in chip.events("imu_write")]
    # PWR_MGMT_1 out of sleep (PLL clock), SMPLRT_DIV 9 (1 kHz / 10), CONFIG DLPF 3, +-500 deg/s, +-4 g
    assert writes == [(0x6B, 0x01), (0x19, 9), (0x1A, 3), (0x1B, 0x08), (0x1C, 0x08)], writes
    assert all(d["awake"] for d in chip.events("imu_read"))

    accel, gyro = (1.5, -2.25, 9.5), (0.5, -1.0, 2.0)
    chip.set_imu(accel, gyro)
    got = []
    assert wait_until(lambda: got.append(imu(chip)) or abs(got[-1].accel_m_s2[0] - accel[0]) < LSB_M_S2, 5.0), got[-1]
    s = got[-1]
    assert s.state == proto.ImuState.OK
    for a, b in zip(s.accel_m_s2, accel):
        assert abs(a - b) <= LSB_M_S2, (s.accel_m_s2, accel)
    for a, b in zip(s.gyro_rad_s, gyro):
        assert abs(a - b) <= LSB_RAD_S, (s.gyro_rad_s, gyro)
    # beyond +-4 g and +-500 deg/s the chip saturates, as the real one does
    chip.set_imu((50.0, -50.0, 0.0), (10.0, -10.0, 0.0))
    assert wait_until(lambda: got.append(imu(chip)) or got[-1].accel[0] == 32767, 5.0), got[-1]
    assert got[-1].accel[:2] == (32767, -32768) and got[-1].gyro[:2] == (32767, -32768), got[-1]


@pytest.mark.parametrize("rate_hz", [100, 250])
def test_samples_come_at_the_rate_in_simulated_time(chip, rate_hz):
    assert setup(chip, 0x68, rate_hz)["last_error"] == 0
    first = wait_state(chip, proto.ImuState.OK)
    assert wait_until(lambda: imu(chip).count >= first.count + rate_hz // 2, 10.0)
    last = imu(chip)
    period_ms = 1000 / rate_hz
    # the firmware's own stamps: count samples in the time between the first and the last
    assert abs((last.count - first.count) - (last.t_ms - first.t_ms) / period_ms) <= 1, (first, last)
    # the chip's side: the harness saw a data read every period, none missed
    reads = [d["t_ms"] for d in chip.events("imu_read")]
    gaps = [b - a for a, b in zip(reads, reads[1:])]
    assert len(gaps) >= rate_hz // 2 and all(abs(g - period_ms) < 0.5 for g in gaps), (min(gaps), max(gaps))


def test_a_silent_chip_is_a_flag_the_firmware_keeps_answering_and_the_chip_comes_back(chip):
    assert setup(chip, 0x68, 100)["last_error"] == 0
    ok = wait_state(chip, proto.ImuState.OK)
    assert not chip.status()["flags"] & proto.Flags.IMU_FAULT
    chip.imu_present(False)
    gone = wait_state(chip, proto.ImuState.MISSING)
    assert gone.count >= ok.count and chip.status()["flags"] & proto.Flags.IMU_FAULT
    # the servo loop and the protocol go on: a command is driven while the chip is missing
    t = drive(chip, [1200, 1500, 1800])
    assert wait_until(lambda: all(chip.pulses(p, t) for p in PINS), 5.0)
    assert imu(chip).state == proto.ImuState.MISSING
    chip.imu_present(True)  # plugged in again: asleep, as at power-up; the driver sets it up again
    back = wait_state(chip, proto.ImuState.OK)
    assert back.count > gone.count and not chip.status()["flags"] & proto.Flags.IMU_FAULT
    assert [(d["reg"], d["value"]) for d in chip.events("imu_write")].count((0x6B, 0x01)) == 2


def test_no_chip_on_the_bus_at_all_is_missing_and_nothing_is_read_without_imu_setup(built, tmp_path):  # noqa: F811
    s = Sim(tmp_path)  # no --imu: nothing answers on the TWI
    try:
        s.sync()
        assert imu(s).state == proto.ImuState.OFF and not s.status()["flags"] & proto.Flags.IMU_FAULT
        for address, rate in ((0x70, 100), (0x68, 50), (0x68, 300), (0x68, 1000), (1, 100)):
            st = setup(s, address, rate)
            assert st["last_error"] == proto.LastError.BAD_IMU, (address, rate, st)
        assert imu(s).state == proto.ImuState.OFF
        assert setup(s, 0x69, 125)["last_error"] == 0
        assert wait_state(s, proto.ImuState.MISSING).count == 0
        assert setup(s, 0, 100)["last_error"] == 0  # off again: no fault, no flag
        assert imu(s).state == proto.ImuState.OFF and not s.status()["flags"] & proto.Flags.IMU_FAULT
    finally:
        assert s.close() == 0, s.stderr


def _flood_widths(sim: Sim, with_imu: bool, n: int = 400) -> list[float]:
    """Drive 1500/1200/1800 us, then n SET_PULSES (with an IMU_REQ after each when with_imu) as
    fast as the replies allow, four frames in flight; every pulse width measured meanwhile."""
    us = [1500, 1200, 1800]
    t0 = drive(sim, us)
    sim.wait_pulses(3, t0 + 40)
    t_start = sim.now_ms
    frames = []
    for _ in range(n):
        frames.append((proto.SetPulses.TYPE, pulses_payload(us)))
        if with_imu:
            frames.append((IMU_REQ, b""))
    inflight = 0
    for type_, payload in frames:
        sim.send(type_, payload)
        inflight += 1
        if inflight == 4:
            sim.recv()
            inflight -= 1
    for _ in range(inflight):
        sim.recv()
    t_end = sim.now_ms
    return [w - want for pin, want in zip(PINS, us) for t, w in sim.pulses(pin, t_start) if t < t_end]


def test_servo_pulses_are_as_steady_with_the_imu_read_at_250_hz_under_a_frame_flood(chip):
    base = _flood_widths(chip, with_imu=False)
    assert setup(chip, 0x68, 250)["last_error"] == 0
    wait_state(chip, proto.ImuState.OK)
    reads_before = len(chip.events("imu_read"))
    loaded = _flood_widths(chip, with_imu=True)
    assert len(chip.events("imu_read")) - reads_before > 50, "the IMU was not read during the flood"
    assert len(base) > 30 and len(loaded) > 30
    worst_base, worst = max(map(abs, base)), max(map(abs, loaded))
    # the pulse routine waits on the timer for each edge: the IMU's interrupts delay it, not the edge
    # (one turn of its wait loop, 0.25 us, of slack: which edge a UART byte lands on is chance)
    assert worst <= worst_base + 0.25 and worst <= 1.0, (worst_base, worst, statistics.pstdev(base), statistics.pstdev(loaded))


def test_in_lockstep_time_runs_as_far_as_the_host_lets_it_and_counts_reach_the_chip_exactly(built, tmp_path):  # noqa: F811
    """`--lockstep` (the physics world's clock, sim/mcu.py): simulated time stands still until a
    `run` bound, runs to it and says `at`; `imu counts` (at the firmware's ranges) come back from
    the firmware's own reads as exactly those counts."""
    s = Sim(tmp_path, "--imu", "0x68", "--lockstep")
    try:
        assert s.wait_at(0.0, 5.0) and s.at_ms < 0.01
        s.run_to(250.0)
        assert s.wait_at(250.0, 10.0) and s.at_ms - 250.0 < 0.01
        reached = s.at_ms
        assert not s.wait_at(260.0, 0.5) and s.at_ms == reached  # no bound further on: it stands still
        s.run_to(1e9)  # from here on as fast as it goes
        s.sync()
        assert setup(s, 0x68, 100)["last_error"] == 0
        want = ((1234, -2345, 8192), (-300, 401, 32767))
        s.set_imu_counts(*want)
        got = []
        assert wait_until(lambda: got.append(imu(s)) or (got[-1].accel, got[-1].gyro) == want, 5.0), got[-1]
    finally:
        assert s.close() == 0, s.stderr
