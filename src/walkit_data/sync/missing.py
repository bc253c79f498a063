"""Raw values that are not numbers (`nan`, `inf`): what sync keeps of them, and what it refuses.

A number that is not a number is not data. Sync never lets one through as if it were:

- an Xsens segment channel (position, velocity, orientation, angular velocity of the pelvis and
  the feet, from an MVNX or an MVN workbook) with a component that is not a number at a frame
  keeps that frame, with the whole vector null in xsens.parquet (a position with one unknown
  axis is no position, a quaternion with one unknown component no rotation);
- a foot contact that is not a number is unknown (-1 in xsens.parquet and frames.parquet), never
  0 ("no contact"): labelling treats it as a contact dropout;
- a walker odometry or cmd_vel message with a velocity that is not a number is dropped: the
  odometry is interpolated across it, the reference before it stays in force.

Each such channel is recorded (`MissingValues`, sync.json `missing_values`) and named in a sync
warning, and label-qc's `missing_values` check judges how much is missing. When more than
`REFUSED_SHARE` of a channel's samples are not numbers the recording is broken rather than
gappy (a failed export, a dead sensor): sync refuses the trial with one line naming the file,
the channel and the share.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import numpy.typing as npt

#: More than this share of a channel's samples not a number: the trial is refused.
REFUSED_SHARE: Final = 0.5


@dataclass(frozen=True)
class MissingValues:
    """One channel of one raw file with samples that are not numbers.

    Attributes:
        stream: "xsens" or "walker".
        channel: what is missing, as a person names it ("Pelvis position", "foot contacts",
            the topic "/walker/odom").
        count: samples without a number (Xsens frames, bag messages).
        total: samples of the channel in the file.
        unit: "frames" or "messages".
        first: the first such sample (its Xsens frame index, or its position on the topic).
        rate_hz: the channel's sample rate where it has one (Xsens), to state seconds.
    """

    stream: str
    channel: str
    count: int
    total: int
    unit: str
    first: int
    rate_hz: float | None = None

    @property
    def pct(self) -> float:
        """The share of the channel's samples that are missing, in %."""
        return 100.0 * self.count / self.total if self.total else 0.0

    @property
    def seconds(self) -> float | None:
        """How long the missing samples last at the channel's rate (None without a rate)."""
        return None if not self.rate_hz else self.count / self.rate_hz

    @property
    def refused(self) -> bool:
        """Whether so much is missing that sync refuses the trial."""
        return self.count > REFUSED_SHARE * self.total

    def describe(self) -> str:
        """`Pelvis position: not a number in 300 of 1713 frames (17.5 %, 5.00 s, from frame
        600)`."""
        extent = f"{self.pct:.1f} %"
        if self.seconds is not None:
            extent += f", {self.seconds:.2f} s"
        first = "frame" if self.unit == "frames" else "message"
        return (
            f"{self.channel}: not a number in {self.count} of {self.total} {self.unit} "
            f"({extent}, from {first} {self.first})"
        )

    def refusal(self) -> str:
        """The one-line reason sync refuses the trial for."""
        return (
            f"{self.describe()}: more than {REFUSED_SHARE:.0%} missing, refused "
            "(re-export the recording)"
        )

    def to_json(self) -> dict[str, Any]:
        """The sync.json `missing_values` entry."""
        record: dict[str, Any] = {
            "stream": self.stream,
            "channel": self.channel,
            "count": self.count,
            "of": self.total,
            "unit": self.unit,
            "pct": round(self.pct, 3),
            "first": self.first,
        }
        if self.seconds is not None:
            record["seconds"] = round(self.seconds, 3)
        return record


def rows_not_finite(values: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
    """Per row of a (n,) or (n, k) array: whether any of its values is NaN or infinite."""
    finite: npt.NDArray[np.bool_] = np.isfinite(values)
    if finite.ndim > 1:
        finite = np.asarray(finite.all(axis=1), dtype=np.bool_)
    return ~finite
