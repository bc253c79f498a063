"""Consistency checks across a trial's streams: do its bag, its Xsens export and its schedule row
belong together?

Each file of a trial can be plausible on its own and still be another trial's (an MVNX of another
recording of the same length, another robot's odometry retimed as /walker/odom): the clock fit
then aligns what does not belong together, and the labels built on it look fine and are wrong.
The checks compare what sync already holds in memory (no stream is read twice) and refuse a trial
whose streams contradict each other beyond what the walker and a person walking with it can do:

- `odometry`: the walker follows its velocity commands. Its low-level PID regulates the wheels'
  encoder speed, which the odometry reports, to the reference: the mean speed ratio, their
  correlation and the lag of best correlation (a first-order lag of 0.3 s);
- `turn`: the pelvis's yaw against the odometry's heading over the same span; the odometry's turn
  against the schedule's circuit (direction, angle, radius R); without odometry (a folder export
  without the bag), the pelvis's turn against the circuit;
- `walking`: the suit walks while the walker moves and stands while it stands (a person holding
  its handles cannot stand while it drives off, nor walk into its frame while it stands);
- `recording_date` (over the acquisition): the MVNX recording date after the start trigger,
  against the same offset of the subject's other trials (one session, one MVN PC clock): one
  trial seconds or minutes away from the others is another recording, not start-up jitter.

The trial checks run in sync's read pass (before the trial's evidence is pooled), the recording
date check between the passes. A contradiction fails the trial with one line naming the two
files and the numbers; its synced folder is not written and the other trials go on. Each
check's verdict (`pass`, `waived`, `not applicable` and why), evidence and limits go to sync.json
`consistency`. A lab that knows better waives one check for one trial in acquisition.toml:

    [sync.waive."S01/T03"]
    turn = "the participant walked the mirrored circuit (lab book, 14 Nov)"

The reason is carried into sync.json and, as a sync warning, into the QC report. The thresholds
(`LIMITS`) come from the walker's hardware and from gait, none from one recording;
docs/internals.md lists them with their reasoning. Adding a check is one function and one line
in `CHECKS`.
"""

from __future__ import annotations

from walkit_data.sync.consistency.model import (
    LIMITS,
    ConsistencyError,
    Limits,
    Status,
    TrialStreams,
    Verdict,
)
from walkit_data.sync.consistency.odometry import check_odometry
from walkit_data.sync.consistency.recording_date import check_recording_dates
from walkit_data.sync.consistency.registry import (
    CHECK_NAMES,
    CHECKS,
    Check,
    Scope,
    check_trial,
    refusal,
    section,
    settle,
    waiver_warnings,
)
from walkit_data.sync.consistency.turn import check_turn
from walkit_data.sync.consistency.waivers import Waivers
from walkit_data.sync.consistency.walking import check_walking

__all__ = [
    "CHECKS",
    "CHECK_NAMES",
    "LIMITS",
    "Check",
    "ConsistencyError",
    "Limits",
    "Scope",
    "Status",
    "TrialStreams",
    "Verdict",
    "Waivers",
    "check_odometry",
    "check_recording_dates",
    "check_trial",
    "check_turn",
    "check_walking",
    "refusal",
    "section",
    "settle",
    "waiver_warnings",
]
