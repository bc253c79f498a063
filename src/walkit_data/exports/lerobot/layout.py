"""The LeRobot v3.0 layout of `export lerobot`: its keys, file paths and features, info.json, and
the episode cache's files."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy.typing as npt

from walkit_data import __version__
from walkit_data.contracts import CAMERA_RATE_HZ, CLASS_NAMES, CONTACT_COLUMNS

CODEBASE_VERSION = "v3.0"
FPS = int(CAMERA_RATE_HZ)
CHUNKS_SIZE = 1000
RGB_KEY = "observation.images.rgb"
DEPTH_KEY = "observation.images.depth"
VIDEO_KEYS = (RGB_KEY, DEPTH_KEY)
STATE_KEY = "observation.state"
STATE_VALID_KEY = "observation.state_valid"
ACTION_VALID_KEY = "observation.action_valid"
STATE_NAMES = ("v_odom", "w_odom", *CONTACT_COLUMNS)
ACTION_NAMES = ("v_ref", "w_ref")
LABEL_KEYS = ("label", "label_joy", "label_vel", "label_xsens")
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
DEPTH_MM_PATH = "depth_mm/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
DEPTH_MM_COLUMN = "depth_mm"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
CARD_FILE = "README.md"
STAGING_DIR = "episodes"  # inside the sibling bookkeeping folder
LEGACY_STAGING_DIR = ".episodes"  # inside the dataset folder, before the sibling folder
EPISODE_FILE = "episode.json"
ROWS_FILE = "rows.parquet"
DEPTH_FILE = "depth_mm.parquet"
VIDEO_FILES = {RGB_KEY: "rgb.mp4", DEPTH_KEY: "depth.mp4"}
VIDEO_CODEC = "libx264"  # PyAV's wheel encodes H.264 here; LeRobot decodes it with PyAV too
VIDEO_CRF = 18
VIDEO_GOP = 10  # a key frame every 1/3 s: LeRobot seeks to each sample's timestamp
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
# The depth visualisation's range: 1 + 254 · min(mm, range) / range; 0 = no reading. The
# walker's camera looks down at the user's legs from 0.40 m: what it sees lies within 3 m.
DEPTH_RANGE_MM = 3000
DEPTH_SATURATION_MM = 65_000  # at or above: saturated (sunlight), as the masks take it

Array = npt.NDArray[Any]
Stats = dict[str, list[Any]]


def episode_files(number: int) -> list[str]:
    """The files of episode `number`: its data rows, its two videos and its exact depth."""
    chunk, file = divmod(number, CHUNKS_SIZE)
    return [
        DATA_PATH.format(chunk_index=chunk, file_index=file),
        *(
            VIDEO_PATH.format(video_key=key, chunk_index=chunk, file_index=file)
            for key in VIDEO_KEYS
        ),
        DEPTH_MM_PATH.format(chunk_index=chunk, file_index=file),
    ]


def _files_written(episodes: int) -> list[str]:
    """Every file an export of this many episodes writes (relative to the dataset folder)."""
    written = [CARD_FILE, "meta/info.json", "meta/stats.json", "meta/tasks.parquet", EPISODES_PATH]
    for number in range(episodes):
        written.extend(episode_files(number))
    return written


def _value(dtype: str) -> dict[str, str]:
    return {"dtype": dtype, "_type": "Value"}


def _sequence(length: int) -> dict[str, Any]:
    return {"feature": _value("float32"), "length": length, "_type": "Sequence"}


def hf_data_features() -> dict[str, Any]:
    """The `datasets` features of the data/ rows (also the Parquet `huggingface` metadata)."""
    return {
        "index": _value("int64"),
        "episode_index": _value("int64"),
        "frame_index": _value("int64"),
        "timestamp": _value("float32"),
        "task_index": _value("int64"),
        "t_ns": _value("int64"),
        STATE_KEY: _sequence(len(STATE_NAMES)),
        STATE_VALID_KEY: _sequence(len(STATE_NAMES)),
        "action": _sequence(len(ACTION_NAMES)),
        ACTION_VALID_KEY: _sequence(len(ACTION_NAMES)),
        **{key: _value("int64") for key in LABEL_KEYS},
    }


def hf_depth_features() -> dict[str, Any]:
    """The `datasets` features of the depth_mm/ rows: the PNG is an Image (16-bit, mm)."""
    return {
        "index": _value("int64"),
        "episode_index": _value("int64"),
        "frame_index": _value("int64"),
        "subject": _value("string"),
        "trial": _value("string"),
        "trial_frame_index": _value("int64"),
        "t_ns": _value("int64"),
        DEPTH_MM_COLUMN: {"_type": "Image"},
    }


def _hf_metadata(features: dict[str, Any]) -> dict[bytes, bytes]:
    return {b"huggingface": json.dumps({"info": {"features": features}}).encode()}


def _video_feature(height: int, width: int, extra: dict[str, Any]) -> dict[str, Any]:
    return {
        "dtype": "video",
        "shape": [height, width, 3],
        "names": ["height", "width", "channels"],
        "info": {
            "video.height": height,
            "video.width": width,
            "video.codec": "h264",
            "video.pix_fmt": "yuv420p",
            "video.is_depth_map": False,
            "video.fps": FPS,
            "video.channels": 3,
            "has_audio": False,
            **extra,
        },
    }


def _features(shape: tuple[int, int]) -> dict[str, Any]:
    height, width = shape
    class_names = {str(i): name for i, name in enumerate(CLASS_NAMES)}

    def scalar(dtype: str) -> dict[str, Any]:
        return {"dtype": dtype, "shape": [1], "names": None}

    def vector(names: Sequence[str]) -> dict[str, Any]:
        return {"dtype": "float32", "shape": [len(names)], "names": list(names)}

    depth_info = {
        "depth.encoding": (
            f"grey 0 = no reading (0 mm or >= {DEPTH_SATURATION_MM} mm); else "
            f"1 + 254 * min(depth_mm, {DEPTH_RANGE_MM}) / {DEPTH_RANGE_MM}, on all three channels"
        ),
        "depth.range_mm": DEPTH_RANGE_MM,
        "depth.exact": f"{DEPTH_MM_PATH} ({DEPTH_MM_COLUMN}: 16-bit PNG, mm)",
    }
    return {
        RGB_KEY: _video_feature(height, width, {}),
        DEPTH_KEY: _video_feature(height, width, depth_info),
        STATE_KEY: vector(STATE_NAMES),
        STATE_VALID_KEY: vector(STATE_NAMES),
        "action": vector(ACTION_NAMES),
        ACTION_VALID_KEY: vector(ACTION_NAMES),
        **{
            key: {**scalar("int64"), "info": {"classes": class_names, "no_label": -1}}
            for key in LABEL_KEYS
        },
        "t_ns": {**scalar("int64"), "info": {"unit": "ns, walker clock"}},
        "timestamp": scalar("float32"),
        "frame_index": scalar("int64"),
        "episode_index": scalar("int64"),
        "index": scalar("int64"),
        "task_index": scalar("int64"),
    }


def _info(
    episodes: int,
    frames: int,
    tasks: int,
    split_ranges: dict[str, list[int]],
    shape: tuple[int, int],
) -> dict[str, Any]:
    """meta/info.json."""
    return {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": "smart-walker",
        "total_episodes": episodes,
        "total_frames": frames,
        "total_tasks": tasks,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": FPS,
        "splits": {split: f"{lo}:{hi}" for split, (lo, hi) in split_ranges.items()},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": _features(shape),
        "walkit_data": {
            "version": __version__,
            "classes": list(CLASS_NAMES),
            "depth_mm_path": DEPTH_MM_PATH,
        },
    }
