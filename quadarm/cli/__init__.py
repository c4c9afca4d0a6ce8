"""The `quadarm` command line: one module per command group, each with an `add_commands` that
builds its part of the parser. Degrees at this edge (``--rad`` where offered), millimetres.
A command's exit status is 0 when it did what was asked, 2 when the input was wrong or the
robot refused (one line on standard error says why), 130 after Ctrl-C or SIGTERM, and 1 for an
error quadarm did not foresee (a bug: one line naming it; ``--debug`` or ``QUADARM_DEBUG=1``
shows its traceback, as it does for the errors of bad input).

rerun and MuJoCo are imported only by the commands that use them: they take a second to import.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys

# nothing else at the top: a Ctrl-C while the parts are still importing (a second or two on a
# small board) is caught by main() and ends with a line, not a traceback

# the command groups in the order of `quadarm --help`: (module, the commands it adds)
GROUPS = (
    ("leg", ("leg",)),
    ("robot", ("walk", "node", "router", "estop", "pose", "teleop")),
    ("robots", ("robots",)),
    ("secure", ("secure",)),
    ("recordings", ("record", "recover", "replay", "view")),
    ("info", ("urdf", "topics")),
    ("ros2", ("ros2",)),
    ("firmware", ("firmware",)),
    ("hardware", ("hardware",)),
    ("plot", ("plot",)),
    ("web", ("web",)),
    ("sim", ("sim",)),
)


def _common() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--robot", metavar="FILE", help="robot description TOML (default: the seed arm that ships with quadarm)")
    common.add_argument("--calibration", metavar="FILE", help="a calibration file (servo trims) to use instead of the leg's own")
    common.add_argument("--leg", metavar="NAME", help="which of the robot's legs (its calibration); default: the nominal leg, no trims")
    return common


class Parser(argparse.ArgumentParser):
    """argparse, taking every number as a value: -inf, -1e5 and -.5 are numbers, not unknown
    options (argparse's own test knows only -5 and -.5). The subcommands' parsers are of this
    class too (add_subparsers makes its parsers of the parent's class)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$|^-(inf|infinity|nan)$", re.I)


DEBUG_ENV = "QUADARM_DEBUG"


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The whole parser; given the command line, only the group of its command (each group
    imports what its commands need, most of quadarm: a command starts sooner without the others).
    A command line without a known command (``--help``, a typo) gets them all."""
    from core import __version__

    common = _common()
    p = Parser(prog="quadarm", description="Open software for four-legged robots built from hobby servos.")
    p.add_argument("--version", action="version", version=f"quadarm {__version__}")
    p.add_argument("--debug", action="store_true", help=f"show the Python traceback of an error (or set {DEBUG_ENV}=1)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    # the top level's own options take no value: the first word that is not one is the command
    command = next((a for a in argv or () if not a.startswith("-")), None)
    groups = [g for g in GROUPS if command in g[1]] or GROUPS
    for module, commands in groups:
        importlib.import_module(f"{__name__}.{module}").add_commands(sub, common)
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:  # a command that has nothing to close or sum up yet (still importing)
        print("quadarm: interrupted", file=sys.stderr)
        return 130


def _main(argv: list[str] | None) -> int:
    from core.bus import BusError, set_switch_interval
    from core.spec import DescriptionError
    from core.secure import SecureError

    from .common import EXIT_BUG, EXIT_FAIL, EXIT_OK, InputError

    argv = sys.argv[1:] if argv is None else argv
    args = build_parser(argv).parse_args(argv)
    debug = args.debug or os.environ.get(DEBUG_ENV, "") not in ("", "0")
    set_switch_interval()  # a tick waits at most 0.5 ms for a busy thread to hand over the interpreter
    try:
        return args.func(args)
    except (InputError, DescriptionError, SecureError, BusError) as e:
        if debug:
            import traceback

            traceback.print_exc()
        print(f"quadarm: error: {e}", file=sys.stderr)
        return EXIT_FAIL
    except BrokenPipeError:
        return EXIT_OK
    except Exception as e:  # not foreseen: a bug, said in one line (the traceback with --debug)
        if debug:
            raise
        print(f"quadarm: internal error: {type(e).__name__}: {e} (a bug in quadarm: run it again with --debug, "
              f"or {DEBUG_ENV}=1, for the traceback, and report it)", file=sys.stderr)
        return EXIT_BUG


if __name__ == "__main__":
    sys.exit(main())
