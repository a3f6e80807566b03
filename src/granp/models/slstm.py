"""S-LSTM as Table I compares it: the LSTM encoder-decoder with fully connected social pooling
(Alahi et al.'s social pooling in the encoder-decoder of Deo & Trivedi, CVPR Workshops 2018,
their "S-LSTM" baseline; Alahi's own autoregressive model is `slstm-ar`).

CS-LSTM's pipeline (granp.models.cslstm) with two changes, which are what the CS-LSTM paper
varies: the 13 x 3 x 64 social tensor of neighbour encodings is flattened and pooled by one
fully connected layer (leaky ReLU 0.1) instead of the convolutions, and the decoder is
uni-modal (no manoeuvre classes): an LSTM (128) fed the context at every future step, one
bivariate Gaussian per step. Training as the original's uni-modal mode: MSE for the first
`pretrain_epochs` epochs, then NLL.

Our choices: the fully connected layer's width (`social_fc`, 80) is the convolutional
pooling's output size, so the two models differ in the pooling alone; the rest (sizes,
input normalisation, lane mapping, `decoding`) as CS-LSTM.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from granp.core.distributions import BivariateGaussian
from granp.layers.social_pooling import LANE_WIDTH_M, LANES, LON_CELLS
from granp.models.cslstm import GridLSTM, GridLSTMOptions


@dataclass
class SLSTMOptions(GridLSTMOptions):
    social_fc: int = 80  # width of the fully connected social pooling (CS-LSTM's pooled size)
    lane_width_m: float = LANE_WIDTH_M

    SIZES = ("social_fc",)


class UnimodalDecoder(nn.Module):
    """The context repeated at every future step through an LSTM: raw [B, T, 5]."""

    def __init__(self, context_dim: int, hidden: int, fut_steps: int):
        super().__init__()
        self.fut_steps = fut_steps
        self.lstm = nn.LSTM(context_dim, hidden, batch_first=True)
        self.op = nn.Linear(hidden, 5)

    def forward(self, enc: torch.Tensor) -> torch.Tensor:
        h, _ = self.lstm(enc[:, None, :].expand(-1, self.fut_steps, -1))
        return self.op(h)


class SLSTM(GridLSTM):
    Options = SLSTMOptions

    def build_social(self) -> None:
        o = self.options
        self.soc_fc = nn.Linear(o.encoder_size * LON_CELLS * LANES, o.social_fc)
        self.social_dim = o.social_fc

    def social(self, target_enc: torch.Tensor, grid: torch.Tensor, occupied: torch.Tensor) -> torch.Tensor:
        return self.act(self.soc_fc(grid.flatten(1)))

    def build_decoder(self, context_dim: int) -> None:
        self.decoder = UnimodalDecoder(context_dim, self.options.decoder_size, self.fut_steps)

    def forward(self, batch: dict) -> BivariateGaussian:
        return self.gaussian(self.decoder(self.context(batch)), batch)

    def training_loss(self, batch: dict, epoch: int) -> dict:
        pred, fut = self(batch), batch["fut"]
        mse = ((pred.mean - fut) ** 2).sum(-1).mean()
        nll = pred.nll(fut).mean()
        pretrain = epoch < self.options.pretrain_epochs
        return {"loss": mse if pretrain else nll, "mse_m2": mse.detach(), "nll_nats": nll.detach(),
                "pretrain": torch.tensor(float(pretrain))}  # fmt: skip

    @torch.no_grad()
    def forecast(self, batch: dict) -> BivariateGaussian:
        return self(batch)
