"""synced/SXX/TYY/sync.json as records: `SyncRecord` and its parts, one `load`, one `dump`.

Sync writes the file (`dump`); label-qc, the exports, the frame reader and the index read it
(`load`). The keys and their meaning are in docs/contracts.md and docs/internals.md (synced/
details). The records hold what sync writes, in the order it writes it: `dump` of a record gives
the bytes sync has always written (two-space indent, keys in field order, floats by their repr),
and `load` then `dump` of a file sync wrote gives the same file.

A file from an earlier sync lacks the keys added since: they read as None (or empty), and a
record read from such a file dumps them as null. A key of the wrong type is refused
(`FormatError`, one line naming the file, the trial and the key).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Final

from walkit_data.atomic import write_json
from walkit_data.contracts import SYNC_FILE
from walkit_data.formats.json_fields import (
    Fields,
    FormatError,
    JsonObject,
    JsonRecord,
    read_json_object,
)

__all__ = [
    "WRITTEN_BY",
    "CameraHealth",
    "CameraStreamHealth",
    "ClockEvidence",
    "ClockUncertainty",
    "ConsistencyCheck",
    "DroppedFrames",
    "DuplicatedFrames",
    "DurationCheck",
    "ExactDuplicate",
    "FormatError",
    "GuardsRecord",
    "MissingValuesRecord",
    "MotionFit",
    "PooledClockRecord",
    "RawNames",
    "ScheduleRow",
    "StartResiduals",
    "SyncRecord",
    "TextFileFormat",
    "WalkerBag",
    "XsensRecording",
    "dump",
    "load",
]

WRITTEN_BY: Final = "walkit-data sync"  # named when the file is missing


@dataclass(frozen=True)
class RawNames(JsonRecord):
    """`source`: the subject and trial as raw/ names them."""

    subject: str | None
    trial: str | None

    @classmethod
    def read(cls, fields: Fields) -> RawNames:
        return cls(fields.string("subject"), fields.string("trial"))


@dataclass(frozen=True)
class ClockUncertainty(JsonRecord):
    """`uncertainty`: the standard deviations of the Xsens start (ms) and drift (ppm)."""

    start_sd_ms: float | None
    ppm_sd: float | None

    @classmethod
    def read(cls, fields: Fields) -> ClockUncertainty:
        return cls(fields.number("start_sd_ms"), fields.number("ppm_sd"))


@dataclass(frozen=True)
class MotionFit(JsonRecord):
    """`evidence.motion`: walker time `t_ref_ns` matches Xsens time `s_ref` (sync/clock.py).

    With follow lag f and drift ppm: `start + s_ref / (1 + ppm 1e-6) - f = t_ref_ns`.
    """

    t_ref_ns: float
    s_ref: float
    sigma_ns: float
    fit_quality: float  # 1 - residual / signal energy in the fine window
    coarse_correlation: float  # speed correlation at the coarse peak
    window_s: tuple[float, float]  # Xsens own-time window of the fine fit
    samples: int

    @classmethod
    def read(cls, fields: Fields) -> MotionFit:
        window = fields.need(fields.numbers("window_s"), "window_s")
        if len(window) != 2:
            raise fields.error("window_s", f"expected [first, last], got {len(window)} numbers")
        return cls(
            t_ref_ns=fields.need(fields.number("t_ref_ns"), "t_ref_ns"),
            s_ref=fields.need(fields.number("s_ref"), "s_ref"),
            sigma_ns=fields.need(fields.number("sigma_ns"), "sigma_ns"),
            fit_quality=fields.need(fields.number("fit_quality"), "fit_quality"),
            coarse_correlation=fields.need(
                fields.number("coarse_correlation"), "coarse_correlation"
            ),
            window_s=(window[0], window[1]),
            samples=fields.need(fields.integer("samples"), "samples"),
        )


@dataclass(frozen=True)
class StartResiduals(JsonRecord):
    """`evidence.residuals_ms`: how far apart the sources of the Xsens start are (None: one is
    not available)."""

    anchor_minus_trigger_based: float | None
    motion_minus_start: float | None
    anchor_minus_motion_based: float | None

    @classmethod
    def read(cls, fields: Fields) -> StartResiduals:
        return cls(
            fields.number("anchor_minus_trigger_based"),
            fields.number("motion_minus_start"),
            fields.number("anchor_minus_motion_based"),
        )


@dataclass(frozen=True)
class PooledClockRecord(JsonRecord):
    """`evidence.pooled`: the acquisition's clock constants, the same in every trial."""

    latency_ms: float | None
    latency_source: str | None
    latency_sd_ms: float | None
    anchors_trusted: bool | None
    follow_lag_ms: Mapping[str, float]  # subject -> pooled follow lag
    follow_lag_default_ms: float | None
    # true of the acquisition; sync also copies them into each trial's warnings
    notes: tuple[str, ...]

    @classmethod
    def read(cls, fields: Fields) -> PooledClockRecord:
        return cls(
            latency_ms=fields.number("latency_ms"),
            latency_source=fields.string("latency_source"),
            latency_sd_ms=fields.number("latency_sd_ms"),
            anchors_trusted=fields.boolean("anchors_trusted"),
            follow_lag_ms=fields.number_map("follow_lag_ms"),
            follow_lag_default_ms=fields.number("follow_lag_default_ms"),
            notes=fields.strings("notes"),
        )


