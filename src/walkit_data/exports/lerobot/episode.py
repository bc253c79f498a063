"""One trial staged as an episode: its rows, its RGB and depth videos, its exact depth and summary
in `<out>.walkit-data/episodes/S01_T01/`, reused when the synced files did not change."""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa  # type: ignore[import-untyped]
import pyarrow.parquet as pq  # type: ignore[import-untyped]

from walkit_data.atomic import atomic_dir, write_json
from walkit_data.contracts import CONTACT_COLUMNS, NO_LABEL, SCHEMA_VERSION
from walkit_data.exports.common import (
    EXPORT_EXTRA,
    EXPORT_MISSING_LINE,
    ExportFailedError,
    LabelledTrial,
    labelled_frames,
    read_labelled_trial,
    source_digest,
    task_of,
)
from walkit_data.exports.lerobot.layout import (
    ACTION_NAMES,
    ACTION_VALID_KEY,
    DEPTH_FILE,
    DEPTH_KEY,
    DEPTH_MM_COLUMN,
    DEPTH_RANGE_MM,
    DEPTH_SATURATION_MM,
    EPISODE_FILE,
    FPS,
    LABEL_KEYS,
    RGB_KEY,
    ROWS_FILE,
    STATE_KEY,
    STATE_NAMES,
    STATE_VALID_KEY,
    VIDEO_CODEC,
    VIDEO_CRF,
    VIDEO_FILES,
    VIDEO_GOP,
    VIDEO_KEYS,
    Array,
    Stats,
)
from walkit_data.exports.lerobot.stats import ByteImageStats
from walkit_data.extras import require
from walkit_data.sync.files import ListedTrial
from walkit_data.sync.frames import FrameReader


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
