"""Decoder: [r*, H_T, z] per future step -> a bivariate Gaussian in metres.

The network's outputs become positions by the model's `decoding` (granp.models.decoding:
absolute, absolute_per_step, displacement or cv_residual), the spreads in that decoding's
unit. The last layer starts at zero, so an untrained model predicts the decoding's base
(e.g. constant velocity for cv_residual) with a spread of about 0.7 units.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from granp.distributions import BivariateGaussian


class GaussianDecoder(nn.Module):
    def __init__(self, hidden: int, sigma_floor: float = 0.01, rho_max: float = 0.95):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(3 * hidden, hidden), nn.ReLU(),
            nn.Linear(hidden, hidden), nn.ReLU(),
            nn.Linear(hidden, 5),
        )  # fmt: skip
        nn.init.zeros_(self.net[-1].weight)
        nn.init.zeros_(self.net[-1].bias)
        self.sigma_floor, self.rho_max = sigma_floor, rho_max

    def forward(self, r, h, z, decoding, hist) -> BivariateGaussian:
        """r, h [B, T, hidden], z [hidden] or [B, hidden], decoding a granp.models.decoding.Decoding,
        hist [B, 16, >=2] the targets' histories (what the decoding's base reads)."""
        z = z.expand(h.shape[0], -1) if z.dim() == 1 else z
        out = self.net(torch.cat([r, h, z[:, None].expand(-1, h.shape[1], -1)], dim=-1))
        mean = decoding.positions(out[..., :2], hist)
        sigma = decoding.unit * (self.sigma_floor + F.softplus(out[..., 2:4]))
        rho = self.rho_max * torch.tanh(out[..., 4])
        return BivariateGaussian(mean, sigma, rho)
