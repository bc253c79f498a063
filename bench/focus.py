"""Plain vs mask-guided decoder under one budget: focus, F1, counterfactual F1s and latencies.

Run: `.venv/bin/python bench/focus.py [--subjects 4] [--epochs 8] [--size 48] [--threads 2]
[--focus-weight 1.0] [--out bench/out/focus] [--figure docs/img/gradcam_plain_vs_guided.png]`

1. Simulates a small acquisition with the demo protocol (96×96 camera, 4 circuits a subject),
   syncs, labels and builds the balanced dataset (the last subject tests, the one before
   validates, the rest train); reused when OUT/dataset exists.
2. Trains the plain model (`focus="none"`) and the guided one (`focus="cam"`) with the same
   options, split and seed for a fixed number of epochs (no early stop inside the budget).
3. Evaluates both (test macro-F1; grad-CAM Mean Dice against the human masks and the uniform
   heatmap's), decodes the untrimmed test trials online (IA, IP), and re-renders the test trials
   with the simulator (decoder/counterfactual.py): as recorded, floor replaced, floor still,
   speed changed, person removed; the macro-F1 of both models on each.
4. Exports both to ONNX and times the whole per-prediction path with torch and with onnxruntime
   (p95, `--threads` threads) in one run.
Prints one table, writes OUT/focus.json and the grad-CAM figure of both models on the same test
frames. Timings depend on what else the machine runs: its load average is recorded.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def build_dataset(out: Path, subjects: int, seed: int, jobs: int) -> Path:
    from walkit_data.acquisition.simulate import simulate
    from walkit_data.dataset.build import build_balanced
    from walkit_data.dataset.options import BuildOptions
    from walkit_data.labelling.pipeline import label_qc
    from walkit_data.protocols import shipped_protocol_path
    from walkit_data.sync.pipeline import sync_acquisition

    dataset = out / "dataset"
    if (dataset / "meta" / "info.json").is_file():
        return dataset
    raw, synced, reports = out / "raw", out / "synced", out / "reports"
    simulate(
        raw,
        subjects=subjects,
        seed=seed,
        jobs=jobs,
        protocol_path=shipped_protocol_path("demo"),
        show_progress=False,
    )
    sync_acquisition(raw, synced, jobs=jobs, show_progress=False)
    label_qc(synced, reports, jobs=jobs, show_progress=False)
    options = BuildOptions(seed=seed, test_subjects=(subjects,), val_subjects=(subjects - 1,))
    build_balanced(synced, dataset, options=options, jobs=jobs, show_progress=False)
    return dataset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "focus")
    parser.add_argument("--figure", type=Path, default=None, help="grad-CAM figure (PNG)")
    parser.add_argument("--subjects", type=int, default=4)
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--size", type=int, default=48)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2, help="torch threads of the latency")
    parser.add_argument(
        "--train-threads", type=int, default=2, help="torch threads of training (1 on a busy CPU)"
    )
    parser.add_argument("--focus-weight", type=float, default=1.0)
    parser.add_argument("--speed-factor", type=float, default=0.7)
    parser.add_argument("--latency-iterations", type=int, default=300)
    parser.add_argument("--gradcam-max", type=int, default=400)
    args = parser.parse_args()

    import torch

    from walkit_data.decoder.counterfactual import counterfactual_sets, simulated_jobs
    from walkit_data.decoder.data import InputSpec
    from walkit_data.decoder.evaluate import evaluate
    from walkit_data.decoder.export import export_onnx
    from walkit_data.decoder.latency import bench_latency
    from walkit_data.decoder.metrics import offline_metrics
    from walkit_data.decoder.online import online
    from walkit_data.decoder.runtime import model_from_checkpoint, predict
    from walkit_data.decoder.train import TrainOptions, train
    from walkit_data.protocols import shipped_protocol_path

    torch.set_num_threads(args.threads)
    started = time.perf_counter()
    dataset = build_dataset(args.out, args.subjects, args.seed, jobs=2)
    build_s = time.perf_counter() - started
    rows: dict[str, dict] = {}
    spec = InputSpec(size=args.size)
    models = {"plain": "none", "guided (cam)": "cam"}
    results = {}
    for name, focus in models.items():
        out = args.out / ("results-plain" if focus == "none" else "results-guided")
        options = TrainOptions(
            input=spec,
            max_epochs=args.epochs,
            threads=args.train_threads,
            seed=args.seed,
            focus=focus,
            focus_weight=args.focus_weight,
        )
        summary = train(dataset, out, options, show_progress=False)
        evaluated = evaluate(
            dataset,
            out,
            gradcam_max=args.gradcam_max,
            threads=args.train_threads,
            show_progress=False,
        )
        section = online(dataset, out, threads=1, plots=False, show_progress=False)
        results[name] = out
        test_focus = evaluated["focus"].get("test", {})
        rows[name] = {
            "train_s": summary.train_seconds,
            "epochs": summary.epochs,
            "best_epoch": summary.best_epoch,
            "val_f1": evaluated["offline"]["val"]["f1"],
            "test_f1": evaluated["offline"]["test"]["f1"],
            "mean_dice": test_focus.get("mean_dice"),
            "uniform_dice": test_focus.get("uniform_heatmap_mean_dice"),
            "online_ia": section["average"]["ia"],
            "online_ip": section["average"]["ip"],
        }

    jobs = simulated_jobs(
        args.out / "raw",
        [args.subjects],
        n_subjects=args.subjects,
        seed=args.seed,
        protocol_path=shipped_protocol_path("demo"),
    )
    t0 = time.perf_counter()
    sets = counterfactual_sets(jobs, spec, speed_factor=args.speed_factor)
    render_s = time.perf_counter() - t0
    for name, out in results.items():
        model, _, _ = model_from_checkpoint(out / "checkpoints" / "best.pt")
        for variant, cf in sets.items():
            f1 = offline_metrics(cf.labels, predict(model, cf.inputs).argmax(axis=1))["f1"]
            rows[name][f"cf_{variant}_f1"] = f1
        onnx_file = out / "decoder.onnx"
        export_onnx(out / "checkpoints" / "best.pt", onnx_file)
        latency = bench_latency(
            checkpoint=out / "checkpoints" / "best.pt",
            onnx=onnx_file,
            iterations=args.latency_iterations,
            warmup=30,
            resnet_iterations=2,
            threads=args.threads,
        )
        rows[name]["torch_p95_ms"] = latency["path"]["p95_ms"]
        rows[name]["onnx_p95_ms"] = latency["onnx_path"]["p95_ms"]

    columns = [
        ("test_f1", "test F1"),
        ("mean_dice", "Dice"),
        ("uniform_dice", "uniform"),
        ("online_ia", "IA"),
        ("online_ip", "IP"),
        ("cf_rendered_f1", "F1 rendered"),
        ("cf_floor_replaced_f1", "floor repl."),
        ("cf_floor_still_f1", "floor still"),
        ("cf_speed_changed_f1", "speed x"),
        ("cf_person_removed_f1", "no person"),
        ("torch_p95_ms", "torch p95"),
        ("onnx_p95_ms", "onnx p95"),
        ("train_s", "train s"),
    ]
    print(
        f"dataset: {args.subjects} simulated subjects (demo protocol), test subject "
        f"S{args.subjects:02d}; {args.epochs} epochs, {args.size}² inputs, seed {args.seed}, "
        f"{args.threads} threads; load average {os.getloadavg()}"
    )
    print(
        "counterfactual windows: "
        + ", ".join(f"{k} {len(v.labels)}" for k, v in sets.items())
        + f" (speed factor {args.speed_factor}; rendered in {render_s:.0f} s)"
    )
    header = f"{'model':<14}" + "".join(f"{title:>12}" for _, title in columns)
    print(header)
    for name, row in rows.items():
        cells = "".join(
            f"{row[key]:>12.3f}" if isinstance(row.get(key), float) else f"{'-':>12}"
            for key, _ in columns
        )
        print(f"{name:<14}{cells}")

    figure = args.figure or args.out / "gradcam_plain_vs_guided.png"
    _figure(dataset, results, spec, figure)
    print(f"grad-CAM figure: {figure}")
    args.out.mkdir(parents=True, exist_ok=True)
    payload = {
        "schema_version": 1,
        "args": {k: str(v) for k, v in vars(args).items()},
        "build_seconds": build_s,
        "load_average": list(os.getloadavg()),
        "counterfactual_windows": {k: len(v.labels) for k, v in sets.items()},
        "models": rows,
    }
    (args.out / "focus.json").write_text(json.dumps(payload, indent=2, default=str))


def _figure(dataset: Path, results: dict[str, Path], spec, target: Path) -> None:
    from walkit_data.decoder.data import load_inputs, load_masks, read_frames, window_index
    from walkit_data.decoder.evaluate import gradcam
    from walkit_data.decoder.plots import plot_gradcam_compare
    from walkit_data.decoder.runtime import as_batch, model_from_checkpoint

    test = window_index(read_frames(dataset), spec.window).split("test")
    masks, valid = load_masks(dataset, test, spec, show_progress=False)
    labels = test.labels
    chosen = []
    for label in range(4):  # two windows of every class, evenly spaced within it
        where = np.flatnonzero(valid & (labels == label))
        if len(where):
            chosen.extend(where[np.linspace(0, len(where) - 1, 2).round().astype(int)].tolist())
    pick = test.select(np.isin(np.arange(len(labels)), chosen))
    inputs = load_inputs(dataset, pick, spec, show_progress=False)
    heat = {}
    for name, out in results.items():
        model, _, _ = model_from_checkpoint(out / "checkpoints" / "best.pt")
        heat[name] = gradcam(model, as_batch(inputs))[0].numpy()
    plot_gradcam_compare(
        inputs,
        masks[np.sort(chosen)],
        heat,
        "grad-CAM on the same test windows (2 per class: STOP, WALK, TR, TL)",
        target,
    )


if __name__ == "__main__":
    main()
