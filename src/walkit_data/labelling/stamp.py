"""label-qc's stamp of what it wrote and checked: `synced/SXX/TYY/labels.json`.

Labels belong to their QC. When label-qc labels a trial it writes labels.parquet and
transitions.parquet, checks them, and then records in labels.json the sha256 of both files, of
the frames.parquet they label (and its row count), and of the review it applied: the
review.json's *label-relevant content*, its status and corrections (not its note, not its
modification time). Every reader of the labels (build-balanced, the exports) calls
`check_labels` first, so that

- a labels.parquet or transitions.parquet edited after label-qc is refused, naming the file,
  with "rerun label-qc";
- a frames.parquet whose length no longer matches the labels is named as such;
- a review.json whose status or corrections changed since label-qc applied them says "rerun
  label-qc", while `touch review.json` or a note-only save changes nothing.

label-qc removes the stamp before it relabels a trial and writes it last, so a trial whose
labelling failed or was killed half-way has labels without a stamp, never a stamp that vouches
for them.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

import pyarrow.parquet as pq  # type: ignore[import-untyped]

from walkit_data import __version__
from walkit_data.atomic import write_json
from walkit_data.contracts import (
    FRAMES_FILE,
    LABELS_FILE,
    LABELS_STAMP_FILE,
    REVIEW_FILE,
    SCHEMA_VERSION,
    TRANSITIONS_FILE,
)
from walkit_data.formats.review import Review, read_review
from walkit_data.labelling.files import LABEL_COMMAND
from walkit_data.sync.files import SyncedFileError, trial_name

RERUN: Final = f"rerun `{LABEL_COMMAND}`"
_CHUNK: Final = 1 << 20


class StaleLabelsError(SyncedFileError):
    """A trial's labels are not the ones label-qc wrote and checked (or no longer fit)."""


@dataclass(frozen=True)
class LabelsStamp:
    """labels.json: what label-qc wrote and checked for one trial (docs/contracts.md).

    Attributes:
        labels_sha256: sha256 of labels.parquet as label-qc wrote it.
        transitions_sha256: sha256 of transitions.parquet.
        frames_sha256: sha256 of the frames.parquet the labels are for.
        frames: its rows (= the rows of labels.parquet).
        review_sha256: `review_digest` of the review label-qc applied (None: no review.json).
        verdict: the trial's QC verdict (PASS, WARN, FAIL).
        version: the walkit-data that wrote it.
    """

    labels_sha256: str
    transitions_sha256: str
    frames_sha256: str
    frames: int
    review_sha256: str | None
    verdict: str
    version: str = __version__

    def to_json(self) -> dict[str, Any]:
        """The labels.json document."""
        return {"schema_version": SCHEMA_VERSION, "stage": "label-qc", **asdict(self)}

    @classmethod
    def from_json(cls, payload: object) -> LabelsStamp:
        """Parse labels.json.

        Raises:
            ValueError: not the document `to_json` writes.
        """
        if not isinstance(payload, dict) or payload.get("stage") != "label-qc":
            raise ValueError("not a label-qc stamp")
        try:
            review = payload["review_sha256"]
            stamp = cls(
                labels_sha256=str(payload["labels_sha256"]),
                transitions_sha256=str(payload["transitions_sha256"]),
                frames_sha256=str(payload["frames_sha256"]),
                frames=int(payload["frames"]),
                review_sha256=None if review is None else str(review),
                verdict=str(payload["verdict"]),
                version=str(payload.get("version", "")),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"missing or mistyped key {exc}") from None
        return stamp


