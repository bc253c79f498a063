"""Exit codes and one-line errors of every stage command (issue 11, point 7).

0 all ok, 1 trials failed, input invalid or the disk refused a write, 2 usage (options, input
paths that do not exist), 130 Ctrl-C (tests/dataset/test_worker_death.py). Full and read-only
output folders are real small tmpfs mounts (skipped where mounting is not permitted), a denied
folder a real permission denial; a rerun after each fault gives the undisturbed run's files.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from shared_acquisition import Acquisition as Tiny
from walkit_data.cli import main
from walkit_data.labelling.pipeline import label_qc
from walkit_data.sync import sync_acquisition

CLI = [sys.executable, "-m", "walkit_data.cli"]
FULL_SIZE = "100k"  # smaller than any stage's output of two 64x48 trials
ROOMY_SIZE = "64m"
NOBODY = 65534


def _hashes(root: Path) -> dict[str, str]:
    return {
        str(path.relative_to(root)): hashlib.sha256(path.read_bytes()).hexdigest()
        for path in sorted(root.rglob("*"))
        if path.is_file()
    }


def _lines(text: str) -> list[str]:
    return [line.strip() for line in text.splitlines() if line.strip()]


def _squeezed(text: str) -> str:
    """`text` without white space and the frame of click's error panel, which wraps lines."""
    return re.sub(r"[\s│╭╮╰╯─]+", "", text)


def _cli(*args: str | Path, **kwargs: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(  # type: ignore[call-overload, no-any-return]
        [*CLI, *map(str, args)], capture_output=True, text=True, check=False, **kwargs
    )


@dataclass
class Acquisition:
    root: Path
    protocol: Path
    references: dict[str, dict[str, str]]  # stage -> hashes of its undisturbed output

    def command(self, stage: str, out: Path) -> list[str]:
        """The CLI arguments running `stage` on this acquisition into `out` with two workers."""
        root = self.root
        return {
            "simulate": ["simulate", "--subjects", "1", "--trials", "2", "--protocol",
                         str(self.protocol), "--out", str(out), "-j", "2"],
            "sync": ["sync", str(root / "raw"), "--out", str(out), "-q", "-j", "2"],
            "label-qc": ["label-qc", str(root / "synced"), "--out", str(out), "-j", "2"],
            "build-balanced": ["build-balanced", str(root / "synced"), "--out", str(out),
                               "-j", "2", "--test-subjects", "1", "--val-subjects", "",
                               "--no-progress"],
        }[stage]  # fmt: skip


STAGES = ("simulate", "sync", "label-qc", "build-balanced")


@pytest.fixture(scope="module")
def acquisition(
    tiny_raw: Tiny, small_protocol: Path, tmp_path_factory: pytest.TempPathFactory
) -> Acquisition:
    """One simulated subject, two trials (the shared tiny raw/, which `simulate` with
    small_protocol writes), through every stage: the undisturbed outputs."""
    root = tmp_path_factory.mktemp("acquisition")
    tiny_raw.copy(root)
    sync_acquisition(root / "raw", root / "synced", show_progress=False)
    references = {"simulate": _hashes(root / "raw"), "sync": _hashes(root / "synced")}
    label_qc(root / "synced", root / "reports", show_progress=False)
    references["label-qc"] = _hashes(root / "reports")
    acquisition = Acquisition(root, small_protocol, references)
    built = _cli(*acquisition.command("build-balanced", root / "dataset"))
    assert built.returncode == 0, built.stderr
    references["build-balanced"] = _hashes(root / "dataset")
    return acquisition


@contextlib.contextmanager
def _tmpfs(folder: Path, size: str, *, read_only: bool = False) -> Iterator[Path]:
    """A small tmpfs mounted on `folder` (skips the test where mounting is not permitted)."""
    if shutil.which("mount") is None or os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root and mount(8)")
    folder.mkdir(parents=True, exist_ok=True)
    options = f"size={size}" + (",ro" if read_only else "")
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], check=True)


def _out_folder(acquisition: Acquisition, stage: str) -> Path:
    # Beside the reference outputs, at the same depth: sync.json's relative raw_trial paths and
    # the dataset's relative references then match the undisturbed run's byte for byte.
    return acquisition.root / f"{stage}-faulty"


