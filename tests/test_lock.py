"""The committed lock is exactly what pyproject.toml asks for: no stale pin, no missing one."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest
from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements" / "lock.txt"
PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+?)\s*(?:\\|$)")
# The lock is made for the machines make test runs on (see the Makefile's LOCK_TARGET).
LOCK_ENVIRONMENT = {
    **default_environment(),
    "python_version": "3.11",
    "python_full_version": "3.11.7",
    "sys_platform": "linux",
    "platform_system": "Linux",
    "platform_machine": "x86_64",
    "os_name": "posix",
    "implementation_name": "cpython",
    "platform_python_implementation": "CPython",
}


def parse_lock(text: str) -> tuple[dict[str, Version], dict[str, list[str]], set[str]]:
    """Pins, the `# via` sources of each, and the pins that carry no hash."""
    pins: dict[str, Version] = {}
    via: dict[str, list[str]] = {}
    hashed: set[str] = set()
    current = ""
    in_via = False
    for line in text.splitlines():
        match = PIN.match(line)
        if match:
            current = canonicalize_name(match.group(1))
            pins[current] = Version(match.group(2))
            via[current] = []
            in_via = False
            continue
        stripped = line.strip()
        if stripped.startswith("--hash=sha256:") and current:
            hashed.add(current)
        elif stripped.startswith("# via"):
            rest = stripped.removeprefix("# via").strip()
            in_via = not rest
            if rest:
                via[current].append(rest)
        elif in_via and stripped.startswith("#   "):
            via[current].append(stripped.removeprefix("#").strip())
        elif not stripped.startswith("#"):
            in_via = False
    return pins, via, set(pins) - hashed


def requirements_of(
    pyproject: dict[str, object], extras: set[str] | None = None
) -> list[tuple[Requirement, str]]:
    """Every requirement of the project, its extras (all, or those named) and its build system."""
    project = pyproject["project"]
    assert isinstance(project, dict)
    found: list[tuple[Requirement, str]] = [
        (Requirement(text), "") for text in project["dependencies"]
    ]
    for extra, texts in project["optional-dependencies"].items():
        if extras is None or extra in extras:
            found += [(Requirement(text), extra) for text in texts]
    build = pyproject["build-system"]
    assert isinstance(build, dict)
    found += [(Requirement(text), "build") for text in build["requires"]]
    return found


def input_requirements(text: str, source: str) -> list[tuple[Requirement, str]]:
    """The requirements of a `.in` file, each with the file it comes from."""
    lines = (line.split("#", 1)[0].strip() for line in text.splitlines())
    return [(Requirement(line), source) for line in lines if line]


def mismatches(
    pyproject: dict[str, object],
    lock_text: str,
    extras: set[str] | None = None,
    inputs: list[tuple[Requirement, str]] | None = None,
) -> list[str]:
    """What keeps the lock from being exactly pyproject's (and inputs') resolution, one per line."""
    pins, via, unhashed = parse_lock(lock_text)
    problems = [f"{name} is pinned without a hash" for name in sorted(unhashed)]
    wanted: set[str] = set()
    for requirement, extra in requirements_of(pyproject, extras) + (inputs or []):
        environment = {**LOCK_ENVIRONMENT, "extra": extra}
        if requirement.marker is not None and not requirement.marker.evaluate(environment):
            continue
        name = canonicalize_name(requirement.name)
        wanted.add(name)
        where = extra if extra.endswith(".in") else f"[{extra}]" if extra else "dependencies"
        if name not in pins:
            problems.append(f"{requirement} ({where}) is not in the lock: run make lock")
        elif not requirement.specifier.contains(pins[name], prereleases=True):
            problems.append(
                f"{requirement} ({where}) but the lock pins {name}=={pins[name]}: run make lock"
            )
    for name, sources in via.items():
        direct = any(source.startswith("walkit-data") for source in sources)
        if direct and name not in wanted:
            problems.append(f"{name} is locked for walkit-data, which no longer asks for it")
    return problems


def test_lock_is_pyprojects_resolution() -> None:
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert mismatches(pyproject, LOCK.read_text(encoding="utf-8")) == []


def test_uv_bootstrap_pins_the_locked_uv() -> None:
    locked, _, _ = parse_lock(LOCK.read_text(encoding="utf-8"))
    bootstrap, _, unhashed = parse_lock((ROOT / "requirements" / "uv.txt").read_text("utf-8"))
    assert bootstrap == {"uv": locked["uv"]}
    assert not unhashed


LEROBOT_LOCK = ROOT / "requirements" / "lerobot-lock.txt"
LEROBOT_EXTRAS = {"dev", "hf", "export"}


def test_lerobot_lock_is_its_inputs_resolution() -> None:
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    inputs = input_requirements(
        (ROOT / "requirements" / "lerobot.in").read_text(encoding="utf-8"), "lerobot.in"
    )
    problems = mismatches(
        pyproject, LEROBOT_LOCK.read_text(encoding="utf-8"), LEROBOT_EXTRAS, inputs
    )
    assert problems == []


def test_lerobot_lock_keeps_the_main_locks_versions() -> None:
    """Both environments test the same packages but for torch and what only lerobot needs."""
    main, _, _ = parse_lock(LOCK.read_text(encoding="utf-8"))
    lerobot, _, _ = parse_lock(LEROBOT_LOCK.read_text(encoding="utf-8"))
    differ = {
        name: (main[name], lerobot[name])
        for name in main.keys() & lerobot.keys()
        if main[name] != lerobot[name]
    }
    assert differ == {"torch": (Version("2.13.0+cpu"), Version("2.14.1"))}


def test_lerobot_itself_is_pinned_with_hashes() -> None:
    nodeps = (ROOT / "requirements" / "lerobot-nodeps.txt").read_text(encoding="utf-8")
    pins, _, unhashed = parse_lock(nodeps)
    wanted = input_requirements(
        (ROOT / "requirements" / "lerobot-nodeps.in").read_text(encoding="utf-8"), "in"
    )
    assert {canonicalize_name(r.name) for r, _ in wanted} == set(pins)
    assert all(r.specifier.contains(pins[canonicalize_name(r.name)]) for r, _ in wanted)
    assert not unhashed


def test_torch_is_the_cpu_build_on_disk() -> None:
    pins, _, _ = parse_lock(LOCK.read_text(encoding="utf-8"))
    assert pins["torch"] == Version("2.13.0+cpu")
    assert not any(name.startswith("nvidia-") for name in pins)


SMALL_PYPROJECT = {
    "project": {
        "dependencies": ["numpy>=1.26"],
        "optional-dependencies": {"dev": ["pytest>=8", "tomli; python_version < '3.11'"]},
    },
    "build-system": {"requires": ["setuptools>=68"]},
}
SMALL_LOCK = """\
numpy==2.0.0 \\
    --hash=sha256:00
    # via walkit-data (pyproject.toml)
