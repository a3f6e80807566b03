"""`slstm-ar`: Social LSTM as Alahi, Goel, Ramanathan, Robicquet, Fei-Fei & Savarese (CVPR 2016)
built it, autoregressive. Table I's S-LSTM (`slstm`) is the encoder-decoder with fully
connected social pooling that CS-LSTM compares with (granp.models.slstm).

Follows the paper: one LSTM (hidden 128) per vehicle, weights shared over the target
and its neighbours; each step's input is a 64-dimensional ReLU embedding of the
vehicle's position and a 64-dimensional ReLU embedding of the social tensor, the sum
of the neighbours' hidden states from the previous step in the cells of a grid around
the vehicle's current position; the same LSTM carries on over the future, one bivariate
Gaussian of the position per step from its hidden state, fed its own prediction as the
next input; Gaussian NLL loss. Paper: learning rate 3e-3 (RMSprop; the harness uses
Adam), embeddings 64, hidden 128 (granp/configs/slstm-ar.yaml).

Our choices:
- pooling grid: CS-LSTM's 13 x 3 lane grid (15 ft cells over +-90 ft, lanes from the
  lateral offset; granp.layers.social_pooling) around the target's position at every
  history step, rather than the paper's pedestrian grid in pixels: on a highway the
  lane structure is the spatial unit, and it is the grid under which Deo & Trivedi
  compare S-LSTM with CS-LSTM;
- only the target pools: the neighbours' LSTMs (the same weights) see a zero social
  input, since their own neighbours are not in the batch;
- over the future the neighbours' states and positions are unknown, so the target's
  social input stays at its value at t (the paper predicts all agents jointly);
- the predicted mean is fed back during training too (the paper trains on observed
  positions), so each step's Gaussian is the marginal predictive distribution that
  the NLL evaluates, not a one-step-ahead one;
- inputs are (lat, lon) relative to the target at t, z-scored with the history
  statistics; outputs follow option `decoding` (granp.models.decoding; the paper decodes absolute positions, `absolute`; sigma = unit * exp(raw) + `sigma_floor_m`), the position fed back
  is the decoded one; padded neighbour steps are left out of pooling.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from granp.core.distributions import BivariateGaussian
from granp.core.options import at_least, check_types, positive
from granp.layers.lstm_encoder import apply_valid
from granp.layers.social_pooling import LANE_WIDTH_M, LANES, LON_CELLS, lane_grid_index, scatter_grid
from granp.models.base import TrajectoryModel
from granp.models.decoding import Decoding, check_decoding


@dataclass
class SLSTMAROptions:
    embedding: int = 64  # paper: 64 for the spatial coordinates
    social_embedding: int = 64  # embedding of the social tensor (paper: 64 with the coordinates')
    hidden: int = 128  # paper: 128
    lane_width_m: float = LANE_WIDTH_M
    sigma_floor_m: float = 0.01
    decoding: str = "cv_residual"  # absolute (the paper's) | displacement | cv_residual (granp.models.decoding)

    def __post_init__(self):
        check_types(self)
        at_least(self, 1, "embedding", "social_embedding", "hidden")
        positive(self, "lane_width_m", "sigma_floor_m")
        check_decoding(self.decoding)


class SLSTMAR(TrajectoryModel):
    Options = SLSTMAROptions

    def __init__(self, options: SLSTMAROptions, stats: dict, protocol):
        super().__init__()
        o = self.options = options
        self.fut_steps = protocol.fut_steps
        self.register_history_stats(stats)
        self.decoding = Decoding(o.decoding, stats, protocol)
        self.pos_emb = nn.Linear(2, o.embedding)
        self.soc_emb = nn.Linear(LON_CELLS * LANES * o.hidden, o.social_embedding)
        self.relu = nn.ReLU()
        # One LSTM for every vehicle: all neighbour steps in one call, the target step by step.
        self.lstm = nn.LSTM(o.embedding + o.social_embedding, o.hidden, batch_first=True)
        self.out = nn.Linear(o.hidden, 5)

    def setup_training(self, train_split, seed: int) -> None:
        self.decoding.fit(train_split, seed)

    def _step(self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor]):
        out, state = self.lstm(x[:, None], state)
        return out[:, 0], state

    def _embed_pos(self, pos: torch.Tensor) -> torch.Tensor:
        return self.relu(self.pos_emb((pos - self.hist_mean[:2]) / self.hist_std[:2]))

    def _social(self, h_nbr: torch.Tensor, rel: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """h_nbr [B, N, H], rel [B, N, 2], valid [B, N] -> social embedding [B, social_embedding]."""
        idx, inside = lane_grid_index(rel, self.options.lane_width_m)
        return self.relu(self.soc_emb(scatter_grid(h_nbr, idx, valid & inside).flatten(1)))

    def forward(self, batch: dict) -> BivariateGaussian:
        hist, nbr = batch["hist"][..., :2], batch["nbr_hist"][..., :2]
        b, n, t = nbr.shape[:3]
        o = self.options
        # Neighbours: the shared LSTM with a zero social input, all steps in one call.
        x_nbr = torch.cat([self._embed_pos(nbr), nbr.new_zeros(b, n, t, o.social_embedding)], -1)
        h_nbr = apply_valid(lambda x: self.lstm(x)[0], x_nbr, batch["nbr_mask"])  # [B, N, T, H]
        step_ok = batch["nbr_step_mask"] & batch["nbr_mask"][..., None]
        state = (hist.new_zeros(1, b, o.hidden), hist.new_zeros(1, b, o.hidden))
        social = hist.new_zeros(b, o.social_embedding)
        for s in range(t):
            if s > 0:  # neighbours' states after step s - 1 at their positions at step s
                social = self._social(h_nbr[:, :, s - 1], nbr[:, :, s] - hist[:, None, s], step_ok[:, :, s])
            _, state = self._step(torch.cat([self._embed_pos(hist[:, s]), social], -1), state)
        # The future: the social input held at t (neighbours' states at t, positions at t).
        social = self._social(h_nbr[:, :, -1], nbr[:, :, -1] - hist[:, None, -1], step_ok[:, :, -1])
        pos, raws = hist[:, -1], []
        for _ in range(self.fut_steps):
            h, state = self._step(torch.cat([self._embed_pos(pos), social], -1), state)
            raw = self.out(h)
            raws.append(raw)
            pos = self.decoding.positions(torch.stack(raws, 1)[..., :2], batch["hist"])[:, -1]
        return self.decoding.gaussian(torch.stack(raws, 1), batch["hist"], o.sigma_floor_m)

    def training_loss(self, batch: dict, epoch: int) -> dict:
        pred = self(batch)
        nll = pred.nll(batch["fut"]).mean()
        rmse = ((pred.mean - batch["fut"]) ** 2).sum(-1).mean().sqrt()
        return {"loss": nll, "nll_nats": nll.detach(), "rmse_m": rmse.detach()}

    @torch.no_grad()
    def forecast(self, batch: dict) -> BivariateGaussian:
        return self(batch)
