"""Fixtures of the export tests: one simulated subject, two trials, synced and labelled."""

from __future__ import annotations

import shutil
import subprocess
import sys
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import pytest

from walkit_data.acquisition.simulate import simulate
from walkit_data.labelling.pipeline import label_qc
from walkit_data.sync import sync_acquisition

CLI = [sys.executable, "-m", "walkit_data.cli"]
# One simulated subject: every episode train, asked for (the default test and validation
# subjects are not in the acquisition, and absent split subjects are refused).
TRAIN_ONLY = ("--test-subjects", "", "--val-subjects", "")


@dataclass(frozen=True)
class Labelled:
    root: Path
    synced: Path
    reports: Path


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    """The real command line, in a child process."""
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="session")
def labelled(tmp_path_factory: pytest.TempPathFactory) -> Labelled:
    """simulate (demo protocol, 96x96 camera) + sync + label-qc of S01 T01-T02."""
    root = tmp_path_factory.mktemp("exports")
    protocol = Path(str(resources.files("walkit_data.protocols") / "demo.toml"))
    simulate(
        root / "raw", subjects=1, seed=0, trials=2, protocol_path=protocol, show_progress=False
    )
    sync_acquisition(root / "raw", root / "synced", show_progress=False)
    label_qc(root / "synced", root / "reports", thumbnails=False, show_progress=False)
    return Labelled(root, root / "synced", root / "reports")


def copy_synced(labelled: Labelled, into: Path) -> Path:
    """A copy of synced/ (its raw/ beside it, as sync.json's relative raw_trial expects)."""
    shutil.copytree(labelled.synced, into / "synced")
    shutil.copytree(labelled.root / "raw", into / "raw")
    return into / "synced"
