"""The QC checks, one small function each, and the one registry (`CHECKS`) that runs them.

A check takes the evidence of its scope and returns its findings (usually one):

- TRIAL checks take a `TrialEvidence` (the synced trial, its labels, the thresholds) and judge
  what is wrong with that trial;
- ACQUISITION checks take an `AcquisitionEvidence` (every trial's sync.json) and judge what is
  true of the whole acquisition, which the report and qc.json state once instead of on each
  trial.

qc.json, the report and the thresholds file read this registry: `Check.limits` names the
threshold tables a check reads, and a thresholds file may hold no other table. Adding a check is
one function and one line in `CHECKS` (with its table in qc_thresholds.toml if it has limits).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np

from walkit_data.contracts import CLASS_NAMES, NS_PER_MS, NS_PER_S, Action
from walkit_data.formats.synced import CameraHealth, MissingValuesRecord, SyncRecord
from walkit_data.labelling import intervals
from walkit_data.labelling.findings import (
    DURATION_KEYS,
    FAIL,
    PASS,
    TRANSITION_NAMES,
    WARN,
    Finding,
    judge,
    worst,
)
from walkit_data.labelling.labels import TrialLabels
from walkit_data.labelling.sources import LabelSource, is_fallback
from walkit_data.labelling.trial import SyncedTrial

if TYPE_CHECKING:
    from walkit_data.labelling.qc import Thresholds


class Scope(StrEnum):
    """What a check judges: one trial, or the acquisition all trials share."""

    TRIAL = "trial"
    ACQUISITION = "acquisition"


@dataclass(frozen=True)
class TrialEvidence:
    """What a trial check may look at.

    Attributes:
        trial: the synced trial.
        labels: its labels (from `label_synced`, corrections applied).
        thresholds: the QC thresholds.
        depth_pct: % of invalid depth pixels measured on decoded frames (None: not measured;
            statistics in sync.json or frames.parquet take precedence).
    """

    trial: SyncedTrial
    labels: TrialLabels
    thresholds: Thresholds
    depth_pct: float | None = None

    @property
    def limits(self) -> dict[str, tuple[float, float]]:
        return self.thresholds.limits


@dataclass(frozen=True)
class AcquisitionEvidence:
    """What an acquisition check may look at: every trial's sync.json, by trial id (S01/T01)."""

    syncs: dict[str, SyncRecord]
    thresholds: Thresholds


@dataclass(frozen=True)
class Check:
    """One registered check: its name (qc.json `check`), scope, function and threshold tables."""

    name: str
    scope: Scope
    func: Callable[..., list[Finding]]  # TrialEvidence or AcquisitionEvidence -> findings
    limits: tuple[str, ...] = ()


# ------------------------------------------------------------------------------ helpers


def acquisition_notes(sync: SyncRecord) -> list[str]:
    """The notes sync made about the whole acquisition (its clock pooled over every trial).

    Sync copies them into each trial's `warnings`; they are true of the acquisition, not of
    the trial, so the trial checks leave them to the acquisition check `pooled_clock`.
    """
    return list(sync.pooled_notes)


def trial_warnings(sync: SyncRecord) -> list[str]:
    """sync.json's warnings of the trial itself: without the acquisition's notes."""
    shared = set(acquisition_notes(sync))
    return [w for w in sync.warnings if w not in shared]


def _vel_direction(labels: TrialLabels) -> str | None:
    w = labels.vel["w"].to_numpy(np.float64) if len(labels.vel) else np.zeros(0)
    if len(w) == 0 or np.abs(w).max() < 1e-3:
        return None
    return "right" if w[np.argmax(np.abs(w))] < 0 else "left"


# ------------------------------------------------------------------------------ labels


