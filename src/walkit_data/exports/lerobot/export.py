"""The `export-lerobot` stage: the usable trials staged in parallel, then assembled, under the
output's claim; an earlier walkit-data's bookkeeping moved out of the dataset folder."""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from walkit_data.atomic import write_json
from walkit_data.contracts import HUB_SPLITS
from walkit_data.dataset.options import check_split_subjects, empty_split_notes
from walkit_data.exports.common import EXPORT_EXTRA, EXPORT_MISSING_LINE, Splits, named_error
from walkit_data.exports.lerobot.assemble import _remove_own, assemble
from walkit_data.exports.lerobot.episode import LerobotTask, StagedEpisode, stage_episode
from walkit_data.exports.lerobot.layout import LEGACY_STAGING_DIR, STAGING_DIR
from walkit_data.extras import require
from walkit_data.ownership import (
    HOLDER_FILE,
    LOCK_FILE,
    MARKER_FILE,
    Stage,
    lock_folder,
    own_output,
    recorded_inputs,
    sibling_state,
)
from walkit_data.parallel import run_all
from walkit_data.sync.files import ListedTrial, read_synced_index


@dataclass
class LerobotSummary:
    """What `export_lerobot` did."""

    out: Path
    episodes: int = 0
    frames: int = 0
    exported: int = 0
    reused: int = 0
    skipped: int = 0  # not synced (index status failed or skipped)
    failed: int = 0
    errors: list[str] = field(default_factory=list)
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)  # a split left empty, and why

    @property
    def exit_code(self) -> int:
        return 1 if self.failed or self.episodes == 0 else 0


def _staging_name(trial: ListedTrial) -> str:
    return f"{trial.subject}_{trial.trial}"


def export_lerobot(
    synced: Path,
    out: Path,
    *,
    splits: Splits | None = None,
    jobs: int = 1,
    force: bool = False,
    show_progress: bool = True,
) -> LerobotSummary:
    """Export every synced and labelled trial of `synced` as a LeRobot v3.0 dataset in `out`.

    Args:
        synced: the synced/ folder (labelled by `walkit-data label-qc`).
        out: the dataset folder to write (claimed for `export-lerobot`; its marker, lock and
            episode cache live beside it, in `<out>.walkit-data/`).
        splits: the subject-wise splits (info.json `splits`).
        jobs: worker processes.
        force: re-encode every trial, and take over a folder exported from another synced/.
        show_progress: draw the progress bar.

    Returns:
        The counts; a trial that failed is named in `errors` and left out of the dataset.

    Raises:
        InputMissingError: synced/ does not exist.
        MissingExtraError: PyAV is not installed.
        OutputRefusedError: `out` (or its bookkeeping folder) may not be written.
        OutputBusyError: another run is writing it.
    """
    require("av", EXPORT_EXTRA, line=EXPORT_MISSING_LINE)
    started = time.monotonic()
    splits = splits or Splits()
    listed = read_synced_index(synced)
    present = {int(trial.subject.lstrip("S")) for trial in listed}
    if present:  # before anything is written: a split of absent subjects would be empty
        check_split_subjects(splits.test_subjects, splits.val_subjects, present, where=synced)
    summary = LerobotSummary(out=out)
    state = sibling_state(out)
    move_legacy_bookkeeping(Path(out), state)
    with own_output(
        out,
        Stage.EXPORT_LEROBOT,
        inputs=[synced],
        reads=recorded_inputs(Path(synced)),  # raw/: the images come from it
        force=force,
        state=state,
    ) as claim:
        usable = []
        for trial in listed:
            problem = trial.problem()
            if trial.status != "ok":
                summary.skipped += 1
            elif problem is not None:
                summary.failed += 1
                summary.errors.append(f"{trial.name}: {problem}")
            else:
                usable.append(trial)
        staging = state / STAGING_DIR
        tasks = [LerobotTask(t, staging / _staging_name(t), force) for t in usable]
        outcomes = run_all(
            stage_episode,
            tasks,
            jobs=jobs,
            description="export lerobot",
            label=lambda task: task.trial.name,
            show_progress=show_progress,
        )
        staged: list[tuple[str, StagedEpisode]] = []
        for outcome in outcomes:
            if outcome.ok and outcome.value is not None:
                staged.append((splits.hub_split_of(outcome.item.trial.subject), outcome.value))
                summary.reused += outcome.value.reused
                summary.exported += not outcome.value.reused
            else:
                summary.failed += 1
                summary.errors.append(named_error(outcome.item.trial, outcome.error))
        if staged:
            summary.frames = assemble(out, staged, claim, splits)
            summary.episodes = len(staged)
            sizes = {split: sum(s == split for s, _ in staged) for split in HUB_SPLITS}
            summary.notes = empty_split_notes(sizes, splits.test_subjects, splits.val_subjects)
        else:  # no trial left: an earlier export's files would pass for this one's
            _remove_own(out, claim, claim.files)
            claim.settle(set())
        # The cache of trials that are no longer exported (the sibling folder is the stage's).
        kept = {episode.folder.name for _, episode in staged}
        if staging.is_dir():
            for folder in sorted(staging.iterdir()):
                if folder.is_dir() and folder.name not in kept and not folder.name.startswith("."):
                    shutil.rmtree(folder)
    summary.seconds = time.monotonic() - started
    return summary


def move_legacy_bookkeeping(out: Path, state: Path) -> None:
    """Move an earlier walkit-data's marker and episode cache out of the dataset folder.

    Before the sibling bookkeeping folder, `export lerobot` kept `.walkit-data*` and
    `.episodes/` inside `out`. When `out` holds such a marker of this stage and `state` has
    none yet, the marker (without its `.episodes/...` entries) and the cache move to `state`,
    under the old folder's lock; anything else is left for `own_output` to judge.

    Raises:
        OutputBusyError: an earlier walkit-data still holds the folder's lock.
    """
    legacy = out / MARKER_FILE
    try:
        payload = json.loads(legacy.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return
    if not isinstance(payload, dict) or payload.get("stage") != str(Stage.EXPORT_LEROBOT):
        return
    if (state / MARKER_FILE).exists():
        return
    with lock_folder(out, Stage.EXPORT_LEROBOT):
        state.mkdir(parents=True, exist_ok=True)
        files = payload.get("files")
        if isinstance(files, list):
            payload["files"] = [
                str(name) for name in files if not str(name).startswith(LEGACY_STAGING_DIR)
            ]
        cache = out / LEGACY_STAGING_DIR
        if cache.is_dir() and not (state / STAGING_DIR).exists():
            os.replace(cache, state / STAGING_DIR)
        write_json(state / MARKER_FILE, payload)
        legacy.unlink()
    for name in (LOCK_FILE, HOLDER_FILE):
        (out / name).unlink(missing_ok=True)
