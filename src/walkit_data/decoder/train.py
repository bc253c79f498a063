"""Training on the train split: seeded, augmented, early-stopped on val macro-F1, resumable.

Every epoch ends with a checkpoint (model, optimiser, scheduler, counters, history) written
atomically, and each epoch's shuffling, augmentation and dropout are seeded from (seed, epoch), so
an interrupted training resumed from its last checkpoint follows the same path as an
uninterrupted one.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as F  # noqa: N812

from walkit_data.decoder.augment import Augmentation, augment, augment_with_guides
from walkit_data.decoder.data import (
    DatasetFiles,
    InputSpec,
    WindowIndex,
    content_region,
    load_inputs,
    load_masks,
    read_frames,
    read_rgb,
    read_transitions,
    window_index,
)
from walkit_data.decoder.errors import DecoderError
from walkit_data.decoder.focus import FOCUS_NAMES, logits_and_cam, soft_dice_loss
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
    "focus",
    "focus_weight",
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
        focus: "none" (default) or "cam": add a mask-guided term to the loss, one minus the
            soft Mean Dice of the labelled class's activation map against the window's human
            mask (decoder/focus.py); windows without valid masks get none.
        focus_weight: the weight of that term beside the cross-entropy.
        channels_last: train in torch's channels-last memory format (NHWC), about a fifth
            faster per forward and backward on a CPU; the results differ from the default's in
            the last bits of the floats, so it is off by default (the demo's figures stay).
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
    focus: str = "none"
    focus_weight: float = 1.0
    channels_last: bool = False

    def __post_init__(self) -> None:
        if self.focus not in FOCUS_NAMES:
            raise DecoderError(f"focus must be one of {', '.join(FOCUS_NAMES)}, got {self.focus!r}")
        if not self.focus_weight >= 0:
            raise DecoderError(f"focus_weight must be 0 or more, got {self.focus_weight}")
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
        if self.focus == "none":
            # Left out at their defaults so a plain training's checkpoints and metrics.json stay
            # as they were before the option existed (_ADDED_LATER reads them back).
            del data["focus"], data["focus_weight"]
        if not self.channels_last:
            del data["channels_last"]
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
_ADDED_LATER: Final[dict[str, Any]] = {"transitions": False, "focus": "none", "focus_weight": 1.0}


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


@dataclass
class _Data:
    """The inputs and labels a training uses: balanced windows, then transition windows."""

    x_train: npt.NDArray[np.uint8]
    y_train: torch.Tensor
    x_val: npt.NDArray[np.uint8]
    y_val: npt.NDArray[np.int64]
    n_balanced_val: int  # the first val windows are the balanced ones
    transition_windows: dict[str, int]
    # With a focus objective: per train window, the human mask and the content region
    # (N×2×S×S float) and whether its masks are valid (N bool).
    guides: torch.Tensor | None = None
    guide_valid: torch.Tensor | None = None


@dataclass
class _Counters:
    """Where a training stands; saved in last.pt so a resumed run follows the same path."""

    epoch: int = 0
    best_f1: float = -1.0
    best_epoch: int = 0
    since_best: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)
    train_seconds: float = 0.0

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> _Counters:
        return cls(
            int(state["epoch"]),
            float(state["best_val_f1"]),
            int(state["best_epoch"]),
            int(state["since_best"]),
            list(state["history"]),
            float(state["train_seconds"]),
        )


@dataclass
class _Fit:
    """The model, its optimiser and scheduler, and the counters of one training."""

    model: torch.nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.ReduceLROnPlateau
    counters: _Counters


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
        dataset: the dataset/ folder (docs/contracts.md).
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
    state = None if restart else _checkpoint_to_resume(last_path, options)
    if state is not None and (
        state.get("stop_reason") == "early_stop" or state["epoch"] >= options.max_epochs
    ):
        return _summary(out, state, resumed_from=state["epoch"])
    data = _training_data(dataset, out / "cache", options, verify, show_progress)
    fit = _new_fit(options, state)
    resumed_from = fit.counters.epoch
    stop_reason = _fit_epochs(fit, data, options, out, show_progress)
    if not last_path.is_file():
        raise DecoderError("max_minutes ended the training before its first epoch", path=out)
    final = load_checkpoint(last_path)
    if stop_reason == "max_minutes":
        final["stop_reason"] = "max_minutes"
    summary = _summary(out, final, resumed_from=resumed_from)
    _report(
        out,
        summary,
        options,
        fit.model,
        len(data.x_train),
        len(data.x_val),
        data.transition_windows,
    )
    return summary


def _checkpoint_to_resume(last_path: Path, options: TrainOptions) -> dict[str, Any] | None:
    """last.pt when there is one, refused when it was trained with other options."""
    if not last_path.is_file():
        return None
    state = load_checkpoint(last_path)
    if _identity(state["options"]) != _identity(options.as_dict()):
        raise DecoderError(
            "the checkpoint was trained with other options; pass --restart (or restart=True) "
            "to start again, or use another --out",
            path=last_path,
        )
    return state


def _training_data(
    dataset: Path, cache: Path, options: TrainOptions, verify: bool, show_progress: bool
) -> _Data:
    """The train and val inputs (with the transition windows when asked), read once."""
    files = DatasetFiles(dataset, verify=verify, cache_dir=cache)
    index = window_index(read_frames(dataset, files), options.input.window)
    train_idx, val_idx = index.split("train"), index.split("val")
    if len(train_idx.rows) == 0 or len(val_idx.rows) == 0:
        raise DecoderError(
            f"training needs train and val windows, found {len(train_idx.rows)} and "
            f"{len(val_idx.rows)}",
            path=dataset,
        )

    def inputs(windows: WindowIndex, description: str) -> npt.NDArray[np.uint8]:
        return load_inputs(
            dataset,
            windows,
            options.input,
            cache_dir=cache,
            files=files,
            description=description,
            show_progress=show_progress,
        )

    x_train, x_val = inputs(train_idx, "train inputs"), inputs(val_idx, "val inputs")
    y_train, y_val = train_idx.labels, val_idx.labels
    n_balanced_val = len(y_val)
    transition_windows = {"train": 0, "val": 0}
    guided = [train_idx]  # the train windows, in the order of x_train
    if options.transitions:
        every_span = window_index(read_transitions(dataset, files=files), options.input.window)
        extra = {}
        for split in ("train", "val"):
            spans = every_span.split(split)
            extra[split] = (inputs(spans, f"{split} transition inputs"), spans.labels)
            transition_windows[split] = len(spans.labels)
            if split == "train":
                guided.append(spans)
        x_train = np.concatenate([x_train, extra["train"][0]])
        y_train = np.concatenate([y_train, extra["train"][1]])
        x_val = np.concatenate([x_val, extra["val"][0]])
        y_val = np.concatenate([y_val, extra["val"][1]])
    data = _Data(
        x_train,
        torch.from_numpy(y_train.copy()),
        x_val,
        y_val,
        n_balanced_val,
        transition_windows,
    )
    if options.focus != "none":
        data.guides, data.guide_valid = _guides(dataset, files, guided, options, show_progress)
    return data


def _guides(
    dataset: Path,
    files: DatasetFiles,
    parts: list[WindowIndex],
    options: TrainOptions,
    show_progress: bool,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The human mask and content region of every train window, at the input geometry."""
    masks, valid = [], []
    content: npt.NDArray[np.bool_] | None = None
    for part in parts:
        if len(part.rows) == 0:
            continue
        m, v = load_masks(dataset, part, options.input, files=files, show_progress=show_progress)
        masks.append(m)
        valid.append(v)
        if content is None:
            first = part.frames.iloc[int(part.rows[0, 0])]
            shape = read_rgb(dataset / str(first["rgb_path"])).shape[:2]
            content = content_region((int(shape[0]), int(shape[1])), options.input)
    assert content is not None  # train windows exist (checked above)
    all_masks = torch.from_numpy(np.concatenate(masks)).float()
    region = torch.from_numpy(content).float().expand_as(all_masks)
    guides = torch.stack([all_masks, region], dim=1).contiguous()
    return guides, torch.from_numpy(np.concatenate(valid))