def label_order(ev: TrialEvidence) -> list[Finding]:
    """Label order against the schedule: the VEL reference must realise it, the final labels too."""
    labels, est = ev.labels, ev.labels.estimates
    direction = ev.trial.direction
    vel_dir = _vel_direction(labels)
    final = labels.transitions[labels.transitions["stream"] == "final"]
    final_seq = (
        [int(final["from_label"].iloc[0]), *final["to_label"].astype(int)] if len(final) else []
    )
    missing_vel = [TRANSITION_NAMES[e.index] for e in est if e.vel_ns is None]
    reordered = [TRANSITION_NAMES[e.index] for e in est if "reordered" in e.flags]
    problems = []
    if direction is not None and vel_dir is not None and vel_dir != direction:
        problems.append(f"schedule says {direction} but the walker turned {vel_dir}")
    if missing_vel:
        problems.append(f"no VEL change for {', '.join(missing_vel)}")
    if reordered:
        problems.append(f"sources out of order at {', '.join(reordered)}")
    return [
        Finding(
            "label_order",
            FAIL if problems else PASS,
            "; ".join(problems) or "STOP, WALK, turn, WALK, STOP as scheduled",
            {
                "schedule_direction": direction,
                "vel_direction": vel_dir,
                "final_sequence": [CLASS_NAMES[i] for i in final_seq],
                "missing_vel": missing_vel,
                "reordered": reordered,
            },
        )
    ]


def joy_presses(ev: TrialEvidence) -> list[Finding]:
    """JOY presses: one per transition, none missing, extra or early."""
    match, lim = ev.labels.presses, ev.limits
    if match is None:
        return []
    missing = [TRANSITION_NAMES[k] for k in match.missing]
    early = [TRANSITION_NAMES[k] for k, e in enumerate(match.early) if e]
    n_extra = len(match.extra)
    verdict = worst(
        [
            judge(len(missing), lim["missing_presses"]),
            judge(n_extra, lim["extra_presses"]),
            judge(len(early), lim["early_presses"]),
        ]
    )
    parts = []
    if missing:
        parts.append(f"missing press at {', '.join(missing)}")
    if n_extra:
        parts.append(f"{n_extra} extra press(es)")
    if early:
        parts.append(f"early press at {', '.join(early)}")
    if match.doubles:
        parts.append(f"{match.doubles} double press(es) merged")
    return [
        Finding(
            "joy_presses",
            verdict,
            "; ".join(parts) or "one press per transition",
            {
                "raw_presses": len(match.raw_presses_ns),
                "presses": len(match.presses_ns),
                "doubles_merged": match.doubles,
                "missing": missing,
                "extra": n_extra,
                "extra_t_ns": [int(match.presses_ns[i]) for i in match.extra],
                "early": early,
            },
        )
    ]


def _versus_xsens(ev: TrialEvidence, source: LabelSource, key: str) -> list[Finding]:
    """Disagreement of JOY or VEL with Xsens, per transition (signed ms: source - Xsens)."""
    per: dict[str, float | None] = {}
    for e in ev.labels.estimates:
        s = e.joy_ns if source == LabelSource.JOY else e.vel_ns
        per[TRANSITION_NAMES[e.index]] = (
            None if s is None or e.xsens_ns is None else (s - e.xsens_ns) / NS_PER_MS
        )
    values = [abs(v) for v in per.values() if v is not None]
    worst_ms = max(values) if values else None
    return [
        Finding(
            key,
            judge(worst_ms, ev.limits[key]),
            "no Xsens transition to compare with"
            if worst_ms is None
            else f"{source.upper()} - Xsens worst {worst_ms:.0f} ms",
            {"per_transition_ms": per, "worst_abs_ms": worst_ms},
        )
    ]


def joy_versus_xsens(ev: TrialEvidence) -> list[Finding]:
    """|JOY press - Xsens transition|, worst transition of the trial."""
    return _versus_xsens(ev, LabelSource.JOY, "joy_xsens_ms")


def vel_versus_xsens(ev: TrialEvidence) -> list[Finding]:
    """|VEL change - Xsens transition|, worst transition of the trial."""
    return _versus_xsens(ev, LabelSource.VEL, "vel_xsens_ms")


