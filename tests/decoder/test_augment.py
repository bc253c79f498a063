"""Augmentation: seeded, geometry without rotation or flip, colour jitter as channel orders."""

from __future__ import annotations

import itertools

import torch

from walkit_data.decoder.augment import Augmentation, augment

NEUTRAL = {
    "shift": 0.0,
    "zoom": 0.0,
    "brightness": (1.0, 1.0),
    "contrast": (1.0, 1.0),
    "blur_p": 0.0,
}


def test_neutral_ranges_leave_the_batch_unchanged():
    x = torch.rand(4, 3, 16, 16)
    out = augment(x.clone(), Augmentation(**NEUTRAL), torch.Generator().manual_seed(0))
    torch.testing.assert_close(out, x, atol=1e-5, rtol=0)


def test_colour_jitter_permutes_channels_only():
    x = torch.rand(6, 3, 8, 8)
    aug = Augmentation(**NEUTRAL, channel_shuffle_p=1.0, saturation=(1.0, 1.0))
    out = augment(x.clone(), aug, torch.Generator().manual_seed(1))
    for i in range(len(x)):
        assert any(
            torch.allclose(out[i], x[i, list(p)], atol=1e-5)
            for p in itertools.permutations(range(3))
        )
    assert not torch.allclose(out, x)


def test_same_seed_same_augmentation_and_no_flip():
    x = torch.zeros(2, 3, 32, 32)
    x[:, :, :, :8] = 1.0  # bright band on the left
    a = augment(x.clone(), Augmentation(), torch.Generator().manual_seed(5))
    b = augment(x.clone(), Augmentation(), torch.Generator().manual_seed(5))
    torch.testing.assert_close(a, b)
    left, right = a[..., :16].sum(), a[..., 16:].sum()
    assert left > 3 * right  # shifts and zoom move it a little, never to the other side
