"""QC checks of a labelled trial: measurements first, then PASS/WARN/FAIL from thresholds."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from walkit_data.config_keys import check_keys
from walkit_data.contracts import CLASS_NAMES, NS_PER_MS, NS_PER_S, Action
from walkit_data.labelling.errors import ThresholdsError
from walkit_data.labelling.labels import TrialLabels
from walkit_data.labelling.trial import SyncedTrial

PASS, WARN, FAIL = "PASS", "WARN", "FAIL"
VERDICT_RANK = {PASS: 0, WARN: 1, FAIL: 2}
DURATION_KEYS = ("stop_before", "walk_before", "turn", "walk_after", "stop_after")
TRANSITION_NAMES = ("walk start", "turn start", "turn end", "stop")
_TOP_LEVEL_KEYS = ("schema_version", "durations", "balance")  # besides the checks' tables
_LIMIT_KEYS = ("warn", "fail")


@dataclass(frozen=True)
class Thresholds:
    """The QC thresholds: `limits[check] = (warn, fail)`, plus durations and balance settings."""

    limits: dict[str, tuple[float, float]]
    durations: dict[str, tuple[float, float]]
    balance_rate_hz: float
    sequence_length: int
    margin_frames: int
    source: str

    def as_dict(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "limits": {k: {"warn": w, "fail": f} for k, (w, f) in self.limits.items()},
            "durations": {k: list(v) for k, v in self.durations.items()},
            "balance": {
                "rate_hz": self.balance_rate_hz,
                "sequence_length": self.sequence_length,
                "margin_frames": self.margin_frames,
            },
        }


def default_thresholds_path() -> Path:
    """The shipped thresholds file (package data)."""
    return Path(str(resources.files("walkit_data.labelling").joinpath("qc_thresholds.toml")))


def load_thresholds(path: Path | None = None) -> Thresholds:
    """Read a thresholds TOML file; entries it leaves out keep the shipped defaults.

    Args:
        path: the user's file, or None for the shipped one.

    Returns:
        The thresholds.

    Raises:
        ThresholdsError: unreadable file, unknown check or key (named with the nearest valid
            one) or a non-numeric value.
    """
    base = _parse(default_thresholds_path(), None)
    if path is None:
        return base
    return _parse(Path(path), base)


def _parse(path: Path, base: Thresholds | None) -> Thresholds:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ThresholdsError(f"cannot read thresholds: {exc.strerror}", path=path) from exc
    except tomllib.TOMLDecodeError as exc:
        raise ThresholdsError(f"invalid TOML: {exc}", path=path) from exc
    limits = dict(base.limits) if base else {}
    durations = dict(base.durations) if base else {}
    balance = dict(
        rate_hz=base.balance_rate_hz if base else 15.0,
        sequence_length=base.sequence_length if base else 40,
        margin_frames=base.margin_frames if base else 3,
    )
    if base is not None:  # the user's file: a misspelt check or entry must not be ignored
        check_keys(
            data, (*_TOP_LEVEL_KEYS, *base.limits), "the QC thresholds", path=path,
            error=ThresholdsError,
        )  # fmt: skip
    for key, value in data.items():
        if key == "schema_version":
            continue
        if not isinstance(value, dict):
            raise ThresholdsError(f"[{key}] must be a table", path=path)
        if key == "durations":
            check_keys(value, DURATION_KEYS, "[durations]", path=path, error=ThresholdsError)
            for name, pair in value.items():
                if not (isinstance(pair, list) and len(pair) == 2 and all(_num(x) for x in pair)):
                    raise ThresholdsError(f"[durations] {name} must be [min, max]", path=path)
                durations[name] = (float(pair[0]), float(pair[1]))
        elif key == "balance":
            check_keys(value, tuple(balance), "[balance]", path=path, error=ThresholdsError)
            for name, x in value.items():
                if not _num(x):
                    raise ThresholdsError(f"[balance] {name} must be a number", path=path)
                balance[name] = x
        else:
            check_keys(value, _LIMIT_KEYS, f"[{key}]", path=path, error=ThresholdsError)
            old = limits.get(key, (math.inf, math.inf))
            warn, fail = value.get("warn", old[0]), value.get("fail", old[1])
            if not (_num(warn) and _num(fail)):
                raise ThresholdsError(f"[{key}] warn and fail must be numbers", path=path)
            if float(fail) < float(warn):
                raise ThresholdsError(f"[{key}] fail must not be below warn", path=path)
            limits[key] = (float(warn), float(fail))
    return Thresholds(
        limits=limits,
        durations=durations,
        balance_rate_hz=float(balance["rate_hz"]),
        sequence_length=int(balance["sequence_length"]),
        margin_frames=int(balance["margin_frames"]),
        source=str(path) if base is not None else "default",
    )


def _num(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


@dataclass
class Finding:
    """One QC check on one trial: what was measured and what it means."""

    check: str
    verdict: str
    message: str
    measurements: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "check": self.check,
            "verdict": self.verdict,
            "message": self.message,
            "measurements": self.measurements,
        }


def judge(value: float | None, limits: tuple[float, float]) -> str:
    """PASS / WARN / FAIL of a measurement (larger is worse; None passes: nothing measured)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return PASS
    if value > limits[1]:
        return FAIL
    if value > limits[0]:
        return WARN
    return PASS


