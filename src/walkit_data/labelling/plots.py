"""The per-trial timeline figure: labels as coloured bands, foot contacts, v and w, transitions."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from matplotlib.ticker import FixedLocator, MaxNLocator

from walkit_data import palette
from walkit_data.contracts import CLASS_NAMES, CONTACT_COLUMNS, NO_LABEL, NS_PER_S
from walkit_data.labelling import intervals, kinematics
from walkit_data.labelling.labels import TrialLabels
from walkit_data.labelling.sources import LabelSource
from walkit_data.labelling.trial import SyncedTrial

ORIGIN_COLOURS: dict[str, str] = {
    LabelSource.XSENS: "#222222",
    LabelSource.XSENS_RULE: "#555555",
    LabelSource.KINEMATICS: "#8172b2",
    LabelSource.FUSION: "#c44e52",
    LabelSource.JOY: "#c44e52",
    LabelSource.VEL: "#c44e52",
    LabelSource.NONE: "#ff0000",
}


def _runs(values: npt.NDArray[np.int64]) -> list[tuple[int, int, int]]:
    change = np.flatnonzero(values[1:] != values[:-1]) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change, [len(values)]))
    return [(int(s), int(e), int(values[s])) for s, e in zip(starts, ends, strict=True)]


_Seconds = Callable[[npt.NDArray[np.int64] | int], npt.NDArray[np.float64]]
_STREAMS: tuple[tuple[str, str], ...] = (
    ("label", "final"),
    ("label_xsens", "Xsens"),
    ("label_vel", "VEL"),
    ("label_joy", "JOY"),
)


def plot_timeline(trial: SyncedTrial, labels: TrialLabels, path: Path) -> None:
    """Draw the trial's timeline into a PNG file.

    Args:
        trial: the synced trial (frames, Xsens samples).
        labels: its labels.
        path: the PNG to write (the caller makes it atomic).
    """
    t0 = int(labels.labels["t_ns"].iloc[0])

    def sec(x: npt.NDArray[np.int64] | int) -> npt.NDArray[np.float64]:
        return np.asarray((np.asarray(x, dtype=np.int64) - t0) / NS_PER_S, dtype=np.float64)

    ts = sec(labels.labels["t_ns"].to_numpy(np.int64))
    dt = float(np.median(np.diff(ts))) if len(ts) > 1 else 1 / 30
    fig = Figure(figsize=(11, 6.4), dpi=72)
    FigureCanvasAgg(fig)
    axes = _layout(fig, ts, dt)
    _draw_label_bands(axes[0], labels, ts, dt)
    _draw_contacts(axes[1], trial, labels, sec)
    _draw_speeds(axes[2], ts, trial, "v", palette.TRACES["v"].hex, "v (m/s)")
    _draw_speeds(axes[3], ts, trial, "w", palette.TRACES["w"].hex, "w (rad/s)")
    xs = trial.xsens
    if labels.heading is not None and xs is not None and len(xs) > 2:
        tx = sec(xs["t_ns"].to_numpy(np.int64))
        rate = kinematics.heading_rate(labels.heading, tx)
        yaw_colour = palette.TRACES["yaw_rate"].hex
        axes[3].plot(tx, rate, color=yaw_colour, lw=0.8, label="pelvis yaw rate")
    axes[3].set_ylabel("w (rad/s)")
    axes[3].set_xlabel("time since the first frame (s)")
    axes[3].legend(fontsize=7, loc="upper right", frameon=False)
    intervals.shade_intervals(axes, labels.transitions, t0)  # the 95 % band of each transition
    _draw_transitions(axes, labels, sec)
    for a in axes[2:]:
        a.yaxis.set_major_locator(MaxNLocator(3))
    axes[0].set_title(f"{trial.name}", loc="left", fontsize=10)
    fig.savefig(path, format="png", dpi=72)


def _layout(fig: Figure, ts: npt.NDArray[np.float64], dt: float) -> list[Axes]:
    """Four stacked axes sharing the time range, ticks on the bottom one only.

    A fixed layout and fixed tick locators: tight_layout and automatic ticks were most of the
    drawing time, and the report draws one figure per trial.
    """
    heights = [1.6, 1.1, 1.0, 1.0]
    left, right, bottom, top, gap = 0.08, 0.985, 0.08, 0.93, 0.02
    unit = (top - bottom - gap * 3) / sum(heights)
    axes = []
    y = top
    for h in heights:
        y -= h * unit
        axes.append(fig.add_axes((left, y, right - left, h * unit)))
        y -= gap
    span = float(ts[-1] - ts[0]) if len(ts) > 1 else 1.0
    step = 5.0 if span <= 60 else 10.0 * max(1, round(span / 120))
    ticks = FixedLocator(np.arange(0.0, ts[-1] + step, step).tolist())
    for a in axes:
        a.set_xlim(float(ts[0]), float(ts[-1]) + dt)
        if a is axes[-1]:
            a.xaxis.set_major_locator(ticks)
        else:
            a.set_xticks([])  # every tick is several artists; the bottom axis carries the scale
    return axes


def _draw_label_bands(
    ax: Axes, labels: TrialLabels, ts: npt.NDArray[np.float64], dt: float
) -> None:
    """The final, Xsens, VEL and JOY labels as coloured bands, with the class legend."""
    for row, (column, _) in enumerate(_STREAMS):
        values = labels.labels[column].to_numpy(np.int64)
        bars: dict[int, list[tuple[float, float]]] = {}
        for s, e, v in _runs(values):
            end = ts[e - 1] + dt
            bars.setdefault(v, []).append((float(ts[s]), float(end - ts[s])))
        for v, spans in bars.items():
            ax.broken_barh(spans, (row + 0.1, 0.8), facecolors=palette.class_hex(v))
    ax.set_yticks([i + 0.5 for i in range(len(_STREAMS))], [n for _, n in _STREAMS])
    ax.set_ylim(0, len(_STREAMS))
    classes = [*range(len(CLASS_NAMES)), NO_LABEL]
    handles = [Rectangle((0, 0), 1, 1, color=palette.class_hex(c)) for c in classes]
    ax.legend(
        handles,
        [*CLASS_NAMES, "none"],
        ncol=5,
        loc="lower right",
        bbox_to_anchor=(1.0, 1.0),
        fontsize=8,
        frameon=False,
    )


def _draw_contacts(ax: Axes, trial: SyncedTrial, labels: TrialLabels, sec: _Seconds) -> None:
    """Foot contacts at the Xsens rate, dropouts shaded."""
    xs = trial.xsens
    if xs is not None and len(xs):
        tx = sec(xs["t_ns"].to_numpy(np.int64))
        dx = float(np.median(np.diff(tx))) if len(tx) > 1 else 1 / 60
        for row, column in enumerate(CONTACT_COLUMNS):
            values = xs[column].to_numpy(np.int64)
            spans = [
                (float(tx[s]), float(tx[e - 1] + dx - tx[s])) for s, e, v in _runs(values) if v == 1
            ]
            ax.broken_barh(spans, (3 - row + 0.15, 0.7), facecolors=palette.CONTACT.hex)
        d = labels.dropouts
        for a, b in zip(d.get("start_ns", []), d.get("end_ns", []), strict=True):
            span = (float(sec(int(a))), float(sec(int(b))))
            ax.axvspan(*span, color=palette.DROPOUT.hex, alpha=0.35, lw=0)
    else:
        ax.text(0.5, 0.5, "no Xsens recording", transform=ax.transAxes, ha="center")
    ax.set_yticks([3.5, 2.5, 1.5, 0.5], list(CONTACT_COLUMNS))
    ax.set_ylim(0, 4)


def _draw_speeds(
    ax: Axes, ts: npt.NDArray[np.float64], trial: SyncedTrial, which: str, colour: str, unit: str
) -> None:
    """The walker's reference (`v_ref` or `w_ref`) and, where recorded, its odometry."""
    frames = trial.frames
    ax.plot(ts, frames[f"{which}_ref"].to_numpy(np.float64), color=colour, lw=1.2,
            label=f"{which} ref")  # fmt: skip
    if f"{which}_odom" in frames:
        ax.plot(
            ts,
            frames[f"{which}_odom"].to_numpy(np.float64),
            color=colour,
            lw=0.8,
            ls="--",
            label=f"{which} odom",
        )
    if which == "v":  # the w axis gets the pelvis yaw rate before its legend
        ax.set_ylabel(unit)
        ax.legend(fontsize=7, loc="upper right", frameon=False)


def _draw_transitions(axes: list[Axes], labels: TrialLabels, sec: _Seconds) -> None:
    """Each final transition as a vertical line coloured by its origin; JOY presses as marks."""
    for est in labels.estimates:
        x = float(sec(est.final_ns))
        for a in axes:
            a.axvline(x, color=ORIGIN_COLOURS.get(est.origin, "#000000"), lw=0.9, ls="-")
        axes[0].text(
            x, len(_STREAMS) + 0.05, est.origin, fontsize=7, ha="center", va="bottom", rotation=0
        )
        if est.joy_ns is not None:
            axes[0].plot([float(sec(est.joy_ns))], [3.5], marker="v", color="black", ms=5)
