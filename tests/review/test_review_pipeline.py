"""The review round trip on simulated trials: export to ELAN, move a boundary with pympi, import,
rerun label-qc and build-balanced: the correction is in review.json, the labels follow, and only
that trial's dataset files change."""

from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pandas as pd
import pytest
from pympi.Elan import Eaf
from typer.testing import CliRunner

from shared_acquisition import Acquisition
from walkit_data.cli import app
from walkit_data.dataset.build import build_balanced
from walkit_data.dataset.errors import TrialsFailedError
from walkit_data.dataset.loaders import read_frames
from walkit_data.dataset.options import BuildOptions
from walkit_data.formats.review import read_review
from walkit_data.labelling.pipeline import label_qc

pytestmark = pytest.mark.slow

SHIFT_MS = 500
ONE_SUBJECT = BuildOptions(test_subjects=(), val_subjects=())  # S01 trains; no other split
GLOBAL_FILES = (
    "README.md",
    "meta/info.json",
    "meta/sequences.parquet",
    "meta/counts.png",
)


def _global(name: str) -> bool:
    """A dataset file every trial contributes to: the split shards of data/ and the metadata."""
    return name in GLOBAL_FILES or name.startswith("data/")


@pytest.fixture(scope="module")
def labelled(tiny_labelled: Acquisition, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A writable copy of the shared tiny acquisition: raw/, synced/ labelled, reports/."""
    return tiny_labelled.copy(tmp_path_factory.mktemp("review")).root


def _cli(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, list(args), env={"COLUMNS": "300"})
    return result.exit_code, result.output


def _manifest(dataset: Path) -> dict[str, object]:
    return dict(json.loads((dataset / "manifest.json").read_text())["files"])


def _final(trial_dir: Path) -> pd.DataFrame:
    transitions = pd.read_parquet(trial_dir / "transitions.parquet")
    return transitions[transitions["stream"] == "final"].reset_index(drop=True)


def test_elan_edit_becomes_a_correction_that_changes_that_trial_only(labelled: Path) -> None:
    root = labelled
    synced, elan, dataset = root / "synced", root / "elan", root / "dataset"
    build_balanced(synced, dataset, options=ONE_SUBJECT, jobs=2, show_progress=False)
    before = _manifest(dataset)

    code, output = _cli("export", "elan", str(synced), "--out", str(elan))
    assert code == 0, output
    assert output.splitlines()[0] == f"export elan: 2 trials written to {elan}, 0 failed"

    # The video starts at the first camera frame, every frame at its synced time.
    trial = synced / "S01" / "T02"  # the right turn (T01 turns left): its boundaries are edited
    frames = pd.read_parquet(trial / "frames.parquet")
    t = (frames["t_ns"] - frames["t_ns"].min()).to_numpy() / 1e9
    with av.open(str(elan / "S01_T02.mp4")) as container:
        shown = np.array([f.time for f in container.decode(container.streams.video[0])])
    assert len(shown) == len(frames) and np.abs(shown - t).max() < 1e-4
    eaf = Eaf(str(elan / "S01_T02.eaf"))
    assert set(eaf.get_tier_names()) == {"JOY", "VEL", "Xsens", "final"}
    (media,) = eaf.get_linked_files()
    assert media["RELATIVE_MEDIA_URL"] == "./S01_T02.mp4" and media["TIME_ORIGIN"] == "0"
    final_tier = sorted(eaf.get_annotation_data_for_tier("final"))
    assert [v for _, _, v in final_tier] == ["STOP", "WALK", "TR", "WALK", "STOP"]

    # A person moves the turn start (WALK | TR) later, as ELAN does: both sides of the boundary.
    t0 = int(frames["t_ns"].min())
    old_ms = final_tier[2][0]
    new_ms = old_ms + SHIFT_MS
    moved = Eaf(str(elan / "S01_T02.eaf"))
    moved.remove_all_annotations_from_tier("final")
    for k, (begin, end, value) in enumerate(final_tier):
        begin = new_ms if k == 2 else begin
        end = new_ms if k == 1 else end
        moved.add_annotation("final", begin, end, value)
    moved.adocument["AUTHOR"] = "ana"
    (elan / "S01_T02.eaf").unlink()
    moved.to_file(str(elan / "S01_T02.eaf"))

    # Exporting again before the import would lose the person's edit: refused for that trial.
    edited = (elan / "S01_T02.eaf").read_bytes()
    code, output = _cli("export", "elan", str(synced), "--out", str(elan), "--no-video")
    assert code == 1
    assert (
        f"failed: S01/T02: {elan / 'S01_T02.eaf'}: transition(s) 1 moved in this file and not "
        "imported: import it first"
    ) in output
    assert (elan / "S01_T02.eaf").read_bytes() == edited

    code, output = _cli("review", "import-elan", str(elan), str(synced))
    assert code == 0, output
    assert output.splitlines()[0] == "import-elan: 2 trials read, 1 corrections saved, 0 failed"
    review = read_review(trial)
    assert review is not None and review.version == 1 and review.status == "pending"
    (correction,) = review.corrections
    old_final = _final(trial)
    assert (correction.index, correction.from_label, correction.to_label) == (1, 1, 2)
    assert correction.t_ns == t0 + new_ms * 1_000_000
    assert correction.previous_t_ns == int(old_final.loc[1, "t_ns"])
    assert correction.author == "ana"
    assert read_review(synced / "S01" / "T01") is None
    # Importing the same files again adds nothing.
    code, output = _cli("review", "import-elan", str(elan), str(synced))
    assert code == 0 and "0 corrections saved" in output.splitlines()[0]
    assert read_review(trial) == review

    # Built before label-qc applies it: refused for that trial, with the command to run, and
    # the dataset left as it was.
    with pytest.raises(
        TrialsFailedError, match=r"review\.json: status or corrections changed since label-qc"
    ):
        build_balanced(synced, dataset, options=ONE_SUBJECT, jobs=2, show_progress=False)
    assert _manifest(dataset) == before
    labels_before = pd.read_parquet(trial / "labels.parquet")
    # With the options the acquisition was labelled with (label-qc's defaults): T01 is reused.
    summary = label_qc(synced, root / "reports", show_progress=False)
    assert summary.reused == 1
    assert _final(trial).loc[1, "origin"] == "manual"
    labels_after = pd.read_parquet(trial / "labels.parquet")
    lt = labels_after["t_ns"].to_numpy(np.int64)
    between = (lt >= int(old_final.loc[1, "t_ns"])) & (lt < correction.t_ns)
    assert between.sum() >= 10
    assert (labels_before.loc[between, "label"] == 2).all()
    assert (labels_after.loc[between, "label"] == 1).all()

    build = build_balanced(synced, dataset, options=ONE_SUBJECT, jobs=2, show_progress=False)
    after = _manifest(dataset)
    assert build.trials_reused == 1 and build.trials_written == 1
    others = {
        name: entry
        for name, entry in before.items()
        if not _global(name) and "S01/T02" not in name and "S01_T02" not in name
    }
    assert others, "T01 contributes files"
    assert {name: after.get(name) for name in others} == others  # T01 untouched
    changed = {name for name in set(before) | set(after) if before.get(name) != after.get(name)}
    changed = {name for name in changed if not _global(name)}
    assert changed and all("S01/T02" in name or "S01_T02" in name for name in changed)
    frames_out = read_frames(dataset)
    t02 = frames_out[(frames_out["trial"] == "T02")]
    truth_label = labels_after.set_index("frame_index")["label"]
    assert (t02["label"].to_numpy() == truth_label.loc[t02["frame_index"]].to_numpy()).all()
