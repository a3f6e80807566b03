"""Constant velocity: the sanity floor, and the physics prior GRANP can decode around.

The velocity is the last history step's displacement; the Gaussian spread per
horizon is the covariance of its residuals on the training split, so the model has
an honest NLL.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from granp.core.distributions import BivariateGaussian
from granp.models.base import TrajectoryModel


def cv_extrapolation(hist: torch.Tensor, fut_steps: int, dt: float) -> torch.Tensor:
    """hist [B, T_h, >=2] (lat, lon relative to t) -> [B, fut_steps, 2]."""
    v = (hist[:, -1, :2] - hist[:, -2, :2]) / dt
    steps = torch.arange(1, fut_steps + 1, dtype=hist.dtype, device=hist.device)
    return hist[:, -1, None, :2] + v[:, None, :] * (steps[None, :, None] * dt)


def sample_batches(split, max_samples: int = 50_000, seed: int = 0, chunk: int = 8192):
    """Batches (of `chunk`) of a seeded random sample of at most `max_samples` samples of a split:
    what statistics fitted on the training split read."""
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(len(split), size=min(max_samples, len(split)), replace=False))
    for start in range(0, len(idx), chunk):
        yield split.batch(idx[start : start + chunk])


def residual_cov(split, max_samples: int = 50_000, seed: int = 0) -> torch.Tensor:
    """Covariance [T, 2, 2] of the constant-velocity residuals on (a sample of) a split."""
    proto = split.proto
    res = [b["fut"] - cv_extrapolation(b["hist"], proto.fut_steps, 1.0 / proto.rate_hz)
           for b in sample_batches(split, max_samples, seed)]  # fmt: skip
    r = torch.cat(res).double()  # [S, T, 2]
    r = r - r.mean(0, keepdim=True)
    return (torch.einsum("stx,sty->txy", r, r) / max(len(r) - 1, 1)).float()


@dataclass
class CVOptions:
    """Constant velocity has no hyperparameters."""


class ConstantVelocity(TrajectoryModel):
    """Registered as `cv`. Nothing is learnt by gradient steps: `setup_training` fits the spread on
    the training split of the set it is evaluated on (granp.evaluation.evaluate does this before every evaluation)."""

    Options = CVOptions
    needs_training = False
    note = "constant velocity from the last history step; Gaussian spread per horizon fitted on the training split"

    def __init__(self, options: CVOptions, stats: dict, protocol):
        super().__init__()
        self.options = options
        self.fut_steps, self.dt = protocol.fut_steps, 1.0 / protocol.rate_hz
        # A unit spread until setup_training fits it: a buffer, so it follows the model's device.
        self.register_buffer("cov", torch.eye(2).repeat(protocol.fut_steps, 1, 1))

    def setup_training(self, train_split, seed: int) -> None:
        self.cov.copy_(residual_cov(train_split, seed=seed))

    def forecast(self, batch: dict) -> BivariateGaussian:
        mean = cv_extrapolation(batch["hist"], self.fut_steps, self.dt)
        return BivariateGaussian.from_cov(mean, self.cov.expand(mean.shape[0], -1, -1, -1))
