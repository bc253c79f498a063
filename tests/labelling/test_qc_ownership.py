"""label-qc writes labels into synced/: it waits for nobody and never shares it with a writer."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from walkit_data.errors import OutputBusyError, OutputRefusedError
from walkit_data.labelling.pipeline import label_qc

from .synced_factory import FactorySpec, build_synced_trial


def test_label_qc_stops_at_once_while_sync_writes_synced(tmp_path: Path) -> None:
    synced = tmp_path / "synced"
    build_synced_trial(synced, "S01", "T01", FactorySpec(seed=5))
    script = (
        "import time\n"
        "from pathlib import Path\n"
        "from walkit_data.ownership import Stage, lock_folder\n"
        f"with lock_folder(Path({str(synced)!r}), Stage.SYNC):\n"
        "    print('held', flush=True)\n"
        "    time.sleep(60)\n"
    )
    sync = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert sync.stdout is not None and sync.stdout.readline().strip() == "held"
        with pytest.raises(OutputBusyError, match=rf"walkit-data sync run \(pid {sync.pid}\)"):
            label_qc(synced, tmp_path / "reports", show_progress=False)
    finally:
        sync.kill()
        sync.wait()
    assert not (synced / "S01" / "T01" / "labels.parquet").exists()
    assert not (tmp_path / "reports").exists()  # nothing written, nothing left
    summary = label_qc(synced, tmp_path / "reports", show_progress=False)
    assert summary.trials == 1 and (synced / "S01" / "T01" / "labels.parquet").is_file()


def test_a_report_into_its_synced_folder_or_a_persons_folder_is_refused(tmp_path: Path) -> None:
    synced = tmp_path / "synced"
    build_synced_trial(synced, "S01", "T01", FactorySpec(seed=5))
    with pytest.raises(OutputRefusedError, match="lies inside the input folder"):
        label_qc(synced, synced / "reports", show_progress=False)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "index.html").write_text("<p>my page</p>\n")
    with pytest.raises(OutputRefusedError, match="not written by walkit-data label-qc"):
        label_qc(synced, mine, show_progress=False)
    assert (mine / "index.html").read_text() == "<p>my page</p>\n"
    assert not (synced / "S01" / "T01" / "labels.parquet").exists()


def test_a_killed_label_qc_leaves_no_temporary_of_its_own_after_the_rerun(tmp_path: Path) -> None:
    synced, reports = tmp_path / "synced", tmp_path / "reports"
    for k, trial in enumerate(("T01", "T02", "T03")):
        build_synced_trial(synced, "S01", trial, FactorySpec(seed=5 + k))
    person = synced / "S01" / "T01" / ".my-corrections.tmp"  # a person's, in synced/
    person.write_text("draft\n")
    command = [sys.executable, "-m", "walkit_data.cli", "label-qc", str(synced)]
    process = subprocess.Popen(
        [*command, "--out", str(reports), "-j", "1", "--no-thumbnails", "-q"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    plots: list[Path] = []
    try:
        deadline = time.monotonic() + 120
        while not plots:  # a timeline PNG being drawn: its temporary is there meanwhile
            assert process.poll() is None and time.monotonic() < deadline
            plots = list((reports / "trials").glob(".S01_T0*.png.*.tmp"))
            time.sleep(0.005)
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait()
    assert any(p.exists() for p in plots)  # what the SIGKILL left
    summary = label_qc(synced, reports, jobs=1, thumbnails=False, show_progress=False)
    assert summary.failed == 0 and summary.trials == 3
    left = sorted(p.name for p in tmp_path.rglob("*.tmp"))
    assert left == [".my-corrections.tmp"] and person.read_text() == "draft\n"