def _new_fit(options: TrainOptions, state: dict[str, Any] | None) -> _Fit:
    """A fresh model, optimiser and scheduler, restored from a checkpoint when resuming."""
    model = build_model(options.model, width=options.width)
    if options.channels_last:
        # In place; torch's stubs lack the keyword of this overload.
        model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    optimizer = _make_optimizer(model, options)
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
        optimizer,
        mode="max",
        factor=options.lr_factor,
        patience=options.lr_patience,
        min_lr=options.min_lr,
    )
    if state is None:
        return _Fit(model, optimizer, scheduler, _Counters())
    model.load_state_dict(state["model_state"])
    optimizer.load_state_dict(state["optimizer_state"])
    scheduler.load_state_dict(state["scheduler_state"])
    return _Fit(model, optimizer, scheduler, _Counters.from_state(state))


def _fit_epochs(
    fit: _Fit, data: _Data, options: TrainOptions, out: Path, show_progress: bool
) -> str:
    """Train epoch after epoch, checkpointing each; returns why the loop stopped."""
    counters = fit.counters
    aug = (
        Augmentation(channel_shuffle_p=0.8, saturation=(0.3, 1.3))
        if options.colour_jitter
        else Augmentation()
    )
    run_start = time.monotonic()
    stop_reason = "max_epochs"
    n_batches = math.ceil(len(data.x_train) / options.batch_size)
    with progress_bar(disable=not show_progress) as progress:
        task = progress.add_task(
            "training", total=(options.max_epochs - counters.epoch) * n_batches
        )

        def advance(loss: float) -> None:
            progress.update(
                task,
                advance=1,
                description=f"epoch {counters.epoch + 1}/{options.max_epochs} loss {loss:.3f}"
                f" best val F1 {max(counters.best_f1, 0):.3f}",
            )

        while counters.epoch < options.max_epochs:
            elapsed = time.monotonic() - run_start
            last_epoch_s = counters.history[-1]["seconds"] if counters.history else 0.0
            if (
                options.max_minutes is not None
                and elapsed + last_epoch_s > options.max_minutes * 60
            ):
                stop_reason = "max_minutes"
                break
            epoch_start = time.monotonic()
            loss, train_m = _train_epoch(fit, data, options, aug, n_batches, advance)
            done = _end_epoch(fit, data, options, out, loss, train_m, epoch_start)
            stop_reason = "early_stop" if done else "max_epochs"
            if done:
                break
    return stop_reason


