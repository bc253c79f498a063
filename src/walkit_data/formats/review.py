"""The corrections contract: `synced/SXX/TYY/review.json`, read strictly and written atomically.

A review holds the trial's status (accepted, rejected, pending), a note and the corrections a
person made to the final stream of transitions.parquet, in the order they were made. The
corrections are a history: a save may append to them, never change or drop one (the page and
import-elan both go through `save_review`). Every save states the version it was made from; a
save from a stale version (two tabs, two people) is refused, never merged.
"""

from __future__ import annotations

import datetime as dt
import json
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Final, Literal, cast, get_args

from filelock import FileLock, Timeout

from walkit_data.atomic import write_json
from walkit_data.contracts import CLASS_NAMES, REVIEW_FILE
from walkit_data.errors import WalkitError

__all__ = [
    "REVIEW_FILE",
    "REVIEW_SCHEMA_VERSION",
    "Correction",
    "HistoryRewriteError",
    "Review",
    "ReviewError",
    "ReviewStatus",
    "StaleReviewError",
    "latest_times",
    "now_iso",
    "parse_review",
    "read_review",
    "review_payload",
    "save_review",
    "unchained",
    "user_name",
]

REVIEW_SCHEMA_VERSION: Final = 1
LOCK_SUFFIX: Final = ".lock"  # review.json.lock, beside the file
LOCK_TIMEOUT_S: Final = 10.0

ReviewStatus = Literal["accepted", "rejected", "pending"]
STATUSES: Final[tuple[str, ...]] = get_args(ReviewStatus)

_REVIEW_KEYS: Final = frozenset({"schema_version", "status", "note", "corrections", "version"})
_CORRECTION_KEYS: Final = frozenset(
    {"index", "from_label", "to_label", "t_ns", "previous_t_ns", "author", "at", "note"}
)


class ReviewError(WalkitError):
    """A review.json that does not hold the contract's shape, or cannot be written."""


class StaleReviewError(ReviewError):
    """A save made from an older version of review.json than the one on disk."""


class HistoryRewriteError(ReviewError):
    """A save that changes or drops a correction review.json already holds."""


@dataclass(frozen=True)
class Correction:
    """One moved transition of the final stream: transition `index` goes to `t_ns`."""

    index: int
    from_label: int
    to_label: int
    t_ns: int
    previous_t_ns: int
    author: str
    at: str  # ISO-8601
    note: str


@dataclass(frozen=True)
class Review:
    """A trial's review: its status, a note, the corrections, and the file's version."""

    status: ReviewStatus
    note: str
    corrections: tuple[Correction, ...]
    version: int


def latest_times(corrections: tuple[Correction, ...] | list[Correction]) -> dict[int, int]:
    """The time the last correction of each transition gives it, by transition index."""
    return {c.index: c.t_ns for c in corrections}


def unchained(
    saved: tuple[Correction, ...], new: tuple[Correction, ...], current: dict[int, int]
) -> str | None:
    """Why the corrections `new`, appended to `saved`, do not form one chain, or None.

    A correction's `previous_t_ns` is the time of its transition just before it: the `t_ns` of
    the last earlier correction of that transition, or `current[index]` (the labels' time,
    e.g. transitions.parquet's) for its first one. An index missing from `current` is not
    checked for its first correction.
    """
    times = {**current, **latest_times(saved)}
    for number, c in enumerate(new, start=len(saved)):
        before = times.get(c.index)
        if before is not None and c.previous_t_ns != before:
            return (
                f"corrections[{number}].previous_t_ns {c.previous_t_ns} is not the time of "
                f"transition {c.index} before it ({before})"
            )
        times[c.index] = c.t_ns
    return None


def user_name() -> str | None:
    """The user's name from the environment (`getpass.getuser`: LOGNAME, USER, LNAME,
    USERNAME, then the account), None when it gives none: who a correction is by when no
    `--author` says."""
    import getpass

    try:
        name = getpass.getuser().strip()
    except (OSError, KeyError, ImportError):
        return None
    return name or None


