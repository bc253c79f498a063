"""Training augmentation on batches (the study's: shifts, zoom, brightness, contrast, blur).

No rotation and no flip: the direction of motion is the label. Added to the study's list: colour
jitter (random RGB channel order, saturation), because clothes and shoes differ between subjects
and a model that learns their colours fails on a new subject. Random draws come from an
explicit torch.Generator so a seeded, resumed training repeats the same augmentations.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor


@dataclass(frozen=True)
class Augmentation:
    """Ranges of the random alterations (the study's table 4.3, shifts scaled to the input size).

    Args:
        shift: maximum height/width shift as a fraction of the side (15 px of 224).
        zoom: zoom factors drawn per axis in [1 − zoom, 1 + zoom].
        brightness: multiplicative factor range.
        contrast: factor range around each image's mean.
        blur_p: probability of a Gaussian blur, kernel 3×3 or 5×5.
        channel_shuffle_p: probability of a random RGB channel order (0 disables colour jitter).
        saturation: factor range of the blend with the grey image.
    """

    shift: float = 15 / 224
    zoom: float = 0.2
    brightness: tuple[float, float] = (0.75, 1.25)
    contrast: tuple[float, float] = (0.75, 1.25)
    blur_p: float = 0.5
    channel_shuffle_p: float = 0.0
    saturation: tuple[float, float] = (1.0, 1.0)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return asdict(self)


def _uniform(n: int, low: float, high: float, gen: torch.Generator) -> Tensor:
    return low + (high - low) * torch.rand(n, generator=gen)


def _gaussian_kernel(size: int, channels: int) -> Tensor:
    sigma = 0.3 * ((size - 1) * 0.5 - 1) + 0.8  # OpenCV's default sigma for a kernel size
    coords = torch.arange(size, dtype=torch.float32) - (size - 1) / 2
    g = torch.exp(-(coords**2) / (2 * sigma**2))
    g = g / g.sum()
    kernel = g[:, None] * g[None, :]
    return kernel.expand(channels, 1, size, size).contiguous()


def augment(x: Tensor, aug: Augmentation, gen: torch.Generator) -> Tensor:
    """Randomly alter a batch of inputs.

    Args:
        x: N×C×H×W float in [0, 1].
        aug: the ranges.
        gen: the random generator (CPU).

    Returns:
        The altered batch, N×C×H×W in [0, 1].
    """
    return _augment(x, aug, gen, None)[0]


def augment_with_guides(
    x: Tensor, guides: Tensor, aug: Augmentation, gen: torch.Generator
) -> tuple[Tensor, Tensor]:
    """`augment`, with per-pixel guides (human mask, content region) moved like the inputs.

    The guides follow the same shift and zoom (nearest, so a mask stays binary) and nothing
    else; the random draws are exactly those of `augment`, so the inputs are the same.

    Args:
        x: N×C×H×W float in [0, 1].
        guides: N×G×H×W float in {0, 1}.
        aug: the ranges.
        gen: the random generator (CPU).

    Returns:
        (altered inputs, moved guides).
    """
    out, moved = _augment(x, aug, gen, guides)
    assert moved is not None
    return out, moved


def _augment(
    x: Tensor, aug: Augmentation, gen: torch.Generator, guides: Tensor | None
) -> tuple[Tensor, Tensor | None]:
    n, c = x.shape[0], x.shape[1]
    if n == 0:
        return x, guides
    zx = _uniform(n, 1 - aug.zoom, 1 + aug.zoom, gen)
    zy = _uniform(n, 1 - aug.zoom, 1 + aug.zoom, gen)
    tx = _uniform(n, -2 * aug.shift, 2 * aug.shift, gen)  # normalised coords span 2
    ty = _uniform(n, -2 * aug.shift, 2 * aug.shift, gen)
    theta = torch.zeros(n, 2, 3)
    theta[:, 0, 0] = zx
    theta[:, 1, 1] = zy
    theta[:, 0, 2] = tx
    theta[:, 1, 2] = ty
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    out = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    moved = (
        None
        if guides is None
        else F.grid_sample(guides, grid, mode="nearest", padding_mode="zeros", align_corners=False)
    )

    if aug.channel_shuffle_p > 0 and c > 1:
        shuffle = torch.rand(n, generator=gen) < aug.channel_shuffle_p
        perms = torch.stack([torch.randperm(c, generator=gen) for _ in range(n)])
        order = torch.where(shuffle[:, None], perms, torch.arange(c).expand(n, c))
        out = torch.gather(out, 1, order[:, :, None, None].expand_as(out))
        sat = _uniform(n, *aug.saturation, gen)[:, None, None, None]
        grey = out.mean(dim=1, keepdim=True)
        out = grey + (out - grey) * sat

    bright = _uniform(n, *aug.brightness, gen)[:, None, None, None]
    contrast = _uniform(n, *aug.contrast, gen)[:, None, None, None]
    mean = out.mean(dim=(1, 2, 3), keepdim=True)
    out = (out - mean) * contrast + mean
    out = out * bright

    blur_draw = torch.rand(n, generator=gen)
    kernel_draw = torch.rand(n, generator=gen)
    use3 = (blur_draw < aug.blur_p) & (kernel_draw < 0.5)
    use5 = (blur_draw < aug.blur_p) & (kernel_draw >= 0.5)
    for size, chosen in ((3, use3), (5, use5)):
        if bool(chosen.any()):
            kernel = _gaussian_kernel(size, c)
            blurred = F.conv2d(
                F.pad(out[chosen], [size // 2] * 4, mode="replicate"), kernel, groups=c
            )
            out[chosen] = blurred
    return out.clamp_(0.0, 1.0), moved
