"""Benchmark: build-balanced at the real camera's size (640×480) against the cost of its PNGs.

In one run, over one simulated subject (protocol walkit-640x480, made first, not timed):

- the floor, on 2 processes (one trial per task): read the bytes of every needed image message
  from the bag (rosbags, raw iteration over the two camera topics), decode each needed image
  once (`cv2.imdecode`), write each output PNG once (`cv2.imwrite`, the same compression
  level; the mask a threshold of the depth, its cost left out). "files": every PNG path of the
  dataset written (what a script that writes each folder's frames does); "distinct": each
  frame's three images written once (the harder floor: no name written twice);
- `walkit-data build-balanced --jobs 2` and `--jobs 1`, each into a new folder, and with
  `--peer-src SRC` the same build from another checkout (e.g. the code before this change);
- a rebuild with nothing changed (every trial reused), cProfiled in this process;
- one worker (`images.write_trial` of the largest trial) cProfiled: decoding, masks, PNG
  encoding, file writing, hashing;
- PNG encoders on a sample of the frames: speed, size, and whether cv2 and Pillow decode them
  to the same pixels (candidates not installed are skipped).

Subject 1 is a train subject (no test or validation subject asked: the study's 5, 8, 11, 15 are
not in a one-subject acquisition): its balanced frames and those around every label change
(transitions/, some frames in both).
Wall seconds on a shared machine move with its load (recorded); CPU seconds show the work.

Run: .venv/bin/python bench/build.py [--trials K] [--work DIR] [--peer-src DIR]
Writes bench/out/build.json.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import resource
import shutil
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out" / "build.json"
PROTOCOL = ROOT / "src" / "walkit_data" / "protocols" / "walkit-640x480.toml"
BUILD_ARGS = ["--no-progress", "--test-subjects", "", "--val-subjects", ""]
COMPRESSION = 1  # build-balanced's default --png-compression


def _options() -> Any:
    from walkit_data.dataset.options import BuildOptions

    return BuildOptions(test_subjects=(), val_subjects=())


def _make_synced(work: Path, trials: int) -> Path:
    from walkit_data.acquisition.simulate import simulate
    from walkit_data.labelling.pipeline import label_qc
    from walkit_data.sync import sync_acquisition

    raw, synced = work / "raw", work / "synced"
    done = work / f"synced-{trials}.done"
    if not done.is_file():
        shutil.rmtree(raw, ignore_errors=True)
        shutil.rmtree(synced, ignore_errors=True)
        simulate(raw, subjects=1, seed=0, jobs=2, trials=trials, protocol_path=PROTOCOL,
                 show_progress=False)  # fmt: skip
        sync_acquisition(raw, synced, jobs=2, show_progress=False)
        label_qc(synced, work / "reports", jobs=2, show_progress=False)  # build reads the labels
        done.write_text("")
    return synced


def _trial_jobs(synced: Path, out: Path) -> list[Any]:
    from walkit_data.dataset.build import _jobs_for, _prepare, discover_trials
    from walkit_data.dataset.selection import plan_balanced

    options = _options()
    sources = [s for s in discover_trials(synced) if s.status == "ok"]
    prepared = {(s.meta.subject, s.meta.trial): _prepare((s, options)) for s in sources}
    plan = plan_balanced([p.candidates for _, p in sorted(prepared.items())], options)
    return [order.job() for order in _jobs_for(plan, prepared, out, options)]


# -- the floor ---------------------------------------------------------------------------------
def _floor_task(job: Any, out: Path, distinct: bool) -> int:
    """Read, decode and write one trial's images the plain way; returns the PNGs written."""
    import cv2
    import numpy as np
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from walkit_data.sync.frames import FrameReader, parse_ref

    outputs: dict[str, list[tuple[str, list[Path]]]] = {}  # ref -> (kind, output paths)
    for frame in job.frames:
        folders = frame.targets[:1] if distinct else frame.targets
        for kind, ref in (("rgb", frame.rgb_ref), ("depth", frame.depth_ref)):
            names = ["rgb"] if kind == "rgb" else ["depth", "mask"]
            for name in names:
                paths = [out / f / name / f"{frame.frame_index:06d}.png" for f in folders]
                outputs.setdefault(ref, []).append((name, paths))
    for entries in outputs.values():
        for _, paths in entries:
            for path in paths:
                path.parent.mkdir(parents=True, exist_ok=True)
    wanted: dict[str, dict[int, str]] = {}
    for ref in outputs:
        parsed = parse_ref(ref)
        wanted.setdefault(str(parsed.topic), {})[int(parsed.number or 0)] = ref
    bag = FrameReader(job.synced_trial).raw_trial / parse_ref(next(iter(outputs))).path
    params = [cv2.IMWRITE_PNG_COMPRESSION, COMPRESSION]
    written = 0
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS1_NOETIC)) as reader:
        connections = [c for c in reader.connections if c.topic in wanted]
        counts = dict.fromkeys(wanted, 0)
        for connection, _, raw in reader.messages(connections=connections):
            number = counts[connection.topic]
            counts[connection.topic] += 1
            ref = wanted[connection.topic].get(number)
            if ref is None:
                continue
            message = reader.deserialize(raw, connection.msgtype)
            data = bytes(message.data)
            if "compressedDepth" in str(message.format):
                data = data[data.find(b"\x89PNG") :]  # a 12-byte header, then a PNG
            buffer = np.frombuffer(data, np.uint8)
            image = cv2.imdecode(buffer, cv2.IMREAD_UNCHANGED)
            for name, paths in outputs[ref]:
                picture = (image > 0).astype(np.uint8) * 255 if name == "mask" else image
                for path in paths:
                    cv2.imwrite(str(path), picture, params)
                    written += 1
    return written


