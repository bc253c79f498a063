"""import-elan on EAFs edited with the real pympi-ling: either edge of a boundary moves it, an
ambiguous edit is refused by name, export and import never refuse each other for edits that
review.json holds, and the author is a person."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import pytest
from pympi.Elan import Eaf
from typer.testing import CliRunner

from shared_acquisition import Acquisition
from walkit_data.cli import app
from walkit_data.formats.review import Correction, Review, read_review, save_review
from walkit_data.labelling.pipeline import label_qc
from walkit_data.review.elan import export_elan

Rows = list[tuple[int, int, str]]


def cli(*args: str, user: str = "carla") -> tuple[int, str]:
    env = {"COLUMNS": "300", "LOGNAME": user, "USER": user}
    result = CliRunner().invoke(app, list(args), env=env)
    return result.exit_code, result.output


def final_rows(eaf_path: Path) -> Rows:
    return sorted(Eaf(str(eaf_path)).get_annotation_data_for_tier("final"))


def edit(eaf_path: Path, change: Callable[[Rows], Rows], author: str | None = None) -> None:
    """Change the final tier's annotations as ELAN would save them."""
    eaf = Eaf(str(eaf_path))
    rows = change(final_rows(eaf_path))
    eaf.remove_all_annotations_from_tier("final")
    for begin, end, value in rows:
        eaf.add_annotation("final", begin, end, value)
    if author is not None:
        eaf.adocument["AUTHOR"] = author
    eaf_path.unlink()
    eaf.to_file(str(eaf_path))


def set_edge(rows: Rows, k: int, *, begin: int | None = None, end: int | None = None) -> Rows:
    out = list(rows)
    b, e, v = out[k]
    out[k] = (b if begin is None else begin, e if end is None else end, v)
    return out


def automatic(trial_dir: Path) -> pd.DataFrame:
    table = pd.read_parquet(trial_dir / "transitions.parquet")
    return table[table["stream"] == "final"].sort_values("index").reset_index(drop=True)


@pytest.fixture
def exported(one_trial_copy: Acquisition, tmp_path: Path) -> tuple[Path, Path, int]:
    synced = one_trial_copy.synced
    elan = tmp_path / "elan"
    assert export_elan(synced, elan, video=False).errors == []
    t0 = int(pd.read_parquet(synced / "S01" / "T01" / "frames.parquet")["t_ns"].min())
    return synced, elan, t0


@pytest.mark.parametrize(
    ("edge", "shift_ms"),
    [("end", 300), ("end", -300), ("begin", 250), ("begin", -250)],  # overlaps and gaps
)
def test_one_edge_of_a_boundary_moves_the_transition(
    exported: tuple[Path, Path, int], edge: str, shift_ms: int
) -> None:
    synced, elan, t0 = exported
    eaf = elan / "S01_T01.eaf"
    rows = final_rows(eaf)
    was = rows[1][1]  # transition 1: the end of annotation 2 (WALK), the begin of 3 (the turn)
    if edge == "end":
        edit(eaf, lambda r: set_edge(r, 1, end=was + shift_ms))
    else:
        edit(eaf, lambda r: set_edge(r, 2, begin=was + shift_ms))
    code, output = cli("review", "import-elan", str(elan), str(synced))
    assert code == 0, output
    assert output.splitlines()[0] == "import-elan: 1 trials read, 1 corrections saved, 0 failed"
    review = read_review(synced / "S01" / "T01")
    assert review is not None
    (correction,) = review.corrections
    assert (correction.index, correction.t_ns) == (1, t0 + (was + shift_ms) * 1_000_000)
    assert correction.previous_t_ns == int(automatic(synced / "S01" / "T01").loc[1, "t_ns"])
    assert correction.author == "carla"  # the user, not a tool
    # Imported again: nothing new.
    code, output = cli("review", "import-elan", str(elan), str(synced))
    assert code == 0 and "0 corrections saved" in output.splitlines()[0], output


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (
            lambda r: set_edge(set_edge(r, 1, end=r[1][1] + 200), 2, begin=r[1][1] + 400),
            r"transition 1: annotation 2 \(WALK, [\d.]+ s–[\d.]+ s\) ends at [\d.]+ s but "
            r"annotation 3 \(T[RL], [\d.]+ s–[\d.]+ s\) begins at [\d.]+ s "
            r"\(exported at [\d.]+ s\)",
        ),
        (lambda r: set_edge(r, 0, begin=500), r"annotation 1 \(STOP, 0.500 s–.*first frame"),
        (lambda r: set_edge(r, len(r) - 1, end=r[-1][1] - 400), r"no longer ends with the trial"),
        (
            lambda r: set_edge(r, 1, end=r[2][1] + 100),  # WALK's end past the turn's end
            r"transition 2 at [\d.]+ s .* is not after transition 1",
        ),
    ],
)
def test_an_edit_that_is_not_a_boundary_move_is_refused_by_name(
    exported: tuple[Path, Path, int], change: Callable[[Rows], Rows], reason: str
) -> None:
    synced, elan, _ = exported
    edit(elan / "S01_T01.eaf", change)
    code, output = cli("review", "import-elan", str(elan), str(synced))
    assert code == 1, output
    assert "1 failed" in output.splitlines()[0]
    (failure,) = [line for line in output.splitlines() if line.startswith("failed: S01/T01: ")]
    assert re.search(reason, failure), failure
    assert read_review(synced / "S01" / "T01") is None


