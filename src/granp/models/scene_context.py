"""GRANP's neural process over a scene context (`context: scene`).

Each window (see granp.data.scenes) is encoded once per scene, in its own frame:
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


def offset_features(d: torch.Tensor, same: torch.Tensor, basis: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
    """d [..., 3] (d_lon m, d_lat m, d_t s <= 0), same [...], basis the (select, shift) of rbf_basis -> features [..., F]."""
    select, shift = basis
    # The exponent is capped at 80 (exp(-80) ~ 2e-35, still a normal float32): far windows would otherwise
    # give denormals, which make exp and everything after it several times slower on a CPU.
    rbf = torch.addmm(shift, d.reshape(-1, 3), select).square_().clamp_max_(80.0).neg_().exp_().view(*d.shape[:-1], -1)
    return torch.cat([rbf, same[..., None].to(d.dtype)], -1)


def rbf_basis(range_m: float, window_s: float) -> tuple[torch.Tensor, torch.Tensor]:
    """exp(-0.5 ((x - c) / w)^2) of every RBF at once is exp(-(x s - c s)^2) (s = sqrt(0.5) / w), and x s - c s
    for all RBFs is one product of d with `select` [3, RBFs] (each column one coordinate's s) plus `shift`
    [RBFs]. The model keeps both (buffers): built per call, their dozen small tensors cost a fifth of the
    features' time."""
    lon_w, t_w = 2 * range_m / (LON_CENTRES - 1), window_s / (TIME_CENTRES - 1)
    centres = (torch.linspace(-range_m, range_m, LON_CENTRES), torch.tensor(LAT_CENTRES_M),
               torch.linspace(-window_s, 0.0, TIME_CENTRES))  # fmt: skip
    widths = (lon_w, LAT_WIDTH_M, t_w)
    select = torch.block_diag(*[torch.full((1, len(c)), math.sqrt(0.5) / w) for c, w in zip(centres, widths)])
    shift = -torch.cat([c * (math.sqrt(0.5) / w) for c, w in zip(centres, widths)])
    return select, shift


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


class SceneWindows:
    """The encoded windows of S scenes [S, M, hidden] as each target of `scene` [B] reads them.

    With each target's `slot` among its scene's targets (batches from granp.data.scenes carry it),
    a product runs once per scene over all its targets ([S, slots x R, ...]) and no target copies its
    scene's windows. Without it (a traced graph, granp export: the slot count is data-dependent) each
    target gathers its scene's windows: the same products, with more memory moved.
    """

    def __init__(self, per_scene: torch.Tensor, scene: torch.Tensor, slot: torch.Tensor | None):
        self.per_scene, self.scene, self.slot = per_scene, scene, slot
        if slot is None:
            self.gathered = per_scene[scene]  # [B, M, hidden]
        else:
            self.slots = int(slot.max()) + 1 if len(slot) else 1

    def _by_scene(self, x: torch.Tensor, windows: torch.Tensor) -> torch.Tensor:
        """x [B, R, d]: each scene's targets' rows side by side, times `windows` [S, d, n] -> [B, R, n]."""
        s, rows = len(self.per_scene), x.shape[1]
        grid = x.new_zeros(s, self.slots, *x.shape[1:])
        grid[self.scene, self.slot] = x
        out = grid.view(s, self.slots * rows, -1) @ windows
        return out.view(s, self.slots, rows, -1)[self.scene, self.slot]

    def scores(self, x: torch.Tensor) -> torch.Tensor:
        """x [B, R, hidden] -> x . e_m for each window m of the target's scene: [B, R, M]."""
        if self.slot is None:
            return x @ self.gathered.transpose(1, 2)
        return self._by_scene(x, self.per_scene.transpose(1, 2))

    def mix(self, a: torch.Tensor) -> torch.Tensor:
        """a [B, R, M] -> sum_m a_m e_m over the target's scene's windows: [B, R, hidden]."""
        if self.slot is None:
            return a @ self.gathered
        return self._by_scene(a, self.per_scene)


class SceneAttention(nn.Module):
    """Targets [B, hidden] attend over their scene's windows, placed by offset features [B, M, F].

    A null slot (logit 0, value 0) lets a target take nothing from its context, and keeps
    the attention defined for a scene without windows.

    For speed no key or value is formed per (target, window): q . (W_k e + b_k) is
    (W_k^T q) . e + q . b_k, and sum_m a_m (W_v e_m + b_v) is W_v (sum_m a_m e_m) + b_v sum_m a_m,
    so the attention reads each window's encoding e (hidden wide) as it is (SceneWindows), where
    keys and values gathered per target moved eight times the data.
    """

    def __init__(self, hidden: int, heads: int):
        super().__init__()
        self.heads, self.dh = heads, hidden // heads
        self.q, self.kv = nn.Linear(hidden, hidden), nn.Linear(hidden, 2 * hidden)
        self.q_offset = nn.Linear(hidden, heads * N_OFFSET_FEATURES)
        self.v_offset = nn.Linear(heads * N_OFFSET_FEATURES, hidden, bias=False)
        self.out = nn.Linear(hidden, hidden)

    def forward(self, h: torch.Tensor, e: torch.Tensor, windows: torch.Tensor, scene: torch.Tensor, feats: torch.Tensor,
                valid: torch.Tensor, slot: torch.Tensor | None = None) -> torch.Tensor:  # fmt: skip
        """e [n, hidden] the real windows (packed) of windows [S, M]; valid [B, M] the pairs a target may use;
        slot [B] each target's position among its scene's targets, or None (see SceneWindows)."""
        b, hd, dh, hidden = len(h), self.heads, self.dh, e.shape[-1]
        per_scene = e.new_zeros(*windows.shape, hidden)
        per_scene[windows.nonzero(as_tuple=True)] = e  # by (scene, slot): exports to a row scatter
        read = SceneWindows(per_scene, scene, slot)
        (wk, wv), (bk, bv) = self.kv.weight.view(2, hd, dh, hidden), self.kv.bias.view(2, hd, dh)
        q = self.q(h).view(b, hd, dh)
        qk = torch.einsum("bkd,kdf->bkf", q, wk)  # W_k^T q per head: [B, H, hidden]
        logits = (read.scores(qk) + (q * bk).sum(-1, keepdim=True)) / math.sqrt(dh)  # [B, H, M]
        w = self.q_offset(h).view(b, hd, -1)
        logits = logits + w @ feats.transpose(1, 2)
        logits = logits.masked_fill(~valid[:, None, :], float("-inf"))
        logits = torch.cat([logits, logits.new_zeros(b, hd, 1)], -1)  # the null slot
        a = torch.softmax(logits, -1)[..., :-1]
        out = torch.einsum("bkf,kdf->bkd", read.mix(a), wv) + bv * a.sum(-1, keepdim=True)
        out = out.reshape(b, -1) + self.v_offset((a @ feats).reshape(b, -1))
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
