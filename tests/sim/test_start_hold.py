"""The lab's give-up decision at a scheduled start and how a give-up is reported; ROS-free."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tensegrity_sim.start_hold import StartHold


def test_never_gives_up_while_the_planner_is_in_the_graph() -> None:
    hold = StartHold(timeout=2.0, now=100.0)
    for t in range(0, 3600, 7):  # an hour of a silent but live planner
        assert not hold.give_up(100.0 + t, planner_present=True)
    assert hold.gone_for(3800.0) == 0.0


def test_gives_up_once_the_planner_is_gone_for_the_timeout_in_a_row() -> None:
    hold = StartHold(timeout=2.0, now=0.0)
    assert not hold.give_up(10.0, planner_present=True)  # held 10 s: live planner, waits
    assert not hold.give_up(11.0, planner_present=False)  # gone from here
    assert not hold.give_up(12.9, planner_present=False)
    assert hold.gone_for(12.9) == pytest.approx(1.9)
    assert hold.give_up(13.1, planner_present=False)


def test_a_planner_back_in_the_graph_restarts_the_count() -> None:
    hold = StartHold(timeout=2.0, now=0.0)
    assert not hold.give_up(0.0, planner_present=False)
    assert not hold.give_up(1.9, planner_present=False)
    assert not hold.give_up(2.0, planner_present=True)  # its graph entry lapsed and came back
    assert not hold.give_up(3.0, planner_present=False)
    assert not hold.give_up(4.9, planner_present=False)
    assert hold.give_up(5.1, planner_present=False)


def test_a_planner_gone_before_the_hold_gives_up_after_the_timeout() -> None:
    hold = StartHold(timeout=20.0, now=50.0)
    assert not hold.give_up(50.0, planner_present=False)
    assert not hold.give_up(69.9, planner_present=False)
    assert hold.give_up(70.1, planner_present=False)


def test_zero_timeout_gives_up_at_the_next_look_and_negative_is_refused() -> None:
    hold = StartHold(timeout=0.0, now=0.0)
    assert not hold.give_up(0.0, planner_present=False)
    assert hold.give_up(0.25, planner_present=False)
    with pytest.raises(ValueError, match="rest_timeout"):
        StartHold(timeout=-1.0, now=0.0)


def test_exactness_note_names_the_give_ups() -> None:
    from tensegrity_qd.analysis.audit import exactness_note

    assert exactness_note(None) == "" and exactness_note([]) == ""
    clean = exactness_note([{"starts_given_up": 0, "deterministic": True}] * 2)
    assert "no scheduled start given up in 2 runs" in clean and "NOT exact" not in clean
    bad = exactness_note([{"starts_given_up": 0, "deterministic": True},
                          {"starts_given_up": 3, "deterministic": True}])  # fmt: skip
    assert "NOT exact: 3 scheduled starts given up" in bad
    assert "NOT exact: 1 run with wall-clock" in exactness_note([{"deterministic": False,
                                                                  "starts_given_up": 0}])  # fmt: skip
    assert "1 without the lab's figures" in exactness_note([{"starts_given_up": None}])


def test_demo_figures_count_give_ups_in_runs_jsonl_and_say_not_exact(tmp_path: Path) -> None:
    from tensegrity_bringup.demo import RUNS, figures_text, run_figures

    logs = tmp_path / "logs"
    logs.mkdir()
    pauses = {kind: {"count": 1, "total_s": 1.0, "longest_s": 1.0, "over_0.5_s": 1, "over_1_s": 0}
              for kind in ("hold", "start hold", "pacing wait")}  # fmt: skip
    (logs / "sim_lab_stats.json").write_text(json.dumps(
        {"pauses": pauses, "pacing_gave_up": 0, "start_gave_up": 2}))  # fmt: skip
    figures = run_figures(tmp_path, 0, 12.0, 0)
    assert figures["starts_given_up"] == 2
    line = json.loads((tmp_path / RUNS).read_text().splitlines()[0])
    assert line["starts_given_up"] == 2 and line["lab"]["start_gave_up"] == 2
    assert "NOT exact: 2 scheduled start(s) given up" in figures_text(figures)
    (logs / "sim_lab_stats.json").write_text(json.dumps(
        {"pauses": pauses, "pacing_gave_up": 0, "start_gave_up": 0}))  # fmt: skip
    assert "NOT exact" not in figures_text(run_figures(tmp_path, 0, 12.0, 0))
    assert len((tmp_path / RUNS).read_text().splitlines()) == 2


def test_a_new_planner_supersedes_the_schedule_at_once() -> None:
    from tensegrity_sim.start_hold import GIVE_UP, HOLD, SUPERSEDED

    hold = StartHold(timeout=20.0, now=0.0)
    assert hold.decide(1.0, planner_present=True) == HOLD
    # the killed planner's graph entry lingers (its lease) while a restarted one joins
    assert hold.decide(2.0, planner_present=True, newcomer=True) == SUPERSEDED
    gone = StartHold(timeout=1.0, now=0.0)
    assert gone.decide(0.0, planner_present=False) == HOLD
    assert gone.decide(1.5, planner_present=False) == GIVE_UP


def test_unconfirmed_holds_of_every_driver_make_the_run_not_exact(tmp_path: Path) -> None:
    from tensegrity_bringup.demo import RUNS, figures_text, run_figures
    from tensegrity_qd.analysis.audit import exactness_note

    logs = tmp_path / "logs"
    logs.mkdir()
    assert run_figures(tmp_path, 0, 1.0, 0)["holds_unconfirmed"] is None  # no driver figures
    for robot, unheld in (("robot_1", 0), ("robot_2", 3)):  # a fleet: one file per robot
        (logs / f"motor_driver_{robot}_stats.json").write_text(json.dumps(
            {"holds_confirmed": 5, "holds_unconfirmed": unheld, "timeout_s": 10.0}))  # fmt: skip
    figures = run_figures(tmp_path, 0, 12.0, 0)
    assert figures["holds_unconfirmed"] == 3 and len(figures["drivers"]) == 2
    line = json.loads((tmp_path / RUNS).read_text().splitlines()[-1])
    assert line["holds_unconfirmed"] == 3
    assert "NOT exact: 3 drive(s) started unheld" in figures_text(figures)
    assert "NOT exact" not in figures_text({**figures, "holds_unconfirmed": 0})
    runs = [{"starts_given_up": 0, "holds_unconfirmed": 0, "deterministic": True}, line]
    note = exactness_note(runs)
    assert "NOT exact: 3 drives started unheld" in note, note
    clean = exactness_note([*runs[:1], {"starts_given_up": 0, "holds_unconfirmed": None}])
    assert "NOT exact" not in clean and "no drive started unheld" in clean
    assert "1 without the drivers' figures" in clean
    assert "without" not in exactness_note(runs[:1])


def test_demo_figures_read_every_fleet_bridge_per_robot_and_summed(tmp_path: Path) -> None:
    from tensegrity_bringup.demo import RUNS, figures_text, run_figures

    logs = tmp_path / "logs"
    logs.mkdir()
    assert run_figures(tmp_path, 0, 1.0, 0)["stream"] is None  # no bridge figures

    def bridge(frames: int, stalls: int, max_wall_s: float) -> dict[str, float]:
        return {"frames": frames, "sessions": 1, "stalls": stalls, "interruptions": 0,
                "stall_timeout_s": 5.0, "frames_dropped": 0, "gaps": frames - 1,
                "max_wall_s": max_wall_s, "max_clock_s": 0.1, "max_stall_silence_s": max_wall_s,
                "wall_over_0.5_s": stalls, "wall_over_1_s": stalls}  # fmt: skip

    fleet = {"robot_1": bridge(3000, 0, 0.2), "robot_2": bridge(2900, 1, 6.5),
             "robot_10": bridge(100, 0, 0.3)}  # fmt: skip
    for robot, stats in fleet.items():  # the demo's per-robot stats_file of each bridge
        (logs / f"qtm_bridge_{robot}_stats.json").write_text(json.dumps(stats))
    (logs / "qtm_bridge_robot_3_stats.json").write_text("{trunc")  # a bridge killed mid-write
    figures = run_figures(tmp_path, 0, 12.0, 0)
    assert figures["streams"] == fleet
    s = figures["stream"]
    assert (s["bridges"], s["frames"], s["stalls"], s["gaps"]) == (3, 6000, 1, 5997)
    assert (s["max_wall_s"], s["max_stall_silence_s"], s["stall_timeout_s"]) == (6.5, 6.5, 5.0)
    line = json.loads((tmp_path / RUNS).read_text().splitlines()[-1])
    assert line["stream"] == s and line["streams"]["robot_2"]["stalls"] == 1
    text = figures_text(figures)
    assert "mocap of 3 robots 6000 frames" in text and "6.500 s wall" in text, text
    assert "1 stall(s)" in text
    for robot in fleet:  # a single robot's bridge: its own figures, as before
        (logs / f"qtm_bridge_{robot}_stats.json").unlink()
    (logs / "qtm_bridge_robot_3_stats.json").unlink()
    (logs / "qtm_bridge_stats.json").write_text(json.dumps(fleet["robot_2"]))
    one = run_figures(tmp_path, 0, 12.0, 0)
    assert one["stream"] == fleet["robot_2"] and one["streams"] == {"": fleet["robot_2"]}
    assert "mocap 2900 frames" in figures_text(one)
