"""`build-balanced`: synced/ trials to the balanced frame dataset and the untrimmed test trials.

Phases: prepare (read each trial's frames and labels, find its candidate sequences; a trial
without labels.parquet, or whose labels are not those label-qc wrote and checked for these
frames and this review (labelling/stamp.py), fails, naming `walkit-data label-qc synced/`),
plan (the pure
selection of `selection.plan_balanced`), images (one worker per trial, `images.write_trial`),
metadata (data/{train,validation,test}-*.parquet, sequences.parquet, info.json, the dataset card
with its Hugging Face front matter, manifest.json last).
The trials are those synced/index.parquet lists (`walkit_data.sync.files`). A trial that cannot
be read (sync failed it, its folder, a Parquet file or a raw file it refers to is missing) or
whose images fail (an undecodable frame, named with its index and reference) is a failed trial:
the plan is redrawn without it, so the classes stay balanced, the other trials still build, and
the summary lists it (the command exits 1). A full or read-only disk is not a trial's failure:
it stops the build (checked before writing images from an estimate of their size, and raised
when a worker meets it). Every file is written atomically; a rerun reuses the trials whose record
still matches, and removes the files an earlier build listed (marker, records, pending lists)
that this one does not produce; files a person added are never touched (walkit_data.ownership).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from walkit_data import __version__
from walkit_data.atomic import write_parquet
from walkit_data.contracts import (
    CLASS_NAMES,
    FRAMES_FILE,
    HUB_SPLIT_NAMES,
    INDEX_FILE,
    LABELS_FILE,
    NO_LABEL,
    SCHEMA_VERSION,
    SPLITS,
    SYNC_FILE,
    TRANSITIONS_FILE,
    Action,
)
from walkit_data.dataset.errors import DatasetError, TrialsFailedError
from walkit_data.dataset.filelist import group_of, manifest_entries, remove_stale
from walkit_data.dataset.hub import (
    balanced_features,
    card_front_matter,
    plan_config_shards,
    plan_split_shards,
    write_config_shards,
    write_frame_table,
    write_split_shards,
)
from walkit_data.dataset.images import (
    FrameJob,
    TrialJob,
    encode_png,
    read_record,
    record_path,
    sha256_file,
    write_trial,
)
from walkit_data.dataset.manifest import (
    INFO_FILE,
    MANIFEST_FILE,
    SEQUENCES_FILE,
    write_manifest_entries,
)
from walkit_data.dataset.options import BuildOptions, MaskOptions, check_split_subjects
from walkit_data.dataset.selection import (
    Plan,
    Skipped,
    TrialCandidates,
    TrialMeta,
    plan_balanced,
    transition_spans,
    trial_candidates,
)
from walkit_data.errors import (
    InputMissingError,
    StorageError,
    WalkitError,
    format_bytes,
)
from walkit_data.formats.dataset import (
    DatasetInfo,
    DatasetSource,
    ImageSpec,
    MaskCounts,
    SplitCounts,
    TransitionsInfo,
    UntrimmedInfo,
    dump_info,
)
from walkit_data.formats.review import read_review
from walkit_data.labelling.files import read_labels, read_transitions
from walkit_data.labelling.intervals import final_bounds
from walkit_data.labelling.stamp import check_labels
from walkit_data.ownership import OutputClaim, Stage, own_output, recorded_inputs
from walkit_data.parallel import run_all
from walkit_data.sync.files import read_frames as read_synced_frames
from walkit_data.sync.files import read_synced_index

# The free-space estimate comes from one frame's PNGs; refuse only when even this share of it
# does not fit, so that a trial of smaller images is never refused by mistake.
FREE_SPACE_SHARE = 0.5
REJECTED_REASON = "rejected in review"  # the skip reason of a trial whose review.json rejects it
LABELS_NEEDED = ("frame_index", "label_joy", "label_vel", "label")  # labels.parquet columns used

FRAME_COLUMNS = (
    "split",
    "subject",
    "trial",
    "sequence_id",
    "position",
    "frame_index",
    "t_ns",
    "label",
    "rgb_path",
    "depth_path",
    "mask_path",
    "mask_valid",
    "mask_reason",
)


@dataclass(frozen=True)
class TrialSource:
    """One synced trial as listed by synced/index.parquet; status ok, failed or skipped."""

    path: str
    meta: TrialMeta
    status: str = "ok"
    reasons: str = ""

    @property
    def subject_id(self) -> str:
        return f"S{self.meta.subject:02d}"

    @property
    def trial_id(self) -> str:
        return f"T{self.meta.trial:02d}"


@dataclass
class Prepared:
    """A trial read and analysed: its candidates, frames and labels, and the inputs' hashes."""

    source: TrialSource
    candidates: TrialCandidates
    frames: pd.DataFrame  # frame_index, t_ns, has_images, label; in stream order
    hashes: dict[str, str]
    labels_computed: bool
    spans: list[list[int]] = field(default_factory=list)  # transitions/ frames, train/val only


@dataclass
class BuildSummary:
    """What a build produced (also recorded in info.json)."""

    out: Path
    sequences: int
    frames: int
    per_class: dict[str, int]
    splits: dict[str, dict[str, Any]]
    skipped: list[dict[str, Any]]
    dropped_for_balance: list[dict[str, Any]]
    failed: list[str] = field(default_factory=list)  # one "SXX/TYY: reason" line per trial
    trials_ok: int = 0  # read (and, when used, written) without error
    trials_written: int = 0
    trials_reused: int = 0
    untrimmed_trials: int = 0
    untrimmed_frames: int = 0
    transition_trials: int = 0
    transition_frames: int = 0
    masks: dict[str, Any] = field(default_factory=dict)
    elapsed_s: float = 0.0
    planned_only: bool = False

    @property
    def windows(self) -> dict[str, int]:
        return {split: int(entry["windows"]) for split, entry in self.splits.items()}


