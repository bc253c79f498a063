"""dataset/ metadata as records: meta/info.json (`DatasetInfo`) and manifest.json (`Manifest`).

build-balanced writes both (`dump_info`, `dump_manifest`); `dataset verify`, the loaders, the
hub upload and the decoder read them (`load_info`, `load_manifest`, through
`walkit_data.dataset.files`, which gives a mistake as the dataset stage's error). The keys are in
docs/contracts.md (dataset/) and docs/internals.md (dataset/ layout). Fields are the keys in
the order the build writes them, so `dump_info` writes the bytes the build has always written;
a key an earlier build did not write is None and stays out when the record is written again.

The fields the contract defines (`schema_version`, `fps`, `sequence_length`, `window`,
`total_frames`, `splits`, `images`) are checked as they always were, each mistake one line
naming the field ("field 'splits.train.frames' is a string, expected a non-negative integer");
the other keys are refused only when of the wrong type. What varies with the build's options
or from trial to trial (the options, a trial's input hashes, the skipped trials' reasons, the
untrimmed trials' speeds, which the decoder checks where it reads them) is kept as JSON.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Final

from walkit_data.atomic import atomic_path, write_json
from walkit_data.contracts import SCHEMA_VERSION
from walkit_data.formats.json_fields import (
    Fields,
    FormatError,
    JsonObject,
    JsonRecord,
    JsonValue,
)

__all__ = [
    "INFO_FILE",
    "MANIFEST_FILE",
    "WRITTEN_BY",
    "DatasetInfo",
    "DatasetSource",
    "FormatError",
    "ImageSpec",
    "Manifest",
    "ManifestEntry",
    "MaskCounts",
    "SplitCounts",
    "TransitionsInfo",
    "UntrimmedInfo",
    "dump_info",
    "dump_manifest",
    "is_number",
    "json_kind",
    "load_info",
    "load_manifest",
]

WRITTEN_BY: Final = "walkit-data build-balanced"
MANIFEST_FILE: Final = "manifest.json"
INFO_FILE: Final = "meta/info.json"

_SHA256: Final = re.compile(r"[0-9a-f]{64}")


# -- the contract's checks, in the words they have always used -------------------------------


def json_kind(value: object) -> str:
    """What a JSON value is, in words (`a list`, `null`), for a message."""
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


def is_number(value: object) -> bool:
    """A JSON number (not a boolean)."""
    return isinstance(value, int | float) and not isinstance(value, bool)


_EXPECTED: Final[dict[str, Callable[[object], bool]]] = {
    "non-negative integer": lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0,
    "positive integer": lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1,
    "number": is_number,
    "string": lambda v: isinstance(v, str),
    "list": lambda v: isinstance(v, list),
    "object": lambda v: isinstance(v, dict),
}


def _field(
    document: Mapping[str, object], name: str, expected: str, where: str, path: Path
) -> None:
    """Refuse `document[name]` unless of the `expected` kind (a key of _EXPECTED)."""
    label = f"{where}.{name}" if where else name
    if name not in document:
        raise FormatError(f"field {label!r} is missing", path=path)
    value = document[name]
    if not _EXPECTED[expected](value):
        shown = json_kind(value)
        if isinstance(value, int | float):
            shown = f"{shown} ({value!r})"
        article = "an" if expected[0] in "aeiou" else "a"
        raise FormatError(f"field {label!r} is {shown}, expected {article} {expected}", path=path)


def _json_object(path: Path, what: str) -> dict[str, object]:
    """The JSON object in `path`; FileNotFoundError passes (the caller names the command)."""
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise FormatError(f"cannot read {what}: {exc.strerror or exc}", path=path) from exc
    except ValueError as exc:
        raise FormatError(f"{what} is not JSON: {exc}", path=path) from exc
    if not isinstance(payload, dict):
        raise FormatError(f"{what} is {json_kind(payload)}, expected a JSON object", path=path)
    return payload


# -- manifest.json ---------------------------------------------------------------------------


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


def load_manifest(root: Path) -> Manifest:
    """Read and check a dataset's manifest.json.

    Raises:
        FormatError: missing (naming the build), not JSON, or of the wrong shape (naming the
            field).
    """
    path = Path(root) / MANIFEST_FILE
    try:
        payload = _json_object(path, "the manifest")
    except FileNotFoundError as exc:
        raise FormatError(f"no manifest.json: `{WRITTEN_BY}` did not finish", path=path) from exc
    _field(payload, "files", "object", "", path)
    listed = payload["files"]
    assert isinstance(listed, dict)  # checked just above
    files = {relative: _entry(relative, entry, path) for relative, entry in listed.items()}
    return Manifest(path, files)


def _entry(relative: str, entry: object, path: Path) -> ManifestEntry:
    # One call per file of the dataset (tens of thousands): plain string and type tests.
    parts = relative.split("/")
    if not relative or relative.startswith("/") or ".." in parts or "" in parts or "\\" in relative:
        raise FormatError(f"files[{relative!r}] is not a path inside the dataset", path=path)
    if type(entry) is dict:
        digest, size = entry.get("sha256"), entry.get("bytes")
        if type(digest) is str and _SHA256.fullmatch(digest) and type(size) is int and size >= 0:
            return ManifestEntry(digest, size)
    where = f"files[{relative!r}]"
    if not isinstance(entry, dict):
        raise FormatError(f"{where} is {json_kind(entry)}, expected an object", path=path)
    _field(entry, "sha256", "string", where, path)
    _field(entry, "bytes", "non-negative integer", where, path)
    raise FormatError(f"{where}.sha256 is not a sha256 hex digest", path=path)


def dump_manifest(root: Path, entries: Iterable[tuple[str, str, int]]) -> int:
    """Write manifest.json from (relative path, sha256, bytes) in sorted order, atomically.

    The file is written as it goes (a study lists half a million files), byte for byte what
    `json.dumps(payload, indent=2)` gives.

    Returns:
        The number of files listed.

    Raises:
        FormatError: the names are not strictly increasing (no manifest is left).
    """
    count = 0
    previous: str | None = None
    target = Path(root) / MANIFEST_FILE
    with atomic_path(target) as tmp, tmp.open("w", encoding="utf-8") as handle:
        handle.write(
            f'{{\n  "schema_version": {json.dumps(SCHEMA_VERSION)},\n'
            f'  "algorithm": "sha256",\n  "files": {{'
        )
        for relative, digest, size in entries:
            if previous is not None and relative <= previous:
                raise FormatError(
                    f"internal: manifest names out of order ({previous!r}, then {relative!r})",
                    path=target,
                )
            handle.write(
                f"{',' if count else ''}\n    {json.dumps(relative)}: {{\n"
                f'      "sha256": {json.dumps(digest)},\n'
                f'      "bytes": {size}\n    }}'
            )
            previous = relative
            count += 1
        handle.write(("\n  }" if count else "}") + "\n}\n")
    return count


# -- meta/info.json --------------------------------------------------------------------------


@dataclass(frozen=True)
class SplitCounts(JsonRecord):
    """`splits.<split>`: its subjects and what they gave."""

    OMIT_WHEN_NONE: ClassVar[frozenset[str]] = frozenset({"per_class"})

    subjects: tuple[str, ...]
    sequences: int
    frames: int
    windows: int
    per_class: Mapping[str, int] | None  # class name -> sequences

    @classmethod
    def read(cls, fields: Fields) -> SplitCounts:
        return cls(
            subjects=fields.strings("subjects"),
            sequences=fields.need(fields.integer("sequences"), "sequences"),
            frames=fields.need(fields.integer("frames"), "frames"),
            windows=fields.need(fields.integer("windows"), "windows"),
            per_class=fields.integer_map("per_class") if fields.has("per_class") else None,
        )


@dataclass(frozen=True)
class ImageSpec(JsonRecord):
    """`images.<kind>`: the shape and type of every PNG of one kind."""

    OMIT_WHEN_NONE: ClassVar[frozenset[str]] = frozenset({"format"})

    shape: tuple[int, ...] | None  # None: the written frames differ
    dtype: str
    format: str | None  # in words

    @property
    def shape_text(self) -> str:
        """The shape as the card shows it: `[160, 160, 3]`."""
        return str(None if self.shape is None else list(self.shape))

    @classmethod
    def read(cls, fields: Fields) -> ImageSpec:
        shape = fields.integers("shape") if fields.data.get("shape") is not None else None
        return cls(shape, fields.need(fields.string("dtype"), "dtype"), fields.string("format"))


@dataclass(frozen=True)
class MaskCounts(JsonRecord):
    """`masks.<set>`: the masks of one set of frames, and why the flagged ones are."""

    frames: int | None
    flagged: int | None
    reasons: Mapping[str, int]  # the reason's head -> masks flagged for it

    @classmethod
    def read(cls, fields: Fields) -> MaskCounts:
        return cls(
            fields.integer("frames"), fields.integer("flagged"), fields.integer_map("reasons")
        )


@dataclass(frozen=True)
class UntrimmedInfo(JsonRecord):
    """`untrimmed`: the whole trials kept at 30 Hz."""

    OMIT_WHEN_NONE: ClassVar[frozenset[str]] = frozenset(
        {"trials", "frames", "fps", "splits", "labels", "trials_list", "speed_mps"}
    )

    trials: int | None
    frames: int | None
    fps: float | None
    splits: tuple[str, ...] | None
    labels: str | None  # what the label column holds
    trials_list: tuple[str, ...] | None  # SXX/TYY
    # "SXX/TYY" -> walking speed in m/s or null (as written); as read, it is checked where it
    # is used (dataset.files.untrimmed_speeds), naming a rebuild
    speed_mps: Mapping[str, float | None] | JsonValue

    @classmethod
    def read(cls, fields: Fields) -> UntrimmedInfo:
        return cls(
            trials=fields.integer("trials"),
            frames=fields.integer("frames"),
            fps=fields.number("fps"),
            splits=fields.strings("splits") if fields.has("splits") else None,
            labels=fields.string("labels"),
            trials_list=fields.strings("trials_list") if fields.has("trials_list") else None,
            speed_mps=fields.json_value("speed_mps"),
        )


@dataclass(frozen=True)
class TransitionsInfo(JsonRecord):
    """`transitions`: the train and validation frames around every label change."""

    trials: int | None
    spans: int | None
    frames: int | None
    fps: float | None
    seconds_around_change: float | None
    frames_per_split: Mapping[str, int]
    labels: str | None

    @classmethod
    def read(cls, fields: Fields) -> TransitionsInfo:
        return cls(
            trials=fields.integer("trials"),
            spans=fields.integer("spans"),
            frames=fields.integer("frames"),
            fps=fields.number("fps"),
            seconds_around_change=fields.number("seconds_around_change"),
            frames_per_split=fields.integer_map("frames_per_split"),
            labels=fields.string("labels"),
        )


@dataclass(frozen=True)
class DatasetSource(JsonRecord):
    """`source`: what the dataset was built from, by which tool, with which options."""

    # all but index_sha256 (null when synced/ had no index) are left out when None: absent
    OMIT_WHEN_NONE: ClassVar[frozenset[str]] = frozenset(
        {"synced", "trials", "labels_computed", "tool", "options", "embedded_by"}
    )

    synced: str | None  # the synced/ folder's name
    index_sha256: str | None  # of synced/index.parquet
    trials: Mapping[str, JsonObject] | None  # SXX/TYY -> the sha256 of each file read
    labels_computed: tuple[str, ...] | None
    tool: str | None  # walkit-data <version>
    options: JsonObject | None  # the build's options
    embedded_by: str | None  # set by `dataset push` on the card and info.json it uploads

    @property
    def embed_images(self) -> bool:
        """Whether the frame tables carry the PNG bytes (`--embed-images`)."""
        return bool((self.options or {}).get("embed_images", False))

    @classmethod
    def read(cls, fields: Fields) -> DatasetSource:
        return cls(
            synced=fields.string("synced"),
            index_sha256=fields.string("index_sha256"),
            trials=fields.by_name("trials", Fields.as_json) if fields.has("trials") else None,
            labels_computed=(
                fields.strings("labels_computed") if fields.has("labels_computed") else None
            ),
            tool=fields.string("tool"),
            options=fields.json_object("options"),
            embedded_by=fields.string("embedded_by"),
        )


@dataclass(frozen=True)
class DatasetInfo(JsonRecord):
    """A dataset's meta/info.json: counts, images, masks, the trials left out, the source."""

    # keys every build writes but an earlier one (or a hand-made dataset) may lack
    OMIT_WHEN_NONE: ClassVar[frozenset[str]] = frozenset(
        {
            "name", "classes", "total_sequences", "per_class_frames", "images", "masks",
            "untrimmed", "transitions", "skipped", "rejected", "failed", "dropped_for_balance",
            "source",
        }
    )  # fmt: skip

    schema_version: int
    name: str | None
    fps: float
    classes: JsonValue  # class id -> name
    sequence_length: int
    window: int
    splits: Mapping[str, SplitCounts]  # train, val, test
    total_sequences: int | None
    total_frames: int
    per_class_frames: Mapping[str, int] | None
    images: Mapping[str, ImageSpec] | None  # rgb, depth, mask
    masks: Mapping[str, MaskCounts] | None  # balanced, untrimmed, transitions
    untrimmed: UntrimmedInfo | None
    transitions: TransitionsInfo | None
    # the trials and sequences left out, each with its reason (keys vary with the case)
    skipped: tuple[JsonObject, ...] | None
    rejected: tuple[JsonObject, ...] | None
    failed: tuple[str, ...] | None  # "SXX/TYY: reason", one per trial that failed
    dropped_for_balance: tuple[JsonObject, ...] | None
    source: DatasetSource | None

    @property
    def embed_images(self) -> bool:
        """Whether the frame tables carry the PNG bytes (`--embed-images`)."""
        return self.source is not None and self.source.embed_images

    @classmethod
    def read(cls, fields: Fields) -> DatasetInfo:
        """The record of a parsed info.json whose contract fields `check_info` accepted."""

        def listed(key: str) -> tuple[JsonObject, ...] | None:
            return fields.json_objects(key) if fields.has(key) else None

        return cls(
            schema_version=fields.need(fields.integer("schema_version"), "schema_version"),
            name=fields.string("name"),
            fps=fields.need(fields.number("fps"), "fps"),
            classes=fields.json_value("classes"),
            sequence_length=fields.need(fields.integer("sequence_length"), "sequence_length"),
            window=fields.need(fields.integer("window"), "window"),
            splits=fields.by_name("splits", SplitCounts.read),
            total_sequences=fields.integer("total_sequences"),
            total_frames=fields.need(fields.integer("total_frames"), "total_frames"),
            per_class_frames=(
                fields.integer_map("per_class_frames") if fields.has("per_class_frames") else None
            ),
            images=fields.by_name("images", ImageSpec.read) if fields.has("images") else None,
            masks=fields.by_name("masks", MaskCounts.read) if fields.has("masks") else None,
            untrimmed=fields.record("untrimmed", UntrimmedInfo.read),
            transitions=fields.record("transitions", TransitionsInfo.read),
            skipped=listed("skipped"),
            rejected=listed("rejected"),
            failed=fields.strings("failed") if fields.has("failed") else None,
            dropped_for_balance=listed("dropped_for_balance"),
            source=fields.record("source", DatasetSource.read),
        )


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


