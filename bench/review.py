"""Benchmark: the review page in headless Chromium on a 640x480 (the real camera), one-minute trial.

Run: .venv/bin/python bench/review.py [--synced DIR --reports DIR]

Without --synced it simulates one trial (the demo circuits with a 640x480 camera and 20 s standing
phases, about a minute) into bench/out/review/, syncs and labels it (kept, so a rerun starts at
the timing). It then serves it and measures:

- one cached frame fetched 50 times over one keep-alive connection and over a new connection
  each time (the server's send path: a delayed ACK shows as ~40 ms a request on keep-alive);
- page open (cold server), from navigation start to the data loaded, the timeline drawn and the
  first frame decoded;
- 100 steps with the right arrow key, each timed from the keydown to both images (RGB and depth)
  decoded and drawn: once paced (100 ms after each image, a person stepping), once back to back
  from the middle of the trial (after 2 s there, a person looking at the frame they jumped to);
- playback for 5 s at 1x and at 1/2x from the start of the turn: camera frames shown per second
  of video time (the camera's rate, 30, is the goal) and the stalls (waits for a frame).

The goal is a p95 of at most 50 ms per step. Results go to bench/out/review.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

GOAL_MS = 50.0
PLAY_S = 5.0
STEPS = 100
ROOT = Path(__file__).resolve().parents[1]

PROTOCOL = """\
extends = "walkit"
name = "walkit-review-640x480"
description = "demo circuits, 640x480 camera (the real one), 20 s standing (review benchmark)"
repetitions = 1
speeds_mps = [0.7]

[phases]
standing_before_s = 20.0
standing_after_s = 20.0

