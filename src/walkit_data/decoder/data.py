"""Reading dataset/ for the decoder: frame tables, 4-frame windows, preprocessed inputs and masks.

The inputs are computed with `walkit_data.dataset.inputs` (the dataset stage's code), so training,
evaluation and online decoding see exactly the same DIF/ADD pipeline. Preprocessed inputs are kept
in memory as uint8 (a [0, 1] input quantised to 1/255) to keep CPU training fast.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np
import numpy.typing as npt
import pandas as pd

from walkit_data.atomic import atomic_path
from walkit_data.contracts import NO_LABEL, WINDOW_LENGTH
from walkit_data.dataset.inputs import (
    REFERENCE_ROI_480,
    InputKind,
    add_input,
    dif_input,
    preprocess,
    scale_roi,
)
from walkit_data.decoder.errors import DecoderError
from walkit_data.parallel import progress_bar

INFO_FILE: Final = Path("meta") / "info.json"
SEQUENCES_FILE: Final = Path("meta") / "sequences.parquet"
FRAMES_FILE: Final = Path("data") / "frames.parquet"
UNTRIMMED_DIR: Final = Path("untrimmed")
TRANSITIONS_DIR: Final = Path("transitions")
FRAME_COLUMNS: Final = (
    "split",
    "subject",
    "trial",
    "sequence_id",
    "frame_index",
    "label",
    "rgb_path",
)
UNTRIMMED_COLUMNS: Final = ("subject", "trial", "frame_index", "t_ns", "label", "rgb_path")
DEFAULT_SIZE: Final = 64

UInt8Array = npt.NDArray[np.uint8]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class InputSpec:
    """How a window of frames becomes a model input.

    Args:
        kind: "add" (sum of the window, the default) or "dif" (last minus first).
        crop: crop to the reference region of interest first (scaled to the frame size).
        size: side of the square input (224 in the study; 64–112 keeps CPU training fast).
        window: frames per window (4).
    """

    kind: InputKind = "add"
    crop: bool = True
    size: int = DEFAULT_SIZE
    window: int = WINDOW_LENGTH

    def __post_init__(self) -> None:
        if self.kind not in ("add", "dif"):
            raise DecoderError(f"input kind must be 'add' or 'dif', got {self.kind!r}")
        if not 16 <= self.size <= 512:
            raise DecoderError(f"input size must be between 16 and 512, got {self.size}")
        if self.window < 2:
            raise DecoderError(f"window must be at least 2 frames, got {self.window}")

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return asdict(self)


def window_input(frames: UInt8Array, spec: InputSpec) -> npt.NDArray[np.float32]:
    """One model input from a window of frames (oldest first), float32 size×size×C in [0, 1].

    Args:
        frames: T×H×W×C uint8.
        spec: the input recipe.

    Returns:
        The preprocessed DIF/ADD input.
    """
    image = add_input(frames) if spec.kind == "add" else dif_input(frames)
    return finish_input(image, spec)


def finish_input(image: npt.NDArray[np.float32], spec: InputSpec) -> npt.NDArray[np.float32]:
    """Crop, resize and scale an already computed DIF/ADD image (see `window_input`).

    Args:
        image: a DIF or ADD image, float32 H×W×C.
        spec: the input recipe.

    Returns:
        float32 size×size×C in [0, 1].
    """
    roi = scale_roi(REFERENCE_ROI_480, image.shape) if spec.crop else None
    return preprocess(image, kind=spec.kind, window_length=spec.window, roi=roi, size=spec.size)


def quantise(image: npt.NDArray[np.float32]) -> UInt8Array:
    """A [0, 1] H×W×C input as uint8 C×H×W (the layout the model takes)."""
    scaled = np.rint(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)
    chw: UInt8Array = scaled[np.newaxis] if scaled.ndim == 2 else scaled.transpose(2, 0, 1)
    return np.ascontiguousarray(chw)


def read_rgb(path: Path) -> UInt8Array:
    """Decode an RGB PNG as H×W×3 uint8 in RGB order.

    Raises:
        DecoderError: the file is missing or does not decode.
    """
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DecoderError("image is missing or does not decode", path=path)
    return np.ascontiguousarray(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))


def read_mask(path: Path) -> npt.NDArray[np.bool_]:
    """Decode an 8-bit mask PNG as H×W bool (nonzero = human).

    Raises:
        DecoderError: the file is missing or does not decode.
    """
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise DecoderError("mask is missing or does not decode", path=path)
    if image.ndim == 3:
        image = image.max(axis=2)
    return np.asarray(image > 0)


def read_info(dataset: Path) -> dict[str, Any]:
    """Load dataset/meta/info.json.

    Raises:
        DecoderError: missing (the message names build-balanced) or not JSON.
    """
    path = dataset / INFO_FILE
    if not path.is_file():
        raise DecoderError(
            "dataset metadata is missing: build the dataset with `walkit-data build-balanced`",
            path=path,
        )
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise DecoderError(f"cannot read dataset metadata: {exc}", path=path) from exc
    if not isinstance(info, dict):
        raise DecoderError("dataset metadata is not a JSON object", path=path)
    return info


def _read_parquet(path: Path, columns: Sequence[str], what: str) -> pd.DataFrame:
    if not path.is_file():
        raise DecoderError(
            f"{what} is missing: build the dataset with `walkit-data build-balanced`", path=path
        )
    try:
        table = pd.read_parquet(path)
    except Exception as exc:
        raise DecoderError(f"cannot read {what}: {exc}", path=path) from exc
    missing = [name for name in columns if name not in table.columns]
    if missing:
        raise DecoderError(f"{what} lacks columns {', '.join(missing)}", path=path)
    return table


def read_frames(dataset: Path) -> pd.DataFrame:
    """Load dataset/data/frames.parquet, sorted by split, sequence and frame index.

    Raises:
        DecoderError: the file is missing, unreadable or lacks a contract column.
    """
    read_info(dataset)
    frames = _read_parquet(dataset / FRAMES_FILE, FRAME_COLUMNS, "the frame table")
    frames = frames.sort_values(["sequence_id", "frame_index"], kind="stable")
    return frames.reset_index(drop=True)


def read_transitions(dataset: Path, split: str | None = None) -> pd.DataFrame:
    """The frames of dataset/transitions/ (spans around label changes), of one split or all.

    Every span gets its own sequence_id (unique over trials), so windows never cross two spans.

    Returns:
        Rows sorted by sequence_id and frame_index; empty when the dataset has no transitions.

    Raises:
        DecoderError: a table is unreadable or lacks a contract column.
    """
    root = dataset / TRANSITIONS_DIR
    files = sorted(root.glob("*/*/frames.parquet")) if root.is_dir() else []
    tables = [_read_parquet(file, FRAME_COLUMNS, "a transitions table") for file in files]
    if split is not None:
        tables = [table[table["split"] == split] for table in tables]
    tables = [table for table in tables if len(table)]
    if not tables:
        return pd.DataFrame(columns=list(FRAME_COLUMNS))
    frames = pd.concat(tables, ignore_index=True)
    span = frames.groupby(["subject", "trial", "sequence_id"], sort=True).ngroup()
    frames = frames.assign(sequence_id=span.to_numpy(np.int64))
    frames = frames.sort_values(["sequence_id", "frame_index"], kind="stable")
    return frames.reset_index(drop=True)


@dataclass(frozen=True)
class WindowIndex:
    """Every window of `window` consecutive frames of one sequence, stride 1.

    Attributes:
        frames: the frame table the rows point into.
        rows: N×T positions into `frames`, oldest first.
        meta: one row per window: split, subject, trial, sequence_id, label, frame_index (last).
    """

    frames: pd.DataFrame
    rows: IntArray
    meta: pd.DataFrame

    def select(self, mask: npt.NDArray[np.bool_]) -> WindowIndex:
        """The windows where `mask` is true."""
        return WindowIndex(self.frames, self.rows[mask], self.meta[mask].reset_index(drop=True))

    def split(self, name: str) -> WindowIndex:
        """The windows of one split."""
        return self.select((self.meta["split"] == name).to_numpy())

    @property
    def labels(self) -> IntArray:
        """The class of every window (its last frame's label)."""
        return self.meta["label"].to_numpy(dtype=np.int64)


def window_index(frames: pd.DataFrame, window: int = WINDOW_LENGTH) -> WindowIndex:
    """Sliding windows inside each sequence; none crosses two sequences (DESIGN.md 4).

    Args:
        frames: rows of frames.parquet sorted by sequence_id then frame_index.
        window: frames per window.

    Returns:
        The windows; a sequence of n frames gives n − window + 1 of them; windows whose last
        frame is unlabelled are left out.
    """
    positions = np.arange(len(frames), dtype=np.int64)
    sequence = frames["sequence_id"].to_numpy()
    blocks: list[IntArray] = []
    if len(frames):
        starts = np.flatnonzero(np.r_[True, sequence[1:] != sequence[:-1]])
        ends = np.r_[starts[1:], len(frames)]
        offsets = np.arange(window, dtype=np.int64)
        for start, end in zip(starts, ends, strict=True):
            count = end - start - window + 1
            if count > 0:
                blocks.append(positions[start] + np.arange(count)[:, None] + offsets[None, :])
    rows = np.concatenate(blocks) if blocks else np.zeros((0, window), dtype=np.int64)
    last = frames.iloc[rows[:, -1]] if len(rows) else frames.iloc[:0]
    meta = last[["split", "subject", "trial", "sequence_id", "label", "frame_index"]]
    meta = meta.reset_index(drop=True)
    keep = (meta["label"] != NO_LABEL).to_numpy()
    return WindowIndex(frames, rows[keep], meta[keep].reset_index(drop=True))


def _sequence_groups(rows: IntArray) -> Iterator[tuple[int, int]]:
    # Windows of one sequence are contiguous in `rows`; decode each sequence's frames once.
    if not len(rows):
        return
    first = rows[:, 0]
    seq_break = np.flatnonzero(first[1:] != first[:-1] + 1) + 1
    starts = np.r_[0, seq_break]
    ends = np.r_[seq_break, len(rows)]
    yield from zip(starts.tolist(), ends.tolist(), strict=True)


def load_inputs(
    dataset: Path,
    index: WindowIndex,
    spec: InputSpec,
    *,
    cache_dir: Path | None = None,
    description: str = "inputs",
    show_progress: bool = True,
) -> UInt8Array:
    """Decode the frames once and compute every window's preprocessed input.

    Args:
        dataset: the dataset/ folder (image paths are relative to it).
        index: the windows to compute.
        spec: the input recipe.
        cache_dir: where to keep the result between runs (keyed by the frame table and recipe).
        description: text beside the progress bar.
        show_progress: draw a progress bar.

    Returns:
        N×C×size×size uint8.

    Raises:
        DecoderError: an image is missing or does not decode (named in the message).
    """
    cache = _cache_path(cache_dir, dataset, index, spec, "inputs") if cache_dir else None
    if cache is not None and cache.is_file():
        cached = np.load(cache)
        if cached.shape[0] == len(index.rows):
            return np.asarray(cached, dtype=np.uint8)
    paths = index.frames["rgb_path"].to_numpy()
    out: UInt8Array | None = None
    with progress_bar(disable=not show_progress) as progress:
        task = progress.add_task(description, total=len(index.rows))
        for start, end in _sequence_groups(index.rows):
            block = index.rows[start:end]
            needed = np.unique(block)
            decoded = {int(r): _read_frame(dataset, paths[r], index.frames, int(r)) for r in needed}
            for offset, window_rows in enumerate(block):
                frames = np.stack([decoded[int(r)] for r in window_rows])
                x = quantise(window_input(frames, spec))
                if out is None:
                    out = np.empty((len(index.rows), *x.shape), dtype=np.uint8)
                out[start + offset] = x
            progress.advance(task, end - start)
    if out is None:
        out = np.zeros((0, 3, spec.size, spec.size), dtype=np.uint8)
    if cache is not None:
        with atomic_path(cache) as tmp, tmp.open("wb") as handle:
            np.save(handle, out)
    return out


def _read_frame(dataset: Path, rel: object, frames: pd.DataFrame, row: int) -> UInt8Array:
    if not isinstance(rel, str) or not rel:
        record = frames.iloc[row]
        raise DecoderError(
            f"frame {record['frame_index']} has no rgb_path",
            path=dataset / FRAMES_FILE,
            trial=f"{record['subject']}/{record['trial']}",
        )
    return read_rgb(dataset / rel)


def load_masks(
    dataset: Path, index: WindowIndex, spec: InputSpec, *, show_progress: bool = True
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """The human mask of every window at the input's geometry, and which windows have one.

    A window's mask is the union of the masks of the frames its input uses (ADD: all of them,
    DIF: the first and last), cropped and resized like the input. A window is left out when a
    frame has no mask_path or is flagged `mask_valid == False`.

    Args:
        dataset: the dataset/ folder.
        index: the windows.
        spec: the input recipe (geometry).
        show_progress: draw a progress bar.

    Returns:
        (masks N×size×size bool, valid N bool); invalid windows hold an all-false mask.
    """
    frames = index.frames
    n = len(index.rows)
    masks = np.zeros((n, spec.size, spec.size), dtype=bool)
    valid = np.zeros(n, dtype=bool)
    if "mask_path" not in frames.columns or n == 0:
        return masks, valid
    paths = frames["mask_path"].to_numpy()
    flag = (
        frames["mask_valid"].fillna(False).to_numpy(dtype=bool)
        if "mask_valid" in frames.columns
        else np.ones(len(frames), dtype=bool)
    )
    usable = flag & np.array([isinstance(p, str) and bool(p) for p in paths])
    used = index.rows if spec.kind == "add" else index.rows[:, [0, -1]]
    valid = usable[used].all(axis=1)
    cache: dict[int, npt.NDArray[np.bool_]] = {}
    with progress_bar(disable=not show_progress) as progress:
        task = progress.add_task("masks", total=int(valid.sum()))
        for i in np.flatnonzero(valid):
            union: npt.NDArray[np.bool_] | None = None
            for r in used[i]:
                if int(r) not in cache:
                    if len(cache) > 256:
                        cache.clear()
                    cache[int(r)] = read_mask(dataset / str(paths[r]))
                union = cache[int(r)] if union is None else union | cache[int(r)]
            assert union is not None
            masks[i] = mask_geometry(union, spec)
            progress.advance(task)
    return masks, valid


def mask_geometry(mask: npt.NDArray[np.bool_], spec: InputSpec) -> npt.NDArray[np.bool_]:
    """Crop and resize a full-frame mask exactly like an input (same ROI, scale, padding)."""
    level = np.float32(255 * spec.window)
    image = mask.astype(np.float32) * level
    roi = scale_roi(REFERENCE_ROI_480, image.shape) if spec.crop else None
    scaled = preprocess(image, kind="add", window_length=spec.window, roi=roi, size=spec.size)
    return np.asarray(scaled >= 0.5)


def content_region(shape: tuple[int, int], spec: InputSpec) -> npt.NDArray[np.bool_]:
    """Where the input holds image content rather than zero padding, for a frame shape."""
    return mask_geometry(np.ones(shape, dtype=bool), spec)


def _cache_path(
    cache_dir: Path, dataset: Path, index: WindowIndex, spec: InputSpec, what: str
) -> Path:
    table = dataset / FRAMES_FILE
    stat = table.stat()
    digest = hashlib.sha256()
    digest.update(json.dumps([str(table.resolve()), stat.st_size, stat.st_mtime_ns]).encode())
    digest.update(json.dumps(spec.as_dict(), sort_keys=True).encode())
    digest.update(np.ascontiguousarray(index.rows).tobytes())
    paths = index.frames["rgb_path"].astype(str)
    digest.update(pd.util.hash_pandas_object(paths, index=False).to_numpy().tobytes())
    return cache_dir / f"{what}-{digest.hexdigest()[:20]}.npy"


@dataclass(frozen=True)
class UntrimmedTrial:
    """One whole test trial at 30 Hz: its frames (sorted by time) and, when known, its speed."""

    subject: str
    trial: str
    frames: pd.DataFrame
    speed_mps: float | None

    @property
    def name(self) -> str:
        """`SXX/TYY`."""
        return f"{self.subject}/{self.trial}"


def _speeds(dataset: Path) -> dict[tuple[str, str], float]:
    path = dataset / SEQUENCES_FILE
    if not path.is_file():
        return {}
    table = pd.read_parquet(path)
    column = next((c for c in ("speed_mps", "speed") if c in table.columns), None)
    if column is None or "subject" not in table.columns or "trial" not in table.columns:
        return {}
    return {
        (str(s), str(t)): float(v)
        for s, t, v in table[["subject", "trial", column]].drop_duplicates().itertuples(index=False)
    }


def speeds_from_index(synced: Path) -> dict[tuple[str, str], float]:
    """Gait speed of every trial from synced/index.parquet (subject, trial, speed_mps).

    dataset/ does not record speeds; the synced/ index does. Missing or unreadable: empty.
    """
    path = synced / "index.parquet"
    try:
        table = pd.read_parquet(path, columns=["subject", "trial", "speed_mps"])
    except Exception:
        return {}
    return {
        (str(s), str(t)): float(v)
        for s, t, v in table.itertuples(index=False)
        if v is not None and np.isfinite(v)
    }


def untrimmed_trials(
    dataset: Path, speeds: dict[tuple[str, str], float] | None = None, *, split: str = "test"
) -> list[UntrimmedTrial]:
    """Every untrimmed trial of a split under dataset/untrimmed/ (any Parquet file there).

    Args:
        dataset: the dataset/ folder.
        speeds: (subject, trial) → gait speed, where the dataset itself does not say.
        split: the split whose trials are wanted (the frames' `split` column).

    Returns:
        The trials sorted by subject and trial.

    Raises:
        DecoderError: no untrimmed trial of the split exists, or a file lacks a contract
            column.
    """
    root = dataset / UNTRIMMED_DIR
    files = sorted(root.rglob("*.parquet")) if root.is_dir() else []
    if not files:
        raise DecoderError(
            "no untrimmed test trial: build the dataset with `walkit-data build-balanced`",
            path=root,
        )
    speeds = {**(speeds or {}), **_speeds(dataset)}
    trials: list[UntrimmedTrial] = []
    for file in files:
        table = _read_parquet(file, UNTRIMMED_COLUMNS, "an untrimmed trial table")
        if "split" in table.columns:
            table = table[table["split"] == split]
        elif split != "test":  # tables without a split column are test trials
            continue
        for (subject, trial), rows in table.groupby(["subject", "trial"], sort=True):
            rows = rows.sort_values("t_ns", kind="stable").reset_index(drop=True)
            speed: float | None = None
            for column in ("speed_mps", "speed"):
                if column in rows.columns and rows[column].notna().any():
                    speed = float(rows[column].dropna().iloc[0])
            if speed is None:
                speed = speeds.get((str(subject), str(trial)))
            trials.append(UntrimmedTrial(str(subject), str(trial), rows, speed))
    if not trials:
        hint = " (build it with `--untrimmed-splits test,val`)" if split != "test" else ""
        raise DecoderError(f"no untrimmed {split} trial in the dataset{hint}", path=root)
    return sorted(trials, key=lambda tr: (tr.subject, tr.trial))
