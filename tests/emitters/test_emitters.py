"""Every emitter on cheap analytic p -> b functions (ROS-free)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from emitters.analytic import rich_corner, run, smooth

from tensegrity_qd.core import EMITTERS, Archive, Emitter, make_emitter
from tensegrity_qd.core.emitters import CuriosityEmitter, IsoLineEmitter, SurrogateEmitter
from tensegrity_qd.core.emitters.surrogate import angle_probs, interval_probs
from tensegrity_qd.core.variation import random_parameters

FAST_SURROGATE = {"candidates": 300, "local_candidates": 200}
CHEAP = ("gaussian", "iso_line", "curiosity", "surrogate")


def _make(name: str, **extra: object) -> Emitter:
    opts: dict[str, object] = dict(FAST_SURROGATE) if name == "surrogate" else {}
    opts.update(extra)
    return make_emitter(name, **opts)


def test_registry_lists_every_emitter_and_rejects_bad_options() -> None:
    assert {"gaussian", "iso_line", "curiosity", "surrogate", "bop_elites"} <= set(EMITTERS)
    for name in CHEAP:
        em = _make(name)
        assert isinstance(em, Emitter) and em.name == name
    with pytest.raises(ValueError, match="iso_sigma"):
        make_emitter("iso_line", iso_sigma=0)
    with pytest.raises(ValueError, match="threshold"):
        make_emitter("curiosity", threshold=800)
    with pytest.raises(ValueError, match="explore"):
        make_emitter("surrogate", explore=1.5)
    with pytest.raises(ValueError, match="bad options"):
        make_emitter("surrogate", sigma=3)


@pytest.mark.parametrize("name", CHEAP)
def test_proposals_are_integer_speeds_above_the_threshold_and_deterministic(name: str) -> None:
    threshold = 300 if name != "gaussian" else 0  # the paper's emitter takes no threshold
    em = _make(name, **({"threshold": threshold} if threshold else {}))
    _archive, asked = run(em, smooth, n1=25, n2=15, seed=1, threshold=threshold)
    assert len(asked) == 15
    for p in asked:
        assert all(isinstance(v, int) and 0 <= v <= 255 for v in p), p
        assert sum(p) >= threshold, p
    # The same archive, emitter history and rng give the same proposal.
    again = _make(name, **({"threshold": threshold} if threshold else {}))
    _, asked2 = run(again, smooth, n1=25, n2=15, seed=1, threshold=threshold)
    assert asked2 == asked


@pytest.mark.parametrize("name", ["curiosity", "surrogate"])
def test_replaying_tell_rebuilds_the_emitter_exactly(name: str) -> None:
    """Resume: a fresh emitter told the same records asks what the original asks next."""
    em = _make(name)
    archive, asked = run(em, smooth, n1=20, n2=13, seed=2)
    fresh = _make(name)
    replay_archive = Archive()
    history: list[tuple[int, int, int] | None] = [None] * 20
    for k, p in enumerate(history + list(asked)):  # the same trials, told in order, never asked
        q = random_parameters(np.random.default_rng([2, k])) if p is None else p
        b = smooth(q, k)
        r = replay_archive.add(q, *b, k)
        fresh.tell(q, b, r.fitness, replay_archive)
    assert replay_archive == archive
    rng_a, rng_b = np.random.default_rng([2, 99]), np.random.default_rng([2, 99])
    assert fresh.ask(replay_archive, rng_b) == em.ask(archive, rng_a)


def test_iso_line_children_lie_along_the_line_between_two_elites() -> None:
    archive = Archive()
    archive.add((40, 40, 40), 0.30, 0.0, 0.0, trial_id=0)
    archive.add((220, 220, 220), -0.30, 0.0, 0.0, trial_id=1)
    em = IsoLineEmitter(iso_sigma=2.0, line_sigma=0.5)
    rng = np.random.default_rng(0)
    off_line, spread = [], []
    for _ in range(300):
        c = np.array(em.ask(archive, rng), dtype=np.float64)
        spread.append(float(c[0]))
        # distance from the diagonal f1 = f2 = f3
        off_line.append(float(np.linalg.norm(c - c.mean())))
    assert np.percentile(off_line, 95) < 8.0  # iso noise only: a few speed units off the line
    assert np.std(spread) > 30.0  # but far along it (a Gaussian of sigma 2 would not move)


def test_curiosity_prefers_parents_whose_children_enter_the_archive() -> None:
    em = CuriosityEmitter(sigma=5.0)
    archive = Archive()
    for k, (p, b) in enumerate([((50, 50, 50), (0.01, 0.01, 0.0)), ((200, 200, 200), (-0.3, -0.3, 2.0))]):  # fmt: skip
        r = archive.add(p, *b, k)
        em.tell(p, b, r.fitness, archive)
    # children next to (50,50,50) keep entering new bins; children near (200,200,200) never do
    for i in range(6):
        p, b = (52, 49, 51), (0.07 * (i + 1) - 0.35, 0.3, 0.0)
        r = archive.add(p, *b, 10 + i)
        em.tell(p, b, r.fitness, archive)
        q, bq = (199, 201, 200), (-0.3, -0.3, 2.0)  # the same bin, no better
        r = archive.add(q, *bq, 20 + i)
        em.tell(q, bq, r.fitness, archive)
    bin_a = archive.index(0.01, 0.01, 0.0)[0]
    bin_b = archive.index(-0.3, -0.3, 2.0)[0]
    assert em.scores[bin_a] > 0 > em.scores[bin_b]
    w = em.weights([bin_a, bin_b])
    assert w[0] > 3 * w[1]


def test_curiosity_spends_more_trials_in_the_productive_corner_than_uniform_selection() -> None:
    inside_c, inside_g = 0, 0
    for seed in range(3):  # seeded: deterministic (measured 246 vs 209)
        _, asked_c = run(_make("curiosity"), rich_corner, n1=40, n2=120, seed=seed)
        _, asked_g = run(_make("gaussian"), rich_corner, n1=40, n2=120, seed=seed)
        inside_c += sum(p[0] > 200 for p in asked_c)
        inside_g += sum(p[0] > 200 for p in asked_g)
    assert inside_c > 1.1 * inside_g, (inside_c, inside_g)


def test_bin_probabilities_sum_to_one_and_clip_into_the_edges() -> None:
    edges = np.linspace(-0.36, 0.36, 13)
    p = interval_probs(np.array([0.0, 5.0]), np.array([0.05, 0.01]), edges)
    assert p.shape == (2, 12)
    assert np.allclose(p.sum(axis=1), 1.0)
    assert p[1, -1] == pytest.approx(1.0)  # far out of range: the edge bin (archive clipping)
    a = angle_probs(np.array([math.pi - 0.01]), np.array([0.05]), np.linspace(-math.pi, math.pi, 7))  # fmt: skip
    assert a.sum() == pytest.approx(1.0)
    assert a[0, 0] > 0.3 and a[0, -1] > 0.3  # wraps around +-pi


def test_surrogate_fills_more_bins_than_random_on_a_smooth_function() -> None:
    """Certain on this function: a model of p -> b aims each trial at an empty bin."""
    gains_s, gains_r = [], []
    for seed in range(2):
        a_r, _ = run(None, smooth, n1=30, n2=70, seed=seed)
        em = _make("surrogate")
        a_s, _ = run(em, smooth, n1=30, n2=70, seed=seed)
        base, _ = run(None, smooth, n1=30, n2=0, seed=seed)
        gains_s.append(len(a_s) - len(base))
        gains_r.append(len(a_r) - len(base))
        assert isinstance(em, SurrogateEmitter) and em.data_size == 100
    # seeded, deterministic: measured 131 vs 106 new bins from 2 x 70 trials
    assert sum(gains_s) >= 1.2 * sum(gains_r), (gains_s, gains_r)
    assert sum(gains_s) >= 0.85 * 2 * 70  # nearly every surrogate trial finds a new bin


def test_surrogate_predicts_the_function_it_learned() -> None:
    em = SurrogateEmitter(**FAST_SURROGATE)  # type: ignore[arg-type]
    archive, _ = run(em, smooth, n1=120, n2=0, seed=3)
    probe = np.array([[150, 90, 60], [230, 80, 200], [60, 220, 120]])
    mx, sx, my, sy, mpsi, spsi = em.predict(probe, archive)
    truth = np.array([smooth(tuple(int(v) for v in p), 0) for p in probe])
    assert np.all(np.abs(mx - truth[:, 0]) < 0.05) and np.all(np.abs(my - truth[:, 1]) < 0.05)
    dpsi = np.angle(np.exp(1j * (mpsi - truth[:, 2])))
    assert np.all(np.abs(dpsi) < 0.8)  # within a 60-degree bin width of the truth
    assert np.all(sx < 0.1) and np.all(sy < 0.1) and np.all(spsi < 1.5)
    # the errors are within the predicted uncertainty (calibrated, not over-confident)
    assert np.all(np.abs(mx - truth[:, 0]) < 3 * sx) and np.all(np.abs(my - truth[:, 1]) < 3 * sy)
    # an empty archive: every bin is empty, P(empty) is 1; a full probe bin lowers it
    pe = em.empty_probability(probe, Archive())
    assert np.allclose(pe, 1.0)
    assert np.all(em.empty_probability(probe, archive) < 1.0)


def test_bop_elites_asks_integer_speeds_deterministically_from_the_arm_rng() -> None:
    em = make_emitter("bop_elites", search_nrestarts=1)
    archive, asked = run(em, smooth, n1=15, n2=1, seed=4)
    again = make_emitter("bop_elites", search_nrestarts=1)
    _, asked_again = run(again, smooth, n1=15, n2=1, seed=4)
    assert asked == asked_again  # the Sobol stream is seeded from the arm's rng
    assert all(isinstance(v, int) and 0 <= v <= 255 for v in asked[0])
    assert em.data_size == 16  # type: ignore[attr-defined]
    em.tell((1, 2, 3), None, None, archive)  # skipped: a still robot for the GP
    assert em.data_size == 17  # type: ignore[attr-defined]


def test_surrogate_learns_from_elites_it_was_never_told_about() -> None:
    """A scheduler that tells the emitter only its own trials: the shared phase is in the archive."""
    archive, _ = run(None, smooth, n1=60, n2=0, seed=5)
    em = SurrogateEmitter(**FAST_SURROGATE)  # type: ignore[arg-type]
    assert em.data_size == 0
    rng = np.random.default_rng(7)
    p = em.ask(archive, rng)
    assert p != random_parameters(np.random.default_rng(7))  # the model was used, not random
    assert 0.0 < em.last_score <= 1.0
    e = archive.elites()[0]
    mx, _, my, _, _, _ = em.predict(np.array([e.parameters]), archive)
    assert abs(mx[0] - e.dx) < 0.05 and abs(my[0] - e.dy) < 0.05
