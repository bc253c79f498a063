"""Online decoding of the untrimmed test trials, as on the walker: a 30 Hz stream, stride 2.

Every second camera frame (chosen by time, so dropped frames do not shift the rhythm) enters a
`RunningAdd` (one add, one subtract), the window's input is cropped, resized and scaled, the model
predicts, and the post-processor decides the class: one prediction every 66.7 ms.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
import torch

from walkit_data.atomic import write_parquet
from walkit_data.contracts import CAMERA_RATE_HZ, CLASS_NAMES, NS_PER_S
from walkit_data.dataset.inputs import RunningAdd, dif_input
from walkit_data.decoder.data import (
    DatasetFiles,
    InputSpec,
    UntrimmedTrial,
    finish_input,
    quantise,
    read_rgb,
    speeds_from_index,
    untrimmed_trials,
)
from walkit_data.decoder.errors import DecoderError
from walkit_data.decoder.export import OnnxClassifier
from walkit_data.decoder.metrics import ONLINE_NOTES, online_metrics, transition_delays
from walkit_data.decoder.models import AttentionClassifier
from walkit_data.decoder.plots import plot_online
from walkit_data.decoder.postprocess import (
    CONFIRM_STEPS,
    INTERRUPTING,
    MIN_ACTION_S,
    PostProcessor,
)
from walkit_data.decoder.results import update_metrics
from walkit_data.decoder.runtime import BEST_FILE, CHECKPOINT_DIR, configure, model_from_checkpoint
from walkit_data.errors import WalkitError
from walkit_data.parallel import progress_bar

STEP_DELAY_LIMIT_S = 0.64  # one healthy step at 1 m/s: the delay goal of the reference study


@dataclass(frozen=True)
class Step:
    """One online prediction."""

    t_s: float
    raw: int
    post: int
    probabilities: npt.NDArray[np.float32]


class OnlineDecoder:
    """The per-frame online path: stride by time, running ADD/DIF, preprocessing, model, filter.

    Args:
        model: a trained decoder (put in eval mode), or its ONNX export run by onnxruntime.
        spec: its input recipe.
        stride: use every `stride`-th camera frame (2: 15 Hz windows from a 30 Hz stream).
        camera_hz: the stream's nominal rate.
        min_action_s: the post-processor's minimum action duration.
        confirm_steps: the post-processor's confirmation (consecutive raw predictions).
        interrupting: classes that may cut the post-processor's minimum action short.
    """

    def __init__(
        self,
        model: AttentionClassifier | OnnxClassifier,
        spec: InputSpec,
        *,
        stride: int = 2,
        camera_hz: float = CAMERA_RATE_HZ,
        min_action_s: float = MIN_ACTION_S,
        confirm_steps: int = CONFIRM_STEPS,
        interrupting: Iterable[int] = INTERRUPTING,
    ) -> None:
        if stride < 1:
            raise DecoderError(f"stride must be at least 1, got {stride}")
        self.model = model if isinstance(model, OnnxClassifier) else model.eval()
        self.spec = spec
        self.stride = stride
        # A frame is due once a stride period has passed, with half a camera period of slack for
        # stamp jitter.
        self._period_s = (stride - 0.5) / camera_hz
        self.filter = PostProcessor(
            min_action_s, confirm_steps=confirm_steps, interrupting=interrupting
        )
        self._add = RunningAdd(spec.window)
        self._frames: deque[npt.NDArray[np.uint8]] = deque(maxlen=spec.window)
        self._last_t: float | None = None

    def __repr__(self) -> str:
        return f"OnlineDecoder(spec={self.spec}, stride={self.stride}, filter={self.filter})"

    def reset(self) -> None:
        """Start a new trial."""
        self.filter.reset()
        self._add.reset()
        self._frames.clear()
        self._last_t = None

    def due(self, t_s: float) -> bool:
        """Whether the frame at `t_s` enters the window (stride by time)."""
        return self._last_t is None or t_s - self._last_t >= self._period_s

    @torch.no_grad()
    def push(self, frame: npt.NDArray[np.uint8], t_s: float) -> Step | None:
        """Feed the newest camera frame.

        Args:
            frame: H×W×3 uint8 RGB.
            t_s: its time in seconds.

        Returns:
            A prediction when this frame is due and the window is full, else None.
        """
        if not self.due(t_s):
            return None
        self._last_t = t_s
        if self.spec.kind == "add":
            image = self._add.push(frame)
        else:
            self._frames.append(frame)
            full = len(self._frames) == self.spec.window
            image = dif_input(np.stack([self._frames[0], self._frames[-1]])) if full else None
        if image is None:
            return None
        x = torch.from_numpy(quantise(finish_input(image, self.spec))[np.newaxis]).float()
        if isinstance(self.model, OnnxClassifier):
            probs = self.model.probabilities(x.div_(255.0).numpy())[0]
        else:
            probs = torch.softmax(self.model(x.div_(255.0)), dim=1)[0].numpy()
        raw = int(probs.argmax())
        return Step(t_s, raw, self.filter.update(raw, t_s), probs)


def decode_trial(
    decoder: OnlineDecoder, dataset: Path, trial: UntrimmedTrial
) -> dict[str, npt.NDArray[Any]]:
    """Stream one untrimmed trial through the decoder.

    Returns:
        Arrays per prediction: t_s (from the trial's first frame), label, raw, post, and
        probabilities (steps × classes).

    Raises:
        DecoderError: an image of the trial is missing or broken (names the trial).
    """
    decoder.reset()
    frames = trial.frames
    t_ns = frames["t_ns"].to_numpy(dtype=np.int64)
    t_s = (t_ns - t_ns[0]) / NS_PER_S
    labels = frames["label"].to_numpy(dtype=np.int64)
    paths = frames["rgb_path"].to_numpy()
    out: dict[str, list[Any]] = {"t_s": [], "label": [], "raw": [], "post": [], "probs": []}
    for i in range(len(frames)):
        if not decoder.due(float(t_s[i])):
            continue
        try:
            frame = read_rgb(dataset / str(paths[i]))
        except DecoderError as exc:
            raise DecoderError(exc.reason, path=exc.path, trial=trial.name) from exc
        step = decoder.push(frame, float(t_s[i]))
        if step is None:
            continue
        out["t_s"].append(step.t_s)
        out["label"].append(int(labels[i]))
        out["raw"].append(step.raw)
        out["post"].append(step.post)
        out["probs"].append(step.probabilities)
    return {
        "t_s": np.asarray(out["t_s"], dtype=np.float64),
        "label": np.asarray(out["label"], dtype=np.int64),
        "raw": np.asarray(out["raw"], dtype=np.int64),
        "post": np.asarray(out["post"], dtype=np.int64),
        "probabilities": (
            np.stack(out["probs"]).astype(np.float32)
            if out["probs"]
            else np.zeros((0, len(CLASS_NAMES)), np.float32)
        ),
    }


def _check_trial(files: DatasetFiles, trial: UntrimmedTrial) -> None:
    paths = [rel for rel in trial.frames["rgb_path"] if isinstance(rel, str) and rel]
    try:
        files.check(paths)
    except DecoderError as exc:
        raise DecoderError(exc.reason, path=exc.path, trial=trial.name) from exc


def steps_table(decoded: dict[str, npt.NDArray[Any]]) -> pd.DataFrame:
    """One row per prediction: t_s, label, raw, post and p_<class> (for re-filtering later)."""
    table = pd.DataFrame({key: decoded[key] for key in ("t_s", "label", "raw", "post")})
    for index, name in enumerate(CLASS_NAMES):
        table[f"p_{name}"] = decoded["probabilities"][:, index]
    return table


def score_trial(decoded: dict[str, npt.NDArray[Any]]) -> dict[str, Any]:
    """Online metrics (post-processed and raw) and transition delays of one decoded trial."""
    post = online_metrics(decoded["label"], decoded["post"])
    raw = online_metrics(decoded["label"], decoded["raw"])
    delays = transition_delays(decoded["t_s"], decoded["label"], decoded["post"])
    return {
        "predictions": len(decoded["t_s"]),
        **post.averages(),
        "raw": raw.averages(),
        "delays": delays,
        "_series": post,
    }


def online(
    dataset: Path,
    out: Path,
    *,
    checkpoint: Path | None = None,
    stride: int = 2,
    min_action_s: float = MIN_ACTION_S,
    confirm_steps: int = CONFIRM_STEPS,
    interrupting: Iterable[int] = INTERRUPTING,
    split: str = "test",
    threads: int = 2,
    max_trials: int | None = None,
    synced: Path | None = None,
    plots: bool = True,
    verify: bool = True,
    show_progress: bool = True,
    onnx: Path | None = None,
) -> dict[str, Any]:
    """Decode every untrimmed test trial online and score it against its labels.

    Writes the "online" section of out/metrics.json (per trial, averaged, delays),
    online/<subject>_<trial>.png and online/<subject>_<trial>.parquet (every step with its class
    probabilities). A trial that fails (e.g. a broken image) is reported with its
    reason and costs only itself.

    Args:
        dataset: the dataset/ folder (its untrimmed/ trials).
        out: the results folder (the checkpoint defaults to out/checkpoints/best.pt).
        checkpoint: another checkpoint.
        stride: camera frames per prediction.
        min_action_s: post-processing minimum action duration.
        confirm_steps: post-processing confirmation (consecutive raw predictions).
        interrupting: classes that may cut the minimum action short.
        split: whose untrimmed trials: "test" (section "online", folder online/) or "val"
            (section "online_val", folder online_val/: for tuning away from the test trials).
        threads: torch CPU threads.
        max_trials: decode only the first trials (a quick look).
        synced: a synced/ folder whose index.parquet overrides each trial's walking speed (for
            the 1 m/s delay goal); default: the speeds the dataset's info.json records.
        plots: write the per-trial plots.
        verify: check every file read against the dataset's manifest.json first (False:
            `--no-verify`); a trial whose images changed fails, naming the file.
        show_progress: draw a progress bar.
        onnx: run this ONNX export (`decoder export`) with onnxruntime instead of the
            checkpoint; its input recipe comes from its metadata.

    Returns:
        The "online" section as written.

    Raises:
        DecoderError: no checkpoint, no untrimmed trial, a changed trial table or meta file,
            info.json without the trials' speeds, or an unreadable synced/index.parquet.
    """
    configure(threads)
    model: AttentionClassifier | OnnxClassifier
    if onnx is not None:
        model = OnnxClassifier(onnx, threads=threads)
        spec = model.spec
    else:
        model, spec, _ = model_from_checkpoint(checkpoint or out / CHECKPOINT_DIR / BEST_FILE)
    files = DatasetFiles(dataset, verify=verify, cache_dir=out / "cache")
    speeds = speeds_from_index(synced) if synced is not None else None
    trials = untrimmed_trials(dataset, speeds, split=split, files=files)[:max_trials]
    decoder = OnlineDecoder(
        model,
        spec,
        stride=stride,
        min_action_s=min_action_s,
        confirm_steps=confirm_steps,
        interrupting=interrupting,
    )
    name = results_name(split)
    per_trial: list[dict[str, Any]] = []
    with progress_bar(disable=not show_progress) as progress:
        task = progress.add_task("online", total=len(trials))
        for trial in trials:
            progress.update(task, description=f"online {trial.name}")
            per_trial.append(_online_trial(decoder, dataset, files, trial, out / name, plots=plots))
            progress.advance(task)
    section = summarise(per_trial)
    section.update(
        {
            "stride": stride,
            "min_action_s": min_action_s,
            "confirm_steps": confirm_steps,
            "interrupting": [CLASS_NAMES[c] for c in sorted(decoder.filter.interrupting)],
            "split": split,
            "notes": ONLINE_NOTES,
        }
    )
    if onnx is not None:
        section["runtime"] = {"engine": "onnxruntime", "model": str(onnx)}
    update_metrics(out, name, section)
    return section


def _online_trial(
    decoder: OnlineDecoder,
    dataset: Path,
    files: DatasetFiles,
    trial: UntrimmedTrial,
    folder: Path,
    *,
    plots: bool,
) -> dict[str, Any]:
    """Decode, score and write one trial; its record holds the error instead when it fails."""
    record: dict[str, Any] = {
        "subject": trial.subject,
        "trial": trial.trial,
        "speed_mps": trial.speed_mps,
    }
    try:
        _check_trial(files, trial)
        decoded = decode_trial(decoder, dataset, trial)
        scored = score_trial(decoded)
    except WalkitError as exc:
        record["error"] = exc.one_line()
        return record
    series = scored.pop("_series")
    record.update(scored)
    write_parquet(folder / f"{trial.subject}_{trial.trial}.parquet", steps_table(decoded))
    if plots and len(decoded["t_s"]):
        speed = f" ({trial.speed_mps:g} m/s)" if trial.speed_mps is not None else ""
        plot_online(
            decoded["t_s"],
            decoded["label"],
            decoded["raw"],
            decoded["post"],
            {"IA": series.ia, "wIA": series.wia, "IP": series.ip, "cIP": series.cip},
            f"{trial.name}{speed}: IA {record['ia']:.3f} IP {record['ip']:.3f}",
            folder / f"{trial.subject}_{trial.trial}.png",
        )
    return record


def results_name(split: str) -> str:
    """The metrics.json section and results folder of a split's online run."""
    return "online" if split == "test" else f"online_{split}"


