"""Where a label or a final transition came from: the one spelling of every source name.

The values are the strings transitions.parquet, qc.json and the report carry (`origin`), so a
member compares and serialises as its string.
"""

from __future__ import annotations

from enum import StrEnum


class LabelSource(StrEnum):
    """The origin of a transition (transitions.parquet `origin`, qc.json `origins`)."""

    XSENS = "xsens"  # the improved rule on the Xsens contacts and pelvis heading
    XSENS_RULE = "xsens-rule"  # the study's reference rule (no pelvis orientation)
    KINEMATICS = "kinematics"  # foot motion or the pelvis heading rate where contacts fail
    FUSION = "fusion"  # JOY and VEL, each shifted by its typical offset
    JOY = "joy"  # the operator's press alone
    JOY_EARLY = "joy-early"  # a press made before the person could move (JOY stream only)
    VEL = "vel"  # the walker's velocity reference alone
    MANUAL = "manual"  # a person's correction (review.json)
    NONE = "none"  # no source at all: the search window's middle


XSENS_SOURCES: frozenset[LabelSource] = frozenset({LabelSource.XSENS, LabelSource.XSENS_RULE})
"""Final transitions from Xsens; any other origin but a person's (`manual`) is a fallback."""


def is_fallback(origin: str) -> bool:
    """True when a final transition came from a fallback rule: neither from Xsens nor placed
    by a person (a correction is what a fallback lacks, not another fallback)."""
    return origin not in XSENS_SOURCES and origin != LabelSource.MANUAL