@dataclass(frozen=True)
class WrittenTrial:
    """What the main process keeps of a trial whose images are written: its record stays on
    disk (meta/trials/SXX_TYY.json) and is read back one trial at a time."""

    key: str
    reused: bool
    order: TrialOrder


def _write_trial(order: TrialOrder) -> WrittenTrial:
    record = write_trial(order.job())
    return WrittenTrial(record.key, record.reused, order)


def _number(text: Any) -> int:
    digits = "".join(ch for ch in str(text) if ch.isdigit())
    if not digits:
        raise ValueError(f"no number in {text!r}")
    return int(digits)


def discover_trials(synced: Path) -> list[TrialSource]:
    """The trials synced/index.parquet lists; one whose folder or sync.json is gone is failed.

    Raises:
        InputMissingError: synced/ is missing or holds no trial.
        SyncError: index.parquet is unreadable or malformed.
    """
    sources: list[TrialSource] = []
    for entry in read_synced_index(synced):
        meta = TrialMeta(
            _number(entry.subject),
            _number(entry.trial),
            entry.circuit or "",
            entry.direction or "",
            entry.speed_mps or 0.0,
        )
        status, reasons = entry.status, entry.reasons
        problem = entry.problem()
        if status == "failed":
            reasons = f"sync failed: {reasons or 'no reason recorded'}"
        elif problem is not None:
            status, reasons = "failed", problem
        sources.append(TrialSource(str(entry.path), meta, status, reasons))
    if not sources:
        raise InputMissingError(
            "synced folder holds no trial: run `walkit-data sync` first", path=synced
        )
    return sources


def _prepare(item: tuple[TrialSource, BuildOptions]) -> Prepared:
    source, options = item
    trial_dir = Path(source.path)
    name = f"{source.subject_id}/{source.trial_id}"
    # sync's and label-qc's readers check the files; labels.parquet missing is this trial's
    # failure naming `walkit-data label-qc synced/`, never labelled here.
    frames = read_synced_frames(trial_dir, ("frame_index", "t_ns"))
    _check_raw_files(trial_dir, frames, name)
    if source.meta.direction not in ("right", "left"):
        raise DatasetError(
            f"unknown direction {source.meta.direction!r} in the schedule", trial=name
        )
    # Labels belong to their QC: the tables label-qc wrote and checked, for these frames and
    # this review (labelling/stamp.py), or this trial's failure saying to rerun label-qc.
    check_labels(trial_dir)
    labels = read_labels(trial_dir, LABELS_NEEDED)
    hashes = {"frames": sha256_file(trial_dir / FRAMES_FILE)}
    sync_path = trial_dir / SYNC_FILE
    if sync_path.is_file():
        hashes["sync"] = sha256_file(sync_path)
    hashes["labels"] = sha256_file(trial_dir / LABELS_FILE)
    computed = False  # info.json's source.labels_computed stays [] (build never labels now)
    candidates = trial_candidates(source.meta, frames, labels, options, _doubtful_spans(trial_dir))
    # No references in what the main process keeps (a study's would be hundreds of MB): the
    # worker reads them again (`TrialOrder.job`).
    slim = frames[["frame_index", "t_ns"]].assign(
        has_images=frames["rgb_ref"].notna() & frames["depth_ref"].notna()
    )
    slim = slim.merge(labels[["frame_index", "label"]], on="frame_index", how="left")
    slim["label"] = slim["label"].fillna(NO_LABEL).astype(np.int64)
    slim = _in_stream_order(slim)
    spans: list[list[int]] = []
    if options.split_of(source.meta.subject) != "test":
        usable = slim[slim["has_images"].to_numpy(bool)]
        spans = transition_spans(
            usable["frame_index"].to_numpy(np.int64),
            usable["t_ns"].to_numpy(np.int64),
            usable["label"].to_numpy(np.int64),
            seconds=options.transitions_s,
            fps=options.fps,
        )
    return Prepared(source, candidates, slim, hashes, computed, spans)


def _doubtful_spans(trial_dir: Path) -> list[tuple[int, int]]:
    """The final transitions' 95 % intervals (transitions.parquet `t_lo_ns`, `t_hi_ns`), which
    no balanced frame may fall in; none from a label-qc that wrote no intervals."""
    if not (trial_dir / TRANSITIONS_FILE).is_file():
        return []
    table = read_transitions(trial_dir, ("stream", "index", "t_ns"))
    return [(lo, hi) for lo, hi, _ in filter(None, final_bounds(table))]


def _check_raw_files(trial_dir: Path, frames: pd.DataFrame, name: str) -> None:
    """Fail now, naming the file, when a raw file the frame references need is missing.

    A synced/ folder moved away from its raw/ would otherwise fail only when its images are
    written, after every other trial was read.
    """
    from walkit_data.sync.frames import FrameReader

    refs = [ref for column in ("rgb_ref", "depth_ref") for ref in frames[column].dropna()]
    if not refs:
        return
    missing = FrameReader(trial_dir).missing_files([str(ref) for ref in refs])
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise DatasetError(f"raw file not found{more}", path=missing[0], trial=name)


def _in_stream_order(frames: pd.DataFrame) -> pd.DataFrame:
    return frames.sort_values("t_ns", kind="stable")


def _frame_refs(frames: pd.DataFrame) -> list[tuple[int, str | None, str | None]]:
    """(frame_index, rgb_ref, depth_ref) per row; a missing reference is None."""

    def text(value: object) -> str | None:
        return value if isinstance(value, str) and value else None

    return [
        (int(index), text(rgb), text(depth))
        for index, rgb, depth in zip(
            frames["frame_index"].to_numpy(np.int64),
            frames["rgb_ref"].tolist(),
            frames["depth_ref"].tolist(),
            strict=True,
        )
    ]


def _skip(source: TrialSource, reason: str) -> TrialCandidates:
    return TrialCandidates(source.meta, skip_reason=reason)


