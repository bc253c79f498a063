"""The sync stage: raw/ acquisitions to synced/ trials, parallel, resumable and atomic.

Two passes, because the clock constants are shared by every trial of an acquisition:

1. read (parallel, one streaming pass over each trial's raw files): walker streams resampled to
   the camera frames, native events, the Xsens frames on their own clock and the trial's clock
   evidence go to `synced/.cache/S01/T01/` (atomically; reused while inputs and options match);
2. finish (parallel, no raw file read): the evidence of all trials is pooled (trigger latency,
   anchor trust, follow lags), each trial's clock is solved and its final folder
   `synced/S01/T01/` is written atomically; a trial whose inputs and pooled constants did not
   change is left as it is.

A failing trial is recorded in `synced/index.parquet` with its reason; the others go on.
"""

from __future__ import annotations

import gc
import hashlib
import json
import os
import shutil
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa  # type: ignore[import-untyped]
import pyarrow.parquet as pq  # type: ignore[import-untyped]

from walkit_data import contracts
from walkit_data.atomic import (
    atomic_dir,
    atomic_path,
    is_temporary,
    remove_stale_temporaries,
    write_json,
)
from walkit_data.contracts import NS_PER_S, SCHEMA_VERSION
from walkit_data.errors import InputMissingError, WalkitError
from walkit_data.formats import synced
from walkit_data.formats.json_fields import Fields, FormatError
from walkit_data.ownership import Stage, own_output
from walkit_data.parallel import Outcome, run_all
from walkit_data.protocols import TrialSpec, load_protocol
from walkit_data.sync import columns, consistency, guards, resample
from walkit_data.sync.camera import CameraTiming, analyse_camera, match_nearest
from walkit_data.sync.clock import (
    DEFAULT_FOLLOW_LAG_S,
    ClockModel,
    ClockSolution,
    PooledClock,
    TrialEvidence,
    fit_motion,
    pool_evidence,
    solve_trial,
)
from walkit_data.sync.errors import SyncError
from walkit_data.sync.naming import (
    CanonicalSchedule,
    check_unique,
    read_canonical_schedule,
    unmatched_reasons,
)
from walkit_data.sync.readme import write_readme
from walkit_data.sync.sources import (
    RawSubject,
    RawTrialSource,
    SourceNames,
    SourceOptions,
    find_raw_subjects,
    read_source_options,
)
from walkit_data.sync.trial import AcquisitionConfig, WalkerStreams, XsensStreams

SYNC_VERSION = "sync-5"  # bump when outputs change for the same inputs
CACHE_DIR = ".cache"
_EVIDENCE = "evidence.json"
# The cache is private to sync: Arrow IPC (Feather), uncompressed, is quicker than Parquet.
_BASE_FRAMES = "frames_base.arrow"
_BASE_EVENTS = "events_base.arrow"
_XSENS_OWN = "xsens_own.arrow"
_HASHED_MAX_BYTES = 1 << 20  # small inputs are hashed, large ones stamped by size + mtime
# Left in a failed trial's folder that still holds a person's files: it stays sync's to redo.
TRIAL_MARKER = ".sync-trial"


@dataclass(frozen=True)
class TrialJob:
    """One trial to sync (picklable: it travels to worker processes)."""

    raw: str
    out: str
    subject: str
    trial: str
    spec: dict[str, Any] | None
    force: bool
    options: dict[str, Any]
    source: RawTrialSource
    text_formats: dict[str, dict[str, str]] = field(default_factory=dict)  # the schedule's

    @property
    def key(self) -> str:
        return f"{self.subject}/{self.trial}"

    def raw_trial_ref(self) -> str:
        """The raw trial as sync.json names it: relative to the synced trial folder."""
        return self.source.raw_trial_ref(self.final_dir)

    @property
    def final_dir(self) -> Path:
        return Path(self.out) / self.subject / self.trial

    @property
    def cache_dir(self) -> Path:
        return Path(self.out) / CACHE_DIR / self.subject / self.trial


@dataclass
class TrialResult:
    """What became of one trial."""

    subject: str
    trial: str
    spec: dict[str, Any] | None
    status: str  # ok | failed | skipped
    action: str  # synced | up-to-date | failed | no raw data
    reasons: list[str] = field(default_factory=list)
    source_subject: str = ""  # the subject and trial as raw/ names them
    source_trial: str = ""
    source_path: str = ""  # the raw trial, relative to raw/ (`S01.zip!/T01` inside a zip)

    @property
    def renamed(self) -> bool:
        """Whether raw/ names the trial otherwise than its canonical SXX/TYY."""
        return (self.source_subject, self.source_trial) != (self.subject, self.trial)


@dataclass
class SyncSummary:
    """The outcome of `sync_acquisition`."""

    raw: Path
    out: Path
    results: list[TrialResult]
    pooled: dict[str, Any] | None

    @property
    def ok(self) -> int:
        return sum(r.status == "ok" for r in self.results)

    @property
    def failed(self) -> int:
        return sum(r.status == "failed" for r in self.results)

    @property
    def skipped(self) -> int:
        return sum(r.status == "skipped" for r in self.results)

    @property
    def all_ok(self) -> bool:
        """No trial failed."""
        return self.failed == 0

    @property
    def index_path(self) -> Path:
        return self.out / contracts.INDEX_FILE


# -- inputs and discovery ----------------------------------------------------------------------


