"""The report finds a re-run's elite by the id its record names (parent_trial_id, issue 25).

Two elites with the same parameters (one parameter set reached two bins) are re-run k times
each: by id every elite is judged on its own re-runs; a bag recorded before the field (no
parent) can only pool them by parameters, which blurs the two. ROS-free.
"""

from __future__ import annotations

from tensegrity_qd.analysis.report import corrected_archives, rerun_rows, table_one
from tensegrity_qd.core import PAPER_GRID, Archive, TrialRecordData

P = (100, 150, 200)
A = (0.03, 0.03, 0.5)  # elite A's behavior (trial 0)
B = (-0.2, -0.2, -2.0)  # elite B's (trial 1): the same parameters, another bin, fitter
NEAR_A = [(0.035, 0.025, 0.45), (0.025, 0.035, 0.55), (0.04, 0.03, 0.5)]
NEAR_B = [(-0.21, -0.19, -2.05), (-0.19, -0.21, -1.95)]


def rec(trial_id: int, b: tuple[float, float, float], phase: str = "shared_random",
        arm: str = "shared", parent: int | None = None) -> TrialRecordData:  # fmt: skip
    return TrialRecordData(experiment_id="e", trial_id=trial_id, protocol="paper", phase=phase,
                           arm=arm, parameters=P, duration=10.0, status=0, dx=b[0], dy=b[1],
                           dpsi=b[2], parent_trial_id=parent, robot="robot_1")  # fmt: skip


def records(named: bool = True) -> list[TrialRecordData]:
    """Elites A and B, then 3 re-runs of each: A's all in A's bin, B's 2 in B's bin, 1 in A's."""
    runs = [(b, 0) for b in NEAR_A] + [(b, 1) for b in (*NEAR_B, NEAR_A[0])]
    out = [rec(0, A), rec(1, B)]
    out += [rec(2 + i, b, "reevaluation", "map_elites", parent if named else None)
            for i, (b, parent) in enumerate(runs)]  # fmt: skip
    return out


def bin_of(b: tuple[float, float, float]) -> int:
    return Archive(PAPER_GRID).index(*b)[0]


def test_the_setup_has_two_elites_sharing_parameters() -> None:
    assert bin_of(A) != bin_of(B)
    assert all(bin_of(b) == bin_of(A) for b in NEAR_A)
    assert all(bin_of(b) == bin_of(B) for b in NEAR_B)


def test_each_elite_is_judged_on_its_own_reruns() -> None:
    c = corrected_archives(records())["map_elites"]
    runs = {ch.elite.trial_id: (ch.attempts, ch.hits, ch.reproduces) for ch in c.checks}
    assert runs == {0: (3, 3, True), 1: (3, 2, True)}
    assert c.k == 3 and c.reproduce_share == 1.0
    assert sorted(e.bin for e in c.archive.elites()) == sorted([bin_of(A), bin_of(B)])
    (row,) = rerun_rows(records())
    assert (row.reruns, row.measured, row.hits, row.elites) == (6, 6, 5, 2)
    total = next(r for r in table_one(records()) if r.label.startswith("mutation total"))
    assert (total.checked, total.reproduce) == (2, 1.0)


def test_old_bags_without_parents_pool_the_reruns_by_parameters() -> None:
    c = corrected_archives(records(named=False))["map_elites"]
    runs = {ch.elite.trial_id: (ch.attempts, ch.hits, ch.reproduces) for ch in c.checks}
    assert runs == {0: (6, 4, True), 1: (6, 2, False)}  # both elites get every re-run of P
    assert c.k == 6 and c.reproduce_share == 0.5
    (row,) = rerun_rows(records(named=False))
    assert (row.hits, row.elites) == (6, 1)  # any bin of P counts; one parameter set

