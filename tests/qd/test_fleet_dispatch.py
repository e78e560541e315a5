"""The fleet dispatcher: batched ask, asynchronous tell, fair arms, a robot lost mid-run."""

from __future__ import annotations

from collections import Counter
from collections.abc import Collection

import pytest
from qd.qd_fakes import fake_robot, small

from tensegrity_qd.core import (
    STATUS_ABORTED,
    STATUS_OK,
    STATUS_SKIPPED,
    STATUS_TRACKING_LOST,
    Experiment,
    TrialOutcome,
    TrialRecordData,
    TrialSpec,
    run_outcomes,
)
from tensegrity_qd.core.schedulers.base import fill_archives
from tensegrity_qd.core.schedulers.fleet import FleetDispatcher, records_by_robot


def outcome_of(d: FleetDispatcher, spec: TrialSpec) -> TrialOutcome:
    return d.skipped_outcome(spec) if spec.skip else fake_robot(spec)


def without_robot(r: TrialRecordData) -> dict[str, object]:
    out = r.to_dict()
    out.pop("robot", None)
    return out


def test_one_robot_fleet_is_the_one_robot_experiment() -> None:
    """One robot: the very trials (ids, parameters, behaviors, archive) of the plain scheduler."""
    plain = Experiment(small(), "e")
    expected = run_outcomes(plain, fake_robot)
    d = FleetDispatcher(Experiment(small(), "e"), ["robot_1"])
    got = []
    while not d.done:
        (spec,) = d.ask(["robot_1"]).values()
        got.append(d.tell(outcome_of(d, spec)))
    assert [without_robot(r) for r in got] == [r.to_dict() for r in expected]
    assert {r.robot for r in got} == {"robot_1"}
    assert d.scheduler.archives == plain.archives


def run_fleet(robots: list[str], finish_order: str = "fifo",
              fail: set[int] | None = None, archive_scope: str = "shared") -> FleetDispatcher:  # fmt: skip
    """Run a whole experiment: each round asks a batch for the free robots, then tells the
    running trials one at a time in ``finish_order`` (fifo | lifo)."""
    d = FleetDispatcher(Experiment(small(), "e"), robots, archive_scope)
    running: list[TrialSpec] = []
    while not d.done:
        free = [r for r in d.robots if d.busy(r) is None]
        running += d.ask(free).values()
        spec = running.pop(0 if finish_order == "fifo" else -1)
        if fail and spec.trial_id in fail:
            d.tell(TrialOutcome(spec.trial_id, STATUS_TRACKING_LOST, status_detail="lost"))
        else:
            d.tell(outcome_of(d, spec))
    return d


@pytest.mark.parametrize("order", ["fifo", "lifo"])
def test_every_slot_once_and_every_trial_recorded(order: str) -> None:
    d = run_fleet(["robot_1", "robot_2", "robot_3"], order, fail={5, 17})
    records = d.scheduler.records
    assert sorted(r.trial_id for r in records) == list(range(len(records)))  # none lost, none twice
    consumed = [r.slot for r in records if r.status != STATUS_TRACKING_LOST]
    assert sorted(consumed) == list(range(small().total_slots))  # every slot exactly once
    retried = {r.slot for r in records if r.status == STATUS_TRACKING_LOST}
    assert len(retried) == 2 and all(
        any(o.slot == s and o.attempt == 1 and o.status == STATUS_OK for o in records) for s in retried)  # fmt: skip
    arms = Counter(r.arm for r in records if r.status in (STATUS_OK, STATUS_SKIPPED))
    assert arms["map_elites"] == arms["random"] == small().n_arm


def test_arms_are_fair_across_robots() -> None:
    """Two robots finishing in lockstep would otherwise split the interleaved arms one each."""
    d = run_fleet(["robot_1", "robot_2"])
    for robot, records in records_by_robot(d.scheduler.records).items():
        arms = Counter(r.arm for r in records if r.arm != "shared")
        assert abs(arms["map_elites"] - arms["random"]) <= 1, (robot, arms)
        assert sum(arms.values()) >= 18, (robot, arms)  # both robots did half the arm trials