def _file_stamp(path: Path) -> dict[str, Any]:
    stat = path.stat()
    if stat.st_size <= _HASHED_MAX_BYTES:
        return {"sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "size": stat.st_size}
    return {"size": stat.st_size, "mtime_ns": stat.st_mtime_ns}


def input_stamp(job: TrialJob) -> dict[str, Any]:
    """What a rerun compares: the version, the options and a stamp of every input file."""
    root = Path(job.raw)
    files = {
        os.path.relpath(path, root): _file_stamp(path) for path in job.source.input_files(job.key)
    }
    return {"version": SYNC_VERSION, "options": job.options, "files": files}


@dataclass(frozen=True)
class FoundTrial:
    """A trial found in raw/: canonical ids, schedule row, its source and names in raw/."""

    subject: str
    trial: str
    spec: dict[str, Any] | None
    names: SourceNames
    source: RawTrialSource | None  # None only with `error`: a schedule row with no trial
    error: str | None = None  # why it cannot be synced (its schedule did not match)
    # role -> {"file", "format"}: how the lab's text files were read (the schedule's)
    text_formats: dict[str, dict[str, str]] = field(default_factory=dict)


def _schedule(
    raw: Path, names: Sequence[str], circuits: Sequence[str]
) -> tuple[Path | None, CanonicalSchedule | None, str | None]:
    """The subject's schedule (raw/<name>/schedule.csv, first found), its rows, or why not."""
    for name in names:
        path = raw / name / contracts.SCHEDULE_FILE
        if path.exists():
            try:
                return path, read_canonical_schedule(path, circuits), None
            except WalkitError as exc:
                return path, None, exc.one_line()
    return None, None, None


def _subject_trials(raw: Path, subject: RawSubject, circuits: Sequence[str]) -> list[FoundTrial]:
    """A subject's trials with their schedule rows attached; what does not pair is named."""
    sources = subject.list_trials()
    trials = {
        canonical: FoundTrial(subject.canonical, canonical, None, source.names, source)
        for canonical, source in sources.items()
    }
    folders = list(dict.fromkeys((subject.canonical, subject.name)))
    path, schedule, error = _schedule(raw, folders, circuits)
    if error is not None:
        return [replace(found, error=error) for _, found in sorted(trials.items())]
    if path is None or schedule is None:
        return [found for _, found in sorted(trials.items())]
    lone_trials, lone_rows = unmatched_reasons(
        schedule, {c: f.names.trial for c, f in trials.items()}, path, str(raw / subject.entry)
    )
    formats = {
        "schedule": {
            "file": os.path.relpath(path, raw),
            "format": schedule.text_format.describe(),
        }
    }
    out: list[FoundTrial] = []
    for canonical, found in sorted(trials.items()):
        spec = schedule.rows.get(canonical)
        out.append(
            replace(
                found,
                spec=None if spec is None else asdict(spec),
                error=lone_trials.get(canonical),
                text_formats=formats,
            )
        )
    for canonical, reason in sorted(lone_rows.items()):
        written = schedule.written[canonical]  # the lab's name for it, never a made-up one
        source = subject.unrecorded(written)
        names = SourceNames(subject.name, written, f"{subject.name}/{written}")
        out.append(
            FoundTrial(
                subject.canonical,
                canonical,
                asdict(schedule.rows[canonical]),
                names if source is None else source.names,
                source,
                error=reason if source is None else None,
                text_formats=formats,
            )
        )
    return out


def _circuits(config: AcquisitionConfig) -> tuple[str, ...]:
    if config.circuits:
        return config.circuits
    return tuple(circuit.name for circuit in load_protocol().circuits)


def discover(raw: Path, options: SourceOptions | None = None) -> list[FoundTrial]:
    """The trials of an acquisition under canonical names, in subject and trial order.

    Each kind of raw source (sources.py `SOURCE_KINDS`) lists its subjects: bag subject
    folders (`S01`, or any numbered folder holding numbered trial folders with a bag) with
    their trial folders and the schedule's rows; WALKit folder exports (a folder or zip holding
    start stamps) with their trials. Names map to `SXX/TYY` by their number (naming.py); a
    schedule row matches the trial of its number.

    Args:
        raw: The acquisition folder.
        options: Each kind's options (sources.read_source_options); None reads them from
            raw/acquisition.toml (`[export]`: the export layout).

    Raises:
        InputMissingError: raw/ is missing or has no subject.
        NamingError: Two subjects or trials that map to one canonical name.
        ExportError: an export cannot be listed.
    """
    hint = "run `walkit-data simulate --out raw/` or point to your acquisition"
    if not raw.is_dir():
        raise InputMissingError(f"raw acquisition folder not found: {hint}", path=raw)
    config = AcquisitionConfig.load(raw)
    subjects = find_raw_subjects(raw, read_source_options(raw) if options is None else options)
    check_unique([(s.name, s.canonical) for s in subjects], what="subjects", path=raw)
    if not subjects:
        raise InputMissingError(
            f"no subject folders (S01, ...) or WALKit exports in the acquisition: {hint}", path=raw
        )
    circuits = _circuits(config)
    found: list[FoundTrial] = []
    for subject in subjects:
        found += _subject_trials(raw, subject, circuits)
    found.sort(key=lambda f: (f.subject, f.trial))
    return found


# -- pass 1: read ------------------------------------------------------------------------------


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def build_frames(
    walker: WalkerStreams, config: AcquisitionConfig
) -> tuple[pa.Table, dict[str, CameraTiming]]:
    """frames.parquet without the Xsens columns: camera rows, references, walker signals.

    Args:
        walker: the trial's streams (each camera message's reference given by its source).
        config: rates.

    Returns:
        The frame table and the timing analysis of each camera stream.

    Raises:
        SyncError: no camera frames at all.
    """
    timings = {
        key: analyse_camera(stream, config.camera_rate_hz)
        for key, stream in walker.cameras.items()
        if len(stream)
    }
    primary = "rgb" if "rgb" in timings else "depth" if "depth" in timings else None
    if primary is None:
        raise SyncError("no camera frames in the bag")
    table = timings[primary].columns
    t = table["t_ns"].astype(np.int64)
    refs: dict[str, list[str | None]] = {}
    for key in ("rgb", "depth"):
        if key not in timings:
            refs[key] = [None] * len(t)
            continue
        other = timings[key].columns
        given = walker.camera_refs[key]
        names = [given[int(n)] for n in other["index"]]
        if key == primary:
            refs[key] = list(names)
            continue
        tolerance = int(0.5 * NS_PER_S / config.camera_rate_hz)
        match = match_nearest(t, other["t_ns"].astype(np.int64), tolerance)
        refs[key] = [names[m] if m >= 0 else None for m in match]
    frames = pa.table(
        {
            "frame_index": columns.from_numpy(np.arange(len(t), dtype=np.int64)),
            "t_ns": columns.from_numpy(t),
            "rx_ns": columns.from_numpy(table["rx_ns"], np.int64),
            "rgb_ref": columns.from_strings(refs["rgb"]),
            "depth_ref": columns.from_strings(refs["depth"]),
            "gap_before": columns.from_numpy(table["gap_before"], np.int32),
            "duplicate": columns.from_numpy(table["duplicate"], np.bool_),
            "v_ref": columns.from_numpy(resample.hold(walker.cmd_t, walker.cmd_v, t)),
            "w_ref": columns.from_numpy(resample.hold(walker.cmd_t, walker.cmd_w, t)),
            "v_odom": columns.from_numpy(resample.interpolate(walker.odom_t, walker.odom_v, t)),
            "w_odom": columns.from_numpy(resample.interpolate(walker.odom_t, walker.odom_w, t)),
        }
    )
    return frames, timings


def _base_events(walker: WalkerStreams) -> resample.Events:
    return resample.merge_events(
        resample.press_events(walker.joy_t, walker.joy_buttons),
        resample.reference_events(walker.cmd_t, walker.cmd_v, walker.cmd_w),
        resample.trigger_events(walker.trigger_t, walker.trigger_edges),
    )


def _triggers(walker: WalkerStreams, warnings: list[str]) -> tuple[int | None, int | None]:
    starts = [
        int(t) for t, e in zip(walker.trigger_t, walker.trigger_edges, strict=True) if e == "start"
    ]
    stops = [
        int(t) for t, e in zip(walker.trigger_t, walker.trigger_edges, strict=True) if e == "stop"
    ]
    others = sorted({e for e in walker.trigger_edges if e not in ("start", "stop")})
    if others:
        warnings.append(f"trigger edges with unknown frame_id ignored: {', '.join(others)}")
    if len(starts) > 1:
        warnings.append(f"{len(starts)} start triggers: the first is used")
    if len(stops) > 1:
        warnings.append(f"{len(stops)} stop triggers: the last is used")
    start = min(starts) if starts else None
    stop = max(stops) if stops else None
    if start is None:
        warnings.append("no start trigger in the bag")
    if stop is None:
        warnings.append("no stop trigger in the bag: drift from the motion and its prior only")
    if start is not None and stop is not None and stop <= start:
        warnings.append("stop trigger not after the start trigger: ignored")
        stop = None
    return start, stop


def _pelvis_velocity(xsens: XsensStreams) -> tuple[np.ndarray, np.ndarray] | None:
    ch = xsens.channels
    if "Pelvis_velocity_x" in ch and "Pelvis_velocity_y" in ch:
        return ch["Pelvis_velocity_x"], ch["Pelvis_velocity_y"]
    if "Pelvis_position_x" in ch and xsens.n_frames > 2:
        s = xsens.time_s
        return np.gradient(ch["Pelvis_position_x"], s), np.gradient(ch["Pelvis_position_y"], s)
    return None


def stage_trial(job: TrialJob) -> str:
    """Pass 1 for one trial: read its raw files once into the trial cache.

    Returns:
        "reused" when the cache matched the inputs, else "read".

    Raises:
        WalkitError: unreadable or incomplete raw trial (the message names file and trial).
    """
    stamp = input_stamp(job)
    cache = job.cache_dir
    if _cache_matches(job, stamp):
        return "reused"  # written only after the guards passed with these options
    config = AcquisitionConfig.load(Path(job.raw))
    read = job.source.read(config, trial=job.key)
    walker, xsens = read.walker, read.xsens
    warnings = list(walker.warnings) + [f"xsens: {w}" for w in xsens.warnings]
    frames, timings = build_frames(walker, config)
    for timing in timings.values():
        warnings.extend(timing.warnings)
    events = _base_events(walker)
    evidence = _trial_evidence(job, walker, xsens, frames, warnings)
    # Before the cache is written: a recording that is not the trial's must not be pooled.
    duration = _check_recording(evidence, guards.GuardOptions.from_options(job.options), warnings)
    # Streams that contradict each other are not one trial's recording: refused before pooling.
    checked = consistency.check_trial(
        consistency.TrialStreams.of(
            evidence, walker, xsens, job.spec, _pelvis_velocity(xsens),
            turn_angle_deg=config.turn_angle_deg,
        ),
        config.waivers.for_trial(job.key, _source_key(job)),
        where=Path(job.raw) / job.source.names.path,
    )  # fmt: skip
    payload = {
        "schema_version": SCHEMA_VERSION,
        "inputs": stamp,
        "evidence": evidence.to_json(),
        "camera": {key: timing.report() for key, timing in timings.items()},
        "camera_topics": {key: stream.topic for key, stream in walker.cameras.items()},
        "camera_msgtypes": walker.camera_msgtypes,
        "message_counts": walker.counts,
        "bag": {"path": read.bag_ref, "format": walker.bag_format},
        "raw_trial": job.raw_trial_ref(),
        "xsens": {
            "frames": xsens.n_frames,
            "rate_hz": xsens.frame_rate,
            "truncated": xsens.truncated,
            # where the foot contacts came from; None: unavailable, lh lt rh rt are -1
            "contacts": read.contacts_source,
        },
        "xsens_contacts": xsens.contacts is not None,
        "duration_check": None if duration is None else duration.to_json(),
        "consistency": checked,
        "warnings": warnings,
        "text_formats": read.text_formats,
    }
    missing = [record.to_json() for record in (*walker.missing, *xsens.missing)]
    if missing:  # only then: the trial cache and sync.json of clean inputs are as before
        payload["missing_values"] = missing
    with atomic_dir(cache) as tmp:
        for table, name in ((frames, _BASE_FRAMES), (events.to_arrow(), _BASE_EVENTS)):
            columns.write_ipc(table, tmp / name)
        columns.write_ipc(_own_table(xsens), tmp / _XSENS_OWN)
        # private to sync: compact JSON (the C encoder; an indent would take the Python one)
        (tmp / _EVIDENCE).write_text(json.dumps(payload, default=_json_default) + "\n")
    return "read"


def _cache_matches(job: TrialJob, stamp: dict[str, Any]) -> bool:
    """Whether the trial cache was written from these inputs and options (and is whole)."""
    cache = job.cache_dir
    cached = _read_json(cache / _EVIDENCE)
    return (
        not job.force
        and cached is not None
        and cached.get("inputs") == stamp
        and all((cache / name).exists() for name in (_BASE_FRAMES, _BASE_EVENTS, _XSENS_OWN))
    )


def _trial_evidence(
    job: TrialJob,
    walker: WalkerStreams,
    xsens: XsensStreams,
    frames: pa.Table,
    warnings: list[str],
) -> TrialEvidence:
    """The trial's clock evidence: triggers, the motion fit, the recording's extent."""
    start, stop = _triggers(walker, warnings)
    velocity = _pelvis_velocity(xsens)
    motion = None
    prior = start if start is not None else int(walker.odom_t[0]) if walker.odom_t.size else 0
    if velocity is not None and walker.odom_t.size:
        motion = fit_motion(
            xsens.time_s,
            velocity[0],
            velocity[1],
            walker.odom_t,
            walker.odom_v,
            walker.odom_w,
            prior,
        )
    if motion is None:
        warnings.append("no motion evidence for the clock (no pelvis velocity or no walking)")
    first_ns, last_ns = _walker_span(walker, frames)
    return TrialEvidence(
        key=job.key,
        subject=job.subject,
        trigger_start_ns=start,
        trigger_stop_ns=stop,
        rec_date_ms=xsens.rec_date_ms,
        n_frames=xsens.n_frames,
        rate_hz=xsens.frame_rate,
        duration_s=float(xsens.time_s[-1]) if xsens.n_frames else 0.0,
        bag_start_ns=int(walker.odom_t[0]) if walker.odom_t.size else None,
        motion=motion,
        mvnx_truncated=xsens.truncated,
        xsens_file=str(xsens.path),
        walker_file=str(walker.bag_path),
        walker_first_ns=first_ns,
        walker_last_ns=last_ns,
    )


def _check_recording(
    evidence: TrialEvidence, guard_options: guards.GuardOptions, warnings: list[str]
) -> synced.DurationCheck | None:
    """Refuse a recording that is not the trial's (its length, its stop edge); the length check.

    Raises:
        GuardError: the recording's length or drift at the stop edge is beyond its allowance.
    """
    duration = guards.check_duration(evidence, guard_options)
    # The user says the recording may not end on the stop edge: the edge then bounds nothing.
    evidence.duration_mismatch_accepted = guard_options.allow_duration_mismatch
    if duration is not None and duration.accepted_by_option:
        warnings.append(
            f"xsens: the recording lasts {duration.xsens_s:.1f} s, the trial's "
            f"{duration.reference} {duration.reference_s:.1f} s: accepted by "
            "--allow-duration-mismatch (the stop trigger is not used for the drift)"
        )
    guards.check_stop_drift(evidence, guard_options)
    return duration


def _walker_span(walker: WalkerStreams, frames: pa.Table) -> tuple[int | None, int | None]:
    """First and last walker-clock time of the recording: camera frames and walker topics."""
    parts = [
        array
        for array in (
            columns.to_numpy(frames.column("t_ns")).astype(np.int64),
            walker.odom_t,
            walker.cmd_t,
            walker.joy_t,
            walker.trigger_t,
        )
        if array.size
    ]
    if not parts:
        return None, None
    return min(int(a.min()) for a in parts), max(int(a.max()) for a in parts)


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


# -- pass 2: finish ----------------------------------------------------------------------------


@dataclass(frozen=True)
class FinishJob:
    """Pass 2 of one trial: its job and the acquisition's pooled clock constants."""

    job: TrialJob
    pooled: dict[str, Any]
    pooled_digest: str
    recording_date: dict[str, Any] | None = None  # the acquisition-wide check's verdict


def _pooled_from_json(data: dict[str, Any]) -> PooledClock:
    return PooledClock(**data)


def _own_table(xsens: XsensStreams) -> pa.Table:
    # The Xsens columns on the suit's own clock, as Arrow (wide: no pandas round trip).
    own: dict[str, Any] = {"frame": xsens.frame, "time_s": xsens.time_s}
    for column in contracts.CONTACT_COLUMNS:
        own[column] = (
            np.full(xsens.n_frames, -1, dtype=np.int8)
            if xsens.contacts is None
            else xsens.contacts[column].astype(np.int8)
        )
    own.update(xsens.channels)
    return pa.table({name: columns.from_numpy(values) for name, values in own.items()})


def _contact_warnings(
    time_s: np.ndarray, contacts: dict[str, np.ndarray], rate_hz: float
) -> list[str]:
    # A stretch with no foot on the ground while walking is a detection dropout, not a jump.
    if time_s.size == 0:
        return []
    states = np.column_stack([contacts[c] for c in contracts.CONTACT_COLUMNS])
    if (states < 0).all():
        return []
    none = (states == 0).all(axis=1)
    warnings = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], none.astype(np.int8), [0]])))
    for first, end in zip(edges[::2], edges[1::2], strict=True):
        length_s = (end - first) / rate_hz
        if length_s >= 0.4:
            t0 = float(time_s[first])
            warnings.append(
                f"xsens: no foot contact for {length_s:.2f} s from Xsens time {t0:.2f} s "
                "(contact detection dropout)"
            )
    return warnings


