"""Shared torch plumbing: threads and seeds, checkpoints on disk, batched prediction."""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt
import torch

from walkit_data.atomic import atomic_path
from walkit_data.decoder.data import InputSpec
from walkit_data.decoder.errors import DecoderError
from walkit_data.decoder.models import AttentionClassifier, build_model

CHECKPOINT_DIR: Final = "checkpoints"
BEST_FILE: Final = "best.pt"
LAST_FILE: Final = "last.pt"


def configure(threads: int, seed: int | None = None) -> None:
    """Set torch's CPU threads and, when given, seed it and ask for deterministic kernels."""
    torch.set_num_threads(max(1, threads))
    if seed is not None:
        torch.manual_seed(seed)
        torch.use_deterministic_algorithms(True, warn_only=True)


def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        # Other work on the machine skews timings: record how busy it was.
        "load_average_1_5_15min": list(os.getloadavg()),
    }


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """torch.save, atomically."""
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Load a checkpoint written by `save_checkpoint`.

    Raises:
        DecoderError: missing (names `decoder train`) or unreadable.
    """
    if not path.is_file():
        raise DecoderError("no trained model: run `walkit-data decoder train` first", path=path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise DecoderError(f"cannot read checkpoint: {exc}", path=path) from exc
    if not isinstance(payload, dict) or "model_state" not in payload:
        raise DecoderError("not a decoder checkpoint", path=path)
    return payload


def model_from_checkpoint(path: Path) -> tuple[AttentionClassifier, InputSpec, dict[str, Any]]:
    """The trained model (in eval mode), its input recipe and the checkpoint's options."""
    payload = load_checkpoint(path)
    options = payload["options"]
    model = build_model(options["model"], width=int(options.get("width", 32)))
    try:
        model.load_state_dict(payload["model_state"])
    except RuntimeError as exc:
        raise DecoderError(f"checkpoint does not fit its model: {exc}", path=path) from exc
    model.eval()
    spec = InputSpec(**options["input"])
    return model, spec, payload


def as_batch(x: npt.NDArray[np.uint8]) -> torch.Tensor:
    """uint8 N×C×H×W → float32 in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(x)).float().div_(255.0)


@torch.no_grad()
def predict(
    model: torch.nn.Module, inputs: npt.NDArray[np.uint8], batch_size: int = 256
) -> npt.NDArray[np.float32]:
    """Class probabilities of every input.

    Args:
        model: a decoder (switched to eval mode here).
        inputs: N×C×H×W uint8.
        batch_size: inputs per forward pass.

    Returns:
        N×4 float32 softmax probabilities.
    """
    model.eval()
    outs: list[npt.NDArray[np.float32]] = []
    for start in range(0, len(inputs), batch_size):
        logits = model(as_batch(inputs[start : start + batch_size]))
        outs.append(torch.softmax(logits, dim=1).numpy().astype(np.float32))
    if not outs:
        return np.zeros((0, 4), dtype=np.float32)
    return np.concatenate(outs)
