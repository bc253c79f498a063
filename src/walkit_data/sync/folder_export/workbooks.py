"""MVN Excel exports (.xlsx) read into the `MvnxRecording` that read_mvnx gives, and the lab's
foot-contact ("FC") workbook paired with them.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Final

import numpy as np

from walkit_data.contracts import MVNX_CONTACT_NAMES, XSENS_RATE_HZ
from walkit_data.sync.errors import MvnxError
from walkit_data.sync.mvnx import SEGMENT_CHANNELS, MvnxRecording

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    "EULER_SHEET",
    "HEADER_ROWS_SEARCHED",
    "XLSX_SHEETS",
    "euler_to_quaternion",
    "read_contacts_workbook",
    "read_mvn_xlsx",
]


EULER_SHEET: Final = "Segment Orientation - Euler"
# MVN Excel sheets and the MVNX channel each one holds.
XLSX_SHEETS: Final[dict[str, str]] = {
    "Segment Orientation - Quat": "orientation",
    "Segment Position": "position",
    "Segment Velocity": "velocity",
    "Segment Acceleration": "acceleration",
    "Segment Angular Velocity": "angularVelocity",
    "Segment Angular Acceleration": "angularAcceleration",
    "Sensor Free Acceleration": "sensorFreeAcceleration",
    "Sensor Magnetic Field": "sensorMagneticField",
    "Sensor Orientation - Quat": "sensorOrientation",
    "Joint Angles ZXY": "jointAngle",
    "Joint Angles XZY": "jointAngleXZY",
    "Ergonomic Joint Angles ZXY": "jointAngleErgo",
    "Center of Mass": "centerOfMass",
}
# A workbook's header may sit below title rows ("Participant 1 - Trial 2", a blank line):
# it is looked for in this many first rows of a sheet.
HEADER_ROWS_SEARCHED: Final = 20


def _segment_label(header: str) -> tuple[str, str]:
    """'Right Upper Leg q0' -> ('RightUpperLeg', 'q0')."""
    label, _, component = header.strip().rpartition(" ")
    return label.replace(" ", ""), component


def read_mvn_xlsx(
    source: Path | str | IO[bytes],
    *,
    channels: Iterable[str] | None = None,
    segments: Iterable[str] | None = None,
    contacts_required: bool = False,
    frame_rate: float | None = None,
    name: str | None = None,
    trial: str | None = None,
    contacts: Path | str | IO[bytes] | None = None,
    contacts_name: str | None = None,
) -> MvnxRecording:
    """Read an MVN Excel export into the same `MvnxRecording` that read_mvnx gives.

    Sheets (see `XLSX_SHEETS`) map to MVNX channels; each has a `Frame` column and then one
    column per segment component (`Pelvis x`, `Right Upper Leg q0`, …). The frame rate comes
    from the "General Information" sheet ("Frame Rate") or from `frame_rate`; failing both it
    is the WALKit default (60 Hz) with a warning. A workbook without the quaternion sheet gives
    its orientation from "Segment Orientation - Euler" (see `euler_to_quaternion`). MVN's Excel
    export carries no foot contacts: they come from the lab's second ("FC") workbook, read by
    `read_contacts_workbook`, whose frames must be the MVN workbook's.

    Args:
        source: The .xlsx path or a seekable binary file object.
        channels: MVNX channel names to read; None reads every known sheet.
        segments: Segments to keep in segment channels; None keeps all.
        contacts_required: Always raises for an .xlsx when true (no contacts).
        frame_rate: Rate to use when the workbook does not state it.
        name: How to name the source in messages.
        trial: Trial id for messages.
        contacts: The foot-contact workbook paired with this one, if any.
        contacts_name: How to name it in messages.

    Returns:
        The recording; `foot_contacts` from `contacts`, None without it.

    Raises:
        MvnxError: Unreadable workbook, no known sheet, sheets that disagree on frames, a
            contact workbook that is unreadable or covers other frames.
    """
    import openpyxl

    label = name or str(getattr(source, "name", source))
    if contacts_required and contacts is None:
        from walkit_data.sync.errors import ContactsMissingError

        raise ContactsMissingError(
            "foot contacts required but absent: MVN Excel exports carry no foot contacts "
            "(export MVNX 4 with foot contacts instead)",
            path=label,
            trial=trial,
        )
    wanted = None if channels is None else frozenset(channels)
    keep = None if segments is None else frozenset(segments)
    try:
        workbook = openpyxl.load_workbook(source, read_only=True, data_only=True)
    except Exception as exc:  # openpyxl raises many types for a bad file
        raise MvnxError(f"not a readable MVN Excel export: {exc}", path=label, trial=trial) from exc
    warnings: list[str] = []
    try:
        rate, configuration = _general_information(workbook, frame_rate, warnings)
        sheets = _XlsxSheets(label, trial, keep)
        for sheet, channel in (*XLSX_SHEETS.items(), (EULER_SHEET, "orientation")):
            if sheet not in workbook.sheetnames or (wanted is not None and channel not in wanted):
                continue
            if sheet == EULER_SHEET and channel in sheets.data:
                continue  # the quaternion sheet was read: the Euler angles add nothing
            sheets.add(sheet, channel, workbook[sheet].iter_rows(values_only=True), warnings)
    finally:
        workbook.close()
    frames = sheets.frames
    if frames is None:
        raise MvnxError("no MVN data sheet in the workbook", path=label, trial=trial)
    if frames.size and np.any(np.diff(frames) <= 0):
        raise MvnxError("Frame column is not increasing", path=label, trial=trial)
    states: NDArray[np.bool_] | None = None
    if contacts is not None:
        states = _paired_contacts(
            contacts, frames, name=contacts_name or "contacts workbook", mvn=label, trial=trial
        )
    else:
        warnings.append("MVN Excel export: no foot contacts")
    return _xlsx_recording(sheets, frames, rate, configuration, states, warnings)


def _xlsx_recording(
    sheets: _XlsxSheets,
    frames: NDArray[np.int64],
    rate: float,
    configuration: str | None,
    states: NDArray[np.bool_] | None,
    warnings: list[str],
) -> MvnxRecording:
    """The workbook's sheets as the recording read_mvnx would give (no MVNX-only fields)."""
    data, all_segments, keep = sheets.data, sheets.all_segments, sheets.keep
    kept = all_segments if keep is None else tuple(s for s in all_segments if s in keep)
    return MvnxRecording(
        source=sheets.label,
        version=None,
        mvn_version=None,
        configuration=configuration,
        frame_rate=float(rate),
        segments=kept,
        available_segments=all_segments,
        sensors=(),
        joints=(),
        index=frames,
        time_s=(frames - (frames[0] if frames.size else 0)).astype(np.float64) / float(rate),
        channels=tuple(data),
        available_channels=tuple(data),
        contact_states=states,
        contact_labels=None if states is None else MVNX_CONTACT_NAMES,
        calibration=(),
        ms=None,
        time_ms=None,
        tc=None,
        rec_date=None,
        rec_date_ms=None,
        segment_points={},
        truncated=False,
        warnings=tuple(warnings),
        _data=data,
        trial=sheets.trial,
    )