pytest==8.1.0 \\
    --hash=sha256:01
    # via
    #   walkit-data (pyproject.toml)
    #   other
setuptools==70.0 \\
    --hash=sha256:02
    # via -r requirements/build.in
"""


def test_a_lock_that_fits_passes() -> None:
    assert mismatches(SMALL_PYPROJECT, SMALL_LOCK) == []


@pytest.mark.parametrize(
    ("lock", "expected"),
    [
        (SMALL_LOCK.replace("numpy==2.0.0", "numpy==1.20.0"), "lock pins numpy==1.20.0"),
        (SMALL_LOCK.replace("pytest==8.1.0", "pluggy==1.0"), "pytest>=8 ([dev]) is not in"),
        (SMALL_LOCK.replace("    --hash=sha256:02\n", ""), "setuptools is pinned without a hash"),
        (
            SMALL_LOCK + "rich==13.0 \\\n    --hash=sha256:03\n    # via walkit-data (x)\n",
            "rich is locked for walkit-data, which no longer asks for it",
        ),
    ],
)
def test_a_lock_that_disagrees_is_named(lock: str, expected: str) -> None:
    problems = mismatches(SMALL_PYPROJECT, lock)
    assert any(expected in problem for problem in problems), problems


def test_an_input_file_pin_the_lock_lacks_is_named() -> None:
    inputs = input_requirements("torch==2.14.1  # the pair\n# a comment\n", "lerobot.in")
    problems = mismatches(SMALL_PYPROJECT, SMALL_LOCK, {"dev"}, inputs)
    assert problems == ["torch==2.14.1 (lerobot.in) is not in the lock: run make lock"]


def test_only_the_named_extras_are_asked_for() -> None:
    with_docs = {
        "project": {
            **SMALL_PYPROJECT["project"],
            "optional-dependencies": {"dev": ["pytest>=8"], "docs": ["sphinx>=7"]},
        },
        "build-system": SMALL_PYPROJECT["build-system"],
    }
    assert mismatches(with_docs, SMALL_LOCK, {"dev"}) == []
    assert any("sphinx" in problem for problem in mismatches(with_docs, SMALL_LOCK))
