"""`export lerobot`: synced/ as a LeRobot v3.0 dataset, one episode per whole trial at 30 Hz.

Layout (LeRobot's `LeRobotDataset` v3.0, `codebase_version "v3.0"`), ready for the Hub::

    README.md                           the card: configs, features, tasks, licence
    meta/info.json                      fps, features, splits, path templates, totals
    meta/stats.json                     min/max/mean/std/count/quantiles of every feature
    meta/tasks.parquet                  one row per task (circuit × speed), index = task text
    meta/episodes/chunk-000/file-000.parquet   one row per episode: length, tasks, data and
                                        video file and range, per-episode stats, subject, trial
    data/chunk-000/file-NNN.parquet     one file per episode (episode NNN): the frame rows
    videos/observation.images.rgb/chunk-000/file-NNN.mp4     the camera (H.264 yuv420p)
    videos/observation.images.depth/chunk-000/file-NNN.mp4   depth as grey video (see below)
    depth_mm/chunk-000/file-NNN.parquet the exact depth: one 16-bit PNG (mm) per frame

Depth: LeRobot treats every `observation.images.*` feature as a 3-channel 8-bit camera (its
loaders give float32 in [0, 1], its stats check wants per-channel (3, 1, 1) shapes, its viewer
asserts float32, its policies feed the images to RGB backbones), so the depth feature is a
visualisation made for that path: grey level 0 where the sensor has no reading (0 mm or
saturated), else 1 + 254 · min(depth, DEPTH_RANGE_MM) / DEPTH_RANGE_MM, the same on all three
channels, encoded as video like the RGB camera. The exact depth, as the sensor gave it, is in
`depth_mm/` (keyed by subject, trial and frame_index as well as the episode indices, so that it
survives LeRobot's editors, which renumber episodes and do not copy it).

`observation.state` holds v_odom, w_odom and the four foot contacts as 0/1; a value that is
not known (no odometry, contact -1 in synced/) is 0 there and 0 in `observation.state_valid`
(1 where known), so that LeRobot's normalisation never sees a -1 or NaN as data; the same for
`action` (no reference before the first command) with `observation.action_valid`.

Each trial is first written (atomically) to `<out>.walkit-data/episodes/S01_T01/` (its rows,
videos, depth and summary), which a rerun reuses when the synced files did not change; that
sibling folder also holds the `.walkit-data` marker and lock, so the dataset folder holds only
LeRobot's files. The LeRobot files are assembled from the trials that succeeded, in split order
(train, validation, test), so episode indices stay contiguous.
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
from walkit_data.atomic import atomic_dir, atomic_path, link_or_copy, write_json, write_text
from walkit_data.contracts import (
    CAMERA_RATE_HZ,
    CLASS_NAMES,
    CONTACT_COLUMNS,
    HUB_SPLITS,
    NO_LABEL,
    SCHEMA_VERSION,
)
from walkit_data.dataset.options import check_split_subjects, empty_split_notes
from walkit_data.exports.common import (
    EXPORT_EXTRA,
    EXPORT_MISSING_LINE,
    ExportFailedError,
    LabelledTrial,
    Splits,
    labelled_frames,
    named_error,
    read_labelled_trial,
    source_digest,
    task_of,
)
from walkit_data.extras import require
from walkit_data.ownership import (
    HOLDER_FILE,
    LOCK_FILE,
    MARKER_FILE,
    OutputClaim,
    Stage,
    lock_folder,
    own_output,
    recorded_inputs,
    sibling_state,
)
from walkit_data.parallel import run_all
from walkit_data.sync.files import ListedTrial, read_synced_index
from walkit_data.sync.frames import FrameReader

CODEBASE_VERSION = "v3.0"
FPS = int(CAMERA_RATE_HZ)
CHUNKS_SIZE = 1000
RGB_KEY = "observation.images.rgb"
DEPTH_KEY = "observation.images.depth"
VIDEO_KEYS = (RGB_KEY, DEPTH_KEY)
STATE_KEY = "observation.state"
STATE_VALID_KEY = "observation.state_valid"
ACTION_VALID_KEY = "observation.action_valid"
STATE_NAMES = ("v_odom", "w_odom", *CONTACT_COLUMNS)
ACTION_NAMES = ("v_ref", "w_ref")
LABEL_KEYS = ("label", "label_joy", "label_vel", "label_xsens")
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
DEPTH_MM_PATH = "depth_mm/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
DEPTH_MM_COLUMN = "depth_mm"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
CARD_FILE = "README.md"
STAGING_DIR = "episodes"  # inside the sibling bookkeeping folder
LEGACY_STAGING_DIR = ".episodes"  # inside the dataset folder, before the sibling folder
EPISODE_FILE = "episode.json"
ROWS_FILE = "rows.parquet"
DEPTH_FILE = "depth_mm.parquet"
VIDEO_FILES = {RGB_KEY: "rgb.mp4", DEPTH_KEY: "depth.mp4"}
VIDEO_CODEC = "libx264"  # PyAV's wheel encodes H.264 here; LeRobot decodes it with PyAV too
VIDEO_CRF = 18
VIDEO_GOP = 10  # a key frame every 1/3 s: LeRobot seeks to each sample's timestamp
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
# The depth visualisation's range: 1 + 254 · min(mm, range) / range; 0 = no reading. The
# walker's camera looks down at the user's legs from 0.40 m: what it sees lies within 3 m.
DEPTH_RANGE_MM = 3000
DEPTH_SATURATION_MM = 65_000  # at or above: saturated (sunlight), as the masks take it

Array = npt.NDArray[Any]
Stats = dict[str, list[Any]]


@dataclass(frozen=True)
class LerobotTask:
    """One trial to export (picklable for the worker processes)."""

    trial: ListedTrial
    staging: Path  # out.walkit-data/episodes/S01_T01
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
    image_stats: dict[str, Stats]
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
        out: the dataset folder to write (claimed for `export-lerobot`; its marker, lock and
            episode cache live beside it, in `<out>.walkit-data/`).
        splits: the subject-wise splits (info.json `splits`).
        jobs: worker processes.
        force: re-encode every trial, and take over a folder exported from another synced/.
        show_progress: draw the progress bar.

    Returns:
        The counts; a trial that failed is named in `errors` and left out of the dataset.

    Raises:
        InputMissingError: synced/ does not exist.
        MissingExtraError: PyAV is not installed.
        OutputRefusedError: `out` (or its bookkeeping folder) may not be written.
        OutputBusyError: another run is writing it.
    """
    require("av", EXPORT_EXTRA, line=EXPORT_MISSING_LINE)
    started = time.monotonic()
    splits = splits or Splits()
    listed = read_synced_index(synced)
    present = {int(trial.subject.lstrip("S")) for trial in listed}
    if present:  # before anything is written: a split of absent subjects would be empty
        check_split_subjects(splits.test_subjects, splits.val_subjects, present, where=synced)
    summary = LerobotSummary(out=out)
    state = sibling_state(out)
    move_legacy_bookkeeping(Path(out), state)
    with own_output(
        out,
        Stage.EXPORT_LEROBOT,
        inputs=[synced],
        reads=recorded_inputs(Path(synced)),  # raw/: the images come from it
        force=force,
        state=state,
    ) as claim:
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
        staging = state / STAGING_DIR
        tasks = [LerobotTask(t, staging / _staging_name(t), force) for t in usable]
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
                staged.append((splits.hub_split_of(outcome.item.trial.subject), outcome.value))
                summary.reused += outcome.value.reused
                summary.exported += not outcome.value.reused
            else:
                summary.failed += 1
                summary.errors.append(named_error(outcome.item.trial, outcome.error))
        if staged:
            summary.frames = assemble(out, staged, claim, splits)
            summary.episodes = len(staged)
            sizes = {split: sum(s == split for s, _ in staged) for split in HUB_SPLITS}
            summary.notes = empty_split_notes(sizes, splits.test_subjects, splits.val_subjects)
        else:  # no trial left: an earlier export's files would pass for this one's
            _remove_own(out, claim, claim.files)
            claim.settle(set())
        # The cache of trials that are no longer exported (the sibling folder is the stage's).
        kept = {episode.folder.name for _, episode in staged}
        if staging.is_dir():
            for folder in sorted(staging.iterdir()):
                if folder.is_dir() and folder.name not in kept and not folder.name.startswith("."):
                    shutil.rmtree(folder)
    summary.seconds = time.monotonic() - started
    return summary


