"""Where a training epoch's time goes on the CPU: decoding, augmentation, forward, backward.

Run: `.venv/bin/python bench/train_profile.py DATASET [--size 48] [--batches 30] [--threads 1]
[--windows 400]`

Decoding: `load_inputs` of the first `--windows` train windows with no cache (PNG decode, ADD,
crop, resize), per window and scaled to one epoch's windows; an epoch after the first reads the
input cache instead (results/cache/inputs-*.npy), so decoding is paid once per dataset and recipe.
Per batch (batch 64, the fast model, `--batches` batches after 3 warm-up ones): uint8 → float,
augmentation, forward and loss, backward, optimiser step; for the plain objective and for
`focus="cam"` (its CAM and soft-Dice loss). Prints ms per batch and each stage's share. Timings
depend on the machine's load (recorded).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--size", type=int, default=48)
    parser.add_argument("--batches", type=int, default=30)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--windows", type=int, default=400)
    args = parser.parse_args()

    import torch
    import torch.nn.functional as F  # noqa: N812

    from walkit_data.decoder.augment import Augmentation, augment
    from walkit_data.decoder.data import InputSpec, load_inputs, read_frames, window_index
    from walkit_data.decoder.focus import logits_and_cam, soft_dice_loss
    from walkit_data.decoder.models import build_model
    from walkit_data.decoder.runtime import as_batch

    torch.set_num_threads(args.threads)
    spec = InputSpec(size=args.size)
    train = window_index(read_frames(args.dataset), spec.window).split("train")
    n = min(args.windows, len(train.rows))
    part = train.select(np.arange(len(train.rows)) < n)
    t0 = time.perf_counter()
    x_all = load_inputs(args.dataset, part, spec, show_progress=False)
    decode_s = time.perf_counter() - t0
    per_window_ms = decode_s / n * 1e3
    epoch_windows = len(train.rows)
    print(f"load average {os.getloadavg()}, {args.threads} torch thread(s), {args.size}² inputs")
    print(
        f"decoding: {per_window_ms:.2f} ms per window ({n} windows, no cache); one epoch's "
        f"{epoch_windows} windows: {per_window_ms * epoch_windows / 1e3:.1f} s, once (cached after)"
    )
    rng = np.random.default_rng(0)
    aug = Augmentation(channel_shuffle_p=0.8, saturation=(0.3, 1.3))
    for focus in ("none", "cam"):
        model = build_model("fast").train()
        opt = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=1e-4)
        gen = torch.Generator().manual_seed(0)
        stages = {
            "to float": 0.0,
            "augment": 0.0,
            "forward+loss": 0.0,
            "backward": 0.0,
            "step": 0.0,
        }
        for b in range(args.batches + 3):
            idx = rng.integers(0, len(x_all), args.batch_size)
            y = torch.from_numpy(rng.integers(0, 4, args.batch_size))
            marks = [time.perf_counter()]
            x = as_batch(x_all[idx])
            marks.append(time.perf_counter())
            x = augment(x, aug, gen)
            marks.append(time.perf_counter())
            if focus == "cam":
                logits, cam = logits_and_cam(model, x, y)
                mask = torch.zeros(len(idx), args.size, args.size)
                mask[:, args.size // 4 : 3 * args.size // 4] = 1.0
                loss = F.cross_entropy(logits, y) + soft_dice_loss(
                    cam, mask, torch.ones_like(mask), torch.ones(len(idx), dtype=torch.bool)
                )
            else:
                loss = F.cross_entropy(model(x), y)
            marks.append(time.perf_counter())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            marks.append(time.perf_counter())
            opt.step()
            marks.append(time.perf_counter())
            if b >= 3:
                for key, start, end in zip(stages, marks[:-1], marks[1:], strict=True):
                    stages[key] += end - start
        total = sum(stages.values())
        per_batch = total / args.batches * 1e3
        shares = ", ".join(f"{k} {v / total:.0%}" for k, v in stages.items())
        epoch_s = per_batch * epoch_windows / args.batch_size / 1e3
        print(
            f"focus={focus}: {per_batch:.1f} ms per batch ({shares}); one epoch ≈ {epoch_s:.0f} s"
        )


if __name__ == "__main__":
    main()
