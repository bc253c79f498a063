"""A QC finding and its verdict: what one check measured on a trial or on the acquisition."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

PASS, WARN, FAIL = "PASS", "WARN", "FAIL"
VERDICT_RANK = {PASS: 0, WARN: 1, FAIL: 2}
TRANSITION_NAMES = ("walk start", "turn start", "turn end", "stop")
DURATION_KEYS = ("stop_before", "walk_before", "turn", "walk_after", "stop_after")


@dataclass
class Finding:
    """One QC check on one trial (or the acquisition): what was measured and what it means."""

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
