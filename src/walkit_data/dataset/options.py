"""The options of `build-balanced`: every choice that shapes the dataset, recorded in info.json."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from walkit_data.contracts import (
    DATASET_RATE_HZ,
    DEFAULT_TEST_SUBJECTS,
    DEFAULT_VAL_SUBJECTS,
    HUB_SPLIT_NAMES,
    SEQUENCE_LENGTH,
    SPLITS,
    WINDOW_LENGTH,
    split_of,
)
from walkit_data.errors import UsageError


@dataclass(frozen=True)
class MaskOptions:
    """Human masks from depth (dissertation 3.4.3).

    Attributes:
        floor_tolerance: initial floor depth tolerance (FDT), relative to the floor depth.
        tolerance_step: FDT increase while the foreground is too large.
        max_tolerance: the FDT is never raised beyond this.
        max_foreground: foreground fraction of the whole image that triggers a higher FDT. The
            study used 15 % of its 480×480 frames; the simulated lower camera (HFOV 75°, 0.40 m
            high, pitched 45°) sees the legs over 15–20 % of the frame, so 15 % raises the FDT on
            clean frames and cuts the feet off (mean Dice 0.91 against the true masks, 0.996 at
            25 %). 25 % keeps the rule's purpose: floor noise makes the foreground far larger.
        roi: region kept by the correction (row0, row1, col0, col1) for 480×480 frames, scaled
            to the frame size; None keeps the whole frame (the default: the simulated camera
            sees no walker parts, and the study's crop (60, 450, 85, 365) would cut the thighs
            off the mask).
        sun_invalid_fraction: a depth frame with more zero/saturated pixels than this inside the
            ROI is sun-corrupted: its mask is flagged, never silently kept.
        saturation_mm: depth at or above this is saturated (no real return).
        background_frames: the first depth frames of a trial that make its background (floor)
            image.
    """

    floor_tolerance: float = 0.05
    tolerance_step: float = 0.05
    max_tolerance: float = 0.5
    max_foreground: float = 0.25
    roi: tuple[int, int, int, int] | None = None
    sun_invalid_fraction: float = 0.01
    saturation_mm: int = 65_000
    background_frames: int = 16


@dataclass(frozen=True)
class BuildOptions:
    """How the balanced dataset is built.

    Attributes:
        seed: seeds the draw of STOP and WALK sequences.
        fps: rate of the balanced set (frames are picked by time from the 30 Hz stream).
        sequence_length: consecutive frames per sequence.
        window: frames per decoder input (windows never cross sequences).
        margin_frames: preferred distance, in dataset frames, of a sequence from its class
            boundaries (class start = the later of JOY and VEL, and the final label must agree).
        min_margin_frames: the margin is reduced down to this when a class is short.
        test_subjects, val_subjects: subject numbers of the subject-wise splits; the rest train.
        untrimmed: write whole trials at 30 Hz under untrimmed/ (for online decoding).
        untrimmed_splits: the splits whose trials go to untrimmed/: the test subjects' by
            default; add "val" to tune online post-processing without looking at the test trials.
        transitions_s: write the frames within this many seconds of every label change of the
            train and validation trials, at the dataset rate, under transitions/ (0: none). The
            balanced set keeps away from class boundaries; a decoder that must place a
            transition to the step learns it from these frames.
        png_compression: PNG compression level 0-9 (1 is fast and still lossless).
        embed_images: also pack the balanced frames' PNG bytes into the data/ shards (the
            Hugging Face `Image` feature), for publishing; the PNG files stay.
        masks: human mask options.
        time_tolerance_ms: how far a 30 Hz frame may be from a 15 Hz grid time to be picked.
    """

    seed: int = 0
    fps: float = DATASET_RATE_HZ
    sequence_length: int = SEQUENCE_LENGTH
    window: int = WINDOW_LENGTH
    margin_frames: int = 8
    min_margin_frames: int = 2
    test_subjects: tuple[int, ...] = DEFAULT_TEST_SUBJECTS
    val_subjects: tuple[int, ...] = DEFAULT_VAL_SUBJECTS
    untrimmed: bool = True
    untrimmed_splits: tuple[str, ...] = ("test",)
    transitions_s: float = 2.0
    png_compression: int = 1
    embed_images: bool = False
    masks: MaskOptions = field(default_factory=MaskOptions)
    time_tolerance_ms: float = 1000.0 / 60.0

    def __post_init__(self) -> None:
        if self.sequence_length < self.window or self.window < 2:
            raise ValueError("sequence_length must be at least window, and window at least 2")
        if not 0 <= self.png_compression <= 9:
            raise ValueError(f"png_compression must be 0-9, got {self.png_compression}")
        if self.min_margin_frames < 0 or self.margin_frames < self.min_margin_frames:
            raise ValueError("need 0 <= min_margin_frames <= margin_frames")
        if not 0 <= self.transitions_s <= 30:
            raise ValueError(f"transitions_s must be 0-30 s, got {self.transitions_s}")
        unknown = set(self.untrimmed_splits) - set(SPLITS)
        if unknown or not self.untrimmed_splits:
            raise ValueError(
                f"untrimmed_splits must name train, val or test, got {list(self.untrimmed_splits)}"
            )
        if set(self.test_subjects) & set(self.val_subjects):
            raise ValueError("a subject cannot be in both the test and validation splits")

    def split_of(self, subject: int) -> str:
        """The split ("train", "val" or "test") of a subject number."""
        return split_of(subject, self.test_subjects, self.val_subjects)

    def keeps_untrimmed(self, subject: int) -> bool:
        """Whether the subject's whole trials are written under untrimmed/."""
        return self.untrimmed and self.split_of(subject) in self.untrimmed_splits

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-ready form, as recorded in info.json."""
        return asdict(self)


_OURS_OF_HUB_SPLIT = {hub: ours for ours, hub in HUB_SPLIT_NAMES.items()}


class SplitSubjectsError(UsageError):
    """A test or validation subject that the acquisition does not have (exit 2)."""


def _numbers(subjects: Iterable[int]) -> str:
    return ", ".join(str(n) for n in sorted(subjects))


def check_split_subjects(
    test_subjects: Iterable[int],
    val_subjects: Iterable[int],
    present: Iterable[int],
    *,
    where: Path | str,
) -> None:
    """Refuse split subjects that `where` does not hold: a split of them would be empty.

    The reference study's default (test 8, 11, 15; validation 5) on an acquisition of subjects
    1-4 would put every trial in train and leave validation and test empty; a dataset without a
    test split must be asked for (`--test-subjects ''`), never built by accident.

    Args:
        test_subjects: the test split's subject numbers.
        val_subjects: the validation split's subject numbers.
        present: the subject numbers the input lists (synced/index.parquet).
        where: the input, for the message.

    Raises:
        SplitSubjectsError: a named subject is not present (the message lists those present).
    """
    have = set(present)
    absent = [
        f"{what} {'subject' if len(missing) == 1 else 'subjects'} {_numbers(missing)}"
        for what, missing in (
            ("test", [n for n in test_subjects if n not in have]),
            ("validation", [n for n in val_subjects if n not in have]),
        )
        if missing
    ]
    if not absent:
        return
    shown = _numbers(have) or "none"
    raise SplitSubjectsError(
        f"{' and '.join(absent)} {'are' if len(absent) > 1 or 'subjects' in absent[0] else 'is'} "
        f"not in {where} (its subjects: {shown}): choose "
        "--test-subjects and --val-subjects among them (--test-subjects '' or "
        "--val-subjects '' for no such split)"
    )


def empty_split_notes(
    sizes: Mapping[str, int], test_subjects: Iterable[int], val_subjects: Iterable[int]
) -> list[str]:
    """One line for each split that holds nothing, saying why (so that none is silent).

    Args:
        sizes: split, ours or the hub's ("train", "val"/"validation", "test") -> its sequences
            or episodes.
        test_subjects: the test split's subject numbers.
        val_subjects: the validation split's subject numbers.

    Returns:
        "test split empty: no test subject asked (--test-subjects '')" and the like.
    """
    asked = {"test": tuple(test_subjects), "val": tuple(val_subjects)}
    option = {"test": "--test-subjects", "val": "--val-subjects"}
    notes: list[str] = []
    for split, size in sizes.items():
        if size:
            continue
        key = _OURS_OF_HUB_SPLIT.get(split, split)
        name = HUB_SPLIT_NAMES.get(key, key)  # the hub's name is the word: "validation"
        if key in asked and not asked[key]:
            notes.append(f"{name} split empty: no {name} subject asked ({option[key]} '')")
        elif key in asked:
            notes.append(
                f"{name} split empty: its subjects {_numbers(asked[key])} gave nothing "
                "(their trials failed or were skipped)"
            )
        else:
            notes.append(
                f"{name} split empty: every subject is a test or validation subject, or gave "
                "nothing"
            )
    return notes
