"""Reliability of Gaussian predictions: observed coverage of the p-ellipse for many levels p."""

from __future__ import annotations

import numpy as np
import torch

from granp.metrics.trajectory import SampleStates, horizon_steps

LEVELS = np.round(np.arange(0.50, 0.991, 0.01), 2)


def chi2_2dof(level: np.ndarray) -> np.ndarray:
    """Quantile of the chi-square distribution with 2 degrees of freedom: -2 ln(1 - p)."""
    return -2.0 * np.log1p(-np.asarray(level, dtype=np.float64))


class CoverageCurve(SampleStates):
    """Accumulates squared Mahalanobis distances at the horizons; `compute()` gives coverage per level."""

    def __init__(self, rate_hz: int = 5, levels: np.ndarray = LEVELS):
        super().__init__(("d2",))
        self.steps, self.levels = horizon_steps(rate_hz), np.asarray(levels)

    @torch.no_grad()
    def update(self, pred, fut: torch.Tensor) -> None:
        if not hasattr(pred, "mahalanobis2"):
            raise TypeError("a calibration curve needs Gaussian predictions (with mahalanobis2)")
        self._append(d2=pred.mahalanobis2(fut)[:, self.steps].double())

    def compute(self) -> np.ndarray:
        """Observed coverage [levels, horizons]."""
        d2 = self.arrays()["d2"]
        return (d2[None] <= chi2_2dof(self.levels)[:, None, None]).mean(1)