def _general_information(
    workbook: Any, frame_rate: float | None, warnings: list[str]
) -> tuple[float, str | None]:
    """The frame rate (`frame_rate` first, else the sheet's, else the default) and the suit
    configuration of the "General Information" sheet."""
    rate = frame_rate
    configuration: str | None = None
    if "General Information" in workbook.sheetnames:
        for row in workbook["General Information"].iter_rows(values_only=True):
            if not row or row[0] is None:
                continue
            key = str(row[0]).strip().lower()
            value = row[1] if len(row) > 1 else None
            if key == "frame rate" and value is not None and rate is None:
                try:
                    rate = float(str(value).split()[0])
                except ValueError:
                    warnings.append(f"General Information: unreadable frame rate {value!r}")
            elif key == "configuration" and value is not None:
                configuration = str(value)
    if rate is None:
        rate = XSENS_RATE_HZ
        warnings.append(f"no frame rate in the workbook: assumed {rate:g} Hz")
    return rate, configuration


class _XlsxSheets:
    """The data sheets of an MVN workbook as MVNX channels, checked to agree on frames."""

    def __init__(self, label: str, trial: str | None, keep: frozenset[str] | None) -> None:
        self.label, self.trial, self.keep = label, trial, keep
        self.data: dict[str, NDArray[np.float64]] = {}
        self.frames: NDArray[np.int64] | None = None
        self.all_segments: tuple[str, ...] = ()

    def _error(self, reason: str) -> MvnxError:
        return MvnxError(reason, path=self.label, trial=self.trial)

    def add(
        self, sheet: str, channel: str, rows: Iterator[tuple[Any, ...]], warnings: list[str]
    ) -> None:
        """Read one sheet (a Frame column, then one column per segment component).

        Raises:
            MvnxError: no Frame column, or other frames or segments than the sheets before.
        """
        found = _header_row(rows, lambda row: bool(row) and _header_key(row[0]) == "frame")
        header = None if found is None else found[1]
        if header is None:
            raise self._error(
                f"sheet {sheet!r} has no header row starting with a Frame column in its first "
                f"{HEADER_ROWS_SEARCHED} rows"
            )
        columns = [str(h) for h in header[1:] if h is not None]
        body = np.array(
            [[np.nan if v is None else v for v in row[: len(columns) + 1]] for row in rows],
            dtype=np.float64,
        )
        if body.size == 0:
            body = body.reshape(0, len(columns) + 1)
        sheet_frames = body[:, 0].astype(np.int64)
        if self.frames is None:
            self.frames = sheet_frames
        elif not np.array_equal(self.frames, sheet_frames):
            raise self._error(f"sheet {sheet!r} has other frames than the first sheet read")
        values = body[:, 1:]
        if sheet == EULER_SHEET:
            values, columns = euler_to_quaternion(values, columns)
            warnings.append(
                f"orientation from the {EULER_SHEET!r} sheet (no quaternion sheet), "
                "taken as MVN's x roll, y pitch, z yaw applied z-y-x"
            )
        if channel in SEGMENT_CHANNELS:
            values = self._segment_columns(sheet, values, columns)
        self.data[channel] = np.ascontiguousarray(values)

    def _segment_columns(
        self, sheet: str, values: NDArray[np.float64], columns: Sequence[str]
    ) -> NDArray[np.float64]:
        labels = [_segment_label(c)[0] for c in columns]
        seg_order = tuple(dict.fromkeys(labels))
        if not self.all_segments:
            self.all_segments = seg_order
        elif seg_order != self.all_segments:
            raise self._error(f"sheet {sheet!r} lists other segments than the first segment sheet")
        if self.keep is not None:
            mask = np.array([lab in self.keep for lab in labels], dtype=bool)
            values = values[:, mask]
        return values


