"""How a model's raw outputs become future positions (option `decoding`, every model, GRANP included).

- `absolute` (the LSTM baselines' and GRANP paper's originals): position = fut_mean + fut_std * raw,
  one z-score per axis pooled over all 25 future steps (the prepared training statistics);
  spreads in units of fut_std. At 1 s this needs the raw output right to a few
  thousandths of the pooled lon std (about 40 m), which is why it trails constant velocity.
- `absolute_per_step`: absolute positions z-scored per future step, position_t =
  mean_t + std_t * raw_t with each step's mean and std over the training futures;
  spreads in units of std_t (granp-paper: the paper's absolute decoding with a per-step scale).
- `displacement` (S-GAN's original): the raw outputs are the steps between successive
  future positions, position_t = position at t + sum_{s<=t} (step_mean + step_std * raw_s),
  steps z-scored with the training futures' step statistics; spreads in units of the
  per-step std of the training futures' positions.
- `cv_residual`: position = constant-velocity extrapolation + scale_t * raw, scale_t the
  per-step RMS of constant velocity's residuals on the training split; spreads in units
  of scale_t. An untrained network predicts constant velocity.

The per-step statistics are fitted on the training split by `fit` (called from the
model's `setup_training`) and travel in the checkpoint as buffers, so prepared data
needs no new fields. `cv_scale` (the residual RMS) is fitted whatever the decoding:
GRANP's scene context normalises its windows' constant-velocity residuals with it.
"""

from __future__ import annotations

import torch
from torch import nn

from granp.core.distributions import BivariateGaussian
from granp.core.errors import GranpError
from granp.models.cv import cv_extrapolation, residual_cov, sample_batches

DECODINGS = ("absolute", "absolute_per_step", "displacement", "cv_residual")
RHO_MAX = 1 - 1e-4


def check_decoding(kind: str) -> None:
    if kind not in DECODINGS:
        raise GranpError(f"option decoding: '{kind}' is not one of {', '.join(DECODINGS)}")


class Decoding(nn.Module):
    def __init__(self, kind: str, stats: dict, protocol):
        super().__init__()
        check_decoding(kind)
        self.kind, self.fut_steps, self.dt = kind, protocol.fut_steps, 1.0 / protocol.rate_hz
        self.register_buffer("fut_mean", torch.tensor(stats["fut_mean"], dtype=torch.float32))
        self.register_buffer("fut_std", torch.tensor(stats["fut_std"], dtype=torch.float32))
        self.register_buffer("step_mean", torch.zeros(2))
        self.register_buffer("step_std", torch.ones(2))
        self.register_buffer("per_step_mean", torch.zeros(protocol.fut_steps, 2))  # absolute_per_step
        self.register_buffer("spread", torch.ones(protocol.fut_steps, 2))  # per-step unit of the spreads
        self.register_buffer("cv_scale", torch.ones(protocol.fut_steps, 2))  # RMS of constant velocity's residuals

    @torch.no_grad()
    def fit(self, train_split, seed: int) -> None:
        self.cv_scale.copy_(residual_cov(train_split, seed=seed).diagonal(dim1=-2, dim2=-1).sqrt().clamp_min(1e-3))
        if self.kind == "cv_residual":
            self.spread.copy_(self.cv_scale)
        elif self.kind in ("displacement", "absolute_per_step"):
            fut = torch.cat([b["fut"] for b in sample_batches(train_split, seed=seed)]).double()  # [S, T, 2]
            self.spread.copy_(fut.std(0).clamp_min(1e-3).float())
            if self.kind == "absolute_per_step":
                self.per_step_mean.copy_(fut.mean(0).float())
            else:
                steps = torch.diff(torch.cat([torch.zeros_like(fut[:, :1]), fut], 1), dim=1).reshape(-1, 2)
                self.step_mean.copy_(steps.mean(0).float())
                self.step_std.copy_(steps.std(0).clamp_min(1e-3).float())

    @property
    def unit(self) -> torch.Tensor:
        """The unit of the raw spreads: [2] (absolute) or [25, 2]."""
        return self.fut_std if self.kind == "absolute" else self.spread

    def positions(self, raw: torch.Tensor, hist: torch.Tensor) -> torch.Tensor:
        """raw [B, ..., S, 2] for the first S <= 25 future steps, hist [B, 16, >=2] -> metres [B, ..., S, 2]."""
        s, lead = raw.shape[-2], (1,) * (raw.dim() - 3)
        if self.kind == "absolute":
            return self.fut_mean + self.fut_std * raw
        if self.kind == "absolute_per_step":
            return self.per_step_mean[:s] + self.spread[:s] * raw
        if self.kind == "displacement":
            start = hist[:, -1, :2].view(len(hist), *lead, 1, 2)
            return start + torch.cumsum(self.step_mean + self.step_std * raw, -2)
        base = cv_extrapolation(hist, self.fut_steps, self.dt)[:, :s].view(len(hist), *lead, s, 2)
        return base + self.spread[:s] * raw

    def normalise(self, fut: torch.Tensor, hist: torch.Tensor) -> torch.Tensor:
        """The inverse of `positions`: fut [B, 25, 2] metres, hist [B, 16, >=2] -> raw [B, 25, 2]."""
        if self.kind == "absolute":
            return (fut - self.fut_mean) / self.fut_std
        if self.kind == "absolute_per_step":
            return (fut - self.per_step_mean) / self.spread
        if self.kind == "displacement":
            steps = torch.diff(torch.cat([hist[:, -1:, :2], fut], 1), dim=1)
            return (steps - self.step_mean) / self.step_std
        return (fut - cv_extrapolation(hist, self.fut_steps, self.dt)) / self.spread

    def cv_residuals(self, hist: torch.Tensor, fut: torch.Tensor) -> torch.Tensor:
        """Constant velocity's residuals in units of cv_scale: hist [..., 16, >=2], fut [..., 25, 2]."""
        lead = hist.shape[:-2]
        base = cv_extrapolation(hist.reshape(-1, *hist.shape[-2:]), self.fut_steps, self.dt).view(
            *lead, self.fut_steps, 2
        )
        return (fut - base) / self.cv_scale

    def gaussian(self, raw: torch.Tensor, hist: torch.Tensor, sigma_floor_m: float) -> BivariateGaussian:
        """raw [B, ..., 25, 5] (mean x, y; log sigma x, y; rho before tanh) -> a BivariateGaussian in metres."""
        sigma = self.unit * torch.exp(raw[..., 2:4].clamp(-15.0, 8.0)) + sigma_floor_m
        return BivariateGaussian(self.positions(raw[..., :2], hist), sigma, RHO_MAX * torch.tanh(raw[..., 4]))
