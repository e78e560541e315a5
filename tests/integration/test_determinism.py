"""Deterministic mode: the same seed gives the same experiment on the accelerated simulated lab.

Two `demo` runs with one seed, started at the same time (each slows the other, so their software
timing differs), must give identical trial records (parameters, status, behavior to the last bit,
frames) and the same Table I; trial starts keep the same spacing on the lab clock. Another seed
gives a different experiment. Re-centring is active (robot v1, a small arena, walks back beyond
10 cm): its steps repeat too, and every drive, trial or re-centring step, starts on the same
schedule. An accelerated demo interrupted (SIGINT) mid-run and resumed
(`--experiment-id`) gives every slot the very trial of an uninterrupted run: the simulated lab
continues from its snapshot of the last trial's end (sim_state/); with re-centring active and
the cut in a walk back, the resumed run walks back again from there, step for step as the
uninterrupted run.
"""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path
from typing import Any

import pytest
from harness import demo_fields, finish_demo, start_demo

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]

SMALL = ["--n-shared", "6", "--n-arm", "2", "--duration", "4", "--cooldown", "0.5",
         "--no-live-view", "--arena-radius", "0.3", "--recentre-radius", "0.1",
         "--recentre-tolerance", "0.05", "--recentre-min-elites", "3", "--robot", "v1"]  # fmt: skip
SPACING = 4.5  # s: duration + cooldown
RECENTRE_FIELDS = ("step", "before_trial", "parameters", "status", "dx", "dy", "dpsi")


def recentring(results: Path, exp_id: str) -> list[dict[str, Any]]:
    path = results / exp_id / "recentre.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def test_same_seed_same_experiment_other_seed_another(tmp_path: Path) -> None:
    results = tmp_path / "results"
    first, second = start_demo(results, 4, "a", SMALL), start_demo(results, 4, "b", SMALL)
    a, b = finish_demo(first, results, "a"), finish_demo(second, results, "b")
    robot = [[r for r in records if r["status"] == 0] for records in (a, b)]  # 1: skipped
    assert len(a) >= 4 and len(robot[0]) >= 3 and all(r["status"] in (0, 1) for r in a), a
    assert demo_fields(a) == demo_fields(b)
    walks = [recentring(results, e) for e in ("a", "b")]
    assert walks[0], "the robot was never re-centred: the test does not check re-centring"
    assert [{k: s[k] for k in RECENTRE_FIELDS} for s in walks[0]] == [
        {k: s[k] for k in RECENTRE_FIELDS} for s in walks[1]]
    drives = [sorted([r["motors_on"] for r in trials] + [s["motors_on"] for s in steps])
              for trials, steps in zip(robot, walks, strict=True)]  # fmt: skip
    on = [[t - times[0] for t in times] for times in drives]
    # every drive (trial or re-centring step) starts exactly duration + cooldown after the
    # previous one (skips take no time)
    assert on[0] == pytest.approx([SPACING * k for k in range(len(on[0]))], abs=1e-6)
    assert on[1] == pytest.approx(on[0], abs=1e-6)
    table = [(results / e / "report" / "table1.csv").read_text() for e in ("a", "b")]
    assert table[0] == table[1]

    other = finish_demo(start_demo(results, 5, "c", SMALL), results, "c")
    assert [(r["parameters"], r["dx"]) for r in other] != [(r["parameters"], r["dx"]) for r in a]


RESUME = ["--n-shared", "3", "--n-arm", "3", "--duration", "2", "--cooldown", "0.5",
          "--no-live-view"]  # fmt: skip
SLOT_FIELDS = ("slot", "phase", "arm", "parameters", "status", "dx", "dy", "dpsi", "frames",
               "bin", "fitness")  # fmt: skip


def by_slot(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The final record of every slot (a resume records the interrupted trial as aborted)."""
    final = {r["slot"]: r for r in records if r["status"] != 4}
    return [{k: final[slot].get(k) for k in SLOT_FIELDS} for slot in sorted(final)]


def final_steps(results: Path, exp_id: str, records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The re-centring steps that led to a trial, by its slot: those before a trial the
    interruption cut (recorded aborted, redone from the lab's snapshot after the resume, walk
    included) are superseded."""
    trials = {r["trial_id"]: r for r in records}
    return [{"slot": trials[s["before_trial"]]["slot"],
             **{k: s[k] for k in RECENTRE_FIELDS if k not in ("step", "before_trial")}}
            for s in recentring(results, exp_id)
            if trials[s["before_trial"]]["status"] != 4]  # fmt: skip


@pytest.mark.parametrize(("small", "seed", "walks"), [
    (RESUME, 7, False),
    (SMALL, 4, True),  # cut during the first walk back: the resumed run walks it again
], ids=["plain", "recentring"])  # fmt: skip
def test_resumed_run_equals_uninterrupted(
    tmp_path: Path, small: list[str], seed: int, walks: bool
) -> None:
    results = tmp_path / "results"
    whole = start_demo(results, seed, "whole", small)
    cut = start_demo(results, seed, "cut", small)
    trials, steps = results / "cut" / "trials.jsonl", results / "cut" / "recentre.jsonl"

    def cut_now() -> bool:
        if walks:
            return steps.exists() and bool(steps.read_text().strip())
        return trials.exists() and sum(1 for r in trials.read_text().splitlines()
                                       if json.loads(r)["status"] == 0) >= 2  # fmt: skip

    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and cut.poll() is None:  # a few trials in, then Ctrl-C
        if cut_now():
            break
        time.sleep(0.05)
    assert cut.poll() is None, "the demo ended before it could be interrupted"
    cut.send_signal(signal.SIGINT)
    assert cut.wait(120) == 130
    before = [json.loads(line) for line in trials.read_text().splitlines()]
    slots = 10 if walks else 9
    assert len(before) >= 2 and sum(1 for r in before if r["status"] != 4) < slots, before
    walked_before = len(recentring(results, "cut"))
    snapshots = sorted((results / "cut" / "sim_state").glob("end_*.json"))
    assert snapshots, "no lab snapshot written"
    resumed = finish_demo(start_demo(results, seed, "cut", small), results, "cut")
    output = (results.parent / "cut.out").read_text(errors="replace")
    assert "continuing from the lab's snapshot" in (results / "cut" / "logs" / "sim_lab.log"
                                                    ).read_text(), output[-3000:]  # fmt: skip
    uninterrupted = finish_demo(whole, results, "whole")
    assert len(by_slot(uninterrupted)) == slots
    assert by_slot(resumed) == by_slot(uninterrupted)
    if walks:  # every walk back, the one the interruption cut too, as in the uninterrupted run
        assert len(recentring(results, "cut")) > walked_before, "no walk after the resume"
        assert final_steps(results, "cut", resumed) == final_steps(results, "whole",
                                                                   uninterrupted)  # fmt: skip
        assert final_steps(results, "whole", uninterrupted)
    # the lab clock went on: the resumed trials start after the interrupted run's
    on = [r["motors_on"] for r in resumed if r["status"] == 0]
    assert on == sorted(on)
    runs = [json.loads(line) for line in (results / "cut" / "runs.jsonl").read_text().splitlines()]
    assert [r["exit"] for r in runs] == [130, 0]
    assert runs[1]["stream"]["stalls"] == 0 and runs[1]["stream"]["frames"] > 0
    assert [r["starts_given_up"] for r in runs] == [0, 0]
