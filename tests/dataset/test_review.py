"""build-balanced and review.json: a rejected trial is left out and named; a malformed review costs
its trial only."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd

from walkit_data.dataset.build import build_balanced
from walkit_data.review.corrections import Review, save_review

from .conftest import SMALL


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
    frames = pd.read_parquet(out / "data" / "frames.parquet")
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
