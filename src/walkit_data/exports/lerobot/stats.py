"""meta/stats.json and the episodes' stats as LeRobot computes them: exact per-channel image stats
from histograms, per-dimension numeric stats, and their merge over episodes."""

from __future__ import annotations

import numpy as np
import pyarrow as pa  # type: ignore[import-untyped]

from walkit_data.exports.lerobot.layout import (
    ACTION_VALID_KEY,
    LABEL_KEYS,
    QUANTILES,
    STATE_KEY,
    STATE_VALID_KEY,
    Array,
    Stats,
)


class ByteImageStats:
    """Exact per-channel stats of 8-bit images from 256-bin histograms, scaled to [0, 1] as
    LeRobot's are: min, max, mean, std and the quantiles, each shaped (C, 1, 1)."""

    def __init__(self) -> None:
        self.histogram: Array | None = None  # (channels, 256) pixel counts
        self.frames = 0

    def add(self, image: Array) -> None:
        channels = image.reshape(-1, image.shape[-1] if image.ndim == 3 else 1)
        counts = np.stack(
            [np.bincount(channels[:, c], minlength=256) for c in range(channels.shape[1])]
        ).astype(np.int64)
        self.histogram = counts if self.histogram is None else self.histogram + counts
        self.frames += 1

    def as_dict(self) -> Stats:
        if self.histogram is None:
            raise ValueError("no image was added")
        values = np.arange(256, dtype=np.float64) / 255.0
        stats: dict[str, list[float]] = {name: [] for name in ("min", "max", "mean", "std")}
        quantiles: dict[str, list[float]] = {_quantile_key(q): [] for q in QUANTILES}
        for counts in self.histogram:
            present = np.flatnonzero(counts)
            total = float(counts.sum())
            mean = float((counts * values).sum() / total)
            stats["min"].append(float(values[present[0]]))
            stats["max"].append(float(values[present[-1]]))
            stats["mean"].append(mean)
            stats["std"].append(float(np.sqrt((counts * (values - mean) ** 2).sum() / total)))
            for q in QUANTILES:
                quantiles[_quantile_key(q)].append(_histogram_quantile(counts, values, q))
        shaped: Stats = {key: [[[v]] for v in column] for key, column in stats.items()}
        shaped.update({key: [[[v]] for v in column] for key, column in quantiles.items()})
        shaped["count"] = [self.frames]
        return shaped


def _quantile_key(q: float) -> str:
    return f"q{round(q * 100):02d}"


def _histogram_quantile(counts: Array, values: Array, q: float) -> float:
    """numpy's default (linear) quantile of the pixels a histogram counts."""
    position = q * (float(counts.sum()) - 1.0)
    below = int(np.floor(position))
    cumulative = np.cumsum(counts)
    low = values[int(np.searchsorted(cumulative, below, side="right"))]
    high = values[int(np.searchsorted(cumulative, below + 1, side="right"))]
    return float(low + (position - below) * (high - low))


def _numeric_stats(values: Array) -> Stats:
    """LeRobot's stats of an (N, D) array: per dimension; count in frames."""
    values = values.reshape(len(values), -1).astype(np.float64)
    stats: Stats = {
        "min": values.min(axis=0).tolist(),
        "max": values.max(axis=0).tolist(),
        "mean": values.mean(axis=0).tolist(),
        "std": values.std(axis=0).tolist(),
        "count": [len(values)],
    }
    for q in QUANTILES:
        stats[_quantile_key(q)] = np.quantile(values, q, axis=0).tolist()
    return stats


def _merge_image_stats(parts: list[Stats]) -> Stats:
    """The dataset's image stats from the episodes', as LeRobot's `aggregate_stats` merges them
    (exact min, max, mean and std; quantiles weighted by frames); shaped (C, 1, 1)."""
    counts = np.array([part["count"][0] for part in parts], dtype=np.float64)
    weights = (counts / counts.sum())[:, None, None, None]

    def stacked(key: str) -> Array:
        return np.array([part[key] for part in parts], dtype=np.float64)

    mean = (stacked("mean") * weights).sum(axis=0)
    variance = ((stacked("std") ** 2 + (stacked("mean") - mean) ** 2) * weights).sum(axis=0)
    merged: Stats = {
        "min": stacked("min").min(axis=0).tolist(),
        "max": stacked("max").max(axis=0).tolist(),
        "mean": mean.tolist(),
        "std": np.sqrt(variance).tolist(),
        "count": [int(counts.sum())],
    }
    for q in QUANTILES:
        merged[_quantile_key(q)] = (stacked(_quantile_key(q)) * weights).sum(axis=0).tolist()
    return merged


def _numeric_columns(rows: pa.Table) -> dict[str, Array]:
    """The numeric features of an episode's rows as (N, D) arrays, for stats."""
    values: dict[str, Array] = {}
    for key in (STATE_KEY, STATE_VALID_KEY, "action", ACTION_VALID_KEY):
        column = rows.column(key).combine_chunks()
        width = column.type.list_size
        flat = column.flatten().to_numpy(zero_copy_only=False)
        values[key] = flat.astype(np.float64).reshape(-1, width)
    for key in (*LABEL_KEYS, "t_ns", "timestamp", "frame_index", "episode_index", "index"):
        values[key] = rows.column(key).to_numpy().astype(np.float64).reshape(-1, 1)
    values["task_index"] = rows.column("task_index").to_numpy().astype(np.float64).reshape(-1, 1)
    return values
