"""Issue 25: a folder of the wrong stage is told apart up front (stage_inputs.require_input).

Each stage given another stage's folder (the shared tiny acquisition: raw/ by simulate, synced/
by sync, reports/ by label-qc; here elan/ by export elan, dataset/ claimed by build-balanced)
exits 2 with one line naming what the folder is and the command that makes the right one, and
writes nothing: its output folder is not created.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest

from shared_acquisition import Acquisition
from walkit_data.cli import main
from walkit_data.ownership import MARKER_FILE, Stage, own_output
from walkit_data.review.elan import export_elan
from walkit_data.stage_inputs import FolderKind, identify


@pytest.fixture(scope="module")
def stages(tiny_labelled: Acquisition, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """raw/, synced/, reports/, elan/ and dataset/ of the tiny acquisition, each by its stage
    (raw/, synced/ and reports/ copied from the shared tiny_labelled)."""
    root = tiny_labelled.copy(tmp_path_factory.mktemp("stage_inputs")).root
    export_elan(root / "synced", root / "elan", video=False)
    # build-balanced's claim writes the marker the check reads (no need to build the dataset).
    with own_output(root / "dataset", Stage.BUILD_BALANCED, inputs=[root / "synced"]) as claim:
        (claim.out / "meta").mkdir()
        (claim.out / "meta" / "info.json").write_text("{}")
    return root


def _run(
    argv: list[str], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> tuple[int, str]:
    monkeypatch.setattr(sys, "argv", ["walkit-data", *argv])
    with pytest.raises(SystemExit) as exit_info:
        main()
    captured = capsys.readouterr()
    code = exit_info.value.code
    assert isinstance(code, int)
    return code, " ".join((captured.err + captured.out).split())


# (command line, the line it must print after "error: "); {root} is the module's folder, {out}
# the output folder that must not be created.
WRONG_STAGE = [
    (["label-qc", "{root}/raw", "--out", "{out}"],
     "{root}/raw/ is a raw acquisition (simulate); label-qc reads a synced folder: "
     "run `walkit-data sync {root}/raw/ --out {root}/synced/` first"),
    (["export", "mcap", "{root}/raw", "--out", "{out}"],
     "{root}/raw/ is a raw acquisition (simulate); export mcap reads a synced folder: "
     "run `walkit-data sync {root}/raw/ --out {root}/synced/` first"),
    (["export", "lerobot", "{root}/raw", "--out", "{out}"],
     "{root}/raw/ is a raw acquisition (simulate); export lerobot reads a synced folder: "
     "run `walkit-data sync {root}/raw/ --out {root}/synced/` first"),
    (["export", "elan", "{root}/raw", "--out", "{out}"],
     "{root}/raw/ is a raw acquisition (simulate); export elan reads a synced folder: "
     "run `walkit-data sync {root}/raw/ --out {root}/synced/` first"),
    (["build-balanced", "{root}/raw", "--out", "{out}"],
     "{root}/raw/ is a raw acquisition (simulate); build-balanced reads a synced folder: "
     "run `walkit-data sync {root}/raw/ --out {root}/synced/` first"),
    (["sync", "{root}/synced", "--out", "{out}"],
     "{root}/synced/ is a synced folder (sync); sync reads a raw acquisition: "
     "pass {root}/raw/ (the raw acquisition it was made from)"),
    (["sync", "{root}/reports", "--out", "{out}"],
     "{root}/reports/ is a QC report folder (label-qc); sync reads a raw acquisition: "
     "pass {root}/raw/ (the raw acquisition it was made from)"),
    (["label-qc", "{root}/reports", "--out", "{out}"],
     "{root}/reports/ is a QC report folder (label-qc); label-qc reads a synced folder: "
     "pass {root}/synced/ (the synced folder it was made from)"),
    (["build-balanced", "{root}/dataset", "--out", "{out}"],
     "{root}/dataset/ is a balanced dataset (build-balanced); build-balanced reads a synced "
     "folder: pass {root}/synced/ (the synced folder it was made from)"),
    (["export", "mcap", "{root}/elan", "--out", "{out}"],
     "{root}/elan/ is an ELAN export (export elan); export mcap reads a synced folder: "
     "pass {root}/synced/ (the synced folder it was made from)"),
    (["decoder", "train", "{root}/synced", "--out", "{out}"],
     "{root}/synced/ is a synced folder (sync); decoder train reads a balanced dataset: "
     "run `walkit-data build-balanced {root}/synced/ --out {root}/dataset/` first"),
    (["decoder", "evaluate", "{root}/raw", "--out", "{out}"],
     "{root}/raw/ is a raw acquisition (simulate); decoder evaluate reads a balanced dataset: "
     "run `walkit-data sync {root}/raw/ --out {root}/synced/`, then "
     "`walkit-data build-balanced {root}/synced/ --out {root}/dataset/` first"),
    (["dataset", "verify", "{root}/reports"],
     "{root}/reports/ is a QC report folder (label-qc); dataset verify reads a balanced "
     "dataset: run `walkit-data build-balanced {root}/synced/ --out {root}/dataset/` first"),
    (["review", "import-elan", "{root}/synced", "{root}/synced"],
     "{root}/synced/ is a synced folder (sync); review import-elan reads an ELAN export: "
     "run `walkit-data export elan {root}/synced/ --out {root}/elan/` first"),
    (["review", "{root}/raw"],
     "{root}/raw/ is a raw acquisition (simulate); review reads a synced folder: "
     "run `walkit-data sync {root}/raw/ --out {root}/synced/` first"),
    (["review", "{root}/synced", "--reports", "{root}/raw"],
     "{root}/raw/ is a raw acquisition (simulate); review --reports reads a QC report folder: "
     "run `walkit-data sync {root}/raw/ --out {root}/synced/`, then "
     "`walkit-data label-qc {root}/synced/ --out {root}/reports/` first"),
    (["label-qc", "{root}/synced/S01/T01", "--out", "{out}"],
     "{root}/synced/S01/T01/ lies inside {root}/synced/, a synced folder (sync); label-qc "
     "reads the whole folder: pass {root}/synced/"),
    (["export", "mcap", "{root}/synced", "--reports", "{root}/synced", "--out", "{out}"],
     "{root}/synced/ is a synced folder (sync); export mcap --reports reads a QC report "
     "folder: run `walkit-data label-qc {root}/synced/ --out {root}/reports/` first"),
]  # fmt: skip


@pytest.mark.parametrize(("argv", "says"), WRONG_STAGE, ids=lambda v: "-".join(v[:3]))
def test_a_folder_of_the_wrong_stage_is_refused_up_front(
    argv: list[str],
    says: str,
    stages: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "out"
    before = sorted(p.relative_to(stages) for p in stages.rglob("*"))
    argv = [arg.format(root=stages, out=out) for arg in argv]
    code, printed = _run(argv, monkeypatch, capsys)
    assert code == 2
    assert printed == f"error: {says.format(root=stages)}"
    assert not out.exists()  # nothing written, not even the output folder
    assert sorted(p.relative_to(stages) for p in stages.rglob("*")) == before


def test_a_folder_holding_nothing_of_the_kind_is_one_line_for_every_stage(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    empty = tmp_path / "empty"
    (empty / "notes").mkdir(parents=True)
    for argv, says in (
        (["label-qc", str(empty)], "holds no synced trial"),
        (["build-balanced", str(empty)], "holds no synced trial"),
        (["export", "lerobot", str(empty)], "holds no synced trial"),
        (["export", "mcap", str(empty)], "holds no synced trial"),
        (["export", "elan", str(empty)], "holds no synced trial"),
        (["decoder", "online", str(empty)], "holds no dataset"),
        (["dataset", "verify", str(empty)], "holds no dataset"),
    ):
        monkeypatch.chdir(tmp_path)  # the default output folders land here, and must not
        code, printed = _run(argv, monkeypatch, capsys)
        assert code == 2, argv
        assert printed.startswith(f"error: {empty}/ {says}"), printed
        assert sorted(p.name for p in tmp_path.iterdir()) == ["empty"]


def test_folders_are_told_by_their_index_files_without_a_marker(
    stages: Path, tmp_path: Path
) -> None:
    for name in ("raw", "synced", "reports"):
        shutil.copytree(stages / name, tmp_path / name)
        (tmp_path / name / MARKER_FILE).unlink()
    told = {name: identify(tmp_path / name) for name in ("raw", "synced", "reports")}
    assert {name: (t.kind if t else None) for name, t in told.items()} == {
        "raw": FolderKind.RAW,
        "synced": FolderKind.SYNCED,
        "reports": FolderKind.REPORTS,
    }
    assert told["synced"] is not None and told["synced"].told_by == "index.parquet"
    (tmp_path / "synced" / "index.parquet").unlink()  # an old synced/ without an index
    found = identify(tmp_path / "synced")
    assert found is not None and found.kind is FolderKind.SYNCED
    assert found.told_by == "S01/T01/sync.json"


def test_a_lab_folder_without_index_files_is_left_to_sync(tmp_path: Path) -> None:
    from walkit_data.stage_inputs import require_input

    lab = tmp_path / "lab"
    (lab / "Participant_1" / "Trial_1").mkdir(parents=True)
    (lab / "Participant_1" / "Trial_1" / "sync_1_2.stamp").write_text("")
    require_input(lab, FolderKind.RAW, stage="sync")  # sync reads a lab's layout itself