def test_a_lost_robot_trial_is_aborted_and_retried_elsewhere() -> None:
    d = FleetDispatcher(Experiment(small(), "e"), ["robot_1", "robot_2", "robot_3"])
    batch = d.ask(["robot_1", "robot_2", "robot_3"])
    assert [s.trial_id for s in batch.values()] == [0, 1, 2]
    assert len({s.parameters for s in batch.values()}) == 3
    d.tell(outcome_of(d, batch["robot_1"]))
    aborted = d.lose("robot_2", "driver: the motors/drive action server is gone")
    assert aborted is not None and aborted.status == STATUS_ABORTED and aborted.robot == "robot_2"
    assert aborted.status_detail == "robot robot_2 lost: driver: the motors/drive action server is gone"
    with pytest.raises(ValueError, match="not in the fleet"):
        d.ask(["robot_2"])
    (retry,) = d.ask(["robot_1"]).values()  # the lost slot first, same parameters
    assert (retry.slot, retry.parameters, retry.attempt) == (batch["robot_2"].slot,
                                                            batch["robot_2"].parameters, 1)  # fmt: skip
    d.tell(outcome_of(d, retry))
    d.tell(outcome_of(d, batch["robot_3"]))
    d.join("robot_4")
    while not d.done:
        free = [r for r in d.robots if d.busy(r) is None]
        for spec in d.ask(free).values():
            d.tell(outcome_of(d, spec))
    records = d.scheduler.records
    assert sorted(r.trial_id for r in records) == list(range(len(records)))
    assert sorted(r.slot for r in records if r.status in (STATUS_OK, STATUS_SKIPPED)) == list(
        range(small().total_slots))  # fmt: skip
    assert "robot_4" in records_by_robot(records)
    assert "robot_2" not in {r.robot for r in records if r.status != STATUS_ABORTED}


def test_bad_use_is_refused() -> None:
    d = FleetDispatcher(Experiment(small(), "e"), ["a", "b"])
    (spec,) = d.ask(["a"]).values()
    with pytest.raises(ValueError, match="already running"):
        d.ask(["a"])
    with pytest.raises(ValueError, match="not running"):
        d.tell(TrialOutcome(spec.trial_id + 5, STATUS_OK))
    with pytest.raises(ValueError, match="already in the fleet"):
        d.join("b")
    one = Experiment(small(reeval_k=2), "e")  # one robot's run, into its re-evaluation
    run_outcomes(one, fake_robot, max_trials=small().total_slots + 3)
    with pytest.raises(ValueError, match="one-robot run's re-evaluation records"):
        FleetDispatcher(one, ["a"])
    with pytest.raises(ValueError, match="at least one robot"):
        FleetDispatcher(Experiment(small(), "e"), [])


def test_records_name_their_robot_only_in_a_fleet() -> None:
    r = run_outcomes(Experiment(small(n_shared=1, n_arm=1), "e"), fake_robot)[0]
    assert "robot" not in r.to_dict()  # one robot's trials.jsonl is as before
    named = TrialRecordData.from_mapping({**r.to_dict(), "robot": "robot_1"})
    assert named.to_dict()["robot"] == "robot_1"


def rebuilt(records: list[TrialRecordData]) -> Experiment:
    """A fresh scheduler's archives filled by ``records`` alone (what ``report`` rebuilds)."""
    exp = Experiment(small(), "e")
    fill_archives(exp.stores, records)
    return exp


@pytest.mark.parametrize("scope", ["shared", "per_robot"])
def test_archive_scope_shared_or_per_robot(scope: str) -> None:
    """per_robot: each robot's archive is its own trials' and its parents its own elites."""
    d = run_fleet(["robot_1", "robot_2"], archive_scope=scope)
    records = d.scheduler.records
    assert sorted(r.slot for r in records) == list(range(small().total_slots))
    assert d.scheduler.archives == rebuilt(records).archives  # the pooled view: every trial
    robot_of = {r.trial_id: r.robot for r in records}
    crossed = 0
    for robot, own in records_by_robot(records).items():
        mine = rebuilt(own).archives
        parents = [r.parent_trial_id for r in own if r.arm == "map_elites" and r.parent_trial_id is not None]
        assert len(parents) >= 5, (robot, parents)
        crossed += sum(robot_of[p] != robot for p in parents)
        if scope == "per_robot":
            assert d.robot_archives(robot) == mine  # Table I per robot from its bags = its archive
            assert all(robot_of[p] == robot for p in parents), (robot, parents)
            assert any(r.new_elite for r in own if r.arm == "map_elites")
        else:
            assert d.robot_archives(robot) == d.scheduler.archives
            assert mine != d.scheduler.archives  # one robot's trials are not the shared archive
    if scope == "shared":
        assert crossed > 0  # parents drawn from the other robot's elites too: one pooled archive
    else:
        assert d.own["robot_1"].archives != d.own["robot_2"].archives


def test_archive_scope_is_checked() -> None:
    with pytest.raises(ValueError, match="archive_scope must be one of"):
        FleetDispatcher(Experiment(small(), "e"), ["robot_1"], "each")