def _floor(jobs: list[Any], out: Path, *, distinct: bool, workers: int = 2) -> dict[str, Any]:
    shutil.rmtree(out, ignore_errors=True)
    started, cpu = time.perf_counter(), _children_cpu()
    with ProcessPoolExecutor(workers) as pool:
        written = sum(pool.map(_floor_task, jobs, [out] * len(jobs), [distinct] * len(jobs)))
    wall = time.perf_counter() - started
    return {"wall_s": round(wall, 2), "cpu_s": round(_children_cpu() - cpu, 2),
            "pngs": written, **_size(out)}  # fmt: skip


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


# -- the builds --------------------------------------------------------------------------------
_MEASURE = (
    "import resource, subprocess, sys, time\n"
    "t = time.perf_counter(); rc = subprocess.run(sys.argv[1:]).returncode\n"
    "u = resource.getrusage(resource.RUSAGE_CHILDREN)\n"
    "print(rc, time.perf_counter() - t, u.ru_utime + u.ru_stime, u.ru_maxrss)\n"
)


def run_build(synced: Path, out: Path, jobs: int, src: Path | None = None) -> dict[str, Any]:
    """One `walkit-data build-balanced` into a new folder: wall, CPU, largest process's RSS."""
    shutil.rmtree(out, ignore_errors=True)
    env = dict(os.environ, PYTHONPATH=str(src or ROOT / "src"))
    command = [sys.executable, "-m", "walkit_data.cli", "build-balanced", str(synced),
               "--out", str(out), "--jobs", str(jobs), *BUILD_ARGS]  # fmt: skip
    result = subprocess.run(
        [sys.executable, "-c", _MEASURE, *command],
        env=env, capture_output=True, text=True, check=True,
    )  # fmt: skip
    rc, wall, cpu, rss = result.stdout.split()[-4:]
    if int(rc) != 0:
        raise SystemExit(f"build-balanced failed: {result.stderr}")
    return {"wall_s": round(float(wall), 2), "cpu_s": round(float(cpu), 2),
            "peak_rss_mib": round(int(rss) / 1024, 1), **_size(out)}  # fmt: skip


def _size(folder: Path) -> dict[str, Any]:
    """Bytes of the PNGs: each inode once (hard links counted once), and over every path."""
    inodes: dict[tuple[int, int], int] = {}
    paths = apparent = 0
    for path in folder.rglob("*.png"):
        if "meta" in path.relative_to(folder).parts[:1]:
            continue
        info = path.stat()
        inodes[(info.st_dev, info.st_ino)] = info.st_size
        paths += 1
        apparent += info.st_size
    return {"png_paths": paths, "png_files": len(inodes), "png_bytes": sum(inodes.values()),
            "png_bytes_all_paths": apparent}  # fmt: skip


# -- profiles ----------------------------------------------------------------------------------
_BUCKETS = {
    "read+decode (FrameReader.read)": ("frames.py", "read"),
    "masks (human_mask)": ("masks.py", "human_mask"),
    "floor fit (background, fit_floor)": ("images.py", "_fit"),
    "PNG encode (encode_png)": ("images.py", "encode_png"),
    "PNG write+link (_ImageFiles.write)": ("images.py", "write"),
    "sha256 of the written bytes": ("~", "<built-in method _hashlib.openssl_sha256>"),
    "prepare (_prepare)": ("build.py", "_prepare"),
    "reuse check (load_record)": ("images.py", "load_record"),
    "plan (plan_balanced)": ("selection.py", "plan_balanced"),
    "metadata (_write_metadata)": ("build.py", "_write_metadata"),
    "  frame tables (write_frame_table)": ("hub.py", "write_frame_table"),
    "  data shards (write_split_shards)": ("hub.py", "write_split_shards"),
    "  card + counts plot": ("card.py", "write_card"),
    "  counts plot": ("card.py", "write_counts_plot"),
    "  manifest (write_manifest_entries)": ("manifest.py", "write_manifest_entries"),
    "  stale files (remove_stale)": ("filelist.py", "remove_stale"),
    "  job of each trial (TrialOrder.job)": ("build.py", "job"),
}


