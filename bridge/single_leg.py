"""One leg driven directly over its serial line, without the bus: play a planned trajectory
(`leg.motion.plan_line`, `leg.writing.plan_writing`: every sample has passed IK, the joint
limits and the envelope), and calibrate the servo trims by hand with the leg held at its home
pose. ``port`` is any pyserial URL, or ``sim`` for the firmware in the simulator.
"""

from __future__ import annotations

import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.spec import JOINTS, MAX_TRIM_DEG

from .serial_link import LinkError, LinkSettings, SerialLink


class LegPortError(RuntimeError):
    """The leg's port could not be opened, or its firmware refused the handshake."""


@contextmanager
def leg_port(port: str, k, settings: LinkSettings, connect_timeout_s: float = 10.0, log=None):
    """A connected, configured SerialLink to the leg at ``port`` (``sim``: a simulated
    microcontroller started for it, yielded as ``link.sim``), closed on exit."""
    sim = None
    log = log or (lambda kind, msg, level="info": print(f"quadarm: {msg}", file=sys.stderr, flush=True))
    try:
        if port == "sim":
            from .sim import SimError, SimLeg, build

            try:
                build()
                sim = SimLeg(("--changes-only",)).start()
            except SimError as e:
                raise LegPortError(str(e)) from None
            port = sim.pty
            log("sim", f"simulated leg firmware on {port}")
        kw = {"open_port": sim.open_port} if sim is not None else {}
        link = SerialLink.for_kinematics(port, k, settings, on_event=log, **kw).start()
        link.sim = sim
        try:
            try:
                if not link.wait_connected(connect_timeout_s):
                    raise LegPortError(f"no leg firmware answered at {port} in {connect_timeout_s:g} s"
                                       + (f" ({link.problem})" if link.problem else ""))
            except LinkError as e:
                raise LegPortError(str(e)) from None
            yield link
        finally:
            link.close()
    finally:
        if sim is not None:
            sim.stop()


@dataclass
class PlayResult:
    samples: int
    acked: bool
    late_ms_max: float  # how late the worst sample was handed to the link
    rtt_ms: float | None
    timeouts: int


def play(link: SerialLink, k, trajectory, ack_timeout_s: float = 2.0, first_seq: int = 0) -> PlayResult:
    """Send each sample of a trajectory at its time (``t_s``), as pulses of k's servo map."""
    pulses = k.pulse_us(trajectory.angles)  # the servo range is checked here once more
    t0 = time.monotonic()
    late = 0.0
    for i, (t, p) in enumerate(zip(trajectory.t_s, pulses)):
        delay = t0 + float(t) - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        late = max(late, -delay)
        link.command(p, first_seq + i)
    last = first_seq + len(pulses) - 1
    end = time.monotonic() + ack_timeout_s
    while link.acked_seq != last and time.monotonic() < end:
        time.sleep(0.005)
    return PlayResult(len(pulses), link.acked_seq == last, late * 1e3, link.rtt_ms, link.timeouts)


# --- calibration ------------------------------------------------------------------------------

CALIBRATION_HEADER = ("# Servo calibration of one leg: the trim of each servo in degrees, added to the joint's\n"
                      "# offset_deg in the robot description. Written by `quadarm leg calibrate`; edit by hand too.\n")
KEYS = {"+": 1.0, "=": 1.0, "-": -1.0, "]": 0.1, "[": -0.1}
HELP = "keys: 1 2 3 select the joint, + / - one degree, ] / [ a tenth, 0 zero it, s save, q quit"


def write_calibration(path: Path, trims_deg: dict[str, float]) -> None:
    body = ", ".join(f"{j} = {float(round(trims_deg.get(j, 0.0), 3))!r}" for j in JOINTS)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(CALIBRATION_HEADER + f"trim_deg = {{ {body} }}\n")


