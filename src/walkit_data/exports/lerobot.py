"""`export lerobot`: synced/ as a LeRobot v3.0 dataset, one episode per whole trial at 30 Hz.

Layout (LeRobot's `LeRobotDataset` v3.0, `codebase_version "v3.0"`)::

    meta/info.json                      fps, features, splits, path templates, totals
    meta/stats.json                     min/max/mean/std/count (+ quantiles) of every feature
    meta/tasks.parquet                  one row per task (circuit × speed), index = task text
    meta/episodes/chunk-000/file-000.parquet   one row per episode: length, tasks, data and
                                        video file and range, per-episode stats, subject, trial
    data/chunk-000/file-NNN.parquet     one file per episode (episode NNN): the frame rows
    videos/observation.images.rgb/chunk-000/file-NNN.mp4   the episode's camera (H.264 yuv420p)

Depth is the v3 `image` feature: a 16-bit PNG (mm) per frame inside the data rows (the
Hugging Face `Image` struct), because a yuv420p video cannot hold 16 bits. Each trial is first
written (atomically) to `.episodes/S01_T01/` (its rows, video and summary), which a rerun reuses
when the synced files did not change; the LeRobot files are then assembled from the trials that
succeeded, in split order (train, validation, test), so episode indices stay contiguous.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pandas as pd
import pyarrow as pa  # type: ignore[import-untyped]
import pyarrow.parquet as pq  # type: ignore[import-untyped]

from walkit_data import __version__
from walkit_data.atomic import atomic_dir, atomic_path, write_json
from walkit_data.contracts import (
    CAMERA_RATE_HZ,
    CLASS_NAMES,
    CONTACT_COLUMNS,
    NO_LABEL,
    SCHEMA_VERSION,
)
from walkit_data.dataset.options import check_split_subjects, empty_split_notes
from walkit_data.exports.common import (
    HF_SPLITS,
    ExportFailedError,
    Splits,
    labelled_frames,
    named_error,
    read_labelled_trial,
    require,
    source_digest,
    task_of,
)
from walkit_data.ownership import OutputClaim, Stage, own_output
from walkit_data.parallel import run_all
from walkit_data.sync.files import ListedTrial, read_synced_index
from walkit_data.sync.frames import FrameReader

CODEBASE_VERSION = "v3.0"
FPS = int(CAMERA_RATE_HZ)
CHUNKS_SIZE = 1000
RGB_KEY = "observation.images.rgb"
DEPTH_KEY = "observation.images.depth"
STATE_NAMES = ("v_odom", "w_odom", *CONTACT_COLUMNS)
ACTION_NAMES = ("v_ref", "w_ref")
LABEL_KEYS = ("label", "label_joy", "label_vel", "label_xsens")
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
STAGING_DIR = ".episodes"
EPISODE_FILE = "episode.json"
ROWS_FILE = "rows.parquet"
VIDEO_FILE = "rgb.mp4"
VIDEO_CODEC = "libx264"  # PyAV's wheel encodes H.264 here; LeRobot decodes it with PyAV too
VIDEO_CRF = 18
VIDEO_GOP = 10  # a key frame every 1/3 s: LeRobot seeks to each sample's timestamp
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)

Array = npt.NDArray[Any]


@dataclass(frozen=True)
class LerobotTask:
    """One trial to export (picklable for the worker processes)."""

    trial: ListedTrial
    staging: Path  # out/.episodes/S01_T01
    force: bool = False


@dataclass(frozen=True)
class StagedEpisode:
    """What a worker left in the staging folder: the summary of one episode."""

    subject: str
    trial: str
    folder: Path
    length: int
    task: str
    shape: tuple[int, int]  # image height, width
    image_stats: dict[str, dict[str, list[Any]]]
    reused: bool


@dataclass
class LerobotSummary:
    """What `export_lerobot` did."""

    out: Path
    episodes: int = 0
    frames: int = 0
    exported: int = 0
    reused: int = 0
    skipped: int = 0  # not synced (index status failed or skipped)
    failed: int = 0
    errors: list[str] = field(default_factory=list)
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)  # a split left empty, and why

    @property
    def exit_code(self) -> int:
        return 1 if self.failed or self.episodes == 0 else 0


def _staging_name(trial: ListedTrial) -> str:
    return f"{trial.subject}_{trial.trial}"


def export_lerobot(
    synced: Path,
    out: Path,
    *,
    splits: Splits | None = None,
    jobs: int = 1,
    force: bool = False,
    show_progress: bool = True,
) -> LerobotSummary:
    """Export every synced and labelled trial of `synced` as a LeRobot v3.0 dataset in `out`.

    Args:
        synced: the synced/ folder (labelled by `walkit-data label-qc`).
        out: the dataset folder to write (claimed for `export-lerobot`).
        splits: the subject-wise splits (info.json `splits`).
        jobs: worker processes.
        force: re-encode every trial, and take over a folder exported from another synced/.
        show_progress: draw the progress bar.

    Returns:
        The counts; a trial that failed is named in `errors` and left out of the dataset.

    Raises:
        InputMissingError: synced/ does not exist.
        ExtraMissingError: PyAV is not installed.
        OutputRefusedError: `out` may not be written.
    """
    require("av")
    started = time.monotonic()
    splits = splits or Splits()
    listed = read_synced_index(synced)
    present = {int(trial.subject.lstrip("S")) for trial in listed}
    if present:  # before anything is written: a split of absent subjects would be empty
        check_split_subjects(splits.test_subjects, splits.val_subjects, present, where=synced)
    summary = LerobotSummary(out=out)
    with own_output(out, Stage.EXPORT_LEROBOT, inputs=[synced], force=force) as claim:
        usable = []
        for trial in listed:
            problem = trial.problem()
            if trial.status != "ok":
                summary.skipped += 1
            elif problem is not None:
                summary.failed += 1
                summary.errors.append(f"{trial.name}: {problem}")
            else:
                usable.append(trial)
        tasks = [LerobotTask(t, out / STAGING_DIR / _staging_name(t), force) for t in usable]
        claim.note_written([f"{STAGING_DIR}/{_staging_name(t)}" for t in usable])
        outcomes = run_all(
            stage_episode,
            tasks,
            jobs=jobs,
            description="export lerobot",
            label=lambda task: task.trial.name,
            show_progress=show_progress,
        )
        staged: list[tuple[str, StagedEpisode]] = []
        for outcome in outcomes:
            if outcome.ok and outcome.value is not None:
                staged.append((splits.split_of(outcome.item.trial.subject), outcome.value))
                summary.reused += outcome.value.reused
                summary.exported += not outcome.value.reused
            else:
                summary.failed += 1
                summary.errors.append(named_error(outcome.item.trial, outcome.error))
        if staged:
            summary.frames = assemble(out, staged, claim)
            summary.episodes = len(staged)
            sizes = {split: sum(s == split for s, _ in staged) for split in HF_SPLITS}
            summary.notes = empty_split_notes(sizes, splits.test_subjects, splits.val_subjects)
        else:  # no trial left: an earlier export's files would pass for this one's
            _remove_own(out, claim, claim.files)
            claim.settle(set())
    summary.seconds = time.monotonic() - started
    return summary


# --- one trial -----------------------------------------------------------------------------------


def stage_episode(task: LerobotTask) -> StagedEpisode:
    """Write one trial's rows, video and summary to its staging folder (reused when unchanged).

    Raises:
        ExportFailedError: a synced file is missing or inconsistent, or a frame has no image.
        SyncError: a camera frame cannot be read from the raw files.
    """
    digest = source_digest(task.trial.path)
    if not task.force:
        previous = _read_staged(task.staging)
        if previous is not None and previous[1] == digest:
            return previous[0]
    trial = read_labelled_trial(task.trial)
    frames = labelled_frames(trial)
    for column in ("rgb_ref", "depth_ref"):
        missing = frames[column].isna()
        if missing.any():
            raise ExportFailedError(
                f"{int(missing.sum())} frames have no {column} (first: frame "
                f"{int(frames['frame_index'][missing].iloc[0])}); a LeRobot episode needs an "
                "image at every frame",
                path=task.trial.path / "frames.parquet",
                trial=trial.name,
            )
    with atomic_dir(task.staging) as folder:
        with FrameReader(task.trial.path) as reader:
            shape, rgb_stats = _encode_video(
                reader, list(frames["rgb_ref"]), folder / VIDEO_FILE, trial.name
            )
            depth_png, depth_stats = _encode_depth(reader, list(frames["depth_ref"]), trial.name)
        rows = _episode_rows(frames, depth_png)
        pq.write_table(rows, folder / ROWS_FILE)
        image_stats = {RGB_KEY: rgb_stats, DEPTH_KEY: depth_stats}
        write_json(
            folder / EPISODE_FILE,
            {
                "schema_version": SCHEMA_VERSION,
                "subject": trial.synced.subject,
                "trial": trial.synced.trial,
                "source_digest": digest,
                "length": len(frames),
                "task": task_of(trial),
                "shape": list(shape),
                "image_stats": image_stats,
            },
        )
    return StagedEpisode(
        trial.synced.subject,
        trial.synced.trial,
        task.staging,
        len(frames),
        task_of(trial),
        shape,
        image_stats,
        reused=False,
    )


def _read_staged(folder: Path) -> tuple[StagedEpisode, str] | None:
    try:
        payload = json.loads((folder / EPISODE_FILE).read_text(encoding="utf-8"))
        if not ((folder / ROWS_FILE).is_file() and (folder / VIDEO_FILE).is_file()):
            return None
        episode = StagedEpisode(
            str(payload["subject"]),
            str(payload["trial"]),
            folder,
            int(payload["length"]),
            str(payload["task"]),
            (int(payload["shape"][0]), int(payload["shape"][1])),
            dict(payload["image_stats"]),
            reused=True,
        )
        return episode, str(payload["source_digest"])
    except (OSError, ValueError, KeyError, TypeError, IndexError):
        return None  # no usable summary: the trial is exported again


def _in_row_order(
    reader: FrameReader, refs: Sequence[str], trial: str
) -> Iterator[tuple[int, Array]]:
    """(row, image) in the order of `refs`, holding back only the frames that come early."""
    rows: dict[str, list[int]] = {}
    for row, ref in enumerate(refs):
        rows.setdefault(ref, []).append(row)
    waiting: dict[int, Array] = {}
    next_row = 0
    for ref, image in reader.read(list(rows)):
        for row in rows[ref]:
            waiting[row] = image
        while next_row in waiting:
            yield next_row, waiting.pop(next_row)
            next_row += 1
    if next_row != len(refs):
        raise ExportFailedError(f"frame {refs[next_row]} was not read", trial=trial)


class _ChannelStats:
    """Running min/max/mean/std per channel, of images scaled by `scale`."""

    def __init__(self, scale: float) -> None:
        self.scale = scale
        self.count = 0
        self.total: Array | None = None
        self.squares: Array | None = None
        self.low: Array | None = None
        self.high: Array | None = None

    def add(self, image: Array) -> None:
        pixels = image.reshape(-1, image.shape[-1] if image.ndim == 3 else 1).astype(np.float64)
        pixels /= self.scale
        if self.total is None:
            self.total = pixels.sum(axis=0)
            self.squares = (pixels**2).sum(axis=0)
            self.low, self.high = pixels.min(axis=0), pixels.max(axis=0)
        else:
            assert self.squares is not None and self.low is not None and self.high is not None
            self.total += pixels.sum(axis=0)
            self.squares += (pixels**2).sum(axis=0)
            self.low = np.minimum(self.low, pixels.min(axis=0))
            self.high = np.maximum(self.high, pixels.max(axis=0))
        self.count += len(pixels)

    def as_dict(self, frames: int) -> dict[str, list[Any]]:
        """LeRobot's image stats: per channel, shaped (C, 1, 1); count in frames."""
        assert self.total is not None and self.squares is not None
        assert self.low is not None and self.high is not None
        mean = self.total / self.count
        std = np.sqrt(np.maximum(self.squares / self.count - mean**2, 0.0))

        def shaped(values: Array) -> list[Any]:
            return [[[float(v)]] for v in values]

        return {
            "min": shaped(self.low),
            "max": shaped(self.high),
            "mean": shaped(mean),
            "std": shaped(std),
            "count": [frames],
        }


