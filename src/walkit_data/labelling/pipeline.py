"""`label-qc`: label every synced trial, check it, and write the report (parallel, resumable)."""

from __future__ import annotations

import hashlib
import json
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from walkit_data.atomic import (
    atomic_path,
    remove_stale_temporaries,
    run_id,
    temporary_parts,
    write_bytes,
    write_json,
    write_text,
)
from walkit_data.contracts import (
    EVENTS_FILE,
    FRAMES_FILE,
    LABELS_FILE,
    LABELS_STAMP_FILE,
    NS_PER_MS,
    NS_PER_S,
    REVIEW_FILE,
    SCHEMA_VERSION,
    SYNC_FILE,
    TRANSITIONS_FILE,
    XSENS_FILE,
)
from walkit_data.errors import InputMissingError, WalkitError, storage_error
from walkit_data.formats.review import read_review
from walkit_data.formats.synced import SyncRecord
from walkit_data.labelling import checks, intervals, qc, report
from walkit_data.labelling.corrections import apply_review, misfit_findings, review_record
from walkit_data.labelling.errors import LabellingError
from walkit_data.labelling.labels import LabelParameters, TrialLabels, label_synced, write_labels
from walkit_data.labelling.qc import TRANSITION_NAMES, Finding, Thresholds, load_thresholds
from walkit_data.labelling.sources import is_fallback
from walkit_data.labelling.stamp import check_labels, remove_stamp, write_stamp
from walkit_data.labelling.trial import SyncedTrial, read_sync_json, read_synced_trial
from walkit_data.ownership import Stage, lock_folder, own_output, recorded_inputs
from walkit_data.parallel import run_all
from walkit_data.sync.errors import FrameDecodeError
from walkit_data.sync.index import ListedTrial, read_synced_index

if TYPE_CHECKING:
    from walkit_data.sync.frames import FrameReader

REPORT_VERSION = 6  # bump when the records or pages change, so reruns redo them
FAIL_ON = ("warn", "fail")
DEPTH_SAMPLES = 8  # depth frames decoded per trial to measure corruption
DEPTH_SATURATED_MM = 65000


@dataclass(frozen=True)
class QcSummary:
    """What `label_qc` did.

    Every trial index.parquet lists is counted once: labelled now, `reused` (done before, inputs
    unchanged), `failed` (sync failed it, its folder or a file is missing or unreadable, or
    labelling failed; `errors` holds each reason) or `skipped` (sync recorded no data for it).
    """

    out: Path
    trials: int
    verdicts: dict[str, int]
    reused: int
    errors: list[str]
    seconds: float
    index_html: Path
    qc_json: Path
    summary_md: Path
    records: list[dict[str, Any]] = field(default_factory=list, repr=False)
    skipped: int = 0
    acquisition: list[dict[str, Any]] = field(default_factory=list)  # stated once, not per trial

    @property
    def acquisition_verdict(self) -> str:
        """The worst acquisition-wide finding (PASS when there is none)."""
        return qc.worst([str(f["verdict"]) for f in self.acquisition])

    @property
    def failed(self) -> int:
        """Trials that could not be labelled (each has its reason in `errors`)."""
        return len(self.errors)

    @property
    def ok(self) -> int:
        """Trials labelled now (not reused, not failed)."""
        return self.trials - self.reused - self.failed

    def exit_code(self, fail_on: str) -> int:
        """1 when a trial failed or a trial's or the acquisition's verdict reaches `fail_on`
        ("warn" or "fail"), else 0."""
        bad = ("WARN", "FAIL") if fail_on == "warn" else ("FAIL",)
        reached = any(self.verdicts.get(v, 0) for v in bad) or self.acquisition_verdict in bad
        return 1 if self.failed or reached else 0


@dataclass(frozen=True)
class _Task:
    trial_dir: Path
    out: Path
    thresholds: Thresholds
    params: LabelParameters
    thumbnails: bool
    force: bool


def _page_name(subject: str, trial: str) -> str:
    return f"{subject}_{trial}"


