"""Commands of the acquisition stage: `walkit-data plan` (the automatic trajectory mode's plan)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from walkit_data.commands.options import ProtocolFile, out_option

_console = Console()

PLAN_RATE_HZ = 50.0  # the rate the walker node publishes its reference at


def plan(
    circuit: Annotated[
        str, typer.Option("--circuit", "-c", help="Circuit name, e.g. right-tight.")
    ],
    speed: Annotated[float, typer.Option("--speed", help="Gait speed in m/s (> 0).")],
    protocol_file: ProtocolFile = None,
    out: Annotated[Path, out_option("Output folder.")] = Path("plan"),
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of the encoder noise.")] = 0,
) -> None:
    """Plan the automatic trajectory mode for one circuit and speed: plan.csv and plan.png."""
    # Imported here: the planner pulls in scipy, which would slow every `walkit-data` start.
    import numpy as np

    from walkit_data.acquisition.plan_files import write_plan
    from walkit_data.acquisition.planner import plan_trajectory
    from walkit_data.protocols import TrialSpec, load_protocol

    protocol = load_protocol(protocol_file)
    known = [c.name for c in protocol.circuits]
    if circuit not in known:
        raise typer.BadParameter(
            f"unknown circuit {circuit!r} (known: {', '.join(known)})", param_hint="--circuit"
        )
    if not math.isfinite(speed) or speed <= 0:
        raise typer.BadParameter(
            f"must be a positive speed in m/s, got {speed:g}", param_hint="--speed"
        )
    chosen = protocol.circuit(circuit)
    spec = TrialSpec(
        trial="plan",
        circuit=chosen.name,
        direction=chosen.direction,
        radius_m=chosen.radius_m,
        speed_mps=speed,
        repetition=1,
        lighting=protocol.lighting[0],
    )
    trajectory = plan_trajectory(
        protocol, spec, rate_hz=PLAN_RATE_HZ, tail_s=1.0, rng=np.random.default_rng(seed)
    )
    csv_path, png_path = write_plan(trajectory, out)
    _console.print(
        f"{chosen.name} at {speed:g} m/s: turn v = {trajectory.turn_speed_mps:.3f} m/s, "
        f"w = {trajectory.turn_rate_rad_s:+.3f} rad/s for {trajectory.turn_duration_s:.2f} s; "
        f"trajectory {trajectory.end_s:.1f} s"
    )
    _console.print(f"wrote {csv_path} and {png_path}")


def register(app: typer.Typer) -> None:
    """Attach `plan`."""
    app.command("plan")(plan)