def _check_info(info: Mapping[str, object], path: Path) -> None:
    """The contract's fields of info.json, checked in the order and words they always were."""
    for name, expected in _INFO_FIELDS:
        _field(info, name, expected, "", path)
    splits = info["splits"]
    assert isinstance(splits, dict)  # checked above
    for split, entry in splits.items():
        where = f"splits.{split}"
        if not isinstance(entry, dict):
            raise FormatError(
                f"field {where!r} is {json_kind(entry)}, expected an object", path=path
            )
        for name, expected in _SPLIT_FIELDS:
            _field(entry, name, expected, where, path)
    images = info.get("images", {})
    if not isinstance(images, dict):
        raise FormatError(f"field 'images' is {json_kind(images)}, expected an object", path=path)
    for kind, spec in images.items():
        where = f"images.{kind}"
        if not isinstance(spec, dict):
            raise FormatError(
                f"field {where!r} is {json_kind(spec)}, expected an object", path=path
            )
        _field(spec, "shape", "list", where, path)
        if not all(_EXPECTED["positive integer"](side) for side in spec["shape"]):
            raise FormatError(f"field '{where}.shape' is not a list of sizes", path=path)
        _field(spec, "dtype", "string", where, path)


def load_info(root: Path) -> DatasetInfo:
    """Read and check a dataset's meta/info.json.

    Raises:
        FormatError: missing (naming build-balanced), unreadable, not JSON, or of the wrong
            shape (naming the field).
    """
    path = Path(root) / INFO_FILE
    try:
        info = _json_object(path, "dataset metadata")
    except FileNotFoundError as exc:
        raise FormatError(
            f"dataset metadata is missing: build the dataset with `{WRITTEN_BY}`", path=path
        ) from exc
    _check_info(info, path)
    return DatasetInfo.read(Fields(info, path=path))


def dump_info(info: DatasetInfo, root: Path) -> None:
    """Write `info` as root/meta/info.json, atomically."""
    write_json(Path(root) / INFO_FILE, info.to_json())
