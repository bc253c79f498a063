"""Per-subject randomised trial schedules: seeded, reproducible, a different order per subject."""

from __future__ import annotations

import csv
import io
import itertools
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Final

import numpy as np

from walkit_data.atomic import write_text
from walkit_data.contracts import trial_id
from walkit_data.errors import WalkitError
from walkit_data.lab_text import TextFormat, read_table
from walkit_data.protocols.loader import Protocol


@dataclass(frozen=True)
class TrialSpec:
    """One row of schedule.csv: what a trial asks of the subject."""

    trial: str
    circuit: str
    direction: str
    radius_m: float
    speed_mps: float
    repetition: int
    lighting: str


SCHEDULE_COLUMNS = tuple(field.name for field in fields(TrialSpec))
_NUMERIC: Final = ("radius_m", "speed_mps", "repetition")


@dataclass(frozen=True)
class ScheduleFile:
    """A schedule.csv as read: its rows, the line of each, and how its text was read."""

    specs: list[TrialSpec]
    lines: list[int]  # the file's line number of each row
    text_format: TextFormat


def schedule_for_subject(protocol: Protocol, subject: int, seed: int = 0) -> list[TrialSpec]:
    """Every circuit x speed x repetition once, in an order drawn from (seed, subject)."""
    combinations = list(
        itertools.product(
            protocol.circuits, protocol.speeds_mps, range(1, protocol.repetitions + 1)
        )
    )
    rng = np.random.default_rng([seed, subject])
    order = rng.permutation(len(combinations))
    lighting = rng.choice(len(protocol.lighting), size=len(combinations))
    return [
        TrialSpec(
            trial=trial_id(position + 1),
            circuit=combinations[index][0].name,
            direction=combinations[index][0].direction,
            radius_m=combinations[index][0].radius_m,
            speed_mps=combinations[index][1],
            repetition=combinations[index][2],
            lighting=protocol.lighting[int(lighting[position])],
        )
        for position, index in enumerate(order)
    ]


def schedule_text(schedule: list[TrialSpec]) -> str:
    """schedule.csv's text for `schedule`."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=SCHEDULE_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for spec in schedule:
        writer.writerow(asdict(spec))
    return buffer.getvalue()


def write_schedule(path: Path, schedule: list[TrialSpec]) -> None:
    """Write schedule.csv atomically."""
    write_text(path, schedule_text(schedule))


def read_schedule(path: Path) -> list[TrialSpec]:
    """Read schedule.csv; a missing column or bad value names the file and the row."""
    return load_schedule(path).specs


def load_schedule(path: Path) -> ScheduleFile:
    """Read schedule.csv as a lab saves it: a BOM, CRLF, `;` or tab separators, decimal commas
    (lab_text.read_table; header names in any case).

    Raises:
        WalkitError: unreadable file, a missing column or a bad value (naming file and line).
    """
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise WalkitError(f"cannot read schedule: {exc.strerror}", path=path) from exc
    rows, lines, text_format = read_table(data, numeric=_NUMERIC)
    header = list(rows[0]) if rows else []
    absent = [column for column in SCHEDULE_COLUMNS if column not in header]
    if rows and absent:
        raise WalkitError(
            f"the header has no {', '.join(absent)} column (read as {text_format.describe()}; "
            f"columns: {', '.join(header)})",
            path=path,
        )
    specs = []
    for number, row in zip(lines, rows, strict=True):
        missing = [column for column in SCHEDULE_COLUMNS if not row.get(column)]
        if missing:
            raise WalkitError(f"line {number}: missing {', '.join(missing)}", path=path)
        try:
            specs.append(
                TrialSpec(
                    trial=row["trial"],
                    circuit=row["circuit"],
                    direction=row["direction"],
                    radius_m=float(row["radius_m"]),
                    speed_mps=float(row["speed_mps"]),
                    repetition=int(row["repetition"]),
                    lighting=row["lighting"],
                )
            )
        except ValueError as exc:
            raise WalkitError(f"line {number}: {exc}", path=path) from exc
    return ScheduleFile(specs, lines, text_format)