@dataclass(frozen=True)
class TrialOrder:
    """One trial's images to write, as the main process keeps it: which frames go to which
    folders. The worker reads the frame references itself (`job`)."""

    synced_trial: str
    out: str
    subject: str
    trial: str
    balanced: tuple[int, ...]  # frame indices in images/
    untrimmed: bool  # every frame with images in untrimmed/
    around: tuple[int, ...]  # frame indices in transitions/
    png_compression: int
    masks: MaskOptions
    frames_sha256: str  # of the frames.parquet planned from
    source_key: str

    @property
    def name(self) -> str:
        return f"{self.subject}/{self.trial}"

    def record_path(self) -> Path:
        return record_path(Path(self.out), self.subject, self.trial)

    def job(self) -> TrialJob:
        """The trial's job with every frame's references, read from synced/ again.

        Raises:
            DatasetError: frames.parquet changed since the build planned from it.
        """
        trial_dir = Path(self.synced_trial)
        if sha256_file(trial_dir / FRAMES_FILE) != self.frames_sha256:
            raise DatasetError(
                "changed while the build ran: build again", path=trial_dir / FRAMES_FILE
            )
        frames = _in_stream_order(read_synced_frames(trial_dir, ("frame_index", "t_ns")))
        balanced, around = set(self.balanced), set(self.around)
        folder = f"{self.subject}/{self.trial}"
        frame_jobs = []
        for index, rgb_ref, depth_ref in _frame_refs(frames):
            targets = []
            if index in balanced:
                targets.append(f"images/{folder}")
            if self.untrimmed and rgb_ref is not None and depth_ref is not None:
                targets.append(f"untrimmed/{folder}")
            if index in around:
                targets.append(f"transitions/{folder}")
            if targets:
                frame_jobs.append(FrameJob(index, str(rgb_ref), str(depth_ref), tuple(targets)))
        return TrialJob(
            self.synced_trial,
            self.out,
            self.subject,
            self.trial,
            tuple(frame_jobs),
            self.png_compression,
            self.masks,
            self.source_key,
        )


def _jobs_for(
    plan: Plan, prepared: dict[tuple[int, int], Prepared], out: Path, options: BuildOptions
) -> list[TrialOrder]:
    selected = _planned_frames(plan)
    jobs = []
    for key, prep in sorted(prepared.items()):
        if prep.candidates.skip_reason is not None:
            continue
        balanced = selected.get(key, set())
        untrimmed = options.keeps_untrimmed(key[0])
        around = {index for span in prep.spans for index in span}
        if not balanced and not untrimmed and not around:
            continue
        # The labels decide which frames are written, and those are in the job: a change of
        # labels that leaves the trial's frames alone leaves its images alone.
        inputs = {name: digest for name, digest in prep.hashes.items() if name != "labels"}
        source_key = hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()
        jobs.append(
            TrialOrder(
                prep.source.path,
                str(out),
                prep.source.subject_id,
                prep.source.trial_id,
                tuple(sorted(balanced)),
                untrimmed,
                tuple(sorted(around)),
                options.png_compression,
                options.masks,
                prep.hashes["frames"],
                source_key,
            )
        )
    return jobs


def build_balanced(
    synced: Path,
    out: Path,
    *,
    options: BuildOptions | None = None,
    jobs: int = 2,
    show_progress: bool = True,
    plan_only: bool = False,
    force: bool = False,
) -> BuildSummary:
    """Build the balanced dataset (and the untrimmed test trials) from a synced/ folder.

    Args:
        synced: the synced/ folder (sync's output, labelled by label-qc).
        out: the dataset folder to write (new, empty, or written by build-balanced).
        options: build options (defaults of the reference study).
        jobs: worker processes for reading trials and writing images.
        show_progress: draw progress bars.
        plan_only: select the sequences and return the counts without writing anything.
        force: take over a dataset folder that build-balanced wrote from another synced/.

    Returns:
        The summary of what was built (or planned).

    Raises:
        InputMissingError: synced/ is missing or empty.
        TrialsFailedError: nothing can be built and trials failed (each is listed).
        DatasetError: no trial could give a sequence, or the images will not fit on the disk.
        StorageError: the disk filled up or is read-only (in a worker or here).
        OutputRefusedError: `out` is (inside) an input or holds files build-balanced did not write.
        OutputBusyError: another run is writing `out`.
        SplitSubjectsError: a test or validation subject that synced/ does not list.
    """
    chosen = options or BuildOptions()
    present = {_number(entry.subject) for entry in read_synced_index(Path(synced))}
    if present:  # an empty synced/ is refused below, naming the command that fills it
        check_split_subjects(chosen.test_subjects, chosen.val_subjects, present, where=synced)
    if plan_only:
        return _build(synced, out, options, jobs, show_progress, plan_only, None)
    with own_output(
        Path(out),
        Stage.BUILD_BALANCED,
        inputs=[Path(synced)],
        reads=recorded_inputs(Path(synced)),  # raw/: the images come from it
        force=force,
        recognise=_earlier_dataset,
    ) as claim:
        return _build(synced, out, options, jobs, show_progress, plan_only, claim)


def _earlier_dataset(folder: Path) -> bool:
    """A dataset folder of an earlier walkit-data (no marker yet): it has a manifest or info."""
    return (folder / MANIFEST_FILE).is_file() or (folder / INFO_FILE).is_file()


