"""results/metrics.json: sections kept, and an unreadable file never overwritten."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from walkit_data.decoder.errors import DecoderError
from walkit_data.decoder.results import METRICS_FILE, read_metrics, update_metrics


def test_update_keeps_the_other_sections(tmp_path: Path) -> None:
    update_metrics(tmp_path, "training", {"epochs": 3})
    update_metrics(tmp_path, "offline", {"f1": 0.5})
    document = json.loads((tmp_path / METRICS_FILE).read_text())
    assert document["training"] == {"epochs": 3} and document["offline"] == {"f1": 0.5}


@pytest.mark.parametrize("content", [b'{"training": {"epochs": 3}', b"[1, 2]", b"\xff\xfe"])
def test_an_unreadable_metrics_file_is_moved_aside_not_overwritten(
    tmp_path: Path, content: bytes
) -> None:
    (tmp_path / METRICS_FILE).write_bytes(content)
    with pytest.raises(DecoderError, match=r"metrics\.json"):
        read_metrics(tmp_path)
    with pytest.warns(UserWarning, match=r"kept as metrics\.unreadable-1\.json"):
        update_metrics(tmp_path, "latency", {"p95_ms": 4.0})
    assert (tmp_path / "metrics.unreadable-1.json").read_bytes() == content
    assert json.loads((tmp_path / METRICS_FILE).read_text())["latency"] == {"p95_ms": 4.0}
    (tmp_path / METRICS_FILE).write_bytes(content)  # a second one goes beside the first
    with pytest.warns(UserWarning, match="unreadable-2"):
        update_metrics(tmp_path, "latency", {"p95_ms": 5.0})
    assert (tmp_path / "metrics.unreadable-1.json").read_bytes() == content