@pytest.mark.parametrize("stage", STAGES)
def test_read_only_then_full_output_is_one_line_each_and_a_rerun_completes(
    acquisition: Acquisition, stage: str
) -> None:
    out = _out_folder(acquisition, stage)
    with _tmpfs(out, FULL_SIZE, read_only=True):
        read_only = _cli(*acquisition.command(stage, out))
        assert read_only.returncode == 1
        assert "Traceback" not in read_only.stderr
        last = _lines(read_only.stderr)[-1]
        assert re.fullmatch(rf"error: read-only file system: {re.escape(str(out))}/\S+", last), last

        subprocess.run(["mount", "-o", "remount,rw", str(out)], check=True)
        full = _cli(*acquisition.command(stage, out))
        assert full.returncode == 1, full.stderr
        assert "Traceback" not in full.stderr
        last = _lines(full.stderr)[-1]
        assert re.fullmatch(
            rf"error: no space left on {re.escape(str(out))}(/\S+)?: [\d.]+ k?B free"
            r"(, needs about [\d.]+ [kMG]?B for the images)?",
            last,
        ), last

        subprocess.run(["mount", "-o", f"remount,size={ROOMY_SIZE}", str(out)], check=True)
        rerun = _cli(*acquisition.command(stage, out))
        assert rerun.returncode == 0, rerun.stderr
        assert _hashes(out) == acquisition.references[stage]


def test_verbose_shows_the_traceback_before_the_line(acquisition: Acquisition) -> None:
    out = _out_folder(acquisition, "sync")
    with _tmpfs(out, "1m", read_only=True):
        result = _cli("--verbose", *acquisition.command("sync", out / "out"))
    assert result.returncode == 1
    assert "Traceback" in result.stderr and "OSError" in result.stderr
    assert _lines(result.stderr)[-1] == f"error: read-only file system: {out / 'out'}"


def test_permission_denied_is_one_line_naming_the_path(small_protocol: Path) -> None:
    # Root writes anywhere: run the stage as nobody, in a folder nobody may not write into.
    scratch = Path(tempfile.mkdtemp(prefix="walkit-denied-"))
    try:
        scratch.chmod(0o755)
        protocol = scratch / "protocol.toml"
        protocol.write_text(small_protocol.read_text())
        protocol.chmod(0o644)
        denied = scratch / "denied"
        denied.mkdir(mode=0o555)
        command = [*CLI, "simulate", "--subjects", "1", "--trials", "2", "--protocol",
                   str(protocol), "--out", str(denied / "raw"), "-j", "2"]  # fmt: skip
        if os.geteuid() == 0:
            if shutil.which("setpriv") is None:
                pytest.skip("running a stage as nobody needs setpriv(1)")
            command = ["setpriv", f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups",
                       *command]  # fmt: skip
        result = subprocess.run(
            command, capture_output=True, text=True, check=False,
            env={**os.environ, "HOME": str(scratch), "MPLCONFIGDIR": str(scratch)},
        )  # fmt: skip
    finally:
        shutil.rmtree(scratch)
    assert result.returncode == 1, result.stderr
    assert "Traceback" not in result.stderr
    assert _lines(result.stderr)[-1] == f"error: permission denied: {denied / 'raw'}"


def _run_main(argv: list[str], monkeypatch: pytest.MonkeyPatch) -> int:
    monkeypatch.setattr(sys, "argv", ["walkit-data", *argv])
    with pytest.raises(SystemExit) as exit_info:
        main()
    code = exit_info.value.code
    assert isinstance(code, int)
    return code


BUILD_FIRST = "run `walkit-data build-balanced` first"
MISSING_INPUTS = [
    (["sync", "{missing}", "--out", "{tmp}/synced"], "run `walkit-data simulate"),
    (["label-qc", "{missing}", "--out", "{tmp}/reports"], "run `walkit-data sync`"),
    (["build-balanced", "{missing}", "--out", "{tmp}/dataset"], "run `walkit-data sync`"),
    (["dataset", "verify", "{missing}"], BUILD_FIRST),
    (["decoder", "train", "{missing}", "--out", "{tmp}/results"], BUILD_FIRST),
    (["decoder", "evaluate", "{missing}", "--out", "{tmp}/results"], BUILD_FIRST),
    (["decoder", "online", "{missing}", "--out", "{tmp}/results"], BUILD_FIRST),
    (["simulate", "--protocol", "{missing}", "--out", "{tmp}/raw"], "does not exist"),
    (["plan", "-c", "right-tight", "--speed", "1", "-p", "{missing}"], "does not exist"),
    (["protocol", "show", "-p", "{missing}"], "does not exist"),
    (["label-qc", "{tmp}", "--thresholds", "{missing}"], "does not exist"),
]


