"""manifest.json (sha256 of every file of a dataset) and `dataset verify`; the readers of it and
of info.json are `walkit_data.dataset.files`."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from walkit_data.dataset.errors import DatasetError, VerifyError
from walkit_data.dataset.files import (
    DATA_DIR,
    INFO_FILE,
    MANIFEST_FILE,
    SEQUENCES_FILE,
    read_frames,
    read_info,
    read_manifest,
    read_table,
)

__all__ = [
    "INFO_FILE",
    "MANIFEST_FILE",
    "SEQUENCES_FILE",
    "VerifyReport",
    "dataset_files",
    "read_info",
    "read_manifest",
    "verify_dataset",
    "write_manifest",
    "write_manifest_entries",
]
from walkit_data.dataset.images import sha256_file
from walkit_data.dataset.integrity import CHANGED, HashCache, ManifestCheck
from walkit_data.formats import dataset as dataset_format
from walkit_data.formats.dataset import DatasetInfo


def dataset_files(root: Path) -> list[str]:
    """Every file of the dataset, relative, sorted; the manifest itself and temp files excluded."""
    names = []
    for path in root.rglob("*"):
        if not path.is_file():
            continue
        relative = path.relative_to(root).as_posix()
        if relative == MANIFEST_FILE or any(part.startswith(".") for part in Path(relative).parts):
            continue
        names.append(relative)
    return sorted(names)


def write_manifest(
    root: Path, known: dict[str, str] | None = None, *, files: Iterable[str] | None = None
) -> None:
    """Write manifest.json listing the sha256 and size of every file under `root`.

    Args:
        root: the dataset folder.
        known: sha256 already computed while writing (relative path -> digest), to skip rereads.
        files: list only these (the build's own files; a file a person added stays unlisted).
    """
    known = known or {}
    names = dataset_files(root) if files is None else sorted(files)
    write_manifest_entries(root, ((name, known.get(name)) for name in names))


def write_manifest_entries(root: Path, entries: Iterable[tuple[str, str | None]]) -> int:
    """Write manifest.json from (relative path, sha256 or None: hash it) in sorted order.

    The file is written as it goes (a study lists half a million files), byte for byte what
    `json.dumps(payload, indent=2)` gives, atomically.

    Returns:
        The number of files listed.

    Raises:
        DatasetError: the names are not strictly increasing (no manifest is left).
    """
    listed = (
        (relative, digest or sha256_file(root / relative), (root / relative).stat().st_size)
        for relative, digest in entries
    )
    try:
        return dataset_format.dump_manifest(root, listed)
    except dataset_format.FormatError as exc:
        raise DatasetError(exc.reason, path=exc.path) from exc


@dataclass
class VerifyReport:
    """What `dataset verify` checked."""

    files: int = 0
    images_decoded: int = 0
    problems: list[str] = field(default_factory=list)


def _png_spec(kind: str, info: DatasetInfo) -> tuple[tuple[int, ...], str] | None:
    spec = None if info.images is None else info.images.get(kind)
    if spec is None or spec.shape is None:
        return None
    return spec.shape, spec.dtype


def verify_dataset(root: Path, *, decode: bool = True) -> VerifyReport:
    """Recheck a dataset: manifest hashes, no extra or missing file, counts, PNG shapes/dtypes.

    Args:
        root: the dataset folder.
        decode: also decode every PNG and compare its shape and dtype with info.json.

    Returns:
        The report (no problems when it passes).

    Raises:
        VerifyError: the first problem found, naming the file.
        DatasetError: info.json is missing or of the wrong shape (naming the field).
    """
    manifest = read_manifest(root)
    report = VerifyReport()
    present = set(dataset_files(root))
    for relative in sorted(present - set(manifest.files)):
        raise VerifyError(f"not in manifest.json: {CHANGED}", path=root / relative)
    ManifestCheck(root, manifest, HashCache()).check(manifest.files)
    report.files = len(manifest.files)

    info_path = root / INFO_FILE
    info = read_info(root)
    frames = _read_frames(root, ("split", "sequence_id", "label"))
    sequences = _read_table(root / SEQUENCES_FILE, ("split",))
    _check_counts(info, frames, sequences, info_path)

    if decode:
        pngs = sorted(
            p
            for p in present
            if p.startswith(("images/", "untrimmed/", "transitions/")) and p.endswith(".png")
        )
        for relative in pngs:
            kind = Path(relative).parent.name
            spec = _png_spec(kind, info)
            image = cv2.imread(str(root / relative), cv2.IMREAD_UNCHANGED)
            if image is None:
                raise VerifyError("PNG does not decode", path=root / relative)
            if spec is not None and (image.shape != spec[0] or str(image.dtype) != spec[1]):
                raise VerifyError(
                    f"PNG decodes to {image.dtype} {image.shape}, info.json records "
                    f"{spec[1]} {spec[0]}",
                    path=root / relative,
                )
            report.images_decoded += 1
    return report


def _read_frames(root: Path, columns: tuple[str, ...]) -> pd.DataFrame:
    """The balanced frames of every data/*.parquet (image bytes left out)."""
    try:
        return read_frames(root, columns)
    except VerifyError:
        raise
    except DatasetError as exc:
        raise VerifyError(exc.reason, path=exc.path or root / DATA_DIR) from exc


def _read_table(path: Path, columns: tuple[str, ...]) -> pd.DataFrame:
    try:
        return read_table(path, columns, "the table")
    except DatasetError as exc:
        raise VerifyError(exc.reason, path=exc.path) from exc


def _check_counts(
    info: DatasetInfo, frames: pd.DataFrame, sequences: pd.DataFrame, info_path: Path
) -> None:
    window = info.window
    length = info.sequence_length
    if info.total_frames != len(frames):
        raise VerifyError(
            f"total_frames {info.total_frames} but data/*.parquet hold {len(frames)} rows",
            path=info_path,
        )
    sizes = frames.groupby("sequence_id").size()
    if len(sizes) and (sizes != length).any():
        bad = int(sizes[sizes != length].index[0])
        raise VerifyError(f"sequence {bad} does not have {length} frames", path=info_path)
    for split, entry in info.splits.items():
        part = sequences[sequences["split"] == split]
        counts = {
            "sequences": (entry.sequences, len(part)),
            "frames": (entry.frames, int((frames["split"] == split).sum())),
            "windows": (entry.windows, len(part) * (length - window + 1)),
        }
        for name, (recorded, value) in counts.items():
            if recorded != value:
                raise VerifyError(
                    f"splits.{split}.{name} is {recorded}, the data give {value}",
                    path=info_path,
                )
    per_class = frames.groupby("label").size()
    if len(per_class) and np.unique(per_class.to_numpy()).size > 1:
        raise VerifyError(f"classes are not balanced: {per_class.to_dict()}", path=info_path)