def finish_trial(item: FinishJob) -> str:
    """Pass 2 for one trial: solve its clock, write its final folder atomically.

    Returns:
        "up-to-date" when the final folder already matched, else "synced".

    Raises:
        WalkitError: the cache is missing or the clock cannot be solved.
    """
    job = item.job
    cache = job.cache_dir
    payload = _read_json(cache / _EVIDENCE)
    if payload is None:
        raise SyncError("trial cache missing; rerun sync", path=cache, trial=job.key)
    final = job.final_dir
    checks = consistency.section(payload.get("consistency", []), item.recording_date)
    if _final_matches(item, payload, checks):
        return "up-to-date"
    evidence = TrialEvidence.from_json(payload["evidence"])
    solution = solve_trial(evidence, _pooled_from_json(item.pooled))
    guard_options = guards.GuardOptions.from_options(job.options)
    guards.check_drift(evidence, solution, guard_options)
    on_clock = _on_walker_clock(cache, solution.model, float(payload["xsens"]["rate_hz"]))
    gait = (
        resample.contact_events(on_clock.t_x, on_clock.contacts)
        if payload["xsens_contacts"]
        else None
    )
    events = resample.merge_events(on_clock.base_events, *([gait] if gait is not None else []))
    warnings = _finish_warnings(payload, solution, on_clock) + consistency.waiver_warnings(checks)
    sync = _sync_json(item, payload, solution, guard_options, warnings, checks)
    frame_columns = [
        "frame_index", "t_ns", "rx_ns", "rgb_ref", "depth_ref", "gap_before", "duplicate",
        "v_ref", "w_ref", "v_odom", "w_odom", *contracts.CONTACT_COLUMNS,
    ]  # fmt: skip
    if not is_synced_trial(final):
        raise SyncError("holds files sync did not write (no sync.json); left as is", path=final,
                        trial=job.key)  # fmt: skip
    with atomic_dir(final, keep=_kept_on_resync) as tmp:
        keys = (job.subject, job.trial)
        frames = on_clock.frames.select(frame_columns)
        _write_parquet(columns.for_queries(frames, *keys), tmp / contracts.FRAMES_FILE)
        _write_parquet(columns.for_queries(events.to_arrow(), *keys), tmp / contracts.EVENTS_FILE)
        _write_parquet(columns.for_queries(on_clock.xsens, *keys), tmp / contracts.XSENS_FILE)
        synced.dump(sync, tmp)
    return "synced"


