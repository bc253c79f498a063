"""results/metrics.json: one file, one section per decoder command, each rewritten atomically."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Final

from walkit_data.atomic import write_json
from walkit_data.contracts import SCHEMA_VERSION

METRICS_FILE: Final = "metrics.json"


def read_metrics(out: Path) -> dict[str, Any]:
    """The current metrics.json of `out` (an empty document when absent or unreadable)."""
    path = out / METRICS_FILE
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return {"schema_version": SCHEMA_VERSION}
    return payload if isinstance(payload, dict) else {"schema_version": SCHEMA_VERSION}


def update_metrics(out: Path, section: str, payload: Any) -> dict[str, Any]:
    """Replace one section of metrics.json, keeping the others.

    Args:
        out: the results folder.
        section: top-level key ("training", "offline", "focus", "online", "latency", ...).
        payload: JSON-ready value.

    Returns:
        The whole document as written.
    """
    document = read_metrics(out)
    document["schema_version"] = SCHEMA_VERSION
    document[section] = payload
    write_json(out / METRICS_FILE, document)
    return document
