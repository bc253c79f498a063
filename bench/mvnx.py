"""read_mvnx against the PyPI `mvnx` package on the same generated FullBody MVNX files.

Run: `.venv/bin/python bench/mvnx.py [--minutes 2 5] [--repeat 3] [--rss-minutes 1 5]`

For each file (FullBody, MVNX 4, 60 Hz, every channel, namespace on the root as real files have):
- `mvnx.MVNX(path)`: the package parses the whole tree with ElementTree and converts all 14
  channels to float arrays (its constructor always does);
- `read_mvnx(path)`: every channel into float arrays (goal: >= 3x faster);
- `read_mvnx(path, channels=SYNC_CHANNELS, segments=SYNC_SEGMENTS)`: what sync reads
  (footContacts + position, velocity, orientation, angularVelocity of Pelvis, LeftFoot,
  RightFoot) (goal: >= 10x faster);
- the floor: one bare lxml iterparse pass clearing each frame, no number conversion;
- three ways to convert a channel's texts to floats (per-frame np.fromstring, one joined
  np.fromstring, the pyarrow CSV parser read_mvnx uses);
- which real-world variants each reader gets right (position and foot contacts as written).
Then the peak RSS of a fresh process reading a 1-minute and a 5-minute file (flat memory: the
sync read should not grow with the file beyond its float arrays).
"""

from __future__ import annotations

import argparse
import gc
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def mvnx_package():
    """The PyPI `mvnx` module; this script is also named mvnx.py, so drop its folder first."""
    here = Path(__file__).resolve().parent
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != here]
    sys.modules.pop("mvnx", None)
    import mvnx

    assert hasattr(mvnx, "MVNX"), mvnx.__file__
    return mvnx


def _factory():
    sys.path.insert(0, str(ROOT / "tests" / "sync"))
    import mvnx_factory

    return mvnx_factory


def make_file(directory: Path, minutes: float, rate: int = 60) -> Path:
    mf = _factory()
    path = directory / f"fullbody_{minutes:g}min_{rate}hz.mvnx"
    if not path.exists():
        mf.write_mvnx(path, mf.MvnxSpec(n_frames=int(minutes * 60 * rate), frame_rate=rate))
    return path


def interleaved_best(fns: dict[str, Callable[[], object]], repeat: int) -> dict[str, float]:
    """Best wall time of each function, the functions taking turns in every round.

    Taking turns (rather than timing one function `repeat` times, then the next) spreads the
    load of a shared machine over all of them, so the ratios stay fair when it is busy.
    """
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(repeat):
        for name, fn in fns.items():
            gc.collect()
            start = time.perf_counter()
            result = fn()
            best[name] = min(best[name], time.perf_counter() - start)
            del result
    return best


def conversion_methods(path: Path, repeat: int) -> dict[str, float]:
    """Seconds to turn the `position` texts of every frame into floats, three ways."""
    import numpy as np
    from lxml import etree

    from walkit_data.sync.mvnx import _parse_block

    texts: list[str] = []
    for _event, element in etree.iterparse(str(path), events=("end",), tag="{*}position"):
        parent = element.getparent()
        if parent is not None and parent.get("type") == "normal":
            texts.append(element.text or "")
    width = len(texts[0].split())

    def per_frame() -> object:
        return np.stack([np.fromstring(t, sep=" ") for t in texts])

    def joined() -> object:
        return np.fromstring(" ".join(texts), sep=" ").reshape(len(texts), width)

    def arrow() -> object:
        return np.concatenate(
            [_parse_block(texts[i : i + 2048], width, None) for i in range(0, len(texts), 2048)]
        )

    reference = per_frame()
    for fn in (joined, arrow):
        assert np.array_equal(fn(), reference)  # type: ignore[arg-type]
    return interleaved_best(
        {"np.fromstring per frame": per_frame, "join + np.fromstring": joined, "arrow CSV": arrow},
        repeat,
    )


