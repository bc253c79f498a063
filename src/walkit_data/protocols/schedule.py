"""Per-subject randomised trial schedules: seeded, reproducible, a different order per subject."""

from __future__ import annotations

import csv
import io
import itertools
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from walkit_data.atomic import write_text
from walkit_data.contracts import trial_id
from walkit_data.errors import WalkitError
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
    try:
        with path.open(newline="", encoding="utf-8") as handle:
            rows = list(csv.DictReader(handle))
    except OSError as exc:
        raise WalkitError(f"cannot read schedule: {exc.strerror}", path=path) from exc
    specs = []
    for number, row in enumerate(rows, start=2):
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
    return specs
