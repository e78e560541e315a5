"""A trial the mocap bridge's stream interruption cut is failed by it, naming it (not by a count)."""

from __future__ import annotations

from tensegrity_qd.core import Status, TrialSpec
from tensegrity_qd.lab import DriveResult, DriveStatus, Measurement
from tensegrity_qd.lab.runner import STREAM_CUT, classify

SPEC = TrialSpec(trial_id=3, parameters=(200, 150, 100), phase="shared_random", arm="shared",
                 skip=False, parent_trial_id=None)  # fmt: skip
DRIVE = DriveResult(DriveStatus.SUCCEEDED, 12.0, 22.0)
GOOD = Measurement(ok=True, dx=0.1, dy=0.0, dpsi=0.2, tracking_quality=1.0, frames=101)
CUT = (f"{STREAM_CUT} no frame from QTM for 1.1 s (stream stalled); reconnecting "
       "(stream interrupted from 15.20 s to 16.40 s)")  # fmt: skip


def test_a_cut_stream_fails_the_trial_as_tracking_lost_naming_the_interruption() -> None:
    outcome = classify(SPEC, DRIVE, GOOD, [CUT])
    assert outcome.status == Status.TRACKING_LOST
    assert outcome.status_detail == CUT  # the reconnect itself, whatever the frame count says
    # a lab fault beside it still counts, but the cut names the trial's loss
    both = classify(SPEC, DRIVE, GOOD, ["physics fault at t=15.0 s", CUT])
    assert both.status == Status.TRACKING_LOST and both.status_detail == CUT


def test_without_a_cut_the_outcome_is_unchanged() -> None:
    assert classify(SPEC, DRIVE, GOOD, []).status == Status.OK
    fault = classify(SPEC, DRIVE, GOOD, ["physics fault at t=15.0 s"])
    assert fault.status == Status.SIM_FAULT
    assert fault.status_detail == "simulated lab: physics fault at t=15.0 s"