def bare_iterparse(path: Path) -> int:
    from lxml import etree

    count = 0
    for _event, element in etree.iterparse(str(path), events=("end",), tag="{*}frame"):
        count += 1
        element.clear(keep_tail=True)
        parent = element.getparent()
        while element.getprevious() is not None:
            del parent[0]
    return count


def check_same_numbers(path: Path) -> None:
    """Both readers must agree before their speeds mean anything."""
    import numpy as np

    from walkit_data.sync.mvnx import read_mvnx

    ours = read_mvnx(path)
    theirs = mvnx_package().MVNX(str(path))
    for name in ("orientation", "position", "velocity", "footContacts", "centerOfMass"):
        np.testing.assert_array_equal(ours.raw_channel(name), getattr(theirs, name), err_msg=name)


VARIANTS: dict[str, dict[str, object]] = {
    "FullBody v4 (plain)": {},
    "MVNX 3": {"version": 3},
    "no namespace, CRLF": {"namespace": False, "crlf": True},
    "ms=0 on every frame": {"ms_zero": True, "rec_date_ms": False},
    "4 calibration frames (npose)": {"calibration": ("identity", "tpose", "tpose-isb", "npose")},
    "no type attribute": {"type_attribute": False, "calibration_index": "missing"},
    "LowerBody (no sensors)": {"configuration": "LowerBody"},
    "UpperBody": {"configuration": "UpperBody"},
    "contacts in another order": {"contact_order": (3, 0, 2, 1)},
    "velocity not exported": {
        "channels": ("orientation", "position", "acceleration", "footContacts", "centerOfMass")
    },
    "truncated": {"truncate_after_frame": 100},
}


def variant_survey(directory: Path) -> list[tuple[str, str, str]]:
    """Which variants each reader gets right: position and contacts equal to what was written."""
    import numpy as np

    from walkit_data.sync.mvnx import read_mvnx

    mf = _factory()
    pkg = mvnx_package()
    rows = []
    for name, switches in VARIANTS.items():
        path = directory / f"variant_{len(rows)}.mvnx"
        truth = mf.write_mvnx(path, mf.MvnxSpec(n_frames=240, **switches))  # type: ignore[arg-type]
        verdicts = []
        for reader in ("ours", "pkg"):
            try:
                if reader == "ours":
                    rec = read_mvnx(path, allow_truncated=True)
                    position = rec.raw_channel("position")
                    contacts = None if rec.foot_contacts is None else rec.foot_contacts.to_numpy()
                else:
                    theirs = pkg.MVNX(str(path))
                    position = np.asarray(theirs.position, dtype=float)
                    raw = np.asarray(theirs.footContacts, dtype=float)
                    contacts = raw > 0.5 if raw.size else None
                expected_contacts = (
                    None if truth.spec.configuration == "UpperBody" else truth.contacts
                )
                ok = np.array_equal(position, truth.channels["position"]) and (
                    (contacts is None and expected_contacts is None)
                    or (
                        contacts is not None
                        and expected_contacts is not None
                        and np.array_equal(contacts, expected_contacts)
                    )
                )
                verdicts.append("ok" if ok else "WRONG DATA")
            except Exception as exc:
                verdicts.append(f"fails ({type(exc).__name__})")
        rows.append((name, verdicts[0], verdicts[1]))
    return rows


def child_rss(path: Path, mode: str) -> float:
    """Peak RSS (MiB) of a fresh interpreter that reads `path` in `mode`."""
    out = subprocess.run(
        [sys.executable, __file__, "--child", str(path), mode],
        check=True,
        capture_output=True,
        text=True,
    )
    return float(out.stdout.strip().splitlines()[-1])