@dataclass(frozen=True)
class ClockEvidence(JsonRecord):
    """`evidence`: what the clock rests on (walker-clock ns unless named)."""

    trigger_start_ns: int | None
    trigger_stop_ns: int | None
    rec_date_ms: int | None
    anchor_used: bool | None
    trigger_based_start_ns: int | None
    motion_based_start_ns: int | None
    motion: MotionFit | None
    follow_lag_ms: float | None
    residuals_ms: StartResiduals | None
    ppm_from_motion: float | None
    ppm_stop_bounds: tuple[float, float] | None  # the drift the stop edge allows
    start_sd_ms: float | None
    ppm_sd: float | None
    pooled: PooledClockRecord | None
    notes: tuple[str, ...]

    @classmethod
    def read(cls, fields: Fields) -> ClockEvidence:
        bounds = fields.numbers("ppm_stop_bounds")
        if bounds is not None and len(bounds) != 2:
            raise fields.error("ppm_stop_bounds", f"expected [low, high], got {len(bounds)}")
        return cls(
            trigger_start_ns=fields.integer("trigger_start_ns"),
            trigger_stop_ns=fields.integer("trigger_stop_ns"),
            rec_date_ms=fields.integer("rec_date_ms"),
            anchor_used=fields.boolean("anchor_used"),
            trigger_based_start_ns=fields.integer("trigger_based_start_ns"),
            motion_based_start_ns=fields.integer("motion_based_start_ns"),
            motion=fields.record("motion", MotionFit.read),
            follow_lag_ms=fields.number("follow_lag_ms"),
            residuals_ms=fields.record("residuals_ms", StartResiduals.read),
            ppm_from_motion=fields.number("ppm_from_motion"),
            ppm_stop_bounds=None if bounds is None else (bounds[0], bounds[1]),
            start_sd_ms=fields.number("start_sd_ms"),
            ppm_sd=fields.number("ppm_sd"),
            pooled=fields.record("pooled", PooledClockRecord.read),
            notes=fields.strings("notes"),
        )


@dataclass(frozen=True)
class DroppedFrames(JsonRecord):
    """Camera periods missing before a kept frame."""

    frame_index: int
    missing: int

    @classmethod
    def read(cls, fields: Fields) -> DroppedFrames:
        return cls(
            fields.need(fields.integer("frame_index"), "frame_index"),
            fields.need(fields.integer("missing"), "missing"),
        )


@dataclass(frozen=True)
class ExactDuplicate(JsonRecord):
    """A message dropped because it repeats the one before exactly (stamp and bytes)."""

    index: int  # in bag order
    t_ns: int

    @classmethod
    def read(cls, fields: Fields) -> ExactDuplicate:
        return cls(
            fields.need(fields.integer("index"), "index"),
            fields.need(fields.integer("t_ns"), "t_ns"),
        )


@dataclass(frozen=True)
class DuplicatedFrames(JsonRecord):
    """Exact duplicates sync removed, and the kept frames that repeat a stamp or the bytes."""

    exact_removed: tuple[ExactDuplicate, ...]
    kept_flagged: tuple[int, ...]  # frame_index

    @classmethod
    def read_in(cls, fields: Fields, key: str) -> DuplicatedFrames | None:
        """`key` of `fields`; None when absent or `{}` (a trial without a camera stream)."""
        found = fields.nested(key)
        if found is None or not found.data:
            return None
        return cls(
            found.records("exact_removed", ExactDuplicate.read), found.integers("kept_flagged")
        )


def _duplicated_json(duplicated: DuplicatedFrames | None) -> JsonObject:
    return {} if duplicated is None else duplicated.to_json()


