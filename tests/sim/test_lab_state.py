"""The simulated lab's snapshots (tensegrity_sim.lab_state): phase, files, lookup (ROS-free)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from tensegrity_sim import lab_state
from tensegrity_sim.lab_state import LabSnapshot


def snapshot(frame: int, end_time: float) -> LabSnapshot:
    return LabSnapshot(end_time=end_time, frame=frame, frequency=300.0, phase_period=30, owed=1,
                       applied=[0, 0, 0], quiet_frames=0, rest=2.0, start_in=599, seed=0,
                       reset_seed=0, interventions=0, qtm_rng={}, physics={"config": "x"})  # fmt: skip


def test_phase_period_of_steps_and_streams() -> None:
    # 1/300 s frames of 2 ms steps: 5 steps every 3 frames; of 1 ms: 10 every 3
    assert lab_state.phase_period(300.0, 0.002, ()) == 3
    assert lab_state.phase_period(300.0, 0.001, ()) == 3
    assert lab_state.phase_period(300.0, 0.002, (30,)) == 30
    assert lab_state.phase_period(300.0, 0.002, (1, 4)) == 12
    assert lab_state.phase_period(100.0, 0.002, ()) == 1


def test_save_find_and_keep(tmp_path: Path) -> None:
    state = tmp_path / "sim_state"
    for k in range(5):
        lab_state.save(state, snapshot(1000 + 3601 * k, (1000 + 3601 * k - 1) / 300), keep=3)
    assert sorted(lab_state.frames(state)) == sorted(1000 + 3601 * k for k in range(2, 5))
    found = lab_state.find(state, (1000 + 3601 * 3 - 1) / 300 + 1e-4)  # within half a frame
    assert found.frame == 1000 + 3601 * 3 and found.phase == found.frame % 30
    assert found == replace(snapshot(found.frame, found.end_time))
    with pytest.raises(FileNotFoundError, match="ended at t="):
        lab_state.find(state, (1000 - 1) / 300)  # pruned
    with pytest.raises(FileNotFoundError):
        lab_state.find(tmp_path / "none", 1.0)


def test_a_file_that_is_not_a_snapshot(tmp_path: Path) -> None:
    bad = lab_state.snapshot_path(tmp_path, 7)
    bad.write_text('{"schema": "other"}')
    with pytest.raises(ValueError, match="not a simulated-lab snapshot"):
        lab_state.load(bad)
    with pytest.raises(FileNotFoundError):  # skipped by the lookup
        lab_state.find(tmp_path, 0.0)
