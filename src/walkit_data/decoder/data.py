"""Reading dataset/ for the decoder: frame tables, 4-frame windows, preprocessed inputs and masks.

The files are read with the dataset stage's reader (`walkit_data.dataset.files`, its errors given
as `DecoderError`s naming the file); the walking speed of an untrimmed trial is the one info.json
records. The inputs are computed with `walkit_data.dataset.inputs` (the dataset stage's code),
so training, evaluation and online decoding see exactly the same DIF/ADD pipeline. Preprocessed
inputs are kept in memory as uint8 (a [0, 1] input quantised to 1/255) to keep CPU training fast.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt
import pandas as pd

from walkit_data.atomic import atomic_path
from walkit_data.contracts import NO_LABEL, WINDOW_LENGTH
from walkit_data.dataset import files as dataset_files
from walkit_data.dataset.errors import DatasetError
from walkit_data.dataset.files import DATA_DIR, TRANSITIONS_DIR, UNTRIMMED_DIR, data_files
from walkit_data.dataset.files import INFO_FILE as INFO_NAME
from walkit_data.dataset.files import SEQUENCES_FILE as SEQUENCES_NAME
from walkit_data.dataset.inputs import (
    REFERENCE_ROI_480,
    InputKind,
    add_input,
    dif_input,
    preprocess,
    scale_roi,
)
from walkit_data.dataset.integrity import HashCache, ManifestCheck
from walkit_data.decoder.errors import DecoderError
from walkit_data.errors import WalkitError
from walkit_data.formats.dataset import DatasetInfo
from walkit_data.parallel import progress_bar

INFO_FILE: Final = Path(INFO_NAME)
SEQUENCES_FILE: Final = Path(SEQUENCES_NAME)
HASHES_FILE: Final = "sha256.json"
NO_VERIFY_HINT: Final = "rebuild it or pass --no-verify"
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
RGB_CHANNELS: Final = 3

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


def _decoder_error(exc: DatasetError, trial: str | None = None) -> DecoderError:
    return DecoderError(exc.reason, path=exc.path, trial=trial or exc.trial)


def read_rgb(path: Path) -> UInt8Array:
    """Decode an RGB PNG as H×W×3 uint8 in RGB order.

    Raises:
        DecoderError: the file is missing or does not decode.
    """
    try:
        return dataset_files.read_rgb(path)
    except DatasetError as exc:
        raise _decoder_error(exc) from exc


def read_mask(path: Path) -> npt.NDArray[np.bool_]:
    """Decode an 8-bit mask PNG as H×W bool (nonzero = human).

    Raises:
        DecoderError: the file is missing or does not decode.
    """
    try:
        return dataset_files.read_mask(path)
    except DatasetError as exc:
        raise _decoder_error(exc) from exc


def read_info(dataset: Path) -> DatasetInfo:
    """Load dataset/meta/info.json (its contract fields checked by the dataset stage's reader).

    Raises:
        DecoderError: missing (the message names build-balanced), not JSON or of the wrong
            shape (the message names the field).
    """
    try:
        return dataset_files.read_info(dataset)
    except DatasetError as exc:
        raise _decoder_error(exc) from exc


class DatasetFiles:
    """The files of a dataset the decoder reads, checked against its manifest.json before use.

    With `verify`, meta/info.json and meta/sequences.parquet are checked at once and every other
    file before it is read: its size, then its sha256; a changed one is refused naming it.
    Without, nothing is refused. Either way `content_key` says what a list of files holds, so
    the input cache follows their content, not their names or times.

    Args:
        root: the dataset folder.
        verify: check against the manifest (`--no-verify` turns it off).
        cache_dir: where the sha256 cache is kept between runs (None: this run only).

    Attributes:
        info: meta/info.json, read (after its check) with its shape checked.

    Raises:
        DecoderError: the dataset, its manifest or a meta file is missing, malformed or changed.
    """

    def __init__(self, root: Path, *, verify: bool = True, cache_dir: Path | None = None) -> None:
        self.root = root
        self.verify = verify
        self.hashes = HashCache(cache_dir / HASHES_FILE if cache_dir is not None else None)
        self._check: ManifestCheck | None = None
        self.listed: frozenset[str] = frozenset()  # the manifest's files (verifying only)
        if verify:
            if not (root / INFO_FILE).is_file():
                read_info(root)  # raises, naming the command that builds a dataset
            try:
                manifest = dataset_files.read_manifest(root)
            except DatasetError as exc:
                raise DecoderError(f"{exc.reason}; {NO_VERIFY_HINT}", path=exc.path) from exc
            self._check = ManifestCheck(root, manifest, self.hashes)
            self.listed = frozenset(manifest.files)
            meta = [INFO_NAME]
            if SEQUENCES_NAME in manifest.files or (root / SEQUENCES_FILE).exists():
                meta.append(SEQUENCES_NAME)
            self.check(meta)
        # Every command reads it, even one that needs none of its fields: a dataset whose
        # metadata is malformed is not used at all.
        self.info = read_info(root)

    def __repr__(self) -> str:
        return f"DatasetFiles(root={str(self.root)!r}, verify={self.verify})"

    def check(self, relatives: Iterable[str]) -> None:
        """Refuse files (relative to the dataset) that differ from the manifest; none when not
        verifying.

        Raises:
            DecoderError: the first changed, missing or unlisted file, named.
        """
        if self._check is None:
            return
        try:
            self._check.check(relatives)
        except DatasetError as exc:
            raise DecoderError(f"{exc.reason}; {NO_VERIFY_HINT}", path=exc.path) from exc
        finally:
            self.hashes.save()

    def content_key(self, relatives: Sequence[str]) -> str:
        """A sha256 over the contents of files, in order: the manifest's hashes once checked,
        the files' own hashes when not verifying.

        Raises:
            DecoderError: a file cannot be read (or, verifying, differs from the manifest).
        """
        digest = hashlib.sha256()
        if self._check is not None:
            self.check(relatives)
            listed = self._check.manifest.files
            for relative in relatives:
                digest.update(listed[relative].sha256.encode())
            return digest.hexdigest()
        try:
            for relative in relatives:
                digest.update(self.hashes.sha256(self.root / relative).encode())
        except OSError as exc:
            raise DecoderError(
                f"cannot read: {exc.strerror or exc}", path=exc.filename or self.root
            ) from exc
        finally:
            self.hashes.save()
        return digest.hexdigest()


def _read_parquet(
    path: Path, columns: Sequence[str], what: str, *, plain: bool = False
) -> pd.DataFrame:
    """A table, checked for `columns`; `plain` leaves embedded image bytes unread."""
    try:
        return dataset_files.read_table(path, columns, what, plain=plain)
    except DatasetError as exc:
        raise _decoder_error(exc) from exc


def read_frames(dataset: Path, files: DatasetFiles | None = None) -> pd.DataFrame:
    """Load every dataset/data/*.parquet (the splits' shards), sorted by sequence and frame index.

    Verifying, a shard the manifest lists but data/ lacks is refused too: a lost file would
    otherwise silently drop its frames.

    Args:
        dataset: the dataset/ folder.
        files: checks the table against the manifest first (None: read as it is).

    Raises:
        DecoderError: the file is missing, unreadable, changed or lacks a contract column.
    """
    try:
        present = data_files(dataset)
    except DatasetError as exc:
        raise _decoder_error(exc) from exc
    if files is not None:
        listed = {name for name in files.listed if name.startswith(f"{DATA_DIR}/")}
        files.check(sorted(listed | set(present)))
    read_info(dataset)
    try:
        return dataset_files.read_frames(dataset, FRAME_COLUMNS)
    except DatasetError as exc:
        raise _decoder_error(exc) from exc


def read_transitions(
    dataset: Path, split: str | None = None, files: DatasetFiles | None = None
) -> pd.DataFrame:
    """The frames of dataset/transitions/ (spans around label changes), of one split or all.

    Every span gets its own sequence_id (unique over trials), so windows never cross two spans.
    With `files`, the tables are checked against the manifest before they are read.

    Returns:
        Rows sorted by sequence_id and frame_index; empty when the dataset has no transitions.

    Raises:
        DecoderError: a table is unreadable, changed or lacks a contract column.
    """
    found = dataset_files.trial_tables(dataset, TRANSITIONS_DIR)
    if files is not None:
        files.check(file.relative_to(dataset).as_posix() for file in found)
    tables = [_read_parquet(file, FRAME_COLUMNS, "a transitions table") for file in found]
    if split is not None:
        tables = [table[table["split"] == split] for table in tables]
    tables = [table for table in tables if len(table)]
    if not tables:
        return pd.DataFrame(columns=list(FRAME_COLUMNS))
    frames = pd.concat(tables, ignore_index=True)
    span = frames.groupby(["subject", "trial", "sequence_id"], sort=True).ngroup()
    return dataset_files.sort_frames(frames.assign(sequence_id=span.to_numpy(np.int64)))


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
    """Sliding windows inside each sequence; none crosses two sequences (docs/design.md).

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
    files: DatasetFiles | None = None,
    description: str = "inputs",
    show_progress: bool = True,
) -> UInt8Array:
    """Decode the frames once and compute every window's preprocessed input.

    Args:
        dataset: the dataset/ folder (image paths are relative to it).
        index: the windows to compute.
        spec: the input recipe.
        cache_dir: where to keep the result between runs, keyed by the recipe, the windows and
            the content of every image they use (never by names or times).
        files: checks the images against the manifest before they are read (None: no check).
        description: text beside the progress bar.
        show_progress: draw a progress bar.

    Returns:
        N×C×size×size uint8.

    Raises:
        DecoderError: an image is missing, changed or does not decode (named in the message).
    """
    paths = index.frames["rgb_path"].to_numpy()
    used = [paths[r] for r in np.unique(index.rows)]
    named = all(isinstance(rel, str) and rel for rel in used)  # else _read_frame names the row
    if named and files is not None:
        files.check(used)
    cache: Path | None = None
    if cache_dir is not None and named:
        files = files or DatasetFiles(dataset, verify=False, cache_dir=cache_dir)
        cache = _cache_path(cache_dir, files, index, spec, used)
        cached = _load_cached(cache, (len(index.rows), RGB_CHANNELS, spec.size, spec.size))
        if cached is not None:
            return cached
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
        out = np.zeros((0, RGB_CHANNELS, spec.size, spec.size), dtype=np.uint8)
    if cache is not None:
        with atomic_path(cache) as tmp, tmp.open("wb") as handle:
            np.save(handle, out)
    return out


def _read_frame(dataset: Path, rel: object, frames: pd.DataFrame, row: int) -> UInt8Array:
    if not isinstance(rel, str) or not rel:
        record = frames.iloc[row]
        raise DecoderError(
            f"frame {record['frame_index']} has no rgb_path",
            path=dataset / DATA_DIR,
            trial=f"{record['subject']}/{record['trial']}",
        )
    return read_rgb(dataset / rel)


def load_masks(
    dataset: Path,
    index: WindowIndex,
    spec: InputSpec,
    *,
    files: DatasetFiles | None = None,
    show_progress: bool = True,
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """The human mask of every window at the input's geometry, and which windows have one.

    A window's mask is the union of the masks of the frames its input uses (ADD: all of them,
    DIF: the first and last), cropped and resized like the input. A window is left out when a
    frame has no mask_path or is flagged `mask_valid == False`.

    Args:
        dataset: the dataset/ folder.
        index: the windows.
        spec: the input recipe (geometry).
        files: checks the masks against the manifest before they are read (None: no check).
        show_progress: draw a progress bar.

    Returns:
        (masks N×size×size bool, valid N bool); invalid windows hold an all-false mask.

    Raises:
        DecoderError: a mask is missing, changed or does not decode (named in the message).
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
    if files is not None:
        files.check(str(paths[r]) for r in np.unique(used[valid]))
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
    cache_dir: Path, files: DatasetFiles, index: WindowIndex, spec: InputSpec, used: list[str]
) -> Path:
    # The inputs depend on the recipe, the windows (positions into the frame table) and what
    # the images at those positions hold; `used` are the images of np.unique(index.rows).
    digest = hashlib.sha256()
    digest.update(json.dumps(spec.as_dict(), sort_keys=True).encode())
    digest.update(np.ascontiguousarray(index.rows, dtype=np.int64).tobytes())
    digest.update(np.unique(index.rows).astype(np.int64).tobytes())
    digest.update(files.content_key(used).encode())
    return cache_dir / f"inputs-{digest.hexdigest()[:32]}.npy"


def _load_cached(cache: Path, shape: tuple[int, int, int, int]) -> UInt8Array | None:
    # A cache file is ours and only saves time: a damaged or odd one is computed again.
    if not cache.is_file():
        return None
    try:
        cached = np.load(cache, allow_pickle=False)
    except (OSError, ValueError):
        return None
    if cached.dtype != np.uint8 or cached.shape != shape:
        return None
    return np.asarray(cached)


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


def speeds_from_index(synced: Path) -> dict[tuple[str, str], float | None]:
    """Walking speed of every trial of a synced/ folder (its index.parquet, through sync's reader):
    the `--synced` override of what the dataset records.

    Raises:
        DecoderError: synced/ or its index is missing, unreadable or malformed.
    """
    from walkit_data.sync.files import read_synced_index

    try:
        listed = read_synced_index(Path(synced))
    except WalkitError as exc:
        raise DecoderError(exc.reason, path=exc.path) from exc
    return {(entry.subject, entry.trial): entry.speed_mps for entry in listed}


def recorded_speeds(dataset: Path) -> dict[tuple[str, str], float | None]:
    """Walking speed of every untrimmed trial as info.json records it (`untrimmed.speed_mps`).

    Raises:
        DecoderError: info.json is missing, malformed, or lacks the field (an older build).
    """
    try:
        return dataset_files.untrimmed_speeds(dataset, read_info(dataset))
    except DatasetError as exc:
        raise _decoder_error(exc) from exc


def untrimmed_trials(
    dataset: Path,
    speeds: dict[tuple[str, str], float | None] | None = None,
    *,
    split: str = "test",
    files: DatasetFiles | None = None,
) -> list[UntrimmedTrial]:
    """Every untrimmed trial of a split (dataset/untrimmed/SXX/TYY/frames.parquet).

    Args:
        dataset: the dataset/ folder.
        speeds: (subject, trial) -> walking speed, overriding the dataset's (`--synced`); None
            takes info.json's `untrimmed.speed_mps`.
        split: the split whose trials are wanted (the frames' `split` column).
        files: checks the tables against the manifest before they are read (None: no check).

    Returns:
        The trials sorted by subject and trial.

    Raises:
        DecoderError: no untrimmed trial of the split exists, a file changed or lacks a
            contract column, or info.json does not record a trial's speed.
    """
    root = dataset / UNTRIMMED_DIR
    found = dataset_files.trial_tables(dataset, UNTRIMMED_DIR)
    if not found:
        raise DecoderError(
            "no untrimmed test trial: build the dataset with `walkit-data build-balanced`",
            path=root,
        )
    if files is not None:
        files.check(file.relative_to(dataset).as_posix() for file in found)
    recorded = speeds is None
    known = recorded_speeds(dataset) if speeds is None else speeds
    trials: list[UntrimmedTrial] = []
    for file in found:
        table = _read_parquet(file, UNTRIMMED_COLUMNS, "an untrimmed trial table")
        if "split" in table.columns:
            table = table[table["split"] == split]
        elif split != "test":  # tables without a split column are test trials
            continue
        for (subject, trial), rows in table.groupby(["subject", "trial"], sort=True):
            key = (str(subject), str(trial))
            if recorded and key not in known:
                raise DecoderError(
                    "field 'untrimmed.speed_mps' lacks this trial: rebuild the dataset with "
                    "`walkit-data build-balanced`",
                    path=dataset / INFO_FILE,
                    trial=f"{subject}/{trial}",
                )
            rows = rows.sort_values("t_ns", kind="stable").reset_index(drop=True)
            trials.append(UntrimmedTrial(key[0], key[1], rows, known.get(key)))
    if not trials:
        hint = " (build it with `--untrimmed-splits test,val`)" if split != "test" else ""
        raise DecoderError(f"no untrimmed {split} trial in the dataset{hint}", path=root)
    return sorted(trials, key=lambda tr: (tr.subject, tr.trial))