def _dropout_spans(ev: TrialEvidence) -> list[dict[str, Any]]:
    """Each contact dropout with the transitions it touches (within 1 s of their window)."""
    d, est = ev.labels.dropouts, ev.labels.estimates
    starts = d["start_ns"].to_numpy(np.int64) if len(d) else np.zeros(0, np.int64)
    ends = d["end_ns"].to_numpy(np.int64) if len(d) else np.zeros(0, np.int64)
    kinds = d["kind"].astype(str).tolist() if len(d) else []
    spans = []
    for a, b, kind in zip(starts.tolist(), ends.tolist(), kinds, strict=True):
        near = [
            TRANSITION_NAMES[e.index]
            for e in est
            if a - NS_PER_S < max(e.window[1], e.final_ns)
            and b + NS_PER_S > min(e.window[0], e.final_ns)
        ]
        spans.append(
            {
                "kind": kind,
                "start_ns": a,
                "end_ns": b,
                "duration_s": round((b - a) / NS_PER_S, 3),
                "transitions_touched": near,
            }
        )
    return spans


def xsens_dropouts(ev: TrialEvidence) -> list[Finding]:
    """Xsens contact dropouts and whether they touch a transition."""
    if ev.trial.xsens is None:
        return [
            Finding(
                "xsens_dropouts", WARN, "no Xsens recording: fallback labels", {"present": False}
            )
        ]
    spans = _dropout_spans(ev)
    total = 0.0
    for span in spans:
        total += (span["end_ns"] - span["start_ns"]) / NS_PER_S
    est = ev.labels.estimates
    unusable = [TRANSITION_NAMES[e.index] for e in est if "contacts-unusable" in e.flags]
    verdict = worst(
        [
            judge(total, ev.limits["xsens_dropout_s"]),
            judge(len(unusable), ev.limits["dropouts_at_transitions"]),
        ]
    )
    no_contacts = bool((ev.trial.xsens[["lh", "lt", "rh", "rt"]].to_numpy() < 0).all())
    # "missing": a contact that was not a number in the export, unknown (sync/missing.py)
    unknown_s = sum(s["duration_s"] for s in spans if s["kind"] == "missing")
    msg = (
        "the Xsens export has no foot contacts"
        if no_contacts
        else f"{len(spans)} dropout(s), {total:.2f} s"
        + (f" ({unknown_s:.2f} s of unknown contacts)" if unknown_s else "")
        + (f"; contacts unusable at {', '.join(unusable)}" if unusable else "")
        if spans or unusable
        else "contacts usable throughout"
    )
    return [
        Finding(
            "xsens_dropouts",
            verdict,
            msg,
            {
                "present": True,
                "contacts_in_export": not no_contacts,
                "count": len(spans),
                "total_s": round(total, 3),
                "dropouts": spans,
                "transitions_unusable": unusable,
            },
        )
    ]


def transition_sources(ev: TrialEvidence) -> list[Finding]:
    """Where each final transition came from: Xsens, a fallback, or nothing."""
    est = ev.labels.estimates
    origins = {TRANSITION_NAMES[e.index]: e.origin for e in est}
    fallback = [name for name, o in origins.items() if is_fallback(o)]
    manual = [name for name, o in origins.items() if o == LabelSource.MANUAL]
    if fallback:
        message = f"fallback at {', '.join(fallback)}"
    elif manual:  # a person placed these: no doubt left to flag
        message = f"every transition from Xsens or a person (manual at {', '.join(manual)})"
    else:
        message = "every transition from Xsens"
    return [
        Finding(
            "transition_sources",
            FAIL if LabelSource.NONE in origins.values() else (WARN if fallback else PASS),
            message,
            {
                "origins": origins,
                "flags": {TRANSITION_NAMES[e.index]: e.flags for e in est},
                "reference_rule_minus_final_ms": {
                    TRANSITION_NAMES[e.index]: None
                    if e.rule_ns is None
                    else (e.rule_ns - e.final_ns) / NS_PER_MS
                    for e in est
                },
            },
        )
    ]


