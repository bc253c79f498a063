"""Who wrote an output folder: the `.walkit-data` marker, refusals, and one writer at a time.

Every stage that writes a folder (simulate, plan, sync, label-qc, build-balanced, the exports)
claims it with `own_output` first. The claim refuses (`OutputRefusedError`, exit 2) an output
that is an input or a folder an input was made from (its marker's inputs, up the chain), lies
inside one or contains one, and a non-empty folder that the same stage did not write; it takes
the folder's lock (`filelock`), so a second run into the same folder stops at once
(`OutputBusyError`, exit 1) naming the first run's pid; and it writes the marker that names the
stage, the tool version and the inputs. A stage may keep in the marker the list of the files it
wrote (`OutputClaim.note_written`), so that it only ever deletes its own files.

The marker, lock and pid files normally sit inside the output folder. A stage whose output is
read by other tools as a whole (the LeRobot export, which the Hub uploads folder by folder)
keeps them in a sibling bookkeeping folder instead (`own_output(..., state=...)`, see
`sibling_state`): the output then holds only what the stage made for its users, and the
refusals are the same, read from the sibling's marker.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import socket
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

from filelock import FileLock, Timeout

from walkit_data import __version__
from walkit_data.atomic import write_bytes, write_json
from walkit_data.errors import OutputBusyError, OutputRefusedError, WalkitError

MARKER_FILE = ".walkit-data"
LOCK_FILE = ".walkit-data.lock"
HOLDER_FILE = ".walkit-data.pid"  # the lock holder's pid: filelock does not record it
MARKER_SCHEMA_VERSION = 1
OWN_NAMES = frozenset({MARKER_FILE, LOCK_FILE, HOLDER_FILE})
STATE_SUFFIX = ".walkit-data"  # lerobot/ -> lerobot.walkit-data/ (see sibling_state)


def sibling_state(out: Path) -> Path:
    """The bookkeeping folder beside `out`: `<parent>/<name>.walkit-data` (absolute).

    Resolved first, so that `--out .` and `--out ../x/` name the same sibling as `--out x`.
    """
    resolved = Path(out).resolve()
    return resolved.parent / f"{resolved.name}{STATE_SUFFIX}"


class Stage(StrEnum):
    """The stages that write an output folder, as the marker names them."""

    SIMULATE = "simulate"
    PLAN = "plan"
    SYNC = "sync"
    LABEL_QC = "label-qc"
    BUILD_BALANCED = "build-balanced"
    EXPORT_ELAN = "export-elan"
    EXPORT_LEROBOT = "export-lerobot"
    EXPORT_MCAP = "export-mcap"


@dataclass
class OutputClaim:
    """A claimed output folder: its marker, and the files the stage noted as its own."""

    out: Path
    stage: Stage
    inputs: list[str]
    adopted: bool = False  # an earlier walkit-data's folder without marker, taken as the stage's
    files: set[str] = field(default_factory=set)
    state: Path | None = None  # where the marker lives when not in `out` (a sibling folder)

    @property
    def state_dir(self) -> Path:
        """The folder of the marker, lock and pid: `state`, else `out` itself."""
        return self.out if self.state is None else self.state

    def note_written(self, names: Iterable[str]) -> None:
        """Record (before writing them) files the stage is about to write, relative to `out`."""
        new = set(names) - self.files
        if new:
            self.files |= new
            self._write_marker()

    def settle(self, names: Iterable[str]) -> None:
        """Replace the list of the stage's own files (after its stale files were removed)."""
        names = set(names)
        if names != self.files:
            self.files = names
            self._write_marker()

    def payload(self) -> dict[str, Any]:
        payload: dict[str, Any] = {
            "schema_version": MARKER_SCHEMA_VERSION,
            "stage": str(self.stage),
            "tool": "walkit-data",
            "version": __version__,
            "inputs": self.inputs,
        }
        if self.files:
            payload["files"] = sorted(self.files)
        return payload

    def _write_marker(self) -> None:
        marker = self.state_dir / MARKER_FILE
        if _read_marker(marker) != self.payload():
            write_json(marker, self.payload())


def recorded_inputs(folder: Path) -> list[Path]:
    """The input folders that the marker of `folder` names (none when it has no marker)."""
    try:
        marker = _read_marker(Path(folder) / MARKER_FILE)
    except WalkitError:
        return []
    if marker is None:
        return []
    inputs = marker.get("inputs")
    if not isinstance(inputs, list):
        return []
    return [Path(os.path.normpath(Path(folder) / str(item))) for item in inputs]


def upstream_inputs(folders: Sequence[Path]) -> list[Path]:
    """The folders `folders` were made from, and theirs in turn, as their markers record."""
    seen = {Path(folder).resolve() for folder in folders}
    found: list[Path] = []
    pending = [Path(folder) for folder in folders]
    while pending:
        for source in recorded_inputs(pending.pop()):
            if source.resolve() not in seen:
                seen.add(source.resolve())
                found.append(source)
                pending.append(source)
    return found