def sha256_of(path: Path) -> str:
    """sha256 of a file's bytes, read in chunks."""
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        while chunk := handle.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def review_digest(review: Review | None) -> str | None:
    """sha256 of a review's label-relevant content: its status and its corrections, in order.

    The note, the save counter (`version`) and the file's bytes and time do not enter: a
    touch, a reformatting or a note-only save leave the digest as it was. None without review.
    """
    if review is None:
        return None
    content = {
        "status": review.status,
        "corrections": [asdict(correction) for correction in review.corrections],
    }
    text = json.dumps(content, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def stamp_path(trial_dir: Path) -> Path:
    """Where a trial's stamp lives."""
    return Path(trial_dir) / LABELS_STAMP_FILE


def remove_stamp(trial_dir: Path) -> None:
    """Withdraw a trial's stamp (label-qc, before it relabels the trial)."""
    stamp_path(trial_dir).unlink(missing_ok=True)


def write_stamp(trial_dir: Path, review: Review | None, verdict: str) -> LabelsStamp:
    """Stamp the labels label-qc just wrote and checked (after labels.parquet and
    transitions.parquet are in place)."""
    trial_dir = Path(trial_dir)
    stamp = LabelsStamp(
        labels_sha256=sha256_of(trial_dir / LABELS_FILE),
        transitions_sha256=sha256_of(trial_dir / TRANSITIONS_FILE),
        frames_sha256=sha256_of(trial_dir / FRAMES_FILE),
        frames=_rows(trial_dir / FRAMES_FILE),
        review_sha256=review_digest(review),
        verdict=verdict,
    )
    write_json(stamp_path(trial_dir), stamp.to_json())
    return stamp


def read_stamp(trial_dir: Path) -> LabelsStamp | None:
    """A trial's stamp, or None when label-qc left none.

    Raises:
        StaleLabelsError: labels.json is unreadable or not label-qc's.
    """
    path = stamp_path(trial_dir)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as exc:
        raise StaleLabelsError(
            f"unreadable label-qc stamp ({exc}): {RERUN}", path=path, trial=trial_name(path.parent)
        ) from exc
    try:
        return LabelsStamp.from_json(json.loads(text))
    except ValueError as exc:
        raise StaleLabelsError(
            f"not a label-qc stamp ({exc}): {RERUN}", path=path, trial=trial_name(path.parent)
        ) from exc


def check_labels(trial_dir: Path, *, review: bool = True) -> LabelsStamp:
    """Check that a trial's labels are the ones label-qc wrote and checked, and still fit.

    Args:
        trial_dir: the synced trial folder.
        review: also require review.json's status and corrections to be those label-qc applied
            (build-balanced, the exports); False for a reader that carries the review's own
            corrections itself.

    Returns:
        The stamp.

    Raises:
        SyncedFileError: labels.parquet or transitions.parquet is missing (naming label-qc).
        StaleLabelsError: no stamp; a table's length disagrees with frames.parquet; labels,
            transitions or frames changed since label-qc; or the review did (each names the
            file and says to rerun label-qc).
        ReviewError: review.json is malformed.
    """
    trial_dir = Path(trial_dir)
    name = trial_name(trial_dir)
    labels, transitions, frames = (
        trial_dir / LABELS_FILE,
        trial_dir / TRANSITIONS_FILE,
        trial_dir / FRAMES_FILE,
    )
    for path in (labels, transitions):
        if not path.is_file():
            raise SyncedFileError(f"missing (run `{LABEL_COMMAND}`)", path=path, trial=name)
    stamp = read_stamp(trial_dir)
    if stamp is None:
        raise StaleLabelsError(
            f"not checked by label-qc (no {LABELS_STAMP_FILE} beside it): {RERUN}",
            path=labels,
            trial=name,
        )
    frame_rows, label_rows = _rows(frames), _rows(labels)
    if frame_rows != label_rows:
        # Name the table that moved away from what label-qc saw.
        if frame_rows != stamp.frames:
            reason = (
                f"{frame_rows} rows, but label-qc labelled {stamp.frames} camera frames "
                f"({LABELS_FILE} has {label_rows} rows)"
            )
        else:
            reason = f"{label_rows} rows for the {frame_rows} camera frames of {FRAMES_FILE}"
        raise StaleLabelsError(
            f"{reason}: the tables' lengths disagree; {RERUN}",
            path=frames if frame_rows != stamp.frames else labels,
            trial=name,
        )
    for path, expected, what in (
        (labels, stamp.labels_sha256, "changed after label-qc checked it"),
        (transitions, stamp.transitions_sha256, "changed after label-qc checked it"),
        (frames, stamp.frames_sha256, "changed after label-qc labelled it"),
    ):
        if sha256_of(path) != expected:
            raise StaleLabelsError(
                f"{what} (its sha256 differs from {LABELS_STAMP_FILE}): {RERUN}",
                path=path,
                trial=name,
            )
    if review and review_digest(read_review(trial_dir)) != stamp.review_sha256:
        raise StaleLabelsError(
            f"status or corrections changed since label-qc applied them: {RERUN}",
            path=trial_dir / REVIEW_FILE,
            trial=name,
        )
    return stamp


def _rows(path: Path) -> int:
    """Rows of a Parquet file, from its footer.

    Raises:
        SyncedFileError: missing or unreadable.
    """
    try:
        return int(pq.ParquetFile(path).metadata.num_rows)
    except FileNotFoundError as exc:
        raise SyncedFileError("missing (run `walkit-data sync`)", path=path,
                              trial=trial_name(path.parent)) from exc  # fmt: skip
    except (OSError, ValueError) as exc:
        raise SyncedFileError(
            f"unreadable Parquet: {exc}", path=path, trial=trial_name(path.parent)
        ) from exc
