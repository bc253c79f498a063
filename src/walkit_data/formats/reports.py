"""reports/qc.json as records: `QcReport`, its per-trial `QcTrial`, one `load`, one `dump`.

label-qc writes the file (`dump`); the review server (each trial's verdict and page) and
`export mcap --reports` (each trial's findings) read it (`load`). The keys are in
docs/contracts.md (reports/) and docs/internals.md (the QC report). Fields are the file's keys in
the order label-qc writes them, so `dump` writes the bytes label-qc has always written. What
varies from check to check or trial to trial (a finding's measurements, the threshold tables,
a trial's transitions and review) is kept as JSON.

A file without `trials` is not a QC report: `load` refuses it, as it refuses a key of the wrong
type (`FormatError`, one line naming the file and the key).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Final

from walkit_data.atomic import write_json
from walkit_data.formats.json_fields import (
    Fields,
    FormatError,
    JsonObject,
    JsonRecord,
)

__all__ = [
    "QC_FILE",
    "WRITTEN_BY",
    "AcquisitionFindings",
    "FormatError",
    "QcCheck",
    "QcFinding",
    "QcOptions",
    "QcReport",
    "QcTrial",
    "dump",
    "load",
    "load_with_digest",
]

QC_FILE: Final = "qc.json"
WRITTEN_BY: Final = "walkit-data label-qc"


@dataclass(frozen=True)
class QcFinding(JsonRecord):
    """One check's finding on a trial or on the acquisition."""

    check: str
    verdict: str  # PASS, WARN, FAIL
    message: str
    measurements: JsonObject  # what the check measured (its own keys)

    @classmethod
    def read(cls, fields: Fields) -> QcFinding:
        return cls(
            check=fields.need(fields.string("check"), "check"),
            verdict=fields.need(fields.string("verdict"), "verdict"),
            message=fields.string("message") or "",
            measurements=fields.json_object("measurements") or {},
        )


@dataclass(frozen=True)
class QcCheck(JsonRecord):
    """`checks[]`: one registered check, its scope and the threshold tables it reads."""

    name: str
    scope: str  # trial or acquisition
    thresholds: tuple[str, ...]

    @classmethod
    def read(cls, fields: Fields) -> QcCheck:
        return cls(
            fields.need(fields.string("name"), "name"),
            fields.need(fields.string("scope"), "scope"),
            fields.strings("thresholds"),
        )


@dataclass(frozen=True)
class QcOptions(JsonRecord):
    """`options`: label-qc's command-line choices."""

    fail_on: str | None  # warn or fail
    thumbnails: bool | None

    @classmethod
    def read(cls, fields: Fields) -> QcOptions:
        return cls(fields.string("fail_on"), fields.boolean("thumbnails"))


@dataclass(frozen=True)
class AcquisitionFindings(JsonRecord):
    """`acquisition`: what is true of the whole acquisition, stated once."""

    verdict: str | None
    findings: tuple[QcFinding, ...]

    @classmethod
    def read(cls, fields: Fields) -> AcquisitionFindings:
        return cls(fields.string("verdict"), fields.records("findings", QcFinding.read))


@dataclass(frozen=True)
class QcTrial(JsonRecord):
    """`trials[]`: one trial's verdict, page, transitions, findings and review."""

    subject: str
    trial: str
    circuit: str | None
    direction: str | None
    speed_mps: float | None
    verdict: str | None  # the worst of its findings
    page: str | None  # its page, relative to reports/
    transitions: tuple[JsonObject, ...]  # the final transitions and each source's time
    findings: tuple[QcFinding, ...]
    review: JsonObject  # status, and for a reviewed trial note, version, changes, misfits
    state: str | None  # REVIEWED or REJECTED where a person decided; None: not written

    @property
    def name(self) -> str:
        """`SXX/TYY`."""
        return f"{self.subject}/{self.trial}"

    @classmethod
    def read(cls, fields: Fields) -> QcTrial:
        return cls(
            subject=fields.need(fields.string("subject"), "subject"),
            trial=fields.need(fields.string("trial"), "trial"),
            circuit=fields.string("circuit"),
            direction=fields.string("direction"),
            speed_mps=fields.number("speed_mps"),
            verdict=fields.string("verdict"),
            page=fields.string("page"),
            transitions=fields.json_objects("transitions"),
            findings=fields.records("findings", QcFinding.read),
            review=fields.json_object("review") or {"status": None},
            state=fields.string("state"),
        )

    OMIT_WHEN_NONE: ClassVar[frozenset[str]] = frozenset({"state"})


@dataclass(frozen=True)
class QcReport(JsonRecord):
    """reports/qc.json: the run, the checks' registry, the verdicts and every trial's record."""

    schema_version: int | None
    synced: str | None  # the synced/ folder labelled
    thresholds: str | None  # the thresholds file, or "default"
    threshold_values: JsonObject
    parameters: JsonObject  # the labelling rules' parameters
    options: QcOptions | None
    checks: tuple[QcCheck, ...]
    verdicts: Mapping[str, int]  # trials per verdict
    acquisition: AcquisitionFindings | None
    trials: tuple[QcTrial, ...]

    @classmethod
    def read(cls, fields: Fields) -> QcReport:
        """The record of a parsed qc.json.

        Raises:
            FormatError: no `trials`, or a key of the wrong type.
        """
        if not fields.has("trials"):
            raise fields.error("trials", "missing: not label-qc's report")
        return cls(
            schema_version=fields.integer("schema_version"),
            synced=fields.string("synced"),
            thresholds=fields.string("thresholds"),
            threshold_values=fields.json_object("threshold_values") or {},
            parameters=fields.json_object("parameters") or {},
            options=fields.record("options", QcOptions.read),
            checks=fields.records("checks", QcCheck.read),
            verdicts=fields.integer_map("verdicts"),
            acquisition=fields.record("acquisition", AcquisitionFindings.read),
            trials=fields.records("trials", QcTrial.read),
        )

    def by_trial(self) -> dict[str, QcTrial]:
        """The trial records by `SXX/TYY`."""
        return {trial.name: trial for trial in self.trials}


def _parse(raw: bytes, path: Path) -> QcReport:
    try:
        data = json.loads(raw)
    except ValueError as exc:
        raise FormatError(f"unreadable JSON: {exc}", path=path) from exc
    if not isinstance(data, dict):
        raise FormatError("not a JSON object", path=path)
    return QcReport.read(Fields(data, path=path))


def load_with_digest(reports: Path) -> tuple[QcReport, str]:
    """reports/qc.json and the sha256 of its bytes (what an export records it read).

    Raises:
        FormatError: missing (naming label-qc), unreadable, not JSON, no `trials`, or a key of
            the wrong type.
    """
    path = Path(reports) / QC_FILE
    if not path.is_file():
        raise FormatError(f"missing (run `{WRITTEN_BY}`)", path=path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise FormatError(f"unreadable: {exc}", path=path) from exc
    return _parse(raw, path), hashlib.sha256(raw).hexdigest()


def load(reports: Path) -> QcReport:
    """reports/qc.json of a report folder.

    Raises:
        FormatError: as `load_with_digest`.
    """
    return load_with_digest(reports)[0]


def dump(report: QcReport, reports: Path) -> Path:
    """Write `report` as reports/qc.json, atomically; the path written."""
    path = Path(reports) / QC_FILE
    write_json(path, report.to_json())
    return path
