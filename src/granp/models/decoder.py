"""Decoders: [r*, H_T, z] per future step -> a bivariate Gaussian in metres (the paper's), or a
mixture of K of them whose weights, means and spreads all read r*, H_T and z (MixtureDecoder).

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

from granp.core.distributions import BivariateGaussian, GaussianMixture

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


# The components' lateral means start this many decoding units apart (about a lane's width at 5 s in
# cv_residual units on highway traffic), so that they differ from the first step and each can take a
# future of its own (stay in the lane, move over left, move over right); with equal starts the
# mixture's likelihood gives every component the same gradient and they never part.
MODE_SPACING = 1.5


class MixtureDecoder(nn.Module):
    """[r*, H_T, z] -> a mixture of `modes` bivariate Gaussians per future step, one set of weights per
    target (a mode is a whole future: a lane change is one from the first step to the last). The
    weights read the targets' r* and H_T averaged over the future steps, and z; every component's mean
    and spread read them per step, as GaussianDecoder's. Modes are learned without labels, by the
    mixture's likelihood alone (a mixture density network's training): no manoeuvre is given, not even
    in training. Predictions are a GaussianMixture whose point prediction is the mixture's mean."""

    def __init__(self, hidden: int, modes: int, sigma_floor: float = 0.01, rho_max: float = 0.95,
                 spread_from: str = "all"):  # fmt: skip
        super().__init__()
        self.modes = modes
        self.per_mode = 5 if spread_from == "all" else 2
        self.net = _mlp(3 * hidden, hidden, modes * self.per_mode)
        self.spread_net = _mlp(2 * hidden, hidden, modes * 3) if spread_from == "h_z" else None
        self.weight_net = _mlp(3 * hidden, hidden, modes)
        self.sigma_floor, self.rho_max = sigma_floor, rho_max
        with torch.no_grad():  # lateral starts -MODE_SPACING .. +MODE_SPACING, the middle one at 0
            lateral = MODE_SPACING * (torch.arange(modes, dtype=torch.float32) - (modes - 1) / 2)
            self.net[-1].bias.view(modes, self.per_mode)[:, 0] = lateral

    def forward(self, r, h, z, decoding, hist) -> GaussianMixture:
        """As GaussianDecoder.forward; weights [B, K], components [B, K, T, ...]."""
        z = (z.expand(h.shape[0], -1) if z.dim() == 1 else z)[:, None]
        b, t = h.shape[:2]
        out = _run(self.net, [r, h, z]).view(b, t, self.modes, self.per_mode)
        if self.spread_net is not None:
            out = torch.cat([out, _run(self.spread_net, [h, z]).view(b, t, self.modes, 3)], -1)
        out = out.permute(0, 2, 1, 3)  # [B, K, T, 5]
        mean = decoding.positions(out[..., :2], hist)  # every mode at once: the base broadcasts over K
        sigma = decoding.unit * (self.sigma_floor + F.softplus(out[..., 2:4]))
        rho = self.rho_max * torch.tanh(out[..., 4])
        logits = _run(self.weight_net, [r.mean(1, keepdim=True), h.mean(1, keepdim=True), z])[:, 0]
        return GaussianMixture(logits.softmax(-1), BivariateGaussian(mean, sigma, rho), point="mean")
