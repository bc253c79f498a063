"""A real labelled trial for the review tests: simulate (1 subject, 1 trial), sync, label-qc."""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from pathlib import Path

from walkit_data.acquisition.simulate import simulate
from walkit_data.labelling.pipeline import label_qc
from walkit_data.protocols.loader import default_protocol_path
from walkit_data.sync.pipeline import sync_acquisition


def small_protocol(folder: Path, *, size: int = 64, standing_s: float = 4.0) -> Path:
    """The WALKit protocol with a small camera and short standing phases (a ~20 s trial)."""
    text = default_protocol_path().read_text(encoding="utf-8")
    text = text.replace("width = 160", f"width = {size}").replace(
        "height = 160", f"height = {size}"
    )
    for phase in ("standing_before_s", "standing_after_s"):
        text = text.replace(f"{phase} = 10.0", f"{phase} = {standing_s}")
    path = folder / "review.toml"
    path.write_text(text, encoding="utf-8")
    return path


def make_labelled(root: Path, *, size: int = 64, standing_s: float = 4.0) -> tuple[Path, Path]:
    """raw/, synced/ and reports/ of one simulated trial under `root`: (synced, reports)."""
    protocol = small_protocol(root, size=size, standing_s=standing_s)
    simulate(
        root / "raw", subjects=1, seed=3, protocol_path=protocol, trials=1, show_progress=False
    )
    sync_acquisition(root / "raw", root / "synced", show_progress=False)
    label_qc(root / "synced", root / "reports", jobs=1, show_progress=False)
    return root / "synced", root / "reports"


@functools.cache
def shared_labelled() -> tuple[Path, Path]:
    """One labelled trial per test process (built on first use), removed at exit."""
    root = Path(tempfile.mkdtemp(prefix="walkit-review-"))
    atexit.register(shutil.rmtree, root, True)
    return make_labelled(root)


def copy_labelled(destination: Path) -> tuple[Path, Path]:
    """A private copy of the shared trial (tests that write review.json use their own)."""
    synced, reports = shared_labelled()
    raw = synced.parent / "raw"
    shutil.copytree(raw, destination / "raw", symlinks=True)
    shutil.copytree(synced, destination / "synced", symlinks=True)
    shutil.copytree(reports, destination / "reports", symlinks=True)
    return destination / "synced", destination / "reports"
