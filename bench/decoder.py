"""Latency of the decoder's whole per-prediction path against a ResNet-50 forward, in one run.

Run: `.venv/bin/python bench/decoder.py [--checkpoint results/checkpoints/best.pt]
[--iterations 1000] [--resnet-iterations 40] [--size 64] [--frame-side 480] [--threads 2]
[--onnx results/decoder.onnx]` (`--onnx`: the same path with onnxruntime, timed in the same run)

Path (what the walker runs for each prediction, every 66.7 ms): a new 480×480 RGB camera frame →
running ADD update (one add, one subtract) → crop to the reference ROI, aspect-preserving resize
with zero padding, scale to [0, 1] → the fast SE-attention CNN → post-processing (2 s minimum
action, no opposite turns). Goal: p95 ≤ 15 ms on the 2-core CPU (torch.set_num_threads(2)).
Peer, in the same process: a ResNet-50 + SE forward alone at 224×224 (the reference study's
model; about 55 ms median expected here). Both after warm-up; the ratio of medians is printed.
Results also go to bench/out/decoder.json (`walkit-data decoder bench` also plots them).
"""

from __future__ import annotations

import argparse
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=None, help="a trained decoder")
    parser.add_argument("--iterations", type=int, default=1000)
    parser.add_argument("--warmup", type=int, default=100)
    parser.add_argument("--resnet-iterations", type=int, default=40)
    parser.add_argument("--size", type=int, default=64, help="input side without a checkpoint")
    parser.add_argument("--frame-side", type=int, default=480)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out")
    parser.add_argument(
        "--onnx", type=Path, default=None, help="also time this ONNX export with onnxruntime"
    )
    args = parser.parse_args()

    from walkit_data.decoder.data import InputSpec
    from walkit_data.decoder.latency import bench_latency

    result = bench_latency(
        checkpoint=args.checkpoint,
        spec=InputSpec(size=args.size),
        frame_shape=(args.frame_side, args.frame_side, 3),
        iterations=args.iterations,
        warmup=args.warmup,
        resnet_iterations=args.resnet_iterations,
        threads=args.threads,
        onnx=args.onnx,
    )
    path, resnet, stages = result["path"], result["resnet50_forward"], result["stages_p50_ms"]
    print(f"machine: {result['machine']}")
    print(
        f"whole path  {path['model']:>8} {path['input']['kind']} crop={path['input']['crop']} "
        f"{path['input']['size']}², {path['parameters']:,} params, {args.frame_side}² frames: "
        f"p50 {path['p50_ms']:6.2f} ms  p95 {path['p95_ms']:6.2f} ms  p99 {path['p99_ms']:6.2f} ms"
    )
    print("  stages p50: " + ", ".join(f"{name} {value:.3f} ms" for name, value in stages.items()))
    if "onnx_path" in result:
        onnx = result["onnx_path"]
        print(
            f"whole path  onnxruntime {onnx['onnxruntime']}, same frames and threads:      "
            f"p50 {onnx['p50_ms']:6.2f} ms  p95 {onnx['p95_ms']:6.2f} ms  "
            f"p99 {onnx['p99_ms']:6.2f} ms  (p95 {result['onnx_vs_torch_p95']:.2f}x torch's)"
        )
    print(
        f"ResNet-50+SE forward 224², {resnet['parameters']:,} params:        "
        f"p50 {resnet['p50_ms']:6.2f} ms  p95 {resnet['p95_ms']:6.2f} ms"
    )
    print(
        f"ratio (ResNet-50 forward p50 / whole path p50): {result['speedup_p50']:.1f}x; "
        f"goal p95 <= 15 ms: {'met' if result['meets_goal'] else 'MISSED'}"
    )
    args.out.mkdir(parents=True, exist_ok=True)
    from walkit_data.atomic import write_json

    write_json(args.out / "decoder.json", {"schema_version": 1, **result})


if __name__ == "__main__":
    main()
