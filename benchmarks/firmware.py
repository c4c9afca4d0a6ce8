"""Benchmark of the serial line to a leg: the real firmware in simavr (bridge/sim.py) through
the real bridge (bridge/serial_link.py), against the seed's text protocol in the same run.

1. **command to pulse** -- ``--steps`` (default 100) SET_PULSES alternating 1500 and 1550 us
   on every servo (a step the slew rate covers within one 20 ms frame), each after a random
   pause so that commands land anywhere in the pulse frame. Per command, in simulated time:
   the frame's time on the line (its bytes at the line rate, before its delimiter reaches the
   MCU), plus from the firmware taking the delimiter (the harness's ``rx_frame`` event) to the
   rising edge of the first pulse with the new width on each pin. Expected: about one pulse
   frame (0..20 ms, mean ~10 ms) plus the line time.
2. **throughput** -- ``--flood`` (default 1000) SET_PULSES through ``SerialLink.submit`` as fast
   as they are answered (the link's 3 frames in flight), and with 1: frames per second in wall
   time and in simulated time, the RTT median and p99, the MCU's error counters after it.
3. **bytes per command** -- a SET_PULSES frame and its STATUS reply on the wire, and what that
   leaves of the line rate; the seed's text frame ("90,100,160\\n": three servo degrees with
   ``Serial.println``-style separators, as the seed's sketch read them) at the seed's 9600 baud.
   The Python cost of encoding each (best of 5 timeit runs), and of decoding a STATUS.
4. **MCU interrupt load** -- the harness's ``--cpu-load`` windows (cycles in interrupt routines
   per 20 ms of simulated time): idle with the pulses running, and during the flood. The main
   loop (where the firmware decodes frames) is not in that count.
5. **the IMU** -- two fresh harnesses, the same ELF: without a chip and no IMU_SETUP (the
   baseline), and with the harness's MPU-6050 read at ``--imu-hz`` (default 250, the fastest the
   description allows); in each, pulses held at 1500/1200/1800 us, idle, then ``--imu-flood``
   (default 500) SET_PULSES through the link, each followed by an IMU_REQ in the IMU run. Per run:
   the pulse widths' worst and standard deviation from what was commanded (the harness measures
   every pulse), the interrupt load idle and under the flood, the deepest stack (the harness's
   exit line) with the static RAM beside the 640 B budget, the flash beside 8192 B, and the
   fresh IMU samples per second of simulated time that came back during the flood.

A benchmark, not a test: nothing is asserted. It runs about 40 s.

    .venv/bin/python benchmarks/firmware.py
    .venv/bin/python benchmarks/firmware.py --steps 300 --flood 5000
"""

from __future__ import annotations

import argparse
import random
import sys
import time
import timeit
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bridge import protocol as p  # noqa: E402
from bridge.serial_link import LinkSettings, SerialLink  # noqa: E402
from bridge.sim import SimLeg, build  # noqa: E402
from gait.robot import Robot  # noqa: E402

PINS = (5, 6, 3)
BAUD = 115200
SEED_BAUD = 9600
SEED_FRAME = b"90,100,160\n"  # the seed's servo degrees as text, one line per command


def line_ms(nbytes: int, baud: int) -> float:
    return nbytes * 10 / baud * 1e3  # 8N1: ten bits a byte


def pct(v, q) -> float:
    return float(np.percentile(v, q)) if len(v) else float("nan")


def command_to_pulse(sim: SimLeg, link: SerialLink, steps: int, rng: random.Random) -> dict:
    wire = len(p.encode(p.SetPulses((1500, 1500, 1500)), 0))
    link.request(p.SetPulses((1500, 1500, 1500)))
    sim.wait_for(lambda: all(sim.pulses(pin) for pin in PINS), 5)
    lat = []
    for i in range(steps):
        width = 1550 if i % 2 == 0 else 1500
        n_rx = len(sim.events("rx_frame"))
        time.sleep(rng.uniform(0.0, 0.025))
        assert link.request(p.SetPulses((width,) * 3)).last_error == 0
        sim.wait_for(lambda: len(sim.events("rx_frame")) > n_rx, 5)
        t_rx = sim.events("rx_frame")[n_rx]["t_ms"]

        def first():
            got = [next((t for t, us in sim.pulses(pin, t_rx) if abs(us - width) < 1.0), None) for pin in PINS]
            return None if None in got else got

        got = sim.wait_for(first, 5)
        if got is None:
            continue
        lat += [t - t_rx + line_ms(wire, BAUD) for t in got]
    return {"n": len(lat), "p50": pct(lat, 50), "mean": float(np.mean(lat)) if lat else float("nan"), "p99": pct(lat, 99),
            "max": max(lat, default=float("nan")), "min": min(lat, default=float("nan")), "wire": wire}


