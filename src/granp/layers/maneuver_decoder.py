"""CS-LSTM's manoeuvre-based decoder: lateral (keep, left, right) and longitudinal
(normal, brake) classifiers, and an LSTM decoder conditioned on a one-hot manoeuvre.

The decoder's input is the context vector and the manoeuvre's one-hot codes, repeated
for every future step (as the original); each step's output is 5 raw numbers of a
bivariate Gaussian (see granp.models.decoding).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

N_LAT, N_LON = 3, 2


class ManeuverDecoder(nn.Module):
    def __init__(self, enc_dim: int, dec_hidden: int, fut_steps: int):
        super().__init__()
        self.fut_steps = fut_steps
        self.op_lat = nn.Linear(enc_dim, N_LAT)
        self.op_lon = nn.Linear(enc_dim, N_LON)
        self.lstm = nn.LSTM(enc_dim + N_LAT + N_LON, dec_hidden, batch_first=True)
        self.op = nn.Linear(dec_hidden, 5)

    def classify(self, enc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits of the lateral [B, 3] and longitudinal [B, 2] manoeuvre."""
        return self.op_lat(enc), self.op_lon(enc)

    def decode(self, enc: torch.Tensor, lat: torch.Tensor, lon: torch.Tensor) -> torch.Tensor:
        """enc [B, E], manoeuvre class indices lat [B], lon [B] -> raw [B, T, 5]."""
        x = torch.cat([enc, F.one_hot(lat, N_LAT).to(enc.dtype), F.one_hot(lon, N_LON).to(enc.dtype)], -1)
        h, _ = self.lstm(x[:, None, :].expand(-1, self.fut_steps, -1))
        return self.op(h)

    def decode_all(self, enc: torch.Tensor) -> torch.Tensor:
        """All 6 manoeuvres, lateral-major (k = lat * 2 + lon): raw [B, 6, T, 5]."""
        b = len(enc)
        lat = torch.arange(N_LAT, device=enc.device).repeat_interleave(N_LON)
        lon = torch.arange(N_LON, device=enc.device).repeat(N_LAT)
        k = len(lat)
        raw = self.decode(enc.repeat_interleave(k, 0), lat.repeat(b), lon.repeat(b))
        return raw.reshape(b, k, self.fut_steps, 5)

    @staticmethod
    def weights(lat_logits: torch.Tensor, lon_logits: torch.Tensor) -> torch.Tensor:
        """P(lat) P(lon) in the order of decode_all: [B, 6]."""
        return (lat_logits.softmax(-1)[:, :, None] * lon_logits.softmax(-1)[:, None, :]).flatten(1)
