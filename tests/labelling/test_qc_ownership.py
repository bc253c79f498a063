"""label-qc writes labels into synced/: it waits for nobody and never shares it with a writer."""

from __future__ import annotations

import subprocess
import sys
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