def _final_matches(
    item: FinishJob, payload: dict[str, Any], checks: dict[str, synced.ConsistencyCheck]
) -> bool:
    """Whether the final folder was written from these inputs, pooled constants and consistency
    verdicts (whole)."""
    job = item.job
    final = job.final_dir
    try:
        existing = synced.load(final)
    except FormatError:  # none yet, or not one this sync can read: written again
        return False
    return (
        not job.force
        and existing.inputs == payload["inputs"]
        and existing.pooled_digest == item.pooled_digest
        and existing.consistency == checks
        and all(
            (final / name).exists()
            for name in (contracts.FRAMES_FILE, contracts.EVENTS_FILE, contracts.XSENS_FILE)
        )
    )


@dataclass
class _OnWalkerClock:
    """A trial's cached tables with the Xsens recording put on the walker's clock."""

    frames: pa.Table  # with the foot contacts at each camera frame
    xsens: pa.Table  # with t_ns
    base_events: resample.Events
    t_x: np.ndarray  # each Xsens frame's walker time
    time_s: np.ndarray  # each Xsens frame's own time
    contacts: dict[str, np.ndarray]  # column -> the Xsens frames' states
    rate_hz: float


def _on_walker_clock(cache: Path, model: ClockModel, rate_hz: float) -> _OnWalkerClock:
    """Read the trial cache and map the Xsens frames (and their contacts) onto camera frames."""
    frames = columns.read_ipc(cache / _BASE_FRAMES)
    base_events = resample.Events.from_arrow(columns.read_ipc(cache / _BASE_EVENTS))
    own = columns.read_ipc(cache / _XSENS_OWN)
    time_s = columns.to_numpy(own.column("time_s"))
    t_x = model.walker_ns(time_s)
    xsens = own.add_column(1, "t_ns", columns.from_numpy(t_x, np.int64))
    period = NS_PER_S / rate_hz
    t_frames = columns.to_numpy(frames.column("t_ns")).astype(np.int64)
    contacts = {}
    for column in contracts.CONTACT_COLUMNS:
        states = columns.to_numpy(own.column(column)).astype(np.int8)
        frames = frames.append_column(
            column, columns.from_numpy(resample.state_at(t_x, states, t_frames, period))
        )
        contacts[column] = states
    return _OnWalkerClock(frames, xsens, base_events, t_x, time_s, contacts, rate_hz)


