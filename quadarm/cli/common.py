"""What every command group of the CLI shares: exit codes, the input error, rows of numbers
from the command line or standard input, CSV/JSON tables, and the bus for one command."""

from __future__ import annotations

import csv
import json
import math
import sys
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from core import spec
from core.bus import BusOptions, Node, open_session

# numpy, the robot's model and the serial ports are imported by the commands that use them: a
# command that needs none of them (router, estop, secure, record) starts in half the time
if TYPE_CHECKING:
    import numpy as np

    from gait.robot import Robot

EXIT_OK, EXIT_FAIL = 0, 2
EXIT_BUG = 1  # an error quadarm did not foresee (quadarm.cli.main says it in one line)


class InputError(ValueError):
    pass


# --- input rows ---------------------------------------------------------------------------


def read_rows(values: list[str], names: tuple[str, ...], stream=None) -> np.ndarray:
    """Numbers from the command line (exactly len(names)) or, for "-", one row per line of
    the stream (comma or space separated; blank lines, '#' comments and a header line of the
    column names are skipped). Raises InputError naming every malformed line."""
    import numpy as np

    n = len(names)
    if values != ["-"]:
        if len(values) != n:
            raise InputError(f"expected {n} numbers ({' '.join(names)}) or '-' for standard input, got {len(values)}")
        return np.array([[number(v, names[i], "argument") for i, v in enumerate(values)]])
    rows, errors = [], []
    stream = stream if stream is not None else sys.stdin
    first = True
    for lineno, line in enumerate(stream, 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        fields = text.replace(",", " ").split()
        if first and [f.lower() for f in fields] == list(names):
            first = False
            continue  # a header line, before any data
        first = False
        if len(fields) != n:
            errors.append(f"line {lineno}: expected {n} numbers ({' '.join(names)}), got {len(fields)}: {line.strip()!r}")
            continue
        try:
            rows.append([number(f, names[i], f"line {lineno}") for i, f in enumerate(fields)])
        except InputError as e:
            errors.append(str(e))
    if errors:
        raise InputError("malformed input:\n  " + "\n  ".join(errors))
    if not rows:
        raise InputError("no rows on standard input")
    return np.array(rows, dtype=float)


def number(text: str, name: str, where: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise InputError(f"{where}: {name} must be a number, got {text!r}") from None


# --- output -------------------------------------------------------------------------------


def fmt(v) -> str:
    import numpy as np

    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if v is None:
        return ""
    if isinstance(v, float) and not math.isfinite(v):
        return ""
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.6f}"
    return str(v)


def write_table(header: list[str], rows: list[list], as_json: bool, out=None) -> None:
    out = out if out is not None else sys.stdout
    if as_json:
        for r in rows:
            rec = {h: (None if isinstance(v, float) and not math.isfinite(v) else v) for h, v in zip(header, r)}
            out.write(json.dumps(rec) + "\n")
        return
    w = csv.writer(out, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow([fmt(v) for v in r])


PICTURE_SUFFIXES = (".png", ".svg", ".pdf", ".jpg")  # what matplotlib writes with what it ships


def output_file(path: str | Path, option: str, suffixes: tuple[str, ...] | None = None) -> Path:
    """The file an option writes, checked before any work: its suffix one of ``suffixes``
    (when given: the suffix chooses the format), and its folder made (as ``record --out``'s)."""
    p = Path(path)
    if suffixes is not None and p.suffix.lower() not in suffixes:
        raise InputError(f"{option} {path}: the suffix chooses the format, one of {', '.join(suffixes)}")
    if p.is_dir():
        raise InputError(f"{option} {path} is a folder: give a file name in it")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{option} {path}: cannot make its folder {p.parent}: {e.strerror or e}") from None
    return p


def output_dir(path: str | Path, option: str) -> Path:
    """The folder an option writes its files into, made (with its parents) before any work."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"{option} {path} is a file: give a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{option} {path}: cannot make the folder: {e.strerror or e}") from None
    return p


def check_ports(ports: dict[str, str]) -> None:
    """Refuse serial devices that are not there or may not be opened, all in one line (ports:
    per leg, its port), before anything starts waiting for them."""
    from bridge.serial_link import PORT_PROBLEMS, port_problem

    bad: dict[str, list[str]] = {}
    for leg, url in ports.items():
        why = port_problem(url)
        if why is not None:
            bad.setdefault(why, []).append(f"{url} ({leg})" if leg else url)
    if bad:
        raise InputError("; ".join(f"{why}: {', '.join(urls)} ({PORT_PROBLEMS[why]})" for why, urls in bad.items()))


def finite(**values) -> None:
    """Refuse a value given as a non-finite number: finite(**{"--vx": v}) names the option."""
    for name, v in values.items():
        if v is not None and not math.isfinite(v):
            raise InputError(f"{name} must be a finite number")


# --- the robot of a command ------------------------------------------------------------------


def robot_spec(args, warn_calibration: bool = True) -> spec.RobotSpec:
    """The robot description of --robot (the default one without it), read once per command:
    the bus's namespace, the robot, the recorder all take this one. A leg whose calibration file
    is missing is said in a warning line (its servos run with no trim)."""
    if getattr(args, "robot_spec", None) is None:
        args.robot_spec = spec.load(getattr(args, "robot", None))
        missing = args.robot_spec.missing_calibrations()
        if missing and warn_calibration:
            print(f"quadarm: warning: no calibration file for leg {', '.join(missing)} "
                  f"({', '.join(str(p) for p in missing.values())}): "
                  f"{'its' if len(missing) == 1 else 'their'} servos run with no trim; `quadarm leg calibrate --leg NAME "
                  "--port URL` writes one", file=sys.stderr)
    return args.robot_spec


def robot_of(args, warn_calibration: bool = True) -> Robot:
    """The `gait.robot.Robot` of the command's robot description (``warn_calibration`` False: a
    command that moves no servo, so a missing calibration file is no concern of its own)."""
    from gait.robot import Robot

    return Robot.from_spec(robot_spec(args, warn_calibration))


# --- the bus for one command ----------------------------------------------------------------


def bus_options(args) -> BusOptions:
    """The command's bus options; its namespace is --namespace, else (for a command that takes
    --robot) the robot description's, else none. With --all-robots there is none, and
    --namespace is refused."""
    opts = BusOptions.from_args(args)
    if getattr(args, "all_robots", False):
        if opts.namespace is not None:
            raise InputError(f"--namespace {opts.namespace} and --all-robots: give one robot or every robot, not both")
        return opts
    if opts.namespace is None and hasattr(args, "robot"):
        opts = replace(opts, namespace=robot_spec(args).namespace)
    return opts


@contextmanager
def bus_session(args):
    """A session opened as the command's bus options say, closed whatever happens."""
    session = open_session(bus_options(args))
    try:
        yield session
    finally:
        session.close()


@contextmanager
def bus_node(args, name: str):
    """A node named name on its own session (the command's bus options), both closed whatever
    happens: the shape of every command that says something to the running robot."""
    with bus_session(args) as session:
        node = Node(session, name)
        try:
            yield node
        finally:
            node.close()


def say(text: str) -> None:
    """A line for the person at a command that talks to the robot (what its nodes do meanwhile)."""
    print(f"quadarm: {text}", file=sys.stderr, flush=True)


def rerun_stream(rrd: str | None, app: str = "quadarm"):
    """A rerun recording stream writing to rrd, or spawning the viewer (needs a screen)."""
    import os

    import rerun as rr

    if rrd is not None:
        output_file(rrd, "--rrd")
    stream = rr.RecordingStream(app)
    if rrd is not None:
        stream.save(rrd)
    elif os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        stream.spawn()
    else:
        raise InputError("no screen to show the rerun viewer on: give --rrd FILE to write a recording instead")
    return stream
