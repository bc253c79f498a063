"""`export lerobot`: synced/ as a LeRobot v3.0 dataset, one episode per whole trial at 30 Hz.

Layout (LeRobot's `LeRobotDataset` v3.0, `codebase_version "v3.0"`), ready for the Hub::

    README.md                           the card: configs, features, tasks, licence
    meta/info.json                      fps, features, splits, path templates, totals
    meta/stats.json                     min/max/mean/std/count/quantiles of every feature
    meta/tasks.parquet                  one row per task (circuit × speed), index = task text
    meta/episodes/chunk-000/file-000.parquet   one row per episode: length, tasks, data and
                                        video file and range, per-episode stats, subject, trial
    data/chunk-000/file-NNN.parquet     one file per episode (episode NNN): the frame rows
    videos/observation.images.rgb/chunk-000/file-NNN.mp4     the camera (H.264 yuv420p)
    videos/observation.images.depth/chunk-000/file-NNN.mp4   depth as grey video (see below)
    depth_mm/chunk-000/file-NNN.parquet the exact depth: one 16-bit PNG (mm) per frame

Depth: LeRobot treats every `observation.images.*` feature as a 3-channel 8-bit camera (its
loaders give float32 in [0, 1], its stats check wants per-channel (3, 1, 1) shapes, its viewer
asserts float32, its policies feed the images to RGB backbones), so the depth feature is a
visualisation made for that path: grey level 0 where the sensor has no reading (0 mm or
saturated), else 1 + 254 · min(depth, DEPTH_RANGE_MM) / DEPTH_RANGE_MM, the same on all three
channels, encoded as video like the RGB camera. The exact depth, as the sensor gave it, is in
`depth_mm/` (keyed by subject, trial and frame_index as well as the episode indices, so that it
survives LeRobot's editors, which renumber episodes and do not copy it).

`observation.state` holds v_odom, w_odom and the four foot contacts as 0/1; a value that is
not known (no odometry, contact -1 in synced/) is 0 there and 0 in `observation.state_valid`
(1 where known), so that LeRobot's normalisation never sees a -1 or NaN as data; the same for
`action` (no reference before the first command) with `observation.action_valid`.

Each trial is first written (atomically) to `<out>.walkit-data/episodes/S01_T01/` (its rows,
videos, depth and summary), which a rerun reuses when the synced files did not change; that
sibling folder also holds the `.walkit-data` marker and lock, so the dataset folder holds only
LeRobot's files. The LeRobot files are assembled from the trials that succeeded, in split order
(train, validation, test), so episode indices stay contiguous.
"""

from __future__ import annotations

from walkit_data.exports.lerobot.episode import depth_visual
from walkit_data.exports.lerobot.export import (
    LerobotSummary,
    export_lerobot,
    move_legacy_bookkeeping,
)
from walkit_data.exports.lerobot.layout import DEPTH_KEY, DEPTH_RANGE_MM, RGB_KEY

__all__ = [
    "DEPTH_KEY",
    "DEPTH_RANGE_MM",
    "RGB_KEY",
    "LerobotSummary",
    "depth_visual",
    "export_lerobot",
    "move_legacy_bookkeeping",
]
