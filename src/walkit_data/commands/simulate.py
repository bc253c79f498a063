"""Commands of the simulate stage: `walkit-data simulate`."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from walkit_data.commands.options import (
    DEFAULT_JOBS,
    RAW,
    Jobs,
    Quiet,
    Scheduler,
    out_option,
    per_trial_work,
)


class _Format(StrEnum):
    rosbag1 = "rosbag1"
    mcap = "mcap"


class _Rgb(StrEnum):
    jpeg = "jpeg"
    raw = "raw"


class _Depth(StrEnum):
    compressed = "compressedDepth"
    raw = "16UC1"


class _Profile(StrEnum):
    default = "default"
    clinical = "clinical"


class _MvnClock(StrEnum):
    independent = "independent"
    shared = "shared"


def register(app: typer.Typer) -> None:
    """Attach this stage's commands to the app."""

    @app.command("simulate")
    def simulate_command(
        subjects: Annotated[int, typer.Option(min=1, help="Number of participants (S01..).")] = 15,
        out: Annotated[Path, out_option("The raw/ folder to write.", short=False)] = RAW,
        seed: Annotated[int, typer.Option(min=0, help="Acquisition seed.")] = 0,
        jobs: Jobs = DEFAULT_JOBS,
        fmt: Annotated[
            _Format, typer.Option("--format", help="ROS 1 bag, or ROS 2 bag with MCAP storage.")
        ] = _Format.rosbag1,
        rgb: Annotated[_Rgb, typer.Option(help="JPEG CompressedImage or raw rgb8 Image.")] = (
            _Rgb.jpeg
        ),
        depth: Annotated[
            _Depth, typer.Option(help="compressedDepth (PNG) or raw 16UC1 Image.")
        ] = _Depth.compressed,
        faults: Annotated[bool, typer.Option("--faults", help="Inject recording faults.")] = False,
        mvn_clock: Annotated[
            _MvnClock,
            typer.Option(
                "--mvn-clock",
                help="The MVN PC's clock: independent of the walker's (default) or shared (NTP).",
            ),
        ] = _MvnClock.independent,
        profile: Annotated[
            _Profile,
            typer.Option(help="Who walks: healthy adults (default) or patients (clinical)."),
        ] = _Profile.default,
        protocol: Annotated[
            Path | None, typer.Option(exists=True, dir_okay=False, help="Protocol TOML file.")
        ] = None,
        trials: Annotated[
            int | None,
            typer.Option(min=1, help="Only the first K trials of each subject (quick runs)."),
        ] = None,
        quiet: Quiet = False,
        scheduler: Scheduler = None,
    ) -> None:
        """Simulate an acquisition: walker bags, Xsens MVNX exports and truth, as raw/."""
        from rich.console import Console

        from walkit_data.acquisition.simulate import SimulateOptions, simulate

        options = SimulateOptions(
            format="mcap" if fmt is _Format.mcap else "rosbag1",
            rgb="jpeg" if rgb is _Rgb.jpeg else "rgb8",
            depth="16UC1" if depth is _Depth.raw else "compressedDepth",
            faults=faults,
            mvn_clock="shared" if mvn_clock is _MvnClock.shared else "independent",
            profile=profile.value,
        )
        with per_trial_work(scheduler, inputs=[], outputs=[out]):
            summary = simulate(
                out,
                subjects=subjects,
                seed=seed,
                jobs=jobs,
                protocol_path=protocol,
                options=options,
                trials=trials,
                show_progress=not quiet,
            )
        console = Console()
        megabytes = summary.bytes_written / 1e6
        per_trial = megabytes / len(summary.written) if summary.written else 0.0
        console.print(
            f"simulate: {len(summary.written)} trials written, {len(summary.skipped)} already "
            f"complete, {len(summary.failed)} failed, in {summary.seconds:.1f} s "
            f"({megabytes:.1f} MB, {per_trial:.1f} MB per trial) -> {summary.out}",
            highlight=False,
        )
        err = Console(stderr=True)
        if summary.stale:
            shown = ", ".join(summary.stale[:5]) + (" ..." if len(summary.stale) > 5 else "")
            err.print(
                f"[bold yellow]warning:[/] {len(summary.stale)} trial folders in {summary.out} "
                f"were made with other settings (seed, options or subjects): {shown}",
                highlight=False,
                soft_wrap=True,
            )
        for label, reason in summary.failed:
            err.print(f"[bold red]failed:[/] {label}: {reason}", highlight=False, soft_wrap=True)
        if summary.failed:
            raise typer.Exit(1)
