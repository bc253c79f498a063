"""What a stage's input folder is, told up front: the wrong stage's folder is refused in one line.

Every command that reads a folder calls `require_input(folder, FolderKind.SYNCED, stage=...)`
before it writes anything. The folder is recognised by its `.walkit-data` marker (the stage that
wrote it, ownership.py) or, without one, by its index file (synced/index.parquet, qc.json,
meta/info.json, raw/acquisition.toml, ...). A folder of another stage is a usage error (exit 2)
that names what the folder is and the command that makes the right one, or the folder of the
right kind that its marker says it was made from:

    raw/ is a raw acquisition (simulate); label-qc reads a synced folder: run
    `walkit-data sync raw/ --out synced/` first

A folder that holds nothing of the kind a stage reads is refused the same way ("holds no synced
trial"). A raw acquisition is the one kind not refused when unrecognised: a lab's own layout (a
WALKit folder export) has no index file, and sync names what it cannot read itself.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Final

from walkit_data import contracts
from walkit_data.errors import InputMissingError
from walkit_data.ownership import folder_stage, recorded_inputs


class FolderKind(StrEnum):
    """The kinds of folder the stages read and write."""

    RAW = "raw"
    PLAN = "plan"
    SYNCED = "synced"
    REPORTS = "reports"
    DATASET = "dataset"
    ELAN = "elan"
    LEROBOT = "lerobot"
    MCAP = "mcap"


@dataclass(frozen=True)
class _Kind:
    noun: str  # what a folder of this kind is: "a synced folder"
    made_by: str  # the command that writes it
    default_name: str  # the name the pipeline gives it
    evidence: tuple[str, ...]  # globs that tell it without a marker, strongest first
    made_from: FolderKind | None = None  # the folder its command reads


_KINDS: Final[dict[FolderKind, _Kind]] = {
    FolderKind.RAW: _Kind(
        "a raw acquisition",
        "simulate",
        "raw",
        (
            contracts.ACQUISITION_FILE,
            contracts.SUBJECTS_FILE,
            f"*/{contracts.SCHEDULE_FILE}",
            f"*/*/{contracts.BAG_FILE}",
            f"*/*/{contracts.ROS2_BAG_DIR}",
            f"*/*/{contracts.MVNX_FILE}",
        ),
    ),
    FolderKind.PLAN: _Kind("a trajectory plan", "plan", "plan", ("plan.csv",)),
    FolderKind.SYNCED: _Kind(
        "a synced folder",
        "sync",
        "synced",
        (contracts.INDEX_FILE, f"*/*/{contracts.SYNC_FILE}"),
        FolderKind.RAW,
    ),
    FolderKind.REPORTS: _Kind(
        "a QC report folder", "label-qc", "reports", ("qc.json",), FolderKind.SYNCED
    ),
    FolderKind.DATASET: _Kind(
        "a balanced dataset",
        "build-balanced",
        "dataset",
        ("manifest.json", "meta/info.json"),
        FolderKind.SYNCED,
    ),
    FolderKind.ELAN: _Kind("an ELAN export", "export elan", "elan", ("*.eaf",), FolderKind.SYNCED),
    FolderKind.LEROBOT: _Kind(
        "a LeRobot export", "export lerobot", "lerobot", (), FolderKind.SYNCED
    ),
    FolderKind.MCAP: _Kind("an MCAP export", "export mcap", "mcap", ("*.mcap",), FolderKind.SYNCED),
}
# The marker's stage -> the kind of folder it writes.
_BY_STAGE: Final[dict[str, FolderKind]] = {
    "simulate": FolderKind.RAW,
    "plan": FolderKind.PLAN,
    "sync": FolderKind.SYNCED,
    "label-qc": FolderKind.REPORTS,
    "build-balanced": FolderKind.DATASET,
    "export-elan": FolderKind.ELAN,
    "export-lerobot": FolderKind.LEROBOT,
    "export-mcap": FolderKind.MCAP,
}
# Told apart without a marker in this order: a synced folder before a raw one (both hold S*/T*/).
_EVIDENCE_ORDER: Final = (
    FolderKind.SYNCED,
    FolderKind.REPORTS,
    FolderKind.DATASET,
    FolderKind.PLAN,
    FolderKind.ELAN,
    FolderKind.MCAP,
    FolderKind.RAW,
)
# What a stage reading each kind is told when the folder is missing or holds none of it.
_NOT_FOUND: Final[dict[FolderKind, str]] = {
    FolderKind.RAW: "raw acquisition folder not found: run `walkit-data simulate --out raw/` "
    "or point to your acquisition",
    FolderKind.SYNCED: "synced folder not found: run `walkit-data sync` first",
    FolderKind.REPORTS: "report folder not found: run `walkit-data label-qc` first",
    FolderKind.DATASET: "dataset folder not found: run `walkit-data build-balanced` first",
    FolderKind.ELAN: "ELAN folder not found: run `walkit-data export elan` first",
}
_HOLDS_NONE: Final[dict[FolderKind, str]] = {
    FolderKind.SYNCED: "holds no synced trial (no index.parquet, no */*/sync.json)",
    FolderKind.REPORTS: "holds no QC report (no qc.json)",
    FolderKind.DATASET: "holds no dataset (no meta/info.json, no manifest.json)",
    FolderKind.ELAN: "holds no ELAN export (no .eaf file)",
}
_PARENTS_LOOKED_AT: Final = 2  # synced/S01/T01 lies inside synced/


class WrongStageError(InputMissingError):
    """The folder given is another stage's (or holds nothing the stage reads): exit 2.

    Its message names the folder first, then what it is, then the command that makes the right
    folder (or the right folder, when the marker records it).
    """

    def one_line(self) -> str:
        """The reason alone: it begins with the folder."""
        return self.reason


@dataclass(frozen=True)
class Identified:
    """What a folder is: its kind and how that was told (the marker's stage, or a file)."""

    kind: FolderKind
    told_by: str  # "simulate" (the marker), or the file found: "index.parquet"


def identify(folder: Path) -> Identified | None:
    """The kind of `folder` by its marker, else by its index files; None when nothing tells.

    A marker of a stage this walkit-data does not know, or an unreadable one, tells nothing:
    the folder is then judged by its files.
    """
    folder = Path(folder)
    stage = folder_stage(folder)
    if stage is not None and stage in _BY_STAGE:
        kind = _BY_STAGE[stage]
        return Identified(kind, _KINDS[kind].made_by)
    for kind in _EVIDENCE_ORDER:
        for pattern in _KINDS[kind].evidence:
            found = _first(folder, pattern)
            if found is not None:
                return Identified(kind, found)
    return None


def require_input(folder: Path, kind: FolderKind, *, stage: str) -> None:
    """Refuse, before anything is written, an input folder that is not of `kind`.

    Args:
        folder: the folder given to the command.
        kind: the kind of folder the command reads.
        stage: the command, as a user types it after `walkit-data` ("label-qc", "export mcap").

    Raises:
        InputMissingError: the folder does not exist (the message names the command making it).
        WrongStageError: the folder is another stage's, lies inside one, or holds nothing of
            `kind` (a raw acquisition excepted: sync reads a lab's own layout itself).
    """
    folder = Path(folder)
    if not folder.exists():
        raise InputMissingError(_NOT_FOUND.get(kind, f"{kind} folder not found"), path=folder)
    if not folder.is_dir():
        raise WrongStageError(
            f"{folder} is a file, not a folder: {stage} reads {_KINDS[kind].noun}"
        )
    found = identify(folder)
    if found is not None and found.kind is kind:
        return
    if found is None:
        outer = _enclosing(folder)
        if outer is not None:
            parent, what = outer
            where = f"{_shown(folder)} lies inside {_shown(parent)}, {_described(what)}"
            fix = (
                f"{stage} reads the whole folder: pass {_shown(parent)}"
                if what.kind is kind
                else f"{stage} reads {_KINDS[kind].noun}: {_fix(parent, what.kind, kind)}"
            )
            raise WrongStageError(f"{where}; {fix}")
        if kind is FolderKind.RAW:
            return  # a lab's own layout: sync lists what it finds and names what it cannot read
        made_by = _KINDS[kind].made_by
        raise WrongStageError(
            f"{_shown(folder)} {_HOLDS_NONE.get(kind, f'holds no {kind} folder')}: "
            f"run `walkit-data {made_by}` first"
        )
    raise WrongStageError(
        f"{_shown(folder)} is {_described(found)}; {stage} reads {_KINDS[kind].noun}: "
        f"{_fix(folder, found.kind, kind)}"
    )


def _described(found: Identified) -> str:
    return f"{_KINDS[found.kind].noun} ({found.told_by})"


def _fix(folder: Path, given: FolderKind, wanted: FolderKind) -> str:
    """How to get from a folder of kind `given` to one of kind `wanted`."""
    for source, kind in _lineage(folder, given):
        if kind is wanted:
            noun = _KINDS[kind].noun.split(" ", 1)[1]
            return f"pass {_shown(source)} (the {noun} it was made from)"
        steps = _steps(kind, wanted)
        if steps is not None:
            return _commands(source, steps)
    if wanted is FolderKind.RAW:
        return "pass the acquisition folder (simulate's raw/, a bag layout or a WALKit export)"
    upstream = _KINDS[wanted].made_from
    on = f" on {_KINDS[upstream].noun}" if upstream is not None else ""
    return f"run `walkit-data {_KINDS[wanted].made_by}`{on} first"


def _lineage(folder: Path, kind: FolderKind) -> Iterator[tuple[Path, FolderKind]]:
    """The folder, then the folders its marker says it was made from, nearest first."""
    yield folder, kind
    seen = {os.path.abspath(folder)}
    queue = list(recorded_inputs(folder))
    while queue:
        source = queue.pop(0)
        key = os.path.abspath(source)
        if key in seen or not source.is_dir():
            continue
        seen.add(key)
        found = identify(source)
        if found is not None:
            yield source, found.kind
        queue.extend(recorded_inputs(source))


def _steps(given: FolderKind, wanted: FolderKind) -> list[FolderKind] | None:
    """The kinds made in turn from `given` up to `wanted` (None: `wanted` is not made from it)."""
    chain: list[FolderKind] = []
    kind: FolderKind | None = wanted
    while kind is not None and kind is not given:
        chain.append(kind)
        kind = _KINDS[kind].made_from
    return None if kind is None else chain[::-1]


def _commands(source: Path, steps: list[FolderKind]) -> str:
    runs: list[str] = []
    current = source
    for kind in steps:
        target = _beside(current, _KINDS[kind].default_name)
        command = f"walkit-data {_KINDS[kind].made_by} {_shown(current)} --out {_shown(target)}"
        runs.append(f"`{command}`")
        current = target
    return f"run {', then '.join(runs)} first"


def _beside(folder: Path, name: str) -> Path:
    parent = Path(os.path.normpath(folder)).parent
    if Path(os.path.normpath(folder)).name == name:
        name = f"{Path(os.path.normpath(folder)).name}-{name}"
    return parent / name if str(parent) != "." else Path(name)


def _enclosing(folder: Path) -> tuple[Path, Identified] | None:
    """A marked walkit-data folder that `folder` lies inside (synced/S01/T01 in synced/)."""
    absolute = Path(os.path.abspath(folder))
    for parent in list(absolute.parents)[:_PARENTS_LOOKED_AT]:
        stage = folder_stage(parent)
        if stage is not None and stage in _BY_STAGE:
            shown = parent if Path(folder).is_absolute() else Path(os.path.relpath(parent))
            kind = _BY_STAGE[stage]
            return shown, Identified(kind, _KINDS[kind].made_by)
    return None


def _first(folder: Path, pattern: str) -> str | None:
    try:
        for path in folder.glob(pattern):
            return path.relative_to(folder).as_posix()
    except OSError:
        return None
    return None


def _shown(folder: Path) -> str:
    """A folder as the messages show it: as given, with a trailing slash."""
    text = str(folder)
    return text if text.endswith("/") else f"{text}/"


__all__ = ["FolderKind", "Identified", "WrongStageError", "identify", "require_input"]