def folder_stage(folder: Path) -> str | None:
    """The stage the marker of `folder` names (None: no marker, or one that cannot be read)."""
    try:
        marker = _read_marker(Path(folder) / MARKER_FILE)
    except WalkitError:
        return None
    stage = None if marker is None else marker.get("stage")
    return stage if isinstance(stage, str) else None


@contextlib.contextmanager
def own_output(
    out: Path,
    stage: Stage,
    *,
    inputs: Sequence[Path] = (),
    reads: Sequence[Path] = (),
    force: bool = False,
    recognise: Callable[[Path], bool] | None = None,
    state: Path | None = None,
) -> Iterator[OutputClaim]:
    """Claim `out` for `stage` for the duration of the block.

    Args:
        out: the output folder (created when missing).
        stage: the stage that writes it.
        inputs: the folders the stage reads, recorded in the marker; `out` may not be one of
            them, lie inside one or contain one.
        reads: folders the stage also reads through its inputs: checked like `inputs`, not
            recorded. The folders the inputs' markers name (raw/ behind synced/, and so on up
            the chain) are checked in any case.
        force: take over a folder that the same stage wrote from other inputs.
        recognise: tells whether a folder without marker is this stage's own output from an
            earlier walkit-data (e.g. it holds the stage's index or manifest); such a folder is
            adopted, any other non-empty folder refused.
        state: keep the marker, lock and pid in this folder (created when missing; refused when
            it holds anything without a marker of this stage) rather than inside `out`; the
            `files` of the marker stay relative to `out`, the inputs relative to `state`.

    Yields:
        The claim (marker written, lock held).

    Raises:
        OutputRefusedError: the folder may not be written by this stage.
        OutputBusyError: another run holds the folder's lock.
    """
    out = Path(out)
    state_dir = out if state is None else Path(state)
    # Every stage and export alike: not into an input, nor into a folder an input was made from
    # (raw/ behind synced/, synced/ behind reports/), as their markers record.
    for source in [*inputs, *reads, *upstream_inputs(inputs)]:
        _refuse_overlap(out, Path(source))
        if state is not None:
            _refuse_overlap(state_dir, Path(source))
    for folder in {out, state_dir}:
        if folder.exists() and not folder.is_dir():
            raise OutputRefusedError("is a file, not a folder; choose another --out", path=folder)
    existed = {folder: folder.exists() for folder in (out, state_dir)}
    relative_inputs = [_relative(Path(source), state_dir) for source in inputs]
    # A missing input is the stage's to report (with the command that makes it), not a
    # change of input: the stage fails before it writes anything.
    inputs_missing = not all(Path(source).exists() for source in inputs)
    force = force or inputs_missing
    check = functools.partial(
        _check, out, stage, relative_inputs, force=force, recognise=recognise, state=state
    )
    check()  # before any write
    for folder in dict.fromkeys((out, state_dir)):
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputRefusedError(
                f"cannot create the output folder: {exc.strerror}", path=folder
            ) from exc
    with lock_folder(state_dir, stage):
        try:
            # Checked again under the lock: a run that finished meanwhile may have claimed it.
            claim = check()
            if not inputs_missing:  # else the marker keeps naming the inputs it was made from
                claim._write_marker()
            yield claim
        except Exception:
            _remove_created(out, state_dir, existed)
            raise
        except BaseException:
            # Ctrl-C: a task may still be running elsewhere (a Dask worker) and write into the
            # folder later; it keeps its marker so that the rerun takes it as its own.
            raise
        else:
            _remove_created(out, state_dir, existed)


def _remove_created(out: Path, state_dir: Path, existed: dict[Path, bool]) -> None:
    """The folders this claim created that nothing was written to go away again (the output
    first: its bookkeeping folder keeps the marker while the output holds anything)."""
    if not existed[out]:
        _remove_if_unused(out)
    if state_dir != out and not existed[state_dir]:
        with contextlib.suppress(OSError):
            if out.exists() and any(out.iterdir()):
                return
            _remove_if_unused(state_dir)


@contextlib.contextmanager
def lock_folder(folder: Path, stage: Stage) -> Iterator[None]:
    """Hold the lock of `folder` (one writer at a time), its holder's pid written beside it.

    Raises:
        OutputBusyError: another process holds it.
    """
    folder = Path(folder)
    lock = FileLock(str(folder / LOCK_FILE))
    try:
        lock.acquire(timeout=0)
    except Timeout:
        raise OutputBusyError(
            f"{_holder(folder)} is writing this folder; wait for it to end or stop it",
            path=folder,
        ) from None
    except OSError as exc:
        raise OutputRefusedError(f"cannot lock the folder: {exc.strerror}", path=folder) from exc
    try:
        with contextlib.suppress(OSError):  # the pid is for messages only
            write_json(
                folder / HOLDER_FILE,
                {
                    "schema_version": MARKER_SCHEMA_VERSION,
                    "pid": os.getpid(),
                    "host": socket.gethostname(),
                    "stage": str(stage),
                },
            )
        yield
    finally:
        with contextlib.suppress(OSError):
            (folder / HOLDER_FILE).unlink(missing_ok=True)
        lock.release()


