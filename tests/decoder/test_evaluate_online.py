"""Offline evaluation, grad-CAM, online decoding and the CLI on the tiny trained model."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from walkit_data.cli import app
from walkit_data.dataset.manifest import write_manifest
from walkit_data.decoder.data import read_frames, read_rgb, untrimmed_trials, window_input
from walkit_data.decoder.evaluate import evaluate, gradcam
from walkit_data.decoder.metrics import offline_metrics
from walkit_data.decoder.models import build_model, count_parameters
from walkit_data.decoder.online import OnlineDecoder, decode_trial, online
from walkit_data.decoder.runtime import as_batch, model_from_checkpoint, predict

from .conftest import TINY_SPEC
from .dataset_factory import write_untrimmed


def test_resnet50_attention_shape_and_size():
    model = build_model("resnet50").eval()
    # ResNet-50 (23.5 M) + SE (2048→128→2048) + a 4-way layer
    assert 24_000_000 < count_parameters(model) < 24_100_000
    with torch.no_grad():
        assert model(torch.rand(2, 3, 64, 64)).shape == (2, 4)
        assert model.features(torch.rand(1, 3, 64, 64)).shape == (1, 2048, 2, 2)


def test_gradcam_maps_are_scaled_per_input():
    model = build_model("fast", width=8).eval()
    cam, predicted = gradcam(model, torch.rand(3, 3, 32, 32))
    assert cam.shape == (3, 32, 32) and predicted.shape == (3,)
    peaks = cam.amax(dim=(1, 2))
    assert bool(((peaks == 1) | (peaks == 0)).all()) and float(cam.min()) >= 0


def test_evaluate_writes_metrics_consistent_with_predictions(tiny_dataset, trained):
    result = evaluate(tiny_dataset.root, trained, threads=1, show_progress=False)
    doc = json.loads((trained / "metrics.json").read_text())
    assert set(doc["offline"]) >= {"train", "val", "test", "checkpoint"}
    assert doc["training"]["epochs"] == 14  # earlier sections are kept
    test = result["offline"]["test"]
    assert sum(map(sum, test["confusion"])) == test["windows"]
    # the figures are those of the confusion matrix's own counts
    cm = np.array(test["confusion"])
    labels = np.repeat(np.arange(4), cm.sum(axis=1))
    preds = np.concatenate([np.repeat(np.arange(4), row) for row in cm])
    assert offline_metrics(labels, preds)["f1"] == pytest.approx(test["f1"])
    for split in ("val", "test"):
        focus = doc["focus"][split]
        assert focus["windows_scored"] == focus["windows_with_valid_masks"] > 0
        assert 0 < focus["mean_dice"] < 1 and 0 < focus["mean_iou"] <= focus["mean_dice"]
        assert (trained / f"gradcam_{split}.png").is_file()
    assert (trained / "confusion_test.png").stat().st_size > 1000


def test_online_decoder_sees_the_offline_inputs(tiny_dataset):
    """Stride 2 over the 30 Hz stream + running ADD give exactly the 15 Hz windows' inputs."""
    torch.manual_seed(0)
    model = build_model("fast", width=8).eval()
    (trial,) = untrimmed_trials(tiny_dataset.root)
    decoder = OnlineDecoder(model, TINY_SPEC)
    decoded = decode_trial(decoder, tiny_dataset.root, trial)
    frames = [read_rgb(tiny_dataset.root / p) for p in trial.frames["rgb_path"][::2]]
    windows = np.stack(
        [
            np.rint(window_input(np.stack(frames[i - 3 : i + 1]), TINY_SPEC) * 255)
            .astype(np.uint8)
            .transpose(2, 0, 1)
            for i in range(3, len(frames))
        ]
    )
    offline_raw = predict(model, windows).argmax(axis=1)
    np.testing.assert_array_equal(decoded["raw"], offline_raw)
    assert len(decoded["t_s"]) == len(frames) - 3
    np.testing.assert_allclose(np.diff(decoded["t_s"]), 2 / 30, atol=1e-6)