def _profile(call: Any) -> tuple[float, dict[str, float]]:
    profiler = cProfile.Profile()
    started = time.perf_counter()
    profiler.runcall(call)
    wall = time.perf_counter() - started
    stats = pstats.Stats(profiler, stream=io.StringIO())
    found: dict[str, float] = {}
    for (filename, _, name), row in stats.stats.items():  # type: ignore[attr-defined]
        for bucket, (file_end, function) in _BUCKETS.items():
            if name == function and filename.endswith(file_end):
                found[bucket] = found.get(bucket, 0.0) + row[3]  # cumulative seconds
    return wall, {k: round(v, 3) for k, v in found.items()}


def profile_worker(synced: Path, out: Path) -> dict[str, Any]:
    from walkit_data.dataset.images import write_trial

    shutil.rmtree(out, ignore_errors=True)
    jobs = _trial_jobs(synced, out)
    job = max(jobs, key=lambda j: sum(len(f.targets) for f in j.frames))
    wall, buckets = _profile(lambda: write_trial(job))
    return {"trial": job.name, "frames": len(job.frames), "wall_s": round(wall, 2),
            "cumulative_s": buckets}  # fmt: skip


def profile_rebuild(synced: Path, out: Path) -> dict[str, Any]:
    from walkit_data.dataset.build import build_balanced

    def rebuild() -> None:
        build_balanced(synced, out, options=_options(), jobs=1, show_progress=False)

    wall, buckets = _profile(rebuild)
    return {"wall_s": round(wall, 2), "cumulative_s": buckets}


# -- encoders ----------------------------------------------------------------------------------
def _encoders() -> dict[str, Any]:
    import cv2

    from walkit_data.dataset.images import encode_png

    def cv2_png(extra: list[int]) -> Any:
        params = [cv2.IMWRITE_PNG_COMPRESSION, COMPRESSION, *extra]

        def encode(image: Any) -> bytes:
            data = image[:, :, ::-1] if image.ndim == 3 else image
            return bytes(cv2.imencode(".png", data, params)[1])

        return encode

    candidates: dict[str, Any] = {
        "cv2 level 1 (before)": cv2_png([]),
        "cv2 level 1, Sub filter": cv2_png([cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]),
        "cv2 level 1, fast filters": cv2_png(
            [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FAST_FILTERS]
        ),
        "walkit encode_png (Sub + libdeflate 1)": lambda image: encode_png(image, COMPRESSION),
    }
    try:
        from PIL import Image

        def pillow(image: Any) -> bytes:
            buffer = io.BytesIO()
            Image.fromarray(image).save(buffer, format="PNG", compress_level=COMPRESSION)
            return buffer.getvalue()

        candidates["Pillow compress_level 1"] = pillow
    except ImportError:
        pass
    try:
        import imagecodecs

        candidates["imagecodecs png level 1, Sub"] = lambda image: imagecodecs.png_encode(
            image, level=COMPRESSION, filter=imagecodecs.PNG.FILTER.SUB
        )
        candidates["imagecodecs spng level 1"] = lambda image: imagecodecs.spng_encode(
            image, level=COMPRESSION
        )
    except ImportError:
        pass
    return candidates


def _decodes_exactly(data: bytes, image: Any) -> bool:
    import cv2
    import numpy as np
    from PIL import Image

    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if decoded.ndim == 3:
        decoded = decoded[:, :, ::-1]
    pillow = np.asarray(Image.open(io.BytesIO(data)))
    return bool(
        np.array_equal(decoded, image)
        and decoded.dtype == image.dtype
        and np.array_equal(pillow.astype(image.dtype), image)
        and np.array_equal(pillow, image)
    )