[camera]
width = 640
height = 480
"""


def _prepare(out: Path) -> tuple[Path, Path]:
    from walkit_data.acquisition.simulate import simulate
    from walkit_data.labelling.pipeline import label_qc
    from walkit_data.sync import sync_acquisition

    out.mkdir(parents=True, exist_ok=True)
    protocol = out / "review640x480.toml"
    protocol.write_text(PROTOCOL, encoding="utf-8")
    simulate(out / "raw", subjects=1, seed=5, protocol_path=protocol, trials=1)
    sync_acquisition(out / "raw", out / "synced")
    label_qc(out / "synced", out / "reports")
    return out / "synced", out / "reports"


def _wait(driver: Any, script: str, timeout_s: float = 120.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = driver.execute_script(f"return {script};")
        if value:
            return value
        time.sleep(0.01)
    raise TimeoutError(script)


def _percentiles(values: list[float]) -> dict[str, float]:
    import numpy as np

    array = np.asarray(values, dtype=float)
    return {
        "n": int(array.size),
        "p50_ms": round(float(np.percentile(array, 50)), 1),
        "p95_ms": round(float(np.percentile(array, 95)), 1),
        "max_ms": round(float(array.max()), 1),
    }


def _steps(driver: Any, *, pause_s: float) -> dict[str, Any]:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    driver.execute_script("walkitReview.metrics.steps = []; walkitReview.metrics.depthSteps = [];")
    for done in range(1, STEPS + 1):
        ActionChains(driver).send_keys(Keys.ARROW_RIGHT).perform()
        _wait(driver, f"walkitReview.metrics.steps.length >= {done}")
        _wait(driver, f"walkitReview.metrics.depthSteps.length >= {done}")
        time.sleep(pause_s)
    metrics = driver.execute_script("return walkitReview.metrics")
    return {
        "pause_s": pause_s,
        "rgb": _percentiles(metrics["steps"]),
        "depth": _percentiles(metrics["depthSteps"]),
    }


def _keep_alive(url: str, path: str, count: int = 50) -> dict[str, float]:
    import http.client
    from urllib.parse import urlsplit

    parts = urlsplit(url)
    times: dict[str, list[float]] = {"keep_alive": [], "new_connection": []}
    connection = http.client.HTTPConnection(parts.hostname, parts.port, timeout=30)
    for _ in range(count + 1):  # the first request decodes the frame: not counted
        started = time.perf_counter()
        connection.request("GET", path)
        connection.getresponse().read()
        times["keep_alive"].append((time.perf_counter() - started) * 1000)
    connection.close()
    for _ in range(count):
        started = time.perf_counter()
        fresh = http.client.HTTPConnection(parts.hostname, parts.port, timeout=30)
        fresh.request("GET", path)
        fresh.getresponse().read()
        fresh.close()
        times["new_connection"].append((time.perf_counter() - started) * 1000)
    times["keep_alive"] = times["keep_alive"][1:]
    return {name: _percentiles(values)["p50_ms"] for name, values in times.items()}


def _playback(driver: Any, speed: float) -> dict[str, Any]:
    driver.execute_script(f"setSpeed({speed}); showFrame(nearestFrame(state.final[1].t) - 30)")
    time.sleep(2.0)  # the frames before the turn are decoded, as after a person's jump
    driver.execute_script("walkitReview.metrics.playback = null; togglePlay()")
    time.sleep(PLAY_S)
    driver.execute_script("togglePlay()")
    played = driver.execute_script("return walkitReview.metrics.playback")
    video_s = played["ms"] / 1000 * speed
    return {
        "speed": speed,
        "frames": played["frames"],
        "wall_s": round(played["ms"] / 1000, 2),
        "frames_per_video_s": round(played["frames"] / video_s, 1),
        "stalls": played["stalls"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--synced", type=Path, default=None)
    parser.add_argument("--reports", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "out")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT / "tests"))
    import pandas as pd

    from labelling.browser import headless_chrome
    from walkit_data.review.server import make_server, running

    if args.synced is None:
        synced, reports = _prepare(args.out / "review")
    else:
        synced, reports = args.synced, args.reports
    trial = sorted(synced.glob("S*/T*/frames.parquet"))[0].parent
    frames = pd.read_parquet(trial / "frames.parquet")
    name = f"{trial.parent.name}/{trial.name}"
    server = make_server(synced, reports, port=0)
    with running(server) as url, headless_chrome() as driver:
        driver.set_window_size(1400, 1000)
        driver.get(f"{url}/review/{name}")
        open_cold = _wait(driver, "window.walkitReview && walkitReview.metrics.openMs")
        size = driver.execute_script(
            "const c = document.getElementById('rgb'); return [c.width, c.height]"
        )
        paced = _steps(driver, pause_s=0.1)
        driver.execute_script("showFrame(Math.floor(state.data.t_ns.length / 2))")
        time.sleep(2.0)  # a person looks at the frame they jumped to
        back_to_back = _steps(driver, pause_s=0.0)
        playback = [_playback(driver, speed) for speed in (1.0, 0.5)]
        fetch = _keep_alive(url, f"/frame/{name}/5.jpg?kind=rgb")  # cached since the first steps
        driver.get(f"{url}/review/{name}")
        open_warm = _wait(driver, "window.walkitReview && walkitReview.metrics.openMs")
    duration_s = (int(frames["t_ns"].iloc[-1]) - int(frames["t_ns"].iloc[0])) / 1e9
    result = {
        "schema_version": 1,
        "trial": name,
        "frames": len(frames),
        "duration_s": round(duration_s, 1),
        "camera": size,
        "page_open_ms": {"cold": round(open_cold, 1), "warm": round(open_warm, 1)},
        "step_paced": paced,
        "step_back_to_back": back_to_back,
        "playback": playback,
        "cached_frame_fetch_p50_ms": fetch,
        "goal_p95_ms": GOAL_MS,
        "cache": {"hits": server.site.frames.cache.hits, "misses": server.site.frames.cache.misses},
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "review.json").write_text(json.dumps(result, indent=2), encoding="utf-8")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
