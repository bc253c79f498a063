"""manifest.json (sha256 of every file of a dataset), the readers of it and of info.json, and
`dataset verify`."""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np
import pandas as pd

from walkit_data.atomic import write_json
from walkit_data.contracts import SCHEMA_VERSION
from walkit_data.dataset.errors import DatasetError, VerifyError
from walkit_data.dataset.images import sha256_file
from walkit_data.dataset.integrity import CHANGED, HashCache, ManifestCheck

MANIFEST_FILE = "manifest.json"
INFO_FILE = "meta/info.json"
SEQUENCES_FILE = "meta/sequences.parquet"
_SHA256 = re.compile(r"[0-9a-f]{64}")


@dataclass(frozen=True)
class ManifestEntry:
    """What manifest.json records of one file."""

    sha256: str
    bytes: int


@dataclass(frozen=True)
class Manifest:
    """A dataset's manifest.json: relative posix path -> sha256 and size."""

    path: Path
    files: dict[str, ManifestEntry]


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int | float):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "a list"
    return "an object" if isinstance(value, dict) else type(value).__name__


_EXPECTED: Final = {
    "non-negative integer": lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0,
    "positive integer": lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1,
    "number": lambda v: isinstance(v, int | float) and not isinstance(v, bool),
    "string": lambda v: isinstance(v, str),
    "list": lambda v: isinstance(v, list),
    "object": lambda v: isinstance(v, dict),
}


def _field(document: dict[str, Any], name: str, expected: str, where: str, path: Path) -> Any:
    """`document[name]`, which must be of the `expected` kind (a key of _EXPECTED)."""
    label = f"{where}.{name}" if where else name
    if name not in document:
        raise DatasetError(f"field {label!r} is missing", path=path)
    value = document[name]
    if not _EXPECTED[expected](value):
        shown = f"{_kind(value)} ({value!r})" if isinstance(value, int | float) else _kind(value)
        article = "an" if expected[0] in "aeiou" else "a"
        raise DatasetError(f"field {label!r} is {shown}, expected {article} {expected}", path=path)
    return value


def _json_object(path: Path, what: str, error: type[DatasetError]) -> dict[str, Any]:
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise error(f"cannot read {what}: {exc.strerror or exc}", path=path) from exc
    except ValueError as exc:
        raise error(f"{what} is not JSON: {exc}", path=path) from exc
    if not isinstance(payload, dict):
        raise error(f"{what} is {_kind(payload)}, expected a JSON object", path=path)
    return payload


def read_manifest(root: Path) -> Manifest:
    """Read and check the shape of a dataset's manifest.json.

    Args:
        root: the dataset folder.

    Returns:
        The manifest.

    Raises:
        VerifyError: missing, not JSON, or of the wrong shape (the message names the field).
    """
    path = root / MANIFEST_FILE
    try:
        payload = _json_object(path, "the manifest", VerifyError)
    except FileNotFoundError as exc:
        raise VerifyError(
            "no manifest.json: `walkit-data build-balanced` did not finish", path=path
        ) from exc
    try:
        listed = _field(payload, "files", "object", "", path)
        files = {relative: _entry(relative, entry, path) for relative, entry in listed.items()}
    except VerifyError:
        raise
    except DatasetError as exc:
        raise VerifyError(exc.reason, path=path) from exc
    return Manifest(path, files)


def _entry(relative: str, entry: Any, path: Path) -> ManifestEntry:
    # One call per file of the dataset (tens of thousands): plain string and type tests.
    parts = relative.split("/")
    if not relative or relative.startswith("/") or ".." in parts or "" in parts or "\\" in relative:
        raise DatasetError(f"files[{relative!r}] is not a path inside the dataset", path=path)
    if type(entry) is dict:
        digest, size = entry.get("sha256"), entry.get("bytes")
        if type(digest) is str and _SHA256.fullmatch(digest) and type(size) is int and size >= 0:
            return ManifestEntry(digest, size)
    where = f"files[{relative!r}]"
    if not isinstance(entry, dict):
        raise DatasetError(f"{where} is {_kind(entry)}, expected an object", path=path)
    _field(entry, "sha256", "string", where, path)
    _field(entry, "bytes", "non-negative integer", where, path)
    raise DatasetError(f"{where}.sha256 is not a sha256 hex digest", path=path)


_INFO_FIELDS: Final = (
    ("schema_version", "non-negative integer"),
    ("fps", "number"),
    ("sequence_length", "positive integer"),
    ("window", "positive integer"),
    ("total_frames", "non-negative integer"),
    ("splits", "object"),
)
_SPLIT_FIELDS: Final = (
    ("subjects", "list"),
    ("sequences", "non-negative integer"),
    ("frames", "non-negative integer"),
    ("windows", "non-negative integer"),
)