def page_correction(review: Review | None, row: pd.Series, t_ns: int) -> Correction:
    """A correction as the page makes it: from where the last save left the transition."""
    index = int(row["index"])
    earlier = [c for c in (review.corrections if review else ()) if c.index == index]
    return Correction(
        index=index,
        from_label=int(row["from_label"]),
        to_label=int(row["to_label"]),
        t_ns=t_ns,
        previous_t_ns=earlier[-1].t_ns if earlier else int(row["t_ns"]),
        author="dana",
        at="2026-12-22T09:00:00+00:00",
        note="",
    )


def test_export_and_import_never_refuse_edits_review_json_holds(
    exported: tuple[Path, Path, int],
) -> None:
    synced, elan, t0 = exported
    trial = synced / "S01" / "T01"
    auto = automatic(trial)
    eaf = elan / "S01_T01.eaf"
    was = final_rows(eaf)[1][1]
    edit(eaf, lambda r: set_edge(set_edge(r, 1, end=was + 300), 2, begin=was + 300), "ana")
    assert cli("review", "import-elan", str(elan), str(synced))[0] == 0
    first = read_review(trial)
    assert first is not None and first.corrections[0].author == "ana"  # the EAF's, a person's

    # A page edit of the same transition, not yet applied by label-qc.
    moved = first.corrections[0].t_ns + 200_000_000
    second = save_review(
        trial,
        Review("pending", "", (*first.corrections, page_correction(first, auto.loc[1], moved)), 1),
        expected_version=1,
    )
    code, output = cli("export", "elan", str(synced), "--out", str(elan), "--no-video")
    assert code == 0, output  # not "import it first": the EAF's edit is in review.json
    # The new EAF shows the transition where the page put it.
    assert final_rows(eaf)[1][1] == round((moved - t0) / 1e6)
    code, output = cli("review", "import-elan", str(elan), str(synced))
    assert code == 0 and "0 corrections saved, 0 failed" in output, output

    # label-qc moves the transitions; importing again is still no change and no failure.
    label_qc(synced, synced.parent / "reports", jobs=1, thumbnails=False, show_progress=False)
    assert int(automatic(trial).loc[1, "t_ns"]) == moved
    code, output = cli("review", "import-elan", str(elan), str(synced))
    assert code == 0 and "0 corrections saved, 0 failed" in output, output
    assert read_review(trial) == second

    # Moved once more in the fresh EAF: the chain goes on from the page's time.
    now = final_rows(eaf)[1][1]
    edit(eaf, lambda r: set_edge(r, 2, begin=now - 100))
    code, output = cli("review", "import-elan", str(elan), str(synced), "--author", "eve")
    assert code == 0 and "1 corrections saved" in output, output
    third = read_review(trial)
    assert third is not None and third.corrections[:2] == second.corrections
    assert third.corrections[2].previous_t_ns == moved
    assert third.corrections[2].t_ns == t0 + (now - 100) * 1_000_000
    assert third.corrections[2].author == "eve"


def test_labels_redone_since_the_export_are_refused(exported: tuple[Path, Path, int]) -> None:
    synced, elan, _ = exported
    trial = synced / "S01" / "T01"
    table = pd.read_parquet(trial / "transitions.parquet")
    table.loc[(table["stream"] == "final") & (table["index"] == 2), "t_ns"] += 90_000_000
    table.to_parquet(trial / "transitions.parquet")
    code, output = cli("review", "import-elan", str(elan), str(synced))
    assert code == 1
    assert "final transition 2 moved from" in output and "export it again" in output
