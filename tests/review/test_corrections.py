"""The review.json contract: strict shape, stale versions refused, atomic writes."""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import time
from pathlib import Path
from typing import Any

import pytest

from walkit_data.errors import WalkitError
from walkit_data.formats.review import (
    REVIEW_FILE,
    Correction,
    HistoryRewriteError,
    Review,
    ReviewError,
    StaleReviewError,
    parse_review,
    read_review,
    review_payload,
    save_review,
    unchained,
)

CORRECTION = Correction(
    index=1,
    from_label=1,
    to_label=2,
    t_ns=5_000_000_000,
    previous_t_ns=4_800_000_000,
    author="ana",
    at="2026-12-18T12:00:00+00:00",
    note="turn starts later",
)
REVIEW = Review(status="accepted", note="", corrections=(CORRECTION,), version=0)


def _payload(**changes: Any) -> dict[str, Any]:
    payload = review_payload(REVIEW)
    payload.update(changes)
    return payload


def test_round_trip(tmp_path: Path) -> None:
    assert read_review(tmp_path) is None
    saved = save_review(tmp_path, REVIEW, expected_version=0)
    assert saved.version == 1
    assert read_review(tmp_path) == saved
    on_disk = json.loads((tmp_path / REVIEW_FILE).read_text())
    assert on_disk["schema_version"] == 1
    assert on_disk["corrections"][0]["t_ns"] == 5_000_000_000


@pytest.mark.parametrize(
    ("payload", "field"),
    [
        ([], "must be a JSON object"),
        (_payload(schema_version=2), "schema_version 2"),
        (_payload(status="done"), "status must be one of"),
        (_payload(version="1"), "version must be an integer"),
        (_payload(version=True), "version must be an integer"),
        (_payload(extra=1), "unknown field extra"),
        ({k: v for k, v in _payload().items() if k != "note"}, "missing field note"),
        (_payload(corrections={}), "corrections must be a list"),
        (
            _payload(corrections=[{**review_payload(REVIEW)["corrections"][0], "t_ns": 1.5}]),
            "corrections[0].t_ns must be an integer",
        ),
        (
            _payload(corrections=[{**review_payload(REVIEW)["corrections"][0], "to_label": 7}]),
            "corrections[0].to_label 7 is not a class id",
        ),
        (
            _payload(corrections=[{**review_payload(REVIEW)["corrections"][0], "at": "noon"}]),
            "corrections[0].at 'noon' is not an ISO-8601 time",
        ),
        (
            _payload(
                corrections=[
                    {
                        k: v
                        for k, v in review_payload(REVIEW)["corrections"][0].items()
                        if k != "author"
                    }
                ]
            ),
            "missing field corrections[0].author",
        ),
    ],
)
def test_bad_shapes_name_source_and_field(payload: object, field: str) -> None:
    with pytest.raises(ReviewError) as caught:
        parse_review(payload, source="request body")
    assert isinstance(caught.value, WalkitError)
    assert field in str(caught.value)
    assert str(caught.value).startswith("request body: ")


def test_read_names_the_file(tmp_path: Path) -> None:
    (tmp_path / REVIEW_FILE).write_text("{not json")
    with pytest.raises(ReviewError, match=f"{REVIEW_FILE}: not JSON"):
        read_review(tmp_path)


def test_stale_version_refused(tmp_path: Path) -> None:
    first = save_review(tmp_path, REVIEW, expected_version=0)
    second = save_review(tmp_path, REVIEW, expected_version=first.version)
    assert second.version == 2
    # A second tab still at version 1 saves: refused, the file keeps version 2.
    rejected = Review(status="rejected", note="tab 2", corrections=(), version=1)
    with pytest.raises(StaleReviewError, match="at version 2, this change was made from version 1"):
        save_review(tmp_path, rejected, expected_version=1)
    assert read_review(tmp_path) == second


def test_new_file_expects_version_zero(tmp_path: Path) -> None:
    with pytest.raises(StaleReviewError, match="at version 0"):
        save_review(tmp_path, REVIEW, expected_version=3)
    assert not (tmp_path / REVIEW_FILE).exists()