def transition_intervals(ev: TrialEvidence) -> list[Finding]:
    """The widest 95 % interval of the final transitions: wider than a few frames, the label
    there is a guess a person should look at. A transition a person placed (`manual`, ±1 frame)
    is no doubt: its band is recorded, not judged."""
    limits = ev.limits["interval_width_ms"]
    bounds = intervals.final_bounds(ev.labels.transitions)
    widths = [None if b is None else round((b[1] - b[0]) / NS_PER_MS, 1) for b in bounds]
    table = ev.labels.transitions
    final = table[table["stream"] == "final"].sort_values("index")
    manual = (final["origin"] == LabelSource.MANUAL).tolist() if "origin" in final else []
    measured = [
        w for k, w in enumerate(widths) if w is not None and not (k < len(manual) and manual[k])
    ]
    widest = max(measured) if measured else None
    wide = [
        item
        for item in intervals.wide_intervals(ev.labels.transitions, limits[0] / 1e3)
        if item[2] != LabelSource.MANUAL
    ]
    if widest is None and any(manual) and any(w is not None for w in widths):
        message = "every transition with an interval placed by a person"
    elif widest is None:
        message = "no transition interval recorded"
    elif wide:
        message = f"{len(wide)} transition(s) with a 95 % interval over {limits[0]:.0f} ms: " + (
            ", ".join(f"{k} ({w * 1e3:.0f} ms, {o})" for k, w, o in wide)
        )
    else:
        message = f"every 95 % interval within {limits[0]:.0f} ms (widest {widest:.0f} ms)"
    confidence = [None if b is None else round(b[2], 3) for b in bounds]
    measurements = {"widths_ms": widths, "confidence": confidence, "widest_ms": widest}
    return [Finding("transition_intervals", judge(widest, limits), message, measurements)]


def stride_anomalies(ev: TrialEvidence) -> list[Finding]:
    """Strides outside 0.25-2.25 s while walking."""
    strides = ev.labels.strides
    return [
        Finding(
            "stride_anomalies",
            judge(len(strides), ev.limits["stride_anomalies"]),
            f"{len(strides)} stride(s) outside 0.25-2.25 s"
            if len(strides)
            else "strides plausible",
            {
                "count": len(strides),
                "strides_s": [round(float(x), 3) for x in strides["stride_s"]]
                if len(strides)
                else [],
                "events": len(ev.labels.events),
            },
        )
    ]


def action_durations(ev: TrialEvidence) -> list[Finding]:
    """Implausible action durations (the thresholds' [durations] ranges)."""
    frame_t = ev.trial.frames["t_ns"].to_numpy(np.int64)
    t0, t1 = int(frame_t[0]), int(frame_t[-1])
    bounds = [t0, *[e.final_ns for e in ev.labels.estimates], t1]
    durations = {
        DURATION_KEYS[i]: (bounds[i + 1] - bounds[i]) / NS_PER_S for i in range(len(bounds) - 1)
    }
    outside = {}
    for name, dur in durations.items():
        lo, hi = ev.thresholds.durations.get(name, (0.0, math.inf))
        err = max(lo - dur, dur - hi, 0.0)
        if err > 0:
            outside[name] = round(err, 3)
    worst_err = max(outside.values(), default=0.0)
    return [
        Finding(
            "action_durations",
            judge(worst_err, ev.limits["duration_error_s"]) if outside else PASS,
            ", ".join(f"{k} {durations[k]:.2f} s" for k in outside) or "durations plausible",
            {"durations_s": {k: round(v, 3) for k, v in durations.items()}, "outside_s": outside},
        )
    ]


