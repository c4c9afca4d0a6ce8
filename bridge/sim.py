"""The leg firmware running in simavr (`firmware/sim/harness.c`), as a process this module
builds, starts and reads: the harness prints its pseudo-terminal first (``{"pty": "/dev/pts/N"}``),
then JSON lines per servo pulse (``{"pin": 5, "pulse_us": 1500.0, "t_ms": ...}``, simulated
time), ``{"pin": 5, "event": "stopped", ...}`` when a pin stops pulsing, ``{"event": "rx_frame",
"t_ms": ...}`` per frame the firmware took, and ``{"event": "cpu", ...}`` with --cpu-load.
With ``--imu ADDR`` an MPU-6050 model answers on the simulated I2C bus (``imu_write`` and
``imu_read`` lines), and `SimLeg.set_imu` / `SimLeg.imu_present` feed it through the harness's
stdin (the physics world's motion, or a test's). With ``--lockstep`` the harness's simulated time
runs only as far as `SimLeg.run_to` lets it (``{"event": "at", ...}`` when it got there): the
physics world steps the boards this way on its own clock (`sim.mcu`). The bridge talks to the pty
like to any serial port; nothing here is test-only.
"""

from __future__ import annotations

import collections
import fcntl
import json
import math
import select
import subprocess
import threading
import time
from pathlib import Path
from typing import Callable

FIRMWARE_DIR = Path(__file__).resolve().parent.parent / "firmware"
BUILD = FIRMWARE_DIR / "build"
ELF = BUILD / "quadarm_leg.elf"
HARNESS = BUILD / "harness"
_build_lock = threading.Lock()


def _die_with_parent() -> None:
    import ctypes
    import signal

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)


class SimError(RuntimeError):
    """The firmware or the harness would not build or start."""


def build(targets: tuple[str, ...] = ("firmware", "harness")) -> str:
    """``make -C firmware TARGETS`` (make decides whether anything is out of date); returns
    its output, raises SimError with the end of it on failure."""
    # one make at a time on this tree, across processes too (two `quadarm firmware sim` started
    # at once, or tests run in parallel): two makes writing the same object files break the build
    BUILD.mkdir(parents=True, exist_ok=True)
    with _build_lock, open(BUILD / ".make.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            r = subprocess.run(["make", "-C", str(FIRMWARE_DIR), *targets], capture_output=True, text=True, timeout=600)
        except FileNotFoundError:
            raise SimError("make is not installed (scripts/setup installs the firmware tool chain)") from None
    if r.returncode != 0:
        tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-15:])
        raise SimError(f"make -C firmware {' '.join(targets)} failed:\n{tail}")
    return r.stdout


