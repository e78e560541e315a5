"""Online correction of the repertoire's predictions with Gaussian processes (RTE / IT&E), ROS-free.

Reset-free Trial and Error (Chatzilygeroudis et al., RAS 2018) keeps the repertoire as the prior
mean and learns, from the steps the robot really made, how far each behavior is now off. Here one
scikit-learn :class:`~sklearn.gaussian_process.GaussianProcessRegressor` per behavior dimension
(dX, dY, dPsi) models ``measured - recorded`` as a function of the elite's recorded descriptor
(normalised into [0, 1]^3 by the grid bounds). The corrected prediction of elite ``i`` is
``recorded_i + GP mean(descriptor_i)``, its uncertainty the GP's standard deviation. With no data
(or with adaptation switched off) the prediction is the repertoire itself.

Hyperparameters are fixed (as in IT&E: with a handful of points a fitted length scale is noise):
a Matern 5/2 kernel with ``length_scale`` in normalised descriptor units, a signal std per
dimension (how far the damaged robot may differ) and a noise std per dimension (the trial-to-trial
spread of one behavior).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

from tensegrity_nav.repertoire import Repertoire

FloatArray = NDArray[np.float64]


def wrap(angle: FloatArray | float) -> FloatArray:
    """Wrap angles into [-pi, pi)."""
    return np.asarray((np.asarray(angle) + math.pi) % (2.0 * math.pi) - math.pi, dtype=np.float64)


@dataclass(frozen=True)
class GpSettings:
    """Fixed GP hyperparameters (m, m, rad per dimension; length scale in normalised units)."""

    length_scale: float = 0.2
    signal_std: tuple[float, float, float] = (0.10, 0.10, 0.8)
    noise_std: tuple[float, float, float] = (0.02, 0.02, 0.15)
    max_points: int = 400  # oldest observations are dropped beyond this (the robot may change)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.length_scale) and self.length_scale > 0):
            raise ValueError(f"length_scale must be > 0, got {self.length_scale!r}")
        for name in ("signal_std", "noise_std"):
            v = tuple(getattr(self, name))
            if len(v) != 3 or not all(math.isfinite(x) and x > 0 for x in v):
                raise ValueError(f"{name} needs 3 positive values (dX, dY, dPsi), got {v!r}")
        if self.max_points < 1:
            raise ValueError(f"max_points must be >= 1, got {self.max_points!r}")


class BehaviorModel:
    """Predicted behavior of every elite: the repertoire, corrected by GPs when ``adapt``."""

    def __init__(
        self, repertoire: Repertoire, adapt: bool = True, settings: GpSettings | None = None
    ) -> None:
        self.repertoire = repertoire
        self.adapt = adapt
        self.settings = settings or GpSettings()
        self._x = repertoire.normalised()
        self._obs_index: list[int] = []
        self._obs_delta: list[tuple[float, float, float]] = []
        self._mean = repertoire.behaviors.copy()
        self._std = np.zeros_like(self._mean)
        self._prior_std = np.broadcast_to(
            np.asarray(self.settings.signal_std), self._mean.shape
        ).copy()
        self._std[:] = self._prior_std if adapt else 0.0
        # the repertoire's own spread (repeat data): the step's noise, with or without adaptation
        self._spread = np.zeros_like(self._mean) if repertoire.spread is None else repertoire.spread
        self._std = np.hypot(self._std, self._spread)

    @property
    def observations(self) -> int:
        """Number of measured steps the model holds."""
        return len(self._obs_index)

    def reset(self) -> None:
        """Forget every observation (back to the repertoire)."""
        self._obs_index.clear()
        self._obs_delta.clear()
        self._refit()

    def observe(self, elite: int, measured: tuple[float, float, float] | FloatArray) -> None:
        """Add one step: elite ``elite`` made ``measured = (dX, dY, dPsi)``; refit the GPs."""
        if not 0 <= elite < len(self.repertoire):
            raise IndexError(f"elite {elite} outside 0..{len(self.repertoire) - 1}")
        m = np.asarray(measured, dtype=np.float64)
        if m.shape != (3,) or not np.all(np.isfinite(m)):
            raise ValueError(f"measured behavior must be 3 finite numbers, got {measured!r}")
        rec = self.repertoire.behaviors[elite]
        delta = (float(m[0] - rec[0]), float(m[1] - rec[1]), float(wrap(m[2] - rec[2])))
        self._obs_index.append(int(elite))
        self._obs_delta.append(delta)
        excess = len(self._obs_index) - self.settings.max_points
        if excess > 0:
            del self._obs_index[:excess]
            del self._obs_delta[:excess]
        self._refit()

    def _refit(self) -> None:
        rep = self.repertoire.behaviors
        if not self.adapt or not self._obs_index:
            self._mean = rep.copy()
            prior = self._prior_std.copy() if self.adapt else np.zeros_like(rep)
            self._std = np.hypot(prior, self._spread)
            return
        x = self._x[self._obs_index]
        y = np.asarray(self._obs_delta)
        s = self.settings
        mean = rep.copy()
        std = np.empty_like(rep)
        for k in range(3):
            kernel = ConstantKernel(s.signal_std[k] ** 2, "fixed") * Matern(
                s.length_scale, "fixed", nu=2.5
            ) + WhiteKernel(s.noise_std[k] ** 2, "fixed")
            gp = GaussianProcessRegressor(kernel=kernel, optimizer=None, normalize_y=False)
            gp.fit(x, y[:, k])
            mu, sd = gp.predict(self._x, return_std=True)
            # The white kernel's noise is in the predictive std: report the latent function's.
            latent = np.sqrt(np.maximum(np.asarray(sd) ** 2 - s.noise_std[k] ** 2, 0.0))
            mean[:, k] += mu
            std[:, k] = latent
        mean[:, 2] = wrap(mean[:, 2])
        self._mean, self._std = mean, np.hypot(std, self._spread)

    def predict(self) -> tuple[FloatArray, FloatArray]:
        """Predicted behaviors (N, 3) and their standard deviations (N, 3), robot frame."""
        return self._mean, self._std
