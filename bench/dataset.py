"""Benchmark: writing a dataset's frames with 2 workers vs a single-process cv2.imwrite loop.

Both sides do the same work over the same frames (those `build-balanced` writes for the trials:
the balanced selection plus, for test subjects, the whole trials): decode through
`walkit_data.sync.FrameReader`, fit the trial's floor, compute every human mask, and write the
RGB, 16-bit depth and mask PNGs at the same compression level. The peer is the plain loop a
research script would write (`cv2.imwrite`, one process); ours is `images.write_trial` over
`parallel.run_all` with 2 workers (atomic writes, sha256 records for resuming). Goal: >= 1.6x.
Wall and CPU seconds are both printed: on a shared machine the wall ratio is what a user sees,
the CPU seconds show the work done.

It also measures the masks against the simulator's true foreground (mean Dice on clean frames,
flagged share of sun-corrupted ones) and, with --full SYNCED, the time of a whole build.

Run: .venv/bin/python bench/dataset.py [--trials K] [--synced DIR --subjects N] [--full SYNCED]
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _cpu_seconds() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    workers = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + workers.ru_utime + workers.ru_stime


def _make_synced(work: Path, trials: int) -> Path:
    from walkit_data.acquisition.simulate import simulate
    from walkit_data.labelling.pipeline import label_qc
    from walkit_data.sync import sync_acquisition

    raw, synced = work / "raw", work / "synced"
    simulate(raw, subjects=1, seed=0, jobs=2, trials=trials, show_progress=False)
    sync_acquisition(raw, synced, jobs=2, show_progress=False)
    label_qc(synced, work / "reports", jobs=2, show_progress=False)  # build-balanced needs labels
    return synced


def _jobs(synced: Path, out: Path, options):
    from walkit_data.dataset.build import _jobs_for, _prepare, discover_trials
    from walkit_data.dataset.selection import plan_balanced

    sources = [s for s in discover_trials(synced) if s.status == "ok"]
    prepared = {(s.meta.subject, s.meta.trial): _prepare((s, options)) for s in sources}
    plan = plan_balanced([p.candidates for _, p in sorted(prepared.items())], options)
    return [order.job() for order in _jobs_for(plan, prepared, out, options)]


def imwrite_loop(jobs) -> int:
    """The peer: one process, cv2.imwrite of the same three PNGs per frame."""
    import cv2

    from walkit_data.dataset.masks import background_image, fit_floor, human_mask
    from walkit_data.sync import FrameReader

    count = 0
    for job in jobs:
        options = job.masks
        params = [cv2.IMWRITE_PNG_COMPRESSION, job.png_compression]
        sample = [frame.depth_ref for frame in job.frames[: options.background_frames]]
        with FrameReader(Path(job.synced_trial)) as reader:
            depths = [image for _, image in reader.read(sample)]
        floor = fit_floor(background_image(depths)).depth()
        by_ref = {}
        for frame in job.frames:
            by_ref[frame.rgb_ref] = (frame, "rgb")
            by_ref[frame.depth_ref] = (frame, "depth")
        with FrameReader(Path(job.synced_trial)) as reader:
            for ref, image in reader.read(list(by_ref)):
                frame, kind = by_ref[ref]
                images = {"rgb": image[:, :, ::-1]} if kind == "rgb" else {"depth": image}
                if kind == "depth":
                    images["mask"] = human_mask(image, floor, options).mask.astype("uint8") * 255
                for folder in frame.targets:
                    base = Path(job.out) / folder
                    for name, data in images.items():
                        (base / name).mkdir(parents=True, exist_ok=True)
                        cv2.imwrite(str(base / name / f"{frame.frame_index:06d}.png"), data, params)
                        count += 1
    return count


def ours(jobs, workers: int) -> None:
    from walkit_data.dataset.images import write_trial
    from walkit_data.parallel import run_all

    outcomes = run_all(write_trial, jobs, jobs=workers, show_progress=False)
    failed = [o.error for o in outcomes if not o.ok]
    if failed:
        raise SystemExit(f"failed trials: {failed}")


def _timed(func, *args):
    cpu = _cpu_seconds()
    started = time.perf_counter()
    func(*args)
    return time.perf_counter() - started, _cpu_seconds() - cpu


def mask_dice(dataset: Path, raw: Path, subjects: int) -> dict[str, float]:
    """Masks of a built dataset against the simulator's true masks (tests/dataset/sim_truth)."""
    import cv2
    import numpy as np
    import pandas as pd

    sys.path.insert(0, str(ROOT))
    from tests.dataset.sim_truth import true_camera

    from walkit_data.dataset.masks import dice

    tables = [pd.read_parquet(dataset / "data")]  # every split's shards
    tables += [pd.read_parquet(p) for p in sorted(dataset.glob("untrimmed/*/*/frames.parquet"))]
    frames = pd.concat(tables, ignore_index=True).dropna(subset=["mask_path"])
    means, foregrounds, corrupted, flagged, false_flags = [], [], 0, 0, 0
    for (subject, trial), group in frames.groupby(["subject", "trial"]):
        truth = json.loads((raw / subject / trial / "truth.json").read_text())
        if truth["depth_corrupted"]:
            corrupted += len(group)
            flagged += int((~group["mask_valid"]).sum())
            continue
        false_flags += int((~group["mask_valid"]).sum())
        camera = true_camera(subjects, int(subject[1:]), trial)
        for path, rendered in zip(
            group["mask_path"], camera.frames(group["t_ns"].to_numpy()), strict=True
        ):
            mask = cv2.imread(str(dataset / path), cv2.IMREAD_UNCHANGED) > 0
            mean, foreground = dice(mask, rendered.mask)
            means.append(mean)
            foregrounds.append(foreground)
    return {
        "clean_frames": len(means),
        "mean_dice": float(np.mean(means)) if means else float("nan"),
        "foreground_dice": float(np.mean(foregrounds)) if foregrounds else float("nan"),
        "p5_mean_dice": float(np.percentile(means, 5)) if means else float("nan"),
        "clean_flagged": false_flags,
        "corrupted_frames": corrupted,
        "corrupted_flagged": flagged,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=4, help="simulated trials (subject 1)")
    parser.add_argument("--synced", type=Path, help="use this synced/ instead of simulating")
    parser.add_argument("--subjects", type=int, default=1, help="subjects of --synced's raw/")
    parser.add_argument("--full", type=Path, help="also time a whole build of this synced/")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()

    from walkit_data.dataset.build import build_balanced
    from walkit_data.dataset.options import BuildOptions

    work = ROOT / "bench/out/dataset"
    work.mkdir(parents=True, exist_ok=True)
    synced = args.synced or _make_synced(work, args.trials)
    options = BuildOptions(test_subjects=(1,), val_subjects=())
    peer_out, our_out = work / "peer", work / "ours"
    for folder in (peer_out, our_out):
        shutil.rmtree(folder, ignore_errors=True)
    jobs = _jobs(synced, our_out, options)
    peer_jobs = _jobs(synced, peer_out, options)
    frames = sum(len(job.frames) for job in jobs)
    files = sum(3 * len(frame.targets) for job in jobs for frame in job.frames)

    peer_wall, peer_cpu = _timed(imwrite_loop, peer_jobs)
    our_wall, our_cpu = _timed(ours, jobs, args.jobs)
    shutil.rmtree(our_out, ignore_errors=True)
    one_wall, one_cpu = _timed(ours, _jobs(synced, our_out, options), 1)
    print(f"{len(jobs)} trials, {frames} frames, {files} PNG files (compression 1)")
    print(f"{'':34s} {'wall s':>8s} {'cpu s':>8s} {'frames/s':>9s}")
    for name, wall, cpu in (
        ("cv2.imwrite loop, 1 process", peer_wall, peer_cpu),
        (f"write_trial, {args.jobs} workers", our_wall, our_cpu),
        ("write_trial, 1 process", one_wall, one_cpu),
    ):
        print(f"{name:34s} {wall:8.2f} {cpu:8.2f} {frames / wall:9.1f}")
    print(
        f"ratio (peer wall / ours wall, {args.jobs} workers): {peer_wall / our_wall:.2f}x "
        "(goal >= 1.6x)"
    )
    results: dict[str, object] = {
        "trials": len(jobs),
        "frames": frames,
        "png_files": files,
        "peer_wall_s": peer_wall,
        "peer_cpu_s": peer_cpu,
        "ours_wall_s": our_wall,
        "ours_cpu_s": our_cpu,
        "ours_1_process_wall_s": one_wall,
        "ratio": peer_wall / our_wall,
    }

    started = time.perf_counter()
    build = build_balanced(
        synced, work / "dataset", options=options, jobs=args.jobs, show_progress=False
    )
    print(
        f"build-balanced of {synced}: {build.sequences} sequences, {build.frames} frames, "
        f"untrimmed {build.untrimmed_frames} frames, {time.perf_counter() - started:.1f} s"
    )
    results["build_s"] = time.perf_counter() - started
    raw = synced.parent / "raw"
    if raw.is_dir():
        results["masks"] = mask_dice(work / "dataset", raw, args.subjects)
        print("masks vs simulator truth:", json.dumps(results["masks"]))
    if args.full:
        started = time.perf_counter()
        cpu = _cpu_seconds()
        summary = build_balanced(args.full, work / "full", jobs=args.jobs, show_progress=True)
        print(
            f"full build of {args.full}: {time.perf_counter() - started:.1f} s wall, "
            f"{_cpu_seconds() - cpu:.1f} s cpu: {summary.sequences} sequences, "
            f"{summary.frames} frames, windows {summary.windows}, per class {summary.per_class}"
        )
        results["full_build_s"] = time.perf_counter() - started
    (work / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    print(f"results: {work / 'results.json'}")


if __name__ == "__main__":
    main()