def now_iso() -> str:
    """The current UTC time as ISO-8601 with seconds, for `Correction.at`."""
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


def review_path(trial_dir: Path) -> Path:
    """Where the review of the trial in `trial_dir` lives."""
    return Path(trial_dir) / REVIEW_FILE


def read_review(trial_dir: Path) -> Review | None:
    """The review of a trial, or None when it has none.

    Raises:
        ReviewError: review.json is not JSON or does not hold the contract's shape.
    """
    path = review_path(trial_dir)
    trial = f"{path.parent.parent.name}/{path.parent.name}"
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise ReviewError(f"cannot read: {exc.strerror}", path=path, trial=trial) from exc
    except UnicodeDecodeError as exc:
        raise ReviewError("not UTF-8 text", path=path, trial=trial) from exc
    try:
        payload = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ReviewError(
            f"not JSON: {exc.msg} at line {exc.lineno}", path=path, trial=trial
        ) from exc
    try:
        return parse_review(payload, source=str(path))
    except ReviewError as exc:
        raise ReviewError(exc.reason, path=path, trial=trial) from exc


def parse_review(payload: object, *, source: str) -> Review:
    """Check `payload` against the review.json schema (version 1) and build the Review.

    Args:
        payload: the decoded JSON value.
        source: what to name in an error (a path, or "request body").

    Raises:
        ReviewError: naming `source` and the field that is wrong.
    """
    obj = _object(payload, "", source, _REVIEW_KEYS)
    version = _int(obj, "schema_version", "", source)
    if version != REVIEW_SCHEMA_VERSION:
        raise ReviewError(
            f"schema_version {version} is not supported (expected {REVIEW_SCHEMA_VERSION})",
            path=source,
        )
    status = _str(obj, "status", "", source)
    if status not in STATUSES:
        raise ReviewError(
            f"status must be one of {', '.join(STATUSES)}, not {status!r}", path=source
        )
    items = obj["corrections"]
    if not isinstance(items, list):
        raise ReviewError("corrections must be a list", path=source)
    corrections = tuple(
        _correction(item, f"corrections[{number}].", source) for number, item in enumerate(items)
    )
    review_version = _int(obj, "version", "", source)
    if review_version < 0:
        raise ReviewError("version must be >= 0", path=source)
    return Review(
        status=cast(ReviewStatus, status),
        note=_str(obj, "note", "", source),
        corrections=corrections,
        version=review_version,
    )


def review_payload(review: Review) -> dict[str, Any]:
    """The JSON object of `review`, as review.json holds it."""
    return {
        "schema_version": REVIEW_SCHEMA_VERSION,
        "status": review.status,
        "note": review.note,
        "corrections": [
            {
                "index": c.index,
                "from_label": c.from_label,
                "to_label": c.to_label,
                "t_ns": c.t_ns,
                "previous_t_ns": c.previous_t_ns,
                "author": c.author,
                "at": c.at,
                "note": c.note,
            }
            for c in review.corrections
        ],
        "version": review.version,
    }