def _stamp(task: _Task) -> str:
    h = hashlib.sha256()
    for name in (FRAMES_FILE, EVENTS_FILE, XSENS_FILE, SYNC_FILE):
        path = task.trial_dir / name
        st = path.stat() if path.exists() else None
        h.update(f"{name}:{st.st_size if st else -1}:{st.st_mtime_ns if st else -1};".encode())
    # The review by content: a new correction (or status) redoes this trial, and only it.
    review = task.trial_dir / REVIEW_FILE
    h.update(hashlib.sha256(review.read_bytes()).digest() if review.is_file() else b"no review")
    h.update(json.dumps(task.thresholds.as_dict(), sort_keys=True, default=str).encode())
    h.update(json.dumps(checks.registry_record()).encode())  # a new check redoes every trial
    h.update(repr(task.params).encode())
    h.update(f"report{REPORT_VERSION}:thumbs{task.thumbnails}".encode())
    return h.hexdigest()


def _process(task: _Task) -> dict[str, Any]:
    """Label, check and draw one trial; reuse the previous result when nothing changed."""
    trials_dir = task.out / "trials"
    subject, trial_name = task.trial_dir.parent.name, task.trial_dir.name
    name = _page_name(subject, trial_name)
    cache = trials_dir / f"{name}.json"
    _remove_own_temporaries(task.trial_dir)
    stamp = _stamp(task)
    if not task.force and cache.is_file():
        try:
            cached = json.loads(cache.read_text(encoding="utf-8"))
        except ValueError:
            cached = {}
        outputs = [trials_dir / f"{name}.html", trials_dir / f"{name}.png"]
        if (
            cached.get("stamp") == stamp
            and all(p.is_file() for p in outputs)
            and _labels_as_stamped(task.trial_dir)
        ):
            record: dict[str, Any] = cached["record"]
            record["reused"] = True
            return record

    remove_stamp(task.trial_dir)  # until checked again, nothing vouches for the old labels
    trial = read_synced_trial(task.trial_dir)
    review = read_review(task.trial_dir)  # a malformed review.json fails this trial only
    reviewed = apply_review(label_synced(trial, task.params), review)
    labels = reviewed.labels
    write_labels(task.trial_dir, labels)

    thumbs: list[dict[str, str]] = []
    note = None
    depth_pct = None
    if task.thumbnails:
        thumbs, depth_pct, note = _camera(trial, labels, trials_dir, name)
    findings = qc.check_trial(trial, labels, task.thresholds, depth_pct)
    findings += misfit_findings(reviewed)
    write_stamp(task.trial_dir, review, qc.trial_verdict(findings))  # these labels, checked

    from walkit_data.labelling.plots import plot_timeline  # matplotlib only when drawing

    png = trials_dir / f"{name}.png"
    with atomic_path(png) as tmp:
        plot_timeline(trial, labels, tmp)
    record = _record(trial, labels, findings, task)
    record["review"] = review_record(review, reviewed, int(trial.frames["t_ns"].iloc[0]))
    record["row"]["review"] = review.status if review is not None else None
    if "state" in record["review"]:  # REVIEWED / REJECTED: a person looked
        record["row"]["state"] = record["review"]["state"]
    record["timeline"] = png.name
    record["thumbnails"] = thumbs
    record["thumbnail_note"] = note
    write_text(trials_dir / f"{name}.html", report.trial_page(record))
    write_json(cache, {"schema_version": SCHEMA_VERSION, "stamp": stamp, "record": record})
    record["reused"] = False
    return record


def _labels_as_stamped(trial_dir: Path) -> bool:
    """Whether the trial's labels are the ones label-qc wrote and checked (stamp.py)."""
    try:
        check_labels(trial_dir)
    except WalkitError:
        return False
    return True


def _remove_own_temporaries(trial_dir: Path) -> None:
    """Remove what a killed label-qc left of this trial's own files in its synced folder.

    Only walkit-data temporaries (`atomic.temporary_parts`: `.<file>.walkit-<run>.<token>.tmp`)
    of other runs whose target is labels.parquet, transitions.parquet or labels.json: the
    folder is sync's and a person's too, and nothing else in it is touched. Called by the task
    that rewrites the trial, under synced/'s lock, so no other run can be writing them; this
    run's own are the cluster's (`atomic.remove_run_temporaries`). The report folder's are
    removed once per run (`remove_stale_temporaries`).
    """
    current = run_id()
    for leftover in trial_dir.glob(".*.tmp"):
        parts = temporary_parts(leftover.name)
        if (
            parts is not None
            and parts[1] != current
            and parts[0] in (LABELS_FILE, TRANSITIONS_FILE, LABELS_STAMP_FILE)
            and leftover.is_file()
            and not leftover.is_symlink()
        ):
            leftover.unlink(missing_ok=True)


