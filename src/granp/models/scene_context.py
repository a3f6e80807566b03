"""GRANP's neural process over a scene context (`context: scene`).

Each window (see granp.datasets.scenes) is encoded once per scene, in its own frame:
its normalised history and its observed constant-velocity residuals (what the future
did against constant velocity, the part that tells how unpredictable traffic is now)
with their mask. An MLP over the flattened window replaces the paper's Conv-MLP: a
window is encoded once per scene, but there are a hundred of them per scene, and
per-step convolutions over all of them would cost more than the targets themselves.

Where a window lies relative to a target (longitudinal and lateral offset, time lag,
same vehicle or not) enters only after the encoding, in the attention: as a
query-dependent bias of the logits over a fixed basis of offset features, and as an
offset term of the values. Both are linear in the features, so the cost per
(target, window) pair is a few dozen multiply-adds, not an MLP.

The latent path pools the encoded windows of a scene into q(z | C) (one z per scene);
at training the posterior q(z | C u T) also pools the scene's targets, encoded as
windows whose futures are fully observed.
"""

from __future__ import annotations

import math

import torch
from torch import nn

# Basis of the target-relative offset: longitudinal and lateral RBFs, time-lag RBFs, same vehicle.
LAT_CENTRES_M = (-7.0, -3.5, 0.0, 3.5, 7.0)
LAT_WIDTH_M = 1.75
LON_CENTRES = 13
TIME_CENTRES = 4


def offset_features(d: torch.Tensor, same: torch.Tensor, range_m: float, window_s: float) -> torch.Tensor:
    """d [..., 3] (d_lon m, d_lat m, d_t s <= 0), same [...] -> features [..., F]."""
    lon_c = torch.linspace(-range_m, range_m, LON_CENTRES, device=d.device)
    lat_c = torch.tensor(LAT_CENTRES_M, device=d.device)
    t_c = torch.linspace(-window_s, 0.0, TIME_CENTRES, device=d.device)
    lon_w, t_w = 2 * range_m / (LON_CENTRES - 1), window_s / (TIME_CENTRES - 1)
    return torch.cat([
        torch.exp(-0.5 * ((d[..., :1] - lon_c) / lon_w) ** 2),
        torch.exp(-0.5 * ((d[..., 1:2] - lat_c) / LAT_WIDTH_M) ** 2),
        torch.exp(-0.5 * ((d[..., 2:3] - t_c) / t_w) ** 2),
        same[..., None].to(d.dtype),
    ], -1)  # fmt: skip


N_OFFSET_FEATURES = LON_CENTRES + len(LAT_CENTRES_M) + TIME_CENTRES + 1


class WindowEncoder(nn.Module):
    """hist [..., 16, 4] normalised, residual [..., 25, 2] normalised and masked, mask [..., 25] -> [..., hidden]."""

    def __init__(self, hist_steps: int, fut_steps: int, hidden: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(hist_steps * 4 + fut_steps * 3, hidden), nn.ReLU(),
            nn.Linear(hidden, hidden), nn.ReLU(),
            nn.Linear(hidden, hidden),
        )  # fmt: skip

    def forward(self, hist: torch.Tensor, residual: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        x = torch.cat([hist.flatten(-2), residual.flatten(-2), mask.to(hist.dtype)], -1)
        return self.net(x)


class SceneAttention(nn.Module):
    """Targets [B, hidden] attend over their scene's windows, placed by offset features [B, M, F].

    Keys and values are projected once per real window and gathered per target. A null slot
    (logit 0, value 0) lets a target take nothing from its context, and keeps the
    attention defined for a scene without windows.
    """

    def __init__(self, hidden: int, heads: int):
        super().__init__()
        self.heads, self.dh = heads, hidden // heads
        self.q, self.kv = nn.Linear(hidden, hidden), nn.Linear(hidden, 2 * hidden)
        self.q_offset = nn.Linear(hidden, heads * N_OFFSET_FEATURES)
        self.v_offset = nn.Linear(heads * N_OFFSET_FEATURES, hidden, bias=False)
        self.out = nn.Linear(hidden, hidden)

    def forward(self, h: torch.Tensor, e: torch.Tensor, windows: torch.Tensor, scene: torch.Tensor, feats: torch.Tensor,
                valid: torch.Tensor) -> torch.Tensor:  # fmt: skip
        """e [n, hidden] the real windows (packed) of windows [S, M]; valid [B, M] the pairs a target may use."""
        b, m, hd = len(h), windows.shape[1], self.heads
        q = self.q(h).view(b, hd, 1, self.dh)
        kv = e.new_zeros(*windows.shape, 2 * hd * self.dh)
        kv[windows.nonzero(as_tuple=True)] = self.kv(e)  # by (scene, slot): exports to a row scatter, not one per value
        k, v = kv[scene].view(b, m, 2, hd, self.dh).permute(2, 0, 3, 1, 4)  # 2 x [B, H, M, dh]
        logits = (q @ k.transpose(-1, -2)).squeeze(2) / math.sqrt(self.dh)  # [B, H, M]
        w = self.q_offset(h).view(b, hd, -1)
        logits = logits + w @ feats.transpose(1, 2)
        logits = logits.masked_fill(~valid[:, None, :], float("-inf"))
        logits = torch.cat([logits, logits.new_zeros(b, hd, 1)], -1)  # the null slot
        a = torch.softmax(logits, -1)[..., :-1]
        out = (a[:, :, None] @ v).reshape(b, -1)
        out = out + self.v_offset((a @ feats).reshape(b, -1))
        return self.out(out)


class SceneLatent(nn.Module):
    """Encoded windows -> q(z | set) per scene: MLP per window, masked mean, Gaussian with sigma bounded below."""

    def __init__(self, hidden: int, sigma_min: float = 0.1):
        super().__init__()
        self.encoder = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, hidden))
        self.head = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 2 * hidden))
        self.sigma_min = sigma_min

    def forward(self, sets: list[tuple[torch.Tensor, torch.Tensor]], scenes: int) -> torch.distributions.Normal:
        """sets: (encoded [n, hidden], scene of each [n]) pooled together per scene, of `scenes`."""
        total = count = 0
        for e, owner in sets:
            x = self.encoder(e)
            total = total + x.new_zeros(scenes, x.shape[-1]).index_add_(0, owner, x)
            count = count + x.new_zeros(scenes, 1).index_add_(
                0, owner, x.new_ones(x.shape[0], 1)
            )  # bincount, traceable
        pooled = total / count.clamp_min(1.0)  # an empty scene pools to zero: the "no context" prior
        mu, raw = self.head(pooled).chunk(2, dim=-1)
        return torch.distributions.Normal(mu, self.sigma_min + (1 - self.sigma_min) * torch.sigmoid(raw))