def compare_encoders(synced: Path, frames: int = 30, repeats: int = 3) -> dict[str, Any]:
    """ms per image and KiB per image of every candidate, best of `repeats` passes."""
    import numpy as np

    from walkit_data.sync.frames import FrameReader

    trial = sorted(p for p in synced.glob("S*/T*") if p.is_dir())[0]
    import pandas as pd

    table = pd.read_parquet(trial / "frames.parquet").dropna(subset=["rgb_ref", "depth_ref"])
    table = table.iloc[:: max(1, len(table) // frames)][:frames]
    samples: dict[str, list[Any]] = {"rgb": [], "depth": [], "mask": []}
    with FrameReader(trial) as reader:
        for _, image in reader.read(list(table["rgb_ref"]) + list(table["depth_ref"])):
            if image.ndim == 3:
                samples["rgb"].append(image)
            else:
                samples["depth"].append(image)
                samples["mask"].append(((image > 0) & (image < 1500)).astype(np.uint8) * 255)
    results: dict[str, Any] = {}
    for name, encode in _encoders().items():
        entry: dict[str, Any] = {}
        for kind, images in samples.items():
            best = float("inf")
            for _ in range(repeats):
                started = time.perf_counter()
                encoded = [encode(image) for image in images]
                best = min(best, (time.perf_counter() - started) / len(images))
            entry[kind] = {
                "ms": round(best * 1000, 2),
                "kib": round(sum(map(len, encoded)) / len(encoded) / 1024, 1),
                "decodes_exactly": all(map(_decodes_exactly, encoded, images)),
            }
        results[name] = entry
    return results


# -- main --------------------------------------------------------------------------------------
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=4, help="simulated trials of subject 1")
    parser.add_argument("--work", type=Path, default=Path("/tmp/walkit-bench-build"))
    parser.add_argument("--peer-src", type=Path, help="also build with this src/ (e.g. main's)")
    parser.add_argument("--skip-jobs1", action="store_true", help="leave --jobs 1 out")
    args = parser.parse_args()
    work: Path = args.work
    work.mkdir(parents=True, exist_ok=True)
    synced = _make_synced(work, args.trials)
    jobs = _trial_jobs(synced, work / "floor")
    results: dict[str, Any] = {
        "trials": len(jobs),
        "frames": sum(len(job.frames) for job in jobs),
        "load_average_start": os.getloadavg(),
        "cpus": os.cpu_count(),
    }
    print(f"{len(jobs)} trials, {results['frames']} frames at 640x480", flush=True)
    results["floor_files"] = _floor(jobs, work / "floor", distinct=False)
    print("floor, every path:", results["floor_files"], flush=True)
    results["floor_distinct"] = _floor(
        _trial_jobs(synced, work / "floor1"), work / "floor1", distinct=True
    )
    print("floor, each image once:", results["floor_distinct"], flush=True)
    shutil.rmtree(work / "floor1", ignore_errors=True)
    results["build_jobs2"] = run_build(synced, work / "ours2", 2)
    print("build-balanced --jobs 2:", results["build_jobs2"], flush=True)
    if not args.skip_jobs1:
        results["build_jobs1"] = run_build(synced, work / "ours1", 1)
        print("build-balanced --jobs 1:", results["build_jobs1"], flush=True)
        shutil.rmtree(work / "ours1", ignore_errors=True)
    if args.peer_src:
        results["peer_jobs2"] = run_build(synced, work / "peer2", 2, args.peer_src)
        print(f"build-balanced --jobs 2 from {args.peer_src}:", results["peer_jobs2"], flush=True)
        shutil.rmtree(work / "peer2", ignore_errors=True)
    results["rebuild_nothing_changed"] = profile_rebuild(synced, work / "ours2")
    print("rebuild, nothing changed:", results["rebuild_nothing_changed"], flush=True)
    results["worker_profile"] = profile_worker(synced, work / "profile")
    print("one worker:", results["worker_profile"], flush=True)
    shutil.rmtree(work / "profile", ignore_errors=True)
    results["encoders"] = compare_encoders(synced)
    for name, entry in results["encoders"].items():
        print(f"  {name:40s}", "  ".join(f"{k} {v['ms']:6.2f} ms {v['kib']:7.1f} KiB"
                                          f"{'' if v['decodes_exactly'] else ' NOT EXACT'}"
                                          for k, v in entry.items()))  # fmt: skip
    ours = results["build_jobs2"]
    results["ratio_vs_floor_files"] = round(ours["wall_s"] / results["floor_files"]["wall_s"], 3)
    results["ratio_vs_floor_distinct"] = round(
        ours["wall_s"] / results["floor_distinct"]["wall_s"], 3
    )
    results["size_vs_cv2_files"] = round(ours["png_bytes"] / results["floor_files"]["png_bytes"], 3)
    if "build_jobs1" in results:
        results["jobs2_over_jobs1"] = round(ours["wall_s"] / results["build_jobs1"]["wall_s"], 3)
    results["load_average_end"] = os.getloadavg()
    shutil.rmtree(work / "floor", ignore_errors=True)
    for key in ("ratio_vs_floor_files", "ratio_vs_floor_distinct", "size_vs_cv2_files",
                "jobs2_over_jobs1"):  # fmt: skip
        if key in results:
            print(f"{key}: {results[key]}")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(results, indent=2) + "\n")
    print(f"results: {OUT}")


if __name__ == "__main__":
    main()
