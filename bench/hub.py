"""Benchmark: `datasets.load_dataset` on built dataset/ folders, cold and warm, with file counts.

For each DATASET folder (one fresh subprocess each, so the Hugging Face caches are empty and set
before `datasets` is imported): the import of `datasets`, the first `load_dataset(str(path))`
(cold: Parquet converted into a new HF_DATASETS_CACHE) and the second (warm: the Arrow cache
reused); each split's rows against the Parquet row counts of data/<split>-*.parquet; that `label`
is a ClassLabel with the contract's class names; and, where the shards embed the images (the
hub's `Image` feature), that the first row of each split decodes. Every config of the card
(balanced, transitions, untrimmed) is loaded cold and warm; its rows per split are checked
against the Parquet files its card entry reads (the patterns resolved with huggingface_hub's
`filter_repo_objects`), whose count and sizes are reported; where the build embeds images,
every config must give the Image columns. The folder's files are counted (all, Parquet, data/
shards, PNG) with their sizes, every data/ shard is listed with its size and rows (the hub
wants shards of a sensible size, issue 16, not one huge file), and so are the files
`walkit-data dataset push` would upload (`hub.upload_patterns` through the same filter).
Goal (issue 16): the demo's cold load under 2 s. The load average is recorded: on a shared
machine it moves the numbers.

Run: .venv/bin/python bench/hub.py DATASET [DATASET...] [--cache DIR] [--out FILE]
Writes bench/out/hub.json.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from walkit_data.contracts import HUB_SPLITS

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out" / "hub.json"
GOAL_COLD_S = 2.0  # the demo's load_dataset (issue 16)

# Run in a fresh interpreter: argv[1] the dataset; prints one JSON object. Every config of the
# card is loaded twice (cold: converted into the new cache; warm: the Arrow cache reused).
_LOADER = r"""
import json, sys, time
started = time.perf_counter()
import datasets
import_s = time.perf_counter() - started
path = sys.argv[1]


def load(config):
    timings = []
    for _ in range(2):
        started = time.perf_counter()
        splits = datasets.load_dataset(path, config)
        timings.append(time.perf_counter() - started)
    parts = {}
    for name, split in splits.items():
        label = split.features.get("label")
        images = [k for k, f in split.features.items() if isinstance(f, datasets.Image)]
        decoded = {}
        if images and split.num_rows:
            row = split[0]
            decoded = {k: [row[k].mode, *row[k].size] for k in images if row[k] is not None}
        parts[name] = {
            "rows": split.num_rows,
            "label_names": label.names if isinstance(label, datasets.ClassLabel) else None,
            "image_columns": images,
            "decoded_first_row": decoded,
        }
    return {"cold_s": timings[0], "warm_s": timings[1], "splits": parts}


balanced = load(None)
result = {"import_s": import_s, **balanced, "configs": {}}
for config in datasets.get_dataset_config_names(path):
    loaded = balanced if config == "balanced" else load(config)
    rows = {name: part["rows"] for name, part in loaded["splits"].items()}
    result["configs"][config] = {**loaded, "rows": rows}
print(json.dumps(result))
"""


def _files(root: Path) -> dict[str, Any]:
    """Counts and bytes of the folder's files: all, Parquet, data/ shards, PNG."""
    counts = {"all": [0, 0], "parquet": [0, 0], "shards": [0, 0], "png": [0, 0]}
    for path in root.rglob("*"):
        if not path.is_file():
            continue
        size = path.stat().st_size
        kinds = ["all"]
        if path.suffix == ".parquet":
            kinds.append("parquet")
            if path.parent == root / "data":
                kinds.append("shards")
        elif path.suffix == ".png":
            kinds.append("png")
        for kind in kinds:
            counts[kind][0] += 1
            counts[kind][1] += size
    return {kind: {"files": n, "bytes": size} for kind, (n, size) in counts.items()}


