"""Experiment scheduler: protocols, determinism, retries, skips, resume equivalence."""

from __future__ import annotations

import json
import math

import pytest
from qd.qd_fakes import fake_robot, small

from tensegrity_qd.core import (
    STATUS_ABORTED,
    STATUS_DRIVER_FAULT,
    STATUS_OK,
    STATUS_SKIPPED,
    STATUS_TRACKING_LOST,
    Archive,
    Experiment,
    ExperimentConfig,
    GridSpec,
    TrialOutcome,
    TrialRecordData,
    TrialSpec,
    archives_from_records,
    run_outcomes,
)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="unknown protocol 'evolve'"):
        ExperimentConfig(protocol="evolve")
    with pytest.raises(ValueError, match="n_arm must be a positive integer"):
        ExperimentConfig(n_arm=0)
    with pytest.raises(ValueError, match="n_shared must be a positive integer"):
        ExperimentConfig(n_shared=1.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="n_shared must be a positive integer"):
        ExperimentConfig.from_mapping({"n_shared": "100"})
    with pytest.raises(ValueError, match=r"unknown experiment config key\(s\): \['budget'\]"):
        ExperimentConfig.from_mapping({"budget": 3})
    with pytest.raises(ValueError, match="sigma"):
        ExperimentConfig(sigma=-1.0)
    with pytest.raises(ValueError, match="threshold"):
        ExperimentConfig(threshold=800)
    with pytest.raises(ValueError, match="unknown grid key"):
        ExperimentConfig.from_mapping({"grid": {"bins": [2, 2, 2], "x": 0}})
    cfg = ExperimentConfig.from_mapping({"grid": {"bins": [6, 6, 3]}})
    assert cfg.grid == GridSpec(bins=(6, 6, 3))
    assert ExperimentConfig.from_mapping(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_paper_schedule_and_shared_phase_feeds_both_arms() -> None:
    exp = Experiment(small(), "exp-1")
    recs = run_outcomes(exp, fake_robot)
    assert exp.done and exp.ask() is None and len(recs) == 50
    assert [r.trial_id for r in recs] == list(range(50))
    shared = [r for r in recs if r.phase == "shared_random"]
    assert len(shared) == 10 and all(r.arm == "shared" for r in shared)
    rest = recs[10:]
    assert [r.arm for r in rest] == ["map_elites", "random"] * 20  # interleaved
    assert all(r.phase == ("mutation" if r.arm == "map_elites" else "random_control") for r in rest)
    # both archives hold the shared-phase elites
    shared_only = archives_from_records(shared, exp.config.grid, "paper")
    for arm in ("map_elites", "random"):
        got = {e.bin: e for e in exp.archives[arm].elites()}
        for e in shared_only["map_elites"].elites():
            assert e.bin in got and got[e.bin].fitness >= e.fitness
    # archives equal what the records imply
    rebuilt = archives_from_records(recs, exp.config.grid)
    assert rebuilt["map_elites"] == exp.archives["map_elites"]
    assert rebuilt["random"] == exp.archives["random"]
    # mutation children come from an elite of their own arm, at mutation distance
    by_id = {r.trial_id: r for r in recs}
    for r in rest:
        if r.arm == "map_elites":
            parent = by_id[r.parent_trial_id]  # type: ignore[index]
            assert parent.status == STATUS_OK and parent.arm in ("shared", "map_elites")
            assert parent.trial_id < r.trial_id
            assert (
                max(abs(a - b) for a, b in zip(r.parameters, parent.parameters, strict=True)) < 150
            )
        else:
            assert r.parent_trial_id is None
    assert all(r.experiment_id == "exp-1" and r.duration == 10.0 for r in recs)
    ok = [r for r in recs if r.status == STATUS_OK]
    assert all(0 <= r.fitness <= 3 and r.bin >= 0 and len(r.bin_index) == 3 for r in ok)


def test_not_interleaved_and_single_arm_protocols() -> None:
    recs = run_outcomes(Experiment(small(interleave_arms=False)), fake_robot)
    assert [r.arm for r in recs[10:]] == ["map_elites"] * 20 + ["random"] * 20
    me = Experiment(small(protocol="map_elites"))
    recs = run_outcomes(me, fake_robot)
    assert list(me.archives) == ["map_elites"] and len(recs) == 30
    assert [r.phase for r in recs] == ["shared_random"] * 10 + ["mutation"] * 20
    rnd = Experiment(small(protocol="random"))
    recs = run_outcomes(rnd, fake_robot)
    assert list(rnd.archives) == ["random"] and all(r.parent_trial_id is None for r in recs)
    assert archives_from_records(recs, GridSpec())["random"] == rnd.archives["random"]


def test_ask_is_idempotent_and_tell_checks_ids() -> None:
    exp = Experiment(small())
    with pytest.raises(ValueError, match="no trial is pending"):
        exp.tell(TrialOutcome(0, STATUS_OK))
    a = exp.ask()
    assert a is not None and exp.ask() == a and exp.pending == a
    with pytest.raises(ValueError, match="trial 0 is pending"):
        exp.tell(TrialOutcome(5, STATUS_OK))
    with pytest.raises(ValueError, match="unknown trial status"):
        exp.tell(TrialOutcome(0, 9))
    with pytest.raises(ValueError, match="non-finite"):
        exp.tell(TrialOutcome(0, STATUS_OK, math.nan, 0, 0))
    exp.tell(fake_robot(a))
    with pytest.raises(ValueError, match="no trial is pending"):
        exp.tell(fake_robot(a))  # counted twice is impossible
    b = exp.ask()
    assert b is not None and b.trial_id == 1


def test_deterministic_from_seed() -> None:
    r1 = run_outcomes(Experiment(small()), fake_robot)
    r2 = run_outcomes(Experiment(small()), fake_robot)
    r3 = run_outcomes(Experiment(small(seed=5)), fake_robot)
    assert r1 == r2
    assert [r.parameters for r in r1] != [r.parameters for r in r3]


def test_failed_trials_are_recorded_not_added_and_retried() -> None:
    exp = Experiment(small(max_retries=2))
    fails = {3: STATUS_TRACKING_LOST, 4: STATUS_DRIVER_FAULT}

    def robot(spec: TrialSpec) -> TrialOutcome:
        if spec.trial_id in fails:
            return TrialOutcome(spec.trial_id, fails[spec.trial_id], 0.3, 0.3, 3.0, 0.2)
        return fake_robot(spec)

    recs = run_outcomes(exp, robot)
    assert len(recs) == 52  # two extra attempts
    assert recs[3].parameters == recs[4].parameters == recs[5].parameters
    assert [recs[i].attempt for i in (3, 4, 5)] == [0, 1, 2]
    assert recs[3].slot == recs[5].slot == 3 and recs[6].slot == 4
    assert math.isnan(recs[3].fitness) and recs[3].bin == -1 and not recs[3].new_elite
    assert recs[3].dx == 0.3  # tracking-lost behaviour kept for analysis, not archived
    assert recs[4].dx == 0.0
    archived = {e.trial_id for a in exp.archives.values() for e in a.elites()}
    assert not archived & {3, 4}


def test_retries_exhausted_and_aborts_do_not_count() -> None:
    exp = Experiment(small(max_retries=1))
    recs = run_outcomes(exp, lambda s: TrialOutcome(s.trial_id, STATUS_DRIVER_FAULT))
    assert exp.done and len(recs) == 2 * 50  # every slot tried twice, then given up
    assert all(len(a) == 0 for a in exp.archives.values())
    # mutation with an empty archive falls back to random parameters
    assert all(r.parent_trial_id is None for r in recs)
    exp = Experiment(small(max_retries=0))
    s = exp.ask()
    assert s is not None
    exp.tell(TrialOutcome(s.trial_id, STATUS_ABORTED, status_detail="planner restarted"))
    s2 = exp.ask()
    assert s2 is not None and s2.parameters == s.parameters and s2.slot == s.slot
    exp.tell(TrialOutcome(s2.trial_id, STATUS_TRACKING_LOST))
    s3 = exp.ask()
    assert s3 is not None and s3.slot == s.slot + 1


def test_skipped_trials() -> None:
    exp = Experiment(small(threshold=450))
    recs = run_outcomes(exp, fake_robot)
    skipped = [r for r in recs if r.status == STATUS_SKIPPED]
    assert skipped and all(sum(r.parameters) < 450 for r in skipped)
    assert all(sum(r.parameters) >= 450 for r in recs if r.status == STATUS_OK)
    assert len(recs) == 50  # skipped trials consume their budget slot
    assert "threshold 450" in skipped[0].status_detail
    exp = Experiment(small(threshold=765))
    s = exp.ask()
    assert s is not None and s.skip
    with pytest.raises(ValueError, match="below threshold"):
        exp.tell(fake_robot(s))
    exp2 = Experiment(small(threshold=0))
    s = exp2.ask()
    assert s is not None
    with pytest.raises(ValueError, match="not below threshold"):
        exp2.tell(TrialOutcome(s.trial_id, STATUS_SKIPPED))


def test_resume_equals_uninterrupted_run() -> None:
    full = Experiment(small(), "e")
    run_outcomes(full, fake_robot)
    for cut in (0, 7, 10, 23, 49):
        part = Experiment(small(), "e")
        run_outcomes(part, fake_robot, max_trials=cut)
        state = json.loads(json.dumps(part.to_dict(), allow_nan=False))
        resumed = Experiment.from_dict(state)
        run_outcomes(resumed, fake_robot)
        assert resumed.records == full.records
        assert resumed.archives == full.archives
        assert resumed.to_dict() == full.to_dict()
    # resuming with a pending (asked, untold) trial keeps it
    part = Experiment(small(), "e")
    run_outcomes(part, fake_robot, max_trials=12)
    spec = part.ask()
    resumed = Experiment.from_dict(json.loads(json.dumps(part.to_dict())))
    assert resumed.pending == spec and resumed.ask() == spec


def test_from_dict_rejects_inconsistent_state() -> None:
    exp = Experiment(small())
    run_outcomes(exp, fake_robot, max_trials=15)
    d = exp.to_dict()
    bad = json.loads(json.dumps(d))
    del bad["records"][5]
    with pytest.raises(ValueError, match="lost or duplicated"):
        Experiment.from_dict(bad)
    bad = json.loads(json.dumps(d))
    bad["archives"]["random"] = Archive().to_dict()
    with pytest.raises(ValueError, match="differ from what the records imply"):
        Experiment.from_dict(bad)
    with pytest.raises(ValueError, match="format"):
        Experiment.from_dict({"format": "x"})


def test_record_round_trip() -> None:
    exp = Experiment(small())
    recs = run_outcomes(exp, fake_robot, max_trials=3)
    for r in recs:
        assert TrialRecordData.from_mapping(json.loads(json.dumps(r.to_dict()))) == r
    with pytest.raises(ValueError, match="malformed trial record"):
        TrialRecordData.from_mapping({"trial_id": 1})


class _SpyEmitter:
    """Gaussian-free stand-in: proposes a fixed set, remembers what it was told."""

    name = "spy"

    def __init__(self) -> None:
        self.told: list[tuple[tuple[int, int, int], bool]] = []

    def ask(self, archive: Archive, rng: object) -> tuple[int, int, int]:
        return (200, 150, 100)

    def tell(self, parameters: tuple[int, int, int], behavior: object, fitness: object,
             archive: Archive) -> None:  # fmt: skip
        assert len(archive) > 0 or behavior is None  # told after the archive took the trial
        self.told.append((tuple(parameters), behavior is not None))  # type: ignore[arg-type]


@pytest.mark.parametrize("protocol", ["paper", "map_elites"])
def test_emitter_is_told_the_shared_phase_and_its_own_arm_only(protocol: str) -> None:
    exp = Experiment(small(protocol=protocol, threshold=300), "e")
    spy = _SpyEmitter()
    exp.emitters["map_elites"] = spy  # type: ignore[assignment]
    recs = run_outcomes(exp, fake_robot)
    fed = [r for r in recs if r.arm in ("shared", "map_elites")]
    assert len(spy.told) == len(fed) > 10  # the 10 shared trials and every ME trial
    assert [p for p, _ in spy.told] == [r.parameters for r in fed]
    assert [ok for _, ok in spy.told] == [r.status == STATUS_OK for r in fed]
    assert any(not ok for _, ok in spy.told[:10])  # threshold 300 skips some shared trials


def test_surrogate_learns_the_shared_phase_and_is_rebuilt_on_resume() -> None:
    cfg = small(emitter="surrogate", emitter_options={"candidates": 50, "local_candidates": 20})
    full = Experiment(cfg, "e")
    run_outcomes(full, fake_robot, max_trials=10)  # the shared phase only
    ok = sum(r.status == STATUS_OK for r in full.records)
    assert full.emitters["map_elites"].data_size == ok > 0  # type: ignore[attr-defined]
    run_outcomes(full, fake_robot, max_trials=6)
    resumed = Experiment.from_dict(json.loads(json.dumps(full.to_dict())))
    assert resumed.emitters["map_elites"].data_size == full.emitters["map_elites"].data_size  # type: ignore[attr-defined]
    run_outcomes(full, fake_robot)
    run_outcomes(resumed, fake_robot)
    assert resumed.records == full.records
