"""Focus as a training goal: the CAM is the model's own map, the loss is the evaluation's Dice."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from walkit_data.decoder.augment import Augmentation, augment, augment_with_guides
from walkit_data.decoder.errors import DecoderError
from walkit_data.decoder.evaluate import evaluate
from walkit_data.decoder.focus import logits_and_cam, soft_dice_loss
from walkit_data.decoder.metrics import focus_scores
from walkit_data.decoder.models import build_model
from walkit_data.decoder.train import TrainOptions, train

from .conftest import tiny_options


def test_logits_are_the_model_s_and_the_cam_averages_to_them():
    torch.manual_seed(0)
    model = build_model("fast", width=8).eval()
    x = torch.rand(5, 3, 32, 32)
    target = torch.tensor([0, 1, 2, 3, 1])
    logits, cam = logits_and_cam(model, x, target)
    torch.testing.assert_close(logits, model(x), rtol=0, atol=0)
    # GAP and a linear layer: the map's mean is the target's logit less its bias
    expected = logits.gather(1, target[:, None])[:, 0] - model.fc.bias[target]
    torch.testing.assert_close(cam.mean(dim=(1, 2)), expected, rtol=1e-5, atol=1e-5)


def test_the_loss_is_one_minus_the_evaluation_s_mean_dice():
    rng = np.random.default_rng(1)
    heat = rng.random((3, 16, 16)).astype(np.float32)
    heat[:, 0, 0] = 1.0  # peak 1, so the loss's scaling leaves it as it is
    mask = rng.random((3, 16, 16)) < 0.3
    content = np.ones((16, 16), dtype=bool)
    content[:, :3] = False
    valid = torch.tensor([True, False, True])
    loss = soft_dice_loss(
        torch.from_numpy(heat),
        torch.from_numpy(mask).float(),
        torch.from_numpy(content).float().expand(3, 16, 16),
        valid,
    )
    dices = [focus_scores(heat[i][content], mask[i][content])[0] for i in (0, 2)]
    assert float(loss) == pytest.approx(1.0 - np.mean(dices), abs=1e-5)
    none_valid = soft_dice_loss(
        torch.from_numpy(heat), torch.zeros(3, 16, 16), torch.ones(3, 16, 16), valid & False
    )
    assert float(none_valid) == 0.0


def test_guides_move_with_the_inputs_and_leave_the_inputs_as_augment_makes_them():
    aug = Augmentation(channel_shuffle_p=0.8, saturation=(0.3, 1.3))
    x = torch.zeros(4, 3, 32, 32)
    x[:, :, 10:22, 12:20] = 1.0
    guides = (x[:, :1] > 0.5).float().repeat(1, 2, 1, 1)
    plain = augment(x.clone(), aug, torch.Generator().manual_seed(3))
    out, moved = augment_with_guides(x.clone(), guides, aug, torch.Generator().manual_seed(3))
    torch.testing.assert_close(out, plain, rtol=0, atol=0)
    assert moved.shape == guides.shape and set(moved.unique().tolist()) <= {0.0, 1.0}
    geometric = Augmentation(brightness=(1, 1), contrast=(1, 1), blur_p=0.0)
    warped, moved = augment_with_guides(x.clone(), guides, geometric, torch.Generator())
    agree = ((warped[:, 0] > 0.5) == (moved[:, 0] > 0.5)).float().mean()
    assert agree > 0.97


def test_focus_options_are_checked_and_left_out_of_a_plain_training_s_record():
    assert "focus" not in TrainOptions().as_dict()
    assert TrainOptions(focus="cam").as_dict()["focus"] == "cam"
    with pytest.raises(DecoderError, match="focus"):
        TrainOptions(focus="gain")
    with pytest.raises(DecoderError, match="focus_weight"):
        TrainOptions(focus="cam", focus_weight=-1.0)


def test_resume_refuses_a_changed_focus(tiny_dataset, tmp_path):
    train(tiny_dataset.root, tmp_path, tiny_options(max_epochs=1), show_progress=False)
    with pytest.raises(DecoderError, match="other options"):
        train(
            tiny_dataset.root,
            tmp_path,
            tiny_options(max_epochs=2, focus="cam"),
            show_progress=False,
        )


@pytest.mark.slow
def test_the_guided_model_looks_at_the_person_more_than_the_plain_one(
    tiny_dataset, trained, tmp_path
):
    guided = tmp_path / "guided"
    train(tiny_dataset.root, guided, tiny_options(focus="cam"), show_progress=False)
    doc = json.loads((guided / "metrics.json").read_text())["training"]
    assert doc["options"]["focus"] == "cam"
    scores = {}
    for name, out in (("plain", trained), ("guided", guided)):
        result = evaluate(tiny_dataset.root, out, threads=1, show_progress=False)
        scores[name] = result["focus"]["test"]["mean_dice"]
        assert result["offline"]["test"]["f1"] > 0.6, name
    assert scores["guided"] > scores["plain"] + 0.05, scores


def test_cli_train_with_focus(tiny_dataset, tmp_path):
    from typer.testing import CliRunner

    from walkit_data.cli import app

    out = tmp_path / "results"
    args = f"--out {out} --size 32 --width 8 --max-epochs 1 --batch-size 16 --threads 1"
    focus = ["--focus", "cam", "--focus-weight", "0.5"]
    res = CliRunner().invoke(
        app, ["decoder", "train", str(tiny_dataset.root), *args.split(), *focus]
    )
    assert res.exit_code == 0, res.output
    options = json.loads((out / "metrics.json").read_text())["training"]["options"]
    assert (options["focus"], options["focus_weight"]) == ("cam", 0.5)
    res = CliRunner().invoke(app, ["decoder", "train", str(tiny_dataset.root), "--focus", "gain"])
    assert res.exit_code == 2


def test_channels_last_trains_and_is_recorded_only_when_on(tiny_dataset, tmp_path):
    assert "channels_last" not in TrainOptions().as_dict()
    summary = train(
        tiny_dataset.root,
        tmp_path,
        tiny_options(max_epochs=2, channels_last=True),
        show_progress=False,
    )
    assert summary.epochs == 2
    doc = json.loads((tmp_path / "metrics.json").read_text())["training"]
    assert doc["options"]["channels_last"] is True
    assert doc["history"][-1]["train_loss"] < doc["history"][0]["train_loss"]
