"""Training: a tiny model learns the tiny dataset; resume continues exactly; options are guarded."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch

from walkit_data.decoder.data import load_inputs, read_frames, window_index
from walkit_data.decoder.errors import DecoderError
from walkit_data.decoder.metrics import offline_metrics
from walkit_data.decoder.runtime import model_from_checkpoint, predict
from walkit_data.decoder.train import train

from .conftest import TINY_SPEC, tiny_options


def test_tiny_model_beats_chance_on_unseen_subject(tiny_dataset, trained):
    model, spec, _ = model_from_checkpoint(trained / "checkpoints" / "best.pt")
    test = window_index(read_frames(tiny_dataset.root), 4).split("test")
    probs = predict(model, load_inputs(tiny_dataset.root, test, spec, show_progress=False))
    f1 = offline_metrics(test.labels, probs.argmax(axis=1))["f1"]
    assert f1 > 0.6, f"test macro-F1 {f1:.3f} is not clearly above chance (0.25)"


def test_training_report_and_curves(trained):
    doc = json.loads((trained / "metrics.json").read_text())
    assert doc["schema_version"] == 1
    training = doc["training"]
    assert training["epochs"] == len(training["history"]) == 14
    assert training["best_val_f1"] == max(h["val_f1"] for h in training["history"])
    assert training["history"][-1]["train_loss"] < training["history"][0]["train_loss"]
    assert (trained / "training.png").stat().st_size > 1000


def test_training_adds_the_transition_windows(tiny_dataset, trained, tmp_path):
    from .dataset_factory import TRANSITION_SIDE, TRANSITION_SPANS

    per_trial = len(TRANSITION_SPANS) * (2 * TRANSITION_SIDE - 3)
    balanced = window_index(read_frames(tiny_dataset.root), 4)
    training = json.loads((trained / "metrics.json").read_text())["training"]
    assert training["transition_windows"] == {"train": 2 * per_trial, "val": per_trial}
    assert training["train_windows"] == len(balanced.split("train").rows) + 2 * per_trial
    assert training["val_windows"] == len(balanced.split("val").rows) + per_trial
    assert all(0 <= h["val_balanced_f1"] <= 1 for h in training["history"])
    train(
        tiny_dataset.root,
        tmp_path,
        tiny_options(max_epochs=1, transitions=False),
        show_progress=False,
    )
    alone = json.loads((tmp_path / "metrics.json").read_text())["training"]
    assert alone["transition_windows"] == {"train": 0, "val": 0}
    assert alone["train_windows"] == len(balanced.split("train").rows)


def _weights(out):
    state = torch.load(out / "checkpoints" / "last.pt", weights_only=True)["model_state"]
    return state


def test_resume_continues_from_the_checkpoint(tiny_dataset, tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    opts = tiny_options(max_epochs=3)
    train(tiny_dataset.root, straight, opts, show_progress=False)
    first = train(tiny_dataset.root, split, tiny_options(max_epochs=2), show_progress=False)
    assert first.epochs == 2
    resumed = train(tiny_dataset.root, split, opts, show_progress=False)
    assert resumed.resumed_from == 2 and resumed.epochs == 3
    a, b = _weights(straight), _weights(split)
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=1e-6, msg=key)
    # a finished training is not redone
    again = train(tiny_dataset.root, split, opts, show_progress=False)
    assert again.epochs == 3 and again.history == resumed.history


def test_resume_refuses_other_options(tiny_dataset, tmp_path):
    train(tiny_dataset.root, tmp_path, tiny_options(max_epochs=1), show_progress=False)
    with pytest.raises(DecoderError, match="restart"):
        train(tiny_dataset.root, tmp_path, tiny_options(max_epochs=2, lr=1e-2), show_progress=False)
    summary = train(
        tiny_dataset.root,
        tmp_path,
        tiny_options(max_epochs=1, lr=1e-2),
        restart=True,
        show_progress=False,
    )
    assert summary.epochs == 1 and summary.resumed_from == 0


def test_early_stopping(tiny_dataset, tmp_path):
    summary = train(
        tiny_dataset.root,
        tmp_path,
        tiny_options(max_epochs=30, patience=2, lr=1e-6),
        show_progress=False,
    )
    assert summary.stop_reason == "early_stop"
    assert summary.epochs == summary.best_epoch + 2


def test_training_needs_a_validation_split(tmp_path):
    from .dataset_factory import make_dataset

    ds = make_dataset(tmp_path / "ds", subjects={"train": ("S01",)}, untrimmed=False)
    with pytest.raises(DecoderError, match="val"):
        train(ds.root, tmp_path / "out", tiny_options(input=TINY_SPEC), show_progress=False)


def test_a_checkpoint_from_before_transitions_resumes_without_them(tiny_dataset, tmp_path):
    opts = tiny_options(max_epochs=1, transitions=False)
    train(tiny_dataset.root, tmp_path, opts, show_progress=False)
    last = tmp_path / "checkpoints" / "last.pt"
    state = torch.load(last, weights_only=False)
    del state["options"]["transitions"]  # as written before the option existed
    torch.save(state, last)
    resumed = train(tiny_dataset.root, tmp_path, replace(opts, max_epochs=2), show_progress=False)
    assert resumed.resumed_from == 1 and resumed.epochs == 2
    with pytest.raises(DecoderError, match="other options"):
        train(tiny_dataset.root, tmp_path, tiny_options(max_epochs=3), show_progress=False)


def _spin(seconds):
    import time

    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pass


def test_the_same_seeded_training_gives_the_same_figures_beside_a_cpu_hog(tiny_dataset, tmp_path):
    # The demo trains a fixed number of epochs: its figures may not depend on the machine's load.
    import multiprocessing

    options = tiny_options(max_epochs=2, threads=2)
    quiet = train(tiny_dataset.root, tmp_path / "quiet", options, show_progress=False)
    hogs = [multiprocessing.Process(target=_spin, args=(120,)) for _ in range(3)]
    for hog in hogs:
        hog.start()
    try:
        busy = train(tiny_dataset.root, tmp_path / "busy", options, show_progress=False)
    finally:
        for hog in hogs:
            hog.terminate()
            hog.join()
    figures = ("train_loss", "val_loss", "val_f1", "val_accuracy")
    assert [{k: h[k] for k in figures} for h in quiet.history] == [
        {k: h[k] for k in figures} for h in busy.history
    ]
    a, b = _weights(tmp_path / "quiet"), _weights(tmp_path / "busy")
    for key in a:
        assert torch.equal(a[key], b[key]), key
