"""Acquisition protocols: the shipped WALKit protocol, a validating loader, schedules."""

from __future__ import annotations

from walkit_data.protocols.loader import (
    CameraSpec,
    Circuit,
    Phases,
    Protocol,
    WalkerSpec,
    XsensSpec,
    default_protocol_path,
    load_protocol,
    parse_protocol,
    shipped_protocol_path,
)
from walkit_data.protocols.schedule import (
    ScheduleFile,
    TrialSpec,
    load_schedule,
    read_schedule,
    schedule_for_subject,
    write_schedule,
)

__all__ = [
    "CameraSpec",
    "Circuit",
    "Phases",
    "Protocol",
    "ScheduleFile",
    "TrialSpec",
    "WalkerSpec",
    "XsensSpec",
    "default_protocol_path",
    "load_protocol",
    "load_schedule",
    "parse_protocol",
    "read_schedule",
    "schedule_for_subject",
    "shipped_protocol_path",
    "write_schedule",
]
