"""`quadarm plot RECORDING --out DIR`: the gait timing diagram and the stability margin of a
recorded walk (recordings/plots.py)."""

from __future__ import annotations

from .common import EXIT_OK, InputError, output_dir
from .recordings import refuse_unreadable


def cmd_plot(args) -> int:
    from recordings import plots

    refuse_unreadable(args.recording)
    output_dir(args.out, "--out")
    try:
        walk = plots.read_walk(args.recording, args.source)
        files = plots.plot_walk(walk, args.out, args.format)
    except plots.PlotError as e:
        raise InputError(str(e)) from None
    spans = ", ".join(f"{g} {a:.1f}-{b:.1f} s" for g, a, b in walk.gait_spans())
    print(f"{args.recording}: {len(walk.t_s)} planner ticks over {walk.t_s[-1]:.1f} s ({spans}); "
          f"margin {walk.margin_mm.min():.1f}..{walk.margin_mm.max():.1f} mm"
          + (f", measured {walk.sim_margin_mm.min():.1f}..{walk.sim_margin_mm.max():.1f} mm" if len(walk.sim_t_s) else ""))
    for f in files:
        print(f"wrote {f}")
    return EXIT_OK


def add_commands(sub, common) -> None:
    from recordings.plots import FORMATS

    p = sub.add_parser("plot", help="the gait timing diagram and the stability margin of a recording, as pictures")
    p.add_argument("recording", metavar="RECORDING", help="an MCAP recording (quadarm walk, quadarm record)")
    p.add_argument("--out", default=".", metavar="DIR", help="the folder for gait-timing.FMT and margin.FMT (default: here)")
    p.add_argument("--format", default="png", choices=FORMATS, help="png (default) or svg")
    p.add_argument("--source", metavar="NAMESPACE", help='the robot to plot when the recording holds several ("" for the one with no namespace)')
    p.set_defaults(func=cmd_plot)
