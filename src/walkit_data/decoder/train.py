"""Training on the train split: seeded, augmented, early-stopped on val macro-F1, resumable.

Every epoch ends with a checkpoint (model, optimiser, scheduler, counters, history) written
atomically, and each epoch's shuffling, augmentation and dropout are seeded from (seed, epoch), so
an interrupted training resumed from its last checkpoint follows the same path as an
uninterrupted one.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Final

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from walkit_data.decoder.augment import Augmentation, augment
from walkit_data.decoder.data import (
    DatasetFiles,
    InputSpec,
    load_inputs,
    read_frames,
    read_transitions,
    window_index,
)
from walkit_data.decoder.errors import DecoderError
from walkit_data.decoder.metrics import offline_metrics
from walkit_data.decoder.models import MODEL_NAMES, build_model, count_parameters
from walkit_data.decoder.plots import plot_training
from walkit_data.decoder.results import update_metrics
from walkit_data.decoder.runtime import (
    BEST_FILE,
    CHECKPOINT_DIR,
    LAST_FILE,
    as_batch,
    configure,
    load_checkpoint,
    machine,
    predict,
    save_checkpoint,
)
from walkit_data.parallel import progress_bar

# Options that define the training path; a resume must match them. Limits (epochs, minutes,
# patience, threads) may change between runs.
_IDENTITY = (
    "model",
    "width",
    "input",
    "batch_size",
    "lr",
    "optimizer",
    "weight_decay",
    "augment",
    "colour_jitter",
    "seed",
    "lr_factor",
    "lr_patience",
    "transitions",
    "min_lr",
)


@dataclass(frozen=True)
class TrainOptions:
    """How to train.

    Args:
        model: "fast" (default) or "resnet50".
        width: channels of the fast model's first full stage.
        input: the input recipe (cropped ADD at 64×64 by default).
        max_epochs: stop after this many epochs in total.
        max_minutes: stop this run once it has trained this long (checked between epochs).
        batch_size: inputs per step.
        lr: initial learning rate.
        optimizer: "adamw" (default, from scratch) or "sgd" (Nesterov, momentum 0.9, the study's).
        weight_decay: L2 / decoupled weight decay.
        patience: early stopping after this many epochs without a better validation macro-F1.
        lr_factor: ReduceLROnPlateau factor (on validation macro-F1).
        lr_patience: epochs without improvement before the learning rate is reduced.
        min_lr: the learning rate's floor.
        augment: apply the training augmentation.
        colour_jitter: add random channel order and saturation to the augmentation (subjects'
            clothes differ in colour).
        seed: seeds torch, shuffling and augmentation.
        threads: torch CPU threads.
        transitions: also train (and select) on the windows of dataset/transitions/, labelled
            by their last frame, where the dataset has them: the balanced set keeps away from
            class boundaries, so without them the model never learns where a transition is.
    """

    model: str = "fast"
    width: int = 32
    input: InputSpec = field(default_factory=InputSpec)
    max_epochs: int = 60
    max_minutes: float | None = None
    batch_size: int = 64
    lr: float = 2e-3
    optimizer: str = "adamw"
    weight_decay: float = 1e-4
    patience: int = 12
    lr_factor: float = 0.5
    lr_patience: int = 4
    min_lr: float = 1e-5
    augment: bool = True
    colour_jitter: bool = True
    seed: int = 0
    threads: int = 2
    transitions: bool = True

    def __post_init__(self) -> None:
        if self.model not in MODEL_NAMES:
            raise DecoderError(f"unknown model {self.model!r}; choose {', '.join(MODEL_NAMES)}")
        if self.optimizer not in ("adamw", "sgd"):
            raise DecoderError(f"optimizer must be 'adamw' or 'sgd', got {self.optimizer!r}")
        if self.max_epochs < 1 or self.batch_size < 1 or self.lr <= 0:
            raise DecoderError("max_epochs and batch_size must be positive, lr above 0")

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        data = asdict(self)
        data["input"] = self.input.as_dict()
        return data


@dataclass
class TrainSummary:
    """What a training run left behind."""

    out: Path
    epochs: int
    best_epoch: int
    best_val_f1: float
    stop_reason: str
    train_seconds: float
    history: list[dict[str, Any]]
    resumed_from: int = 0

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        data = asdict(self)
        data["out"] = str(self.out)
        return data


# Options added later, with the value a checkpoint written before them was trained with.
_ADDED_LATER: Final[dict[str, Any]] = {"transitions": False}


def _identity(options: dict[str, Any]) -> dict[str, Any]:
    return {key: options.get(key, _ADDED_LATER.get(key)) for key in _IDENTITY}


def _make_optimizer(model: torch.nn.Module, options: TrainOptions) -> torch.optim.Optimizer:
    if options.optimizer == "sgd":
        return torch.optim.SGD(
            model.parameters(),
            lr=options.lr,
            momentum=0.9,
            nesterov=True,
            weight_decay=options.weight_decay,
        )
    return torch.optim.AdamW(model.parameters(), lr=options.lr, weight_decay=options.weight_decay)


def train(
    dataset: Path,
    out: Path,
    options: TrainOptions | None = None,
    *,
    restart: bool = False,
    verify: bool = True,
    show_progress: bool = True,
) -> TrainSummary:
    """Train a decoder on dataset/'s train split, selecting on the validation split.

    Writes out/checkpoints/best.pt (best validation macro-F1) and last.pt (to resume), the
    "training" section of out/metrics.json and out/training.png. A rerun continues from last.pt;
    once early stopping has ended a training, a rerun returns at once.

    Args:
        dataset: the dataset/ folder (DESIGN.md 3.3).
        out: the results folder.
        options: how to train (defaults: fast model, cropped ADD, 64×64).
        restart: ignore an existing checkpoint and start again.
        verify: check every file read against the dataset's manifest.json first and refuse a
            changed dataset (False: `--no-verify`).
        show_progress: draw progress bars.

    Returns:
        The summary of the whole training (all runs together).

    Raises:
        DecoderError: the dataset has no train or validation windows, a file is bad or differs
            from the manifest, or the checkpoint in `out` was made with different options (use
            `restart`).
    """
    options = options or TrainOptions()
    configure(options.threads, options.seed)
    last_path = out / CHECKPOINT_DIR / LAST_FILE
    best_path = out / CHECKPOINT_DIR / BEST_FILE
    state: dict[str, Any] | None = None
    if last_path.is_file() and not restart:
        state = load_checkpoint(last_path)
        if _identity(state["options"]) != _identity(options.as_dict()):
            raise DecoderError(
                "the checkpoint was trained with other options; pass --restart (or restart=True) "
                "to start again, or use another --out",
                path=last_path,
            )
        if state.get("stop_reason") == "early_stop" or state["epoch"] >= options.max_epochs:
            return _summary(out, state, resumed_from=state["epoch"])

    cache = out / "cache"
    files = DatasetFiles(dataset, verify=verify, cache_dir=cache)
    frames = read_frames(dataset, files)
    index = window_index(frames, options.input.window)
    train_idx, val_idx = index.split("train"), index.split("val")
    if len(train_idx.rows) == 0 or len(val_idx.rows) == 0:
        raise DecoderError(
            f"training needs train and val windows, found {len(train_idx.rows)} and "
            f"{len(val_idx.rows)}",
            path=dataset,
        )
    x_train = load_inputs(
        dataset,
        train_idx,
        options.input,
        cache_dir=cache,
        files=files,
        description="train inputs",
        show_progress=show_progress,
    )
    x_val = load_inputs(
        dataset,
        val_idx,
        options.input,
        cache_dir=cache,
        files=files,
        description="val inputs",
        show_progress=show_progress,
    )
    y_train_np, y_val = train_idx.labels, val_idx.labels
    n_balanced_val = len(y_val)
    transition_windows = {"train": 0, "val": 0}
    if options.transitions:
        extra = {}
        every_span = window_index(read_transitions(dataset, files=files), options.input.window)
        for split in ("train", "val"):
            spans = every_span.split(split)
            extra[split] = (
                load_inputs(
                    dataset,
                    spans,
                    options.input,
                    cache_dir=cache,
                    files=files,
                    description=f"{split} transition inputs",
                    show_progress=show_progress,
                ),
                spans.labels,
            )
            transition_windows[split] = len(spans.labels)
        x_train = np.concatenate([x_train, extra["train"][0]])
        y_train_np = np.concatenate([y_train_np, extra["train"][1]])
        x_val = np.concatenate([x_val, extra["val"][0]])
        y_val = np.concatenate([y_val, extra["val"][1]])
    y_train = torch.from_numpy(y_train_np.copy())

    model = build_model(options.model, width=options.width)
    optimizer = _make_optimizer(model, options)
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
        optimizer,
        mode="max",
        factor=options.lr_factor,
        patience=options.lr_patience,
        min_lr=options.min_lr,
    )
    epoch, best_f1, best_epoch, since_best = 0, -1.0, 0, 0
    history: list[dict[str, Any]] = []
    train_seconds = 0.0
    if state is not None:
        model.load_state_dict(state["model_state"])
        optimizer.load_state_dict(state["optimizer_state"])
        scheduler.load_state_dict(state["scheduler_state"])
        epoch, best_f1 = int(state["epoch"]), float(state["best_val_f1"])
        best_epoch, since_best = int(state["best_epoch"]), int(state["since_best"])
        history, train_seconds = list(state["history"]), float(state["train_seconds"])
    resumed_from = epoch
    aug = (
        Augmentation(channel_shuffle_p=0.8, saturation=(0.3, 1.3))
        if options.colour_jitter
        else Augmentation()
    )
    run_start = time.monotonic()
    stop_reason = "max_epochs"
    n_batches = math.ceil(len(x_train) / options.batch_size)
    with progress_bar(disable=not show_progress) as progress:
        task = progress.add_task("training", total=(options.max_epochs - epoch) * n_batches)
        while epoch < options.max_epochs:
            elapsed = time.monotonic() - run_start
            last_epoch_s = history[-1]["seconds"] if history else 0.0
            if (
                options.max_minutes is not None
                and elapsed + last_epoch_s > options.max_minutes * 60
            ):
                stop_reason = "max_minutes"
                break
            epoch_start = time.monotonic()
            epoch_seed = options.seed * 100_003 + epoch
            torch.manual_seed(epoch_seed)
            gen = torch.Generator().manual_seed(epoch_seed)
            order = torch.randperm(len(x_train), generator=gen)
            model.train()
            loss_sum, seen = 0.0, 0
            preds: list[torch.Tensor] = []
            targets: list[torch.Tensor] = []
            for b in range(n_batches):
                idx = order[b * options.batch_size : (b + 1) * options.batch_size]
                x = as_batch(x_train[idx.numpy()])
                if options.augment:
                    x = augment(x, aug, gen)
                y = y_train[idx]
                logits = model(x)
                loss = F.cross_entropy(logits, y)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()  # type: ignore[no-untyped-call]
                optimizer.step()
                loss_sum += float(loss.detach()) * len(idx)
                seen += len(idx)
                preds.append(logits.detach().argmax(dim=1))
                targets.append(y)
                progress.update(
                    task,
                    advance=1,
                    description=f"epoch {epoch + 1}/{options.max_epochs} loss {loss_sum / seen:.3f}"
                    f" best val F1 {max(best_f1, 0):.3f}",
                )
            probs = predict(model, x_val)
            val_loss = float(
                F.nll_loss(
                    torch.log(torch.from_numpy(probs).clamp_min(1e-8)),
                    torch.from_numpy(y_val.copy()),
                )
            )
            val = offline_metrics(y_val, probs.argmax(axis=1))
            val_balanced = offline_metrics(
                y_val[:n_balanced_val], probs[:n_balanced_val].argmax(axis=1)
            )
            train_m = offline_metrics(torch.cat(targets).numpy(), torch.cat(preds).numpy())
            scheduler.step(val["f1"])
            epoch += 1
            seconds = time.monotonic() - epoch_start
            train_seconds += seconds
            history.append(
                {
                    "epoch": epoch,
                    "train_loss": loss_sum / max(seen, 1),
                    "train_f1": train_m["f1"],
                    "val_loss": val_loss,
                    "val_f1": val["f1"],
                    "val_accuracy": val["accuracy"],
                    "val_balanced_f1": val_balanced["f1"],
                    "lr": float(optimizer.param_groups[0]["lr"]),
                    "seconds": seconds,
                }
            )
            if val["f1"] > best_f1:
                best_f1, best_epoch, since_best = float(val["f1"]), epoch, 0
                save_checkpoint(
                    best_path,
                    {
                        "model_state": model.state_dict(),
                        "options": options.as_dict(),
                        "epoch": epoch,
                        "val_f1": best_f1,
                    },
                )
            else:
                since_best += 1
            done = since_best >= options.patience
            stop_reason = "early_stop" if done else "max_epochs"
            save_checkpoint(
                last_path,
                {
                    "model_state": model.state_dict(),
                    "optimizer_state": optimizer.state_dict(),
                    "scheduler_state": scheduler.state_dict(),
                    "options": options.as_dict(),
                    "epoch": epoch,
                    "best_val_f1": best_f1,
                    "best_epoch": best_epoch,
                    "since_best": since_best,
                    "history": history,
                    "train_seconds": train_seconds,
                    "stop_reason": stop_reason if (done or epoch >= options.max_epochs) else "",
                },
            )
            if done:
                break
    if not last_path.is_file():
        raise DecoderError("max_minutes ended the training before its first epoch", path=out)
    final = load_checkpoint(last_path)
    if stop_reason == "max_minutes":
        final["stop_reason"] = "max_minutes"
    summary = _summary(out, final, resumed_from=resumed_from)
    _report(out, summary, options, model, len(x_train), len(x_val), transition_windows)
    return summary


def _summary(out: Path, state: dict[str, Any], *, resumed_from: int) -> TrainSummary:
    return TrainSummary(
        out=out,
        epochs=int(state["epoch"]),
        best_epoch=int(state["best_epoch"]),
        best_val_f1=float(state["best_val_f1"]),
        stop_reason=str(state.get("stop_reason") or "interrupted"),
        train_seconds=float(state["train_seconds"]),
        history=list(state["history"]),
        resumed_from=resumed_from,
    )


def _report(
    out: Path,
    summary: TrainSummary,
    options: TrainOptions,
    model: torch.nn.Module,
    n_train: int,
    n_val: int,
    transition_windows: dict[str, int],
) -> None:
    payload = {
        "options": options.as_dict(),
        "parameters": count_parameters(model),
        "train_windows": n_train,
        "val_windows": n_val,
        "transition_windows": transition_windows,
        "validation": "macro-F1 over the balanced val windows and the val transition windows "
        "(val_balanced_f1: the balanced ones alone)",
        "epochs": summary.epochs,
        "best_epoch": summary.best_epoch,
        "best_val_f1": summary.best_val_f1,
        "stop_reason": summary.stop_reason,
        "train_seconds": summary.train_seconds,
        "machine": machine(),
        "history": summary.history,
        "checkpoint": str(Path(CHECKPOINT_DIR) / BEST_FILE),
    }
    update_metrics(out, "training", payload)
    if summary.history:
        plot_training(summary.history, out / "training.png")


def with_input(options: TrainOptions, **changes: Any) -> TrainOptions:
    """A copy of `options` with fields of its input recipe changed (kind, crop, size)."""
    return replace(options, input=replace(options.input, **changes))