def _camera(
    trial: SyncedTrial, labels: TrialLabels, trials_dir: Path, name: str
) -> tuple[list[dict[str, str]], float | None, str | None]:
    """Thumbnails at each final transition and the depth corruption of a few sampled frames."""
    frames = trial.frames
    if "rgb_ref" not in frames.columns or frames["rgb_ref"].isna().all():
        return [], None, "the synced frames carry no image references"
    t = frames["t_ns"].to_numpy(np.int64)
    wanted: dict[str, str] = {}
    for est in labels.estimates:
        i = min(int(np.searchsorted(t, est.final_ns)), len(t) - 1)
        ref = frames["rgb_ref"].iloc[i]
        if isinstance(ref, str):
            wanted[ref] = (
                f"{TRANSITION_NAMES[est.index]} (frame {int(frames['frame_index'].iloc[i])}, "
                f"{est.origin})"
            )
    depth_refs: list[str] = []
    if "depth_ref" in frames.columns:
        valid = frames["depth_ref"].dropna()
        if len(valid):
            pick = np.linspace(0, len(valid) - 1, min(DEPTH_SAMPLES, len(valid))).astype(int)
            depth_refs = [str(valid.iloc[i]) for i in pick]
    try:
        from walkit_data.sync import FrameReader
    except (ImportError, AttributeError) as exc:
        return [], None, f"thumbnails need walkit_data.sync.FrameReader ({exc})"
    import cv2

    thumbs: list[dict[str, str]] = []
    invalid: list[float] = []
    try:
        with FrameReader(trial.path) as reader:
            for ref, image in _read_frames(reader, frames, [*wanted, *depth_refs], trial.name):
                if ref in wanted and image.ndim == 3:
                    k = len(thumbs)
                    ok, buf = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
                    if ok:
                        file = f"{name}_t{k}.png"
                        write_bytes(trials_dir / file, buf.tobytes())
                        thumbs.append({"src": file, "caption": wanted[ref]})
                if ref in depth_refs and image.ndim == 2:
                    bad = (image == 0) | (image >= DEPTH_SATURATED_MM)
                    invalid.append(float(bad.mean()))
    except LabellingError:
        raise  # an undecodable frame fails the trial
    except (WalkitError, OSError, ValueError) as exc:
        if storage_error(exc) is not None:  # a full or read-only report folder stops the run
            raise
        return thumbs, None, f"camera frames unreadable: {exc}"
    depth = 100.0 * float(np.mean(invalid)) if invalid else None
    return thumbs, depth, None


def _read_frames(
    reader: FrameReader, frames: pd.DataFrame, refs: list[str], trial: str
) -> Iterator[tuple[str, npt.NDArray[Any]]]:
    """The reader's frames; an undecodable one fails the trial, named by its frame index."""
    try:
        yield from reader.read(refs)
    except FrameDecodeError as exc:
        columns = [c for c in ("rgb_ref", "depth_ref") if c in frames.columns]
        hit = frames["frame_index"][frames[columns].eq(exc.ref).any(axis=1)]
        index = str(int(hit.iloc[0])) if len(hit) else "?"
        raise LabellingError(
            f"camera frame {index} cannot be decoded ({exc.reason})", path=exc.path, trial=trial
        ) from exc


