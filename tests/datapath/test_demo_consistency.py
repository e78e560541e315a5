"""Over every bag of a whole demo run, each OK trial's recorded behavior is the one its bag implies.

`demo` runs as a user runs it (its own process, every node a process, accelerated with a divided
mocap stream). Afterwards, for every bag with an OK TrialRecord, the rebuild path recomputes the
behavior from the frames the bag holds between motors_on and motors_off: it must equal the
recorded behavior within 1e-6 m / 1e-6 rad, with the same frame count (the descriptor and the
recorder get the same reliable stream and decode it with the same function).
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest
from harness import resolve_executable

from tensegrity_qd.analysis.rebuild import recompute_behavior
from tensegrity_qd.io import bag_io
from tensegrity_qd.io.messages import record_from_message_dict

pytestmark = pytest.mark.integration


@pytest.mark.timeout(900)
def test_every_ok_trial_of_a_demo_equals_its_bag(domain_id: int, tmp_path: Path) -> None:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    demo = resolve_executable("tensegrity_bringup", "demo")
    run = subprocess.run(
        [str(demo), "--n-shared", "2", "--n-arm", "2", "--no-live-view", "--seed", "4",
         "--results", str(tmp_path), "--experiment-id", "consistency"],
        env=env, capture_output=True, text=True, timeout=840, check=False,
    )  # fmt: skip
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-4000:]
    bags = sorted((tmp_path / "consistency" / "bags").glob("trial_*"))
    checked = 0
    for path in bags:
        bag = bag_io.read_trial_bag(path)
        assert bag_io.read_with_mcap(path) == bag.topics  # the independent reader agrees
        if bag.trial_record is None:
            continue
        record = record_from_message_dict(bag.trial_record)
        if record.status != 0:
            continue
        again = recompute_behavior(bag)
        assert again.ok, (path, again.message)
        assert again.frames == record.frames, (path, again.frames, record.frames)
        assert abs(again.dx - record.dx) <= 1e-6, (path, again.dx, record.dx)
        assert abs(again.dy - record.dy) <= 1e-6, (path, again.dy, record.dy)
        assert abs(again.dpsi - record.dpsi) <= 1e-6, (path, again.dpsi, record.dpsi)
        assert record.dropped_frames == 0, (path, record.dropped_frames)
        checked += 1
    assert checked >= 4, f"only {checked} OK trials among {len(bags)} bags"