def euler_to_quaternion(
    degrees: NDArray[np.float64], columns: Sequence[str]
) -> tuple[NDArray[np.float64], list[str]]:
    """MVN segment Euler angles (`Pelvis x|y|z`, degrees) as quaternions (`Pelvis q0..q3`).

    MVN states segment orientation as x roll, y pitch, z yaw; they are composed as yaw about
    z, then pitch about y, then roll about x (the Xsens convention), so the heading (z) of the
    quaternion is the sheet's z exactly. q0 is the scalar part, as in MVNX.

    Raises:
        MvnxError: A segment without its three x, y, z columns.
    """
    by_segment: dict[str, dict[str, int]] = {}
    for position, column in enumerate(columns):
        segment, axis = _segment_label(column)
        by_segment.setdefault(segment, {})[axis.lower()] = position
    out: list[NDArray[np.float64]] = []
    names: list[str] = []
    for segment, axes in by_segment.items():
        if set(axes) != {"x", "y", "z"}:
            raise MvnxError(
                f"sheet {EULER_SHEET!r}: segment {segment} has columns {sorted(axes)}, not x, y, z"
            )
        half = np.deg2rad(degrees[:, [axes["x"], axes["y"], axes["z"]]]) / 2.0
        cr, cp, cy = np.cos(half).T
        sr, sp, sy = np.sin(half).T
        out.append(
            np.column_stack(
                [
                    cr * cp * cy + sr * sp * sy,
                    sr * cp * cy - cr * sp * sy,
                    cr * sp * cy + sr * cp * sy,
                    cr * cp * sy - sr * sp * cy,
                ]
            )
        )
        names.extend(f"{segment} q{k}" for k in range(4))
    values = np.hstack(out) if out else np.empty((degrees.shape[0], 0))
    return values, names


_CONTACT_HEADERS: Final[dict[str, int]] = {
    "leftfootheel": 0,
    "leftheel": 0,
    "leftfoottoe": 1,
    "lefttoe": 1,
    "rightfootheel": 2,
    "rightheel": 2,
    "rightfoottoe": 3,
    "righttoe": 3,
}


def _header_key(value: object) -> str:
    return re.sub(r"[\s_\-]", "", str(value)).lower()


