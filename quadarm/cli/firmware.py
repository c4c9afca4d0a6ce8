"""`quadarm firmware build|sim`: the leg firmware, built with avr-gcc and run in simavr."""

from __future__ import annotations

import json
import os
import sys
import threading

from bridge.sim import SimError, SimLeg, build
from quadarm.launch import serve

from .common import EXIT_OK, InputError


def cmd_firmware_build(args) -> int:
    try:
        out = build(("all",) if args.all else ("firmware", "harness"))
    except SimError as e:
        raise InputError(str(e)) from None
    sizes = [ln for ln in out.splitlines() if "Program:" in ln or "Data:" in ln]
    print("\n".join(sizes) or "firmware and harness are up to date")
    return EXIT_OK


def cmd_firmware_sim(args) -> int:
    """The leg firmware in the simulator: the pty path first, then the measured pulses."""
    if args.duration is not None and not args.duration > 0:
        raise InputError("--duration must be positive (seconds)")
    try:
        out = open(args.pulses, "w") if args.pulses else sys.stdout
    except OSError as e:
        raise InputError(f"cannot write the pulses to {args.pulses}: {e.strerror}") from None
    lock = threading.Lock()
    gone = threading.Event()  # whoever read the lines went away (quadarm firmware sim | head): stop, as a filter does

    def on_line(text, d):
        if args.leg:
            d = {"leg": args.leg, **d}
            text = json.dumps(d) + "\n"
        with lock:
            if gone.is_set():
                return
            try:
                out.write(text)
                out.flush()
            except BrokenPipeError:
                gone.set()

    harness_args = (["--changes-only"] if args.changes_only else []) + (["--cpu-load"] if args.cpu_load else [])
    try:
        build()
        sim = SimLeg(tuple(harness_args), on_line=on_line, keep=False).start()
    except SimError as e:
        raise InputError(str(e)) from None
    try:
        print(json.dumps({"pty": sim.pty, **({"leg": args.leg} if args.leg else {})}), flush=True)
        print(f"quadarm: leg firmware in simavr on {sim.pty}" + (f", pulses to {args.pulses}" if args.pulses else ""),
              file=sys.stderr, flush=True)
        serve(args.duration, until=lambda: sim.proc.poll() is not None or gone.is_set())
    finally:
        code = sim.stop()
        if out is not sys.stdout:
            out.close()
        elif gone.is_set():  # what is left in stdout's buffer cannot go anywhere either: not at exit either
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    if code not in (0, -15, None):
        print(f"quadarm: the harness exited with {code}", file=sys.stderr)
    return EXIT_OK


def add_commands(sub, common) -> None:
    fw = sub.add_parser("firmware", help="the leg firmware: build it, run it in the simulator")
    fwsub = fw.add_subparsers(dest="firmware_command", required=True, metavar="FIRMWARE_COMMAND")
    fb = fwsub.add_parser("build", help="build the firmware and the simulator harness (make -C firmware)")
    fb.add_argument("--all", action="store_true", help="also the host-side C tests")
    fb.set_defaults(func=cmd_firmware_build)
    fs = fwsub.add_parser("sim", help="run the firmware in simavr: prints the pty path, then the measured pulses as JSON lines")
    fs.add_argument("--leg", choices=("fl", "fr", "rl", "rr"), help="label the lines with this leg")
    fs.add_argument("--pulses", metavar="FILE", help="write the pulse lines to FILE instead of standard output")
    fs.add_argument("--duration", type=float, help="seconds (default: until Ctrl-C / SIGTERM)")
    fs.add_argument("--changes-only", action="store_true", help="a line only when a width changes (and a heartbeat)")
    fs.add_argument("--cpu-load", action="store_true", help="also the MCU's interrupt load, a line per 20 ms")
    fs.set_defaults(func=cmd_firmware_sim)
