"""`sync` never replaces its input: `--out` raw/ or a raw trial is refused, raw/ stays intact."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from shared_acquisition import Acquisition

CLI = [sys.executable, "-m", "walkit_data.cli"]


def _tree(root: Path) -> dict[str, bytes]:
    """Every visible file under `root` (the marker and the lock are hidden)."""
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in root.rglob("*")
        if p.is_file() and not any(part.startswith(".") for part in p.relative_to(root).parts)
    }


def _sync(raw: Path, out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*CLI, "sync", str(raw), "--out", str(out), "--quiet"],
        capture_output=True,
        text=True,
        check=False,
    )


@pytest.fixture(scope="module")
def acquisition(
    tiny_synced: Acquisition, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, Path]:
    """A copy of the shared tiny raw/ (one subject, two trials), and its undisturbed sync: the
    shared synced/, which lies beside its raw/ as the syncs here lie beside the copy."""
    raw = tiny_synced.copy(tmp_path_factory.mktemp("own"), parts=("raw",)).raw
    return raw, tiny_synced.synced


@pytest.mark.parametrize(
    ("out", "reason"),
    [("", "the output folder is the input folder"), ("S01/T01", "lies inside the input")],
)
def test_sync_into_raw_or_one_of_its_trials_is_refused(
    acquisition: tuple[Path, Path], out: str, reason: str
) -> None:
    raw, reference = acquisition
    before = _tree(raw)
    result = _sync(raw, raw / out)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and reason in lines[0] and str(raw) in lines[0]
    assert _tree(raw) == before  # walker.bag, xsens.mvnx and truth.json all still there
    synced = raw.parent / f"synced-after-{out.replace('/', '-') or 'raw'}"
    assert _sync(raw, synced).returncode == 0
    assert _tree(synced) == _tree(reference)  # the rerun gives what an undisturbed run gives


def test_a_folder_sync_did_not_write_is_never_replaced(acquisition: tuple[Path, Path]) -> None:
    raw, reference = acquisition
    synced = raw.parent / "synced-with-notes"  # beside the reference: same raw_trial paths
    assert _sync(raw, synced).returncode == 0
    person = synced / "S01" / "T02"
    for path in person.iterdir():
        path.unlink()
    (person / "notes.txt").write_text("my notes on this trial\n")  # no sync.json: not sync's
    result = _sync(raw, synced)
    assert result.returncode == 1, result.stderr
    index = pd.read_parquet(synced / "index.parquet").set_index("trial")
    assert index.loc["T02", "status"] == "failed"
    assert index.loc["T02", "reasons"] == (
        f"S01/T02: {person}: holds files sync did not write (no sync.json); left as is"
    )
    assert sorted(p.name for p in person.iterdir()) == ["notes.txt"]
    assert _tree(synced / "S01" / "T01") == _tree(reference / "S01" / "T01")
    person.joinpath("notes.txt").unlink()  # the person takes their file away: sync resumes
    assert _sync(raw, synced).returncode == 0
    assert _tree(synced) == _tree(reference)


def test_a_resync_keeps_a_persons_files_in_a_synced_trial(acquisition: tuple[Path, Path]) -> None:
    raw, reference = acquisition
    synced = raw.parent / "synced-resync"
    assert _sync(raw, synced).returncode == 0
    trial = synced / "S01" / "T01"
    (trial / "notes.txt").write_text("the subject stumbled at 12 s\n")
    (trial / "review").mkdir()
    (trial / "review" / "corrections.csv").write_text("index,t_ns\n2,1\n")
    (trial / "labels.parquet").write_bytes(b"labels of the previous sync")
    result = subprocess.run(
        [*CLI, "sync", str(raw), "--out", str(synced), "--quiet", "--force"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert (trial / "notes.txt").read_text() == "the subject stumbled at 12 s\n"
    assert (trial / "review" / "corrections.csv").read_text() == "index,t_ns\n2,1\n"
    assert not (trial / "labels.parquet").exists()  # stale with the new frames: recomputed
    mine = {"S01/T01/notes.txt", "S01/T01/review/corrections.csv"}
    assert {k: v for k, v in _tree(synced).items() if k not in mine} == _tree(reference)


def test_a_trial_that_fails_now_loses_its_outputs_but_not_a_persons_file(
    acquisition: tuple[Path, Path], tmp_path: Path
) -> None:
    raw = tmp_path / "raw"
    shutil.copytree(acquisition[0], raw)
    synced = tmp_path / "synced"
    assert _sync(raw, synced).returncode == 0
    (synced / "S01" / "T02" / "notes.txt").write_text("check this one\n")
    (raw / "S01" / "T02" / "xsens.mvnx").write_text("<not an mvnx")
    result = _sync(raw, synced)
    assert result.returncode == 1, result.stderr
    # The old outputs must not look valid; the person's note is all that is left (and the
    # hidden marker saying the folder is still sync's trial, for the run that redoes it).
    assert sorted(p.name for p in (synced / "S01" / "T02").iterdir()) == [
        ".sync-trial",
        "notes.txt",
    ]
    shutil.copy2(acquisition[0] / "S01" / "T02" / "xsens.mvnx", raw / "S01" / "T02")
    assert _sync(raw, synced).returncode == 0  # repaired: the trial is synced again
    assert (synced / "S01" / "T02" / "notes.txt").read_text() == "check this one\n"
    # As an undisturbed run gives (sync.json names raw/ from elsewhere, so it is left out).
    reference = {k: v for k, v in _tree(acquisition[1]).items() if not k.endswith("sync.json")}
    again = _tree(synced)
    assert sorted(again) == sorted([*_tree(acquisition[1]), "S01/T02/notes.txt"])
    assert {k: again[k] for k in reference} == reference
