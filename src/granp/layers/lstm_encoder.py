"""Per-vehicle LSTM encoders (weights shared over the target and its neighbours); the Gaussian
output head the baselines share is granp.models.decoding."""

from __future__ import annotations

import torch
from torch import nn


class TrackEncoder(nn.Module):
    """Each step's input through a linear embedding and an activation, then an LSTM.

    x [..., T, in_dim] -> (outputs [..., T, hidden], final hidden state [..., hidden]);
    any leading dimensions (batch, neighbours) are flattened into the LSTM's batch.
    """

    def __init__(self, in_dim: int, emb: int, hidden: int, activation: nn.Module | None = None):
        super().__init__()
        self.embed = nn.Linear(in_dim, emb)
        self.act = activation if activation is not None else nn.LeakyReLU(0.1)
        self.lstm = nn.LSTM(emb, hidden, batch_first=True)
        self.hidden = hidden

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        lead, (t, d) = x.shape[:-2], x.shape[-2:]
        out, (h, _) = self.lstm(self.act(self.embed(x.reshape(-1, t, d))))
        return out.reshape(*lead, t, self.hidden), h[-1].reshape(*lead, self.hidden)


def apply_valid(fn, x: torch.Tensor, mask: torch.Tensor):
    """fn over the rows x[mask] only (x [B, N, ...], mask [B, N]); the results scattered back
    into zeros of shape [B, N, ...] (a tuple of outputs gives a tuple). Saves the encoders
    the work on padded neighbour slots."""
    out = fn(x[mask])
    single = not isinstance(out, tuple)
    outs = (out,) if single else out
    full = []
    for o in outs:
        z = o.new_zeros(*mask.shape, *o.shape[1:])
        z[mask] = o
        full.append(z)
    return full[0] if single else tuple(full)
