"""The vectorised quaternion conversion equals the scalar one (the descriptor node relies on it)."""

from __future__ import annotations

import numpy as np

from tensegrity_qd.core import quaternion_to_matrix, quaternions_to_matrices


def test_vectorised_quaternions_match_scalar_conversion() -> None:
    rng = np.random.default_rng(4)
    q = rng.normal(size=(50, 3, 4))
    q[7, 1] = np.nan
    mats = quaternions_to_matrices(q)
    assert mats.shape == (50, 3, 3, 3)
    for i in (0, 7, 49):
        for b in range(3):
            expected = quaternion_to_matrix(*q[i, b])
            np.testing.assert_allclose(mats[i, b], expected, atol=1e-12, equal_nan=True)
    assert np.isnan(mats[7, 1]).all()
    ok = mats[0, 0]
    np.testing.assert_allclose(ok @ ok.T, np.eye(3), atol=1e-12)
