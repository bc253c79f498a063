"""Acquisition: the walker's trajectory planner, label recorders, human model, sensor models."""

from __future__ import annotations

from walkit_data.acquisition.gait import draw_subjects
from walkit_data.acquisition.planner import TrajectoryPlan, plan_to_frame, plan_trajectory
from walkit_data.acquisition.scenario_builder import (
    AcquisitionSetup,
    build_scenario,
    draw_setup,
    turn_window_ns,
)

__all__ = [
    "AcquisitionSetup",
    "TrajectoryPlan",
    "build_scenario",
    "draw_setup",
    "draw_subjects",
    "plan_to_frame",
    "plan_trajectory",
    "turn_window_ns",
]
