"""Offline evaluation: macro metrics, confusion matrices per split; grad-CAM focus vs masks."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as F  # noqa: N812

from walkit_data.contracts import SPLITS
from walkit_data.decoder.data import (
    DatasetFiles,
    InputSpec,
    WindowIndex,
    content_region,
    load_inputs,
    load_masks,
    read_frames,
    read_rgb,
    window_index,
)
from walkit_data.decoder.errors import DecoderError
from walkit_data.decoder.metrics import focus_scores, offline_metrics
from walkit_data.decoder.models import AttentionClassifier
from walkit_data.decoder.plots import plot_confusion, plot_gradcam
from walkit_data.decoder.results import update_metrics
from walkit_data.decoder.runtime import (
    BEST_FILE,
    CHECKPOINT_DIR,
    as_batch,
    configure,
    model_from_checkpoint,
    predict,
)
from walkit_data.parallel import progress_bar


def gradcam(model: AttentionClassifier, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Grad-CAM of the last convolutional layer for the predicted class of every input.

    Inputs are independent in eval mode, so one backward pass over the batch gives every
    input's own gradients.

    Args:
        model: a decoder in eval mode.
        x: N×C×H×W float inputs.

    Returns:
        (heatmaps N×H×W in [0, 1], each scaled by its maximum; predicted classes N).
    """
    model.eval()
    with torch.enable_grad():
        features = model.features(x).detach().requires_grad_(True)
        logits = model.head(features)
        predicted = logits.argmax(dim=1)
        score = logits.gather(1, predicted[:, None]).sum()
        (grads,) = torch.autograd.grad(score, features)
    alpha = grads.mean(dim=(2, 3), keepdim=True)
    cam = torch.relu((alpha * features.detach()).sum(dim=1, keepdim=True))
    cam = F.interpolate(cam, size=x.shape[2:], mode="bilinear", align_corners=False)[:, 0]
    peak = cam.amax(dim=(1, 2), keepdim=True)
    cam = torch.where(peak > 0, cam / peak.clamp_min(1e-12), torch.zeros_like(cam))
    return cam, predicted


def _subset(n: int, limit: int | None) -> npt.NDArray[np.int64]:
    if limit is None or n <= limit:
        return np.arange(n, dtype=np.int64)
    # Evenly spaced so every sequence and class stays represented.
    return np.unique(np.linspace(0, n - 1, limit).round().astype(np.int64))


def focus(
    model: AttentionClassifier,
    inputs: npt.NDArray[np.uint8],
    masks: npt.NDArray[np.bool_],
    content: npt.NDArray[np.bool_],
    *,
    batch_size: int = 64,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float32]]:
    """Per-input Mean Dice and Mean IoU of grad-CAM against the masks, over the image content.

    Args:
        model: the decoder.
        inputs: N×C×S×S uint8.
        masks: N×S×S bool human masks at the input's geometry.
        content: S×S bool, where the input is image rather than zero padding.
        batch_size: inputs per pass.

    Returns:
        (dice N, iou N, heatmaps N×S×S float32).
    """
    dice = np.zeros(len(inputs))
    iou = np.zeros(len(inputs))
    heat = np.zeros((len(inputs), *inputs.shape[2:]), dtype=np.float32)
    for start in range(0, len(inputs), batch_size):
        cam, _ = gradcam(model, as_batch(inputs[start : start + batch_size]))
        maps = cam.numpy()
        heat[start : start + len(maps)] = maps
        for i, hm in enumerate(maps):
            dice[start + i], iou[start + i] = focus_scores(hm[content], masks[start + i][content])
    return dice, iou, heat


