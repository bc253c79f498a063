"""Downstream consumer of dataset/: model, training, offline and online evaluation, latency.

torch is imported only by the modules that need it (`models`, `train`, `evaluate`, `online`,
`latency`), so `walkit-data --help` and the numpy metrics work without the `[decoder]` extra.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from walkit_data.decoder.errors import DecoderError

if TYPE_CHECKING:
    from walkit_data.decoder.demo import run_demo
    from walkit_data.decoder.evaluate import evaluate
    from walkit_data.decoder.latency import bench_latency
    from walkit_data.decoder.online import online
    from walkit_data.decoder.train import train

__all__ = [
    "DecoderError",
    "bench_latency",
    "evaluate",
    "online",
    "run_demo",
    "train",
]

_LAZY = {
    "train": "walkit_data.decoder.train",
    "evaluate": "walkit_data.decoder.evaluate",
    "online": "walkit_data.decoder.online",
    "bench_latency": "walkit_data.decoder.latency",
    "run_demo": "walkit_data.decoder.demo",
}


def __getattr__(name: str) -> Any:
    # Lazy: importing the package must not import torch.
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(name)