@dataclass(frozen=True)
class CameraStreamHealth(JsonRecord):
    """`camera.streams.<role>`: one camera topic's timing (sync/camera.py)."""

    nominal_rate_hz: float | None
    effective_rate_hz: float | None
    camera_clock_rate_hz: float | None
    frames: int | None
    dropped_frames: tuple[DroppedFrames, ...]
    dropped_total: int | None
    duplicated_frames: DuplicatedFrames | None  # None: written as {}
    non_monotonic: tuple[int, ...]  # messages (bag order) stamped before the one before

    @classmethod
    def read(cls, fields: Fields) -> CameraStreamHealth:
        return cls(
            nominal_rate_hz=fields.number("nominal_rate_hz"),
            effective_rate_hz=fields.number("effective_rate_hz"),
            camera_clock_rate_hz=fields.number("camera_clock_rate_hz"),
            frames=fields.integer("frames"),
            dropped_frames=fields.records("dropped_frames", DroppedFrames.read),
            dropped_total=fields.integer("dropped_total"),
            duplicated_frames=DuplicatedFrames.read_in(fields, "duplicated_frames"),
            non_monotonic=fields.integers("non_monotonic"),
        )

    def to_json(self) -> JsonObject:
        return {**super().to_json(), "duplicated_frames": _duplicated_json(self.duplicated_frames)}


@dataclass(frozen=True)
class CameraHealth(JsonRecord):
    """`camera`: the primary stream's health (rgb, else depth) and every stream's timing."""

    nominal_rate_hz: float | None
    effective_rate_hz: float | None
    dropped_frames: tuple[DroppedFrames, ...]
    duplicated_frames: DuplicatedFrames | None  # None: written as {} (no camera stream)
    non_monotonic: tuple[int, ...]
    streams: Mapping[str, CameraStreamHealth]  # role (rgb, depth) -> its timing
    topics: Mapping[str, str]  # role -> topic
    msgtypes: Mapping[str, str]  # role -> message type

    @classmethod
    def of_streams(
        cls,
        streams: Mapping[str, CameraStreamHealth],
        topics: Mapping[str, str],
        msgtypes: Mapping[str, str],
    ) -> CameraHealth:
        """The section sync writes: the rgb stream's health, else the depth stream's."""
        primary = streams.get("rgb") or streams.get("depth")
        return cls(
            nominal_rate_hz=None if primary is None else primary.nominal_rate_hz,
            effective_rate_hz=None if primary is None else primary.effective_rate_hz,
            dropped_frames=() if primary is None else primary.dropped_frames,
            duplicated_frames=None if primary is None else primary.duplicated_frames,
            non_monotonic=() if primary is None else primary.non_monotonic,
            streams=streams,
            topics=topics,
            msgtypes=msgtypes,
        )

    @classmethod
    def read(cls, fields: Fields) -> CameraHealth:
        return cls(
            nominal_rate_hz=fields.number("nominal_rate_hz"),
            effective_rate_hz=fields.number("effective_rate_hz"),
            dropped_frames=fields.records("dropped_frames", DroppedFrames.read),
            duplicated_frames=DuplicatedFrames.read_in(fields, "duplicated_frames"),
            non_monotonic=fields.integers("non_monotonic"),
            streams=fields.by_name("streams", CameraStreamHealth.read),
            topics=fields.string_map("topics"),
            msgtypes=fields.string_map("msgtypes"),
        )

    def to_json(self) -> JsonObject:
        return {**super().to_json(), "duplicated_frames": _duplicated_json(self.duplicated_frames)}


@dataclass(frozen=True)
class XsensRecording(JsonRecord):
    """`xsens`: the Xsens recording as read."""

    frames: int | None
    rate_hz: float | None
    truncated: bool | None  # the recorder died: sync kept what was complete
    contacts: str | None  # where the foot contacts came from; None: unavailable (all -1)

    @classmethod
    def read(cls, fields: Fields) -> XsensRecording:
        return cls(
            fields.integer("frames"),
            fields.number("rate_hz"),
            fields.boolean("truncated"),
            fields.string("contacts"),
        )


@dataclass(frozen=True)
class WalkerBag(JsonRecord):
    """`bag`: the walker recording, relative to the raw trial ("" when there is none)."""

    path: str | None
    format: str | None  # rosbag1, rosbag2, walkit-export

    @classmethod
    def read(cls, fields: Fields) -> WalkerBag:
        return cls(fields.string("path"), fields.string("format"))


