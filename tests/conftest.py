"""Fixtures every test may use: one small protocol and one tiny simulated acquisition.

The acquisition is made once per test run (the xdist workers share it, one builds it under a
lock) and kept at each stage, each a read-only folder tree laid out as the stages write it:

- `small_protocol`: the protocol file (`SMALL_PROTOCOL`): the WALKit circuits at 1 m/s, once
  each, 3 s standing, a 64x48 camera (not square, so rows and columns cannot swap unseen);
- `tiny_raw`: raw/ of `simulate` with 1 subject, seed 0, trials T01 and T02 (a right and a left
  turn);
- `tiny_synced`: raw/ and synced/ (`sync`);
- `tiny_labelled`: raw/, synced/ and reports/ (`label-qc`, which also writes the labels into
  synced/), with label-qc's defaults (thumbnails);
- `one_trial_raw`, `one_trial_labelled`: the same acquisition with T01 only. Its raw/ is
  `tiny_raw` without T02, which is byte for byte what `simulate --trials 1` writes (every trial
  draws from its own seed streams; the build checks that T01 is all it holds); it is synced
  and labelled on its own, since sync pools clock evidence over an acquisition's trials.

A test that changes what it reads works on a copy: `tiny_labelled.copy(tmp_path)`, or the
function-scoped `tiny_copy` and `one_trial_copy` (labelled copies in tmp_path). After each test
that used a shared tree, its names, sizes and modification times are checked against what was
built, and its sha256 at the end of the session (the files are read-only too, which binds
everyone but root), so that a test writing into one fails itself instead of making the tests
after it depend on the order they run in.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
from filelock import FileLock

from shared_acquisition import (
    SMALL_PROTOCOL,
    TINY_SEED,
    TINY_TRIALS,
    Acquisition,
    Shared,
    digest,
    make_read_only,
    remove_tree,
    signature,
)

_SHARED: dict[str, Shared] = {}  # fixture name -> its tree, once this process has it


def _shared_root(factory: pytest.TempPathFactory) -> Path:
    base = factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent  # this run's folder, which every worker's basetemp lies in
    root = base / "walkit-shared"
    root.mkdir(exist_ok=True)
    return root


def _build_once(
    request: pytest.FixtureRequest,
    factory: pytest.TempPathFactory,
    name: str,
    build: Callable[[Path], None],
) -> Path:
    """The shared folder `name`, built by `build` by the first process that asks for it,
    read-only from then on, and checked after every test that uses it."""
    root = _shared_root(factory)
    folder, record = root / name, root / f"{name}.sha256"
    with FileLock(str(root / f"{name}.lock")):
        if not record.exists():
            if folder.exists():  # another process failed half-way
                remove_tree(folder)
            folder.mkdir()
            try:
                build(folder)
            except BaseException:
                remove_tree(folder)
                raise
            make_read_only(folder)
            record.write_text(digest(folder))
    shared = Shared(folder, signature(folder), record.read_text())
    _SHARED[request.fixturename] = shared

    def unchanged_at_the_end() -> None:
        assert digest(folder) == shared.sha256, (
            f"{folder}: a test changed this shared {request.fixturename} (copy it first)"
        )

    request.addfinalizer(unchanged_at_the_end)
    return folder


@pytest.fixture(autouse=True)
def _shared_trees_unchanged(request: pytest.FixtureRequest):
    """After each test: the shared trees it used are as they were built."""
    yield
    for name in request.fixturenames:
        shared = _SHARED.get(name)
        if shared is not None and (changed := shared.changes()):
            pytest.fail(
                f"this test changed the shared {name} ({shared.folder}): {changed[:5]}; "
                "tests copy what they change (tiny_copy, Acquisition.copy)",
                pytrace=False,
            )


# -- the fixtures -------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def small_protocol(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Path:
    """The small protocol every simulated test acquisition uses unless it needs its own."""

    def write(folder: Path) -> None:
        (folder / "small.toml").write_text(SMALL_PROTOCOL, encoding="utf-8")

    return _build_once(request, tmp_path_factory, "protocol", write) / "small.toml"


@pytest.fixture(scope="session")
def tiny_raw(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory, small_protocol: Path
) -> Acquisition:
    """raw/ of 1 subject, trials T01 and T02 of the small protocol, seed 0."""
    from walkit_data.acquisition.simulate import simulate

    def build(folder: Path) -> None:
        simulate(
            folder / "raw",
            subjects=1,
            seed=TINY_SEED,
            jobs=2,
            trials=len(TINY_TRIALS),
            protocol_path=small_protocol,
            show_progress=False,
        )

    return Acquisition(_build_once(request, tmp_path_factory, "tiny-raw", build))


@pytest.fixture(scope="session")
def tiny_synced(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory, tiny_raw: Acquisition
) -> Acquisition:
    """tiny_raw's raw/ and its synced/."""
    from walkit_data.sync import sync_acquisition

    def build(folder: Path) -> None:
        tiny_raw.copy(folder)
        sync_acquisition(folder / "raw", folder / "synced", jobs=2, show_progress=False)

    return Acquisition(_build_once(request, tmp_path_factory, "tiny-synced", build))


@pytest.fixture(scope="session")
def tiny_labelled(
    request: pytest.FixtureRequest,
    tmp_path_factory: pytest.TempPathFactory,
    tiny_synced: Acquisition,
) -> Acquisition:
    """tiny_synced labelled: raw/, synced/ with the labels, and reports/."""
    from walkit_data.labelling.pipeline import label_qc

    def build(folder: Path) -> None:
        tiny_synced.copy(folder)
        label_qc(folder / "synced", folder / "reports", jobs=2, show_progress=False)

    return Acquisition(_build_once(request, tmp_path_factory, "tiny-labelled", build))


@pytest.fixture(scope="session")
def one_trial_raw(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory, tiny_raw: Acquisition
) -> Acquisition:
    """raw/ of the tiny acquisition's first trial alone (what `simulate --trials 1` writes)."""

    def build(folder: Path) -> None:
        raw = tiny_raw.copy(folder).raw
        for trial in TINY_TRIALS[1:]:
            shutil.rmtree(raw / "S01" / trial)
        assert sorted(p.name for p in (raw / "S01").iterdir() if p.is_dir()) == ["T01"]

    return Acquisition(_build_once(request, tmp_path_factory, "one-trial-raw", build))


@pytest.fixture(scope="session")
def one_trial_labelled(
    request: pytest.FixtureRequest,
    tmp_path_factory: pytest.TempPathFactory,
    one_trial_raw: Acquisition,
) -> Acquisition:
    """one_trial_raw synced and labelled: raw/, synced/ and reports/."""
    from walkit_data.labelling.pipeline import label_qc
    from walkit_data.sync import sync_acquisition

    def build(folder: Path) -> None:
        one_trial_raw.copy(folder)
        sync_acquisition(folder / "raw", folder / "synced", show_progress=False)
        label_qc(folder / "synced", folder / "reports", show_progress=False)

    return Acquisition(_build_once(request, tmp_path_factory, "one-trial-labelled", build))


@pytest.fixture
def tiny_copy(tiny_labelled: Acquisition, tmp_path: Path) -> Acquisition:
    """A writable copy of tiny_labelled in tmp_path (raw/, synced/, reports/)."""
    return tiny_labelled.copy(tmp_path)


@pytest.fixture
def one_trial_copy(one_trial_labelled: Acquisition, tmp_path: Path) -> Acquisition:
    """A writable copy of one_trial_labelled in tmp_path (raw/, synced/, reports/)."""
    return one_trial_labelled.copy(tmp_path)