def flood(sim: SimLeg, link: SerialLink, n: int) -> dict:
    rtt0 = len(link.rtt_s)
    t_sim0, t0 = sim.now_ms, time.perf_counter()
    futures = [link.submit(p.SetPulses((1000 + i % 1000, 1500, 1500))) for i in range(n)]
    replies = [f.result(timeout=120) for f in futures]
    wall = time.perf_counter() - t0
    sim.wait_for(lambda: sim.now_ms > t_sim0, 2)
    sim_s = (sim.now_ms - t_sim0) / 1e3
    rtt = np.array(list(link.rtt_s)[rtt0:]) * 1e3
    last = replies[-1]
    return {"fps": n / wall, "fps_sim": n / sim_s if sim_s > 0 else float("nan"), "rtt50": pct(rtt, 50), "rtt99": pct(rtt, 99),
            "ok": sum(r.last_error == 0 for r in replies), "status": last, "t_sim": (t_sim0, sim.now_ms)}


def cpu_load(sim: SimLeg, t_from: float, t_to: float) -> float:
    w = [e["load"] for e in sim.events("cpu", t_from) if e["t_ms"] <= t_to]
    return float(np.mean(w)) * 100 if w else float("nan")


def elf_sizes() -> tuple[int, int]:
    """(flash, static RAM) of the ELF: .text + .data, .data + .bss + .noinit."""
    import subprocess

    from bridge.sim import ELF

    out = subprocess.run(["avr-size", "-A", str(ELF)], capture_output=True, text=True, check=True).stdout.split()
    size = {sec: int(out[out.index(sec) + 1]) for sec in (".text", ".data", ".bss", ".noinit") if sec in out}
    return size[".text"] + size.get(".data", 0), sum(size.get(k, 0) for k in (".data", ".bss", ".noinit"))


def imu_run(robot, imu_hz: int | None, n: int) -> dict:
    """One harness: pulses held, idle, then a flood of n SET_PULSES (each followed by an IMU_REQ
    when imu_hz); see the module's docstring, item 5."""
    hold = (1500, 1200, 1800)
    args = ("--cpu-load", "--no-rx-events") + (("--imu", "0x68") if imu_hz else ())
    sim = SimLeg(args).start()
    link = SerialLink.for_leg(sim.pty, robot, "fl", settings=LinkSettings(baud=BAUD, reply_timeout_s=2.0)).start()
    try:
        if not link.wait_connected(15):
            raise RuntimeError("the bridge could not connect to the simulated leg")
        if imu_hz:
            assert link.request(p.ImuSetup(0x68, imu_hz)).last_error == 0
            end = time.monotonic() + 10
            while link.request(p.ImuReq()).state != p.ImuState.OK and time.monotonic() < end:
                time.sleep(0.01)
        link.request(p.SetPulses(hold))
        sim.wait_for(lambda: all(len(sim.pulses(pin)) > 3 for pin in PINS), 5)
        t_idle = sim.now_ms
        time.sleep(0.5)
        t_flood = sim.now_ms
        futures = []
        for _ in range(n):
            futures.append(link.submit(p.SetPulses(hold)))
            if imu_hz:
                futures.append(link.submit(p.ImuReq()))
        replies = [f.result(timeout=120) for f in futures]
        t_end = sim.now_ms
    finally:
        link.close()
        sim.stop()
    dev = np.array([w - want for pin, want in zip(PINS, hold) for t, w in sim.pulses(pin, t_flood) if t <= t_end])
    imus = [r for r in replies if isinstance(r, p.Imu) and r.state == p.ImuState.OK]
    fresh = len({r.count for r in imus})
    exit_line = sim.events("exit")
    return {"worst": float(np.max(np.abs(dev))) if len(dev) else float("nan"), "sd": float(np.std(dev)) if len(dev) else float("nan"),
            "pulses": len(dev), "idle": cpu_load(sim, t_idle, t_flood), "busy": cpu_load(sim, t_flood, t_end),
            "stack": exit_line[-1]["stack_bytes"] if exit_line else -1,
            "imu_hz": fresh / ((t_end - t_flood) / 1e3) if imus else 0.0, "imu_frames": len(imus)}