@dataclass(frozen=True)
class DurationCheck(JsonRecord):
    """`guards.duration`: the recording's length against the trial's, and what the guard made
    of it (sync/guards.py)."""

    xsens_s: float
    reference: str  # which span it was compared with
    reference_s: float
    mismatch_s: float  # xsens - reference
    allowance_s: float
    one_sided: bool  # truncated recording: only a too long one counts
    within: bool
    accepted_by_option: bool

    @classmethod
    def read(cls, fields: Fields) -> DurationCheck:
        return cls(
            xsens_s=fields.need(fields.number("xsens_s"), "xsens_s"),
            reference=fields.need(fields.string("reference"), "reference"),
            reference_s=fields.need(fields.number("reference_s"), "reference_s"),
            mismatch_s=fields.need(fields.number("mismatch_s"), "mismatch_s"),
            allowance_s=fields.need(fields.number("allowance_s"), "allowance_s"),
            one_sided=fields.need(fields.boolean("one_sided"), "one_sided"),
            within=fields.need(fields.boolean("within"), "within"),
            accepted_by_option=fields.need(
                fields.boolean("accepted_by_option"), "accepted_by_option"
            ),
        )


@dataclass(frozen=True)
class GuardsRecord(JsonRecord):
    """`guards`: the plausibility limits in force and what each guard measured."""

    max_drift_ppm: float | None
    allow_duration_mismatch: bool | None
    drift_ppm: float | None
    drift_accepted_by_option: bool | None
    duration: DurationCheck | None  # None: nothing to compare the length with

    @classmethod
    def read(cls, fields: Fields) -> GuardsRecord:
        return cls(
            max_drift_ppm=fields.number("max_drift_ppm"),
            allow_duration_mismatch=fields.boolean("allow_duration_mismatch"),
            drift_ppm=fields.number("drift_ppm"),
            drift_accepted_by_option=fields.boolean("drift_accepted_by_option"),
            duration=fields.record("duration", DurationCheck.read),
        )


@dataclass(frozen=True)
class ScheduleRow(JsonRecord):
    """`schedule`: the trial's row of schedule.csv."""

    trial: str | None
    circuit: str | None
    direction: str | None  # right or left
    radius_m: float | None
    speed_mps: float | None
    repetition: int | None
    lighting: str | None

    @classmethod
    def read(cls, fields: Fields) -> ScheduleRow:
        return cls(
            trial=fields.string("trial"),
            circuit=fields.string("circuit"),
            direction=fields.string("direction"),
            radius_m=fields.number("radius_m"),
            speed_mps=fields.number("speed_mps"),
            repetition=fields.integer("repetition"),
            lighting=fields.string("lighting"),
        )


@dataclass(frozen=True)
class ConsistencyCheck(JsonRecord):
    """`consistency.<check>`: whether the trial's streams belong together (sync/consistency.py).

    `evidence` and `limits` differ from check to check: they are kept as JSON.
    """

    status: str | None  # pass, contradiction, waived, not applicable
    message: str | None  # the contradiction, or why the check does not apply
    waiver: str | None  # the lab's reason, when acquisition.toml waives the check
    evidence: JsonObject
    limits: JsonObject

    @classmethod
    def read(cls, fields: Fields) -> ConsistencyCheck:
        return cls(
            status=fields.string("status"),
            message=fields.string("message"),
            waiver=fields.string("waiver"),
            evidence=fields.json_object("evidence") or {},
            limits=fields.json_object("limits") or {},
        )


@dataclass(frozen=True)
class TextFileFormat(JsonRecord):
    """`text_formats.<role>`: how a lab text file was read (`walkit_data.lab_text`)."""

    file: str | None  # relative to raw/
    format: str | None  # encoding, line ends, separator, decimal mark, in one line

    @classmethod
    def read(cls, fields: Fields) -> TextFileFormat:
        return cls(fields.string("file"), fields.string("format"))


@dataclass(frozen=True)
class MissingValuesRecord(JsonRecord):
    """`missing_values[]`: one raw channel with values that were not numbers (sync/missing.py)."""

    stream: str | None  # xsens or walker
    channel: str | None
    count: int | None
    of: int | None  # samples of the channel in the file
    unit: str | None  # frames or messages
    pct: float | None
    first: int | None  # the first such sample
    seconds: float | None  # at the channel's rate; None (not written) without a rate

    @classmethod
    def read(cls, fields: Fields) -> MissingValuesRecord:
        return cls(
            stream=fields.string("stream"),
            channel=fields.string("channel"),
            count=fields.integer("count"),
            of=fields.integer("of"),
            unit=fields.string("unit"),
            pct=fields.number("pct"),
            first=fields.integer("first"),
            seconds=fields.number("seconds"),
        )

    OMIT_WHEN_NONE: ClassVar[frozenset[str]] = frozenset({"seconds"})