def run_child(path: Path, mode: str) -> None:
    mvnx = mvnx_package()  # imported in every mode so that all carry the same imports

    from walkit_data.sync.mvnx import SYNC_CHANNELS, SYNC_SEGMENTS, read_mvnx

    if mode == "sync":
        read_mvnx(path, channels=SYNC_CHANNELS, segments=SYNC_SEGMENTS)
    elif mode == "all":
        read_mvnx(path)
    elif mode == "mvnx":
        mvnx.MVNX(str(path))
    elif mode == "imports":
        pass
    # VmHWM, not ru_maxrss: the latter keeps the parent's peak across fork+exec on Linux.
    status = Path("/proc/self/status").read_text()
    hwm = next(line for line in status.splitlines() if line.startswith("VmHWM:"))
    print(float(hwm.split()[1]) / 1024.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, nargs="+", default=[2.0, 5.0])
    parser.add_argument("--rss-minutes", type=float, nargs="+", default=[1.0, 5.0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--keep", type=Path, default=None, help="folder to keep the files in")
    parser.add_argument("--child", nargs=2, metavar=("PATH", "MODE"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        run_child(Path(args.child[0]), args.child[1])
        return

    mvnx = mvnx_package()

    from walkit_data.sync.mvnx import SYNC_CHANNELS, SYNC_SEGMENTS, read_mvnx

    with tempfile.TemporaryDirectory(prefix="bench_mvnx_") as tmp:
        directory = args.keep or Path(tmp)
        directory.mkdir(parents=True, exist_ok=True)
        print(f"{'file':<26} {'MB':>6} {'mvnx pkg':>9} {'all ch.':>8} {'sync ch.':>9} "
              f"{'floor':>7} {'x all':>6} {'x sync':>7} {'sync/floor':>10}")  # fmt: skip
        for minutes in args.minutes:
            path = make_file(directory, minutes)
            size_mb = path.stat().st_size / 1e6
            if minutes == args.minutes[0]:
                check_same_numbers(path)
            repeat = args.repeat if minutes <= 2 else max(1, args.repeat - 1)
            best = interleaved_best(
                {
                    "pkg": lambda p=path: mvnx.MVNX(str(p)),
                    "all": lambda p=path: read_mvnx(p),
                    "sync": lambda p=path: read_mvnx(
                        p, channels=SYNC_CHANNELS, segments=SYNC_SEGMENTS
                    ),
                    "floor": lambda p=path: bare_iterparse(p),
                },
                repeat,
            )
            t_pkg, t_all, t_sync, t_floor = best["pkg"], best["all"], best["sync"], best["floor"]
            print(
                f"{path.name:<26} {size_mb:6.0f} {t_pkg:8.2f}s {t_all:7.2f}s {t_sync:8.2f}s "
                f"{t_floor:6.2f}s {t_pkg / t_all:5.1f}x {t_pkg / t_sync:6.1f}x "
                f"{t_sync / t_floor:9.2f}x"
            )
        path = make_file(directory, args.minutes[0])
        methods = conversion_methods(path, args.repeat)
        print(f"\nnumber conversion of the position channel of {path.name}:")
        slowest = max(methods.values())
        for method, seconds in methods.items():
            print(f"  {method:<26} {seconds:6.3f}s  {slowest / seconds:5.1f}x")
        print(f"\n{'variant (240 frames)':<30} {'read_mvnx':<12} mvnx package")
        for name, ours, theirs in variant_survey(directory):
            print(f"{name:<30} {ours:<12} {theirs}")
        print()
        print(
            f"{'peak RSS (MiB)':<26} {'imports':>8} {'sync ch.':>9} {'all ch.':>8} {'mvnx pkg':>9}"
        )
        for minutes in args.rss_minutes:
            path = make_file(directory, minutes)
            base = child_rss(path, "imports")
            sync = child_rss(path, "sync")
            full = child_rss(path, "all")
            pkg = child_rss(path, "mvnx")
            print(f"{path.name:<26} {base:8.0f} {sync:9.0f} {full:8.0f} {pkg:9.0f}")
        print(
            "\nx all / x sync: mvnx package time divided by read_mvnx time (goals >= 3x, >= 10x);"
            "\nsync/floor: read_mvnx(sync channels) against a bare lxml iterparse pass."
        )


if __name__ == "__main__":
    main()