def worst(verdicts: list[str]) -> str:
    """The worst of some verdicts (PASS when there are none)."""
    return max(verdicts, key=VERDICT_RANK.__getitem__, default=PASS)


def _ms(x: int | None) -> float | None:
    return None if x is None else x / NS_PER_MS


def check_trial(
    trial: SyncedTrial, labels: TrialLabels, th: Thresholds, depth_pct: float | None = None
) -> list[Finding]:
    """Run every QC check on one labelled trial.

    Args:
        trial: the synced trial.
        labels: its labels (from `label_synced`).
        th: thresholds.
        depth_pct: % of invalid depth pixels measured on decoded frames (None: not measured;
            statistics in sync.json or frames.parquet take precedence).

    Returns:
        One finding per check, in a fixed order.
    """
    out: list[Finding] = []
    add = out.append
    lim = th.limits
    est = labels.estimates
    match = labels.presses

    # Label order against the schedule: the VEL reference must realise it, the final labels too.
    direction = trial.direction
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
    add(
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
    )

    # JOY presses.
    if match is not None:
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
        add(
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
        )

    # Disagreement of JOY and VEL with Xsens, per transition (signed ms: source - Xsens).
    for source, key in (("joy", "joy_xsens_ms"), ("vel", "vel_xsens_ms")):
        per: dict[str, float | None] = {}
        for e in est:
            s = e.joy_ns if source == "joy" else e.vel_ns
            per[TRANSITION_NAMES[e.index]] = (
                None if s is None or e.xsens_ns is None else (s - e.xsens_ns) / NS_PER_MS
            )
        values = [abs(v) for v in per.values() if v is not None]
        worst_ms = max(values) if values else None
        verdict = judge(worst_ms, lim[key])
        add(
            Finding(
                key,
                verdict,
                "no Xsens transition to compare with"
                if worst_ms is None
                else f"{source.upper()} - Xsens worst {worst_ms:.0f} ms",
                {"per_transition_ms": per, "worst_abs_ms": worst_ms},
            )
        )

    # Xsens dropouts and whether they touch a transition.
    d = labels.dropouts
    if trial.xsens is None:
        add(
            Finding(
                "xsens_dropouts", WARN, "no Xsens recording: fallback labels", {"present": False}
            )
        )
    else:
        spans = []
        total = 0.0
        starts = d["start_ns"].to_numpy(np.int64) if len(d) else np.zeros(0, np.int64)
        ends = d["end_ns"].to_numpy(np.int64) if len(d) else np.zeros(0, np.int64)
        kinds = d["kind"].astype(str).tolist() if len(d) else []
        for a, b, kind in zip(starts.tolist(), ends.tolist(), kinds, strict=True):
            length = (b - a) / NS_PER_S
            total += length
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
                    "duration_s": round(length, 3),
                    "transitions_touched": near,
                }
            )
        unusable = [TRANSITION_NAMES[e.index] for e in est if "contacts-unusable" in e.flags]
        verdict = worst(
            [
                judge(total, lim["xsens_dropout_s"]),
                judge(len(unusable), lim["dropouts_at_transitions"]),
            ]
        )
        no_contacts = bool((trial.xsens[["lh", "lt", "rh", "rt"]].to_numpy() < 0).all())
        msg = (
            "the Xsens export has no foot contacts"
            if no_contacts
            else f"{len(spans)} dropout(s), {total:.2f} s"
            + (f"; contacts unusable at {', '.join(unusable)}" if unusable else "")
            if spans or unusable
            else "contacts usable throughout"
        )
        add(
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
        )

    # Where each final transition came from.
    origins = {TRANSITION_NAMES[e.index]: e.origin for e in est}
    fallback = [name for name, o in origins.items() if o not in ("xsens", "xsens-rule")]
    add(
        Finding(
            "transition_sources",
            FAIL if "none" in origins.values() else (WARN if fallback else PASS),
            f"fallback at {', '.join(fallback)}" if fallback else "every transition from Xsens",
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
    )

    # Strides.
    strides = labels.strides
    add(
        Finding(
            "stride_anomalies",
            judge(len(strides), lim["stride_anomalies"]),
            f"{len(strides)} stride(s) outside 0.25-2.25 s"
            if len(strides)
            else "strides plausible",
            {
                "count": len(strides),
                "strides_s": [round(float(x), 3) for x in strides["stride_s"]]
                if len(strides)
                else [],
                "events": len(labels.events),
            },
        )
    )

    # Implausible action durations.
    frame_t = trial.frames["t_ns"].to_numpy(np.int64)
    t0, t1 = int(frame_t[0]), int(frame_t[-1])
    bounds = [t0, *[e.final_ns for e in est], t1]
    durations = {
        DURATION_KEYS[i]: (bounds[i + 1] - bounds[i]) / NS_PER_S for i in range(len(bounds) - 1)
    }
    outside = {}
    for name, dur in durations.items():
        lo, hi = th.durations.get(name, (0.0, math.inf))
        err = max(lo - dur, dur - hi, 0.0)
        if err > 0:
            outside[name] = round(err, 3)
    worst_err = max(outside.values(), default=0.0)
    add(
        Finding(
            "action_durations",
            judge(worst_err, lim["duration_error_s"]) if outside else PASS,
            ", ".join(f"{k} {durations[k]:.2f} s" for k in outside) or "durations plausible",
            {"durations_s": {k: round(v, 3) for k, v in durations.items()}, "outside_s": outside},
        )
    )

    out.extend(_sync_findings(trial, th, depth_pct))
    out.append(_balance_finding(labels, th))
    return out


def _vel_direction(labels: TrialLabels) -> str | None:
    w = labels.vel["w"].to_numpy(np.float64) if len(labels.vel) else np.zeros(0)
    if len(w) == 0 or np.abs(w).max() < 1e-3:
        return None
    return "right" if w[np.argmax(np.abs(w))] < 0 else "left"


def _find_numbers(obj: Any, words: tuple[str, ...], path: str = "") -> dict[str, float]:
    """Numbers anywhere in a JSON tree whose key mentions one of `words` (sync.json evidence)."""
    found: dict[str, float] = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            sub = f"{path}.{k}" if path else str(k)
            if _num(v) and any(w in str(k).lower() for w in words):
                found[sub] = float(v)
            elif isinstance(v, dict | list):
                found.update(_find_numbers(v, words, sub))
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:50]):
            found.update(_find_numbers(v, words, f"{path}[{i}]"))
    return found


