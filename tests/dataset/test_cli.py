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


def _main(argv: list[str], monkeypatch, capsys) -> tuple[int, str, str]:  # type: ignore[no-untyped-def]
    from walkit_data.cli import main

    monkeypatch.setattr(sys, "argv", ["walkit-data", *argv])
    try:
        main()
    except SystemExit as exit_info:
        code = exit_info.code
    captured = capsys.readouterr()
    assert isinstance(code, int)
    return code, captured.out, captured.err


def test_split_subjects_not_in_synced_are_a_usage_error(  # type: ignore[no-untyped-def]
    small_synced: Path, tmp_path: Path, monkeypatch, capsys
) -> None:
    """Issue 25: the study's default split (test 8, 11, 15; validation 5) on subjects 1-2 would
    put every trial in train and leave both other splits empty, silently."""
    out = tmp_path / "dataset"
    for options, says in (
        ([], "test subjects 8, 11, 15 and validation subject 5 are not in"),
        (["--test-subjects", "2", "--val-subjects", "3"], "validation subject 3 is not in"),
        (["--test-subjects", "S07", "--val-subjects", ""], "test subject 7 is not in"),
    ):
        code, _, err = _main(["build-balanced", str(small_synced), "--out", str(out), *options],
                             monkeypatch, capsys)  # fmt: skip
        assert code == 2, err
        (line,) = [line for line in err.splitlines() if line.strip()]
        assert line.startswith(f"error: {says} {small_synced} (its subjects: 1, 2): choose ")
        assert "--test-subjects ''" in line
        assert not out.exists()


def test_an_empty_split_asked_for_is_built_and_said(  # type: ignore[no-untyped-def]
    small_synced: Path, tmp_path: Path, monkeypatch, capsys
) -> None:
    out = tmp_path / "dataset"
    argv = ["build-balanced", str(small_synced), "--out", str(out), "--plan-only",
            "--no-progress", "--test-subjects", "", "--val-subjects", ""]  # fmt: skip
    code, printed, _ = _main(argv, monkeypatch, capsys)
    assert code == 0
    text = " ".join(printed.split())
    assert "train: 8 sequences, 320 frames, 296 windows, subjects S01, S02" in text
    assert "note val split empty" not in text
    assert "note validation split empty: no validation subject asked (--val-subjects '')" in text
    assert "note test split empty: no test subject asked (--test-subjects '')" in text
    argv[-4:] = ["--test-subjects", "1,2", "--val-subjects", ""]
    code, printed, _ = _main(argv, monkeypatch, capsys)
    assert code == 0
    assert "note train split empty: every subject is a test or validation subject" in " ".join(
        printed.split()
    )