@pytest.mark.parametrize("verify", [True, False])
def test_online_scores_trials_and_a_broken_one_costs_only_itself(
    tiny_dataset, trained, tmp_path, verify
):
    root = tmp_path / "dataset"
    shutil.copytree(tiny_dataset.root, root)
    broken = write_untrimmed(root, "S11", "T02", np.random.default_rng(1))
    write_manifest(root)  # as if built with the trial, which then loses a frame
    import pandas as pd

    lost = pd.read_parquet(broken)["rgb_path"][100]
    (root / lost).unlink()
    out = tmp_path / "results"
    shutil.copytree(trained / "checkpoints", out / "checkpoints")
    section = online(root, out, threads=1, verify=verify, show_progress=False)
    ok, failed = section["trials"]
    assert failed["trial"] == "T02" and failed["error"].startswith("S11/T02: ")
    assert lost in failed["error"]
    reason = "listed in manifest.json but missing" if verify else "missing or does not decode"
    assert reason in failed["error"]
    assert section["trials_ok"] == 1 and section["trials_failed"] == 1
    assert ok["predictions"] == (450 // 2) - 3
    assert [(d["from"], d["to"]) for d in ok["delays"]] == [
        ("STOP", "WALK"),
        ("WALK", "TR"),
        ("TR", "WALK"),
        ("WALK", "STOP"),
    ]
    for key in ("ia", "wia", "ip", "cip"):
        assert section["average"][key] == pytest.approx(ok[key])
    assert ok["ia"] >= 0.5 + 0.5 * ok["ip"] - 1e-9  # IA pools TN: ≥ (1 + accuracy) / 2
    assert "averaged over the classes seen" in section["notes"]
    assert (out / "online" / "S08_T01.png").stat().st_size > 1000
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["online"]["delay_summary"]["speed_1mps"]["limit_s"] == 0.64


def test_cli_train_evaluate_online_bench(tiny_dataset, tmp_path):
    out = tmp_path / "results"
    runner = CliRunner()
    common = ["--out", str(out)]
    res = runner.invoke(
        app,
        [
            "decoder",
            "train",
            str(tiny_dataset.root),
            *common,
            "--size",
            "32",
            "--width",
            "8",
            "--max-epochs",
            "2",
            "--batch-size",
            "16",
            "--threads",
            "1",
        ],
    )
    assert res.exit_code == 0, res.output
    assert "best validation macro-F1" in res.output
    res = runner.invoke(
        app, ["decoder", "evaluate", str(tiny_dataset.root), *common, "--threads", "1"]
    )
    assert res.exit_code == 0, res.output
    res = runner.invoke(
        app, ["decoder", "online", str(tiny_dataset.root), *common, "--threads", "1"]
    )
    assert res.exit_code == 0, res.output
    res = runner.invoke(
        app,
        [
            "decoder",
            "bench",
            *common,
            "--iterations",
            "20",
            "--resnet-iterations",
            "1",
            "--frame-side",
            "96",
            "--threads",
            "1",
        ],
    )
    assert res.exit_code == 0, res.output
    doc = json.loads((out / "metrics.json").read_text())
    assert {"training", "offline", "focus", "online", "latency"} <= set(doc)
    latency = doc["latency"]
    assert latency["path"]["p50_ms"] <= latency["path"]["p95_ms"] <= latency["path"]["max_ms"]
    assert latency["path"]["input"]["size"] == 32  # the trained checkpoint was timed


def test_cli_missing_dataset_is_one_line(tmp_path, monkeypatch, capsys):
    from walkit_data.cli import main

    monkeypatch.setattr(sys, "argv", ["walkit-data", "decoder", "train", str(tmp_path / "nope")])
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code == 2  # a missing input is a usage error
    err = capsys.readouterr().err
    assert "build-balanced" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


_NO_TORCH = """
import sys

class _NoTorch:
    def find_spec(self, name, path=None, target=None):
        if name == "torch" or name.startswith("torch."):
            raise ImportError("No module named torch")

sys.meta_path.insert(0, _NoTorch())
from walkit_data.cli import main

for argv in (["decoder", "evaluate", sys.argv[1]], ["decoder", "--help"]):
    sys.argv = ["walkit-data", *argv]
    try:
        main()
    except SystemExit as exc:
        print(f"exit={exc.code}", file=sys.stderr)
"""


def test_cli_without_torch_names_the_extra(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-c", _NO_TORCH, str(tmp_path)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert "[decoder]'" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.count("exit=1") == 1 and proc.stderr.count("exit=0") == 1, proc.stderr
    assert "online" in proc.stdout  # --help lists the commands without torch


def test_model_from_checkpoint_roundtrip(trained):
    model, spec, payload = model_from_checkpoint(trained / "checkpoints" / "best.pt")
    assert spec == TINY_SPEC and payload["options"]["model"] == "fast"
    x = as_batch(np.zeros((1, 3, 32, 32), dtype=np.uint8))
    with torch.no_grad():
        assert model(x).shape == (1, 4)


def test_read_frames_sorted(tiny_dataset):
    frames = read_frames(tiny_dataset.root)
    assert (
        frames.groupby("sequence_id")["frame_index"]
        .apply(lambda s: s.is_monotonic_increasing)
        .all()
    )