def encode_costs() -> dict:
    msg = p.SetPulses((1500, 1600, 1700))
    status = p.encode(p.Status((1500, 1600, 1700), 3, 0, 0, 0, 0, 0, 1234), 7)
    n = 20000

    def best(fn):
        return min(timeit.repeat(fn, number=n, repeat=5)) / n * 1e6

    return {
        "binary": best(lambda: p.encode(msg, 1234)),
        "binary_validated": best(lambda: p.encode(p.SetPulses.from_us((1500.2, 1600.0, 1700.4)), 1234)),
        "text": best(lambda: f"{90},{100},{160}\n".encode()),
        "decode_status": best(lambda: p.Decoder().feed(status)[0].message),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100, help="commands for the command-to-pulse latency (default 100)")
    ap.add_argument("--flood", type=int, default=1000, help="commands in the throughput flood (default 1000)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--imu-hz", type=int, default=250, help="the IMU run's rate (default 250)")
    ap.add_argument("--imu-flood", type=int, default=500, help="SET_PULSES in each IMU run's flood (default 500)")
    a = ap.parse_args()
    rng = random.Random(a.seed)
    robot = Robot.load()
    build()
    print(f"benchmarks/firmware.py: leg firmware in simavr (harness paced to the wall clock), bridge over its pty, "
          f"{BAUD} baud", flush=True)
    with SimLeg(("--cpu-load",)) as sim:
        link = SerialLink.for_leg(sim.pty, robot, "fl", settings=LinkSettings(baud=BAUD, reply_timeout_s=0.5)).start()
        try:
            if not link.wait_connected(15):
                print("the bridge could not connect to the simulated leg", file=sys.stderr)
                return 1
            lat = command_to_pulse(sim, link, a.steps, rng)
            t_idle = sim.now_ms
            time.sleep(0.5)  # pulses only: the idle load
            t_idle_end = sim.now_ms
            fl_n = flood(sim, link, a.flood)
            window = link.settings.window
            link.settings = LinkSettings(baud=BAUD, reply_timeout_s=0.5, window=1)
            fl1 = flood(sim, link, a.flood)
            idle = cpu_load(sim, t_idle, t_idle_end)
            busy = cpu_load(sim, *fl_n["t_sim"])
        finally:
            link.close()

    print(f"\n1. command to pulse ({lat['n']} pin samples of {a.steps} commands; simulated time: line time of the "
          f"{lat['wire']}-byte frame + rx_frame to the first pulse with the new width)")
    print(f"   p50 {lat['p50']:.2f} ms, mean {lat['mean']:.2f} ms, p99 {lat['p99']:.2f} ms, min {lat['min']:.2f}, max {lat['max']:.2f} ms "
          f"(one 50 Hz frame is 20 ms; the line takes {line_ms(lat['wire'], BAUD):.2f} ms)")
    print(f"\n2. throughput ({a.flood} SET_PULSES answered one by one with STATUS)")
    for name, f in ((f"{window} in flight", fl_n), ("1 in flight", fl1)):
        st = f["status"]
        print(f"   {name}: {f['fps']:6.0f} frames/s wall, {f['fps_sim']:6.0f} frames/s simulated, rtt p50 {f['rtt50']:.2f} ms, "
              f"p99 {f['rtt99']:.2f} ms; {f['ok']}/{a.flood} accepted; MCU crc {st.crc_errors}, frame {st.frame_errors}, "
              f"overruns {st.rx_overruns}")
    wire = len(p.encode(p.SetPulses((1500, 1500, 1500)), 1))
    reply = len(p.encode(p.Status((1500,) * 3, 3, 0, 0, 0, 0, 0, 1), 1))
    max_cmd = BAUD / 10 / reply  # the reply is the longer direction of a full-duplex line
    seed = len(SEED_FRAME)
    print(f"\n3. bytes per command: quadarm SET_PULSES {wire} bytes host -> MCU ({line_ms(wire, BAUD):.2f} ms at {BAUD}), "
          f"STATUS {reply} bytes back ({line_ms(reply, BAUD):.2f} ms): at most {max_cmd:.0f} acknowledged commands/s "
          f"on a leg's line; the planner's 100 Hz uses {100 / max_cmd:.0%} of it")
    print(f"   seed text {SEED_FRAME!r} {seed} bytes at {SEED_BAUD} baud: {line_ms(seed, SEED_BAUD):.2f} ms a command, "
          f"at most {SEED_BAUD / 10 / seed:.0f} commands/s, no reply, no check (a lost or corrupted byte moves a servo)")
    c = encode_costs()
    print(f"   Python encode: binary frame {c['binary']:.2f} us ({c['binary_validated']:.2f} us from floats with the checks), "
          f"text line {c['text']:.2f} us; decoding a STATUS {c['decode_status']:.2f} us")
    print(f"\n4. MCU interrupt load (harness --cpu-load, cycles in ISRs): idle with pulses {idle:.2f} %, during the flood "
          f"{busy:.2f} % (frames are decoded in the main loop, which the harness does not count)")

    flash, static = elf_sizes()
    runs = {"no IMU (baseline)": imu_run(robot, None, a.imu_flood), f"IMU at {a.imu_hz} Hz": imu_run(robot, a.imu_hz, a.imu_flood)}
    print(f"\n5. the IMU (two fresh harnesses, the same ELF; {a.imu_flood} SET_PULSES, each with an IMU_REQ in the IMU run)")
    print(f"   flash {flash} B of 8192; static RAM {static} B")
    for name, r in runs.items():
        print(f"   {name:18s}: pulse widths under the flood worst {r['worst']:.3f} us, sd {r['sd']:.3f} us ({r['pulses']} pulses); "
              f"ISR load idle {r['idle']:.2f} %, flood {r['busy']:.2f} %; deepest stack {r['stack']} B, RAM in all "
              f"{static + r['stack']} B of 640; fresh IMU samples {r['imu_hz']:.0f}/s simulated ({r['imu_frames']} IMU frames)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
