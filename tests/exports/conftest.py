"""Fixtures of the export tests: the shared tiny acquisition (tests/conftest.py), labelled."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from shared_acquisition import Acquisition

CLI = [sys.executable, "-m", "walkit_data.cli"]
# One simulated subject: every episode train, asked for (the default test and validation
# subjects are not in the acquisition, and absent split subjects are refused).
TRAIN_ONLY = ("--test-subjects", "", "--val-subjects", "")


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    """The real command line, in a child process."""
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="session")
def labelled(tiny_labelled: Acquisition) -> Acquisition:
    """S01 T01-T02 simulated, synced and labelled (read-only: copy_synced for a writable one)."""
    return tiny_labelled


def copy_synced(labelled: Acquisition, into: Path) -> Path:
    """A copy of synced/ (its raw/ beside it, as sync.json's relative raw_trial expects)."""
    return labelled.copy(into, parts=("raw", "synced")).synced