def move_legacy_bookkeeping(out: Path, state: Path) -> None:
    """Move an earlier walkit-data's marker and episode cache out of the dataset folder.

    Before the sibling bookkeeping folder, `export lerobot` kept `.walkit-data*` and
    `.episodes/` inside `out`. When `out` holds such a marker of this stage and `state` has
    none yet, the marker (without its `.episodes/...` entries) and the cache move to `state`,
    under the old folder's lock; anything else is left for `own_output` to judge.

    Raises:
        OutputBusyError: an earlier walkit-data still holds the folder's lock.
    """
    legacy = out / MARKER_FILE
    try:
        payload = json.loads(legacy.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return
    if not isinstance(payload, dict) or payload.get("stage") != str(Stage.EXPORT_LEROBOT):
        return
    if (state / MARKER_FILE).exists():
        return
    with lock_folder(out, Stage.EXPORT_LEROBOT):
        state.mkdir(parents=True, exist_ok=True)
        files = payload.get("files")
        if isinstance(files, list):
            payload["files"] = [
                str(name) for name in files if not str(name).startswith(LEGACY_STAGING_DIR)
            ]
        cache = out / LEGACY_STAGING_DIR
        if cache.is_dir() and not (state / STAGING_DIR).exists():
            os.replace(cache, state / STAGING_DIR)
        write_json(state / MARKER_FILE, payload)
        legacy.unlink()
    for name in (LOCK_FILE, HOLDER_FILE):
        (out / name).unlink(missing_ok=True)


# --- one trial -----------------------------------------------------------------------------------


def stage_episode(task: LerobotTask) -> StagedEpisode:
    """Write one trial's rows, videos, exact depth and summary to its staging folder (reused
    when unchanged).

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
        depth_png: list[bytes] = []
        with FrameReader(task.trial.path) as reader:
            shape, rgb_stats = _encode_video(
                _checked_rgb(reader, list(frames["rgb_ref"]), trial.name),
                folder / VIDEO_FILES[RGB_KEY],
                trial.name,
            )
            depth_shape, depth_stats = _encode_video(
                _depth_frames(reader, list(frames["depth_ref"]), trial.name, depth_png),
                folder / VIDEO_FILES[DEPTH_KEY],
                trial.name,
            )
        if depth_shape != shape:
            raise ExportFailedError(
                f"depth frames are {depth_shape[1]}x{depth_shape[0]}, the RGB frames "
                f"{shape[1]}x{shape[0]}: one LeRobot episode holds one image size",
                trial=trial.name,
            )
        pq.write_table(_episode_rows(frames), folder / ROWS_FILE)
        pq.write_table(_depth_rows(frames, trial, depth_png), folder / DEPTH_FILE)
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
        needed = [ROWS_FILE, DEPTH_FILE, *VIDEO_FILES.values()]
        if not all((folder / name).is_file() for name in needed):
            return None  # an earlier layout's cache: exported again
        image_stats = dict(payload["image_stats"])
        if set(image_stats) != set(VIDEO_KEYS):
            return None
        episode = StagedEpisode(
            str(payload["subject"]),
            str(payload["trial"]),
            folder,
            int(payload["length"]),
            str(payload["task"]),
            (int(payload["shape"][0]), int(payload["shape"][1])),
            image_stats,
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


def _checked_rgb(reader: FrameReader, refs: Sequence[str], trial: str) -> Iterator[Array]:
    """The RGB frames in row order, each checked to be 8-bit RGB."""
    for row, image in _in_row_order(reader, refs, trial):
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ExportFailedError(f"frame {refs[row]} is not an 8-bit RGB image", trial=trial)
        yield image


def _depth_frames(
    reader: FrameReader, refs: Sequence[str], trial: str, exact_png: list[bytes]
) -> Iterator[Array]:
    """The depth visualisation of each frame in row order; its exact 16-bit PNG goes to
    `exact_png` (the same order)."""
    for row, image in _in_row_order(reader, refs, trial):
        depth = image if image.ndim == 2 else image[..., 0]
        if depth.dtype != np.uint16:
            raise ExportFailedError(f"frame {refs[row]} is not 16-bit depth", trial=trial)
        ok, png = cv2.imencode(".png", depth, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        if not ok:
            raise ExportFailedError(f"frame {refs[row]}: PNG encoding failed", trial=trial)
        exact_png.append(png.tobytes())
        yield depth_visual(depth)


def depth_visual(depth_mm: Array) -> Array:
    """The grey (H, W, 3) uint8 picture of a depth image: 0 where there is no reading (0 mm or
    saturated), else 1 + 254 · min(depth, DEPTH_RANGE_MM) / DEPTH_RANGE_MM, rounded."""
    depth = np.asarray(depth_mm)
    valid = (depth > 0) & (depth < DEPTH_SATURATION_MM)
    scaled = 1.0 + 254.0 * np.minimum(depth, DEPTH_RANGE_MM).astype(np.float64) / DEPTH_RANGE_MM
    grey = np.where(valid, np.rint(scaled), 0.0).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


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


def _encode_video(images: Iterator[Array], path: Path, trial: str) -> tuple[tuple[int, int], Stats]:
    """Encode 8-bit RGB frames as H.264 yuv420p at FPS; their size and exact stats."""
    av = require("av", EXPORT_EXTRA, line=EXPORT_MISSING_LINE)
    stats = ByteImageStats()
    shape: tuple[int, int] | None = None
    container = av.open(str(path), mode="w")
    try:
        stream = None
        for row, image in enumerate(images):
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
                    f"frame {row} is {image.shape[1]}x{image.shape[0]}, "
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
    return shape, stats.as_dict()


def _validity(values: pd.DataFrame, minus_one_unknown: Sequence[str] = ()) -> Array:
    """(N, D) float32: 1.0 where a value is known, 0.0 where it is null (or -1 in one of the
    `minus_one_unknown` columns)."""
    numbers = values.astype("float64")
    unknown = numbers.isna().to_numpy()
    for column, name in enumerate(numbers.columns):
        if name in minus_one_unknown:
            unknown[:, column] |= numbers[name].to_numpy() == -1.0
    return (~unknown).astype(np.float32)


def _episode_rows(frames: pd.DataFrame) -> pa.Table:
    """The frame rows of one episode, without the dataset-wide indices (set when assembled).

    Unknown values (null velocity or reference, contact -1) are 0 in `observation.state` and
    `action`, and 0 in their validity masks (1 where known)."""
    n = len(frames)
    state_frame = frames[list(STATE_NAMES)].astype("float64")
    state_valid = _validity(state_frame, CONTACT_COLUMNS)
    action_frame = frames[list(ACTION_NAMES)].astype("float64")
    action_valid = _validity(action_frame)
    state = np.where(state_valid > 0, state_frame.to_numpy(np.float64), 0.0).astype(np.float32)
    action = np.where(action_valid > 0, action_frame.to_numpy(np.float64), 0.0).astype(np.float32)
    columns: dict[str, pa.Array] = {
        "frame_index": pa.array(np.arange(n, dtype=np.int64)),
        "timestamp": pa.array(np.arange(n, dtype=np.float32) / np.float32(FPS)),
        "t_ns": pa.array(frames["t_ns"].to_numpy(np.int64)),
        STATE_KEY: _fixed_list(state),
        STATE_VALID_KEY: _fixed_list(state_valid),
        "action": _fixed_list(action),
        ACTION_VALID_KEY: _fixed_list(action_valid),
    }
    for key in LABEL_KEYS:  # a null label is "no label", -1, as in the contracts
        values = frames[key].astype("float64").fillna(NO_LABEL)
        columns[key] = pa.array(values.to_numpy(np.int64))
    return pa.table(columns)


def _depth_rows(frames: pd.DataFrame, trial: LabelledTrial, depth_png: list[bytes]) -> pa.Table:
    """The exact depth of one episode: subject, trial, frame_index (the trial's), t_ns and the
    16-bit PNG (mm) as the Hugging Face Image struct; the indices are added when assembled."""
    n = len(frames)
    if len(depth_png) != n:
        raise ExportFailedError(f"{len(depth_png)} depth images for {n} frames", trial=trial.name)
    return pa.table(
        {
            "subject": pa.array([trial.synced.subject] * n, type=pa.string()),
            "trial": pa.array([trial.synced.trial] * n, type=pa.string()),
            "trial_frame_index": pa.array(frames["frame_index"].to_numpy(np.int64)),
            "t_ns": pa.array(frames["t_ns"].to_numpy(np.int64)),
            DEPTH_MM_COLUMN: pa.array(
                [{"bytes": png, "path": None} for png in depth_png],
                type=pa.struct([("bytes", pa.binary()), ("path", pa.string())]),
            ),
        }
    )


def _fixed_list(values: Array) -> pa.FixedSizeListArray:
    flat = pa.array(values.reshape(-1), type=pa.float32(), from_pandas=True)
    return pa.FixedSizeListArray.from_arrays(flat, values.shape[1])


# --- the dataset ---------------------------------------------------------------------------------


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


def _value(dtype: str) -> dict[str, str]:
    return {"dtype": dtype, "_type": "Value"}


def _sequence(length: int) -> dict[str, Any]:
    return {"feature": _value("float32"), "length": length, "_type": "Sequence"}


def hf_data_features() -> dict[str, Any]:
    """The `datasets` features of the data/ rows (also the Parquet `huggingface` metadata)."""
    return {
        "index": _value("int64"),
        "episode_index": _value("int64"),
        "frame_index": _value("int64"),
        "timestamp": _value("float32"),
        "task_index": _value("int64"),
        "t_ns": _value("int64"),
        STATE_KEY: _sequence(len(STATE_NAMES)),
        STATE_VALID_KEY: _sequence(len(STATE_NAMES)),
        "action": _sequence(len(ACTION_NAMES)),
        ACTION_VALID_KEY: _sequence(len(ACTION_NAMES)),
        **{key: _value("int64") for key in LABEL_KEYS},
    }


def hf_depth_features() -> dict[str, Any]:
    """The `datasets` features of the depth_mm/ rows: the PNG is an Image (16-bit, mm)."""
    return {
        "index": _value("int64"),
        "episode_index": _value("int64"),
        "frame_index": _value("int64"),
        "subject": _value("string"),
        "trial": _value("string"),
        "trial_frame_index": _value("int64"),
        "t_ns": _value("int64"),
        DEPTH_MM_COLUMN: {"_type": "Image"},
    }


def _hf_metadata(features: dict[str, Any]) -> dict[bytes, bytes]:
    return {b"huggingface": json.dumps({"info": {"features": features}}).encode()}


def _video_feature(height: int, width: int, extra: dict[str, Any]) -> dict[str, Any]:
    return {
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
            **extra,
        },
    }


def _features(shape: tuple[int, int]) -> dict[str, Any]:
    height, width = shape
    class_names = {str(i): name for i, name in enumerate(CLASS_NAMES)}

    def scalar(dtype: str) -> dict[str, Any]:
        return {"dtype": dtype, "shape": [1], "names": None}

    def vector(names: Sequence[str]) -> dict[str, Any]:
        return {"dtype": "float32", "shape": [len(names)], "names": list(names)}

    depth_info = {
        "depth.encoding": (
            f"grey 0 = no reading (0 mm or >= {DEPTH_SATURATION_MM} mm); else "
            f"1 + 254 * min(depth_mm, {DEPTH_RANGE_MM}) / {DEPTH_RANGE_MM}, on all three channels"
        ),
        "depth.range_mm": DEPTH_RANGE_MM,
        "depth.exact": f"{DEPTH_MM_PATH} ({DEPTH_MM_COLUMN}: 16-bit PNG, mm)",
    }
    return {
        RGB_KEY: _video_feature(height, width, {}),
        DEPTH_KEY: _video_feature(height, width, depth_info),
        STATE_KEY: vector(STATE_NAMES),
        STATE_VALID_KEY: vector(STATE_NAMES),
        "action": vector(ACTION_NAMES),
        ACTION_VALID_KEY: vector(ACTION_NAMES),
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


def episode_files(number: int) -> list[str]:
    """The files of episode `number`: its data rows, its two videos and its exact depth."""
    chunk, file = divmod(number, CHUNKS_SIZE)
    return [
        DATA_PATH.format(chunk_index=chunk, file_index=file),
        *(
            VIDEO_PATH.format(video_key=key, chunk_index=chunk, file_index=file)
            for key in VIDEO_KEYS
        ),
        DEPTH_MM_PATH.format(chunk_index=chunk, file_index=file),
    ]


def _files_written(episodes: int) -> list[str]:
    """Every file an export of this many episodes writes (relative to the dataset folder)."""
    written = [CARD_FILE, "meta/info.json", "meta/stats.json", "meta/tasks.parquet", EPISODES_PATH]
    for number in range(episodes):
        written.extend(episode_files(number))
    return written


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
        "walkit_data": {
            "version": __version__,
            "classes": list(CLASS_NAMES),
            "depth_mm_path": DEPTH_MM_PATH,
        },
    }


def _remove_own(out: Path, claim: OutputClaim, names: set[str]) -> None:
    """Remove files the marker lists as this stage's (never others)."""
    for name in sorted(names & claim.files):
        path = out / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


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