def _shards(root: Path) -> list[dict[str, Any]]:
    """Every data/*.parquet shard: name, hub split, bytes and rows (Parquet metadata)."""
    import pyarrow.parquet as pq

    listed = []
    for path in sorted((root / "data").glob("*.parquet")):
        listed.append(
            {
                "name": path.name,
                "split": path.name.split("-", 1)[0],
                "bytes": path.stat().st_size,
                "rows": pq.ParquetFile(path).metadata.num_rows,
            }
        )
    return listed


def _card_configs(root: Path) -> dict[str, dict[str, list[str]]]:
    """config -> hub split -> the `data_files` patterns or paths the card's YAML lists."""
    import yaml

    header = yaml.safe_load((root / "README.md").read_text().split("---\n", 2)[1])
    listed: dict[str, dict[str, list[str]]] = {}
    for config in header.get("configs", []):
        for entry in config.get("data_files", []):
            paths = entry["path"]
            listed.setdefault(config["config_name"], {})[entry["split"]] = (
                [paths] if isinstance(paths, str) else list(paths)
            )
    return listed


def _relative_files(root: Path) -> list[str]:
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())


def _config_files(root: Path) -> dict[str, list[dict[str, Any]]]:
    """Per config, the Parquet files its card entry reads (patterns resolved with the hub's
    own matcher): name, hub split, bytes and rows."""
    import pyarrow.parquet as pq
    from huggingface_hub.utils import filter_repo_objects

    files = _relative_files(root)
    listed: dict[str, list[dict[str, Any]]] = {}
    for config, by_split in _card_configs(root).items():
        for split, patterns in by_split.items():
            for name in filter_repo_objects(files, allow_patterns=patterns):
                listed.setdefault(config, []).append(
                    {
                        "name": name,
                        "split": split,
                        "bytes": (root / name).stat().st_size,
                        "rows": pq.ParquetFile(root / name).metadata.num_rows,
                    }
                )
    return listed


def _pushed(root: Path) -> dict[str, Any]:
    """What `walkit-data dataset push` would upload: upload_patterns through the hub's filter."""
    from huggingface_hub.utils import filter_repo_objects

    from walkit_data.dataset.hub import upload_patterns

    allow, ignore = upload_patterns(root)
    names = list(
        filter_repo_objects(_relative_files(root), allow_patterns=allow, ignore_patterns=ignore)
    )
    return {
        "files": len(names),
        "bytes": sum((root / name).stat().st_size for name in names),
        "png": sum(name.endswith(".png") for name in names),
        "allow_patterns": allow,
    }


