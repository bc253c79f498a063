"""The dataset commands: build-balanced (plan only), dataset verify, one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

from walkit_data.cli import app


def test_plan_only_prints_the_counts_and_writes_nothing(small_synced: Path, tmp_path: Path):
    out = tmp_path / "dataset"
    result = CliRunner().invoke(
        app,
        [
            "build-balanced",
            str(small_synced),
            "--out",
            str(out),
            "--plan-only",
            "--no-progress",
            "--test-subjects",
            "2",
            "--val-subjects",
            "",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "planned 8 sequences, 320 frames" in result.output
    assert "test: 4 sequences, 160 frames, 148 windows, subjects S02" in result.output
    assert not out.exists()


def test_verify_command_passes_on_a_built_dataset(built):
    result = CliRunner().invoke(app, ["dataset", "verify", str(built[1]), "--no-decode"])
    assert result.exit_code == 0, result.output
    assert "match the manifest" in result.output


def test_missing_synced_is_one_red_line_naming_sync(tmp_path: Path):
    script = Path(sys.executable).with_name("walkit-data")
    result = subprocess.run(
        [str(script), "build-balanced", str(tmp_path / "nowhere"), "--out", str(tmp_path / "d")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 2  # a missing input is a usage error
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "run `walkit-data sync`" in lines[0] and "nowhere" in lines[0]