def evaluate(
    dataset: Path,
    out: Path,
    *,
    checkpoint: Path | None = None,
    splits: Sequence[str] = SPLITS,
    gradcam_splits: Sequence[str] = ("val", "test"),
    gradcam_max: int | None = 2000,
    threads: int = 2,
    verify: bool = True,
    show_progress: bool = True,
) -> dict[str, Any]:
    """Evaluate a trained decoder on the dataset's splits.

    Writes the "offline" and "focus" sections of out/metrics.json, confusion_<split>.png and
    gradcam_<split>.png.

    Args:
        dataset: the dataset/ folder.
        out: the results folder (the checkpoint defaults to out/checkpoints/best.pt).
        checkpoint: another checkpoint to evaluate.
        splits: the splits to score.
        gradcam_splits: the splits whose grad-CAMs are compared with the human masks (the
            study: validation and test).
        gradcam_max: at most this many windows per split for grad-CAM (evenly spaced); None: all.
        threads: torch CPU threads.
        verify: check every file read against the dataset's manifest.json first and refuse a
            changed dataset (False: `--no-verify`).
        show_progress: draw progress bars.

    Returns:
        {"offline": {split: metrics}, "focus": {split: {...}}}.

    Raises:
        DecoderError: no checkpoint, or a dataset file is bad.
    """
    configure(threads)
    model, spec, payload = model_from_checkpoint(checkpoint or out / CHECKPOINT_DIR / BEST_FILE)
    files = DatasetFiles(dataset, verify=verify, cache_dir=out / "cache")
    frames = read_frames(dataset, files)
    index = window_index(frames, spec.window)
    offline: dict[str, Any] = {}
    focus_out: dict[str, Any] = {}
    for split in splits:
        part = index.split(split)
        if len(part.rows) == 0:
            continue
        inputs = load_inputs(
            dataset,
            part,
            spec,
            cache_dir=out / "cache",
            files=files,
            description=f"{split} inputs",
            show_progress=show_progress,
        )
        probs = predict(model, inputs)
        metrics = offline_metrics(part.labels, probs.argmax(axis=1))
        metrics["windows"] = len(part.rows)
        offline[split] = metrics
        plot_confusion(
            metrics["confusion"],
            f"{split}: macro-F1 {metrics['f1']:.3f}, accuracy {metrics['accuracy']:.3f}",
            out / f"confusion_{split}.png",
        )
        if split in gradcam_splits:
            focus_out[split] = _focus_split(
                model, dataset, files, part, inputs, spec, out, split, gradcam_max, show_progress
            )
    if not offline:
        raise DecoderError(f"no windows in splits {', '.join(splits)}", path=dataset)
    trained = {
        "model": payload["options"]["model"],
        "input": spec.as_dict(),
        "epoch": payload.get("epoch"),
    }
    update_metrics(out, "offline", {"checkpoint": trained, **offline})
    update_metrics(
        out,
        "focus",
        {
            "method": "grad-CAM of the last convolutional layer (predicted class), scaled to "
            "[0, 1] per input, compared softly with the union of the window's human masks over "
            "the non-padded input; Mean Dice and Mean IoU over background and foreground (n = 2), "
            "averaged over the windows whose masks are all valid",
            **focus_out,
        },
    )
    return {"offline": offline, "focus": focus_out}


def _focus_split(
    model: AttentionClassifier,
    dataset: Path,
    files: DatasetFiles,
    part: WindowIndex,
    inputs: npt.NDArray[np.uint8],
    spec: InputSpec,
    out: Path,
    split: str,
    limit: int | None,
    show_progress: bool,
) -> dict[str, Any]:
    masks, valid = load_masks(dataset, part, spec, files=files, show_progress=show_progress)
    chosen = np.flatnonzero(valid)[_subset(int(valid.sum()), limit)]
    result: dict[str, Any] = {
        "windows_with_valid_masks": int(valid.sum()),
        "windows_excluded": int((~valid).sum()),
        "windows_scored": len(chosen),
    }
    if len(chosen) == 0:
        result.update({"mean_dice": None, "mean_iou": None})
        return result
    first = part.frames.iloc[int(part.rows[0, 0])]
    shape = read_rgb(dataset / str(first["rgb_path"])).shape[:2]
    content = content_region((int(shape[0]), int(shape[1])), spec)
    with progress_bar(disable=not show_progress) as progress:
        task = progress.add_task(f"{split} grad-CAM", total=None)
        dice, iou, heat = focus(model, inputs[chosen], masks[chosen], content)
        progress.update(task, completed=1, total=1)
    # What a heatmap that looks nowhere in particular scores: the floor grad-CAM must beat.
    flat = [focus_scores(np.full(int(content.sum()), 0.5), m[content]) for m in masks[chosen]]
    result.update(
        {
            "mean_dice": float(dice.mean()),
            "mean_iou": float(iou.mean()),
            "uniform_heatmap_mean_dice": float(np.mean([f[0] for f in flat])),
            "uniform_heatmap_mean_iou": float(np.mean([f[1] for f in flat])),
        }
    )
    examples = _subset(len(chosen), 6)
    plot_gradcam(
        inputs[chosen][examples],
        masks[chosen][examples],
        heat[examples],
        f"{split}: grad-CAM vs human mask (Mean Dice {dice.mean():.3f})",
        out / f"gradcam_{split}.png",
    )
    return result