def test_invalid_review_not_written(tmp_path: Path) -> None:
    save_review(tmp_path, REVIEW, expected_version=0)
    bad = Review(
        status="accepted",
        note="",
        corrections=(Correction(-1, 1, 2, 0, 0, "a", "2026-01-01T00:00:00", ""),),
        version=1,
    )
    with pytest.raises(ReviewError, match="index must be >= 0"):
        save_review(tmp_path, bad, expected_version=1)
    assert read_review(tmp_path) is not None
    assert read_review(tmp_path).version == 1  # type: ignore[union-attr]


def _save_slowly(trial_dir: str) -> None:
    # Stall inside the write, after the temporary file is opened: a kill there is a crash
    # mid-write.
    import walkit_data.atomic as atomic

    real = Path.write_bytes

    def slow_write(self: Path, data: bytes) -> int:
        written = real(self, data[: len(data) // 2])
        Path(trial_dir, "writing").touch()
        time.sleep(60)
        return written

    atomic.Path.write_bytes = slow_write  # type: ignore[method-assign]
    save_review(Path(trial_dir), Review("rejected", "new", (CORRECTION,), 0), expected_version=1)


def test_crash_mid_write_leaves_old_file(tmp_path: Path) -> None:
    old = save_review(tmp_path, REVIEW, expected_version=0)
    before = (tmp_path / REVIEW_FILE).read_bytes()
    process = multiprocessing.get_context("spawn").Process(
        target=_save_slowly, args=(str(tmp_path),)
    )
    process.start()
    deadline = time.monotonic() + 30
    while not (tmp_path / "writing").exists():
        assert time.monotonic() < deadline, "the writer never reached the write"
        time.sleep(0.05)
    assert process.pid is not None
    os.kill(process.pid, signal.SIGKILL)
    process.join()
    assert (tmp_path / REVIEW_FILE).read_bytes() == before
    assert read_review(tmp_path) == old
    # The lock died with the process: the next save goes through.
    assert save_review(tmp_path, REVIEW, expected_version=1).version == 2


def test_history_is_appended_never_rewritten(tmp_path: Path) -> None:
    save_review(tmp_path, REVIEW, expected_version=0)
    before = (tmp_path / REVIEW_FILE).read_bytes()
    later = Correction(1, 1, 2, 5_100_000_000, 5_000_000_000, "ben", "2026-12-19T09:00:00", "")
    changed = Correction(1, 1, 2, 5_000_000_000, 4_800_000_000, "ana", CORRECTION.at, "edited")
    for corrections, reason in (
        ((), "holds 1 corrections, this save only 0"),
        ((later,), "corrections\\[0\\] differs from the one saved"),
        ((changed, later), "corrections\\[0\\] differs from the one saved"),
    ):
        with pytest.raises(HistoryRewriteError, match=reason):
            save_review(tmp_path, Review("accepted", "", corrections, 1), expected_version=1)
        assert (tmp_path / REVIEW_FILE).read_bytes() == before
    # Appending keeps both, in order: the later one is where the transition is now.
    saved = save_review(
        tmp_path, Review("accepted", "", (CORRECTION, later), 1), expected_version=1
    )
    assert read_review(tmp_path) == saved and saved.corrections == (CORRECTION, later)


def test_a_chain_links_each_correction_to_the_time_before_it() -> None:
    second = Correction(1, 1, 2, 5_100_000_000, 5_000_000_000, "ben", CORRECTION.at, "")
    third = Correction(1, 1, 2, 5_050_000_000, 5_100_000_000, "ana", CORRECTION.at, "")
    automatic = {1: CORRECTION.previous_t_ns}
    assert unchained((), (CORRECTION, second, third), automatic) is None
    assert unchained((CORRECTION,), (second, third), automatic) is None
    # The page's old way: every correction from the automatic time.
    from_automatic = Correction(1, 1, 2, 5_100_000_000, 4_800_000_000, "ben", CORRECTION.at, "")
    broken = unchained((CORRECTION,), (from_automatic,), automatic)
    assert broken is not None and "corrections[1].previous_t_ns 4800000000" in broken
    assert "(5000000000)" in broken
    first_elsewhere = Correction(1, 1, 2, 5_100_000_000, 4_700_000_000, "ben", CORRECTION.at, "")
    assert unchained((), (first_elsewhere,), automatic) is not None
