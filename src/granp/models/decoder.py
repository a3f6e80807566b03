"""Decoder: [r*, H_T, z] per future step -> a bivariate Gaussian in metres.

The network's outputs become positions by the model's `decoding` (granp.models.decoding:
absolute, absolute_per_step, displacement or cv_residual), the spreads in that decoding's
unit. The last layer starts at zero, so an untrained model predicts the decoding's base
(e.g. constant velocity for cv_residual) with a spread of about 0.7 units.

`spread_from`: "all", one network reads [r*, H_T, z] for the mean and the spread; "h_z",
the spread (sigmas and rho) has its own network over [H_T, z] alone, so what the
context says about how unpredictable traffic is now can reach the spread only
through z (one per scene), not through the per-target r*.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from granp.core.distributions import BivariateGaussian

SPREAD_FROM = ("all", "h_z")


def _mlp(n_in: int, hidden: int, n_out: int) -> nn.Sequential:
    net = nn.Sequential(
        nn.Linear(n_in, hidden), nn.ReLU(),
        nn.Linear(hidden, hidden), nn.ReLU(),
        nn.Linear(hidden, n_out),
    )  # fmt: skip
    nn.init.zeros_(net[-1].weight)
    nn.init.zeros_(net[-1].bias)
    return net


def _run(net: nn.Sequential, parts: list[torch.Tensor]) -> torch.Tensor:
    """`net` over the concatenation of `parts` [B, T or 1, d_i] (broadcast over T): the first layer
    multiplies each part at its own size, so a part that is the same at every future step (r* with
    scene context, z) is multiplied once per target, not once per step."""
    first = net[0]
    x = first.bias
    for w, part in zip(first.weight.split([p.shape[-1] for p in parts], dim=1), parts):
        x = x + F.linear(part, w)
    return net[1:](x)


class GaussianDecoder(nn.Module):
    def __init__(self, hidden: int, sigma_floor: float = 0.01, rho_max: float = 0.95, spread_from: str = "all"):
        super().__init__()
        self.net = _mlp(3 * hidden, hidden, 5 if spread_from == "all" else 2)
        self.spread_net = _mlp(2 * hidden, hidden, 3) if spread_from == "h_z" else None
        self.sigma_floor, self.rho_max = sigma_floor, rho_max

    def forward(self, r, h, z, decoding, hist) -> BivariateGaussian:
        """r [B, T or 1, hidden], h [B, T, hidden], z [hidden] or [B, hidden], decoding a
        granp.models.decoding.Decoding, hist [B, 16, >=2] the targets' histories (what the decoding's base reads)."""
        z = (z.expand(h.shape[0], -1) if z.dim() == 1 else z)[:, None]
        out = _run(self.net, [r, h, z])
        if self.spread_net is not None:
            out = torch.cat([out, _run(self.spread_net, [h, z])], -1)
        mean = decoding.positions(out[..., :2], hist)
        sigma = decoding.unit * (self.sigma_floor + F.softplus(out[..., 2:4]))
        rho = self.rho_max * torch.tanh(out[..., 4])
        return BivariateGaussian(mean, sigma, rho)