def read_contacts_workbook(
    source: Path | str | IO[bytes], *, name: str | None = None, trial: str | None = None
) -> tuple[NDArray[np.int64] | None, NDArray[np.bool_]]:
    """The foot contacts of the lab's "FC" workbook: (frames or None, (n, 4) booleans).

    The sheet read is the first whose name holds "contact" and then the first of the others
    with the four columns `LeftFoot_Heel`, `LeftFoot_Toe`, `RightFoot_Heel`, `RightFoot_Toe`
    (MVNX's contact names; spaces, underscores, case and "Foot" optional: `Left Heel`), its
    header row found below any title rows (within the first `HEADER_ROWS_SEARCHED`). An
    optional `Frame` column gives MVN frame numbers. Values are 0/1 (or TRUE/FALSE).

    Raises:
        MvnxError: Unreadable workbook, no sheet with the four columns, a value not 0/1.
    """
    import openpyxl

    label = name or str(getattr(source, "name", source))
    try:
        workbook = openpyxl.load_workbook(source, read_only=True, data_only=True)
    except Exception as exc:  # openpyxl raises many types for a bad file
        raise MvnxError(f"not a readable workbook: {exc}", path=label, trial=trial) from exc
    try:
        order = sorted(workbook.sheetnames, key=lambda sheet: "contact" not in sheet.lower())
        for sheet in order:
            rows = workbook[sheet].iter_rows(values_only=True)
            found = _header_row(rows, lambda row: len(_contact_columns(row)) == 4)
            if found is None:
                continue
            header_line, header = found
            keys = [_header_key(h) for h in header]
            where = _contact_columns(header)
            frame_column = keys.index("frame") if "frame" in keys else None
            frames: list[int] = []
            states: list[list[bool]] = []
            for number, row in enumerate(rows, start=header_line + 1):
                if all(v is None for v in row):
                    continue
                try:
                    if frame_column is not None:
                        frame: Any = row[frame_column]
                        frames.append(int(frame))
                    states.append([_contact_value(row[where[j]]) for j in range(4)])
                except (TypeError, ValueError, IndexError):
                    raise MvnxError(
                        f"sheet {sheet!r} row {number}: foot contacts must be 0 or 1 "
                        f"(and Frame an integer), got {row!r}",
                        path=label,
                        trial=trial,
                    ) from None
            array = np.asarray(states, dtype=np.bool_).reshape(-1, 4)
            return (np.asarray(frames, dtype=np.int64) if frame_column is not None else None,
                    array)  # fmt: skip
    finally:
        workbook.close()
    raise MvnxError(
        "no sheet with the four foot-contact columns LeftFoot_Heel, LeftFoot_Toe, "
        f"RightFoot_Heel, RightFoot_Toe in its first {HEADER_ROWS_SEARCHED} rows "
        f"(sheets: {', '.join(workbook.sheetnames)})",
        path=label,
        trial=trial,
    )


def _contact_columns(row: Sequence[object]) -> dict[int, int]:
    """contact (0 lh, 1 lt, 2 rh, 3 rt) -> the column of a header row holding it."""
    keys = [_header_key(h) for h in row]
    return {
        _CONTACT_HEADERS[key]: column for column, key in enumerate(keys) if key in _CONTACT_HEADERS
    }


def _header_row(
    rows: Iterator[tuple[Any, ...]], is_header: Callable[[tuple[Any, ...]], bool]
) -> tuple[int, tuple[Any, ...]] | None:
    """(its row number, the row): the first of a sheet's first rows that `is_header` accepts
    (title rows above it are skipped; `rows` then continues with the data); None if none does."""
    for number in range(1, HEADER_ROWS_SEARCHED + 1):
        row = next(rows, None)
        if row is None:
            return None
        if is_header(row):
            return number, row
    return None


def _contact_value(value: object) -> bool:
    if isinstance(value, bool):
        return value
    number = float(value)  # type: ignore[arg-type]
    if number not in (0.0, 1.0):
        raise ValueError(value)
    return number == 1.0


def _paired_contacts(
    source: Path | str | IO[bytes],
    frames: NDArray[np.int64],
    *,
    name: str,
    mvn: str,
    trial: str | None,
) -> NDArray[np.bool_]:
    contact_frames, states = read_contacts_workbook(source, name=name, trial=trial)
    if contact_frames is None:
        if states.shape[0] != frames.size:
            raise MvnxError(
                f"{states.shape[0]} rows of foot contacts for {frames.size} frames in {mvn}: "
                "not the same recording?",
                path=name,
                trial=trial,
            )
        return states
    if not np.array_equal(contact_frames, frames):
        span = f"{contact_frames[0]}..{contact_frames[-1]}" if contact_frames.size else "none"
        mvn_span = f"{frames[0]}..{frames[-1]}" if frames.size else "none"
        raise MvnxError(
            f"foot contacts for frames {span} ({contact_frames.size}) but {mvn} has frames "
            f"{mvn_span} ({frames.size}): not the same recording?",
            path=name,
            trial=trial,
        )
    return states
