"""Surrogate-guided emitter: aim each trial at an empty bin with a GP model of p -> b.

In the spirit of SAIL (Gaier, Asteroth & Mouret 2018) for a tiny search space: a scikit-learn
Gaussian process (Matern 5/2 + white noise, shared by the outputs) learns
``(dX, dY, cos dPsi, sin dPsi)`` from the integer speeds of every trial told so far. Each ask
scores a pool of candidates (uniform integer speeds plus Gaussian mutations of elites) by the
predicted probability that the trial lands in a bin that is still empty: the predictive mean and
standard deviation (model uncertainty plus the robot's trial-to-trial noise, which the white
kernel learns) give per-dimension bin probabilities — dX and dY clipped into the edge bins as
the archive does, dPsi as a wrapped normal from the linearised ``atan2`` — whose product over
the grid, summed over the empty bins, is the score. Exploration: with probability ``explore``
the candidate with the largest predictive uncertainty is taken instead.

Training data: every trial told, plus the archive's elites it was not told about (a scheduler
may tell an emitter only the trials it proposed, not the shared first phase).

Noise-aware variant (``reproducible=True``, registered as ``noisy_surrogate``): the score is the
probability that a trial **and a re-run** both land in the same empty bin, so it aims at bins the
robot repeats rather than at ones reached on the lucky side of the noise. The GP's white kernel
is the robot's trial-to-trial noise, the rest of its predictive variance the model's doubt about
the noise-free behavior ``f(p)``; per dimension ``E_f[P(f + noise in bin)^2]`` (Gauss-Hermite
over ``f``), multiplied over the dimensions and summed over the empty bins.

Determinism: the kernel hyperparameters are re-optimised from the same initial kernel each
time the number of data crosses a multiple of ``refit_every`` (on exactly those data) and held
fixed in between, so a model rebuilt by replaying ``tell`` over an arm's records (resume)
equals the uninterrupted one; the candidates come from the arm's ``rng``.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy.special import ndtr
from sklearn.exceptions import ConvergenceWarning  # type: ignore[import-untyped]
from sklearn.gaussian_process import GaussianProcessRegressor  # type: ignore[import-untyped]
from sklearn.gaussian_process.kernels import (  # type: ignore[import-untyped]
    ConstantKernel,
    Kernel,
    Matern,
    WhiteKernel,
)

from tensegrity_qd.core.archive import Archive
from tensegrity_qd.core.emitters.base import Measure, Params
from tensegrity_qd.core.variation import (
    P_MAX,
    check_positive,
    check_threshold,
    random_parameters,
    to_parameters,
)


def _check_count(name: str, value: int, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def interval_probs(mean: np.ndarray, std: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """P(x in each bin) for normals ``N(mean, std)``; outer bins extend to +-inf (clipping).

    ``mean``, ``std``: (m,); ``edges``: (n + 1,) increasing; returns (m, n).
    """
    inner = edges[1:-1]
    cdf = ndtr((inner[None, :] - mean[:, None]) / std[:, None])
    full = np.concatenate([np.zeros((len(mean), 1)), cdf, np.ones((len(mean), 1))], axis=1)
    out: np.ndarray = np.diff(full, axis=1)
    return out


def angle_probs(mean: np.ndarray, std: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """P(angle in each bin) for wrapped normals; ``edges`` cover [-pi, pi]; returns (m, n)."""
    out = np.zeros((len(mean), len(edges) - 1))
    for k in (-2, -1, 0, 1, 2):
        z = (edges[None, :] - mean[:, None] + 2.0 * math.pi * k) / std[:, None]
        out += np.diff(ndtr(z), axis=1)
    norm: np.ndarray = out / np.maximum(out.sum(axis=1, keepdims=True), 1e-300)
    return norm


def default_kernel() -> Kernel:
    """Initial kernel: amplitude x anisotropic Matern 5/2 on speeds / 255, plus white noise."""
    return ConstantKernel(1.0, (1e-2, 1e2)) * Matern(
        length_scale=[0.3, 0.3, 0.3], length_scale_bounds=(0.02, 5.0), nu=2.5
    ) + WhiteKernel(0.05, (1e-4, 2.0))


class SurrogateEmitter:
    """Propose the candidate most likely to land in an empty bin under a GP model of p -> b."""

    name = "surrogate"

    def __init__(
        self,
        candidates: int = 1500,
        local_candidates: int = 1000,
        local_sigma: float = 20.0,
        explore: float = 0.1,
        refit_every: int = 10,
        min_data: int = 10,
        threshold: int = 0,
        reproducible: bool = False,
    ) -> None:
        """Configure (ValueError names a bad option)."""
        if not isinstance(reproducible, bool):
            raise ValueError(f"reproducible must be true or false, got {reproducible!r}")
        self.reproducible = reproducible
        if reproducible:
            self.name = "noisy_surrogate"
        self.candidates = _check_count("candidates", candidates, 1)
        self.local_candidates = _check_count("local_candidates", local_candidates, 0)
        self.local_sigma = check_positive("local_sigma", local_sigma)
        if isinstance(explore, bool) or not isinstance(explore, (int, float)):
            raise ValueError(f"explore must be a probability 0..1, got {explore!r}")
        if not 0.0 <= float(explore) <= 1.0:
            raise ValueError(f"explore must be a probability 0..1, got {explore!r}")
        self.explore = float(explore)
        self.refit_every = _check_count("refit_every", refit_every, 1)
        self.min_data = _check_count("min_data", min_data, 2)
        self.threshold = check_threshold(threshold)
        self._x: list[tuple[int, int, int]] = []
        self._y: list[tuple[float, float, float, float]] = []
        self._told: set[tuple[int, int, int, float, float, float]] = set()
        self._told_p: set[tuple[int, int, int]] = set()
        self._gp: GaussianProcessRegressor | None = None
        self._fitted_key: tuple[int, tuple[tuple[int, int, int], ...]] | None = None
        self._kernel: Kernel | None = None
        self._kernel_n = -1
        self.last_score = math.nan  # predicted P(empty bin) of the last proposal (diagnostics)

    @property
    def data_size(self) -> int:
        """Trials with a behavior told so far."""
        return len(self._x)

    def tell(self, parameters: Params, behavior: Measure | None, fitness: float | None,
             archive: Archive) -> None:  # fmt: skip
        """Add a trial to the training data (skipped or failed trials carry no behavior)."""
        del fitness, archive
        if behavior is None:
            return
        dx, dy, dpsi = (float(v) for v in behavior)
        p = (int(parameters[0]), int(parameters[1]), int(parameters[2]))
        self._x.append(p)
        self._y.append((dx, dy, math.cos(dpsi), math.sin(dpsi)))
        self._told.add((*p, dx, dy, dpsi))
        self._told_p.add(p)

    def _data(self, archive: Archive) -> tuple[list[tuple[int, int, int]], list[tuple[float, float, float, float]]]:  # fmt: skip
        """Told trials, then the archive's elites it was not told about (a shared phase)."""
        xs, ys = list(self._x), list(self._y)
        for e in archive.elites():
            told = (*e.parameters, e.dx, e.dy, e.dpsi) in self._told
            if not told and e.parameters not in self._told_p:  # a median of told runs: not new
                xs.append(e.parameters)
                ys.append((e.dx, e.dy, math.cos(e.dpsi), math.sin(e.dpsi)))
        return xs, ys

    # -- model ----------------------------------------------------------------------------
    def _features(self, p: np.ndarray) -> np.ndarray:
        x: np.ndarray = np.asarray(p, dtype=np.float64) / P_MAX
        return x

    def _targets(self, y: np.ndarray, archive: Archive) -> np.ndarray:
        sx, sy = (max(abs(lo), abs(hi)) for lo, hi in zip(archive.spec.lower[:2], archive.spec.upper[:2], strict=True))  # fmt: skip
        scaled: np.ndarray = y / np.array([sx, sy, 1.0, 1.0])
        return scaled

    def _fit(self, archive: Archive) -> GaussianProcessRegressor:
        xs, ys = self._data(archive)
        n = len(xs)
        key = (len(self._x), tuple(xs[len(self._x) :]))
        if self._gp is not None and self._fitted_key == key:
            return self._gp
        x = self._features(np.array(xs))
        y = self._targets(np.array(ys), archive)
        n_opt = (n // self.refit_every) * self.refit_every
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", category=ConvergenceWarning)
            if self._kernel is None or self._kernel_n != n_opt:
                m = max(n_opt, self.min_data)
                gp = GaussianProcessRegressor(default_kernel(), normalize_y=True)
                gp.fit(x[:m], y[:m])
                self._kernel, self._kernel_n = gp.kernel_, n_opt
            gp = GaussianProcessRegressor(self._kernel, normalize_y=True, optimizer=None)
            gp.fit(x, y)
        self._gp, self._fitted_key = gp, key
        return gp

    def predict(
        self, p: np.ndarray, archive: Archive
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Predictive (mean, std) of dX, dY (m) and dPsi (rad) for integer speeds ``p`` (m, 3)."""
        gp = self._fit(archive)
        mu, sd = gp.predict(self._features(p), return_std=True)
        mu, sd = np.atleast_2d(mu), np.atleast_2d(sd)
        sx, sy = (max(abs(lo), abs(hi)) for lo, hi in zip(archive.spec.lower[:2], archive.spec.upper[:2], strict=True))  # fmt: skip
        c, s = mu[:, 2], mu[:, 3]
        r2 = np.maximum(c * c + s * s, 1e-2)
        psi = np.arctan2(s, c)
        psi_sd = np.minimum(
            np.sqrt(c * c * sd[:, 3] ** 2 + s * s * sd[:, 2] ** 2) / r2, 2 * math.pi
        )
        floor = 1e-6
        return (
            mu[:, 0] * sx,
            np.maximum(sd[:, 0] * sx, floor),
            mu[:, 1] * sy,
            np.maximum(sd[:, 1] * sy, floor),
            psi,
            np.maximum(psi_sd, floor),
        )

    def noise_std(self, archive: Archive) -> tuple[float, float, float]:
        """The trial-to-trial noise the GP learnt: sd of dX, dY (m) and of cos/sin dPsi."""
        gp = self._fit(archive)
        level = float(gp.kernel_.k2.noise_level)
        ystd = np.broadcast_to(np.asarray(getattr(gp, "_y_train_std", 1.0), dtype=np.float64), (4,))
        sd = np.sqrt(level) * ystd
        sx, sy = (max(abs(lo), abs(hi)) for lo, hi in zip(archive.spec.lower[:2], archive.spec.upper[:2], strict=True))  # fmt: skip
        return float(sd[0] * sx), float(sd[1] * sy), float(max(sd[2], sd[3]))

    def reproducible_probability(self, p: np.ndarray, archive: Archive) -> np.ndarray:
        """P(a trial and a re-run of each row of ``p`` land in the same empty bin)."""
        mx, tx, my, ty, mpsi, tpsi = self.predict(p, archive)
        nx, ny, nc = self.noise_std(archive)
        gp = self._fit(archive)
        mu = np.atleast_2d(gp.predict(self._features(p)))
        r = np.sqrt(np.maximum(mu[:, 2] ** 2 + mu[:, 3] ** 2, 1e-2))
        npsi = np.minimum(nc / r, 2 * math.pi)  # the noise of the angle, linearised like predict
        spec = archive.spec
        edges = [np.linspace(lo, hi, n + 1) for lo, hi, n in zip(spec.lower, spec.upper, spec.bins, strict=True)]  # fmt: skip
        nodes, weights = np.polynomial.hermite.hermgauss(7)
        weights = weights / math.sqrt(math.pi)

        def twice(mean: np.ndarray, total: np.ndarray, noise: np.ndarray | float,
                  e: np.ndarray, angle: bool) -> np.ndarray:  # fmt: skip
            noise_a = np.maximum(np.broadcast_to(np.asarray(noise, dtype=np.float64), mean.shape), 1e-6)
            model = np.sqrt(np.maximum(total**2 - noise_a**2, 1e-12))
            out = np.zeros((len(mean), len(e) - 1))
            for x, w in zip(nodes, weights, strict=True):
                f = mean + math.sqrt(2.0) * model * x
                q = angle_probs(f, noise_a, e) if angle else interval_probs(f, noise_a, e)
                out += w * q * q
            return out

        px = twice(mx, tx, nx, edges[0], False)
        py = twice(my, ty, ny, edges[1], False)
        ppsi = twice(mpsi, tpsi, npsi, edges[2], True)
        empty = np.ones(spec.bins, dtype=np.float64)
        for e in archive.elites():
            empty[e.bin_index] = 0.0
        score: np.ndarray = np.einsum("mi,mj,mk,ijk->m", px, py, ppsi, empty, optimize=True)
        return score

    def empty_probability(self, p: np.ndarray, archive: Archive) -> np.ndarray:
        """Predicted probability that a trial of each row of ``p`` lands in an empty bin."""
        mx, sx, my, sy, mpsi, spsi = self.predict(p, archive)
        spec = archive.spec
        edges = [np.linspace(lo, hi, n + 1) for lo, hi, n in zip(spec.lower, spec.upper, spec.bins, strict=True)]  # fmt: skip
        px = interval_probs(mx, sx, edges[0])
        py = interval_probs(my, sy, edges[1])
        ppsi = angle_probs(mpsi, spsi, edges[2])
        empty = np.ones(spec.bins, dtype=np.float64)
        for e in archive.elites():
            empty[e.bin_index] = 0.0
        # sum_ijk px_i py_j ppsi_k empty_ijk, per candidate
        score: np.ndarray = np.einsum("mi,mj,mk,ijk->m", px, py, ppsi, empty, optimize=True)
        return score

    # -- proposals ------------------------------------------------------------------------
    def _pool(self, archive: Archive, rng: np.random.Generator) -> np.ndarray:
        uniform = rng.integers(0, P_MAX + 1, size=(self.candidates, 3))
        elites = archive.elites()
        if elites and self.local_candidates > 0:
            parents = np.array([e.parameters for e in elites], dtype=np.float64)
            pick = rng.integers(len(parents), size=self.local_candidates)
            local = parents[pick] + rng.normal(
                0.0, self.local_sigma, size=(self.local_candidates, 3)
            )
            local = np.clip(np.rint(local), 0, P_MAX).astype(np.int64)
            pool = np.vstack([uniform, local])
        else:
            pool = uniform
        keep = pool.sum(axis=1) >= self.threshold
        return pool[keep] if keep.any() else pool

    def ask(self, archive: Archive, rng: np.random.Generator) -> tuple[int, int, int]:
        """Most promising candidate (random parameters until ``min_data`` trials are known)."""
        if len(self._data(archive)[0]) < self.min_data:
            self.last_score = math.nan
            return random_parameters(rng, self.threshold)
        explore = rng.random() < self.explore
        pool = self._pool(archive, rng)
        if explore:
            _, sx, _, sy, _, spsi = self.predict(pool, archive)
            spec = archive.spec
            width = np.subtract(spec.upper, spec.lower) / np.asarray(spec.bins)
            k = int(np.argmax(sx / width[0] + sy / width[1] + spsi / width[2]))
            self.last_score = math.nan
        else:
            if self.reproducible:
                score = self.reproducible_probability(pool, archive)
            else:
                score = self.empty_probability(pool, archive)
            k = int(np.argmax(score))
            self.last_score = float(score[k])
        return to_parameters(pool[k])
