"""Names, ids and schema versions shared by every stage (docs/contracts.md)."""

from __future__ import annotations

from collections.abc import Collection
from enum import IntEnum
from typing import Final


class Action(IntEnum):
    """Class ids of the motion decoding task; -1 (NO_LABEL) marks an unlabelled frame."""

    STOP = 0
    WALK = 1
    TR = 2
    TL = 3


NO_LABEL: Final = -1
CLASS_NAMES: Final[tuple[str, ...]] = tuple(action.name for action in Action)

SCHEMA_VERSION: Final = 1

NS_PER_S: Final = 1_000_000_000
NS_PER_MS: Final = 1_000_000

CAMERA_RATE_HZ: Final = 30.0
XSENS_RATE_HZ: Final = 60.0
DATASET_RATE_HZ: Final = 15.0
SEQUENCE_LENGTH: Final = 40
WINDOW_LENGTH: Final = 4
SPLITS: Final[tuple[str, ...]] = ("train", "val", "test")  # subject-wise
# What the Hugging Face hub (and LeRobot) call each split: the pushed dataset's shards and the
# LeRobot export say "validation" where the dataset, the decoder and the CLI say "val".
HUB_SPLIT_NAMES: Final[dict[str, str]] = {"train": "train", "val": "validation", "test": "test"}
HUB_SPLITS: Final[tuple[str, ...]] = tuple(HUB_SPLIT_NAMES[split] for split in SPLITS)

# Default ROS topic names; acquisition.toml may override them.
TOPIC_RGB_COMPRESSED: Final = "/camera_lower/color/image_raw/compressed"
TOPIC_RGB_RAW: Final = "/camera_lower/color/image_raw"
TOPIC_DEPTH: Final = "/camera_lower/depth/image_raw"
TOPIC_DEPTH_COMPRESSED: Final = "/camera_lower/depth/image_raw/compressedDepth"
TOPIC_JOY: Final = "/joy"
TOPIC_CMD_VEL: Final = "/walker/cmd_vel"
TOPIC_WHEEL_CMD: Final = "/walker/wheel_cmd"
TOPIC_ODOM: Final = "/walker/odom"
TOPIC_TRIGGER: Final = "/walker/trigger"

DEFAULT_TOPICS: Final[dict[str, str]] = {
    "rgb": TOPIC_RGB_COMPRESSED,
    "depth": TOPIC_DEPTH,
    "joy": TOPIC_JOY,
    "cmd_vel": TOPIC_CMD_VEL,
    "wheel_cmd": TOPIC_WHEEL_CMD,
    "odom": TOPIC_ODOM,
    "trigger": TOPIC_TRIGGER,
}

# Foot-contact columns, in the order of the standard footContactDefinition.
CONTACT_COLUMNS: Final[tuple[str, str, str, str]] = ("lh", "lt", "rh", "rt")
# The label rule of a standstill inside a walk (a freeze): when the person stands on both feet,
# all four contacts on, for at least this long between the first heel-off and the last heel
# strike, it is STOP from the heel strike that ended the last step before it to the heel-off
# that starts the next; a shorter one is a hesitation and keeps the action it interrupts. Both
# the simulator's truth and the labels follow it.
FREEZE_MIN_S: Final = 1.0
MVNX_CONTACT_NAMES: Final[tuple[str, str, str, str]] = (
    "LeftFoot_Heel",
    "LeftFoot_Toe",
    "RightFoot_Heel",
    "RightFoot_Toe",
)

# raw/ layout (docs/contracts.md)
ACQUISITION_FILE: Final = "acquisition.toml"
SUBJECTS_FILE: Final = "subjects.csv"
SCHEDULE_FILE: Final = "schedule.csv"
BAG_FILE: Final = "walker.bag"
ROS2_BAG_DIR: Final = "walker"
MVNX_FILE: Final = "xsens.mvnx"
TRUTH_FILE: Final = "truth.json"

# synced/ layout (docs/contracts.md)
FRAMES_FILE: Final = "frames.parquet"
EVENTS_FILE: Final = "events.parquet"
XSENS_FILE: Final = "xsens.parquet"
SYNC_FILE: Final = "sync.json"
LABELS_FILE: Final = "labels.parquet"
TRANSITIONS_FILE: Final = "transitions.parquet"
LABELS_STAMP_FILE: Final = "labels.json"  # label-qc's stamp of what it wrote and checked
INDEX_FILE: Final = "index.parquet"
REVIEW_FILE: Final = "review.json"  # a person's corrections (walkit_data.formats.review)

FRAMES_COLUMNS: Final[tuple[str, ...]] = (
    "frame_index",
    "t_ns",
    "rgb_ref",
    "depth_ref",
    "v_ref",
    "w_ref",
    "v_odom",
    "w_odom",
    *CONTACT_COLUMNS,
)
EVENTS_COLUMNS: Final[tuple[str, ...]] = ("source", "kind", "t_ns", "value")
LABELS_COLUMNS: Final[tuple[str, ...]] = (
    "frame_index",
    "t_ns",
    "label_joy",
    "label_vel",
    "label_xsens",
    "label",
)
TRANSITIONS_COLUMNS: Final[tuple[str, ...]] = (
    "stream",
    "index",
    "from_label",
    "to_label",
    "t_ns",
    "origin",
)

# Default subject-wise split of the reference study.
DEFAULT_TEST_SUBJECTS: Final[tuple[int, ...]] = (8, 11, 15)
DEFAULT_VAL_SUBJECTS: Final[tuple[int, ...]] = (5,)


def split_of(subject: int, test_subjects: Collection[int], val_subjects: Collection[int]) -> str:
    """The split of a subject number, one of `SPLITS`: test, else val, else train."""
    if subject in test_subjects:
        return "test"
    if subject in val_subjects:
        return "val"
    return "train"


def subject_id(number: int) -> str:
    """Folder name of a subject: 3 -> "S03"."""
    return f"S{number:02d}"


def trial_id(number: int) -> str:
    """Folder name of a trial: 7 -> "T07"."""
    return f"T{number:02d}"


def expected_actions(direction: str) -> tuple[Action, ...]:
    """The action order of one trial: STOP, WALK, TR|TL, WALK, STOP."""
    turn = Action.TR if direction == "right" else Action.TL
    return (Action.STOP, Action.WALK, turn, Action.WALK, Action.STOP)