def _encode_video(
    reader: FrameReader, refs: Sequence[str], path: Path, trial: str
) -> tuple[tuple[int, int], dict[str, list[Any]]]:
    av = require("av")
    stats = _ChannelStats(255.0)
    shape: tuple[int, int] | None = None
    container = av.open(str(path), mode="w")
    try:
        stream = None
        for row, image in _in_row_order(reader, refs, trial):
            if image.ndim != 3 or image.shape[2] != 3:
                raise ExportFailedError(f"frame {refs[row]} is not an RGB image", trial=trial)
            if shape is None:
                shape = (int(image.shape[0]), int(image.shape[1]))
                if shape[0] % 2 or shape[1] % 2:
                    raise ExportFailedError(
                        f"camera frames are {shape[1]}x{shape[0]}: yuv420p video needs even sizes",
                        trial=trial,
                    )
                stream = container.add_stream(VIDEO_CODEC, rate=FPS)
                stream.width, stream.height = shape[1], shape[0]
                stream.pix_fmt = "yuv420p"
                stream.options = {"crf": str(VIDEO_CRF), "g": str(VIDEO_GOP)}
            elif image.shape[:2] != shape:
                raise ExportFailedError(
                    f"frame {refs[row]} is {image.shape[1]}x{image.shape[0]}, "
                    f"not {shape[1]}x{shape[0]} like the first frame",
                    trial=trial,
                )
            stats.add(image)
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
            frame.pts = row
            assert stream is not None
            container.mux(stream.encode(frame))
        if stream is None or shape is None:
            raise ExportFailedError("no camera frame", trial=trial)
        container.mux(stream.encode(None))
    finally:
        container.close()
    return shape, stats.as_dict(len(refs))


