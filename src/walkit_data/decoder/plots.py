"""Plots of the decoder's results (PNG, matplotlib's Agg backend, written atomically)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt
from matplotlib.figure import Figure

from walkit_data.atomic import atomic_path
from walkit_data.contracts import CLASS_NAMES


def _save(fig: Figure, target: Path) -> Path:
    with atomic_path(target) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return target


def plot_confusion(confusion: Sequence[Sequence[int]], title: str, target: Path) -> Path:
    """A confusion matrix (rows true, columns predicted) with counts and row fractions."""
    cm = np.asarray(confusion, dtype=np.float64)
    rows = cm.sum(axis=1, keepdims=True)
    frac = np.divide(cm, rows, out=np.zeros_like(cm), where=rows > 0)
    fig, ax = plt.subplots(figsize=(4.6, 4.0))
    ax.imshow(frac, cmap="Blues", vmin=0.0, vmax=1.0)
    for i in range(cm.shape[0]):
        for j in range(cm.shape[1]):
            colour = "white" if frac[i, j] > 0.6 else "black"
            ax.text(
                j,
                i,
                f"{int(cm[i, j])}\n{frac[i, j]:.1%}",
                ha="center",
                va="center",
                fontsize=8,
                color=colour,
            )
    names = CLASS_NAMES[: cm.shape[0]]
    ax.set_xticks(range(len(names)), names)
    ax.set_yticks(range(len(names)), names)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(title)
    return _save(fig, target)


def plot_training(history: Sequence[Mapping[str, Any]], target: Path) -> Path:
    """Training loss, validation macro-F1 and learning rate per epoch."""
    epochs = [h["epoch"] for h in history]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.4))
    ax1.plot(epochs, [h["train_loss"] for h in history], label="train loss")
    ax1.plot(epochs, [h["val_loss"] for h in history], label="validation loss")
    ax1.set_xlabel("epoch")
    ax1.legend()
    ax2.plot(epochs, [h["val_f1"] for h in history], label="validation macro-F1")
    ax2.plot(epochs, [h["train_f1"] for h in history], label="train macro-F1 (augmented)")
    ax2.set_xlabel("epoch")
    ax2.set_ylim(0, 1.02)
    lr = ax2.twinx()
    lr.plot(epochs, [h["lr"] for h in history], color="grey", linestyle=":", label="lr")
    lr.set_yscale("log")
    lr.set_ylabel("learning rate")
    ax2.legend(loc="lower right")
    return _save(fig, target)


def plot_online(
    times_s: npt.NDArray[np.float64],
    labels: npt.NDArray[np.int64],
    raw: npt.NDArray[np.int64],
    post: npt.NDArray[np.int64],
    series: Mapping[str, npt.NDArray[np.float64]],
    title: str,
    target: Path,
) -> Path:
    """Labels vs raw vs post-processed predictions, and the online metrics over time."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 5.2), sharex=True)
    ax1.step(times_s, labels, where="post", label="labels (Xsens)", linewidth=2.2, color="black")
    ax1.step(times_s, raw, where="post", label="raw prediction", alpha=0.55, color="tab:orange")
    ax1.step(times_s, post, where="post", label="post-processed", color="tab:blue")
    ax1.set_yticks(range(len(CLASS_NAMES)), CLASS_NAMES)
    ax1.legend(loc="upper right", fontsize=8)
    ax1.set_title(title)
    for name, values in series.items():
        ax2.plot(times_s[: len(values)], values, label=name)
    ax2.set_ylim(0, 1.02)
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("metric")
    ax2.legend(loc="lower right", fontsize=8)
    return _save(fig, target)


def plot_latency(samples_ms: Mapping[str, npt.NDArray[np.float64]], target: Path) -> Path:
    """Histogram of per-prediction latencies of each measured path."""
    fig, ax = plt.subplots(figsize=(7, 3.4))
    for name, values in samples_ms.items():
        ax.hist(
            values, bins=60, alpha=0.6, label=f"{name} (p95 {np.percentile(values, 95):.1f} ms)"
        )
    ax.set_xscale("log")
    ax.set_xlabel("latency per prediction (ms)")
    ax.legend(fontsize=8)
    return _save(fig, target)


def plot_gradcam(
    inputs: npt.NDArray[np.uint8],
    masks: npt.NDArray[np.bool_],
    heatmaps: npt.NDArray[np.float32],
    title: str,
    target: Path,
) -> Path:
    """A few inputs with their human mask outline and grad-CAM heatmap overlaid."""
    n = max(len(inputs), 1)
    fig, axes = plt.subplots(2, n, figsize=(2.0 * n, 4.2), squeeze=False)
    for i in range(len(inputs)):
        image = inputs[i].transpose(1, 2, 0)
        axes[0, i].imshow(image)
        axes[0, i].contour(masks[i], levels=[0.5], colors="lime", linewidths=0.8)
        axes[1, i].imshow(image)
        axes[1, i].imshow(heatmaps[i], cmap="jet", alpha=0.45, vmin=0, vmax=1)
    for ax in axes.ravel():
        ax.set_axis_off()
    fig.suptitle(title, fontsize=9)
    return _save(fig, target)


def plot_gradcam_compare(
    inputs: npt.NDArray[np.uint8],
    masks: npt.NDArray[np.bool_],
    heatmaps: Mapping[str, npt.NDArray[np.float32]],
    title: str,
    target: Path,
) -> Path:
    """The same inputs (mask outlined) with each model's grad-CAM overlaid, one row per model."""
    n = max(len(inputs), 1)
    rows = 1 + len(heatmaps)
    fig, axes = plt.subplots(rows, n, figsize=(1.8 * n, 1.9 * rows + 0.4), squeeze=False)
    for i in range(len(inputs)):
        image = inputs[i].transpose(1, 2, 0)
        axes[0, i].imshow(image)
        axes[0, i].contour(masks[i], levels=[0.5], colors="lime", linewidths=0.8)
        for row, heat in enumerate(heatmaps.values(), start=1):
            axes[row, i].imshow(image)
            axes[row, i].imshow(heat[i], cmap="jet", alpha=0.45, vmin=0, vmax=1)
            axes[row, i].contour(masks[i], levels=[0.5], colors="white", linewidths=0.5)
    for ax in axes.ravel():
        ax.set_axis_off()
    axes[0, 0].set_title("input, human mask", fontsize=8, loc="left")
    for row, name in enumerate(heatmaps, start=1):
        axes[row, 0].set_title(name, fontsize=8, loc="left")
    fig.suptitle(title, fontsize=9)
    return _save(fig, target)