def _build(
    synced: Path,
    out: Path,
    options: BuildOptions | None,
    jobs: int,
    show_progress: bool,
    plan_only: bool,
    claim: OutputClaim | None,
) -> BuildSummary:
    started = time.perf_counter()
    options = options or BuildOptions()
    synced = Path(synced)
    out = Path(out)
    sources = discover_trials(synced)

    candidates: dict[tuple[int, int], TrialCandidates] = {}
    prepared: dict[tuple[int, int], Prepared] = {}
    failed: dict[tuple[int, int], str] = {}
    to_prepare = []
    for source in sources:
        key = (source.meta.subject, source.meta.trial)
        if source.status == "failed":
            failed[key] = _failure_line(source, source.reasons)
        elif source.status != "ok":
            reason = f"sync status {source.status}" + (
                f": {source.reasons}" if source.reasons else ""
            )
            candidates[key] = _skip(source, reason)
        else:
            try:
                rejected = _rejection(source)
            except WalkitError as exc:  # a malformed review.json costs its trial only
                failed[key] = _failure_line(source, str(exc))
                continue
            if rejected is not None:
                candidates[key] = _skip(source, rejected)
            else:
                to_prepare.append((source, options))
    outcomes = run_all(
        _prepare,
        to_prepare,
        jobs=jobs,
        description="reading trials",
        label=lambda item: f"{item[0].subject_id}/{item[0].trial_id}",
        show_progress=show_progress,
    )
    for outcome in outcomes:
        source = outcome.item[0]
        key = (source.meta.subject, source.meta.trial)
        if outcome.value is None:
            failed[key] = _failure_line(source, outcome.error or "failed")
        else:
            prepared[key] = outcome.value
            candidates[key] = outcome.value.candidates

    records: dict[tuple[int, int], WrittenTrial] = {}
    plan, written, reused = _write_rounds(
        synced, out, options, jobs, show_progress, plan_only, claim,
        candidates, prepared, failed, records,
    )  # fmt: skip

    failures = [failed[k] for k in sorted(failed)]
    if plan_only:
        summary = _summary(
            out, plan, options, {}, {}, planned_only=True, elapsed=time.perf_counter() - started
        )
        summary.failed, summary.trials_ok = failures, len(prepared)
        return summary

    # Only the trials the final plan uses: one dropped in a later round leaves no files behind.
    current = {}
    for job in _jobs_for(plan, prepared, out, options):
        key = (_number(job.subject), _number(job.trial))
        if key not in records or records[key].order != job:
            raise DatasetError("internal: a planned trial has no matching record", trial=job.name)
        current[key] = records[key]
    assert claim is not None
    summary = _write_metadata(
        synced,
        out,
        plan,
        prepared,
        current,
        options,
        written,
        reused,
        time.perf_counter() - started,
        claim,
        failures,
    )
    summary.trials_ok = len(prepared)
    return summary


def _write_rounds(
    synced: Path,
    out: Path,
    options: BuildOptions,
    jobs: int,
    show_progress: bool,
    plan_only: bool,
    claim: OutputClaim | None,
    candidates: dict[tuple[int, int], TrialCandidates],
    prepared: dict[tuple[int, int], Prepared],
    failed: dict[tuple[int, int], str],
    records: dict[tuple[int, int], WrittenTrial],
) -> tuple[Plan, int, int]:
    """Plan, then write the planned trials' images; a trial that fails is dropped and the plan
    redrawn. Fills `records` (and `failed`); returns the final plan, trials written, reused."""
    written = reused = 0
    checked_space = False
    # Each round that fails removes its failed trials for good, so the loop ends; the plan is
    # redrawn without them and the trials already written are reused.
    while True:
        plan = plan_balanced([candidates[k] for k in sorted(candidates)], options)
        if plan_only:
            break
        if not plan.sequences:
            if failed:
                raise TrialsFailedError([failed[k] for k in sorted(failed)], path=synced)
            raise DatasetError("no trial gives a sequence; nothing to build", path=synced)
        trial_jobs = [
            job
            for job in _jobs_for(plan, prepared, out, options)
            if (_number(job.subject), _number(job.trial)) not in records
            or records[_number(job.subject), _number(job.trial)].order != job
        ]
        if not checked_space:
            check_free_space(out, trial_jobs)
            checked_space = True
        out.mkdir(parents=True, exist_ok=True)
        if claim is not None and claim.adopted:  # an earlier version's files, known by its manifest
            claim.note_written(_earlier_manifest_files(out))
        (out / MANIFEST_FILE).unlink(missing_ok=True)  # incomplete until rewritten
        # A full or read-only disk in a worker is no trial's failure: run_all raises StorageError.
        results = run_all(
            _write_trial,
            trial_jobs,
            jobs=jobs,
            description="writing images",
            label=lambda job: job.name,
            show_progress=show_progress,
        )
        round_failed = False
        for result in results:
            key = (_number(result.item.subject), _number(result.item.trial))
            if not isinstance(result.value, WrittenTrial):
                prep = prepared.pop(key)
                candidates.pop(key)
                failed[key] = _failure_line(prep.source, result.error or "images failed")
                records.pop(key, None)
                round_failed = True
            else:
                records[key] = result.value
                if result.value.reused:
                    reused += 1
                else:
                    written += 1
        if not round_failed:
            break
    return plan, written, reused


def _rejection(source: TrialSource) -> str | None:
    """The skip reason of a trial its review rejected, else None.

    Whether label-qc applied the review's corrections is decided by content, when the trial is
    read (`check_labels` in `_prepare`): never by modification times.

    Raises:
        ReviewError: review.json is malformed.
    """
    review = read_review(Path(source.path))
    if review is None or review.status != "rejected":
        return None
    return REJECTED_REASON + (f": {review.note}" if review.note else "")


def _failure_line(source: TrialSource, reason: str) -> str:
    """`SXX/TYY: reason`, the trial named once (WalkitError lines already start with it)."""
    name = f"{source.subject_id}/{source.trial_id}"
    return f"{name}: {reason.removeprefix(f'{name}: ')}"


