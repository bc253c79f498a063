"""Every command's --help as written: bracketed words kept, flags without a type."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
import typer
from typer.testing import CliRunner

from walkit_data.cli import app


def _command_paths() -> list[list[str]]:
    """Every group and command of the app, as argv prefixes."""
    paths: list[list[str]] = []

    def walk(command: object, path: list[str]) -> None:
        paths.append(path)
        for name, child in sorted(getattr(command, "commands", {}).items()):
            walk(child, [*path, name])

    walk(typer.main.get_command(app), [])
    return paths


@pytest.mark.parametrize("path", _command_paths(), ids=lambda path: " ".join(path) or "app")
def test_help_shows_no_bool_type_for_flags(path: list[str]) -> None:
    result = CliRunner().invoke(app, [*path, "--help"], terminal_width=100)
    assert result.exit_code == 0, result.output
    assert "<bool>" not in result.output
    assert re.search(r"^\s+--help\s+Show this message and exit\.$", result.output, re.M)


def test_bracketed_words_survive_in_help() -> None:
    runner = CliRunner()
    review = runner.invoke(app, ["review", "--help"], terminal_width=200).output
    assert "`walkit-data review [synced/]` serves" in review
    sync = runner.invoke(app, ["sync", "--help"], terminal_width=200).output
    assert "TOML file of [export] patterns" in " ".join(sync.split())
    export = runner.invoke(app, ["export", "lerobot", "--help"], terminal_width=200).output
    assert re.search(r"^\s+--force\s+Take over a LeRobot folder", export, re.M)  # the flag alone


def test_the_console_script_prints_the_same_help() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "walkit_data.cli", "review", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0 and "[synced/]" in done.stdout and "<bool>" not in done.stdout
