"""Fixtures of the dataset tests: small synced/ folders built in tmp_path."""

from __future__ import annotations

from pathlib import Path

import pytest

from walkit_data.dataset.build import build_balanced
from walkit_data.dataset.options import BuildOptions

from .synced_factory import (
    SyntheticTrial,
    protocol_metas,
    synthetic_trial,
    write_index,
    write_synced_trial,
)

# Subjects 1 (train) and 2 (test); trials T01 (right-wide) and T13 (left-wide) at 0.5 m/s, with
# 4 s of standing: 4 sequences per subject (TR, TL, one STOP, one WALK).
SMALL = BuildOptions(test_subjects=(2,), val_subjects=())
SUN_TRIAL = (2, 13)


def small_trials() -> list[SyntheticTrial]:
    metas = [m for m in protocol_metas(2) if m.trial in (1, 13)]
    return [synthetic_trial(m, seed=100 + i, standing_s=4.0) for i, m in enumerate(metas)]


def make_synced(
    root: Path, *, sun: set[tuple[int, int]] = frozenset(), labels: bool = True
) -> Path:
    synced = root / "synced"
    trials = small_trials()
    for trial in trials:
        write_synced_trial(
            synced, trial, sun=(trial.meta.subject, trial.meta.trial) in sun, with_labels=labels
        )
    write_index(synced, trials)
    return synced


@pytest.fixture(scope="session")
def small_synced(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_synced(tmp_path_factory.mktemp("small"), sun={SUN_TRIAL})


@pytest.fixture(scope="session")
def built(small_synced: Path, tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("built") / "dataset"
    summary = build_balanced(small_synced, out, options=SMALL, jobs=2, show_progress=False)
    return small_synced, out, summary
