"""Recording faults: what `--faults` injects into a trial (seeded, recorded in truth.json).

Without `--faults` only the defaults of docs/design.md apply (camera stamp jitter, receive delays,
the 10 % Xsens foot-contact dropouts). With it, each trial draws: dropped camera frames (0.5 %,
some in bursts), duplicated frames, timestamp jitter bursts, extra Xsens contact dropouts, a
missing stop trigger, and a truncated bag or MVNX (cut mid-record / mid-frame).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class FaultRates:
    """How often each fault appears in a trial when faults are enabled."""

    dropped_frame_rate: float = 0.005  # fraction of camera frames lost
    burst_share: float = 0.5  # share of the lost frames that go in bursts of 2-6
    duplicated_frame_rate: float = 0.002
    jitter_burst_probability: float = 0.3  # a 0.5-2 s stretch of stamp jitter sd 8-15 ms
    extra_dropout_probability: float = 0.2  # one more Xsens contact dropout
    missing_stop_trigger_probability: float = 0.1
    truncated_bag_probability: float = 0.05
    truncated_mvnx_probability: float = 0.05


@dataclass(frozen=True)
class JitterBurst:
    """A stretch of camera frames whose header stamps jitter much more than usual."""

    first_frame: int
    last_frame: int
    sd_ns: int


@dataclass
class FaultPlan:
    """The faults drawn for one trial (all empty/False without `--faults`)."""

    enabled: bool = False
    dropped_frames: list[int] = field(default_factory=list)  # nominal camera frame indices
    duplicated_frames: list[int] = field(default_factory=list)
    jitter_bursts: list[JitterBurst] = field(default_factory=list)
    extra_xsens_dropouts: int = 0
    missing_stop_trigger: bool = False
    truncate_bag_fraction: float | None = None
    truncate_mvnx_fraction: float | None = None

    def as_records(self) -> list[dict[str, object]]:
        """The camera/trigger faults as truth.json `faults` entries (others add their own)."""
        records: list[dict[str, object]] = []
        if self.dropped_frames:
            records.append({"kind": "dropped_frames", "frames": list(self.dropped_frames)})
        if self.duplicated_frames:
            records.append({"kind": "duplicated_frames", "frames": list(self.duplicated_frames)})
        for burst in self.jitter_bursts:
            records.append(
                {
                    "kind": "stamp_jitter_burst",
                    "first_frame": burst.first_frame,
                    "last_frame": burst.last_frame,
                    "sd_ns": burst.sd_ns,
                }
            )
        if self.missing_stop_trigger:
            records.append({"kind": "missing_stop_trigger"})
        return records


def draw_faults(
    n_frames: int,
    rng: np.random.Generator,
    *,
    enabled: bool,
    rates: FaultRates | None = None,
    camera_rate_hz: float = 30.0,
) -> FaultPlan:
    """Draw one trial's faults.

    Args:
        n_frames: nominal number of camera frames of the trial.
        rng: the trial's fault stream (drawn from even when disabled, so enabling faults does
            not change the other streams).
        enabled: `--faults`.
        rates: fault rates (FaultRates() defaults).
        camera_rate_hz: to size jitter bursts in frames.

    Returns:
        The plan; empty when disabled.
    """
    rates = rates or FaultRates()
    if not enabled or n_frames < 10:
        return FaultPlan()
    lost = max(1, round(rates.dropped_frame_rate * n_frames))
    dropped: set[int] = set()
    in_bursts = max(2, round(lost * rates.burst_share)) if lost >= 2 else 0
    while len(dropped) < in_bursts:
        # Bursts of 2-6 frames, never many more than the trial's share of lost frames.
        length = min(int(rng.integers(2, 7)), max(2, in_bursts - len(dropped)))
        first = int(rng.integers(1, n_frames - length - 1))
        dropped.update(range(first, first + length))
    while len(dropped) < lost:
        dropped.add(int(rng.integers(1, n_frames - 1)))
    duplicated = set()
    for _ in range(max(1, round(rates.duplicated_frame_rate * n_frames))):
        candidate = int(rng.integers(1, n_frames - 1))
        if candidate not in dropped:
            duplicated.add(candidate)
    bursts = []
    if rng.random() < rates.jitter_burst_probability:
        length = int(rng.uniform(0.5, 2.0) * camera_rate_hz)
        first = int(rng.integers(0, max(1, n_frames - length)))
        bursts.append(
            JitterBurst(first, min(n_frames - 1, first + length), int(rng.uniform(8, 15) * 1e6))
        )
    extra = int(rng.random() < rates.extra_dropout_probability)
    missing_stop = bool(rng.random() < rates.missing_stop_trigger_probability)
    truncate_bag = (
        float(rng.uniform(0.5, 0.95)) if rng.random() < rates.truncated_bag_probability else None
    )
    truncate_mvnx = (
        float(rng.uniform(0.5, 0.95)) if rng.random() < rates.truncated_mvnx_probability else None
    )
    return FaultPlan(
        enabled=True,
        dropped_frames=sorted(dropped),
        duplicated_frames=sorted(duplicated),
        jitter_bursts=bursts,
        extra_xsens_dropouts=extra,
        missing_stop_trigger=missing_stop,
        truncate_bag_fraction=truncate_bag,
        truncate_mvnx_fraction=truncate_mvnx,
    )
