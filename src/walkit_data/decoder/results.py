"""results/metrics.json: one file, one section per decoder command, each rewritten atomically."""

from __future__ import annotations

import itertools
import json
import warnings
from pathlib import Path
from typing import Any, Final

from walkit_data.atomic import write_json
from walkit_data.contracts import SCHEMA_VERSION
from walkit_data.decoder.errors import DecoderError

METRICS_FILE: Final = "metrics.json"


def read_metrics(out: Path) -> dict[str, Any]:
    """The current metrics.json of `out` (an empty document when absent).

    Raises:
        DecoderError: metrics.json exists but is not a readable JSON object.
    """
    path = out / METRICS_FILE
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return {"schema_version": SCHEMA_VERSION}
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DecoderError(f"unreadable: {exc}", path=path) from exc
    if not isinstance(payload, dict):
        raise DecoderError(f"holds a JSON {type(payload).__name__}, not an object", path=path)
    return payload


def update_metrics(out: Path, section: str, payload: Any) -> dict[str, Any]:
    """Replace one section of metrics.json, keeping the others.

    An unreadable metrics.json is never overwritten: it is moved aside to
    `metrics.unreadable-N.json` (with a warning) and a new document started, so neither its
    sections nor this command's results are lost.

    Args:
        out: the results folder.
        section: top-level key ("training", "offline", "focus", "online", "latency", ...).
        payload: JSON-ready value.

    Returns:
        The whole document as written.
    """
    try:
        document = read_metrics(out)
    except DecoderError as exc:
        kept = _move_aside(out / METRICS_FILE)
        warnings.warn(f"{exc.one_line()}; kept as {kept.name}", stacklevel=2)
        document = {}
    document["schema_version"] = SCHEMA_VERSION
    document[section] = payload
    write_json(out / METRICS_FILE, document)
    return document


def _move_aside(path: Path) -> Path:
    for number in itertools.count(1):
        target = path.with_name(f"{path.stem}.unreadable-{number}{path.suffix}")
        if not target.exists():
            path.rename(target)
            return target
    raise AssertionError("unreachable")
