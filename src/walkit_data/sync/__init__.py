"""Sync stage: raw acquisitions (bags, WALKit exports, MVNX) to synced trials on one clock.

Public names are imported lazily, so `import walkit_data.sync.errors` stays light.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from walkit_data.sync.bags import BagReader
    from walkit_data.sync.frames import FrameReader
    from walkit_data.sync.mvnx import read_mvnx
    from walkit_data.sync.pipeline import SyncSummary, sync_acquisition

_EXPORTS = {
    "BagReader": "walkit_data.sync.bags",
    "FrameReader": "walkit_data.sync.frames",
    "read_mvnx": "walkit_data.sync.mvnx",
    "SyncSummary": "walkit_data.sync.pipeline",
    "sync_acquisition": "walkit_data.sync.pipeline",
}

__all__ = ["BagReader", "FrameReader", "SyncSummary", "read_mvnx", "sync_acquisition"]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'walkit_data.sync' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
