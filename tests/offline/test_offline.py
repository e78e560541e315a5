"""Rebuild, summary and playlist logic on a synthetic experiment folder (no ROS)."""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import shutil
from pathlib import Path
from typing import Any

import pytest
from offline.synth import make_experiment

from tensegrity_qd.analysis import (
    RebuildError,
    rebuild_experiment,
    recompute_behavior,
    summarize,
    summary_text,
)
from tensegrity_qd.cli.rebuild import main as rebuild_main
from tensegrity_qd.cli.summary import main as summary_main
from tensegrity_qd.core import STATUS_OK, STATUS_TRACKING_LOST, GridSpec
from tensegrity_qd.io import Pacer, bag_io, bag_offsets, collect_bags, playlist


@pytest.fixture(scope="module")
def experiment(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_experiment(tmp_path_factory.mktemp("exp") / "synthetic-paper-s3")


def tree_hash(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        h.update(str(p.relative_to(folder)).encode())
        if p.is_file():
            h.update(p.read_bytes())
    return h.hexdigest()


def checkpoint_archives(folder: Path) -> dict[str, Any]:
    archives: dict[str, Any] = json.loads((folder / "checkpoint.json").read_text())["archives"]
    return archives


def test_synthetic_experiment_is_realistic(experiment: Path) -> None:
    ck = json.loads((experiment / "checkpoint.json").read_text())
    statuses = [r["status"] for r in ck["records"]]
    assert STATUS_TRACKING_LOST in statuses and statuses.count(STATUS_OK) >= 10
    assert len(list((experiment / "bags").iterdir())) == len(statuses)


def test_rebuild_original_grid_reproduces_archive_and_table(
    experiment: Path, tmp_path: Path
) -> None:
    before = tree_hash(experiment)
    result = rebuild_experiment(experiment, tmp_path / "same", figures=False)
    assert result.problems == []
    assert result.archives == checkpoint_archives(experiment)
    assert (tmp_path / "same/report/table1.csv").read_text() == (
        experiment / "report/table1.csv"
    ).read_text()
    assert (tmp_path / "same/report/table1.md").read_text() == (
        experiment / "report/table1.md"
    ).read_text()
    original = [json.loads(ln) for ln in (experiment / "trials.jsonl").read_text().splitlines()]
    rebuilt = [json.loads(ln) for ln in (tmp_path / "same/trials.jsonl").read_text().splitlines()]
    keys = ("trial_id", "status", "dx", "dy", "dpsi", "fitness", "bin", "new_elite", "attempt")
    assert [{k: r[k] for k in keys} for r in rebuilt] == [{k: r[k] for k in keys} for r in original]
    assert tree_hash(experiment) == before  # the original results are untouched


def test_recompute_with_original_settings_matches_live_descriptor(
    experiment: Path, tmp_path: Path
) -> None:
    result = rebuild_experiment(experiment, tmp_path / "re", recompute=True, figures=False)
    assert len(result.recomputed) >= 10
    for c in result.recomputed:
        assert c.new_status == c.old_status
        assert abs(c.new[0] - c.old[0]) < 1e-9 and abs(c.new[1] - c.old[1]) < 1e-9
        assert abs(c.new[2] - c.old[2]) < 1e-9
    assert result.archives == checkpoint_archives(experiment)


def test_coarser_grid_is_consistent_and_smaller(experiment: Path, tmp_path: Path) -> None:
    fine = rebuild_experiment(experiment, tmp_path / "fine", figures=False)
    coarse_spec = GridSpec(bins=(6, 6, 3))
    coarse = rebuild_experiment(experiment, tmp_path / "coarse", coarse_spec, figures=False)
    assert coarse.spec.bins == (6, 6, 3)
    from tensegrity_qd.analysis import rebuild_archives

    fine_arch = rebuild_archives(fine.records, fine.spec, "paper")
    coarse_arch = rebuild_archives(coarse.records, coarse.spec, "paper")
    for arm in ("map_elites", "random"):
        f_el, c_el = fine_arch[arm].elites(), coarse_arch[arm].elites()
        assert 0 < len(c_el) <= len(f_el)
        # every coarse bin is the union of 2x2x2 fine bins: occupied coarse bins are exactly the
        # coarse bins of the fine elites, and each holds the fittest fine elite it covers
        covered: dict[tuple[int, ...], float] = {}
        for e in f_el:
            key = tuple(i // 2 for i in e.bin_index)
            covered[key] = max(covered.get(key, -1.0), e.fitness)
        assert {e.bin_index for e in c_el} == set(covered)
        for e in c_el:
            assert e.fitness == pytest.approx(covered[e.bin_index], abs=1e-12)
    rows = (tmp_path / "coarse/report/table1.csv").read_text().splitlines()
    assert len(rows) == 6  # header + 5 Table I rows


def test_rebuild_with_fitted_yaw_and_other_fitness(experiment: Path, tmp_path: Path) -> None:
    before = tree_hash(experiment)
    spec = GridSpec(fitness_mode="mean")
    result = rebuild_experiment(experiment, tmp_path / "fitted", spec, yaw_reference="fitted",
                                figures=True)  # fmt: skip
    assert result.yaw_reference == "fitted"
    assert any(c.old != c.new for c in result.recomputed)  # another heading: another frame
    ok = [r for r in result.records if r.status == STATUS_OK]
    assert all(0.0 <= r.fitness <= 1.0 for r in ok)
    assert (tmp_path / "fitted/report/fig5_map_elites.png").stat().st_size > 1000
    marker = json.loads((tmp_path / "fitted/rebuild.json").read_text())
    assert marker["yaw_reference"] == "fitted" and marker["grid"]["fitness_mode"] == "mean"
    assert tree_hash(experiment) == before


def test_rebuild_never_writes_into_the_source(experiment: Path, tmp_path: Path) -> None:
    for out in (experiment, experiment / "rebuild", experiment.parent):
        with pytest.raises(RebuildError, match="outside the experiment folder"):
            rebuild_experiment(experiment, out, figures=False)
    other = tmp_path / "busy"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(RebuildError, match="not empty"):
        rebuild_experiment(experiment, other, figures=False)
    rebuild_experiment(experiment, tmp_path / "r1", figures=False)
    with pytest.raises(RebuildError, match="--force"):
        rebuild_experiment(experiment, tmp_path / "r1", figures=False)
    rebuild_experiment(experiment, tmp_path / "r1", GridSpec(bins=(4, 4, 2)), figures=False,
                       force=True)  # fmt: skip
    assert json.loads((tmp_path / "r1/rebuild.json").read_text())["grid"]["bins"] == [4, 4, 2]
    with pytest.raises(RebuildError, match="neither 'fitted'"):
        rebuild_experiment(experiment, tmp_path / "r2", yaw_reference="strut_9")


def damaged_copy(experiment: Path, dest: Path) -> Path:
    """Copy with one truncated .mcap, one deleted metadata.yaml and one foreign bag added."""
    shutil.copytree(experiment, dest)
    bags = sorted((dest / "bags").iterdir())
    mcap = next(bags[0].glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    (bags[1] / "metadata.yaml").unlink()
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = bag_io.typestore()
    with Writer(dest / "bags" / "trial_99999", version=9,
                storage_plugin=StoragePlugin.MCAP) as w:  # fmt: skip
        conn = w.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        msg = store.types["std_msgs/msg/String"](data="hello")
        w.write(conn, 1, store.serialize_cdr(msg, "std_msgs/msg/String"))
    return dest


def test_summary_reports_bad_bags_and_goes_on(experiment: Path, tmp_path: Path) -> None:
    damaged = damaged_copy(experiment, tmp_path / "damaged")
    summary = summarize([damaged])
    n = len(list((experiment / "bags").iterdir()))
    assert len(summary.bags) == n - 2
    problems = {p.path.name: p.problem for p in summary.problems}
    assert set(problems) == {"trial_00000", "trial_00001", "trial_99999"}
    assert "truncated" in problems["trial_00000"] or "corrupt" in problems["trial_00000"]
    assert "missing metadata.yaml" in problems["trial_00001"]
    assert "foreign bag" in problems["trial_99999"] and "/chatter" in problems["trial_99999"]
    text = summary_text(summary)
    assert text.count("SKIPPED") == 3 and "trial_00002" in text
    info = summary.experiments[str(damaged)]
    assert info["trials_without_readable_bag"] == [0, 1]
    assert summary.statuses["tracking lost"] == 1
    assert sum(summary.topic_totals.values()) == sum(b.messages for b in summary.bags)
    # the rebuild reads the rest too
    result = rebuild_experiment(damaged, tmp_path / "rb", figures=False)
    assert {p.path.name for p in result.problems} == set(problems)
    assert len(result.records) == n - 2


def test_summary_cli_exit_codes(experiment: Path, tmp_path: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    bag = sorted((experiment / "bags").iterdir())[3]
    summary_main([str(bag)])
    out = capsys.readouterr().out
    assert "trial_00003" in out and "/mocap/rigid_bodies=" in out
    with pytest.raises(SystemExit) as exc:
        summary_main([str(bag), str(tmp_path / "nowhere")])
    assert exc.value.code == 1
    assert "SKIPPED" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        summary_main([str(tmp_path / "nowhere"), "--json"])
    assert exc.value.code == 2
    assert json.loads(capsys.readouterr().out)["problems"][0]["problem"] == "does not exist"


def test_rebuild_cli(experiment: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rebuild_main([str(experiment), "--out", str(tmp_path / "cli"), "--bins", "6", "6", "3",
                  "--upper", "300", "300", "180", "--no-figures"])  # fmt: skip
    out = capsys.readouterr().out
    assert "6x6x3 = 108 bins" in out and "dX -360..300 mm" in out
    spec = json.loads((tmp_path / "cli/rebuild.json").read_text())["grid"]
    assert spec["upper"] == pytest.approx([0.3, 0.3, math.pi])
    with pytest.raises(SystemExit) as exc:
        rebuild_main([str(experiment), "--out", str(experiment / "x")])
    assert exc.value.code == 2
    assert "outside the experiment folder" in capsys.readouterr().err


def test_recompute_behavior_of_one_bag(experiment: Path) -> None:
    bags, problems = collect_bags([experiment])
    assert not problems
    ok = next(b for b in bags if b.trial_record and b.trial_record["status"] == STATUS_OK)
    res = recompute_behavior(ok)
    assert ok.trial_record is not None
    rec = ok.trial_record["behavior"]
    assert (res.dx, res.dy, res.dpsi, res.frames) == pytest.approx(
        (rec["dx"], rec["dy"], rec["dpsi"], rec["frames"]), abs=1e-12
    )


def test_playlist_timing_filter_offset(experiment: Path) -> None:
    bags, _ = collect_bags([experiment])
    two = bags[2:4]
    offsets = bag_offsets(two, max_gap=0.05)
    gap = two[1].start_ns - (two[0].start_ns + round(two[0].duration_s * 1e9))
    assert gap > 50_000_000  # real gap longer than max_gap: capped
    assert offsets == [0, round(two[0].duration_s * 1e9) + 50_000_000]
    items = list(playlist(two, max_gap=0.05))
    assert items[0].play_ns == 0 and items[0].log_ns == two[0].start_ns
    assert all(a.play_ns <= b.play_ns for a, b in itertools.pairwise(items))
    assert len(items) == sum(sum(b.topics.values()) for b in two)
    only = list(playlist(two, topics=["/qd/trial"]))
    assert [i.topic for i in only] == ["/qd/trial", "/qd/trial"]
    assert list(playlist(two, exclude=["/mocap/rigid_bodies", "/qd/trial"])) == []
    late = list(playlist(two, start_offset=0.5, max_gap=0.05))
    assert late[0].play_ns >= 0 and len(late) < len(items)
    assert late[0].log_ns - two[0].start_ns >= 500_000_000
    with pytest.raises(ValueError, match="start_offset"):
        list(playlist(two, start_offset=-1))


def test_report_of_a_study_lands_in_repeatability_with_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from offline.synth import run_trial

    from tensegrity_qd.cli.report import main as report_main
    from tensegrity_qd.core import RepeatabilityConfig, RepeatabilityStudy

    cfg = RepeatabilityConfig(n_sets=2, repeats=2, durations=(1.0,), cooldown=0.0, seed=2)
    folder = tmp_path / "study"
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"experiment_id": "study", "config": cfg.to_dict()}))
    study, clock = RepeatabilityStudy(cfg, "study"), 1_000_000_000
    while (spec := study.ask()) is not None:
        _, clock = run_trial(folder, study, spec, clock, 50.0, False)  # type: ignore[arg-type]
    # a synthetic study has no checkpoint.json: strict by default (exit 3), accepted on request
    with pytest.raises(SystemExit) as strict:
        report_main([str(folder), "--summary"])
    assert strict.value.code == 3
    capsys.readouterr()
    report_main([str(folder), "--summary", "--allow-incomplete"])
    out = capsys.readouterr().out
    assert out.count("trial_0000") == 4 and "status=ok" in out  # --summary kept for a study
    assert (folder / "repeatability" / "repeatability.md").is_file()
    assert not (folder / "report").exists()


def test_pacer_keeps_the_spacing_after_a_stall() -> None:
    """A replay starved for 0.3 s goes on at the recorded 300 Hz; bursting would lose frames."""

    def publish_times(max_lag: float) -> list[float]:
        pacer, now, out = Pacer(start=10.0, max_lag=max_lag), 10.0, []
        for k in range(600):
            if k == 100:
                now += 0.3  # the process got no CPU for 0.3 s
            now += pacer.wait(k / 300, now)
            out.append(now)
        return out

    paced = publish_times(0.01)
    gaps = [b - a for a, b in itertools.pairwise(paced)]
    assert min(gaps[100:]) == pytest.approx(1 / 300)  # the recording's spacing, even after
    assert max(gaps) == pytest.approx(0.3)  # the stall itself: the rest shifts by it
    assert paced[-1] - paced[0] == pytest.approx(598 / 300 + 0.3)
    burst = publish_times(1e9)  # never shift (catch up): 90 overdue frames at one instant
    assert sum(1 for t in burst if t == burst[100]) >= 90
    fast = Pacer(start=0.0, rate=2.0)
    assert fast.wait(1.0, 0.2) == pytest.approx(0.3) and fast.slips == 0