class SimLeg:
    """One simulated microcontroller. ``lines`` keeps the last ``max_lines`` lines (``keep``);
    ``counts`` counts pulse lines per pin and events by name, over the whole run; ``on_line``
    sees each line as it comes (the raw text and the parsed dict)."""

    def __init__(self, args: tuple[str, ...] = (), on_line: Callable[[str, dict], None] | None = None, keep: bool = True,
                 elf: Path = ELF, harness: Path = HARNESS, max_lines: int = 500_000):
        self.cmd = [str(harness), *args, str(elf)]
        self.on_line = on_line
        self.keep = keep
        self.lines: collections.deque[dict] = collections.deque(maxlen=max_lines)
        self.counts: collections.Counter = collections.Counter()
        self.pty: str | None = None
        self.proc: subprocess.Popen | None = None
        self._cv = threading.Condition()
        self._reader: threading.Thread | None = None
        self.at_ms = -1.0  # --lockstep: the simulated time the harness last said it reached
        self.feed: list[dict] | None = None  # when a list: every pulse and "stopped" line is added to it (take_feed)

    def start(self, timeout: float = 10.0) -> "SimLeg":
        for p in (Path(self.cmd[0]), Path(self.cmd[-1])):
            if not p.exists():
                raise SimError(f"{p} does not exist: build it first (quadarm firmware build, or make -C firmware)")
        # its own session: a Ctrl-C at the terminal reaches this process, which closes the
        # bridges first and then stops the harness; were this process killed, the kernel sends
        # the harness SIGTERM (PR_SET_PDEATHSIG, when the thread that started it ends)
        stdin = subprocess.PIPE if {"--imu", "--lockstep"} & set(self.cmd) else subprocess.DEVNULL  # the chip's feed, the clock
        self.proc = subprocess.Popen(self.cmd, stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, bufsize=1, start_new_session=True, preexec_fn=_die_with_parent)
        # the harness prints its pty before anything else; one that hangs first must not hang us
        if not select.select([self.proc.stdout], [], [], timeout)[0]:
            self.stop()
            raise SimError(f"the harness printed nothing in {timeout:g} s (it prints its pty first): {' '.join(self.cmd)}")
        first = self.proc.stdout.readline()
        try:
            self.pty = json.loads(first)["pty"]
        except (ValueError, KeyError, TypeError):
            err = self.proc.stderr.read() if self.proc.poll() is not None else ""
            self.stop()
            raise SimError(f"the harness did not print its pty first (got {first.strip()!r}) {err.strip()}") from None
        self._reader = threading.Thread(target=self._read, name=f"sim {self.pty}", daemon=True)
        self._reader.start()
        return self

    def _read(self) -> None:
        for text in self.proc.stdout:
            try:
                d = json.loads(text)
            except ValueError:
                continue
            if self.on_line is not None:
                self.on_line(text, d)
            with self._cv:
                event = d.get("event")
                self.counts[d.get("pin") if "pulse_us" in d else event] += 1
                if event == "at":  # a hundred a second: counted, not kept
                    self.at_ms = d["t_ms"]
                else:
                    if self.feed is not None and "pin" in d:
                        self.feed.append(d)
                    if self.keep:
                        self.lines.append(d)
                self._cv.notify_all()

    # -- the simulated MPU-6050 (--imu) -----------------------------------------------------

    def _tell(self, line: str) -> None:
        if self.proc is None or self.proc.stdin is None:
            raise SimError("the harness was started without --imu or --lockstep: it reads nothing from the host")
        with self._cv:
            self.proc.stdin.write(line + "\n")
            self.proc.stdin.flush()

    def set_imu(self, accel_m_s2, gyro_rad_s) -> None:
        """What the chip measures from now on, in its own axes: acceleration (m/s^2, +9.81 on z
        lying flat at rest) and angular rate (rad/s)."""
        values = [float(v) for v in (*accel_m_s2, *gyro_rad_s)]
        if len(values) != 6 or not all(math.isfinite(v) for v in values):
            raise ValueError(f"set_imu needs three finite accelerations and three rates, got {accel_m_s2!r}, {gyro_rad_s!r}")
        self._tell("imu " + " ".join(f"{v:.6g}" for v in values))

    def set_imu_counts(self, accel, gyro) -> None:
        """What the chip measures from now on as its counts at the firmware's ranges (+-4 g,
        +-500 deg/s; `bridge.protocol.ACCEL_LSB_PER_G`, ``GYRO_LSB_PER_DEG_S``), its own axes."""
        values = [int(v) for v in (*accel, *gyro)]
        if len(values) != 6 or not all(-32768 <= v <= 32767 for v in values):
            raise ValueError(f"set_imu_counts needs three and three int16 counts, got {accel!r}, {gyro!r}")
        self._tell("imu counts " + " ".join(map(str, values)))

    def run_to(self, t_ms: float) -> None:
        """(--lockstep) Let simulated time run up to t_ms; `wait_at` waits until it has."""
        self._tell(f"run {t_ms:.6f}")

    def wait_at(self, t_ms: float, timeout: float) -> bool:
        """(--lockstep) Wait until the harness says its simulated time reached t_ms."""
        return bool(self.wait_for(lambda: self.at_ms >= t_ms - 1e-3, timeout))

    def take_feed(self) -> list[dict]:
        """The pulse and "stopped" lines added to ``feed`` since the last call (``feed`` set to a
        list first), in order."""
        with self._cv:
            lines, self.feed = self.feed or [], []
        return lines

    def imu_present(self, present: bool) -> None:
        """Unplug (False) or plug in (True) the chip: unplugged it acknowledges nothing; plugged in
        again it starts asleep, as at power-up."""
        self._tell("imu present" if present else "imu missing")

    # -- what the harness measured ---------------------------------------------------------

    def pulses(self, pin: int, since_ms: float = 0.0) -> list[tuple[float, float]]:
        """(t_ms, pulse_us) of every pulse on pin from simulated time since_ms."""
        with self._cv:
            return [(d["t_ms"], d["pulse_us"]) for d in self.lines
                    if d.get("pin") == pin and "pulse_us" in d and d["t_ms"] >= since_ms]

    def events(self, name: str, since_ms: float = 0.0) -> list[dict]:
        with self._cv:
            return [d for d in self.lines if d.get("event") == name and d.get("t_ms", 0.0) >= since_ms]

    @property
    def now_ms(self) -> float:
        """The latest simulated time seen in a line."""
        with self._cv:
            return self.lines[-1]["t_ms"] if self.lines else 0.0

    def wait_for(self, cond: Callable[[], object], timeout: float):
        """Wait until cond() is truthy (checked at every new line); its last value."""
        end = time.monotonic() + timeout
        with self._cv:
            while True:
                v = cond()
                if v or time.monotonic() >= end or (self.proc is not None and self.proc.poll() is not None):
                    return v
                self._cv.wait(min(0.1, max(0.0, end - time.monotonic())))

    def open_port(self, url: str, **kw):
        """``serial.serial_for_url`` while the harness runs (the SerialLink's ``open_port``):
        once it has exited its pty is gone, and the kernel gives the number to the next pty
        opened (a terminal, say), which a link trying to reconnect must not open."""
        import serial

        if self.proc is None or self.proc.poll() is not None:
            code = None if self.proc is None else self.proc.returncode
            raise serial.SerialException(f"the simulated MCU on {self.pty} is not running (its harness exited with {code})")
        return serial.serial_for_url(url, **kw)

    def stop(self) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._reader is not None:
            self._reader.join(timeout=2)
        for f in (self.proc.stdout, self.proc.stderr, self.proc.stdin):
            if f is not None:
                try:
                    f.close()
                except OSError:  # the chip's feed, to a harness that has gone
                    pass
        return self.proc.returncode

    def __enter__(self) -> "SimLeg":
        return self.start() if self.proc is None else self

    def __exit__(self, *exc) -> None:
        self.stop()
