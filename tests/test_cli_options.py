"""The command line's shared options (issue 12): one --jobs default, one --quiet, choices checked
before any heavy import, defaults from the stages' options, --version."""

from __future__ import annotations

import ast
import inspect
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any, get_args

import pytest
import typer

from walkit_data import __version__
from walkit_data.cli import app
from walkit_data.commands.dataset import _build_options
from walkit_data.commands.options import DEFAULT_JOBS
from walkit_data.contracts import SPLITS
from walkit_data.dataset.options import BuildOptions

ROOT = Path(__file__).resolve().parents[1]
ROOT_COMMAND = typer.main.get_command(app)
_BUILD_PARAMETERS = list(inspect.signature(_build_options).parameters)
WITH_PROGRESS = [
    "simulate",
    "sync",
    "label-qc",
    "build-balanced",
    "export lerobot",
    "export mcap",
    "decoder train",
    "decoder evaluate",
    "decoder online",
    "demo",
]
WITH_JOBS = ["simulate", "sync", "label-qc", "build-balanced", "export lerobot", "export mcap"]
# Modules that take seconds to import, or pull in torch: a usage error must come before them.
HEAVY = ["torch", "walkit_data.decoder.train", "walkit_data.dataset.build",
         "walkit_data.labelling.pipeline", "walkit_data.sync.pipeline",
         "walkit_data.acquisition.simulate"]  # fmt: skip


def _command(path: str) -> Any:
    """The click command of `walkit-data PATH` (typer's own click, hence no click types here)."""
    command: Any = ROOT_COMMAND
    for name in path.split():
        command = command.get_command(typer.Context(command), name)
        assert command is not None, path
    return command


def _parsed(path: str, args: list[str]) -> dict[str, Any]:
    """The values `args` give the command's parameters (parsed, no callback run)."""
    command = _command(path)
    with command.make_context(path, args, resilient_parsing=True) as context:
        return dict(context.params)


def _cli_in_fresh_process(args: list[str]) -> tuple[int, str, list[str]]:
    """Exit status, stderr and the heavy modules imported by running the CLI on `args`."""
    script = (
        "import sys\n"
        "from walkit_data.cli import _run\n"
        f"sys.argv = ['walkit-data', *{args!r}]\n"
        "code = _run()\n"
        f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))\n"
        "sys.exit(code)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=False
    )
    imported = ast.literal_eval(done.stdout.strip().splitlines()[-1])
    return done.returncode, done.stderr, imported


BAD_CHOICES = [
    (["decoder", "train", "{tmp}", "--model", "nonsense"], ["fast", "resnet50"]),
    (["decoder", "train", "{tmp}", "--input", "sum"], ["add", "dif"]),
    (["decoder", "train", "{tmp}", "--optimizer", "adam"], ["adamw", "sgd"]),
    (["decoder", "online", "{tmp}", "--split", "validation"], ["train", "val", "test"]),
    (["label-qc", "{tmp}", "--fail-on", "never"], ["warn", "fail"]),
    (["build-balanced", "{tmp}", "--mask-roi", "crop", "-o", "{tmp}/ds"], ["full", "reference"]),
    (["simulate", "--format", "zip", "--out", "{tmp}/raw"], ["rosbag1", "mcap"]),
]  # fmt: skip


@pytest.mark.parametrize(("argv", "choices"), BAD_CHOICES, ids=lambda v: "-".join(v[:2]))
def test_a_bad_choice_is_a_usage_error_naming_the_choices_before_heavy_imports(
    argv: list[str], choices: list[str], tmp_path: Path
) -> None:
    code, err, imported = _cli_in_fresh_process([a.format(tmp=tmp_path) for a in argv])
    assert code == 2, err
    assert "Invalid value" in err and "Traceback" not in err
    assert all(f"'{choice}'" in err for choice in choices), err
    assert imported == []
    assert sorted(tmp_path.iterdir()) == []  # nothing written


def test_version_prints_the_installed_version() -> None:
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    done = subprocess.run(
        [sys.executable, "-m", "walkit_data.cli", "--version"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout == f"walkit-data {__version__}\n"
    assert __version__ == pyproject["project"]["version"]  # the markers record __version__


def test_shell_completion_is_offered() -> None:
    names = {opt for param in ROOT_COMMAND.params for opt in param.opts}
    assert {"--install-completion", "--show-completion", "--version"} <= names


@pytest.mark.parametrize("path", WITH_PROGRESS)
def test_every_stage_with_a_progress_bar_takes_quiet(path: str) -> None:
    assert _parsed(path, [])["quiet"] is False
    assert _parsed(path, ["-q"])["quiet"] is True
    assert _parsed(path, ["--quiet"])["quiet"] is True


@pytest.mark.parametrize("path", ["build-balanced", "export lerobot", "export mcap"])
def test_the_old_no_progress_still_works_and_is_hidden(path: str) -> None:
    assert _parsed(path, ["--no-progress"])["progress"] is False
    (progress,) = [p for p in _command(path).params if p.name == "progress"]
    assert getattr(progress, "hidden", False)


@pytest.mark.parametrize("path", WITH_JOBS)
def test_jobs_has_one_spelling_and_one_default(path: str) -> None:
    (jobs,) = [p for p in _command(path).params if p.name == "jobs"]
    assert set(jobs.opts) == {"--jobs", "-j"}
    assert jobs.default == DEFAULT_JOBS
    assert _parsed(path, ["-j", "1"])["jobs"] == 1


def test_build_balanced_defaults_are_build_options_defaults() -> None:
    values = _parsed("build-balanced", [])
    options = _build_options(**{name: values[name] for name in _BUILD_PARAMETERS})
    assert options == BuildOptions()


def test_reference_mask_roi_is_the_shared_reference_crop() -> None:
    from walkit_data.dataset.inputs import REFERENCE_ROI_480

    values = _parsed("build-balanced", ["--mask-roi", "reference", "--max-foreground", "0.15"])
    masks = _build_options(**{name: values[name] for name in _BUILD_PARAMETERS}).masks
    assert masks.roi == REFERENCE_ROI_480 and masks.max_foreground == 0.15


def test_decoder_choices_and_defaults_are_the_decoders() -> None:
    pytest.importorskip("torch")
    from walkit_data.commands.decoder import (
        FocusName,
        InputName,
        ModelName,
        OptimizerName,
        SplitName,
    )
    from walkit_data.dataset.inputs import InputKind
    from walkit_data.decoder.focus import FOCUS_NAMES
    from walkit_data.decoder.models import MODEL_NAMES
    from walkit_data.decoder.train import TrainOptions

    assert tuple(ModelName) == MODEL_NAMES
    assert set(InputName) == set(get_args(InputKind))
    assert {o.value for o in OptimizerName} == {"adamw", "sgd"}
    assert tuple(SplitName) == SPLITS
    assert tuple(FocusName) == FOCUS_NAMES
    values = _parsed("decoder train", [])
    defaults = TrainOptions()
    assert values["model"] == defaults.model and values["optimizer"] == defaults.optimizer
    assert values["input_kind"] == defaults.input.kind
    assert (values["crop"], values["size"]) == (defaults.input.crop, defaults.input.size)
    for name in ("width", "max_epochs", "max_minutes", "batch_size", "lr", "patience", "seed",
                 "colour_jitter", "threads", "transitions", "focus", "focus_weight",
                 "channels_last"):  # fmt: skip
        assert values[name] == getattr(defaults, name), name
    assert values["no_augment"] is not defaults.augment