def _sync_findings(trial: SyncedTrial, th: Thresholds, depth_pct: float | None) -> list[Finding]:
    lim = th.limits
    sync = trial.sync
    out: list[Finding] = []
    evidence = sync.get("evidence") or {}
    evidence = evidence if isinstance(evidence, dict) else {}
    # The clock fit's own uncertainty of the Xsens start is the verdict's measure; residuals
    # between the independent estimates are shown beside it.
    sd = _find_numbers({"u": sync.get("uncertainty") or {}, "e": evidence}, ("start_sd_ms",))
    start_sd = max(sd.values()) if sd else None
    residuals = _find_numbers(evidence, ("residual",))
    quality = _find_numbers(evidence, ("fit_quality", "correlation"))
    fallbacks = evidence.get("fallbacks") or []
    fallbacks = fallbacks if isinstance(fallbacks, list) else [fallbacks]
    notes = [str(n) for n in (evidence.get("notes") or [])]
    out.append(
        Finding(
            "clock_fit",
            worst(
                [
                    judge(start_sd, lim["clock_start_sd_ms"]),
                    judge(len(fallbacks), lim["clock_fallbacks"]),
                ]
            ),
            f"method {sync.get('method', '?')}"
            + (f", Xsens start ±{start_sd:.2f} ms" if start_sd is not None else "")
            + (f", fallbacks: {'; '.join(map(str, fallbacks))}" if fallbacks else ""),
            {
                "method": sync.get("method"),
                "xsens_start_ns": sync.get("xsens_start_ns"),
                "xsens_clock_ppm": sync.get("xsens_clock_ppm"),
                "start_sd_ms": start_sd,
                "residuals": residuals,
                "fit_quality": quality,
                "fallbacks": [str(f) for f in fallbacks],
                "notes": notes,
            },
        )
    )
    warnings = [str(w) for w in (sync.get("warnings") or [])]
    out.append(
        Finding(
            "sync_warnings",
            judge(len(warnings), lim["sync_warnings"]),
            f"{len(warnings)} warning(s) from sync" if warnings else "none",
            {"warnings": warnings},
        )
    )

    # Truncated inputs: the recorder died; sync kept what was complete.
    truncated = []
    xs_info = sync.get("xsens") or {}
    if isinstance(xs_info, dict) and xs_info.get("truncated"):
        truncated.append("xsens")
    bag_info = sync.get("bag") or {}
    if isinstance(bag_info, dict) and bag_info.get("truncated"):
        truncated.append("bag")
    truncated += [w for w in warnings if "truncat" in w.lower() and not w.startswith("xsens:")]
    out.append(
        Finding(
            "truncated_inputs",
            judge(len(truncated), lim["truncated_inputs"]),
            "; ".join(truncated) or "inputs complete",
            {
                "truncated": truncated,
                "xsens_frames": xs_info.get("frames") if isinstance(xs_info, dict) else None,
            },
        )
    )

    # Hardware trigger edges in the walker recording.
    triggers = trial.events.loc[trial.events["source"] == "trigger", "kind"].astype(str).tolist()
    missing_edges = [edge for edge in ("start", "stop") if edge not in triggers]
    out.append(
        Finding(
            "triggers",
            judge(len(missing_edges), lim["missing_triggers"]),
            f"no {' or '.join(missing_edges)} trigger in the walker recording"
            if missing_edges
            else "start and stop triggers present",
            {"triggers": triggers, "missing": missing_edges},
        )
    )

    # Camera: dropped and duplicated frames, stamp jitter.
    frames = trial.frames
    camera = sync.get("camera") or {}
    rate = float(camera.get("nominal_rate_hz") or 30.0)
    if "gap_before" in frames:
        gaps = frames["gap_before"].to_numpy(np.int64)
        dropped = int(gaps[gaps > 0].sum())
        bursts = [int(g) for g in gaps[gaps > 0]]
    else:
        listed = [d for d in camera.get("dropped_frames") or [] if isinstance(d, dict)]
        bursts = [int(d.get("missing") or d.get("count") or 1) for d in listed]
        dropped = sum(bursts)
    n = len(frames)
    pct = 100.0 * dropped / max(1, n + dropped)
    out.append(
        Finding(
            "dropped_frames",
            judge(pct, lim["dropped_frames_pct"]),
            f"{dropped} camera frame(s) dropped ({pct:.2f} %), longest gap {max(bursts, default=0)}"
            if dropped
            else "no camera frame dropped",
            {
                "frames": n,
                "dropped": dropped,
                "dropped_pct": round(pct, 3),
                "gaps": len(bursts),
                "longest_gap": max(bursts, default=0),
                "effective_rate_hz": camera.get("effective_rate_hz"),
            },
        )
    )
    flagged = int(frames["duplicate"].sum()) if "duplicate" in frames else 0
    dup_info = camera.get("duplicated_frames")
    removed = 0
    if isinstance(dup_info, dict):  # exact duplicates are removed from frames.parquet
        removed = len(dup_info.get("exact_removed") or [])
    elif isinstance(dup_info, list):
        removed = len(dup_info)
    out.append(
        Finding(
            "duplicated_frames",
            judge(flagged + removed, lim["duplicated_frames"]),
            f"{removed} exact duplicate(s) removed by sync, {flagged} flagged"
            if flagged + removed
            else "no duplicated frame",
            {"removed": removed, "flagged": flagged},
        )
    )
    t = frames["t_ns"].to_numpy(np.int64)
    period = NS_PER_S / rate
    dt = np.diff(t).astype(np.float64)
    steps = np.maximum(1, np.round(dt / period))
    jitter = np.abs(dt - steps * period) / NS_PER_MS
    worst_jit = float(jitter.max()) if len(jitter) else 0.0
    where = int(np.argmax(jitter)) + 1 if len(jitter) else 0
    out.append(
        Finding(
            "stamp_jitter",
            judge(worst_jit, lim["frame_jitter_ms"]),
            f"worst |stamp interval - period| {worst_jit:.1f} ms at frame {where}",
            {
                "worst_ms": round(worst_jit, 2),
                "worst_frame_index": where,
                "p95_ms": round(float(np.percentile(jitter, 95)), 2) if len(jitter) else 0.0,
                "over_threshold": int((jitter > lim["frame_jitter_ms"][0]).sum()),
                "non_monotonic": len(camera.get("non_monotonic") or [])
                if isinstance(camera.get("non_monotonic"), list)
                else camera.get("non_monotonic"),
            },
        )
    )

    # Depth corruption: sync.json or frames.parquet may carry it; else it was not measured.
    depth = _depth_fraction(trial)
    measured = depth is None and depth_pct is not None
    depth = depth if depth is not None else depth_pct
    out.append(
        Finding(
            "depth_corruption",
            judge(depth, lim["depth_corrupt_pct"]),
            "not measured (synced/ carries no depth statistics)"
            if depth is None
            else f"{depth:.1f} % of depth pixels invalid"
            + (" (sampled frames)" if measured else ""),
            {"corrupt_pct": depth, "from_sampled_frames": measured},
        )
    )
    return out


