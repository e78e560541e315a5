"""The emitter registry and the paper's Gaussian emitter (ROS-free)."""

from __future__ import annotations

import numpy as np
import pytest

from tensegrity_qd.core import EMITTERS, Archive, Emitter, GaussianEmitter, make_emitter
from tensegrity_qd.core.variation import mutate, random_parameters


def test_registry_names_the_valid_emitters() -> None:
    assert "gaussian" in EMITTERS
    with pytest.raises(ValueError, match=r"unknown emitter 'nope'.*gaussian"):
        make_emitter("nope")
    with pytest.raises(ValueError, match="bad options"):
        make_emitter("gaussian", bogus=1)
    with pytest.raises(ValueError, match="sigma"):
        make_emitter("gaussian", sigma=0)


def test_gaussian_is_an_emitter_and_matches_the_paper_mutation() -> None:
    em = make_emitter("gaussian", sigma=10.0)
    assert isinstance(em, Emitter) and isinstance(em, GaussianEmitter)
    archive = Archive()
    # empty archive: uniform random parameters, no parent
    assert em.ask(archive, np.random.default_rng(3)) == random_parameters(np.random.default_rng(3))
    assert em.parent_trial_id is None  # type: ignore[attr-defined]
    archive.add((100, 120, 140), 0.1, 0.0, 0.2, trial_id=7)
    p = em.ask(archive, np.random.default_rng(5))
    rng = np.random.default_rng(5)
    elite = archive.sample_elite(rng)
    assert p == mutate(elite.parameters, 10.0, rng)
    assert em.parent_trial_id == 7  # type: ignore[attr-defined]
    em.tell(p, None, None, archive)  # skipped/failed trials are told with None
