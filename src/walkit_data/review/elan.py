"""ELAN round trip: export a synced trial as an EAF (tiers JOY, VEL, Xsens, final) with its camera
as a linked MP4, and turn edits of the final tier's boundaries back into review.json corrections.

ELAN time 0 is the trial's first camera frame: the MP4 starts there (presentation times are the
frames' synced times) and the EAF links it with time origin 0. Beside each EAF the export keeps a
record (`SXX_TYY.json`) of the final transitions it wrote; the import compares the boundaries
with that record, so only what a person moved becomes a correction, and it refuses a trial whose
labels changed since the export for another reason than review.json's own corrections.

A boundary of the final tier is two edges in ELAN: the end of one annotation and the begin of
the next. Moving either (a gap or an overlap, which ELAN allows) or both together moves the
transition; moving both to different times, or an outer edge of the tier, is refused with the
annotation and its times. Corrections are appended to review.json's history, each
`previous_t_ns` the transition's time just before it (the last correction's, page or ELAN).
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np
import pandas as pd

from walkit_data.atomic import atomic_path, write_json
from walkit_data.contracts import (
    CLASS_NAMES,
    LABELS_FILE,
    NO_LABEL,
    NS_PER_MS,
    SCHEMA_VERSION,
    TRANSITIONS_FILE,
)
from walkit_data.errors import WalkitError
from walkit_data.extras import require
from walkit_data.formats.review import (
    Correction,
    Review,
    latest_times,
    now_iso,
    read_review,
    save_review,
    user_name,
)
from walkit_data.labelling.files import read_labels, read_transitions
from walkit_data.labelling.stamp import check_labels
from walkit_data.sync.files import SyncedFileError, read_frames

if TYPE_CHECKING:
    from pympi.Elan import Eaf

FINAL_TIER: Final = "final"
# tier -> labels.parquet column
TIERS: Final[dict[str, str]] = {
    "JOY": "label_joy",
    "VEL": "label_vel",
    "Xsens": "label_xsens",
    FINAL_TIER: "label",
}
RECORD_KIND: Final = "walkit-data elan export"
EXPORT_AUTHOR: Final = ""  # the EAF's AUTHOR: a person may set theirs in ELAN
TOOL_AUTHORS: Final = frozenset({"walkit-data", "pympi"})  # written by tools, not by a person
VIDEO_TIME_BASE: Final = Fraction(1, 90_000)  # the MPEG clock: exact to 11 us
VIDEO_CODECS: Final = ("libx264", "h264", "mpeg4")  # the first one PyAV's FFmpeg has


class ElanError(WalkitError):
    """An ELAN file that cannot be written or read back as corrections."""


# How ELAN's commands say a package of the review extra is missing (`extras.require`).
ELAN_MISSING_LINE: Final = "ELAN needs the review extra: {install} ({error})"
REVIEW_EXTRA: Final = "review"


@dataclass(frozen=True)
class ExportedTrial:
    """One trial written by `export_trial`."""

    name: str  # SXX/TYY
    eaf: Path
    video: Path | None
    frames: int  # camera frames in the video
    annotations: int


@dataclass(frozen=True)
class ImportedTrial:
    """What `import_trial` found in one EAF."""

    name: str
    corrections: list[Correction]
    version: int | None  # review.json version written, None when nothing moved


def stem(subject: str, trial: str) -> str:
    """The file name stem of a trial in the ELAN folder: S01_T03."""
    return f"{subject}_{trial}"


def _runs(t_ms: list[int], end_ms: int, labels: np.ndarray) -> Iterator[tuple[int, int, int]]:
    """(begin ms, end ms, label) of each run of one label; unlabelled runs left out."""
    start = 0
    for i in range(1, len(labels) + 1):
        if i == len(labels) or labels[i] != labels[start]:
            stop = t_ms[i] if i < len(labels) else end_ms
            if int(labels[start]) != NO_LABEL and stop > t_ms[start]:
                yield t_ms[start], stop, int(labels[start])
            start = i


def _final_transitions(trial_dir: Path) -> pd.DataFrame:
    transitions = read_transitions(trial_dir, ("stream", "index"))
    final = transitions[transitions["stream"] == "final"].sort_values("index")
    return final.reset_index(drop=True)


def _as_reviewed(
    final: pd.DataFrame, review: Review | None, span: tuple[int, int] | None
) -> pd.DataFrame:
    """The final transitions where review.json's last corrections put them, so an export after
    a page edit shows it before label-qc applies it. Where they would not fit (other classes,
    out of order, outside the frames: label-qc would not apply them either) the labels' own
    times are kept, all of them."""
    if review is None or not review.corrections or not len(final):
        return final
    latest = {c.index: c for c in review.corrections}
    times: list[int] = []
    for _, row in final.iterrows():
        c = latest.get(int(row["index"]))
        fits = c is not None and (c.from_label, c.to_label) == (
            int(row["from_label"]),
            int(row["to_label"]),
        )
        times.append(c.t_ns if c is not None and fits else int(row["t_ns"]))
    inside = span is None or all(span[0] <= x <= span[1] for x in times)
    if not inside or any(b <= a for a, b in itertools.pairwise(times)):
        return final
    out = final.copy()
    out["t_ns"] = np.array(times, dtype=np.int64)
    return out


def export_trial(
    trial_dir: Path, out: Path, *, video: bool = True, overwrite_edits: bool = False
) -> ExportedTrial:
    """Write SXX_TYY.eaf, SXX_TYY.mp4 and the export record SXX_TYY.json into `out`.

    Args:
        trial_dir: a labelled synced trial (labels.parquet and transitions.parquet).
        out: the ELAN folder.
        video: encode the camera (the EAF links no media without it).
        overwrite_edits: replace an EAF whose edits review.json does not hold yet.

    Raises:
        ElanError: the trial has no labels (run label-qc), or the EAF there holds edits not
            yet imported (a person's work: never overwritten silently).
        MissingExtraError: the review extra is missing.
        SyncError, FrameDecodeError: a camera frame cannot be read.
    """
    pympi_elan = require("pympi.Elan", REVIEW_EXTRA, line=ELAN_MISSING_LINE)
    subject, trial = trial_dir.parent.name, trial_dir.name
    name = f"{subject}/{trial}"
    for file in (LABELS_FILE, TRANSITIONS_FILE):
        if not (trial_dir / file).is_file():
            raise ElanError(
                f"{file} missing: run `walkit-data label-qc` first", path=trial_dir, trial=name
            )
    try:
        # The labels label-qc wrote and checked; the review's own corrections are carried by
        # review.json and the export record, so a review since label-qc does not block.
        check_labels(trial_dir, review=False)
        frames = read_frames(trial_dir, ("frame_index", "t_ns"))
        labels = read_labels(trial_dir, ("t_ns", "label")).sort_values("t_ns", kind="stable")
        final = _final_transitions(trial_dir)
    except SyncedFileError as exc:
        raise ElanError(exc.reason, path=exc.path, trial=name) from exc
    t0 = int(frames["t_ns"].min())
    t = labels["t_ns"].to_numpy(np.int64)
    final = _as_reviewed(
        final, read_review(trial_dir), (int(t.min()), int(t.max())) if len(t) else None
    )
    t_ms = [round((int(x) - t0) / NS_PER_MS) for x in t]
    period_ms = round(float(np.median(np.diff(t))) / NS_PER_MS) if len(t) > 1 else 33
    end_ms = t_ms[-1] + period_ms

    eaf = pympi_elan.Eaf(author=EXPORT_AUTHOR)
    eaf.remove_tier("default")
    count = 0
    for tier, column in TIERS.items():
        eaf.add_tier(tier)
        if tier == FINAL_TIER:
            # At the transitions' own times (not the frames'): the boundaries are what is edited.
            rows = _final_segments(final, t0, end_ms)
        else:
            rows = list(_runs(t_ms, end_ms, labels[column].to_numpy(np.int64)))
        for begin, end, label in rows:
            eaf.add_annotation(tier, begin, end, CLASS_NAMES[label])
            count += 1
    base = stem(subject, trial)
    if not overwrite_edits:
        _refuse_unimported_edits(out / f"{base}.eaf", trial_dir)
    out.mkdir(parents=True, exist_ok=True)
    video_path: Path | None = None
    written = 0
    if video:
        video_path = out / f"{base}.mp4"
        written = write_video(trial_dir, frames, t0, video_path)
        # ELAN resolves the relative URL against the EAF's folder; time origin 0: the first frame.
        eaf.add_linked_file(
            video_path.resolve().as_uri(),
            relpath=f"./{video_path.name}",
            mimetype="video/mp4",
            time_origin=0,
        )
    eaf_path = out / f"{base}.eaf"
    with atomic_path(eaf_path) as tmp:
        tmp.unlink()  # pympi keeps an existing file as a .bak beside it
        eaf.to_file(str(tmp))
    write_json(
        out / f"{base}.json",
        {
            "schema_version": SCHEMA_VERSION,
            "kind": RECORD_KIND,
            "subject": subject,
            "trial": trial,
            "t0_ns": t0,
            "end_ms": end_ms,
            "final": [
                {
                    "index": int(row["index"]),
                    "from_label": int(row["from_label"]),
                    "to_label": int(row["to_label"]),
                    "t_ns": int(row["t_ns"]),
                    "ms": _ms(int(row["t_ns"]), t0),
                }
                for _, row in final.iterrows()
            ],
        },
    )
    return ExportedTrial(name, eaf_path, video_path, written, count)


def _refuse_unimported_edits(eaf_path: Path, trial_dir: Path) -> None:
    """Raise when the EAF of an earlier export holds moved boundaries review.json lacks."""
    record_path = eaf_path.with_suffix(".json")
    if not eaf_path.is_file() or not record_path.is_file():
        return
    record = read_export_record(record_path)
    exported = record["final"]
    if not exported:
        return
    advice = "import it first (`walkit-data review import-elan`), or pass --force to overwrite it"
    try:
        boundaries, _ = read_final_boundaries(eaf_path, record)
    except ElanError as exc:
        raise ElanError(
            f"holds edits import cannot read ({exc.reason}): {advice}", path=eaf_path
        ) from exc
    review = read_review(trial_dir)
    saved = {(c.index, c.t_ns) for c in (review.corrections if review else ())}
    t0 = int(record["t0_ns"])
    moved = [
        int(e["index"])
        for e, ms in zip(exported, boundaries, strict=True)
        if ms != int(e["ms"]) and (int(e["index"]), t0 + ms * NS_PER_MS) not in saved
    ]
    if moved:
        raise ElanError(
            f"transition(s) {', '.join(map(str, moved))} moved in this file and not imported: "
            + advice,
            path=eaf_path,
        )


def _ms(t_ns: int, t0: int) -> int:
    return round((t_ns - t0) / NS_PER_MS)


def _final_segments(final: pd.DataFrame, t0: int, end_ms: int) -> list[tuple[int, int, int]]:
    if not len(final):
        return []
    bounds = [0, *(_ms(int(x), t0) for x in final["t_ns"]), end_ms]
    classes = [int(final["from_label"].iloc[0]), *(int(x) for x in final["to_label"])]
    return [
        (bounds[i], bounds[i + 1], classes[i])
        for i in range(len(classes))
        if bounds[i + 1] > bounds[i]
    ]


def write_video(trial_dir: Path, frames: pd.DataFrame, t0: int, target: Path) -> int:
    """Encode the trial's RGB frames as an MP4 whose presentation times are the synced times.

    Frames come from the project's FrameReader (the reader that builds the dataset). A dropped
    frame is a longer gap, not a shifted clock: every frame shows at its own time.

    Returns:
        The number of frames written.
    """
    av = require("av", REVIEW_EXTRA, line=ELAN_MISSING_LINE)
    from walkit_data.sync.frames import FrameReader

    rows = frames.dropna(subset=["rgb_ref"]).sort_values("t_ns", kind="stable")
    first_time = rows.drop_duplicates("rgb_ref")
    times = dict(
        zip(first_time["rgb_ref"].astype(str), first_time["t_ns"].astype(int), strict=True)
    )
    codec = next(c for c in VIDEO_CODECS if c in av.codecs_available)
    written = 0
    with (
        atomic_path(target) as tmp,
        FrameReader(trial_dir) as reader,
        av.open(str(tmp), mode="w", format="mp4") as container,
    ):
        stream = container.add_stream(codec, rate=30)
        # Both clocks at 1/90000 s: at the rate's 1/30 s, the frames' times would be rounded.
        stream.time_base = VIDEO_TIME_BASE
        stream.codec_context.time_base = VIDEO_TIME_BASE
        stream.pix_fmt = "yuv420p"
        last_pts = -1
        for ref, image in reader.read(list(times)):
            if written == 0:
                height, width = image.shape[:2]
                # yuv420p wants even sides
                stream.width, stream.height = width - width % 2, height - height % 2
            pts = round((times[ref] - t0) * VIDEO_TIME_BASE.denominator / 1e9)
            if pts <= last_pts:
                raise ElanError(f"camera frame {ref} is not after the previous one", path=trial_dir)
            last_pts = pts
            rgb = np.ascontiguousarray(image[: stream.height, : stream.width, :3])
            frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
            frame.pts = pts
            frame.time_base = VIDEO_TIME_BASE
            for packet in stream.encode(frame):
                container.mux(packet)
            written += 1
        for packet in stream.encode():
            container.mux(packet)
    return written


def read_export_record(path: Path) -> dict[str, Any]:
    """An export record (SXX_TYY.json), shape-checked."""
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ElanError(f"cannot read the export record: {exc}", path=path) from exc
    if (
        not isinstance(record, dict)
        or record.get("kind") != RECORD_KIND
        or not isinstance(record.get("final"), list)
        or not isinstance(record.get("t0_ns"), int)
    ):
        raise ElanError("not a walkit-data ELAN export record", path=path)
    return record


def read_final_boundaries(eaf_path: Path, record: dict[str, Any]) -> tuple[list[int], str]:
    """Where each exported final transition is in the EAF (ms), and the EAF's AUTHOR.

    The final tier must still hold one annotation per class run, in the exported order: a
    person moves boundaries, the classes stay. Transition k lies between annotation k (its end)
    and annotation k + 1 (its begin): where both edges still meet, or only one of them moved
    from the exported time (a gap or an overlap), that edge is the transition's time.

    Args:
        eaf_path: the EAF file.
        record: its export record (`read_export_record`).

    Raises:
        ElanError: naming the file: unreadable, no final tier, classes changed, the two edges of
            a boundary moved to different times, an outer edge moved, or transitions out of
            order; each names the annotations and their times.
    """
    pympi_elan = require("pympi.Elan", REVIEW_EXTRA, line=ELAN_MISSING_LINE)
    exported = record["final"]
    expected = (
        [int(exported[0]["from_label"]), *(int(e["to_label"]) for e in exported)]
        if exported
        else []
    )
    try:
        eaf: Eaf = pympi_elan.Eaf(str(eaf_path))
    except Exception as exc:  # pympi raises whatever its XML parser does
        raise ElanError(f"cannot read the EAF: {exc}", path=eaf_path) from exc
    if FINAL_TIER not in eaf.get_tier_names():
        raise ElanError(f"no {FINAL_TIER!r} tier", path=eaf_path)
    rows = sorted(
        (int(row[0]), int(row[1]), str(row[2]).strip())
        for row in eaf.get_annotation_data_for_tier(FINAL_TIER)
    )
    values = [row[2] for row in rows]
    wanted = [CLASS_NAMES[label] for label in expected]
    if values != wanted:
        raise ElanError(
            f"the {FINAL_TIER} tier holds {' '.join(values) or 'nothing'}, expected "
            f"{' '.join(wanted)}: move boundaries, do not add, remove or rename annotations",
            path=eaf_path,
        )
    boundaries = _boundaries(rows, [int(e["ms"]) for e in exported], record.get("end_ms"), eaf_path)
    return boundaries, str(eaf.adocument.get("AUTHOR") or "")


def _boundaries(
    rows: list[tuple[int, int, str]], exported_ms: list[int], end_ms: object, eaf_path: Path
) -> list[int]:
    """The time (ms) of each transition from the final tier's annotations (see
    `read_final_boundaries`)."""

    def named(k: int) -> str:
        begin, end, value = rows[k]
        return f"annotation {k + 1} ({value}, {_s(begin)}–{_s(end)})"

    if rows and rows[0][0] != 0:
        raise ElanError(
            f"{named(0)} begins after the trial's first frame (0.000 s): the tier's outer edges "
            "are not transitions; put it back at 0",
            path=eaf_path,
        )
    if rows and isinstance(end_ms, int) and rows[-1][1] != end_ms:
        raise ElanError(
            f"{named(len(rows) - 1)} no longer ends with the trial ({_s(end_ms)}): the tier's "
            "outer edges are not transitions; put it back",
            path=eaf_path,
        )
    boundaries: list[int] = []
    for k, was in enumerate(exported_ms):
        end, begin = rows[k][1], rows[k + 1][0]
        if end == begin or begin == was:
            now = end  # moved together, or only the end of annotation k
        elif end == was:
            now = begin  # only the begin of annotation k + 1
        else:
            raise ElanError(
                f"transition {k}: {named(k)} ends at {_s(end)} but {named(k + 1)} begins at "
                f"{_s(begin)} (exported at {_s(was)}): move both edges to one time, or only one",
                path=eaf_path,
            )
        if boundaries and now <= boundaries[-1]:
            raise ElanError(
                f"transition {k} at {_s(now)} ({named(k)} | {named(k + 1)}) is not after "
                f"transition {k - 1} at {_s(boundaries[-1])}",
                path=eaf_path,
            )
        boundaries.append(now)
    return boundaries


def _s(ms: int) -> str:
    return f"{ms / 1000:.3f} s"


def import_trial(
    eaf_path: Path,
    synced: Path,
    *,
    author: str | None = None,
    fallback_author: str | None = None,
    note: str = "",
) -> ImportedTrial:
    """Turn the moved boundaries of one EAF's final tier into corrections in review.json.

    Each moved boundary is appended to review.json's history, its `previous_t_ns` the
    transition's time before it (its last correction's, from the page or an earlier import,
    else the exported time). A boundary already at a time review.json holds for that transition
    adds nothing: importing the same EAF again, after label-qc or after a page edit, is no
    change, and never undoes a later edit.

    Args:
        eaf_path: SXX_TYY.eaf, its export record SXX_TYY.json beside it.
        synced: the synced/ folder holding the trial.
        author: who made the changes (`--author`).
        fallback_author: without `author`, and without a person's AUTHOR in the EAF (not a tool
            name): the user's name (default: `user_name()`).
        note: the note of every correction.

    Raises:
        ElanError: the EAF or its record is unreadable, the classes or edges cannot be read as
            boundaries, or the trial's final transitions changed since the export for another
            reason than review.json's corrections (export again).
        ReviewError, StaleReviewError: review.json is malformed or changed meanwhile.
    """
    record = read_export_record(eaf_path.with_suffix(".json"))
    subject, trial = str(record["subject"]), str(record["trial"])
    name = f"{subject}/{trial}"
    trial_dir = synced / subject / trial
    exported = record["final"]
    t0 = int(record["t0_ns"])
    if not (trial_dir / TRANSITIONS_FILE).is_file():
        raise ElanError("transitions.parquet missing", path=trial_dir, trial=name)
    base = read_review(trial_dir) or Review("pending", "", (), 0)
    current = _final_transitions(trial_dir)
    now = {
        int(r["index"]): (int(r["from_label"]), int(r["to_label"]), int(r["t_ns"]))
        for _, r in current.iterrows()
    }
    _check_unchanged_since_export(exported, now, base.corrections, t0, eaf_path, name)
    boundaries, eaf_author = read_final_boundaries(eaf_path, record)
    at = now_iso()
    person = eaf_author.strip() if eaf_author.strip() not in TOOL_AUTHORS else ""
    who = author or person or fallback_author or user_name()
    if who is None:
        raise ElanError(
            "cannot tell who moved the boundaries (no --author, no AUTHOR in the EAF, no user "
            "name in the environment): pass --author",
            path=eaf_path,
        )
    held = {(c.index, c.t_ns) for c in base.corrections}
    times = {index: row[2] for index, row in now.items()} | latest_times(base.corrections)
    corrections: list[Correction] = []
    for e, ms in zip(exported, boundaries, strict=True):
        index, t_ns = int(e["index"]), t0 + ms * NS_PER_MS
        # Unmoved (the export's own rounding to ms), or already a time the review holds.
        if ms == int(e["ms"]) or (index, t_ns) in held or times[index] == t_ns:
            continue
        corrections.append(
            Correction(
                index=index,
                from_label=int(e["from_label"]),
                to_label=int(e["to_label"]),
                t_ns=t_ns,
                previous_t_ns=times[index],
                author=who,
                at=at,
                note=note or f"moved in ELAN ({eaf_path.name})",
            )
        )
    if not corrections:
        return ImportedTrial(name, [], None)
    updated = Review(base.status, base.note, (*base.corrections, *corrections), base.version)
    saved = save_review(trial_dir, updated, expected_version=base.version)
    return ImportedTrial(name, corrections, saved.version)


def _check_unchanged_since_export(
    exported: list[dict[str, Any]],
    now: dict[int, tuple[int, int, int]],
    history: tuple[Correction, ...],
    t0: int,
    eaf_path: Path,
    name: str,
) -> None:
    """The trial's final transitions are the exported ones, or differ only where review.json's
    corrections moved them (label-qc applied them since, or the export showed them applied).

    Raises:
        ElanError: another transition, other classes, or a time no correction explains.
    """
    then = {
        int(e["index"]): (int(e["from_label"]), int(e["to_label"]), int(e["t_ns"]))
        for e in exported
    }
    advice = "export it again"
    if {k: v[:2] for k, v in now.items()} != {k: v[:2] for k, v in then.items()}:
        raise ElanError(
            f"the final transitions changed since this EAF was exported: {advice}",
            path=eaf_path,
            trial=name,
        )
    explained: dict[int, set[int]] = {}
    for c in history:
        explained.setdefault(c.index, set()).update((c.t_ns, c.previous_t_ns))
    for index, (_, _, t_then) in sorted(then.items()):
        t_now = now[index][2]
        known = explained.get(index, set())
        if t_now != t_then and not {t_now, t_then} <= known:
            raise ElanError(
                f"final transition {index} moved from {_s(_ms(t_then, t0))} to "
                f"{_s(_ms(t_now, t0))} since this EAF was exported, and no correction in "
                f"review.json says so (labels redone): {advice}",
                path=eaf_path,
                trial=name,
            )


@dataclass(frozen=True)
class ElanSummary:
    """What `export_elan` or `import_elan` did: one entry per trial, failures with their line."""

    out: Path
    trials: list[str]
    errors: list[str]  # "SXX/TYY: reason"
    corrections: int = 0

    def exit_code(self) -> int:
        """1 when a trial failed, else 0."""
        return 1 if self.errors else 0


def export_elan(synced: Path, out: Path, *, video: bool = True, force: bool = False) -> ElanSummary:
    """Export every labelled trial of synced/ to ELAN (one trial's failure costs that trial only).

    Args:
        synced: the synced/ folder, labelled by label-qc.
        out: the ELAN folder (new, empty, or written by export elan).
        video: write the camera MP4s.
        force: take over an ELAN folder exported from another synced/, and overwrite EAFs
            holding edits not yet imported.

    Raises:
        InputMissingError: synced/ is missing or lists no trial.
        OutputRefusedError, OutputBusyError: `out` may not be written now.
    """
    from walkit_data.errors import InputMissingError, storage_error
    from walkit_data.ownership import Stage, own_output, recorded_inputs
    from walkit_data.sync.files import read_synced_index

    synced, out = Path(synced), Path(out)
    if not synced.is_dir():
        raise InputMissingError(
            "synced trials not found: run `walkit-data sync` first", path=synced
        )
    listed = [entry for entry in read_synced_index(synced) if entry.status == "ok"]
    if not listed:
        raise InputMissingError("holds no synced trial: run `walkit-data sync` first", path=synced)
    done: list[str] = []
    errors: list[str] = []
    with own_output(
        out, Stage.EXPORT_ELAN, inputs=[synced], reads=recorded_inputs(synced), force=force
    ) as claim:
        for entry in listed:
            base = stem(entry.subject, entry.trial)
            names = [f"{base}.eaf", f"{base}.json", *([f"{base}.mp4"] if video else [])]
            claim.note_written(names)
            try:
                export_trial(entry.path, out, video=video, overwrite_edits=force)
            except (WalkitError, OSError, ValueError, KeyError) as exc:
                if storage_error(exc) is not None:
                    raise
                errors.append(f"{entry.name}: {str(exc).removeprefix(f'{entry.name}: ')}")
                continue
            done.append(entry.name)
    return ElanSummary(out, done, errors)


def import_elan(
    elan: Path,
    synced: Path,
    *,
    author: str | None = None,
    fallback_author: str | None = None,
    note: str = "",
) -> ElanSummary:
    """Import every EAF of an ELAN export folder: moved final boundaries become corrections.

    Raises:
        InputMissingError: a folder is missing, or the ELAN folder holds no export record.
    """
    from walkit_data.errors import InputMissingError

    elan, synced = Path(elan), Path(synced)
    for folder, what in ((elan, "export elan"), (synced, "sync")):
        if not folder.is_dir():
            raise InputMissingError(
                f"folder not found: run `walkit-data {what}` first", path=folder
            )
    eafs = sorted(path for path in elan.glob("*.eaf") if path.with_suffix(".json").is_file())
    if not eafs:
        raise InputMissingError(
            "holds no exported EAF: run `walkit-data export elan` first", path=elan
        )
    done: list[str] = []
    errors: list[str] = []
    count = 0
    for eaf_path in eafs:
        try:
            result = import_trial(
                eaf_path, synced, author=author, fallback_author=fallback_author, note=note
            )
        except (WalkitError, OSError, ValueError) as exc:
            name = eaf_path.stem.replace("_", "/", 1)
            errors.append(f"{name}: {str(exc).removeprefix(f'{name}: ')}")
            continue
        done.append(result.name)
        count += len(result.corrections)
    return ElanSummary(elan, done, errors, count)