def _train_epoch(
    fit: _Fit,
    data: _Data,
    options: TrainOptions,
    aug: Augmentation,
    n_batches: int,
    advance: Callable[[float], None],
) -> tuple[float, dict[str, Any]]:
    """One pass over the shuffled train inputs, seeded from (seed, epoch); mean loss, metrics."""
    epoch_seed = options.seed * 100_003 + fit.counters.epoch
    torch.manual_seed(epoch_seed)
    gen = torch.Generator().manual_seed(epoch_seed)
    order = torch.randperm(len(data.x_train), generator=gen)
    fit.model.train()
    loss_sum, seen = 0.0, 0
    preds: list[torch.Tensor] = []
    targets: list[torch.Tensor] = []
    for b in range(n_batches):
        idx = order[b * options.batch_size : (b + 1) * options.batch_size]
        x = as_batch(data.x_train[idx.numpy()])
        y = data.y_train[idx]
        if data.guides is not None and data.guide_valid is not None:
            guides = data.guides[idx]
            if options.augment:
                x, guides = augment_with_guides(x, guides, aug, gen)
            x = _memory_format(x, options)
            logits, cam = logits_and_cam(fit.model, x, y)  # type: ignore[arg-type]
            focus_loss = soft_dice_loss(cam, guides[:, 0], guides[:, 1], data.guide_valid[idx])
            loss = F.cross_entropy(logits, y) + options.focus_weight * focus_loss
        else:
            if options.augment:
                x = augment(x, aug, gen)
            logits = fit.model(_memory_format(x, options))
            loss = F.cross_entropy(logits, y)
        fit.optimizer.zero_grad(set_to_none=True)
        loss.backward()  # type: ignore[no-untyped-call]
        fit.optimizer.step()
        loss_sum += float(loss.detach()) * len(idx)
        seen += len(idx)
        preds.append(logits.detach().argmax(dim=1))
        targets.append(y)
        advance(loss_sum / seen)
    train_m = offline_metrics(torch.cat(targets).numpy(), torch.cat(preds).numpy())
    return loss_sum / max(seen, 1), train_m


