"""The plan's files: plan.csv and a four-panel plan.png of the automatic trajectory mode."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from walkit_data.acquisition.planner import TrajectoryPlan, plan_to_frame, wheel_velocities
from walkit_data.atomic import atomic_path, write_text
from walkit_data.ownership import Stage, own_output

if TYPE_CHECKING:
    from matplotlib.figure import Figure

PLAN_CSV = "plan.csv"
PLAN_PNG = "plan.png"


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

    Raises:
        OutputRefusedError: `out` holds files that `plan` did not write.
    """
    csv_path = out / PLAN_CSV
    png_path = out / PLAN_PNG
    with own_output(out, Stage.PLAN, recognise=lambda folder: (folder / PLAN_CSV).is_file()):
        write_text(csv_path, plan_to_frame(plan).to_csv(index=False, float_format="%.9g"))
        figure = plot_plan(plan)
        with atomic_path(png_path) as tmp:
            figure.savefig(tmp, format="png", dpi=100)
    return csv_path, png_path