@pytest.mark.parametrize(("argv", "says"), MISSING_INPUTS, ids=lambda v: "-".join(v[:2]))
def test_a_missing_input_is_a_usage_error(
    argv: list[str], says: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:  # type: ignore[no-untyped-def]
    missing = tmp_path / "nowhere"
    argv = [arg.format(missing=missing, tmp=tmp_path) for arg in argv]
    assert _run_main(argv, monkeypatch) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert _squeezed(says) in _squeezed(err) and "nowhere" in _squeezed(err)
    assert not (tmp_path / "synced").exists() and not (tmp_path / "raw").exists()


USAGE_ERRORS = [
    ["simulate", "--seed", "-1", "--out", "{tmp}/raw"],
    ["simulate", "--subjects", "0", "--out", "{tmp}/raw"],
    ["simulate", "--jobs", "0", "--out", "{tmp}/raw"],
    ["simulate", "--trials", "0", "--out", "{tmp}/raw"],
    ["simulate", "--format", "zip", "--out", "{tmp}/raw"],
    ["plan", "-c", "right-tight", "--speed", "1", "--seed", "-1", "--out", "{tmp}/plan"],
    ["plan", "-c", "nowhere-circuit", "--speed", "1", "--out", "{tmp}/plan"],
    ["plan", "-c", "right-tight", "--speed", "-1", "--out", "{tmp}/plan"],
    ["protocol", "schedule", "-s", "1", "--seed", "-1"],
    ["build-balanced", "{tmp}", "--seed", "-1", "--out", "{tmp}/dataset"],
    ["build-balanced", "{tmp}", "--jobs", "0", "--out", "{tmp}/dataset"],
    ["decoder", "train", "{tmp}", "--seed", "-1", "--out", "{tmp}/results"],
    ["demo", "--seed", "-1", "--out", "{tmp}/demo"],
    ["label-qc", "{tmp}", "--fail-on", "never"],
]


@pytest.mark.parametrize("argv", USAGE_ERRORS, ids=lambda v: "-".join(v[:3]))
def test_bad_options_are_usage_errors_without_traceback(
    argv: list[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:  # type: ignore[no-untyped-def]
    argv = [arg.format(tmp=tmp_path) for arg in argv]
    assert _run_main(argv, monkeypatch) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "Invalid value" in err
    assert sorted(tmp_path.iterdir()) == []  # nothing written


def test_an_unexpected_error_is_one_line_and_verbose_adds_the_traceback(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:  # type: ignore[no-untyped-def]
    import walkit_data.acquisition.planner as planner

    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("the planner broke")

    monkeypatch.setattr(planner, "plan_trajectory", broken)
    argv = ["plan", "-c", "right-tight", "--speed", "1", "--out", str(tmp_path / "plan")]
    assert _run_main(argv, monkeypatch) == 1
    err = capsys.readouterr().err
    assert _lines(err) == [
        "error: RuntimeError: the planner broke (rerun with --verbose for the traceback)"
    ]
    assert _run_main(["--verbose", *argv], monkeypatch) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err
    assert _lines(err)[-1] == "error: RuntimeError: the planner broke"


def test_an_output_that_is_a_file_is_refused_and_kept(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:  # type: ignore[no-untyped-def]
    taken = tmp_path / "plan"
    taken.write_text("a file where the plan's folder goes")
    argv = ["plan", "-c", "right-tight", "--speed", "1", "--out", str(taken)]
    assert _run_main(argv, monkeypatch) == 2
    assert _lines(capsys.readouterr().err) == [
        f"error: {taken}: is a file, not a folder; choose another --out"
    ]
    assert taken.read_text() == "a file where the plan's folder goes"