@dataclass(frozen=True)
class SyncRecord(JsonRecord):
    """One trial's sync.json: its clock model, the evidence, camera health, guards, consistency.

    Fields are the file's keys, in the order sync writes them.
    """

    schema_version: int | None
    subject: str | None
    trial: str | None
    raw_trial: str | None  # the raw trial, relative to the synced trial folder
    source: RawNames | None
    inputs: JsonObject | None  # what a rerun compares (sync's input stamp)
    pooled_digest: str | None  # the acquisition's pooled clock constants
    xsens_start_ns: int | None  # walker time of Xsens frame 0; None: no Xsens clock
    xsens_clock_ppm: float | None
    method: str | None  # which evidence set the start
    uncertainty: ClockUncertainty | None
    evidence: ClockEvidence | None
    camera: CameraHealth | None
    xsens: XsensRecording | None
    bag: WalkerBag | None
    message_counts: Mapping[str, int]  # topic -> messages
    warnings: tuple[str, ...]
    guards: GuardsRecord | None
    schedule: ScheduleRow | None
    consistency: Mapping[str, ConsistencyCheck]  # check name -> its verdict
    text_formats: Mapping[str, TextFileFormat]  # role (schedule, ...) -> how it was read
    # only when a raw value was not a number (None: the key is not written)
    missing_values: tuple[MissingValuesRecord, ...] | None

    @classmethod
    def read(cls, fields: Fields) -> SyncRecord:
        """The record of a parsed sync.json.

        Raises:
            FormatError: a key of the wrong type.
        """
        return cls(
            schema_version=fields.integer("schema_version"),
            subject=fields.string("subject"),
            trial=fields.string("trial"),
            raw_trial=fields.string("raw_trial"),
            source=fields.record("source", RawNames.read),
            inputs=fields.json_object("inputs"),
            pooled_digest=fields.string("pooled_digest"),
            xsens_start_ns=fields.integer("xsens_start_ns"),
            xsens_clock_ppm=fields.number("xsens_clock_ppm"),
            method=fields.string("method"),
            uncertainty=fields.record("uncertainty", ClockUncertainty.read),
            evidence=fields.record("evidence", ClockEvidence.read),
            camera=fields.record("camera", CameraHealth.read),
            xsens=fields.record("xsens", XsensRecording.read),
            bag=fields.record("bag", WalkerBag.read),
            message_counts=fields.integer_map("message_counts"),
            warnings=fields.strings("warnings"),
            guards=fields.record("guards", GuardsRecord.read),
            schedule=fields.record("schedule", ScheduleRow.read),
            consistency=fields.by_name("consistency", ConsistencyCheck.read),
            text_formats=fields.by_name("text_formats", TextFileFormat.read),
            missing_values=(
                fields.records("missing_values", MissingValuesRecord.read)
                if fields.has("missing_values")
                else None
            ),
        )

    OMIT_WHEN_NONE: ClassVar[frozenset[str]] = frozenset({"missing_values"})

    @property
    def pooled_notes(self) -> tuple[str, ...]:
        """The notes sync made about the whole acquisition (its clock pooled over every trial)."""
        pooled = None if self.evidence is None else self.evidence.pooled
        return () if pooled is None else pooled.notes


def _trial_name(trial_dir: Path) -> str:
    return f"{trial_dir.parent.name}/{trial_dir.name}"


def load(trial_dir: Path) -> SyncRecord:
    """The sync.json of a synced trial folder (synced/S01/T01).

    Raises:
        FormatError: missing, unreadable, not a JSON object, or a key of the wrong type; the
            message names the file and the trial.
    """
    path = Path(trial_dir) / SYNC_FILE
    trial = _trial_name(Path(trial_dir))
    if not path.is_file():
        raise FormatError(f"missing (run `{WRITTEN_BY}`)", path=path, trial=trial)
    return SyncRecord.read(read_json_object(path, trial=trial))


def dump(record: SyncRecord, trial_dir: Path) -> None:
    """Write `record` as trial_dir/sync.json, atomically."""
    write_json(Path(trial_dir) / SYNC_FILE, record.to_json())
