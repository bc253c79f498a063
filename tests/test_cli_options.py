"""The command line's shared options (issue 12): one --jobs default, one --quiet, choices checked
before any heavy import, defaults from the stages' options, --version; --out, --force and --quiet
declared in commands/options.py only, every command's parameters in one style (issue 27)."""

from __future__ import annotations

import ast
import inspect
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Annotated, Any, get_args, get_origin, get_type_hints

import pytest
import typer

from walkit_data import __version__
from walkit_data.cli import app
from walkit_data.commands.dataset import _build_options
from walkit_data.commands.options import (
    DEFAULT_JOBS,
    Quiet,
    declared_here,
    force_option,
    out_option,
)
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


# The flags whose declaration lives in commands/options.py only.
SHARED_FLAGS = {"--out", "-o", "--force", "--quiet", "-q"}


def _commands(command: Any, path: str = "") -> list[tuple[str, Any]]:
    """Every command and group under `command` (itself included), with its path."""
    found = [(path or "app", command)]
    for name, child in sorted(getattr(command, "commands", {}).items()):
        found += _commands(child, f"{path} {name}".strip())
    return found


def _stray_declarations(root: Any) -> tuple[list[str], set[str]]:
    """The parameters under `root` that take a shared flag but are not declared by
    commands/options.py, and the shared flags seen.

    From the click commands typer built, so a flag typer derives from a parameter's name (`out`
    becomes `--out`) counts as well as a spelled one; the declaration is the parameter's
    `Annotated` metadata, read from the function as typer read it.
    """
    stray: list[str] = []
    seen: set[str] = set()
    for path, command in _commands(root):
        if command.callback is None:
            continue
        hints = get_type_hints(inspect.unwrap(command.callback), include_extras=True)
        for param in command.params:
            flags = SHARED_FLAGS & {*param.opts, *param.secondary_opts}
            if not flags:
                continue
            seen |= flags
            hint = hints.get(param.name)
            metadata = get_args(hint)[1:] if get_origin(hint) is Annotated else ()
            if not any(declared_here(item) for item in metadata):
                stray.append(f"{path}: {param.name} ({', '.join(sorted(flags))})")
    return stray, seen


def _old_style_parameters(root: Any) -> list[str]:
    """Parameters of walkit_data.commands given as `= typer.Option(...)` or `= typer.Argument(...)`
    defaults rather than `Annotated[T, ...] = default`."""
    old: list[str] = []
    for path, command in _commands(root):
        if command.callback is None:
            continue
        function = inspect.unwrap(command.callback)
        if not function.__module__.startswith("walkit_data.commands"):
            continue  # the app's own --verbose and --version live in cli.py
        for name, parameter in inspect.signature(function).parameters.items():
            if isinstance(parameter.default, typer.models.ParameterInfo):
                old.append(f"{path}: {name}")
    return old


def test_out_force_and_quiet_are_declared_in_options_only() -> None:
    stray, seen = _stray_declarations(ROOT_COMMAND)
    assert stray == []
    assert seen == SHARED_FLAGS  # the walk found every one of them


def test_every_command_declares_its_parameters_in_one_style() -> None:
    assert _old_style_parameters(ROOT_COMMAND) == []


def test_a_flag_declared_elsewhere_is_found() -> None:
    stray_app = typer.Typer()

    @stray_app.command("spelled")
    def spelled(
        out: Annotated[Path, typer.Option("--out", "-o", help="Own --out.")] = Path("x"),
        quiet: Quiet = False,
    ) -> None: ...

    @stray_app.command("derived")
    def derived(
        out: Annotated[Path, typer.Option(help="--out from the name.")] = Path("x"),
        force: Annotated[bool, force_option("a folder", "input/")] = False,
    ) -> None: ...

    @stray_app.command("old-style")
    def old_style(
        force: bool = typer.Option(False, "--force", help="Own --force."),
        out: Annotated[Path, out_option("Shared.")] = Path("x"),
    ) -> None: ...

    stray, seen = _stray_declarations(typer.main.get_command(stray_app))
    assert stray == [
        "derived: out (--out)",
        "old-style: force (--force)",
        "spelled: out (--out, -o)",
    ]
    assert seen == SHARED_FLAGS
