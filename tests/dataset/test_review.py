"""build-balanced and review.json: a rejected trial is left out and named; a malformed review costs
its trial only."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from walkit_data.contracts import Action
from walkit_data.dataset.build import build_balanced
from walkit_data.dataset.loaders import read_frames
from walkit_data.dataset.options import BuildOptions
from walkit_data.dataset.selection import Plan, plan_balanced, trial_candidates
from walkit_data.formats.review import Review, save_review

from .conftest import SMALL
from .synced_factory import protocol_metas, synthetic_trial


def _copy(small_synced: Path, tmp_path: Path) -> Path:
    shutil.copytree(small_synced.parent, tmp_path / "copy")  # raw/ beside synced/
    return tmp_path / "copy" / "synced"


def test_a_rejected_trial_is_left_out_and_named_with_its_note(
    small_synced: Path, tmp_path: Path
) -> None:
    synced = _copy(small_synced, tmp_path)
    save_review(
        synced / "S02" / "T13", Review("rejected", "Xsens suit slipped", (), 0), expected_version=0
    )
    out = tmp_path / "dataset"
    summary = build_balanced(synced, out, options=SMALL, jobs=1, show_progress=False)

    assert summary.failed == []
    frames = read_frames(out)
    trials = set(zip(frames["subject"], frames["trial"], strict=True))
    assert ("S02", "T13") not in trials and ("S01", "T13") in trials
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["rejected"] == [
        {"trial": "S02/T13", "reason": "rejected in review: Xsens suit slipped"}
    ]
    assert "S02/T13: rejected in review: Xsens suit slipped" in (out / "README.md").read_text()
    assert not any(
        "S02/T13" in name for name in json.loads((out / "manifest.json").read_text())["files"]
    )


def test_a_malformed_review_fails_its_trial_only(small_synced: Path, tmp_path: Path) -> None:
    synced = _copy(small_synced, tmp_path)
    (synced / "S01" / "T01" / "review.json").write_text('{"schema_version": 1, "status": "ok"}')
    summary = build_balanced(
        synced, tmp_path / "dataset", options=SMALL, jobs=1, show_progress=False
    )
    assert len(summary.failed) == 1
    assert summary.failed[0].startswith("S01/T01: ")
    assert "review.json: missing field corrections" in summary.failed[0]
    assert summary.sequences == 4  # S02 still gives its four


def test_one_trials_changed_labels_change_its_own_sequences_only() -> None:
    metas = protocol_metas(2)
    trials = [synthetic_trial(meta, seed=i) for i, meta in enumerate(metas)]
    options = BuildOptions()
    candidates = [trial_candidates(t.meta, t.frames, t.labels, options) for t in trials]
    before = plan_balanced(candidates, options)

    # A correction of subject 1's first turn trial: its turn starts 0.5 s later.
    k = next(i for i, t in enumerate(trials) if t.meta.subject == 1 and t.meta.turn == Action.TR)
    labels = trials[k].labels.copy()
    turning = np.flatnonzero(labels["label"].to_numpy() == int(Action.TR))
    labels.loc[turning[:15], "label"] = int(Action.WALK)
    changed = trial_candidates(trials[k].meta, trials[k].frames, labels, options)
    assert changed.candidates != candidates[k].candidates
    after = plan_balanced([*candidates[:k], changed, *candidates[k + 1 :]], options)

    def picks(plan: Plan) -> set[tuple[int, int, int, tuple[int, ...]]]:
        return {
            (s.candidate.subject, s.candidate.trial, s.candidate.label, s.candidate.frame_indices)
            for s in plan.sequences
            if (s.candidate.subject, s.candidate.trial)
            != (trials[k].meta.subject, trials[k].meta.trial)
        }

    assert picks(after) == picks(before)
    assert len(after.sequences) == len(before.sequences)