def _encode_depth(
    reader: FrameReader, refs: Sequence[str], trial: str
) -> tuple[list[bytes], dict[str, list[Any]]]:
    stats = _ChannelStats(1.0)  # depth stats stay in mm
    encoded: list[bytes] = []
    for row, image in _in_row_order(reader, refs, trial):
        depth = image if image.ndim == 2 else image[..., 0]
        if depth.dtype != np.uint16:
            raise ExportFailedError(f"frame {refs[row]} is not 16-bit depth", trial=trial)
        ok, png = cv2.imencode(".png", depth, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        if not ok:
            raise ExportFailedError(f"frame {refs[row]}: PNG encoding failed", trial=trial)
        encoded.append(png.tobytes())
        stats.add(depth[..., None])
    return encoded, stats.as_dict(len(refs))


def _episode_rows(frames: pd.DataFrame, depth_png: list[bytes]) -> pa.Table:
    """The frame rows of one episode, without the dataset-wide indices (set when assembled)."""
    n = len(frames)
    # float64 first: nullable columns (a null contact or velocity) become NaN, not an error
    state = frames[list(STATE_NAMES)].astype("float64").to_numpy(np.float32)
    action = frames[list(ACTION_NAMES)].astype("float64").to_numpy(np.float32)
    columns: dict[str, pa.Array] = {
        "frame_index": pa.array(np.arange(n, dtype=np.int64)),
        "timestamp": pa.array(np.arange(n, dtype=np.float32) / np.float32(FPS)),
        "t_ns": pa.array(frames["t_ns"].to_numpy(np.int64)),
        "observation.state": _fixed_list(state),
        "action": _fixed_list(action),
        DEPTH_KEY: pa.array(
            [{"bytes": png, "path": None} for png in depth_png],
            type=pa.struct([("bytes", pa.binary()), ("path", pa.string())]),
        ),
    }
    for key in LABEL_KEYS:  # a null label is "no label", -1, as in the contracts
        values = frames[key].astype("float64").fillna(NO_LABEL)
        columns[key] = pa.array(values.to_numpy(np.int64))
    return pa.table(columns)


def _fixed_list(values: Array) -> pa.FixedSizeListArray:
    flat = pa.array(values.reshape(-1), type=pa.float32(), from_pandas=True)
    return pa.FixedSizeListArray.from_arrays(flat, values.shape[1])


# --- the dataset ---------------------------------------------------------------------------------


def _numeric_stats(values: Array) -> dict[str, list[Any]]:
    """LeRobot's stats of an (N, D) array: per dimension, NaN ignored; count in frames."""
    values = values.reshape(len(values), -1).astype(np.float64)
    stats: dict[str, list[Any]] = {
        "min": np.nanmin(values, axis=0).tolist(),
        "max": np.nanmax(values, axis=0).tolist(),
        "mean": np.nanmean(values, axis=0).tolist(),
        "std": np.nanstd(values, axis=0).tolist(),
        "count": [len(values)],
    }
    for q in QUANTILES:
        stats[f"q{round(q * 100):02d}"] = np.nanquantile(values, q, axis=0).tolist()
    return stats


def _merge_image_stats(parts: list[dict[str, list[Any]]]) -> dict[str, list[Any]]:
    counts = np.array([part["count"][0] for part in parts], dtype=np.float64)
    means = np.array([part["mean"] for part in parts], dtype=np.float64)
    stds = np.array([part["std"] for part in parts], dtype=np.float64)
    weights = (counts / counts.sum())[:, None, None, None]
    mean = (means * weights).sum(axis=0)
    variance = ((stds**2 + (means - mean) ** 2) * weights).sum(axis=0)
    return {
        "min": np.min([part["min"] for part in parts], axis=0).tolist(),
        "max": np.max([part["max"] for part in parts], axis=0).tolist(),
        "mean": mean.tolist(),
        "std": np.sqrt(variance).tolist(),
        "count": [int(counts.sum())],
    }


def _hf_metadata(state_len: int, action_len: int) -> dict[bytes, bytes]:
    """The `huggingface` schema metadata, so `datasets` reads depth as an Image feature."""

    def value(dtype: str) -> dict[str, str]:
        return {"dtype": dtype, "_type": "Value"}

    def sequence(length: int) -> dict[str, Any]:
        return {"feature": value("float32"), "length": length, "_type": "Sequence"}

    features: dict[str, Any] = {
        "index": value("int64"),
        "episode_index": value("int64"),
        "frame_index": value("int64"),
        "timestamp": value("float32"),
        "task_index": value("int64"),
        "t_ns": value("int64"),
        "observation.state": sequence(state_len),
        "action": sequence(action_len),
        DEPTH_KEY: {"_type": "Image"},
        **{key: value("int64") for key in LABEL_KEYS},
    }
    return {b"huggingface": json.dumps({"info": {"features": features}}).encode()}


def _features(shape: tuple[int, int]) -> dict[str, Any]:
    height, width = shape
    class_names = {str(i): name for i, name in enumerate(CLASS_NAMES)}

    def scalar(dtype: str) -> dict[str, Any]:
        return {"dtype": dtype, "shape": [1], "names": None}

    return {
        RGB_KEY: {
            "dtype": "video",
            "shape": [height, width, 3],
            "names": ["height", "width", "channels"],
            "info": {
                "video.height": height,
                "video.width": width,
                "video.codec": "h264",
                "video.pix_fmt": "yuv420p",
                "video.is_depth_map": False,
                "video.fps": FPS,
                "video.channels": 3,
                "has_audio": False,
            },
        },
        DEPTH_KEY: {
            "dtype": "image",
            "shape": [height, width, 1],
            "names": ["height", "width", "channels"],
            "info": {"encoding": "png 16-bit", "unit": "mm", "is_depth_map": True},
        },
        "observation.state": {
            "dtype": "float32",
            "shape": [len(STATE_NAMES)],
            "names": list(STATE_NAMES),
        },
        "action": {"dtype": "float32", "shape": [len(ACTION_NAMES)], "names": list(ACTION_NAMES)},
        **{
            key: {**scalar("int64"), "info": {"classes": class_names, "no_label": -1}}
            for key in LABEL_KEYS
        },
        "t_ns": {**scalar("int64"), "info": {"unit": "ns, walker clock"}},
        "timestamp": scalar("float32"),
        "frame_index": scalar("int64"),
        "episode_index": scalar("int64"),
        "index": scalar("int64"),
        "task_index": scalar("int64"),
    }


def _link_or_copy(source: Path, target: Path) -> None:
    # Already that file (a rerun): rename(2) onto a hard link of the same file does nothing and
    # would leave the temporary name behind.
    if target.exists() and os.path.samefile(source, target):
        return
    with atomic_path(target) as tmp:
        tmp.unlink()
        try:
            os.link(source, tmp)
        except OSError:
            shutil.copyfile(source, tmp)


def assemble(out: Path, staged: list[tuple[str, StagedEpisode]], claim: OutputClaim) -> int:
    """Write the LeRobot files from the staged episodes; returns the number of frames.

    Episodes are ordered by split (train, validation, test), then subject and trial, so that
    info.json's `splits` are ranges of episode indices.
    """
    staged, shape = _in_order(out, staged)
    tasks = sorted({episode.task for _, episode in staged})
    task_index = {task: i for i, task in enumerate(tasks)}
    written = _files_written(len(staged))
    stale = claim.files - set(written) - {f"{STAGING_DIR}/{e.folder.name}" for _, e in staged}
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
    for key in (RGB_KEY, DEPTH_KEY):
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
    _remove_own(out, claim, stale)  # files of an earlier export that this one no longer has
    claim.settle(set(written) | {f"{STAGING_DIR}/{e.folder.name}" for _, e in staged})
    return first


def _in_order(
    out: Path, staged: list[tuple[str, StagedEpisode]]
) -> tuple[list[tuple[str, StagedEpisode]], tuple[int, int]]:
    """The episodes by split, subject and trial, and their one image shape (else an error)."""
    order = {split: rank for rank, split in enumerate(HF_SPLITS)}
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


def _files_written(episodes: int) -> list[str]:
    """Every file (and the staging folder) an export of this many episodes writes."""
    written = [
        STAGING_DIR,
        "meta/info.json",
        "meta/stats.json",
        "meta/tasks.parquet",
        EPISODES_PATH,
    ]
    for number in range(episodes):
        chunk, file = divmod(number, CHUNKS_SIZE)
        written.append(DATA_PATH.format(chunk_index=chunk, file_index=file))
        written.append(VIDEO_PATH.format(video_key=RGB_KEY, chunk_index=chunk, file_index=file))
    return written


def _write_episode(
    out: Path,
    number: int,
    split: str,
    episode: StagedEpisode,
    first: int,
    task_index: dict[str, int],
) -> tuple[dict[str, Any], dict[str, Array]]:
    """Write one episode's data file and video; its episodes-table record and numeric columns."""
    chunk, file = divmod(number, CHUNKS_SIZE)
    rows = pq.read_table(episode.folder / ROWS_FILE)
    n = rows.num_rows
    if n != episode.length:
        raise ExportFailedError(
            f"holds {n} rows, its summary {episode.length}", path=episode.folder / ROWS_FILE
        )
    rows = rows.append_column("index", pa.array(np.arange(first, first + n, dtype=np.int64)))
    rows = rows.append_column("episode_index", pa.array(np.full(n, number, dtype=np.int64)))
    rows = rows.append_column(
        "task_index", pa.array(np.full(n, task_index[episode.task], dtype=np.int64))
    )
    state_len = len(STATE_NAMES)
    rows = rows.replace_schema_metadata(_hf_metadata(state_len, len(ACTION_NAMES)))
    with atomic_path(out / DATA_PATH.format(chunk_index=chunk, file_index=file)) as tmp:
        pq.write_table(rows, tmp)
    _link_or_copy(
        episode.folder / VIDEO_FILE,
        out / VIDEO_PATH.format(video_key=RGB_KEY, chunk_index=chunk, file_index=file),
    )
    record: dict[str, Any] = {
        "episode_index": number,
        "tasks": [episode.task],
        "length": n,
        "data/chunk_index": chunk,
        "data/file_index": file,
        "dataset_from_index": first,
        "dataset_to_index": first + n,
        f"videos/{RGB_KEY}/chunk_index": chunk,
        f"videos/{RGB_KEY}/file_index": file,
        f"videos/{RGB_KEY}/from_timestamp": 0.0,
        f"videos/{RGB_KEY}/to_timestamp": n / FPS,
        "meta/episodes/chunk_index": 0,
        "meta/episodes/file_index": 0,
        "subject": episode.subject,
        "trial": episode.trial,
        "split": split,
    }
    values = _numeric_columns(rows)
    for key, array in values.items():
        for stat, stat_value in _numeric_stats(array).items():
            record[f"stats/{key}/{stat}"] = stat_value
    for key, image_stat in episode.image_stats.items():
        for stat, stat_value in image_stat.items():
            record[f"stats/{key}/{stat}"] = np.asarray(stat_value).reshape(-1).tolist()
    return record, values


def _info(
    episodes: int,
    frames: int,
    tasks: int,
    split_ranges: dict[str, list[int]],
    shape: tuple[int, int],
) -> dict[str, Any]:
    """meta/info.json."""
    return {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": "smart-walker",
        "total_episodes": episodes,
        "total_frames": frames,
        "total_tasks": tasks,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": FPS,
        "splits": {split: f"{lo}:{hi}" for split, (lo, hi) in split_ranges.items()},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": _features(shape),
        "walkit_data": {"version": __version__, "classes": list(CLASS_NAMES)},
    }


def _remove_own(out: Path, claim: OutputClaim, names: set[str]) -> None:
    """Remove files and staging folders the marker lists as this stage's (never others)."""
    for name in sorted(names & claim.files):
        path = out / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


def _numeric_columns(rows: pa.Table) -> dict[str, Array]:
    """The numeric features of an episode's rows as (N, D) arrays, for stats."""
    values: dict[str, Array] = {}
    for key in ("observation.state", "action"):
        column = rows.column(key).combine_chunks()
        width = column.type.list_size
        flat = column.flatten().to_numpy(zero_copy_only=False)
        values[key] = flat.astype(np.float64).reshape(-1, width)
    for key in (*LABEL_KEYS, "t_ns", "timestamp", "frame_index", "episode_index", "index"):
        values[key] = rows.column(key).to_numpy().astype(np.float64).reshape(-1, 1)
    values["task_index"] = rows.column("task_index").to_numpy().astype(np.float64).reshape(-1, 1)
    return values