def _record(
    trial: SyncedTrial, labels: TrialLabels, findings: list[Finding], task: _Task
) -> dict[str, Any]:
    by = {f.check: f for f in findings}
    schedule = trial.sync.schedule
    t0 = int(trial.frames["t_ns"].iloc[0])

    def rel(x: int | None, ref: int) -> float | None:
        return None if x is None else (x - ref) / NS_PER_MS

    transitions = [
        {
            "index": e.index,
            "name": TRANSITION_NAMES[e.index],
            "from_label": e.from_label,
            "to_label": e.to_label,
            "final_ns": e.final_ns,
            "final_s": round((e.final_ns - t0) / NS_PER_S, 3),
            "joy_ms": rel(e.joy_ns, e.final_ns),
            "vel_ms": rel(e.vel_ns, e.final_ns),
            "rule_ms": rel(e.rule_ns, e.final_ns),
            "xsens_ms": rel(e.xsens_ns, e.final_ns),
            "origin": e.origin,
            "flags": ", ".join(e.flags),
        }
        for e in labels.estimates
    ]
    intervals.add_to_records(transitions, labels.transitions)  # t_lo_ms, t_hi_ms, confidence
    m = {k: f.measurements for k, f in by.items()}
    seqs = m.get("class_balance", {}).get("sequences_per_class", {})
    turn = "TR" if labels.direction == "right" else "TL"
    row = {
        "trial_id": f"{trial.subject}/{trial.trial}",
        "subject": trial.subject,
        "trial": trial.trial,
        "circuit": None if schedule is None else schedule.circuit,
        "direction": (None if schedule is None else schedule.direction) or labels.direction,
        "speed_mps": None if schedule is None else schedule.speed_mps,
        "verdict": qc.trial_verdict(findings),
        "flags": ", ".join(f.check for f in findings if f.verdict != qc.PASS),
        "flag_items": [(f.check, f.verdict) for f in findings if f.verdict != qc.PASS],
        "joy_xsens_ms": m.get("joy_xsens_ms", {}).get("worst_abs_ms"),
        "vel_xsens_ms": m.get("vel_xsens_ms", {}).get("worst_abs_ms"),
        "dropout_s": m.get("xsens_dropouts", {}).get("total_s"),
        "fallbacks": sum(1 for e in labels.estimates if is_fallback(e.origin)),
        "missing_presses": len(m.get("joy_presses", {}).get("missing", [])),
        "extra_presses": m.get("joy_presses", {}).get("extra"),
        "dropped_frames": m.get("dropped_frames", {}).get("dropped"),
        "turn_sequences": seqs.get(turn),
        "depth_pct": m.get("depth_corruption", {}).get("corrupt_pct"),
        "clock_sd_ms": m.get("clock_fit", {}).get("start_sd_ms"),
        "page": f"trials/{_page_name(trial.subject, trial.trial)}.html",
    }
    return {
        "row": row,
        "findings": [f.as_dict() for f in findings],
        "transitions": transitions,
        "synced_dir": str(task.trial_dir),
    }


def _failed_record(subject: str, trial: str, check: str, reason: str) -> dict[str, Any]:
    finding = Finding(check, qc.FAIL, reason, {"reason": reason})
    return {
        "row": {
            "trial_id": f"{subject}/{trial}",
            "subject": subject,
            "trial": trial,
            "circuit": None,
            "direction": None,
            "speed_mps": None,
            "verdict": qc.FAIL,
            "flags": check,
            "flag_items": [(check, qc.FAIL)],
            "page": None,
        },
        "findings": [finding.as_dict()],
        "transitions": [],
    }


def _unreadable(entry: ListedTrial) -> tuple[dict[str, Any], str] | None:
    """A FAIL record and its reason for a listed trial that cannot be labelled, else None."""
    if entry.status == "failed":
        check, reason = "sync_failed", f"sync failed: {entry.reasons or 'no reason recorded'}"
    else:
        problem = entry.problem()
        if problem is None:
            return None
        check, reason = "trial_missing", problem
    record = _failed_record(entry.subject, entry.trial, check, reason)
    record["row"].update(
        circuit=entry.circuit, direction=entry.direction, speed_mps=entry.speed_mps
    )
    return record, f"{entry.name}: {reason}"


