"""Reader of the WALKit folder export (a folder or the per-participant .zip, never unpacked).

Layout (the WALKit vision recorder's, as its ASBGO `TrialData` loader expects; the names are the
fields of `ExportLayout` and can be changed):

    S01.zip  or  S01/                     one participant: a folder, or a zip of that folder
      T01/                                one trial = any folder holding a `sync_*.stamp` file
        sync_<sec>_<nsec>.stamp           the trial start (walker clock), from the file NAME
        gait_rgb.avi                      the lower ("gait") camera, any codec OpenCV decodes
        gait_rgb_time_stamps.txt          one timestamp per video frame, whitespace-separated,
                                          decimal seconds (`1614163462.123456789`); values
                                          >= 1e14 are taken as integer nanoseconds
        gait_depth_registered/            depth frames, 16-bit PNG (mm), one file per frame:
          gait_depth_registered_<index>_<sec>_<nsec>.png   (`<index>_` is optional)
        *.mvnx                            the Xsens MVN export of the trial (read by read_mvnx)
        *.xlsx                            or its MVN Excel export (no foot contacts)
        posture_rgb.avi, posture_*, camera_info/, extrinsics.json   the upper camera: ignored

Trials are found at any depth below the root (a zip usually holds `S01/T01/...`); the trial id
is the folder's path relative to the root. Timestamps are parsed exactly into int64 ns (no
float rounding). When the video and its timestamp file disagree, the extra timestamps are
dropped (as the ASBGO `VideoLoader` does) or the frames without a timestamp are, with a warning.

Frame references follow docs/internals.md, relative to the trial folder: `avi:gait_rgb.avi#<n>`
(n-th video frame, 0-based) and `png:gait_depth_registered/<file>.png`. A trial's `location` is
the folder path, or `<archive.zip>!/<folder inside>` for a zip; `read_export_frames(location,
refs)` decodes references (RGB uint8 H×W×3, depth uint16 H×W) for sync's FrameReader. OpenCV
needs a file path for video, so an .avi inside a zip is copied to a temporary file for decoding
(deleted afterwards); PNGs, .mvnx and timestamp files are read straight from the zip stream, and
an .xlsx (a zip itself) is read into memory first because openpyxl seeks.

The package: `layout` (ExportLayout, the `[export]` table, and its patterns), `storage` (a folder
or zip seen as relative paths), `media` (the video's and depth frames' stamps, the AVI header,
decoding), `workbooks` (MVN Excel and foot-contact workbooks) and `reader` (WalkitExport,
ExportTrial, find_exports). Every public name is importable from the package.
"""

from __future__ import annotations

from walkit_data.sync.folder_export.layout import (
    DEFAULT_LAYOUT,
    ExportLayout,
    depth_name_stamp,
    sync_name_stamp,
)
from walkit_data.sync.folder_export.media import (
    DepthStream,
    ExportVideo,
    avi_frame_count,
    parse_stamp_text,
    read_export_frames,
    read_stamp_file,
)
from walkit_data.sync.folder_export.reader import ExportTrial, WalkitExport, find_exports
from walkit_data.sync.folder_export.storage import ZIP_SEPARATOR
from walkit_data.sync.folder_export.workbooks import XLSX_SHEETS, read_mvn_xlsx

__all__ = [
    "DEFAULT_LAYOUT",
    "XLSX_SHEETS",
    "ZIP_SEPARATOR",
    "DepthStream",
    "ExportLayout",
    "ExportTrial",
    "ExportVideo",
    "WalkitExport",
    "avi_frame_count",
    "depth_name_stamp",
    "find_exports",
    "parse_stamp_text",
    "read_export_frames",
    "read_mvn_xlsx",
    "read_stamp_file",
    "sync_name_stamp",
]
