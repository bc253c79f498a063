"""Commands of the acquisition stage: `walkit-data plan` (the automatic trajectory mode's plan)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import typer
from rich.console import Console

from walkit_data.acquisition.planner import (
    PlannerError,
    TrajectoryPlan,
    plan_to_frame,
    plan_trajectory,
    wheel_velocities,
)
from walkit_data.atomic import atomic_path, write_text
from walkit_data.protocols import TrialSpec, load_protocol

if TYPE_CHECKING:
    from matplotlib.figure import Figure

_console = Console()

PLAN_CSV = "plan.csv"
PLAN_PNG = "plan.png"
PLAN_RATE_HZ = 50.0  # the rate the walker node publishes its reference at


def plot_plan(plan: TrajectoryPlan) -> Figure:
    """Four panels: the path in the plane (ICC marked), v, w and the wheel velocities.

    Args:
        plan: a trajectory plan.

    Returns:
        A matplotlib figure (reference solid, measured thin).
    """
    from matplotlib.figure import Figure

    figure = Figure(figsize=(12, 9), layout="constrained")
    path, linear, angular, wheels = figure.subplots(2, 2).ravel()
    path.plot(plan.pose_ref[:, 0], plan.pose_ref[:, 1], label="reference")
    path.plot(plan.pose[:, 0], plan.pose[:, 1], lw=1, label="actual (lagged)")
    path.plot(*plan.icc_xy, "kx", ms=9, label="ICC")
    turn = plan.phase("turn")
    start = int(plan.times.searchsorted(turn.start_s))
    path.plot(
        [plan.icc_xy[0], plan.pose_ref[start, 0]],
        [plan.icc_xy[1], plan.pose_ref[start, 1]],
        "k:",
        lw=1,
        label=f"R = {plan.radius_m:g} m",
    )
    path.set_aspect("equal", adjustable="datalim")
    path.set(xlabel="x (m)", ylabel="y (m)", title=f"{plan.circuit} at {plan.speed_mps:g} m/s")
    path.legend(loc="best", fontsize="small")

    times = plan.times
    measured = {"lw": 0.8, "alpha": 0.8}
    linear.plot(times, plan.v_ref, color="C0", lw=2, label="v reference")
    linear.plot(times, plan.v_meas, color="C1", **measured, label="v measured")
    linear.set(xlabel="t (s)", ylabel="v (m/s)", title="linear velocity")
    angular.plot(times, plan.w_ref, color="C0", lw=2, label="w reference")
    angular.plot(times, plan.w_meas, color="C1", **measured, label="w measured")
    angular.set(xlabel="t (s)", ylabel="w (rad/s)", title="angular velocity (right turn < 0)")
    left_meas, right_meas = wheel_velocities(plan.v_meas, plan.w_meas, plan.wheel_separation_m)
    wheels.plot(times, plan.wheel_left, color="C2", lw=2, label="V_left reference")
    wheels.plot(times, left_meas, color="C2", **measured, ls="--", label="V_left measured")
    wheels.plot(times, plan.wheel_right, color="C3", lw=2, label="V_right reference")
    wheels.plot(times, right_meas, color="C3", **measured, ls="--", label="V_right measured")
    wheels.set(xlabel="t (s)", ylabel="m/s", title="wheel velocities (eq. 3.1)")
    for axis in (linear, angular, wheels):
        for phase in plan.phases:
            if phase.name in ("turn", "stand_after"):
                axis.axvline(phase.start_s, color="grey", lw=0.6, ls="--")
        axis.axvline(plan.phases[0].end_s, color="grey", lw=0.6, ls="--")
        axis.legend(loc="best", fontsize="small")
    return figure


def write_plan(plan: TrajectoryPlan, out: Path) -> tuple[Path, Path]:
    """Write plan.csv and plan.png into `out`, each atomically.

    Args:
        plan: a trajectory plan.
        out: the output folder (created if needed).

    Returns:
        The paths of the CSV and the PNG.
    """
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / PLAN_CSV
    png_path = out / PLAN_PNG
    write_text(csv_path, plan_to_frame(plan).to_csv(index=False, float_format="%.9g"))
    figure = plot_plan(plan)
    with atomic_path(png_path) as tmp:
        figure.savefig(tmp, format="png", dpi=100)
    return csv_path, png_path


_CircuitOption = typer.Option(..., "--circuit", "-c", help="Circuit name, e.g. right-tight.")
_SpeedOption = typer.Option(..., "--speed", help="Gait speed in m/s (> 0).")
_ProtocolOption = typer.Option(None, "--protocol", "-p", help="Protocol TOML (default: WALKit).")
_OutOption = typer.Option(Path("plan"), "--out", "-o", help="Output folder.")
_SeedOption = typer.Option(0, "--seed", help="Seed of the encoder noise.")


def plan(
    circuit: str = _CircuitOption,
    speed: float = _SpeedOption,
    protocol_file: Path | None = _ProtocolOption,
    out: Path = _OutOption,
    seed: int = _SeedOption,
) -> None:
    """Plan the automatic trajectory mode for one circuit and speed: plan.csv and plan.png."""
    protocol = load_protocol(protocol_file)
    known = [c.name for c in protocol.circuits]
    if circuit not in known:
        raise PlannerError(
            f"option --circuit: unknown circuit {circuit!r} (known: {', '.join(known)})"
        )
    if not math.isfinite(speed) or speed <= 0:
        raise PlannerError(f"option --speed: must be a positive speed in m/s, got {speed:g}")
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
