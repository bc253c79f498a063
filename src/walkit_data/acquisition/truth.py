"""truth.json: what really happened in a simulated trial (docs/contracts.md), for measuring.

Never read by sync or labelling logic; tests and QC compare their results against it.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import numpy as np

from walkit_data.acquisition.bag import (
    CAMERA_RX_DELAY_NS,
    CAMERA_STAMP_SD_NS,
    BagInfo,
    BagOptions,
    CameraSchedule,
)
from walkit_data.acquisition.faults import FaultPlan
from walkit_data.acquisition.mvnx import MvnxInfo, XsensRecording
from walkit_data.acquisition.scenario import TrialScenario
from walkit_data.contracts import NS_PER_MS, NS_PER_S, SCHEMA_VERSION


def build_truth(
    scenario: TrialScenario,
    *,
    subject: str,
    schedule: CameraSchedule,
    faults: FaultPlan,
    recording: XsensRecording,
    bag: BagInfo,
    mvnx: MvnxInfo,
    options: BagOptions,
    options_hash: str,
    seed: int,
    width: int,
    height: int,
) -> dict[str, Any]:
    """The truth.json payload of one trial.

    docs/contracts.md fields first (`schema_version`, `xsens_start_ns`, `xsens_clock_ppm`,
    `intervals`, `gait_events`, `dropped_frames`, `faults`), then details: `dropped_frames` and
    `duplicated_frames` are nominal camera frame numbers (frame i was captured at
    `camera.first_capture_ns + i * camera.period_ns`); `faults` lists every injected fault with
    its kind (dropped_frames, duplicated_frames, stamp_jitter_burst, missing_stop_trigger,
    xsens_contact_dropout with source default|faults, truncated_bag, truncated_mvnx).
    """
    period_ns = NS_PER_S / schedule.rate_hz
    written = schedule.n_frames - len(schedule.dropped) + len(schedule.duplicated)
    truth: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "xsens_start_ns": int(scenario.xsens_start_ns),
        "xsens_clock_ppm": float(scenario.xsens_clock_ppm),
        "intervals": [
            {"label": int(i.label), "start_ns": int(i.start_ns), "end_ns": int(i.end_ns)}
            for i in scenario.intervals
        ],
        "gait_events": [
            {"foot": e.foot, "event": e.event, "t_ns": int(e.t_ns)} for e in scenario.gait_events
        ],
        "dropped_frames": sorted(int(i) for i in schedule.dropped),
        "faults": _fault_records(faults, recording, bag, mvnx),
        "duplicated_frames": sorted(int(i) for i in schedule.duplicated),
        "subject": subject,
        "trial": scenario.spec.trial,
        "schedule": asdict(scenario.spec),
        "seed": seed,
        "options_hash": options_hash,
        "lighting": scenario.lighting,
        "depth_corrupted": bool(scenario.depth_corrupted),
        "start_ns": scenario.start_ns,
        "end_ns": scenario.end_ns,
        "trigger": {
            "start_ns": int(scenario.trigger_start_ns),
            "stop_ns": None if scenario.trigger_stop_ns is None else int(scenario.trigger_stop_ns),
            "stop_in_bag": scenario.trigger_stop_ns is not None and not faults.missing_stop_trigger,
        },
        "xsens": {
            "rate_hz": recording.rate_hz,
            "frames": recording.n_frames,
            "last_frame_ns": int(recording.frame_times_ns[-1]) if recording.n_frames else None,
            "contact_jitter_frames": 1,
            "mvn_rec_date_ns": scenario.mvn_rec_date_ns,
            "origin_world_xy": [float(v) for v in scenario.pelvis_xyz[0, :2]],
        },
        "camera": {
            "rate_hz": schedule.rate_hz,
            "first_capture_ns": int(schedule.capture_ns[0]) if schedule.n_frames else None,
            "period_ns": period_ns,
            "frames_nominal": schedule.n_frames,
            "frames_written": written,
            "stamp_jitter_sd_ms": CAMERA_STAMP_SD_NS / NS_PER_MS,
            "rx_delay_ms": [d / NS_PER_MS for d in CAMERA_RX_DELAY_NS],
            "width": width,
            "height": height,
            "rgb_encoding": options.rgb,
            "depth_encoding": options.depth,
            # exact capture time of every nominal frame (what the camera model renders)
            "capture_ns": [int(t) for t in schedule.capture_ns],
        },
        "joy_presses": [
            {
                "t_ns": int(p.t_ns),
                "button": int(p.button),
                "kind": p.kind,
                "transition": int(getattr(p, "transition", -1)),
            }
            for p in scenario.joy_presses
        ],
        "vel_events": [{"t_ns": int(e.t_ns), "label": int(e.label)} for e in scenario.vel_events],
        "bag": {"format": options.format, "messages": bag.messages, "bytes": bag.bytes_written},
        "mvnx": {"bytes": mvnx.bytes_written},
    }
    if scenario.profile != "default":
        truth["profile"] = _profile_truth(scenario, recording)
    return truth


def _profile_truth(scenario: TrialScenario, recording: XsensRecording) -> dict[str, Any]:
    """What a non-default profile added: contact artefacts, the heading disturbance."""
    disturbance = scenario.heading_disturbance
    return {
        "name": scenario.profile,
        "contact_artefacts": recording.artefacts.as_dict(),
        # where the artefacts that outlast the debounce are (normal MVNX frames, inclusive)
        "contact_artefact_spans": recording.artefacts.span_records(),
        "heading_disturbance_deg": None
        if disturbance is None
        else {
            "max_abs": float(np.degrees(np.abs(disturbance).max())),
            "end": float(np.degrees(disturbance[-1])),
        },
    }


def _fault_records(
    faults: FaultPlan, recording: XsensRecording, bag: BagInfo, mvnx: MvnxInfo
) -> list[dict[str, Any]]:
    """Every injected fault with its kind."""
    fault_records: list[dict[str, Any]] = faults.as_records()
    fault_records.extend(dropout.as_dict() for dropout in recording.dropouts)
    if bag.truncated_file is not None:
        fault_records.append(
            {
                "kind": "truncated_bag",
                "file": bag.truncated_file.name
                if bag.truncated_file == bag.path
                else f"{bag.path.name}/{bag.truncated_file.name}",
                "bytes_kept": bag.bytes_written,
                "bytes_full": bag.truncated_from_bytes,
            }
        )
    if mvnx.truncated_at_byte is not None:
        fault_records.append(
            {
                "kind": "truncated_mvnx",
                "file": mvnx.path.name,
                "bytes_kept": mvnx.truncated_at_byte,
                "in_frame": mvnx.truncated_in_frame,
            }
        )
    return fault_records