def _finish_warnings(
    payload: dict[str, Any], solution: ClockSolution, on_clock: _OnWalkerClock
) -> list[str]:
    """The trial's warnings: those of pass 1, the clock's, the contacts' and the drift's."""
    model = solution.model
    warnings = (
        list(payload["warnings"])
        + solution.warnings
        + _contact_warnings(on_clock.time_s, on_clock.contacts, on_clock.rate_hz)
    )
    if not payload["xsens_contacts"]:
        warnings.append("xsens: the export has no foot contacts (lh lt rh rt are -1)")
    if abs(model.xsens_clock_ppm) > guards.MAX_DRIFT_PPM:
        warnings.append(
            f"xsens: clock drift {model.xsens_clock_ppm:+.0f} ppm, beyond +-"
            f"{guards.MAX_DRIFT_PPM:g} ppm: accepted by --allow-clock-drift-ppm"
        )
    return warnings


def _sync_json(
    item: FinishJob,
    payload: dict[str, Any],
    solution: ClockSolution,
    guard_options: guards.GuardOptions,
    warnings: list[str],
    checks: dict[str, synced.ConsistencyCheck],
) -> synced.SyncRecord:
    """sync.json of one trial (internals.md), from the trial cache and the solved clock."""
    job = item.job
    model = solution.model
    cache = Fields(payload, path=job.cache_dir / _EVIDENCE, trial=job.key)
    text_formats = {
        **cache.by_name("text_formats", synced.TextFileFormat.read),
        **Fields({"text_formats": job.text_formats}).by_name(
            "text_formats", synced.TextFileFormat.read
        ),
    }
    return synced.SyncRecord(
        schema_version=SCHEMA_VERSION,
        subject=job.subject,
        trial=job.trial,
        raw_trial=payload.get("raw_trial", job.raw_trial_ref()),
        source=synced.RawNames(job.source.names.subject, job.source.names.trial),
        inputs=payload["inputs"],
        pooled_digest=item.pooled_digest,
        xsens_start_ns=model.xsens_start_ns,
        xsens_clock_ppm=model.xsens_clock_ppm,
        method=solution.method,
        uncertainty=synced.ClockUncertainty(solution.start_sd_ms, solution.ppm_sd),
        evidence=solution.evidence,
        camera=synced.CameraHealth.of_streams(
            cache.by_name("camera", synced.CameraStreamHealth.read),
            topics=cache.string_map("camera_topics"),
            msgtypes=cache.string_map("camera_msgtypes"),
        ),
        xsens=cache.record("xsens", synced.XsensRecording.read),
        bag=cache.record("bag", synced.WalkerBag.read),
        message_counts=cache.integer_map("message_counts"),
        warnings=tuple(warnings),
        guards=guards.report(
            guard_options, cache.record("duration_check", synced.DurationCheck.read), solution
        ),
        schedule=None if job.spec is None else synced.ScheduleRow.read(Fields(job.spec)),
        consistency=checks,
        # how each lab text file was read: its encoding, line ends, separator and decimal mark
        text_formats=text_formats,
        missing_values=(
            cache.records("missing_values", synced.MissingValuesRecord.read)
            if cache.has("missing_values")
            else None
        ),
    )


