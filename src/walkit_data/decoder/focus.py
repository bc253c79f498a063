"""Focus as a training goal: the class activation map supervised by the human mask.

The decoder ends in channel attention, global average pooling and one linear layer, so the
class activation map of class c is exact and free: CAM_c = Σ_k w_ck · a_k · F_k (F the last
convolutional maps, a the squeeze-and-excitation weights, w the linear layer), the same maps the
forward pass computes; grad-CAM (decoder/evaluate.py, which the focus metric scores) is this map up
to a positive factor when the attention weights are held fixed. `"cam"` adds to the cross-entropy
one minus the soft Mean Dice (foreground and background, exactly the evaluation's
`metrics.focus_scores`) between the labelled class's CAM, rectified, upsampled to the input and
scaled to a peak of 1, and the window's human mask, over the image content (not the padding).

Why this and not the others (docs/design.md, "Focus as a training goal"):
- Right for the Right Reasons (Ross et al. 2017) penalises input gradients outside the mask: a
  double backward per step (about 3× the CPU time of a step here), and it shapes input-gradient
  saliency, not the grad-CAM the goal is measured with.
- GAIN (Li et al. 2018) mines attention by erasing the attended region and re-classifying (a
  second forward), and its extended form supervises the attention map with pixel masks. That
  supervision is what is used here, on the map the decoder already has: one forward, no
  second pass.
- The crop to the person (the reference study's ROI) is already the default input; it narrows
  the field of view but the floor between and around the legs stays in it.
"""

from __future__ import annotations

from typing import Final

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor

from walkit_data.decoder.models import AttentionClassifier

FOCUS_NAMES: Final = ("none", "cam")


def logits_and_cam(model: AttentionClassifier, x: Tensor, target: Tensor) -> tuple[Tensor, Tensor]:
    """The logits (exactly `model(x)`) and the class activation map of each input's target class.

    Args:
        model: the decoder.
        x: N×C×H×W inputs.
        target: N class indices whose map is wanted.

    Returns:
        (logits N×classes, CAM N×h×w at the feature maps' resolution, unrectified).
    """
    features = model.features(x)
    weighted = model.attention(features)
    logits: Tensor = model.fc(model.dropout(weighted.mean(dim=(2, 3))))
    cam = torch.einsum("nkhw,nk->nhw", weighted, model.fc.weight[target])
    return logits, cam


def soft_dice_loss(cam: Tensor, mask: Tensor, content: Tensor, valid: Tensor) -> Tensor:
    """One minus the soft Mean Dice (foreground, background) of CAMs against human masks.

    Args:
        cam: N×h×w class activation maps.
        mask: N×H×W in {0, 1}, the human.
        content: N×H×W in {0, 1}, the non-padded image.
        valid: N bool, windows whose masks are usable.

    Returns:
        The mean loss over the valid windows (0 when there is none).
    """
    if not bool(valid.any()):
        return cam.sum() * 0.0
    cam, mask, content = cam[valid], mask[valid], content[valid]
    heat = F.interpolate(
        torch.relu(cam)[:, None], size=mask.shape[1:], mode="bilinear", align_corners=False
    )[:, 0]
    heat = heat / heat.amax(dim=(1, 2), keepdim=True).clamp_min(1e-6)
    dices = []
    for pred, true in ((heat, mask), (1.0 - heat, 1.0 - mask)):
        tp = (pred * true * content).sum(dim=(1, 2))
        fp = (pred * (1.0 - true) * content).sum(dim=(1, 2))
        fn = ((1.0 - pred) * true * content).sum(dim=(1, 2))
        dices.append(2 * tp / (2 * tp + fp + fn).clamp_min(1e-6))
    return 1.0 - 0.5 * (dices[0] + dices[1]).mean()
