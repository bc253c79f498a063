"""The build's own files, one trial at a time: which trial a file belongs to, the stale ones
removed, and manifest.json listed in order, so that the build never holds every file name of a
study at once (half a million at 15 subjects).

A trial's files are its images (`images|untrimmed|transitions/SXX/TYY/...`, listed by its
record `meta/trials/SXX_TYY.json`), the frame tables beside them, the record and its pending
list `meta/trials/.SXX_TYY.pending`. Every other file (data/, meta/, the card, the config
shards) belongs to the dataset as a whole: a few hundred names.
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Final

from walkit_data.atomic import RUN_TAG, temporary_parts
from walkit_data.dataset.images import PENDING_SUFFIX, RECORD_DIR, listed_files, read_record

TRIAL_FOLDERS: Final[tuple[str, ...]] = ("images", "untrimmed", "transitions")
_LIST_NAME = re.compile(
    rf"^{re.escape(RECORD_DIR)}/(?:(?P<record>[^/.][^/]*)\.json"
    rf"|\.(?P<pending>[^/]+){re.escape(PENDING_SUFFIX)})$"
)


def trial_of(name: str) -> str | None:
    """`SXX_TYY` of the trial a dataset file belongs to, or None for the dataset's own files."""
    parts = name.split("/")
    if len(parts) >= 4 and parts[0] in TRIAL_FOLDERS:
        return f"{parts[1]}_{parts[2]}"
    match = _LIST_NAME.match(name)
    if match is not None:
        return match["record"] or match["pending"]
    return None


def group_of(name: str) -> str | None:
    """The folder prefix `images/SXX/TYY/` a trial's file lies under (None outside them)."""
    parts = name.split("/")
    if len(parts) >= 4 and parts[0] in TRIAL_FOLDERS:
        return "/".join(parts[:3]) + "/"
    return None


def split_by_trial(names: Iterable[str]) -> dict[str | None, set[str]]:
    """`names` by the trial they belong to (None: the dataset's own)."""
    parts: dict[str | None, set[str]] = {}
    for name in names:
        parts.setdefault(trial_of(name), set()).add(name)
    return parts


def manifest_entries(
    loose: Iterable[str], groups: dict[str, Path]
) -> Iterator[tuple[str, str | None]]:
    """(name, sha256 or None) of every file the manifest lists, in sorted order.

    Args:
        loose: the names that no trial record lists (hashed when the manifest is written).
        groups: folder prefix (`group_of`) -> the record listing the files under it, with
            their sha256 taken while writing.

    Every name under a prefix starts with it and no prefix starts another, so the sorted groups
    and loose names, each group's names sorted, are the sorted list; the manifest writer checks
    the order. A record is read once per group it lists (three at most).
    """
    under: dict[str, set[str]] = {prefix: set() for prefix in groups}
    keys: set[str] = set(groups)
    for name in loose:
        prefix = group_of(name)
        if prefix is not None and prefix in under:
            under[prefix].add(name)
        else:
            keys.add(name)
    cached: tuple[Path, dict[str, str]] | None = None
    for key in sorted(keys):
        if key not in groups:
            yield key, None
            continue
        record = groups[key]
        if cached is None or cached[0] != record:
            cached = (record, read_record(record).files)
        files = cached[1]
        names = {name for name in files if name.startswith(key)} | under[key]
        for name in sorted(names):
            yield name, files.get(name)


def remove_stale(
    out: Path, expected: set[str], claimed: set[str], records: dict[str, Path]
) -> None:
    """Delete the files an earlier (or interrupted) build wrote that this build does not make.

    Only files the build itself listed are removed: `claimed` (the marker's list), the trial
    records and the pending lists a trial writer stores before its first image; a file a person
    put into the folder is never touched. Folders are removed only when that leaves them empty.
    One trial at a time: a trial's stale files are those its lists name, less the files of its
    current record.

    Args:
        out: the dataset folder.
        expected: the files this build made besides the images of the records.
        claimed: the marker's list of the build's own files.
        records: `SXX_TYY` -> the current record of each trial this build uses.
    """
    lists: dict[str | None, list[Path]] = {}
    folder = out / RECORD_DIR
    for path in sorted(folder.glob("*.json")) + sorted(folder.glob(f".*{PENDING_SUFFIX}")):
        lists.setdefault(trial_of(path.relative_to(out).as_posix()), []).append(path)
    expected_by_trial = split_by_trial(expected)
    claimed_by_trial = split_by_trial(claimed)
    trials = {t for t in (*lists, *claimed_by_trial, *records) if t is not None}
    strays: set[str] = set()  # names a list holds of another trial (never, as this build writes)
    current: dict[str, set[str]] = {}  # the current records' own names and files, read once
    for trial in sorted(trials):
        owned = set(claimed_by_trial.get(trial, set()))
        for path in lists.get(trial, []):
            listed = listed_files(path)
            if trial in records and path.name == records[trial].name:  # not by path spelling
                current[trial] = listed | {path.relative_to(out).as_posix()}
            owned.add(path.relative_to(out).as_posix())
            owned |= listed
        if trial in records and trial not in current:  # never missing: the build just read it
            record = records[trial]
            current[trial] = listed_files(record) | {record.relative_to(out).as_posix()}
        strays |= {name for name in owned if trial_of(name) != trial}
        owned = {name for name in owned if trial_of(name) == trial}
        _remove(out, owned, expected_by_trial.get(trial, set()) | current.get(trial, set()))
    strays_by_trial = split_by_trial(strays)
    for stray_trial, names in strays_by_trial.items():
        if stray_trial is not None:
            expected = expected_by_trial.get(stray_trial, set()) | current.get(stray_trial, set())
            _remove(out, names, expected)
    _remove(
        out,
        set(claimed_by_trial.get(None, set())) | strays_by_trial.get(None, set()),
        expected_by_trial.get(None, set()) | {"manifest.json"},
    )


def _remove(out: Path, owned: set[str], expected: set[str]) -> None:
    """Remove `owned - expected`, the temporary files of a killed run named after any of
    them, then the folders that leaves empty."""
    emptied: set[Path] = set()
    for relative in sorted(owned - expected):
        path = out / relative
        if path.is_file() or path.is_symlink():
            path.unlink()
            emptied.add(path.parent)
    names_in: dict[Path, set[str]] = {}
    for relative in owned | expected:
        path = out / relative
        names_in.setdefault(path.parent, set()).add(path.name)
    for folder, names in names_in.items():
        for path in folder.glob(f".*.{RUN_TAG}*.tmp") if folder.is_dir() else ():
            parts = temporary_parts(path.name)  # atomic.py's and images.py's names
            if parts is None or parts[0] not in names:
                continue
            if path.is_dir():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)
            emptied.add(folder)
    for folder in sorted(emptied, key=lambda path: len(path.parts), reverse=True):
        while folder != out and folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()
            folder = folder.parent