def _write_parquet(table: pa.Table, path: Path) -> None:
    # Dictionary encoding only where it pays (strings); floats and ints are written plain.
    strings = [f.name for f in table.schema if pa.types.is_large_string(f.type)]
    pq.write_table(table, path, use_dictionary=strings or False)


# -- the stage ---------------------------------------------------------------------------------


def _remove_outputs(out: Path, subject: str, trial: str) -> None:
    # A trial that fails now must not leave an older run's outputs looking valid; what a person
    # put into the trial folder stays. sync.json goes last: until then the folder is sync's.
    shutil.rmtree(out / CACHE_DIR / subject / trial, ignore_errors=True)
    final = out / subject / trial
    if not (final.is_dir() and is_synced_trial(final)):
        return
    ours = [e for e in final.iterdir() if not _kept_on_resync(e.name)]
    for entry in sorted(ours, key=lambda e: e.name == contracts.SYNC_FILE):
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            entry.unlink(missing_ok=True)
    if any(final.iterdir()):  # still sync's trial folder, for the run that redoes it
        write_json(final / TRIAL_MARKER, {"schema_version": SCHEMA_VERSION, "stage": "sync"})
    else:
        final.rmdir()


# Derived from the synced files by label-qc: stale once the trial is synced again (they are
# computed afresh). Everything else in a synced trial that sync did not write (a person's
# notes, a review) is carried into the new folder.
_DROPPED_ON_RESYNC = frozenset(
    {contracts.FRAMES_FILE, contracts.EVENTS_FILE, contracts.XSENS_FILE, contracts.SYNC_FILE}
    | {contracts.LABELS_FILE, contracts.TRANSITIONS_FILE, contracts.LABELS_STAMP_FILE}
    | {TRIAL_MARKER}
)


def _kept_on_resync(name: str) -> bool:
    return name not in _DROPPED_ON_RESYNC and not is_temporary(name)  # not a killed write


