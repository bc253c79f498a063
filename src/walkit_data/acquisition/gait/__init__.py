"""Human gait model: subjects, steps, heel strikes, toe offs, feet and pelvis behind the walker.

Geometry. The person holds the walker's handles: the pelvis is `handle_distance_m` behind the
walker's wheel axle, on its centre line, and moves with the walker's actual pose at a small lag
(the arms stretch when the walker starts and the person catches up within about a second). The
person's own heading (pelvis yaw, the feet's yaw) turns between two heel strikes: the turn starts
at the first heel strike after the walker's actual turning onset plus the person's response time
(0.2-0.8 s, docs/design.md) and ends at the first heel strike after the walker straightens plus a
response. Walking starts with the first heel-off, the response time after the walker's actual
motion onset; it stops with the last heel strike, the first one after the pelvis has come to rest.

Steps. Step length is 0.41 x height x (speed / 1.3 m/s)^0.7 x the subject's and the trial's scale
(0.41 x height is the usual step length at a self-selected 1.3 m/s; the exponent makes slow steps
shorter and a little slower, giving 0.5-0.65 s steps at 1 m/s and ~0.75 s at 0.5 m/s); step time
is step length over the pelvis speed, with step-to-step noise. Within a stride (two steps, from
a foot's heel strike, HS): the toe lands (foot flat) at ~7 %, the heel rises at ~39 %, the foot
toes off (TO) at 60 %; each double support is 10 % of the stride (20 % in all). A foot lands under
the pelvis's position at its mid-stance, half the step width to its side, yawed with the person's
heading plus a toe-out; the swing foot's centre lifts `swing_height_m` (5-10 cm).

Times are plan seconds (acquisition.planner), sampled on the plan's grid.
"""

from __future__ import annotations

from walkit_data.acquisition.gait.params import (
    GaitError,
    TrialGait,
    draw_subjects,
    draw_trial_gait,
    step_length_m,
    step_time_s,
)
from walkit_data.acquisition.gait.walk import (
    GaitTrajectory,
    freeze_spans,
    simulate_gait,
    true_intervals_s,
)

__all__ = [
    "GaitError",
    "GaitTrajectory",
    "TrialGait",
    "draw_subjects",
    "draw_trial_gait",
    "freeze_spans",
    "simulate_gait",
    "step_length_m",
    "step_time_s",
    "true_intervals_s",
]