def test_a_lost_robot_rejoins_with_its_own_archive() -> None:
    """A lost robot joins again: its counters and (per_robot) its archive are kept."""
    d = FleetDispatcher(Experiment(small(), "e"), ["robot_1", "robot_2"], "per_robot")
    for _ in range(6):
        for spec in d.ask([r for r in d.robots if d.busy(r) is None]).values():
            d.tell(outcome_of(d, spec))
    before = d.own["robot_2"].archives
    kept = len(before["map_elites"])
    assert kept > 0
    spec = d.ask(["robot_2"])["robot_2"]
    aborted = d.lose("robot_2", "driver: gone")
    assert aborted is not None and aborted.status == STATUS_ABORTED and aborted.slot == spec.slot
    assert "robot_2" not in d.robots
    with pytest.raises(ValueError, match="not in the fleet"):
        d.ask(["robot_2"])
    d.join("robot_2")
    with pytest.raises(ValueError, match="already in the fleet"):
        d.join("robot_2")
    retry = d.ask(["robot_2"])["robot_2"]  # the aborted slot first, same parameters
    assert (retry.slot, retry.attempt, retry.parameters) == (spec.slot, 1, spec.parameters)
    assert len(d.own["robot_2"].archives["map_elites"]) == kept


def drive(d: FleetDispatcher, running: list[TrialSpec], steps: int | None = None,
          fail: Collection[int] = (), abort: Collection[int] = (),
          order: str = "fifo") -> list[TrialRecordData]:  # fmt: skip
    """Ask for the free robots, tell one running trial (fifo: the oldest, lifo: the newest).

    ``steps``: tells (None: to the end, or until nothing runs); ids in ``fail`` tracking-lost, in
    ``abort`` aborted. Also tests/qd/test_fleet_reeval.py's.
    """
    out: list[TrialRecordData] = []
    while not d.done and (steps is None or len(out) < steps):
        running += d.ask([r for r in d.robots if d.busy(r) is None]).values()
        if not running:
            break
        spec = running.pop(0 if order == "fifo" else -1)
        if spec.trial_id in fail:
            out.append(d.tell(TrialOutcome(spec.trial_id, STATUS_TRACKING_LOST, status_detail="x")))
        elif spec.trial_id in abort:
            out.append(d.tell(TrialOutcome(spec.trial_id, STATUS_ABORTED, status_detail="cut")))
        else:
            out.append(d.tell(outcome_of(d, spec)))
    running += d.ask([r for r in d.robots if d.busy(r) is None]).values()
    return out


@pytest.mark.parametrize("scope", ["shared", "per_robot"])
@pytest.mark.parametrize("cut", [5, 8, 13])
def test_a_resumed_fleet_continues_as_the_uninterrupted_one(scope: str, cut: int) -> None:
    """From a checkpoint (records in tell order) and the trials in flight, the same dispatch.

    Failures (one slot out of retries), aborts (not counting against retries) and trials in
    flight at the cut: both dispatchers then give the very same records to the end.
    """
    from tensegrity_qd.core import Scheduler

    robots = ["robot_1", "robot_2", "robot_3"]
    # slot 1: aborted, then failed 3 times (out of retries: the abort does not count); slot 3:
    # failed 3 times; slot 2: failed, aborted, done
    fail, abort = {2, 3, 4, 6, 7, 9, 10, 14}, {1, 5, 12}
    d = FleetDispatcher(Experiment(small(max_retries=2), "e"), robots, scope)
    running: list[TrialSpec] = []
    drive(d, running, cut, fail, abort)
    assert running and not d.done  # trials in flight at the cut
    saved = Scheduler.from_dict(d.scheduler.to_dict())  # the checkpoint
    in_flight = [(d.in_flight[s.trial_id][0], s) for s in running]
    r = FleetDispatcher(saved, robots, scope, in_flight)
    assert (r.next_slot, r.next_trial_id, r.consumed, r.retries, r.arms_run) == (
        d.next_slot, d.next_trial_id, d.consumed, d.retries, d.arms_run)
    if scope == "per_robot":
        assert {k: o.archives for k, o in r.own.items()} == {k: o.archives for k, o in d.own.items()}
    rest = drive(d, list(running), None, fail, abort)
    resumed = drive(r, list(running), None, fail, abort)
    assert [x.to_dict() for x in resumed] == [x.to_dict() for x in rest]
    assert d.done and r.done and r.scheduler.archives == d.scheduler.archives
    tries = Counter(x.slot for x in d.scheduler.records)
    assert tries[1] == 4 and tries[3] == 3  # the scenario: retries to the limit, an abort on top


def test_a_resume_is_checked() -> None:
    d = FleetDispatcher(Experiment(small(), "e"), ["robot_1", "robot_2"])
    running: list[TrialSpec] = []
    drive(d, running, 2, set(), set())
    recorded = d.scheduler.records[0]
    spec = TrialSpec(trial_id=recorded.trial_id, phase=recorded.phase, arm=recorded.arm,
                     parameters=recorded.parameters, skip=False, parent_trial_id=None,
                     slot=recorded.slot)  # fmt: skip
    with pytest.raises(ValueError, match="both recorded and in flight"):
        FleetDispatcher(d.scheduler, ["robot_1"], "shared", [("robot_1", spec)])
    one = Experiment(small(), "e")
    one.ask()
    with pytest.raises(ValueError, match="pending trial of a one-robot run"):
        FleetDispatcher(one, ["robot_1"])
