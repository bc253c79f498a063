"""`walkit-data protocol show|schedule`: inspect a protocol and a subject's trial order."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from walkit_data.commands.options import ProtocolFile
from walkit_data.protocols import load_protocol, schedule_for_subject

_console = Console()


def show(protocol_file: ProtocolFile = None) -> None:
    """Print the protocol: circuits, speeds, phases, walker limits, sensors."""
    protocol = load_protocol(protocol_file)
    _console.print(f"[bold]{protocol.name}[/]: {protocol.description}  ({protocol.source})")
    table = Table("circuit", "direction", "radius (m)")
    for circuit in protocol.circuits:
        table.add_row(circuit.name, circuit.direction, f"{circuit.radius_m:g}")
    _console.print(table)
    speeds = ", ".join(f"{speed:g}" for speed in protocol.speeds_mps)
    _console.print(
        f"speeds (m/s): {speeds}; repetitions: {protocol.repetitions}; "
        f"trials per subject: {protocol.trials_per_subject}"
    )
    phases = protocol.phases
    _console.print(
        f"phases: stand {phases.standing_before_s:g} s, walk {phases.walk_before_m:g} m, "
        f"turn {phases.turn_angle_deg:g} deg, walk {phases.walk_after_m:g} m, "
        f"stand {phases.standing_after_s:g} s"
    )
    walker = protocol.walker
    _console.print(
        f"walker: wheel separation {walker.wheel_separation_m:g} m, |w| <= "
        f"{walker.max_angular_velocity_rad_s:g} rad/s, |dv/dt| <= "
        f"{walker.max_linear_acceleration_mps2:g} m/s², |dw/dt| <= "
        f"{walker.max_angular_acceleration_rad_s2:g} rad/s², "
        f"lag {walker.velocity_time_constant_s:g} s"
    )
    _console.print(
        f"camera: {protocol.camera.rate_hz:g} Hz {protocol.camera.width}x{protocol.camera.height}; "
        f"xsens: {protocol.xsens.rate_hz:g} Hz {protocol.xsens.configuration}"
    )


def schedule(
    subject: Annotated[int, typer.Option("--subject", "-s", min=1, help="Subject number.")],
    seed: Annotated[int, typer.Option("--seed", min=0, help="Acquisition seed.")] = 0,
    protocol_file: ProtocolFile = None,
) -> None:
    """Print a subject's randomised trial order."""
    protocol = load_protocol(protocol_file)
    table = Table(
        "trial", "circuit", "direction", "radius_m", "speed_mps", "repetition", "lighting"
    )
    for spec in schedule_for_subject(protocol, subject, seed):
        table.add_row(
            spec.trial,
            spec.circuit,
            spec.direction,
            f"{spec.radius_m:g}",
            f"{spec.speed_mps:g}",
            str(spec.repetition),
            spec.lighting,
        )
    _console.print(table)


def register(app: typer.Typer) -> None:
    """Attach `protocol show` and `protocol schedule`."""
    group = typer.Typer(
        help="Inspect a protocol and its per-subject schedules.", no_args_is_help=True
    )
    group.command("show")(show)
    group.command("schedule")(schedule)
    app.add_typer(group, name="protocol")