def label_qc(
    synced: Path,
    out: Path,
    *,
    jobs: int = 1,
    fail_on: str = "fail",
    thresholds: Path | None = None,
    params: LabelParameters | None = None,
    thumbnails: bool = True,
    force: bool = False,
    show_progress: bool = True,
) -> QcSummary:
    """Label every synced trial (labels.parquet, transitions.parquet) and write the QC report.

    Args:
        synced: the synced/ folder (written by `walkit-data sync`).
        out: the report folder (index.html, trials/, qc.json, summary.md).
        jobs: worker processes.
        fail_on: "warn" or "fail": which verdict makes `QcSummary.exit_code` 1.
        thresholds: a TOML file overriding the shipped thresholds.
        params: labelling rule parameters.
        thumbnails: decode camera frames for thumbnails and depth statistics.
        force: redo trials whose inputs did not change.
        show_progress: draw the progress bar.

    Returns:
        The QcSummary.

    Raises:
        InputMissingError: synced/ is missing or holds no trial.
        SyncError: synced/index.parquet is unreadable or malformed.
        ThresholdsError: the thresholds file is invalid.
        WalkitError: `fail_on` is not warn or fail.
    """
    started = time.perf_counter()
    synced, out = Path(synced), Path(out)
    if fail_on not in FAIL_ON:
        raise WalkitError(f"--fail-on must be warn or fail, not {fail_on!r}")
    if not synced.is_dir():
        raise InputMissingError(
            "synced trials not found: run `walkit-data sync` first", path=synced
        )
    th = load_thresholds(thresholds)
    listed = read_synced_index(synced)
    trial_dirs: list[Path] = []
    failures: list[dict[str, Any]] = []
    errors: list[str] = []
    for entry in listed:
        if entry.status == "skipped":  # sync had no data for it: nothing to label
            continue
        unreadable = _unreadable(entry)
        if unreadable is None:
            trial_dirs.append(entry.path)
        else:
            failures.append(unreadable[0])
            errors.append(unreadable[1])
    if not trial_dirs and not failures:
        raise InputMissingError("holds no synced trial: run `walkit-data sync` first", path=synced)
    p = params or LabelParameters()
    # The labels go into synced/ too: its lock keeps sync (or another label-qc) out meanwhile.
    raw = recorded_inputs(synced)  # the thumbnails are read from raw/
    with (
        own_output(
            out, Stage.LABEL_QC, inputs=[synced], reads=raw, force=force, recognise=_earlier_report
        ),
        lock_folder(synced, Stage.LABEL_QC),
    ):
        # Under the report folder's lock: killed runs' temporaries there are this stage's.
        remove_stale_temporaries([out, out / "trials"])
        return _label_trials(
            synced, out, trial_dirs, failures, errors,
            sum(1 for entry in listed if entry.status == "skipped"),
            th, p, jobs, fail_on, thumbnails, force, show_progress, started,
        )  # fmt: skip


def _earlier_report(folder: Path) -> bool:
    """A report folder of an earlier walkit-data (no marker yet): it holds qc.json."""
    return (folder / "qc.json").is_file()


def _label_trials(
    synced: Path,
    out: Path,
    trial_dirs: list[Path],
    failures: list[dict[str, Any]],
    errors: list[str],
    skipped: int,
    th: Thresholds,
    p: LabelParameters,
    jobs: int,
    fail_on: str,
    thumbnails: bool,
    force: bool,
    show_progress: bool,
    started: float,
) -> QcSummary:
    tasks = [_Task(d, out, th, p, thumbnails, force) for d in trial_dirs]
    outcomes = run_all(
        _process,
        tasks,
        jobs=jobs,
        description="label-qc",
        label=lambda t: f"{t.trial_dir.parent.name}/{t.trial_dir.name}",
        show_progress=show_progress,
    )
    records: list[dict[str, Any]] = []
    for outcome in outcomes:
        if outcome.ok and outcome.value is not None:
            records.append(outcome.value)
        else:
            d = outcome.item.trial_dir
            errors.append(outcome.error or "failed")
            records.append(
                _failed_record(d.parent.name, d.name, "labelling_failed", outcome.error or "failed")
            )
    records.extend(failures)
    errors.sort()  # by trial, as the records
    records.sort(key=lambda r: (str(r["row"]["subject"]), str(r["row"]["trial"])))
    meta = {
        "synced": str(synced),
        "thresholds": th.source,
        "threshold_values": th.as_dict(),
        "parameters": asdict(p),
        "options": {"fail_on": fail_on, "thumbnails": thumbnails},
        "checks": checks.registry_record(),
    }
    acquisition = [f.as_dict() for f in qc.check_acquisition(_syncs(trial_dirs), th)]
    index_html = report.write_index(out, records, meta, acquisition)
    qc_json = report.write_qc_json(out, records, meta, acquisition)
    summary_md = out / "summary.md"
    write_text(summary_md, report.summary_markdown(records, meta, acquisition))
    verdicts = dict(Counter(str(r["row"]["verdict"]) for r in records))
    return QcSummary(
        out=out,
        trials=len(records),
        verdicts=verdicts,
        reused=sum(1 for r in records if r.get("reused")),
        errors=errors,
        seconds=time.perf_counter() - started,
        index_html=index_html,
        qc_json=qc_json,
        summary_md=summary_md,
        records=records,
        skipped=skipped,
        acquisition=acquisition,
    )


def _syncs(trial_dirs: list[Path]) -> dict[str, SyncRecord]:
    """Each listed trial's sync.json, by trial id: the acquisition checks' evidence.

    One that cannot be read is left out: its trial already failed with the reason.
    """
    syncs: dict[str, SyncRecord] = {}
    for d in trial_dirs:
        try:
            syncs[f"{d.parent.name}/{d.name}"] = read_sync_json(d)
        except LabellingError:
            continue
    return syncs