def class_balance(ev: TrialEvidence) -> list[Finding]:
    """Whether every class of the trial gives one dataset sequence (at the dataset's rate)."""
    th = ev.thresholds
    lab = ev.labels.labels
    t = lab["t_ns"].to_numpy(np.int64)
    final = lab["label"].to_numpy(np.int64)
    # Resample to the dataset rate by time (not by slicing): the label in force at each tick.
    step = NS_PER_S / th.balance_rate_hz
    ticks = (t[0] + np.arange(int((t[-1] - t[0]) / step) + 1) * step).astype(np.int64)
    idx = np.clip(np.searchsorted(t, ticks, side="right") - 1, 0, len(t) - 1)
    at = final[idx]
    frames: dict[str, int] = {}
    sequences: dict[str, int] = {}
    need = th.sequence_length + 2 * th.margin_frames
    present = sorted(set(int(x) for x in at if x >= 0))
    for c in present:
        name = Action(c).name
        frames[name] = int((at == c).sum())
        # Runs of the class: each gives floor((len - 2 margins) / length) sequences.
        change = np.flatnonzero(np.diff(np.concatenate(([0], (at == c).astype(np.int8), [0]))))
        lengths = change[1::2] - change[::2]
        sequences[name] = int(
            sum(max(0, (n - 2 * th.margin_frames) // th.sequence_length) for n in lengths)
        )
    short = [name for name, n in sequences.items() if n == 0]
    return [
        Finding(
            "class_balance",
            judge(len(short), th.limits["classes_without_sequence"]),
            f"no {need}-frame run for {', '.join(short)}"
            if short
            else "every class gives a sequence",
            {
                "rate_hz": th.balance_rate_hz,
                "frames_per_class": frames,
                "sequences_per_class": sequences,
                "frames_needed": need,
            },
        )
    ]


# ------------------------------------------------------------------------------ sync


def clock_fit(ev: TrialEvidence) -> list[Finding]:
    """The clock fit's own uncertainty of the Xsens start, and the fallbacks it took.

    Its fit quality (the motion fit's) is shown beside it; `residuals` stays empty (below).
    """
    sync = ev.trial.sync
    evidence, uncertainty = sync.evidence, sync.uncertainty
    sds = [
        float(sd)
        for sd in (
            None if uncertainty is None else uncertainty.start_sd_ms,
            None if evidence is None else evidence.start_sd_ms,
        )
        if sd is not None
    ]
    start_sd = max(sds) if sds else None
    motion = None if evidence is None else evidence.motion
    # sync.json lists no fallbacks (its `method` names the way the clock was found), and its
    # residuals are under `evidence.residuals_ms`, which qc.json has never shown here (the key
    # search these replaced matched only keys that themselves said "residual"): both stay empty
    # so that qc.json stays the same; showing the residuals is a change of the report.
    fallbacks: list[str] = []
    residuals: dict[str, float] = {}
    fit_quality = (
        {}
        if motion is None
        else {
            "motion.fit_quality": float(motion.fit_quality),
            "motion.coarse_correlation": float(motion.coarse_correlation),
        }
    )
    return [
        Finding(
            "clock_fit",
            worst(
                [
                    judge(start_sd, ev.limits["clock_start_sd_ms"]),
                    judge(len(fallbacks), ev.limits["clock_fallbacks"]),
                ]
            ),
            f"method {'?' if sync.method is None else sync.method}"
            + (f", Xsens start ±{start_sd:.2f} ms" if start_sd is not None else "")
            + (f", fallbacks: {'; '.join(fallbacks)}" if fallbacks else ""),
            {
                "method": sync.method,
                "xsens_start_ns": sync.xsens_start_ns,
                "xsens_clock_ppm": sync.xsens_clock_ppm,
                "start_sd_ms": start_sd,
                "residuals": residuals,
                "fit_quality": fit_quality,
                "fallbacks": fallbacks,
                "notes": [] if evidence is None else list(evidence.notes),
            },
        )
    ]


def sync_warnings(ev: TrialEvidence) -> list[Finding]:
    """The trial's own sync warnings; the acquisition's are `pooled_clock`'s, stated once."""
    warnings = trial_warnings(ev.trial.sync)
    shared = acquisition_notes(ev.trial.sync)
    message = f"{len(warnings)} warning(s) from sync" if warnings else "none"
    if shared:
        message += f" ({len(shared)} acquisition-wide, in the report's acquisition section)"
    return [
        Finding(
            "sync_warnings",
            judge(len(warnings), ev.limits["sync_warnings"]),
            message,
            {"warnings": warnings, "acquisition_warnings": shared},
        )
    ]


def truncated_inputs(ev: TrialEvidence) -> list[Finding]:
    """Truncated inputs: the recorder died; sync kept what was complete."""
    sync = ev.trial.sync
    truncated = []
    if sync.xsens is not None and sync.xsens.truncated:
        truncated.append("xsens")
    # a walker bag cut short is told by sync's warnings (sync.json `bag` records no flag)
    truncated += [w for w in sync.warnings if "truncat" in w.lower() and not w.startswith("xsens:")]
    missing = _missing_records(ev)
    whole = (
        f"not cut short, but values are missing in {len(missing)} channel(s) (missing_values)"
        if missing
        else "inputs complete"
    )
    return [
        Finding(
            "truncated_inputs",
            judge(len(truncated), ev.limits["truncated_inputs"]),
            "; ".join(truncated) or whole,
            {
                "truncated": truncated,
                "xsens_frames": None if sync.xsens is None else sync.xsens.frames,
            },
        )
    ]


def _missing_records(ev: TrialEvidence) -> tuple[MissingValuesRecord, ...]:
    return ev.trial.sync.missing_values or ()


def missing_values(ev: TrialEvidence) -> list[Finding]:
    """Raw values that were not numbers (sync.json `missing_values`, sync/missing.py): Xsens
    vectors kept as nulls, foot contacts unknown (-1), walker messages dropped."""
    records = _missing_records(ev)
    shares = [float(r.pct) for r in records if r.pct is not None]
    worst_pct = max(shares, default=0.0)
    parts = []
    for r in records:
        extent = f"{float(0.0 if r.pct is None else r.pct):.1f} %"
        if r.seconds is not None:
            extent += f", {float(r.seconds):.2f} s"
        source = "Xsens" if r.stream == "xsens" else "walker"
        parts.append(f"{r.channel} missing in {r.count} of {r.of} {source} {r.unit} ({extent})")
    return [
        Finding(
            "missing_values",
            judge(worst_pct, ev.limits["missing_values_pct"]) if records else PASS,
            "; ".join(parts) or "no value missing",
            {"channels": [r.to_json() for r in records], "worst_pct": round(worst_pct, 3)},
        )
    ]


def triggers(ev: TrialEvidence) -> list[Finding]:
    """Hardware trigger edges (start, stop) in the walker recording."""
    events = ev.trial.events
    found = events.loc[events["source"] == "trigger", "kind"].astype(str).tolist()
    missing_edges = [edge for edge in ("start", "stop") if edge not in found]
    return [
        Finding(
            "triggers",
            judge(len(missing_edges), ev.limits["missing_triggers"]),
            f"no {' or '.join(missing_edges)} trigger in the walker recording"
            if missing_edges
            else "start and stop triggers present",
            {"triggers": found, "missing": missing_edges},
        )
    ]


def _camera(ev: TrialEvidence) -> CameraHealth | None:
    return ev.trial.sync.camera


def dropped_frames(ev: TrialEvidence) -> list[Finding]:
    """Camera frames dropped, % of the expected frames."""
    frames, camera = ev.trial.frames, _camera(ev)
    if "gap_before" in frames:
        gaps = frames["gap_before"].to_numpy(np.int64)
        dropped = int(gaps[gaps > 0].sum())
        bursts = [int(g) for g in gaps[gaps > 0]]
    else:
        listed = () if camera is None else camera.dropped_frames
        bursts = [int(d.missing or 1) for d in listed]
        dropped = sum(bursts)
    n = len(frames)
    pct = 100.0 * dropped / max(1, n + dropped)
    return [
        Finding(
            "dropped_frames",
            judge(pct, ev.limits["dropped_frames_pct"]),
            f"{dropped} camera frame(s) dropped ({pct:.2f} %), longest gap {max(bursts, default=0)}"
            if dropped
            else "no camera frame dropped",
            {
                "frames": n,
                "dropped": dropped,
                "dropped_pct": round(pct, 3),
                "gaps": len(bursts),
                "longest_gap": max(bursts, default=0),
                "effective_rate_hz": None if camera is None else camera.effective_rate_hz,
            },
        )
    ]


def duplicated_frames(ev: TrialEvidence) -> list[Finding]:
    """Camera frames duplicated: exact ones sync removed, near ones it flagged."""
    frames = ev.trial.frames
    flagged = int(frames["duplicate"].sum()) if "duplicate" in frames else 0
    camera = _camera(ev)
    duplicated = None if camera is None else camera.duplicated_frames
    # exact duplicates are removed from frames.parquet
    removed = 0 if duplicated is None else len(duplicated.exact_removed)
    return [
        Finding(
            "duplicated_frames",
            judge(flagged + removed, ev.limits["duplicated_frames"]),
            f"{removed} exact duplicate(s) removed by sync, {flagged} flagged"
            if flagged + removed
            else "no duplicated frame",
            {"removed": removed, "flagged": flagged},
        )
    ]


def stamp_jitter(ev: TrialEvidence) -> list[Finding]:
    """Worst |stamp interval - camera period| apart from dropped frames."""
    camera = _camera(ev)
    rate = float((None if camera is None else camera.nominal_rate_hz) or 30.0)
    t = ev.trial.frames["t_ns"].to_numpy(np.int64)
    period = NS_PER_S / rate
    dt = np.diff(t).astype(np.float64)
    steps = np.maximum(1, np.round(dt / period))
    jitter = np.abs(dt - steps * period) / NS_PER_MS
    worst_jit = float(jitter.max()) if len(jitter) else 0.0
    where = int(np.argmax(jitter)) + 1 if len(jitter) else 0
    lim = ev.limits["frame_jitter_ms"]
    return [
        Finding(
            "stamp_jitter",
            judge(worst_jit, lim),
            f"worst |stamp interval - period| {worst_jit:.1f} ms at frame {where}",
            {
                "worst_ms": round(worst_jit, 2),
                "worst_frame_index": where,
                "p95_ms": round(float(np.percentile(jitter, 95)), 2) if len(jitter) else 0.0,
                "over_threshold": int((jitter > lim[0]).sum()),
                "non_monotonic": None if camera is None else len(camera.non_monotonic),
            },
        )
    ]


def _depth_fraction(trial: SyncedTrial) -> float | None:
    # sync.json holds no depth statistics: only a frames.parquet column may carry them
    for column in ("depth_invalid_frac", "depth_corrupt_frac", "depth_invalid_fraction"):
        if column in trial.frames.columns:
            return 100.0 * float(np.nanmean(trial.frames[column].to_numpy(np.float64)))
    return None


def depth_corruption(ev: TrialEvidence) -> list[Finding]:
    """Depth corruption: sync.json or frames.parquet may carry it; else the sampled frames'."""
    depth = _depth_fraction(ev.trial)
    measured = depth is None and ev.depth_pct is not None
    depth = depth if depth is not None else ev.depth_pct
    return [
        Finding(
            "depth_corruption",
            judge(depth, ev.limits["depth_corrupt_pct"]),
            "not measured (synced/ carries no depth statistics)"
            if depth is None
            else f"{depth:.1f} % of depth pixels invalid"
            + (" (sampled frames)" if measured else ""),
            {"corrupt_pct": depth, "from_sampled_frames": measured},
        )
    ]


# ------------------------------------------------------------------------------ acquisition


def pooled_clock(ev: AcquisitionEvidence) -> list[Finding]:
    """The notes sync made about the clock it pooled over every trial (e.g. the recDate anchors
    are not trusted; the absolute latency rests on the assumed follow lag), stated once."""
    carriers: dict[str, list[str]] = {}
    pools: dict[str, dict[str, Any]] = {}
    for trial_id, sync in ev.syncs.items():
        for note in acquisition_notes(sync):
            carriers.setdefault(note, []).append(trial_id)
        pooled = None if sync.evidence is None else sync.evidence.pooled
        if pooled is not None:
            pool = pools.setdefault(
                str(sync.pooled_digest),
                {
                    "pooled_digest": sync.pooled_digest,
                    "latency_ms": pooled.latency_ms,
                    "latency_source": pooled.latency_source,
                    "anchors_trusted": pooled.anchors_trusted,
                    "trials": 0,
                },
            )
            pool["trials"] += 1
    if not pools:
        return []  # no trial's sync recorded a pooled clock: nothing acquisition-wide to say
    total = len(ev.syncs)
    notes = [
        {
            "note": note,
            "trials": len(ids),
            # every trial carries it as a rule; name them when only some do
            "only_trials": sorted(ids) if len(ids) < total else [],
        }
        for note, ids in carriers.items()
    ]
    return [
        Finding(
            "pooled_clock",
            judge(len(notes), ev.thresholds.limits["pooled_clock_notes"]),
            f"{len(notes)} note(s) on the clock sync pooled over the acquisition"
            if notes
            else "the pooled clock needs no caveat",
            {"trials": total, "notes": notes, "pools": list(pools.values())},
        )
    ]


# ------------------------------------------------------------------------------ registry

TRIAL, ACQUISITION = Scope.TRIAL, Scope.ACQUISITION

CHECKS: tuple[Check, ...] = (
    # In the order the findings are listed (qc.json, trial pages, summary.md).
    Check("label_order", TRIAL, label_order),
    Check("joy_presses", TRIAL, joy_presses, ("missing_presses", "extra_presses", "early_presses")),
    Check("joy_xsens_ms", TRIAL, joy_versus_xsens, ("joy_xsens_ms",)),
    Check("vel_xsens_ms", TRIAL, vel_versus_xsens, ("vel_xsens_ms",)),
    Check("xsens_dropouts", TRIAL, xsens_dropouts, ("xsens_dropout_s", "dropouts_at_transitions")),
    Check("transition_sources", TRIAL, transition_sources),
    Check("transition_intervals", TRIAL, transition_intervals, ("interval_width_ms",)),
    Check("stride_anomalies", TRIAL, stride_anomalies, ("stride_anomalies",)),
    Check("action_durations", TRIAL, action_durations, ("duration_error_s",)),
    Check("clock_fit", TRIAL, clock_fit, ("clock_start_sd_ms", "clock_fallbacks")),
    Check("sync_warnings", TRIAL, sync_warnings, ("sync_warnings",)),
    Check("truncated_inputs", TRIAL, truncated_inputs, ("truncated_inputs",)),
    Check("missing_values", TRIAL, missing_values, ("missing_values_pct",)),
    Check("triggers", TRIAL, triggers, ("missing_triggers",)),
    Check("dropped_frames", TRIAL, dropped_frames, ("dropped_frames_pct",)),
    Check("duplicated_frames", TRIAL, duplicated_frames, ("duplicated_frames",)),
    Check("stamp_jitter", TRIAL, stamp_jitter, ("frame_jitter_ms",)),
    Check("depth_corruption", TRIAL, depth_corruption, ("depth_corrupt_pct",)),
    Check("class_balance", TRIAL, class_balance, ("classes_without_sequence",)),
    Check("pooled_clock", ACQUISITION, pooled_clock, ("pooled_clock_notes",)),
)


def limit_names(registry: tuple[Check, ...] | None = None) -> tuple[str, ...]:
    """Every threshold table the checks read, in registry order."""
    return tuple(dict.fromkeys(name for c in registry or CHECKS for name in c.limits))


def run_trial_checks(ev: TrialEvidence, registry: tuple[Check, ...] | None = None) -> list[Finding]:
    """Every TRIAL check of the registry on one trial, in registry order."""
    return [f for c in registry or CHECKS if c.scope == Scope.TRIAL for f in c.func(ev)]


def run_acquisition_checks(
    ev: AcquisitionEvidence, registry: tuple[Check, ...] | None = None
) -> list[Finding]:
    """Every ACQUISITION check of the registry, in registry order."""
    return [f for c in registry or CHECKS if c.scope == Scope.ACQUISITION for f in c.func(ev)]


def registry_record(registry: tuple[Check, ...] | None = None) -> list[dict[str, Any]]:
    """The registry as qc.json lists it: name, scope and threshold tables of each check."""
    return [
        {"name": c.name, "scope": c.scope.value, "thresholds": list(c.limits)}
        for c in registry or CHECKS
    ]
