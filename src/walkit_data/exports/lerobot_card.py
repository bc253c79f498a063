"""The README.md card of a LeRobot export: what the Hub and `datasets.load_dataset` read.

The front matter is the one LeRobot's own datasets carry (licence, the `robotics` task, the
`LeRobot` tag, a `default` config naming `data/*/*.parquet`), plus a `subject_splits` config
whose train, validation and test splits are the episodes of the subject-wise splits, and a
`depth_mm` config for the exact depth. The text lists the splits, tasks and features.
"""

from __future__ import annotations

from typing import Any

from walkit_data.contracts import HUB_SPLITS
from walkit_data.dataset.hub import LICENSE, front_matter
from walkit_data.exports.common import Splits

TAGS = ("LeRobot", "smart-walker", "rgb-d", "gait", "human-motion")


def _split_files(info: dict[str, Any], pattern_key: str) -> dict[str, list[str]]:
    """The files of each split's episodes (one file per episode), by info.json's ranges."""
    from walkit_data.exports.lerobot.layout import CHUNKS_SIZE

    pattern = info["walkit_data"]["depth_mm_path"] if pattern_key == "depth" else info["data_path"]
    files: dict[str, list[str]] = {}
    for split in HUB_SPLITS:
        if split not in info["splits"]:
            continue
        low, high = (int(part) for part in info["splits"][split].split(":"))
        files[split] = [
            pattern.format(chunk_index=number // CHUNKS_SIZE, file_index=number % CHUNKS_SIZE)
            for number in range(low, high)
        ]
    return files


def card_header(info: dict[str, Any]) -> str:
    """The YAML front matter: licence, task, tags and the three configs."""
    by_split = _split_files(info, "data")
    header = {
        "license": LICENSE,
        "task_categories": ["robotics"],
        "tags": list(TAGS),
        "configs": [
            {
                "config_name": "default",
                "default": True,
                "data_files": [{"split": "train", "path": "data/*/*.parquet"}],
            },
            {
                "config_name": "subject_splits",
                "data_files": [
                    {"split": split, "path": paths} for split, paths in by_split.items()
                ],
            },
            {
                "config_name": "depth_mm",
                "data_files": [{"split": "train", "path": "depth_mm/*/*.parquet"}],
            },
        ],
    }
    return front_matter(header)


def _feature_rows(info: dict[str, Any]) -> str:
    lines = ["| feature | dtype | shape | names / notes |", "|---|---|---|---|"]
    for key, feature in info["features"].items():
        names = feature.get("names")
        notes = ", ".join(str(name) for name in names) if isinstance(names, list) else ""
        if key.endswith("_valid"):
            notes = f"1 known, 0 unknown, per {notes}"
        elif "classes" in feature.get("info", {}):
            notes = "0 STOP, 1 WALK, 2 TR, 3 TL, -1 no label"
        elif feature["dtype"] == "video":
            notes = "H.264 yuv420p, 30 fps"
        shape = "×".join(str(size) for size in feature["shape"])
        lines.append(f"| `{key}` | {feature['dtype']} | {shape} | {notes} |")
    return "\n".join(lines)


def card_text(
    info: dict[str, Any], tasks: list[str], subjects: dict[str, list[str]], splits: Splits
) -> str:
    """The whole card: front matter, then what the dataset holds and how to load it."""
    from walkit_data.exports.lerobot.layout import DEPTH_RANGE_MM, DEPTH_SATURATION_MM

    split_lines = "\n".join(
        f"| {split} | {info['splits'][split]} | {', '.join(subjects.get(split, [])) or '-'} |"
        for split in HUB_SPLITS
        if split in info["splits"]
    )
    task_lines = "\n".join(f"- {task}" for task in tasks)
    return f"""{card_header(info)}
# WALKit smart-walker episodes (LeRobot v3.0)

Recordings of a smart walker's user, one episode per trial at {info["fps"]} Hz: the lower
RGB-D camera (the user's legs and feet), the walker's odometry and velocity reference, the foot
contacts, and the user's motion labels (STOP, WALK, turn right TR, turn left TL) from the JOY,
VEL and Xsens streams. Made by walkit-data {info["walkit_data"]["version"]}
(`walkit-data export lerobot`) in LeRobot's dataset format {info["codebase_version"]}.

License: {LICENSE.upper()} ({LICENSE}).

{info["total_episodes"]} episodes, {info["total_frames"]} frames, {info["total_tasks"]} tasks.

## Splits

Subject-wise (test subjects {", ".join(map(str, splits.test_subjects)) or "-"}, validation
{", ".join(map(str, splits.val_subjects)) or "-"}, train the rest). `meta/info.json` gives them
as episode ranges; the `subject_splits` config loads them as train, validation and test (the
`default` config, as in every LeRobot dataset, reads all episodes as one `train` split).

| split | episodes | subjects |
|---|---|---|
{split_lines}

## Tasks

Each trial's task is its circuit and walking speed:

{task_lines}

## Features

{_feature_rows(info)}

Depth: `observation.images.depth` is a grey picture made for LeRobot's camera path (3 channels,
8 bits, decoded to float32 in [0, 1] like the RGB camera): 0 where the sensor has no reading
(0 mm, or {DEPTH_SATURATION_MM} mm and more: saturated), else 1 + 254 · min(depth,
{DEPTH_RANGE_MM} mm) / {DEPTH_RANGE_MM} mm. The exact depth is in `depth_mm/` (the
`depth_mm` config): one 16-bit PNG per frame in millimetres (metres = value / 1000), with
`subject`, `trial`, `trial_frame_index`, `t_ns` and the episode indices of `data/`. LeRobot's
own tools (`lerobot-edit-dataset`) do not carry `depth_mm/` into the datasets they write.

Unknown values (no odometry, a foot contact the suit did not resolve, no velocity reference
before the first command) are 0 in `observation.state` and `action` and 0 in
`observation.state_valid` / `observation.action_valid`.

## Loading

```python
from lerobot.datasets.lerobot_dataset import LeRobotDataset

dataset = LeRobotDataset("ORG/NAME", root="lerobot/")  # this folder
frame = dataset[0]
print(frame["observation.images.rgb"].shape, frame["observation.state"], frame["label"])
```

```python
from datasets import load_dataset

frames = load_dataset("lerobot/", "subject_splits")  # train, validation, test
depth = load_dataset("lerobot/", "depth_mm", split="train")  # exact depth, mm
```
"""
