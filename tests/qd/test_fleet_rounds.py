"""A fleet's rounds in deterministic mode (tensegrity_qd.lab.fleet_rounds), ROS-free."""

from __future__ import annotations

from collections.abc import Callable, Collection

import pytest

from tensegrity_qd.core import STATUS_OK, TrialOutcome, TrialSpec
from tensegrity_qd.lab.fleet_rounds import LockstepRounds

Ask = Callable[[list[str]], dict[str, TrialSpec]]


def asker(skip: Collection[str] = (), slots: dict[str, int] | None = None
          ) -> tuple[Ask, list[list[str]]]:  # fmt: skip
    """A batched ask (robot i of the batch: trial 10 + i, slot ``slots[robot]`` or i)."""
    asked: list[list[str]] = []

    def ask(free: list[str]) -> dict[str, TrialSpec]:
        asked.append(list(free))
        return {r: TrialSpec(trial_id=10 + i, phase="shared", arm="shared", parameters=(1, 2, 3),
                             skip=r in skip, parent_trial_id=None,
                             slot=(slots or {}).get(r, i)) for i, r in enumerate(free)}  # fmt: skip

    return ask, asked


def test_a_round_asks_in_robot_order_and_tells_in_slot_order_once_all_are_in() -> None:
    rounds = LockstepRounds(["robot_1", "robot_2", "robot_3"])
    ask, asked = asker(slots={"robot_1": 7, "robot_2": 5, "robot_3": 6})
    assert rounds.closed({"robot_1"})  # no round yet
    specs = rounds.open({"robot_3", "robot_1", "robot_2", "robot_9"}, ask)
    assert asked == [["robot_1", "robot_2", "robot_3", "robot_9"]]  # joined last
    assert rounds.take("robot_2") is specs["robot_2"] and rounds.take("robot_2") is None
    active = {"robot_1", "robot_2", "robot_3", "robot_9"}
    for robot in ("robot_3", "robot_1"):  # the wall clock's order
        rounds.hold(TrialOutcome(specs[robot].trial_id, STATUS_OK))
        assert not rounds.closed(active)
    rounds.hold(TrialOutcome(specs["robot_2"].trial_id, STATUS_OK))
    assert not rounds.closed(active)  # robot_9 is still running
    assert rounds.closed(active - {"robot_9"})  # ... unless it was lost
    told = rounds.release()
    assert [o.trial_id for o in told] == [specs[r].trial_id for r in ("robot_2", "robot_3", "robot_1")]
    assert rounds.closed(active) and not rounds.held and not rounds.holds(specs["robot_1"].trial_id)
    with pytest.raises(ValueError, match="not of the open round"):
        rounds.hold(TrialOutcome(99, STATUS_OK))


def test_a_round_opens_only_once_the_last_is_told() -> None:
    rounds = LockstepRounds(["a", "b"])
    ask, _ = asker()
    specs = rounds.open({"a", "b"}, ask)
    rounds.hold(TrialOutcome(specs["a"].trial_id, STATUS_OK))
    with pytest.raises(RuntimeError, match="before the last one was told"):
        rounds.open({"a", "b"}, ask)


def test_re_centring_walks_go_in_robot_order_skipped_and_lost_robots_do_not_hold_them() -> None:
    rounds = LockstepRounds(["a", "b", "c", "d"])
    ask, _ = asker(skip={"b"})
    rounds.open({"a", "b", "c", "d"}, ask)
    active = {"a", "b", "c", "d"}
    assert rounds.recentre_turn("a", active)
    assert not rounds.recentre_turn("c", active) and not rounds.recentre_turn("d", active)
    rounds.recentred.add("a")
    assert rounds.recentre_turn("c", active)  # b's trial is skipped: no walk to wait for
    assert not rounds.recentre_turn("d", active)
    assert rounds.recentre_turn("d", active - {"c"})  # c lost