def _depth_fraction(trial: SyncedTrial) -> float | None:
    for key in ("depth_corrupt_fraction", "depth_invalid_fraction"):
        value = (trial.sync.get("camera") or {}).get(key, trial.sync.get(key))
        if isinstance(value, int | float) and not isinstance(value, bool):
            return 100.0 * float(value)
    for column in ("depth_invalid_frac", "depth_corrupt_frac", "depth_invalid_fraction"):
        if column in trial.frames.columns:
            return 100.0 * float(np.nanmean(trial.frames[column].to_numpy(np.float64)))
    return None


def _balance_finding(labels: TrialLabels, th: Thresholds) -> Finding:
    lab = labels.labels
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
    return Finding(
        "class_balance",
        judge(len(short), th.limits["classes_without_sequence"]),
        f"no {need}-frame run for {', '.join(short)}" if short else "every class gives a sequence",
        {
            "rate_hz": th.balance_rate_hz,
            "frames_per_class": frames,
            "sequences_per_class": sequences,
            "frames_needed": need,
        },
    )


def trial_verdict(findings: list[Finding]) -> str:
    """The trial's verdict: its worst finding."""
    return worst([f.verdict for f in findings])


def findings_frame(findings: list[Finding]) -> pd.DataFrame:
    """Findings as a table (check, verdict, message)."""
    return pd.DataFrame(
        [(f.check, f.verdict, f.message) for f in findings], columns=["check", "verdict", "message"]
    )