def is_synced_trial(folder: Path) -> bool:
    """Whether sync may replace `folder`: absent, empty, or a synced trial.

    A synced trial has sync.json, or the marker a failed trial's folder keeps when a person's
    files are left in it.
    """
    if not folder.exists():
        return True
    return folder.is_dir() and (
        (folder / contracts.SYNC_FILE).is_file()
        or (folder / TRIAL_MARKER).is_file()
        or not any(folder.iterdir())
    )


def _digest(data: dict[str, Any]) -> str:
    text = json.dumps(data, sort_keys=True, default=_json_default)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _label(job: TrialJob) -> str:
    return job.key


def _finish_label(item: FinishJob) -> str:
    return item.job.key


def _reason(outcome: Outcome[Any, Any]) -> str:
    return outcome.error or "unknown error"


def sync_acquisition(
    raw: Path,
    out: Path,
    *,
    jobs: int = 1,
    force: bool = False,
    show_progress: bool = True,
    follow_lag_s: float = DEFAULT_FOLLOW_LAG_S,
    max_drift_ppm: float = guards.MAX_DRIFT_PPM,
    allow_duration_mismatch: bool = False,
    export_layout: Path | None = None,
) -> SyncSummary:
    """Sync every trial of a raw acquisition into `out`.

    Args:
        raw: the raw acquisition folder (docs/contracts.md).
        out: the synced folder to write (docs/contracts.md).
        jobs: worker processes.
        force: redo every trial even when its outputs are up to date.
        show_progress: draw progress bars.
        follow_lag_s: the pelvis's lag behind the walker assumed when no recDate anchor fixes
            the absolute Xsens latency.
        max_drift_ppm: the largest Xsens clock drift accepted (`guards.py`: beyond it the
            recording is another trial's, or cut).
        allow_duration_mismatch: accept an Xsens recording whose length differs from the
            trial's beyond the allowance (its stop trigger is then not used for the drift).
        export_layout: a TOML file of `[export]` patterns for WALKit folder exports; its keys
            replace those of raw/acquisition.toml `[export]`.

    Returns:
        The per-trial outcome; `out/index.parquet` lists it too.

    Raises:
        InputMissingError: raw/ is missing or holds no subject.
        SyncError: raw/acquisition.toml is unreadable or holds an unknown key.
        NamingError: two sources map to one canonical SXX/TYY.
        ConfigKeyError: an `[export]` key nobody reads.
    """
    # Everything imported so far lives as long as the process: keep the collector from
    # rescanning it (and, with --jobs, from touching the pages forked workers share).
    gc.freeze()
    try:
        with own_output(
            Path(out),
            Stage.SYNC,
            inputs=[Path(raw)],
            force=force,
            recognise=lambda folder: (folder / contracts.INDEX_FILE).is_file(),
        ):
            return _sync(
                raw,
                out,
                jobs=jobs,
                force=force,
                show_progress=show_progress,
                follow_lag_s=follow_lag_s,
                guard_options=guards.GuardOptions(max_drift_ppm, allow_duration_mismatch),
                export_layout=export_layout,
            )
    finally:
        gc.unfreeze()


def _sync(
    raw: Path,
    out: Path,
    *,
    jobs: int,
    force: bool,
    show_progress: bool,
    follow_lag_s: float,
    guard_options: guards.GuardOptions,
    export_layout: Path | None,
) -> SyncSummary:
    raw = Path(raw)
    out = Path(out)
    # Under the output's lock: a stopped or killed run's temporaries are this stage's and stale.
    remove_stale_temporaries([out, *out.glob("S*/"), *(out / CACHE_DIR).glob("S*/")])
    found = discover(raw, read_source_options(raw, {"export": export_layout}))
    config = AcquisitionConfig.load(raw)  # a bad key fails the run once, not every trial
    config.waivers.check_trials(_trial_names(found), path=raw / contracts.ACQUISITION_FILE)
    options: dict[str, Any] = {"follow_lag_s": follow_lag_s, **asdict(guard_options)}
    results, todo = _plan(found, raw, out, force=force, options=options)
    staged = run_all(
        stage_trial, todo, jobs=jobs, description="sync: read", label=_label,
        show_progress=show_progress,
    )  # fmt: skip
    good: list[TrialJob] = []
    for outcome in staged:
        job = outcome.item
        if outcome.ok:
            good.append(job)
        else:
            _fail(results[job.key], _reason(outcome))
            _remove_outputs(Path(job.out), job.subject, job.trial)
    evidences = []
    for job in good:
        payload = _read_json(job.cache_dir / _EVIDENCE)
        if payload is None:
            _fail(results[job.key], f"{job.key}: trial cache unreadable")
            continue
        evidences.append(TrialEvidence.from_json(payload["evidence"]))
    dates = _check_recording_dates(evidences, good, results, config)
    evidences = [e for e in evidences if results[e.key].status == "ok"]  # the refused not pooled
    pooled = pool_evidence(evidences, follow_lag_s=follow_lag_s)
    pooled_json = asdict(pooled)
    digest = _digest(pooled_json)
    finish_items = [
        FinishJob(job, pooled_json, digest, dates.get(job.key))
        for job in good
        if results[job.key].status == "ok"
    ]
    finished = run_all(
        finish_trial, finish_items, jobs=jobs, description="sync: write",
        label=_finish_label, show_progress=show_progress,
    )  # fmt: skip
    for done in finished:
        job = done.item.job
        if done.ok:
            results[job.key].action = str(done.value)
        else:
            _fail(results[job.key], _reason(done))
            _remove_outputs(Path(job.out), job.subject, job.trial)
    ordered = [results[f"{item.subject}/{item.trial}"] for item in found]
    write_index(out, ordered)
    write_readme(out)
    return SyncSummary(raw=raw, out=out, results=ordered, pooled=pooled.to_json())