def _load(root: Path, cache: Path) -> dict[str, Any]:
    """The loader's measurements in a fresh interpreter with empty caches under `cache`."""
    env = {
        **os.environ,
        "HF_HOME": str(cache / "home"),
        "HF_DATASETS_CACHE": str(cache / "datasets"),
        "HF_HUB_OFFLINE": "1",  # nothing is fetched: a local folder
    }
    result = subprocess.run(
        [sys.executable, "-c", _LOADER, str(root)],
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    if result.returncode != 0:
        raise SystemExit(f"load_dataset({str(root)!r}) failed:\n{result.stderr}")
    loaded: dict[str, Any] = json.loads(result.stdout.strip().splitlines()[-1])
    loaded["cache_bytes"] = sum(p.stat().st_size for p in cache.rglob("*") if p.is_file())
    return loaded


def measure(root: Path, cache_root: Path) -> dict[str, Any]:
    """Files, shards and load times of one dataset folder, with its consistency checks."""
    from walkit_data.contracts import CLASS_NAMES

    cache = Path(tempfile.mkdtemp(prefix="walkit-hub-", dir=cache_root))
    try:
        loaded = _load(root, cache)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    shards = _shards(root)
    parquet_rows = {s: sum(x["rows"] for x in shards if x["split"] == s) for s in HUB_SPLITS}
    splits = loaded["splits"]
    embedded = any(part["image_columns"] for part in splits.values())
    config_files = _config_files(root)
    for name, config in loaded["configs"].items():
        config["files"] = len(config_files.get(name, []))
        config["file_bytes"] = sum(f["bytes"] for f in config_files.get(name, []))
    checks = {
        "config_rows_equal_parquet": all(
            config["rows"]
            == {
                s: sum(f["rows"] for f in config_files.get(name, []) if f["split"] == s)
                for s in config["rows"]
            }
            for name, config in loaded["configs"].items()
        ),
        "configs_decode_images": (not embedded)
        or all(
            set(part["image_columns"]) == {"rgb", "depth", "mask"}
            for config in loaded["configs"].values()
            for part in config["splits"].values()
        ),
        "rows_equal_parquet": all(
            splits.get(s, {}).get("rows", 0) == parquet_rows[s] for s in HUB_SPLITS
        ),
        "no_empty_split": all(part["rows"] > 0 for part in splits.values()),
        "label_is_classlabel": all(
            part["label_names"] == list(CLASS_NAMES) for part in splits.values()
        ),
        "images_decode": (not embedded)
        or all(len(part["decoded_first_row"]) == 3 for part in splits.values()),
    }
    return {
        "dataset": str(root),
        "embedded_images": embedded,
        "files": _files(root),
        "shards": shards,
        "config_files": config_files,
        "push": _pushed(root),
        "parquet_rows": parquet_rows,
        **loaded,
        "checks": checks,
    }


def _mb(size: int) -> str:
    return f"{size / 1e6:,.1f} MB" if size >= 1e6 else f"{size / 1e3:,.1f} kB"


def _print(result: dict[str, Any]) -> None:
    files = result["files"]
    rows = ", ".join(f"{name} {part['rows']}" for name, part in result["splits"].items())
    print(f"{result['dataset']} (images embedded: {result['embedded_images']})")
    print(
        f"  load_dataset: cold {result['cold_s']:.2f} s, warm {result['warm_s']:.2f} s "
        f"(import datasets {result['import_s']:.2f} s; cache {_mb(result['cache_bytes'])})"
    )
    print(f"  rows: {rows}")
    for name, config in result["configs"].items():
        counts = ", ".join(f"{split} {n}" for split, n in config["rows"].items())
        sizes = [f["bytes"] for f in result["config_files"].get(name, [])] or [0]
        print(
            f"  config {name}: {counts}; cold {config['cold_s']:.2f} s, warm "
            f"{config['warm_s']:.2f} s; {config['files']} files {_mb(config['file_bytes'])} "
            f"({_mb(min(sizes))} .. {_mb(max(sizes))})"
        )
    push = result["push"]
    print(f"  push uploads {push['files']:,} files, {_mb(push['bytes'])} ({push['png']:,} PNG)")
    for kind in ("all", "parquet", "shards", "png"):
        print(f"  {kind:>8} files: {files[kind]['files']:>8,}  {_mb(files[kind]['bytes']):>12}")
    sizes = [shard["bytes"] for shard in result["shards"]]
    print(
        f"  {len(sizes)} shards, {_mb(min(sizes))} .. {_mb(max(sizes))}: "
        + ", ".join(f"{s['name']} {_mb(s['bytes'])} ({s['rows']} rows)" for s in result["shards"])
    )
    failed = [name for name, ok in result["checks"].items() if not ok]
    print(f"  checks: {'all pass' if not failed else 'FAILED ' + ', '.join(failed)}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("datasets", type=Path, nargs="+", help="Built dataset/ folders.")
    parser.add_argument("--cache", type=Path, default=None, help="Where the HF caches go (tmp).")
    parser.add_argument("--out", type=Path, default=OUT, help=f"JSON output (default {OUT}).")
    args = parser.parse_args(argv)
    cache_root = args.cache or Path(tempfile.gettempdir())
    cache_root.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()
    results = [measure(path.resolve(), cache_root) for path in args.datasets]
    for result in results:
        _print(result)
    report = {
        "cpus": os.cpu_count(),
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "goal": f"demo cold load_dataset < {GOAL_COLD_S} s",
        "datasets": results,
    }
    print(f"load average before {load_before}, after {report['load_average_after']}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0 if all(all(r["checks"].values()) for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
