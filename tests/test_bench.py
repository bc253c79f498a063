"""`python -m bench` (`make bench`): every benchmark it names exists; bad names are usage errors."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _bench(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "bench", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
    )


def test_list_names_every_benchmark_script() -> None:
    done = _bench("--list")
    assert done.returncode == 0, done.stderr
    listed = {line.split()[0] for line in done.stdout.splitlines() if line.strip()}
    scripts = {p.stem for p in (ROOT / "bench").glob("*.py") if p.stem != "__main__"}
    assert listed == scripts


def test_every_script_runs_alone_with_a_main_guard() -> None:
    for script in (ROOT / "bench").glob("*.py"):
        if script.stem == "__main__":
            continue
        tree = ast.parse(script.read_text(encoding="utf-8"))
        guards = [
            n for n in tree.body if isinstance(n, ast.If) and "__main__" in ast.unparse(n.test)
        ]
        assert guards, f"{script.name} has no `if __name__ == '__main__':`"


def test_an_unknown_benchmark_is_a_usage_error() -> None:
    done = _bench("nope")
    assert done.returncode == 2
    assert "unknown benchmark nope" in done.stderr and "simulate" in done.stderr
