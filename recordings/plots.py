"""Pictures of a recorded walk (`quadarm plot RECORDING --out DIR`, docs/walking.md): the gait
timing diagram (when each foot is in stance, from the planner's foot targets) and the static
stability margin over time (the planner's ``margin_mm``, and the physics world's measured
``support_margin_mm`` when the recording holds it).

matplotlib only, read straight from the MCAP file: no rerun, no bus.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core import messages as m

FORMATS = ("png", "svg")


class PlotError(ValueError):
    """The recording cannot be read or holds nothing to plot."""


@dataclass
class Walk:
    """A recorded walk of one robot: per planner tick, the time since the first tick (s), the
    gait, each leg's contact (in m.LEGS order) and the margin; the measured margin of the
    physics world where recorded."""

    robot: str | None  # its namespace, None for the robot with none
    t_s: np.ndarray
    gait: list[str]
    mode: list[str]
    contact: np.ndarray  # (ticks, 4) bool
    margin_mm: np.ndarray
    sim_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sim_margin_mm: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def stance_runs(self, leg: int) -> list[tuple[float, float]]:
        """(start, duration) s of each stance phase of one leg: what the timing diagram draws."""
        c = self.contact[:, leg].astype(np.int8)
        edges = np.flatnonzero(np.diff(np.concatenate(([0], c, [0]))))
        ends = np.append(self.t_s, self.t_s[-1] + (self.t_s[-1] - self.t_s[-2] if len(self.t_s) > 1 else 0.01))
        return [(float(ends[a]), float(ends[b] - ends[a])) for a, b in zip(edges[::2], edges[1::2])]

    def gait_spans(self) -> list[tuple[str, float, float]]:
        """(gait, start, end) s of each stretch the planner walked one gait (stand and halt apart)."""
        labels = [g if md == "walk" else md for g, md in zip(self.gait, self.mode)]
        out = []
        start = 0
        for i in range(1, len(labels) + 1):
            if i == len(labels) or labels[i] != labels[start]:
                end = self.t_s[i] if i < len(labels) else self.t_s[-1]
                out.append((labels[start], float(self.t_s[start]), float(end)))
                start = i
        return out


def read_walk(path: str | Path, source: str | None = None) -> Walk:
    """The planner's ticks (and the physics world's states) of one robot in a recording.
    ``source``: the robot's namespace ("" for the robot with none); needed only when the
    recording holds several robots' targets."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    targets: dict[str | None, list[tuple[int, m.FootTargets]]] = {}
    sims: dict[str | None, list[tuple[int, m.SimState]]] = {}
    try:
        with open(path, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
                topic = m.topic_for_key(channel.topic)
                if topic is not m.GAIT_TARGETS and topic is not m.SIM_STATE:
                    continue
                ns = m.split_key(channel.topic)[0]
                try:
                    msg = m.decode(message.data, topic.type)
                except m.DecodeError:
                    continue  # a malformed message on the bus was recorded as it came
                (targets if topic is m.GAIT_TARGETS else sims).setdefault(ns, []).append((message.log_time, msg))
    except FileNotFoundError:
        raise PlotError(f"recording {path} does not exist") from None
    except (McapError, OSError, ValueError) as e:
        raise PlotError(f"{path} is not an MCAP recording quadarm can read ({e}); quadarm recover fixes one cut off") from None
    if not targets:
        raise PlotError(f"{path} holds no foot targets ({m.GAIT_TARGETS.key}): nothing walked while it recorded")
    names = ", ".join(n or "(no namespace)" for n in targets)
    if source is not None:
        ns = source or None
        if ns not in targets:
            raise PlotError(f"{path} holds no foot targets of robot {source or '(no namespace)'}; it has {names}")
    elif len(targets) > 1:
        raise PlotError(f"{path} holds several robots ({names}): choose one with --source (\"\" for the one with no namespace)")
    else:
        ns = next(iter(targets))
    ticks = targets[ns]
    t0 = ticks[0][0]
    sim = sims.get(ns, [])
    return Walk(
        robot=ns,
        t_s=np.array([(t - t0) / 1e9 for t, _ in ticks]),
        gait=[msg.gait for _, msg in ticks],
        mode=[msg.mode for _, msg in ticks],
        contact=np.array([[getattr(msg.contact, n) for n in m.LEGS] for _, msg in ticks], dtype=bool),
        margin_mm=np.array([msg.margin_mm for _, msg in ticks], dtype=float),
        sim_t_s=np.array([(t - t0) / 1e9 for t, _ in sim]),
        sim_margin_mm=np.array([s.support_margin_mm for _, s in sim], dtype=float),
    )


_GAIT_COLORS = {"trot": "#dde8f6", "crawl": "#e6f2dc", "stand": "#f2f2f2", "halt": "#f6dede"}


def _shade(ax, walk: Walk, label: bool) -> None:
    for gait, a, b in walk.gait_spans():
        ax.axvspan(a, b, color=_GAIT_COLORS.get(gait, "#f2f2f2"), zorder=0)
        if label:
            ax.text((a + b) / 2, 1.0, gait, transform=ax.get_xaxis_transform(), ha="center", va="bottom", fontsize=9)


def plot_walk(walk: Walk, out: str | Path, fmt: str = "png") -> list[Path]:
    """gait-timing.FMT and margin.FMT in the folder ``out``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if fmt not in FORMATS:
        raise PlotError(f"format {fmt!r}: allowed {', '.join(FORMATS)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    who = f" of robot {walk.robot}" if walk.robot else ""
    files = []
    with plt.rc_context({"svg.fonttype": "none", "svg.hashsalt": "quadarm-plot", "font.size": 9}):
        fig, ax = plt.subplots(figsize=(11, 3.2))
        _shade(ax, walk, label=True)
        for row, n in enumerate(m.LEGS):
            ax.broken_barh(walk.stance_runs(row), (row - 0.35, 0.7), facecolors="#404040")
        ax.set_yticks(range(len(m.LEGS)), list(m.LEGS))
        ax.set_ylim(len(m.LEGS) - 0.5, -0.5)
        ax.set_xlim(walk.t_s[0], walk.t_s[-1])
        ax.set_xlabel("time since the first planner tick (s)")
        ax.set_title(f"gait timing{who}: each foot's stance (dark) and swing (gaps), from the planner's foot targets", pad=16)
        files.append(out / f"gait-timing.{fmt}")
        _save(fig, files[-1])

        fig, ax = plt.subplots(figsize=(11, 3.2))
        _shade(ax, walk, label=True)
        ax.plot(walk.t_s, walk.margin_mm, color="#2050c0", linewidth=1.2, label="planned (margin_mm of the foot targets)")
        if len(walk.sim_t_s):
            ax.plot(walk.sim_t_s, walk.sim_margin_mm, color="#c05010", linewidth=1.0,
                    label="measured in the physics world (support_margin_mm)")
        ax.axhline(0, color="#888888", linewidth=0.8)
        ax.set_xlim(walk.t_s[0], walk.t_s[-1])
        ax.set_xlabel("time since the first planner tick (s)")
        ax.set_ylabel("margin (mm)")
        ax.set_title(f"static stability margin{who}: the mass centre's distance inside the feet in stance "
                     "(negative: outside)", pad=16)
        ax.legend(loc="lower right", fontsize=8)
        files.append(out / f"margin.{fmt}")
        _save(fig, files[-1])
    return files


def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig.savefig(path, metadata={"Date": None} if path.suffix == ".svg" else {"Software": None}, bbox_inches="tight", dpi=110)
    plt.close(fig)