def save_review(trial_dir: Path, review: Review, *, expected_version: int) -> Review:
    """Write `review` atomically as version `expected_version + 1` and return what was written.

    A trial without review.json is at version 0. The file's lock is held while the version on
    disk and its corrections are compared and the new file written, so two concurrent saves
    cannot both succeed. `review.corrections` must start with the corrections on disk,
    unchanged: history is appended to, never rewritten.

    Raises:
        StaleReviewError: the file on disk is not at `expected_version`.
        HistoryRewriteError: `review` changes or drops a correction the file holds.
        ReviewError: the file on disk is malformed, `review` itself is not valid, or the lock
            stays taken.
    """
    path = review_path(trial_dir)
    # The review must hold the contract's shape before it replaces anything on disk.
    saved = replace(review, version=expected_version + 1)
    parse_review(review_payload(saved), source=str(path))
    lock = FileLock(str(path) + LOCK_SUFFIX, timeout=LOCK_TIMEOUT_S)
    try:
        with lock:
            current = read_review(trial_dir)
            on_disk = 0 if current is None else current.version
            if on_disk != expected_version:
                raise StaleReviewError(
                    f"stale save: the review is at version {on_disk}, this change was made "
                    f"from version {expected_version}; reload and make it again",
                    path=path,
                )
            _check_appended(current.corrections if current else (), review.corrections, path)
            try:
                write_json(path, review_payload(saved))
            except OSError as exc:
                raise ReviewError(f"cannot write: {exc.strerror or exc}", path=path) from exc
    except Timeout as exc:
        raise ReviewError(
            f"another save holds the lock {os.path.basename(lock.lock_file)}", path=path
        ) from exc
    return saved


def _check_appended(
    saved: tuple[Correction, ...], posted: tuple[Correction, ...], path: Path
) -> None:
    for number, old in enumerate(saved):
        if number >= len(posted):
            raise HistoryRewriteError(
                f"the review holds {len(saved)} corrections, this save only {len(posted)}: "
                "corrections are never removed (make a new one)",
                path=path,
            )
        if posted[number] != old:
            raise HistoryRewriteError(
                f"corrections[{number}] differs from the one saved: a saved correction is never "
                "changed (make a new one)",
                path=path,
            )


def class_name(label: int) -> str:
    """The name of a class id for messages ("WALK"), or the id itself when unknown."""
    return CLASS_NAMES[label] if 0 <= label < len(CLASS_NAMES) else str(label)


def _object(value: object, where: str, source: str, keys: frozenset[str]) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ReviewError(f"{where.rstrip('.') or 'the review'} must be a JSON object", path=source)
    missing = sorted(keys - value.keys())
    if missing:
        raise ReviewError(f"missing field {where}{missing[0]}", path=source)
    unknown = sorted(str(key) for key in value.keys() - keys)
    if unknown:
        raise ReviewError(f"unknown field {where}{unknown[0]}", path=source)
    return cast(dict[str, Any], value)


def _int(obj: dict[str, Any], key: str, where: str, source: str) -> int:
    value = obj[key]
    if isinstance(value, bool) or not isinstance(value, int):
        raise ReviewError(f"{where}{key} must be an integer", path=source)
    return value


def _str(obj: dict[str, Any], key: str, where: str, source: str) -> str:
    value = obj[key]
    if not isinstance(value, str):
        raise ReviewError(f"{where}{key} must be a string", path=source)
    return value


def _correction(value: object, where: str, source: str) -> Correction:
    obj = _object(value, where, source, _CORRECTION_KEYS)
    index = _int(obj, "index", where, source)
    if index < 0:
        raise ReviewError(f"{where}index must be >= 0", path=source)
    labels = [_int(obj, key, where, source) for key in ("from_label", "to_label")]
    for key, label in zip(("from_label", "to_label"), labels, strict=True):
        if not 0 <= label < len(CLASS_NAMES):
            raise ReviewError(
                f"{where}{key} {label} is not a class id (0..{len(CLASS_NAMES) - 1})",
                path=source,
            )
    at = _str(obj, "at", where, source)
    try:
        dt.datetime.fromisoformat(at)
    except ValueError as exc:
        raise ReviewError(f"{where}at {at!r} is not an ISO-8601 time", path=source) from exc
    return Correction(
        index=index,
        from_label=labels[0],
        to_label=labels[1],
        t_ns=_int(obj, "t_ns", where, source),
        previous_t_ns=_int(obj, "previous_t_ns", where, source),
        author=_str(obj, "author", where, source),
        at=at,
        note=_str(obj, "note", where, source),
    )