def _source_key(job: TrialJob) -> str:
    """The trial as raw/ names it (`Participant_1/Trial_1`): a waiver may name it so."""
    return f"{job.source.names.subject}/{job.source.names.trial}"


def _trial_names(found: Sequence[FoundTrial]) -> dict[str, str]:
    """Every name a waiver may give a trial (canonical, as raw/ names it) -> its canonical key."""
    names: dict[str, str] = {}
    for item in found:
        key = f"{item.subject}/{item.trial}"
        names[f"{item.names.subject}/{item.names.trial}"] = key
        names[key] = key
    return names


def _check_recording_dates(
    evidences: Sequence[TrialEvidence],
    jobs: Sequence[TrialJob],
    results: dict[str, TrialResult],
    config: AcquisitionConfig,
) -> dict[str, dict[str, Any]]:
    """The recording date check over the acquisition: a refused trial fails (before pooling).

    Returns:
        Trial key -> the check's verdict as JSON, for the trials it did not refuse.
    """
    verdicts = consistency.check_recording_dates(evidences)
    out: dict[str, dict[str, Any]] = {}
    for job in jobs:
        verdict = verdicts.get(job.key)
        if verdict is None:
            continue
        verdict = consistency.settle(verdict, config.waivers.for_trial(job.key, _source_key(job)))
        reason = consistency.refusal([verdict], job.key)
        if reason is None:
            out[job.key] = verdict.to_json()
            continue
        where = Path(job.raw) / job.source.names.path
        _fail(results[job.key], consistency.ConsistencyError(reason, path=where, trial=job.key)
              .one_line())  # fmt: skip
        _remove_outputs(Path(job.out), job.subject, job.trial)
    return out


def _plan(
    found: Sequence[FoundTrial], raw: Path, out: Path, *, force: bool, options: dict[str, Any]
) -> tuple[dict[str, TrialResult], list[TrialJob]]:
    """Each found trial's result so far, and the jobs of those to read.

    A trial that cannot be synced (its schedule did not match) fails, one with nothing to read
    is skipped: both lose an older run's outputs. The others become jobs; a source's own
    options (an export's layout) join the stage's in their input stamp.
    """
    results: dict[str, TrialResult] = {}
    todo: list[TrialJob] = []
    for item in found:
        names = item.names
        result = TrialResult(
            item.subject, item.trial, item.spec, "ok", "synced", source_subject=names.subject,
            source_trial=names.trial, source_path=names.path,
        )  # fmt: skip
        results[f"{item.subject}/{item.trial}"] = result
        source = item.source
        missing = None if source is None else source.missing()
        if item.error is not None or source is None:
            _fail(result, item.error or "no raw trial")
        elif missing is not None:
            result.status, result.action = "skipped", "no raw data"
            result.reasons.append(missing)
        else:
            job_options = {**options, **source.stamp_options()}
            todo.append(TrialJob(str(raw), str(out), item.subject, item.trial, item.spec, force,
                                 job_options, source, item.text_formats))  # fmt: skip
            continue
        _remove_outputs(out, item.subject, item.trial)
    return results, todo


def _fail(result: TrialResult, reason: str) -> None:
    result.status = "failed"
    result.action = "failed"
    result.reasons.append(reason)


def write_index(out: Path, results: Sequence[TrialResult]) -> None:
    """synced/index.parquet: one row per trial with its schedule, status, reasons and sources.

    `path` is the synced trial folder relative to synced/ (what later stages open);
    `source_subject`, `source_trial`, `source_path` are the names and the raw trial as raw/
    has them (`source_path` relative to raw/, `Participant_1.zip!/Trial_1` inside a zip).
    """
    rows: list[dict[str, Any]] = []
    for r in results:
        spec = r.spec or {}
        rows.append(
            {
                "subject": r.subject,
                "trial": r.trial,
                "path": f"{r.subject}/{r.trial}",
                "circuit": spec.get("circuit"),
                "direction": spec.get("direction"),
                "speed_mps": float(spec["speed_mps"]) if "speed_mps" in spec else np.nan,
                "status": r.status,
                "reasons": "; ".join(r.reasons),
                "source_subject": r.source_subject or r.subject,
                "source_trial": r.source_trial or r.trial,
                "source_path": r.source_path or f"{r.subject}/{r.trial}",
            }
        )
    names = [
        "subject", "trial", "circuit", "direction", "speed_mps", "status", "reasons",
        "path", "source_subject", "source_trial", "source_path",
    ]  # fmt: skip
    table = pa.table(
        {
            name: (
                columns.from_numpy([float(row[name]) for row in rows], np.float64)
                if name == "speed_mps"
                else columns.from_strings(
                    [None if row[name] is None else str(row[name]) for row in rows]
                )
            )
            for name in names
        }
    )
    with atomic_path(out / contracts.INDEX_FILE) as tmp:
        _write_parquet(table, tmp)


def trial_spec(spec: dict[str, Any] | None) -> TrialSpec | None:
    """The schedule row of a synced trial as a TrialSpec (None when it had none)."""
    return None if spec is None else TrialSpec(**spec)


__all__ = [
    "SyncSummary",
    "TrialResult",
    "WalkitError",
    "discover",
    "finish_trial",
    "input_stamp",
    "stage_trial",
    "sync_acquisition",
    "write_index",
]