class Calibrator:
    """Holds the leg at its home pose with the trims being edited, resending the pulses so the
    firmware never falls silent (hold, relax) while a person looks at the leg."""

    def __init__(self, link: SerialLink, k, trims_deg: dict[str, float], path: Path, out=None, resend_s: float = 0.1):
        self.link = link
        self.k = k
        self.trims = {j: float(trims_deg.get(j, 0.0)) for j in JOINTS}
        self.path = path
        self.out = out or sys.stderr
        self.joint = 0
        self.saved = False
        self.resend_s = resend_s
        self._seq = 0
        self._lock = threading.Lock()  # the keys and the resend thread both send
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._hold, name="calibrate", daemon=True)

    def pulses(self, trims: dict[str, float] | None = None) -> np.ndarray:
        """The home pose's pulses with these trims (default the current ones); raises
        ValueError when the home pose would need a servo past its range."""
        servos = self.k.servos.with_trims(self.trims if trims is None else trims)
        return servos.pulse_us(servos.servo_deg(self.k.home))

    def _set(self, j: str, value: float) -> None:
        trims = dict(self.trims, **{j: value})
        if abs(value) > MAX_TRIM_DEG:
            self.say(f"trim of {j} stays {self.trims[j]:+.1f} deg: at most +-{MAX_TRIM_DEG:g} deg (move the horn one spline instead)")
            return
        try:
            self.pulses(trims)
        except ValueError as e:
            self.say(f"trim of {j} stays {self.trims[j]:+.1f} deg: with {value:+.1f} the home pose needs {e}")
            return
        self.trims = trims
        self._send()

    def _send(self) -> None:
        with self._lock:
            self._seq += 1
            self.link.command(self.pulses(), self._seq)

    def _hold(self) -> None:
        while not self._stop.wait(self.resend_s):
            self._send()

    def say(self, text: str) -> None:
        print(text, file=self.out, flush=True)

    def state(self) -> str:
        p = self.pulses()
        return "  ".join(f"{'>' if i == self.joint else ' '}{j} {self.trims[j]:+.1f} deg ({p[i]:.0f} us)" for i, j in enumerate(JOINTS))

    def key(self, ch: str) -> bool:
        """Handle one key; False when the person quits."""
        j = JOINTS[self.joint]
        if ch in "123":
            self.joint = int(ch) - 1
        elif ch in KEYS:
            self._set(j, round(self.trims[j] + KEYS[ch], 3))
        elif ch == "0":
            self._set(j, 0.0)
        elif ch == "s":
            write_calibration(self.path, self.trims)
            self.saved = True
            self.say(f"saved {self.path}")
            return True
        elif ch == "q":
            return False
        elif ch.strip():
            self.say(f"unknown key {ch!r}; {HELP}")
            return True
        else:
            return True
        self.say(self.state())
        return True

    def run(self, keys) -> None:
        """Drive it with an iterable of keys (single characters)."""
        self._send()
        self._thread.start()
        self.say(f"holding {self.k.name} at home {np.degrees(self.k.home).round(1).tolist()} deg; {HELP}")
        self.say(self.state())
        try:
            for ch in keys:
                if not self.key(ch):
                    break
        finally:
            self._stop.set()
            self._thread.join(timeout=1.0)
            # the newest pulses are in the mailbox: see them acknowledged before the port closes
            end = time.monotonic() + 1.0
            while self.link.acked_seq != self._seq and time.monotonic() < end:
                time.sleep(0.005)
        if not self.saved:
            self.say(f"quit without saving: {self.path} unchanged")


def keys_from(stream):
    """Single keys from a terminal (no Enter needed), or the characters of each line of a
    pipe or file (a scripted session)."""
    if stream.isatty():
        import termios
        import tty

        fd = stream.fileno()
        old = termios.tcgetattr(fd)
        try:
            tty.setcbreak(fd)
            while True:
                ch = stream.read(1)
                if not ch:
                    return
                yield ch
        finally:
            termios.tcsetattr(fd, termios.TCSADRAIN, old)
    else:
        for line in stream:
            yield from line.strip()
