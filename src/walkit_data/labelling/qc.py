"""QC thresholds and the entry points that run the checks of `checks.CHECKS` (the registry)."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import pandas as pd

from walkit_data.config_keys import check_keys
from walkit_data.formats.synced import SyncRecord
from walkit_data.labelling import checks
from walkit_data.labelling.errors import ThresholdsError
from walkit_data.labelling.findings import (
    DURATION_KEYS,
    FAIL,
    PASS,
    TRANSITION_NAMES,
    VERDICT_RANK,
    WARN,
    Finding,
    judge,
    worst,
)
from walkit_data.labelling.labels import TrialLabels
from walkit_data.labelling.trial import SyncedTrial

__all__ = [
    "DURATION_KEYS", "FAIL", "PASS", "TRANSITION_NAMES", "VERDICT_RANK", "WARN", "Finding",
    "Thresholds", "check_acquisition", "check_trial", "default_thresholds_path", "findings_frame",
    "judge", "load_thresholds", "trial_verdict", "worst",
]  # fmt: skip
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
    _check_tables(data, path)  # a misspelt check or entry must not be ignored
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
                if not (_num(x) and math.isfinite(x)):
                    raise ThresholdsError(f"[balance] {name} must be a finite number", path=path)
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
    if base is None:  # the shipped file: every registered check finds its limits
        _require_tables(limits, path)
    return Thresholds(
        limits=limits,
        durations=durations,
        balance_rate_hz=float(balance["rate_hz"]),
        sequence_length=int(balance["sequence_length"]),
        margin_frames=int(balance["margin_frames"]),
        source=str(path) if base is not None else "default",
    )


def _check_tables(data: dict[str, Any], path: Path) -> None:
    """Every table of a thresholds file is one the registry's checks read (or a setting)."""
    known = checks.limit_names()
    for check in checks.CHECKS:
        if check.name in data and check.name not in known:
            tables = ", ".join(f"[{t}]" for t in check.limits)
            where = f"its thresholds are {tables}" if tables else "it has no thresholds"
            raise ThresholdsError(f"[{check.name}] is a check, not a thresholds table: {where}",
                                  path=path)  # fmt: skip
    check_keys(
        data, (*_TOP_LEVEL_KEYS, *known), "the QC thresholds", path=path, error=ThresholdsError
    )


def _require_tables(limits: dict[str, tuple[float, float]], path: Path) -> None:
    for check in checks.CHECKS:
        missing = [t for t in check.limits if t not in limits]
        if missing:
            raise ThresholdsError(f"no [{missing[0]}] table for the check {check.name}", path=path)


def _num(x: object) -> bool:
    # NaN compares false with everything: a limit of nan would pass every trial in silence
    # (inf is a number here: "never warn").
    return isinstance(x, int | float) and not isinstance(x, bool) and not math.isnan(x)


def check_trial(
    trial: SyncedTrial, labels: TrialLabels, th: Thresholds, depth_pct: float | None = None
) -> list[Finding]:
    """Run every TRIAL check of the registry (`checks.CHECKS`) on one labelled trial.

    Args:
        trial: the synced trial.
        labels: its labels (from `label_synced`).
        th: thresholds.
        depth_pct: % of invalid depth pixels measured on decoded frames (None: not measured;
            statistics in sync.json or frames.parquet take precedence).

    Returns:
        The findings, in the registry's order.
    """
    return checks.run_trial_checks(checks.TrialEvidence(trial, labels, th, depth_pct))


def check_acquisition(syncs: dict[str, SyncRecord], th: Thresholds) -> list[Finding]:
    """Run every ACQUISITION check of the registry over the trials' sync.json.

    Args:
        syncs: each trial's sync.json, by trial id (S01/T01).
        th: thresholds.

    Returns:
        The acquisition's findings, stated once (qc.json `acquisition`, the report's top).
    """
    return checks.run_acquisition_checks(checks.AcquisitionEvidence(syncs, th))


def trial_verdict(findings: list[Finding]) -> str:
    """The trial's verdict: its worst finding."""
    return worst([f.verdict for f in findings])


def findings_frame(findings: list[Finding]) -> pd.DataFrame:
    """Findings as a table (check, verdict, message)."""
    return pd.DataFrame(
        [(f.check, f.verdict, f.message) for f in findings], columns=["check", "verdict", "message"]
    )
