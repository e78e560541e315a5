"""A fleet's archives rebuild from its bags in tell order (issue 27), not trial-id order.

A fleet's planner tells results as they come, so its records are in tell order, which is not
trial-id order; an order-sensitive archive (``deep_grid``: random replacement; ``adaptive``)
then differs between the two orders. The bags keep each record's tell stamp (the /qd/trial
header: ``told_ns``), and ``archives_from_records`` and the report use it. ROS-free.
"""

from __future__ import annotations

import dataclasses
import random
from typing import Any

import pytest
from qd.qd_fakes import fake_robot, small

from tensegrity_qd.analysis.report import coverage_curves, rebuild_archives, table_one
from tensegrity_qd.core import Experiment, TrialRecordData, archives_from_records
from tensegrity_qd.core.records import tell_order
from tensegrity_qd.core.schedulers.fleet import FleetDispatcher
from tensegrity_qd.io import bag_io
from tensegrity_qd.io.messages import record_from_message_dict

ROBOTS = ["robot_1", "robot_2", "robot_3"]


def run_fleet(archive: str, options: dict[str, Any], bins: list[int],
              seed: int) -> tuple[Experiment, FleetDispatcher]:  # fmt: skip
    """A whole fleet experiment on a coarse grid; each tell picks a random running trial."""
    config = small(archive=archive, archive_options=options, grid={"bins": bins})
    d = FleetDispatcher(Experiment(config, "e"), ROBOTS)
    running, rng = [], random.Random(seed)
    while not d.done:
        running += d.ask([r for r in d.robots if d.busy(r) is None]).values()
        spec = running.pop(rng.randrange(len(running)))
        d.tell(d.skipped_outcome(spec) if spec.skip else fake_robot(spec))
    assert isinstance(d.scheduler, Experiment)
    return d.scheduler, d


def through_bags(records: list[TrialRecordData]) -> list[TrialRecordData]:
    """Each record as the report reads it from its bag: the /qd/trial CDR, stamped at its tell
    (1 s apart, in tell order), decoded; returned shuffled (bags come in any order)."""
    store = bag_io.typestore()
    out = []
    for i, r in enumerate(records):
        cdr = bag_io.trial_record_cdr(r, (100 + i) * 1_000_000_000, store)
        msg = bag_io.to_plain(store.deserialize_cdr(cdr, "tensegrity_msgs/msg/TrialRecord"))
        out.append(dataclasses.replace(record_from_message_dict(msg), slot=r.slot))
    random.Random(7).shuffle(out)
    return out


# (archive, options, bins, seed): runs whose archive in trial-id order is not the planner's
CASES = [("deep_grid", {"depth": 1}, [3, 3, 2], 0), ("deep_grid", {"depth": 2}, [2, 2, 1], 1),
         ("adaptive", {}, [2, 2, 1], 1)]  # fmt: skip


@pytest.mark.parametrize(("archive", "options", "bins", "seed"), CASES)
def test_bags_told_out_of_id_order_rebuild_the_planner_s_archive(
    archive: str, options: dict[str, Any], bins: list[int], seed: int
) -> None:
    exp, _ = run_fleet(archive, options, bins, seed)
    told = exp.records
    ids = [r.trial_id for r in told]
    assert ids != sorted(ids)  # the fleet told out of id order
    spec = exp.config.grid
    by_id = archives_from_records(told, spec, "paper", archive, options)  # no stamps: id order
    assert by_id != exp.archives  # the order matters for this archive and run
    bags = through_bags(told)
    assert [r.trial_id for r in tell_order(bags)] == ids
    assert archives_from_records(bags, spec, "paper", archive, options) == exp.archives
    assert rebuild_archives(bags, spec, "paper", archive, options) == exp.archives
    # the report's table and coverage curve are the planner's archive's
    rows = {r.label: r for r in table_one(bags, spec, "paper", archive, options)}
    total = next(r for label, r in rows.items() if label.startswith("mutation total"))
    assert total.unique_behaviors == len(exp.archives["map_elites"])
    assert total.qd_score == pytest.approx(exp.archives["map_elites"].stats.qd_score)
    curve = coverage_curves(bags, spec, "paper", archive, options)["map_elites"]
    assert curve[1][-1] == pytest.approx(len(exp.archives["map_elites"]) / spec.cells)


def test_tell_order_without_stamps_is_trial_id_order_and_ties_go_by_slot() -> None:
    def rec(trial_id: int, told_ns: int = 0, slot: int = 0) -> TrialRecordData:
        return TrialRecordData(experiment_id="e", trial_id=trial_id, protocol="paper",
                               phase="shared_random", arm="shared", parameters=(1, 2, 3),
                               duration=10.0, status=0, told_ns=told_ns, slot=slot)  # fmt: skip

    assert [r.trial_id for r in tell_order([rec(2), rec(0), rec(1)])] == [0, 1, 2]
    # a round told at one lab instant: in slot order (trial 4 ran the lower slot)
    tied = [rec(3, 50, slot=6), rec(4, 50, slot=5), rec(5, 40, slot=7)]
    assert [r.trial_id for r in tell_order(tied)] == [5, 4, 3]
    # a record without a stamp (a repaired bag) stays right after the trial before it by id
    assert [r.trial_id for r in tell_order([rec(0, 30), rec(1, 10), rec(2), rec(3, 20)])] == [
        1, 2, 3, 0]


def test_stamps_survive_the_records_file_but_not_one_robot_s_checkpoint() -> None:
    r = TrialRecordData(experiment_id="e", trial_id=1, protocol="paper", phase="shared_random",
                        arm="shared", parameters=(1, 2, 3), duration=10.0, status=0)  # fmt: skip
    assert "told_ns" not in r.to_dict() and "robot" not in r.to_dict()  # files as before
    stamped = dataclasses.replace(r, told_ns=5)
    assert TrialRecordData.from_mapping(stamped.to_dict()) == stamped
