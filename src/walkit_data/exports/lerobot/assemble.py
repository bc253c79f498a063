"""The dataset assembled from the staged episodes: data/, videos/, depth_mm/ and meta/, in split
order so that episode indices stay contiguous."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa  # type: ignore[import-untyped]
import pyarrow.parquet as pq  # type: ignore[import-untyped]

from walkit_data.atomic import atomic_path, link_or_copy, write_text
from walkit_data.contracts import HUB_SPLITS
from walkit_data.exports.common import ExportFailedError, Splits
from walkit_data.exports.lerobot.episode import StagedEpisode
from walkit_data.exports.lerobot.layout import (
    CARD_FILE,
    CHUNKS_SIZE,
    DEPTH_FILE,
    DEPTH_KEY,
    EPISODES_PATH,
    FPS,
    RGB_KEY,
    ROWS_FILE,
    VIDEO_FILES,
    VIDEO_KEYS,
    Array,
    _files_written,
    _hf_metadata,
    _info,
    episode_files,
    hf_data_features,
    hf_depth_features,
)
from walkit_data.exports.lerobot.stats import _merge_image_stats, _numeric_columns, _numeric_stats
from walkit_data.ownership import OutputClaim


def assemble(
    out: Path, staged: list[tuple[str, StagedEpisode]], claim: OutputClaim, splits: Splits
) -> int:
    """Write the LeRobot files from the staged episodes; returns the number of frames.

    Episodes are ordered by split (train, validation, test), then subject and trial, so that
    info.json's `splits` are ranges of episode indices.
    """
    from walkit_data.exports.lerobot_card import card_text

    staged, shape = _in_order(out, staged)
    tasks = sorted({episode.task for _, episode in staged})
    task_index = {task: i for i, task in enumerate(tasks)}
    written = _files_written(len(staged))
    stale = claim.files - set(written)
    claim.note_written(written)
    episodes: list[dict[str, Any]] = []
    numeric: dict[str, list[Array]] = {}
    split_ranges: dict[str, list[int]] = {}
    first = 0
    for number, (split, episode) in enumerate(staged):
        record, values = _write_episode(out, number, split, episode, first, task_index)
        for key, array in values.items():
            numeric.setdefault(key, []).append(array)
        episodes.append(record)
        span = split_ranges.setdefault(split, [number, number])
        span[1] = number + 1
        first += record["length"]
    stats: dict[str, Any] = {
        key: _numeric_stats(np.concatenate(parts)) for key, parts in numeric.items()
    }
    for key in VIDEO_KEYS:
        stats[key] = _merge_image_stats([episode.image_stats[key] for _, episode in staged])
    with atomic_path(out / EPISODES_PATH) as tmp:
        pd.DataFrame(episodes).to_parquet(tmp, index=False)
    with atomic_path(out / "meta/tasks.parquet") as tmp:
        frame = pd.DataFrame({"task_index": list(task_index.values())}, index=list(task_index))
        frame.index.name = "task"
        frame.to_parquet(tmp)
    with atomic_path(out / "meta/stats.json") as tmp:
        tmp.write_text(json.dumps(stats, indent=2) + "\n", encoding="utf-8")
    info = _info(len(staged), first, len(tasks), split_ranges, shape)
    with atomic_path(out / "meta/info.json") as tmp:
        tmp.write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
    subjects = {
        split: sorted({e.subject for s, e in staged if s == split}) for split in split_ranges
    }
    write_text(out / CARD_FILE, card_text(info, tasks, subjects, splits))
    _remove_own(out, claim, stale)  # files of an earlier export that this one no longer has
    claim.settle(set(written))
    return first


def _in_order(
    out: Path, staged: list[tuple[str, StagedEpisode]]
) -> tuple[list[tuple[str, StagedEpisode]], tuple[int, int]]:
    """The episodes by split, subject and trial, and their one image shape (else an error)."""
    order = {split: rank for rank, split in enumerate(HUB_SPLITS)}
    staged = sorted(
        staged,
        key=lambda item: (order[item[0]], int(item[1].subject[1:]), int(item[1].trial[1:])),
    )
    shapes = {episode.shape for _, episode in staged}
    if len(shapes) != 1:
        raise ExportFailedError(
            f"trials have different image sizes {sorted(shapes)}: one LeRobot dataset holds one",
            path=out,
        )
    return staged, shapes.pop()


def _with_indices(rows: pa.Table, number: int, first: int) -> pa.Table:
    n = rows.num_rows
    rows = rows.append_column("index", pa.array(np.arange(first, first + n, dtype=np.int64)))
    return rows.append_column("episode_index", pa.array(np.full(n, number, dtype=np.int64)))


def _write_episode(
    out: Path,
    number: int,
    split: str,
    episode: StagedEpisode,
    first: int,
    task_index: dict[str, int],
) -> tuple[dict[str, Any], dict[str, Array]]:
    """Write one episode's files; its episodes-table record and numeric columns."""
    chunk, file = divmod(number, CHUNKS_SIZE)
    data_name, rgb_name, depth_video_name, depth_name = episode_files(number)
    rows = pq.read_table(episode.folder / ROWS_FILE)
    n = rows.num_rows
    if n != episode.length:
        raise ExportFailedError(
            f"holds {n} rows, its summary {episode.length}", path=episode.folder / ROWS_FILE
        )
    rows = _with_indices(rows, number, first)
    rows = rows.append_column(
        "task_index", pa.array(np.full(n, task_index[episode.task], dtype=np.int64))
    )
    features = hf_data_features()
    rows = rows.select(list(features)).replace_schema_metadata(_hf_metadata(features))
    with atomic_path(out / data_name) as tmp:
        pq.write_table(rows, tmp)
    depth = _with_indices(pq.read_table(episode.folder / DEPTH_FILE), number, first)
    depth = depth.append_column("frame_index", pa.array(np.arange(n, dtype=np.int64)))
    depth_features = hf_depth_features()
    depth = depth.select(list(depth_features)).replace_schema_metadata(_hf_metadata(depth_features))
    with atomic_path(out / depth_name) as tmp:
        pq.write_table(depth, tmp)
    for key, name in ((RGB_KEY, rgb_name), (DEPTH_KEY, depth_video_name)):
        link_or_copy(episode.folder / VIDEO_FILES[key], out / name)
    record: dict[str, Any] = {
        "episode_index": number,
        "tasks": [episode.task],
        "length": n,
        "data/chunk_index": chunk,
        "data/file_index": file,
        "dataset_from_index": first,
        "dataset_to_index": first + n,
    }
    for key in VIDEO_KEYS:
        record[f"videos/{key}/chunk_index"] = chunk
        record[f"videos/{key}/file_index"] = file
        record[f"videos/{key}/from_timestamp"] = 0.0
        record[f"videos/{key}/to_timestamp"] = n / FPS
    record.update(
        {
            "meta/episodes/chunk_index": 0,
            "meta/episodes/file_index": 0,
            "subject": episode.subject,
            "trial": episode.trial,
            "split": split,
        }
    )
    values = _numeric_columns(rows)
    for key, array in values.items():
        for stat, stat_value in _numeric_stats(array).items():
            record[f"stats/{key}/{stat}"] = stat_value
    for key, image_stat in episode.image_stats.items():
        for stat, stat_value in image_stat.items():
            record[f"stats/{key}/{stat}"] = stat_value  # (3, 1, 1) nested, as LeRobot's own
    return record, values


def _remove_own(out: Path, claim: OutputClaim, names: set[str]) -> None:
    """Remove files the marker lists as this stage's (never others)."""
    for name in sorted(names & claim.files):
        path = out / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)
