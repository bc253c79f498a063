"""The installed package holds every data file the code opens (pyproject's package data)."""

from __future__ import annotations

import fnmatch
import importlib.util
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "walkit_data"


def _patterns() -> list[str]:
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    patterns: list[str] = pyproject["tool"]["setuptools"]["package-data"]["walkit_data"]
    return patterns


def _data_files() -> list[str]:
    """Every file under src/walkit_data that is not Python source or a cache."""
    return sorted(
        path.relative_to(PACKAGE).as_posix()
        for path in PACKAGE.rglob("*")
        if path.is_file() and path.suffix not in (".py", ".pyc") and "__pycache__" not in path.parts
    )


def test_every_data_file_is_package_data() -> None:
    patterns = _patterns()
    missing = [
        name for name in _data_files() if not any(fnmatch.fnmatch(name, p) for p in patterns)
    ]
    assert missing == [], f"not in pyproject's package data, so not installed: {missing}"


def test_every_package_data_pattern_names_a_file() -> None:
    files = _data_files()
    empty = [p for p in _patterns() if not any(fnmatch.fnmatch(name, p) for name in files)]
    assert empty == [], f"package data patterns that match nothing: {empty}"


@pytest.mark.slow
def test_the_built_wheel_holds_every_data_file(tmp_path: Path) -> None:
    if importlib.util.find_spec("setuptools") is None:
        pytest.skip("building the wheel needs setuptools")
    copy = tmp_path / "project"  # build from a copy: setuptools writes build/ beside the sources
    for name in ("pyproject.toml", "README.md"):
        (copy / name).parent.mkdir(parents=True, exist_ok=True)
        (copy / name).write_bytes((ROOT / name).read_bytes())
    for path in PACKAGE.rglob("*"):
        if path.is_file() and "__pycache__" not in path.parts:
            target = copy / path.relative_to(ROOT)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(path.read_bytes())
    wheels = tmp_path / "wheels"
    built = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(wheels), str(copy)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert built.returncode == 0, built.stderr
    (wheel,) = wheels.glob("walkit_data-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = [name for name in _data_files() if f"walkit_data/{name}" not in names]
    assert missing == []


def test_missing_extra_hints_name_the_way_walkit_data_is_installed(tmp_path):
    """A clone's editable install, a path, git, a wheel, an index, or no install at all."""
    from walkit_data.extras import install_command, install_command_for

    clone = tmp_path / "walkit-data"
    (clone / "src" / "walkit_data").mkdir(parents=True)
    (clone / "pyproject.toml").write_text("[project]\nname = 'walkit-data'\n")
    package = clone / "src" / "walkit_data"

    def hint(direct_url, *, installed=True, cwd=tmp_path):
        return install_command_for(
            "hf", installed=installed, direct_url=direct_url, package_dir=package, cwd=cwd
        )

    editable = {"url": clone.as_uri(), "dir_info": {"editable": True}}
    assert hint(editable) == f"pip install -e '{clone}[hf]'"
    assert hint(editable, cwd=clone) == "pip install -e '.[hf]'"
    assert hint({"url": clone.as_uri(), "dir_info": {}}) == f"pip install '{clone}[hf]'"
    git = {"url": "https://example.org/lab/walkit-data.git",
           "vcs_info": {"vcs": "git", "commit_id": "abc123"}}  # fmt: skip
    assert hint(git) == (
        "pip install 'walkit-data[hf] @ git+https://example.org/lab/walkit-data.git@abc123'"
    )
    wheel = {"url": "file:///wheels/walkit_data-0.1.0-py3-none-any.whl", "archive_info": {}}
    assert hint(wheel) == (
        "pip install 'walkit-data[hf] @ file:///wheels/walkit_data-0.1.0-py3-none-any.whl'"
    )
    assert hint(None) == "pip install 'walkit-data[hf]'"  # from a package index
    assert hint(None, installed=False) == f"pip install -e '{clone}[hf]'"  # src/ on PYTHONPATH
    # This test's own copy: a clone (editable or on PYTHONPATH), never the index form.
    root = Path(__file__).resolve().parents[1]
    here = install_command("hf")
    assert here in (f"pip install -e '{root}[hf]'", "pip install -e '.[hf]'"), here