def read_info(root: Path) -> dict[str, Any]:
    """Read meta/info.json and check the shape of the fields the contract defines.

    Args:
        root: the dataset folder.

    Returns:
        The document; the fields of DESIGN.md 3.3 are there with the right types.

    Raises:
        DatasetError: missing (the message names build-balanced), unreadable, not JSON or of the
            wrong shape (the message names the field).
    """
    path = root / INFO_FILE
    try:
        info = _json_object(path, "dataset metadata", DatasetError)
    except FileNotFoundError as exc:
        raise DatasetError(
            "dataset metadata is missing: build the dataset with `walkit-data build-balanced`",
            path=path,
        ) from exc
    for name, expected in _INFO_FIELDS:
        _field(info, name, expected, "", path)
    for split, entry in info["splits"].items():
        where = f"splits.{split}"
        if not isinstance(entry, dict):
            raise DatasetError(f"field {where!r} is {_kind(entry)}, expected an object", path=path)
        for name, expected in _SPLIT_FIELDS:
            _field(entry, name, expected, where, path)
    images = info.get("images", {})
    if not isinstance(images, dict):
        raise DatasetError(f"field 'images' is {_kind(images)}, expected an object", path=path)
    for kind, spec in images.items():
        where = f"images.{kind}"
        if not isinstance(spec, dict):
            raise DatasetError(f"field {where!r} is {_kind(spec)}, expected an object", path=path)
        shape = _field(spec, "shape", "list", where, path)
        if not all(_EXPECTED["positive integer"](side) for side in shape):
            raise DatasetError(f"field '{where}.shape' is not a list of sizes", path=path)
        _field(spec, "dtype", "string", where, path)
    return info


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
) -> dict[str, Any]:
    """Write manifest.json listing the sha256 and size of every file under `root`.

    Args:
        root: the dataset folder.
        known: sha256 already computed while writing (relative path -> digest), to skip rereads.
        files: list only these (the build's own files; a file a person added stays unlisted).

    Returns:
        The manifest payload.
    """
    known = known or {}
    listed = {}
    for relative in dataset_files(root) if files is None else sorted(files):
        path = root / relative
        digest = known.get(relative) or sha256_file(path)
        listed[relative] = {"sha256": digest, "bytes": path.stat().st_size}
    payload = {"schema_version": SCHEMA_VERSION, "algorithm": "sha256", "files": listed}
    write_json(root / MANIFEST_FILE, payload)
    return payload


@dataclass
class VerifyReport:
    """What `dataset verify` checked."""

    files: int = 0
    images_decoded: int = 0
    problems: list[str] = field(default_factory=list)


def _png_spec(kind: str, info: dict[str, Any]) -> tuple[tuple[int, ...], str] | None:
    spec = info.get("images", {}).get(kind)
    if not spec:
        return None
    return tuple(spec["shape"]), str(spec["dtype"])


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
    from walkit_data.dataset.hub import DATA_DIR, read_frame_tables

    try:
        table = read_frame_tables(root)
    except DatasetError as exc:
        raise VerifyError(exc.reason, path=exc.path or root / DATA_DIR) from exc
    missing = [name for name in columns if name not in table.columns]
    if missing:
        raise VerifyError(
            f"the frame tables lack columns {', '.join(missing)}", path=root / DATA_DIR
        )
    return table


def _read_table(path: Path, columns: tuple[str, ...]) -> pd.DataFrame:
    try:
        table = pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises several types for a damaged file
        raise VerifyError(f"cannot read the table: {exc}", path=path) from exc
    missing = [name for name in columns if name not in table.columns]
    if missing:
        raise VerifyError(f"the table lacks columns {', '.join(missing)}", path=path)
    return table


def _check_counts(
    info: dict[str, Any], frames: pd.DataFrame, sequences: pd.DataFrame, info_path: Path
) -> None:
    window = int(info["window"])
    length = int(info["sequence_length"])
    if int(info["total_frames"]) != len(frames):
        raise VerifyError(
            f"total_frames {info['total_frames']} but data/*.parquet hold {len(frames)} rows",
            path=info_path,
        )
    sizes = frames.groupby("sequence_id").size()
    if len(sizes) and (sizes != length).any():
        bad = int(sizes[sizes != length].index[0])
        raise VerifyError(f"sequence {bad} does not have {length} frames", path=info_path)
    for split, entry in info["splits"].items():
        part = sequences[sequences["split"] == split]
        counts = {
            "sequences": len(part),
            "frames": int((frames["split"] == split).sum()),
            "windows": len(part) * (length - window + 1),
        }
        for name, value in counts.items():
            if int(entry[name]) != value:
                raise VerifyError(
                    f"splits.{split}.{name} is {entry[name]}, the data give {value}",
                    path=info_path,
                )
    per_class = frames.groupby("label").size()
    if len(per_class) and np.unique(per_class.to_numpy()).size > 1:
        raise VerifyError(f"classes are not balanced: {per_class.to_dict()}", path=info_path)