def _memory_format(x: torch.Tensor, options: TrainOptions) -> torch.Tensor:
    return x.contiguous(memory_format=torch.channels_last) if options.channels_last else x


def _end_epoch(
    fit: _Fit,
    data: _Data,
    options: TrainOptions,
    out: Path,
    train_loss: float,
    train_m: dict[str, Any],
    epoch_start: float,
) -> bool:
    """Validate, step the scheduler, record the epoch and checkpoint; True when early stopping."""
    counters = fit.counters
    probs = predict(fit.model, data.x_val)
    val_loss = float(
        F.nll_loss(
            torch.log(torch.from_numpy(probs).clamp_min(1e-8)),
            torch.from_numpy(data.y_val.copy()),
        )
    )
    val = offline_metrics(data.y_val, probs.argmax(axis=1))
    n = data.n_balanced_val
    val_balanced = offline_metrics(data.y_val[:n], probs[:n].argmax(axis=1))
    fit.scheduler.step(val["f1"])
    counters.epoch += 1
    seconds = time.monotonic() - epoch_start
    counters.train_seconds += seconds
    counters.history.append(
        {
            "epoch": counters.epoch,
            "train_loss": train_loss,
            "train_f1": train_m["f1"],
            "val_loss": val_loss,
            "val_f1": val["f1"],
            "val_accuracy": val["accuracy"],
            "val_balanced_f1": val_balanced["f1"],
            "lr": float(fit.optimizer.param_groups[0]["lr"]),
            "seconds": seconds,
        }
    )
    if val["f1"] > counters.best_f1:
        counters.best_f1, counters.best_epoch, counters.since_best = (
            float(val["f1"]),
            counters.epoch,
            0,
        )
        save_checkpoint(
            out / CHECKPOINT_DIR / BEST_FILE,
            {
                "model_state": fit.model.state_dict(),
                "options": options.as_dict(),
                "epoch": counters.epoch,
                "val_f1": counters.best_f1,
            },
        )
    else:
        counters.since_best += 1
    done = counters.since_best >= options.patience
    ended = done or counters.epoch >= options.max_epochs
    save_checkpoint(
        out / CHECKPOINT_DIR / LAST_FILE,
        {
            "model_state": fit.model.state_dict(),
            "optimizer_state": fit.optimizer.state_dict(),
            "scheduler_state": fit.scheduler.state_dict(),
            "options": options.as_dict(),
            "epoch": counters.epoch,
            "best_val_f1": counters.best_f1,
            "best_epoch": counters.best_epoch,
            "since_best": counters.since_best,
            "history": counters.history,
            "train_seconds": counters.train_seconds,
            "stop_reason": ("early_stop" if done else "max_epochs") if ended else "",
        },
    )
    return done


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