def summarise(per_trial: list[dict[str, Any]]) -> dict[str, Any]:
    """Averages over trials, every delay, and the delay goal in the 1 m/s trials."""
    ok = [t for t in per_trial if "error" not in t and t.get("predictions")]
    average = {
        key: (float(np.mean([t[key] for t in ok])) if ok else None)
        for key in ("ia", "wia", "ip", "cip")
    }
    delays = [
        {"subject": t["subject"], "trial": t["trial"], "speed_mps": t["speed_mps"], **d}
        for t in ok
        for d in t["delays"]
    ]
    found = [d["delay_s"] for d in delays if d["delay_s"] is not None]
    fast = [d for d in delays if d["speed_mps"] is not None and abs(d["speed_mps"] - 1.0) < 1e-6]
    fast_found = [d["delay_s"] for d in fast if d["delay_s"] is not None]
    return {
        "trials": per_trial,
        "trials_ok": len(ok),
        "trials_failed": len(per_trial) - len(ok),
        "average": average,
        "delays": delays,
        "delay_summary": {
            "transitions": len(delays),
            "missed": len(delays) - len(found),
            "min_s": min(found) if found else None,
            "max_s": max(found) if found else None,
            "median_s": float(np.median(found)) if found else None,
            "speed_1mps": {
                "transitions": len(fast),
                "missed": len(fast) - len(fast_found),
                "max_s": max(fast_found) if fast_found else None,
                "limit_s": STEP_DELAY_LIMIT_S,
                "all_below_limit": bool(fast)
                and len(fast_found) == len(fast)
                and all(d < STEP_DELAY_LIMIT_S for d in fast_found),
            },
        },
    }
