"""Latency of the whole per-prediction path, beside a ResNet-50 forward at 224×224, in one run."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from walkit_data.dataset.inputs import RunningAdd
from walkit_data.decoder.data import InputSpec, finish_input, quantise
from walkit_data.decoder.errors import DecoderError
from walkit_data.decoder.models import build_model, count_parameters
from walkit_data.decoder.online import OnlineDecoder
from walkit_data.decoder.plots import plot_latency
from walkit_data.decoder.postprocess import PostProcessor
from walkit_data.decoder.results import update_metrics
from walkit_data.decoder.runtime import configure, machine, model_from_checkpoint


def percentiles(samples_ms: npt.NDArray[np.float64]) -> dict[str, float]:
    """p50, p95, p99, mean and max of latency samples in milliseconds."""
    return {
        "p50_ms": float(np.percentile(samples_ms, 50)),
        "p95_ms": float(np.percentile(samples_ms, 95)),
        "p99_ms": float(np.percentile(samples_ms, 99)),
        "mean_ms": float(np.mean(samples_ms)),
        "max_ms": float(np.max(samples_ms)),
        "n": len(samples_ms),
    }


def _time(call: Callable[[], object], iterations: int, warmup: int) -> npt.NDArray[np.float64]:
    for _ in range(warmup):
        call()
    samples = np.empty(iterations)
    for i in range(iterations):
        start = time.perf_counter()
        call()
        samples[i] = (time.perf_counter() - start) * 1e3
    return samples


def bench_latency(
    *,
    checkpoint: Path | None = None,
    model_name: str = "fast",
    spec: InputSpec | None = None,
    frame_shape: tuple[int, int, int] = (480, 480, 3),
    iterations: int = 500,
    warmup: int = 50,
    resnet_iterations: int = 30,
    resnet_size: int = 224,
    threads: int = 2,
    out: Path | None = None,
    seed: int = 0,
    onnx: Path | None = None,
) -> dict[str, Any]:
    """Time the per-prediction path and a ResNet-50 forward pass side by side.

    The path is what the walker runs for every prediction: the new camera frame enters the
    running ADD (one add, one subtract), the input is cropped, resized and scaled, the model
    predicts and the post-processor decides. Frames are random images already decoded (the
    camera delivers them so); only the frames that produce a prediction are timed (stride 2).

    Args:
        checkpoint: a trained decoder to time; None times a fresh `model_name` (same cost).
        model_name: the model when no checkpoint is given.
        spec: the input recipe when no checkpoint is given.
        frame_shape: camera frame shape (480×480×3 in the reference study).
        iterations: timed predictions of the path.
        warmup: untimed predictions first.
        resnet_iterations: timed ResNet-50 forwards.
        resnet_size: the ResNet-50 input side (224 as in the study).
        threads: torch CPU threads (2 on the walker's computer).
        out: when given, write the "latency" section of out/metrics.json and latency.png.
        seed: seeds the random frames and weights.
        onnx: also time the same path with this ONNX export run by onnxruntime (same frames,
            same threads), reported as "onnx_path" beside the torch "path".

    Returns:
        Percentiles of the path and of its stages, of the ResNet-50 forward, and their ratio.
    """
    configure(threads, seed)
    if checkpoint is not None:
        model, spec, payload = model_from_checkpoint(checkpoint)
        model_name = str(payload["options"]["model"])
    else:
        spec = spec or InputSpec()
        model = build_model(model_name).eval()
    rng = np.random.default_rng(seed)
    frames = rng.integers(0, 256, size=(8, *frame_shape), dtype=np.uint8)
    path = _path_ms(OnlineDecoder(model, spec), frames, iterations, warmup)
    stages = _stages_p50_ms(model, spec, frames, iterations, warmup)
    onnx_section: dict[str, Any] | None = None
    if onnx is not None:
        onnx_section = _onnx_path(onnx, spec, frames, iterations, warmup, threads)
    resnet = build_model("resnet50").eval()
    xr = torch.rand(1, 3, resnet_size, resnet_size)
    with torch.no_grad():
        resnet_ms = _time(lambda: resnet(xr), resnet_iterations, 3)

    path_stats = percentiles(path)
    resnet_stats = percentiles(resnet_ms)
    result = {
        "path": {
            "model": model_name,
            "parameters": count_parameters(model),
            "input": spec.as_dict(),
            "frame_shape": list(frame_shape),
            **path_stats,
        },
        "stages_p50_ms": stages,
        "resnet50_forward": {
            "input": [3, resnet_size, resnet_size],
            "parameters": count_parameters(resnet),
            **resnet_stats,
        },
        "speedup_p50": resnet_stats["p50_ms"] / path_stats["p50_ms"],
        "goal_p95_ms": 15.0,
        "meets_goal": path_stats["p95_ms"] <= 15.0,
        "machine": machine(),
    }
    if onnx_section is not None:
        result["onnx_path"] = onnx_section
        result["onnx_vs_torch_p95"] = onnx_section["p95_ms"] / path_stats["p95_ms"]
    if out is not None:
        update_metrics(out, "latency", result)
        plot_latency(
            {f"{model_name} whole path": path, f"ResNet-50 forward {resnet_size}²": resnet_ms},
            out / "latency.png",
        )
    return result


def _onnx_path(
    onnx: Path,
    spec: InputSpec,
    frames: npt.NDArray[np.uint8],
    iterations: int,
    warmup: int,
    threads: int,
) -> dict[str, Any]:
    """The whole path with onnxruntime instead of torch, and its model stage alone."""
    import onnxruntime

    from walkit_data.decoder.export import OnnxClassifier

    classifier = OnnxClassifier(onnx, threads=threads)
    if classifier.spec != spec:
        raise DecoderError(
            f"the ONNX model's input {classifier.spec} is not the checkpoint's {spec}", path=onnx
        )
    samples = _path_ms(OnlineDecoder(classifier, spec), frames, iterations, warmup)
    x = np.random.default_rng(1).random((1, 3, spec.size, spec.size), dtype=np.float32)
    model_ms = _time(lambda: classifier.logits(x), iterations, warmup)
    return {
        "engine": "onnxruntime",
        "onnxruntime": onnxruntime.__version__,
        "model": str(onnx),
        **percentiles(samples),
        "model_stage_p50_ms": float(np.median(model_ms)),
    }


def _path_ms(
    decoder: OnlineDecoder, frames: npt.NDArray[np.uint8], iterations: int, warmup: int
) -> npt.NDArray[np.float64]:
    """The whole path's time of `iterations` predictions, after `warmup` untimed ones."""
    clock = {"frame": 0}

    def next_prediction_ms() -> float:
        # Feed camera frames until one gives a prediction; time that call only (the skipped
        # frames of the stride and the window's first frames cost nothing on the walker).
        while True:
            i = clock["frame"]
            clock["frame"] += 1
            t_s = i / 30.0
            if not decoder.due(t_s):
                continue
            start = time.perf_counter()
            step = decoder.push(frames[i % len(frames)], t_s)
            elapsed = (time.perf_counter() - start) * 1e3
            if step is not None:
                return elapsed

    for _ in range(warmup):
        next_prediction_ms()
    return np.array([next_prediction_ms() for _ in range(iterations)])


def _stages_p50_ms(
    model: torch.nn.Module,
    spec: InputSpec,
    frames: npt.NDArray[np.uint8],
    iterations: int,
    warmup: int,
) -> dict[str, float]:
    """The median time of each stage of the path, one by one, for the breakdown."""
    add = RunningAdd(spec.window)
    for f in frames[: spec.window]:
        add.push(f)
    state = {"sum": add.push(frames[0])}
    stage_add = _time(lambda: state.update(sum=add.push(frames[1])), iterations, warmup)
    image = state["sum"]
    assert image is not None
    stage_pre = _time(lambda: quantise(finish_input(image, spec)), iterations, warmup)
    x = torch.from_numpy(quantise(finish_input(image, spec))[np.newaxis]).float().div_(255.0)
    with torch.no_grad():
        stage_model = _time(lambda: model(x), iterations, warmup)
    post = PostProcessor()
    stage_post = _time(lambda: post.update(1, 0.0), iterations, warmup)
    return {
        "add_update": float(np.median(stage_add)),
        "crop_resize_normalise": float(np.median(stage_pre)),
        "model": float(np.median(stage_model)),
        "postprocess": float(np.median(stage_post)),
    }