def _record_matches(job: TrialJob) -> bool:
    """The trial's record names this job's key (its files are rechecked when the job runs)."""
    try:
        payload = json.loads(job.record_path().read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(payload, dict) and payload.get("key") == job.key()


def _sample_frame_bytes(job: TrialJob) -> int | None:
    """Bytes of one frame's RGB, depth and mask PNGs in this trial, or None when unreadable."""
    from walkit_data.sync.frames import FrameReader

    first = job.frames[0]
    sizes: dict[str, int] = {}
    try:
        with FrameReader(job.synced_trial) as reader:
            for ref, image in reader.read([first.rgb_ref, first.depth_ref]):
                sizes[ref] = len(encode_png(image, job.png_compression))
                if ref == first.depth_ref:
                    mask = np.zeros(image.shape[:2], dtype=np.uint8)
                    sizes["mask"] = len(encode_png(mask, job.png_compression))
    except (WalkitError, OSError, ValueError):
        return None  # the worker reports this trial's frames
    return sum(sizes.values()) if len(sizes) == 3 else None


def image_bytes_needed(orders: list[TrialOrder]) -> int:
    """About how many bytes of PNGs the trials will write: frames x one frame's PNGs.

    A frame's files in its other folders are hard links (copies only where links fail).

    Trials whose record already matches write nothing and count 0; the size of one frame is
    measured on the first trial that writes (0 when none of its frames can be read). One
    trial's job at a time.
    """
    frames, per_frame = 0, None
    for order in orders:
        try:
            job = order.job()
        except WalkitError:
            continue  # the worker reports this trial
        if not job.frames or _record_matches(job):
            continue
        frames += len(job.frames)
        if per_frame is None:
            per_frame = _sample_frame_bytes(job)
    return frames * per_frame if per_frame is not None else 0


def check_free_space(out: Path, trial_jobs: list[TrialOrder]) -> None:
    """Refuse, before writing images, a build that clearly will not fit on out's disk.

    Raises:
        StorageError: the disk's free space is less than `FREE_SPACE_SHARE` of the estimate.
    """
    needed = image_bytes_needed(trial_jobs)
    if not needed:
        return
    existing = out
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    free = shutil.disk_usage(existing).free
    if free < needed * FREE_SPACE_SHARE:
        raise StorageError(
            f"no space left on {out}: {format_bytes(free)} free, "
            f"needs about {format_bytes(needed)} for the images"
        )


def _frame_rows(
    plan: Plan,
    prepared: dict[tuple[int, int], Prepared],
    verdicts: dict[tuple[int, int], dict[str, dict[str, Any]]],
) -> pd.DataFrame:
    """The balanced frame table; `verdicts`: the records' verdicts of the planned frames.

    Built column by column (a study's table has tens of thousands of rows)."""
    columns: dict[str, list[Any]] = {name: [] for name in FRAME_COLUMNS}
    for item in plan.sequences:
        c = item.candidate
        prep = prepared[c.subject, c.trial]
        trial_verdicts = verdicts[c.subject, c.trial]
        times = prep.frames.set_index("frame_index")["t_ns"]
        sid, tid = prep.source.subject_id, prep.source.trial_id
        for position, index in enumerate(c.frame_indices):
            row = {
                "split": item.split,
                "subject": sid,
                "trial": tid,
                "sequence_id": item.sequence_id,
                "position": position,
                "frame_index": index,
                "t_ns": int(times.loc[index]),
                "label": c.label,
                **_image_columns(f"images/{sid}/{tid}", index, trial_verdicts.get(str(index), {})),
            }
            for name, value in row.items():
                columns[name].append(value)
    return _typed(pd.DataFrame(columns, columns=list(FRAME_COLUMNS)))


def _image_columns(folder: str, index: int, verdict: dict[str, Any]) -> dict[str, Any]:
    """The PNG paths of one written frame and its mask verdict (frame-table columns)."""
    return {
        "rgb_path": f"{folder}/rgb/{index:06d}.png",
        "depth_path": f"{folder}/depth/{index:06d}.png",
        "mask_path": f"{folder}/mask/{index:06d}.png",
        "mask_valid": bool(verdict.get("mask_valid", False)),
        "mask_reason": str(verdict.get("mask_reason") or "") or None,  # null: a valid mask
    }


def _typed(frame: pd.DataFrame) -> pd.DataFrame:
    """The frame table's dtypes, and `label_name` beside `label` (null for -1, no label)."""
    names = [
        CLASS_NAMES[int(v)] if 0 <= int(v) < len(CLASS_NAMES) else None for v in frame["label"]
    ]
    frame = frame.copy()
    frame.insert(list(frame.columns).index("label") + 1, "label_name", names)
    return frame.astype(
        {
            "split": "string",
            "subject": "string",
            "trial": "string",
            "sequence_id": "int64",
            "position": "int32",
            "frame_index": "int64",
            "t_ns": "int64",
            "label": "int64",
            "label_name": "string",
            "rgb_path": "string",
            "depth_path": "string",
            "mask_path": "string",
            "mask_valid": "bool",
            "mask_reason": "string",
        }
    )


def _untrimmed_rows(
    prep: Prepared, verdicts: dict[str, dict[str, Any]], split: str
) -> pd.DataFrame:
    sid, tid = prep.source.subject_id, prep.source.trial_id
    folder = f"untrimmed/{sid}/{tid}"
    rows = []
    times = prep.frames["t_ns"].to_numpy(np.int64)
    labels = prep.frames["label"].to_numpy(np.int64)
    indices = prep.frames["frame_index"].to_numpy(np.int64).tolist()
    with_images = prep.frames["has_images"].to_numpy(bool).tolist()
    for row, (index, images) in enumerate(zip(indices, with_images, strict=True)):
        verdict = verdicts.get(str(index))
        has = verdict is not None and images
        rows.append(
            {
                "split": split,
                "subject": sid,
                "trial": tid,
                "sequence_id": -1,
                "position": -1,
                "frame_index": index,
                "t_ns": int(times[row]),
                "label": int(labels[row]),
                "rgb_path": f"{folder}/rgb/{index:06d}.png" if has else None,
                "depth_path": f"{folder}/depth/{index:06d}.png" if has else None,
                "mask_path": f"{folder}/mask/{index:06d}.png" if has else None,
                "mask_valid": bool(verdict.get("mask_valid", False)) if verdict else False,
                "mask_reason": (str(verdict.get("mask_reason") or "") or None)
                if verdict
                else "no image",
            }
        )
    return _typed(pd.DataFrame(rows, columns=list(FRAME_COLUMNS)))


def _untrimmed_speeds(
    prepared: dict[tuple[int, int], Prepared],
    written: Iterable[tuple[int, int]],
    options: BuildOptions,
) -> dict[str, float | None]:
    """info.json's untrimmed.speed_mps: "SXX/TYY" -> the schedule's walking speed (m/s), null
    when unknown; online decoding reads it (the 1 m/s delay goal) instead of synced/."""
    speeds: dict[str, float | None] = {}
    for key in sorted(written):
        if options.keeps_untrimmed(key[0]):
            source = prepared[key].source
            speed = source.meta.speed_mps  # 0.0 stands for "not in the schedule"
            speeds[f"{source.subject_id}/{source.trial_id}"] = speed if speed > 0 else None
    return speeds


def _transition_rows(
    prep: Prepared, verdicts: dict[str, dict[str, Any]], split: str
) -> pd.DataFrame:
    """transitions/SXX/TYY/frames.parquet: one row per frame, sequence_id = span in the trial."""
    sid, tid = prep.source.subject_id, prep.source.trial_id
    folder = f"transitions/{sid}/{tid}"
    indices = prep.frames["frame_index"].to_numpy(np.int64).tolist()
    time_of = dict(zip(indices, prep.frames["t_ns"].to_numpy(np.int64).tolist(), strict=True))
    label_of = dict(zip(indices, prep.frames["label"].to_numpy(np.int64).tolist(), strict=True))
    rows = []
    for span_id, span in enumerate(prep.spans):
        for position, index in enumerate(span):
            verdict = verdicts.get(str(index), {})
            rows.append(
                {
                    "split": split,
                    "subject": sid,
                    "trial": tid,
                    "sequence_id": span_id,
                    "position": position,
                    "frame_index": index,
                    "t_ns": time_of[index],
                    "label": label_of[index],
                    **_image_columns(folder, index, verdict),
                }
            )
    return _typed(pd.DataFrame(rows, columns=list(FRAME_COLUMNS)))


def _skipped_dicts(items: list[Skipped]) -> list[dict[str, Any]]:
    return [
        {
            "subject": f"S{s.subject:02d}",
            "trial": f"T{s.trial:02d}",
            "class": CLASS_NAMES[s.label] if s.label is not None else None,
            "reason": s.reason,
        }
        for s in items
    ]


def _summary(
    out: Path,
    plan: Plan,
    options: BuildOptions,
    masks: dict[str, Any],
    untrimmed: dict[str, int],
    *,
    planned_only: bool = False,
    elapsed: float = 0.0,
    written: int = 0,
    reused: int = 0,
) -> BuildSummary:
    length = options.sequence_length
    per_window = length - options.window + 1
    splits: dict[str, dict[str, Any]] = {}
    for split in SPLITS:
        chosen = [s for s in plan.sequences if s.split == split]
        subjects = sorted({s.candidate.subject for s in chosen})
        splits[split] = {
            "subjects": [f"S{n:02d}" for n in subjects],
            "sequences": len(chosen),
            "frames": len(chosen) * length,
            "windows": len(chosen) * per_window,
            "per_class": {
                name: sum(1 for s in chosen if s.candidate.label == int(action))
                for name, action in zip(CLASS_NAMES, Action, strict=True)
            },
        }
    return BuildSummary(
        out=out,
        sequences=len(plan.sequences),
        frames=len(plan.sequences) * length,
        per_class={
            name: plan.count(label=int(action)) * length
            for name, action in zip(CLASS_NAMES, Action, strict=True)
        },
        splits=splits,
        skipped=_skipped_dicts(plan.skipped),
        dropped_for_balance=_skipped_dicts(plan.dropped_for_balance),
        trials_written=written,
        trials_reused=reused,
        untrimmed_trials=untrimmed.get("trials", 0),
        untrimmed_frames=untrimmed.get("frames", 0),
        masks=masks,
        elapsed_s=round(elapsed, 3),
        planned_only=planned_only,
    )


def _image_specs(shapes: dict[str, set[tuple[int, ...]]]) -> dict[str, ImageSpec]:
    """info.json's images: the shape every written frame has (null when they differ)."""
    specs: dict[str, ImageSpec] = {}
    for kind, dtype, note in (
        ("rgb", "uint8", "8-bit RGB PNG"),
        ("depth", "uint16", "16-bit PNG, millimetres, 0 = no return"),
    ):
        found = sorted(shapes[kind])
        specs[kind] = ImageSpec(found[0] if len(found) == 1 else None, dtype, note)
    specs["mask"] = ImageSpec(
        specs["depth"].shape, "uint8", "8-bit PNG, 255 = person, 0 = background"
    )
    return specs


@dataclass
class _MaskTally:
    """info.json's mask counts of one set of frames, added up trial by trial."""

    frames: int = 0
    flagged: int = 0
    reasons: Counter[str] = field(default_factory=Counter)

    def add(self, frames: pd.DataFrame) -> None:
        flagged = frames[~frames["mask_valid"]]
        self.frames += len(frames)
        self.flagged += len(flagged)
        heads = (
            (str(reason).split(":")[0] if isinstance(reason, str) else "") or "unknown"
            for reason in flagged["mask_reason"]
        )
        self.reasons.update(heads)

    def stats(self) -> dict[str, Any]:
        return {
            "frames": self.frames,
            "flagged": self.flagged,
            "reasons": dict(sorted(self.reasons.items())),
        }


def _mask_stats(frames: pd.DataFrame) -> dict[str, Any]:
    tally = _MaskTally()
    tally.add(frames)
    return tally.stats()


def _sequence_rows(plan: Plan, prepared: dict[tuple[int, int], Prepared]) -> pd.DataFrame:
    """meta/sequences.parquet: one row per sequence of the plan."""
    return pd.DataFrame(
        [
            {
                "sequence_id": item.sequence_id,
                "split": item.split,
                "subject": f"S{item.candidate.subject:02d}",
                "trial": f"T{item.candidate.trial:02d}",
                "label": item.candidate.label,
                "label_name": CLASS_NAMES[item.candidate.label],
                "first_frame_index": item.candidate.frame_indices[0],
                "last_frame_index": item.candidate.frame_indices[-1],
                "segment": item.candidate.segment,
                "margin_frames": item.candidate.margin,
                "circuit": prepared[
                    item.candidate.subject, item.candidate.trial
                ].source.meta.circuit,
                "speed_mps": prepared[
                    item.candidate.subject, item.candidate.trial
                ].source.meta.speed_mps,
            }
            for item in plan.sequences
        ]
    )


def _info_document(
    synced: Path,
    plan: Plan,
    prepared: dict[tuple[int, int], Prepared],
    trials: _TrialPass,
    options: BuildOptions,
    summary: BuildSummary,
    masks: dict[str, Any],
    untrimmed: dict[str, int],
) -> DatasetInfo:
    """meta/info.json."""
    return DatasetInfo(
        schema_version=SCHEMA_VERSION,
        name="walkit-data balanced frame dataset",
        fps=options.fps,
        classes={str(int(action)): action.name for action in Action},
        sequence_length=options.sequence_length,
        window=options.window,
        splits={split: _split_counts(entry) for split, entry in summary.splits.items()},
        total_sequences=summary.sequences,
        total_frames=summary.frames,
        per_class_frames=summary.per_class,
        images=_image_specs(trials.shapes),
        masks={
            name: MaskCounts(tally["frames"], tally["flagged"], tally["reasons"])
            for name, tally in masks.items()
        },
        untrimmed=UntrimmedInfo(
            trials=untrimmed["trials"],
            frames=untrimmed["frames"],
            fps=30.0,
            splits=tuple(options.untrimmed_splits) if options.untrimmed else (),
            labels="final (Xsens-corrected) label; -1 = no label",
            trials_list=tuple(
                sorted(
                    f"{prepared[k].source.subject_id}/{prepared[k].source.trial_id}"
                    for k in trials.written
                    if options.keeps_untrimmed(k[0])
                )
            ),
            speed_mps=_untrimmed_speeds(prepared, trials.written, options),
        ),
        transitions=TransitionsInfo(
            trials=summary.transition_trials,
            spans=trials.transition_spans,
            frames=summary.transition_frames,
            fps=options.fps,
            seconds_around_change=options.transitions_s,
            frames_per_split={
                split: trials.transitions_per_split[split] for split in ("train", "val")
            },
            labels="final (Xsens-corrected) label of every frame; sequence_id = span in trial",
        ),
        skipped=tuple(summary.skipped),
        rejected=tuple(
            {"trial": f"S{s.subject:02d}/T{s.trial:02d}", "reason": s.reason}
            for s in plan.skipped
            if s.reason.startswith(REJECTED_REASON)
        ),
        failed=tuple(summary.failed),
        dropped_for_balance=tuple(summary.dropped_for_balance),
        source=DatasetSource(
            synced=synced.name,
            index_sha256=sha256_file(synced / INDEX_FILE)
            if (synced / INDEX_FILE).is_file()
            else None,
            trials={
                f"{p.source.subject_id}/{p.source.trial_id}": dict(p.hashes)
                for _, p in sorted(prepared.items())
            },
            labels_computed=tuple(
                sorted(
                    f"{p.source.subject_id}/{p.source.trial_id}"
                    for p in prepared.values()
                    if p.labels_computed
                )
            ),
            tool=f"walkit-data {__version__}",
            options=options.as_dict(),
            embedded_by=None,
        ),
    )


def _split_counts(entry: dict[str, Any]) -> SplitCounts:
    """info.json's record of a split, from the build summary's."""
    return SplitCounts(
        subjects=tuple(entry["subjects"]),
        sequences=entry["sequences"],
        frames=entry["frames"],
        windows=entry["windows"],
        per_class=entry["per_class"],
    )


@dataclass
class _TrialPass:
    """What the metadata phase takes from each written trial, reading its record from disk one
    trial at a time (a study's records hold every file name and frame verdict: too many to
    keep): the trial's frame tables are written, their counts added up, the verdicts of the
    planned frames and the shapes kept."""

    out: Path
    options: BuildOptions
    planned: dict[tuple[int, int], set[int]]
    written: list[tuple[int, int]] = field(default_factory=list)
    verdicts: dict[tuple[int, int], dict[str, dict[str, Any]]] = field(default_factory=dict)
    shapes: dict[str, set[tuple[int, ...]]] = field(
        default_factory=lambda: {"rgb": set(), "depth": set()}
    )
    untrimmed_masks: _MaskTally = field(default_factory=_MaskTally)
    transition_masks: _MaskTally = field(default_factory=_MaskTally)
    untrimmed_trials: int = 0
    untrimmed_frames: int = 0
    transition_trials: int = 0
    transition_frames: int = 0
    transition_spans: int = 0
    transitions_per_split: Counter[str] = field(default_factory=Counter)
    tables: dict[str, dict[str, list[str]]] = field(
        default_factory=lambda: {"transitions": {}, "untrimmed": {}}
    )
    groups: dict[str, Path] = field(default_factory=dict)  # manifest: folder -> its record
    records: dict[str, Path] = field(default_factory=dict)  # SXX_TYY -> the record

    def add(self, key: tuple[int, int], prep: Prepared, trial: WrittenTrial) -> None:
        path = trial.order.record_path()
        record = read_record(path)
        name = trial.order.name
        if record.key != trial.key:
            raise DatasetError("internal: the trial's record changed during the build", trial=name)
        self.written.append(key)
        self.records[path.stem] = path
        for verdict in record.frames.values():
            for kind, shapes in self.shapes.items():
                if f"{kind}_shape" in verdict:
                    shapes.add(tuple(verdict[f"{kind}_shape"]))
        self.verdicts[key] = {  # only what the balanced table takes: the record is let go
            str(index): _mask_verdict(record.frames.get(str(index), {}))
            for index in self.planned.get(key, ())
        }
        for file in record.files:
            group = group_of(file)
            if group is not None and self.groups.setdefault(group, path) != path:
                raise DatasetError(f"internal: two trial records list {group}", trial=name)
        split = self.options.split_of(key[0])
        if self.options.keeps_untrimmed(key[0]):
            table = _untrimmed_rows(prep, record.frames, split)
            self._write_table("untrimmed", prep.source, table)
            self.untrimmed_trials += 1
            self.untrimmed_frames += len(table)
            self.untrimmed_masks.add(table[table["rgb_path"].notna()])
        if prep.spans:
            table = _transition_rows(prep, record.frames, split)
            self._write_table("transitions", prep.source, table)
            self.transition_trials += 1
            self.transition_frames += len(table)
            self.transition_spans += int(table["sequence_id"].nunique())
            self.transitions_per_split[split] += len(table)
            self.transition_masks.add(table)

    def _write_table(self, folder: str, source: TrialSource, table: pd.DataFrame) -> None:
        target = _derived_file(folder, source)
        write_frame_table(self.out / target, table)
        if not table.empty:
            hub = HUB_SPLIT_NAMES[str(table["split"].iloc[0])]
            self.tables[folder].setdefault(hub, []).append(target)

    def record_names(self) -> set[str]:
        return {path.relative_to(self.out).as_posix() for path in self.records.values()}


def _mask_verdict(verdict: dict[str, Any]) -> dict[str, Any]:
    return {name: verdict[name] for name in ("mask_valid", "mask_reason") if name in verdict}


def _planned_frames(plan: Plan) -> dict[tuple[int, int], set[int]]:
    planned: dict[tuple[int, int], set[int]] = {}
    for item in plan.sequences:
        c = item.candidate
        planned.setdefault((c.subject, c.trial), set()).update(c.frame_indices)
    return planned


def _write_metadata(
    synced: Path,
    out: Path,
    plan: Plan,
    prepared: dict[tuple[int, int], Prepared],
    records: dict[tuple[int, int], WrittenTrial],
    options: BuildOptions,
    written: int,
    reused: int,
    elapsed: float,
    claim: OutputClaim,
    failures: list[str],
) -> BuildSummary:
    sequences = _sequence_rows(plan, prepared)
    metadata = _metadata_files(prepared, records, options)
    claim.note_written(metadata)  # before writing them: a killed run's are known as the build's
    trials = _TrialPass(out, options, _planned_frames(plan))
    for key, trial in sorted(records.items()):
        trials.add(key, prepared[key], trial)
    frames = _frame_rows(plan, prepared, trials.verdicts)
    trials.verdicts.clear()
    shards = plan_split_shards(out, frames, embed_images=options.embed_images)
    metadata |= {name for name, _ in shards}
    claim.note_written(metadata)
    masks = {
        "balanced": _mask_stats(frames),
        "untrimmed": trials.untrimmed_masks.stats(),
        "transitions": trials.transition_masks.stats(),
    }
    untrimmed = {"trials": trials.untrimmed_trials, "frames": trials.untrimmed_frames}
    summary = _summary(
        out, plan, options, masks, untrimmed, elapsed=elapsed, written=written, reused=reused
    )
    summary.transition_trials = trials.transition_trials
    summary.transition_frames = trials.transition_frames
    summary.failed = failures

    info = _info_document(synced, plan, prepared, trials, options, summary, masks, untrimmed)
    write_split_shards(out, shards, embed_images=options.embed_images)
    configs = plan_config_shards(
        out,
        {
            folder: {hub: sorted(paths) for hub, paths in trials.tables[folder].items()}
            for folder in ("transitions", "untrimmed")
        },
        embed_images=options.embed_images,
    )
    metadata |= configs.shard_names
    claim.note_written(metadata)
    write_config_shards(out, configs)
    write_parquet(out / SEQUENCES_FILE, sequences)
    dump_info(info, out)
    from walkit_data.dataset.card import write_card, write_counts_plot

    write_counts_plot(out / "meta/counts.png", summary)
    front = card_front_matter(
        balanced_features(frames, embed_images=options.embed_images),
        [name for name, _ in shards],
        configs,
    )
    write_card(out / "README.md", info, summary, front_matter=front)
    remove_stale(out, metadata, claim.files, trials.records)
    claim.settle(metadata)  # the images are listed by the trial records
    write_manifest_entries(out, manifest_entries(metadata | trials.record_names(), trials.groups))
    return summary


_FIXED_METADATA = (SEQUENCES_FILE, INFO_FILE, "meta/counts.png", "README.md")
_OWN_FOLDERS = ("images", "untrimmed", "transitions", "data", "meta")


def _metadata_files(
    prepared: dict[tuple[int, int], Prepared],
    written: Iterable[tuple[int, int]],
    options: BuildOptions,
) -> set[str]:
    """The frame tables and fixed files `_write_metadata` writes (the shards are added later)."""
    names = set(_FIXED_METADATA)
    for key in written:
        if options.keeps_untrimmed(key[0]):
            names.add(_derived_file("untrimmed", prepared[key].source))
        if prepared[key].spans:
            names.add(_derived_file("transitions", prepared[key].source))
    return names


def _derived_file(folder: str, source: TrialSource) -> str:
    """A trial's frames table in untrimmed/ or transitions/."""
    return f"{folder}/{source.subject_id}/{source.trial_id}/frames.parquet"


def _earlier_manifest_files(out: Path) -> set[str]:
    """The files an earlier version's manifest lists in the folders that version owned.

    Files in the top folder are left out: that version never removed them, so they may be
    a person's own.
    """
    try:
        listed = json.loads((out / MANIFEST_FILE).read_text(encoding="utf-8")).get("files", {})
    except (OSError, ValueError, AttributeError):
        return set()
    return {str(name) for name in listed if str(name).split("/", 1)[0] in _OWN_FOLDERS}