def _holder(folder: Path) -> str:
    try:
        holder = json.loads((folder / HOLDER_FILE).read_text(encoding="utf-8"))
        return f"another walkit-data {holder['stage']} run (pid {int(holder['pid'])})"
    except (OSError, ValueError, KeyError, TypeError):
        return "another walkit-data run (pid not recorded yet)"


def _check(
    out: Path,
    stage: Stage,
    inputs: list[str],
    *,
    force: bool,
    recognise: Callable[[Path], bool] | None,
    state: Path | None = None,
) -> OutputClaim:
    state_dir = out if state is None else state
    marker = _read_marker(state_dir / MARKER_FILE)
    if marker is None and state is not None:
        inside = _read_marker(out / MARKER_FILE)  # another stage's folder names its writer
        if inside is not None and inside.get("stage") != str(stage):
            raise OutputRefusedError(
                f"written by walkit-data {inside.get('stage')}, not {stage}; choose another folder",
                path=out,
            )
    if marker is None:
        if state is not None and _has_content(state):
            raise OutputRefusedError(
                f"not empty and not written by walkit-data {stage} (no {MARKER_FILE} marker); "
                f"it keeps the bookkeeping of {out}: move it away or choose another --out",
                path=state,
            )
        if not _has_content(out):
            return OutputClaim(out, stage, inputs, state=state)
        if recognise is not None and recognise(out):
            return OutputClaim(out, stage, inputs, adopted=True, state=state)
        raise OutputRefusedError(
            f"not empty and not written by walkit-data {stage} (no {MARKER_FILE} marker); "
            "choose an empty or new folder",
            path=out,
        )
    if marker.get("stage") != str(stage):
        raise OutputRefusedError(
            f"written by walkit-data {marker.get('stage')}, not {stage}; choose another folder",
            path=state_dir,
        )
    version = marker.get("schema_version")
    if not isinstance(version, int) or version > MARKER_SCHEMA_VERSION:
        raise OutputRefusedError(
            f"{MARKER_FILE} has marker schema {version!r}, newer than this walkit-data knows",
            path=state_dir,
        )
    recorded = marker.get("inputs", [])
    if recorded != inputs and not force:
        shown = ", ".join(str(item) for item in recorded) or "no input"
        raise OutputRefusedError(
            f"written by walkit-data {stage} from {shown}, not from {', '.join(inputs)}; "
            "pass --force to take it over (only the files of "
            f"{stage} are replaced)",
            path=out,
        )
    return OutputClaim(out, stage, inputs, files=_listed_files(marker), state=state)


def _listed_files(marker: dict[str, Any] | None) -> set[str]:
    files = (marker or {}).get("files", [])
    return {str(name) for name in files} if isinstance(files, list) else set()


def _read_marker(path: Path) -> dict[str, Any] | None:
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise OutputRefusedError(
            f"unreadable marker ({exc}); remove it to let walkit-data adopt the folder",
            path=path,
        ) from exc
    if not isinstance(payload, dict):
        raise OutputRefusedError(
            "the marker is not a JSON object; remove it to let walkit-data adopt the folder",
            path=path,
        )
    return payload


def _has_content(folder: Path) -> bool:
    if not folder.is_dir():
        if folder.exists():
            raise OutputRefusedError("is a file, not a folder", path=folder)
        return False
    return any(entry.name not in OWN_NAMES for entry in folder.iterdir())


def _remove_if_unused(folder: Path) -> None:
    """A folder this claim created and nothing was written to goes away again.

    A task still running elsewhere (a Dask worker after Ctrl-C) may write into it meanwhile:
    then the folder stays, with its marker put back, so that a rerun knows it as its own.
    """
    with contextlib.suppress(OSError):
        if any(entry.name not in OWN_NAMES for entry in folder.iterdir()):
            return
        marker = folder / MARKER_FILE
        kept = marker.read_bytes() if marker.is_file() else None
        for name in OWN_NAMES:
            (folder / name).unlink(missing_ok=True)
        try:
            folder.rmdir()
        except OSError:
            if kept is not None:
                write_bytes(marker, kept)


def _refuse_overlap(out: Path, source: Path) -> None:
    out_real = out.resolve()
    source_real = source.resolve()
    if out_real == source_real:
        raise OutputRefusedError(
            f"the output folder is the input folder {source}; choose another --out", path=out
        )
    if source_real in out_real.parents:
        raise OutputRefusedError(
            f"the output folder lies inside the input folder {source}; choose a folder outside it",
            path=out,
        )
    if out_real in source_real.parents:
        raise OutputRefusedError(
            f"the output folder contains the input folder {source}; choose another --out",
            path=out,
        )


def _relative(source: Path, out: Path) -> str:
    return Path(os.path.relpath(source.resolve(), out.resolve())).as_posix()
