"""PiP: Planning-informed trajectory prediction (Song, Ding, Chen, Shen, Wang & Chen, ECCV 2020).

Follows the paper and its code: each trajectory through a temporal convolution (kernel
3, 32 channels, leaky ReLU 0.1) and an LSTM (64), weights shared by the target and its
neighbours; the target's state through a dynamics embedding (32); the planning coupled
module: the neighbours' encodings placed in the 25 x 5 grid (the prepared grid) and the
ego's planned future, encoded by its own temporal convolution and LSTM (64), placed at
the ego's cell of a second grid; each grid through a 3x3 convolution (64), a 3x3
max-pool with stride 2 and a 3x1 convolution (16); the two merged side by side and
max-pooled 2x2 (80 numbers); the manoeuvre-based LSTM decoder (128) of CS-LSTM on the
concatenation (112), with MSE pre-training then NLL plus the manoeuvre cross-entropies
(code: 5 + 10 epochs, Adam 1e-3, batch 64, clipping at 10; granp/configs/pip.yaml).

The ego (granp.datasets.ego): the target's nearest grid neighbour whose recorded future
is fully present; its recorded future is the plan, as the authors do on highD. A sample
without one gets an empty plan grid (`ego_mask` false).

Not built: the target fusion module (the code's `use_fusion`: a fully convolutional
network over the ego-centred grid of every target's encoding, which needs all targets of
a scene predicted together; our samples are one target each). This is the code's
`--use_fusion false` variant of PiP.

Our choices: inputs z-scored (histories with the history statistics, the plan with the
pooled future statistics); the plan's own temporal convolution (the code shares one);
outputs by option `decoding` (granp.models.decoding), CS-LSTM's losses and mixture.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from granp.layers.lstm_encoder import apply_valid
from granp.models.cslstm import GridLSTM
from granp.models.decoding import check_decoding
from granp.options import at_least, check_types, positive


@dataclass
class PiPOptions:
    input_embedding: int = 32  # code: temporal_embedding_size 32
    encoder_size: int = 64  # code: 64
    decoder_size: int = 128  # code: 128
    dyn_embedding: int = 32  # code: dynamics_encoding_size 32
    conv1_filters: int = 64  # code: soc_conv_depth 64
    conv2_filters: int = 16  # code: soc_conv2_depth 16
    pretrain_epochs: int = 5  # code: 5 MSE epochs, then 10 NLL epochs
    sigma_floor_m: float = 0.01
    decoding: str = "cv_residual"  # absolute (the original) | displacement | cv_residual (granp.models.decoding)

    def __post_init__(self):
        check_types(self)
        at_least(self, 1, "input_embedding", "encoder_size", "decoder_size", "dyn_embedding", "conv1_filters", "conv2_filters")
        at_least(self, 0, "pretrain_epochs")
        positive(self, "sigma_floor_m")
        check_decoding(self.decoding)


class TemporalConvEncoder(nn.Module):
    """x [..., T, 2] -> (outputs [..., T, hidden], final hidden state [..., hidden])."""

    def __init__(self, emb: int, hidden: int):
        super().__init__()
        self.conv = nn.Conv1d(2, emb, 3, padding=1)
        self.act = nn.LeakyReLU(0.1)
        self.lstm = nn.LSTM(emb, hidden, batch_first=True)
        self.hidden = hidden

    def forward(self, x: torch.Tensor):
        lead, (t, d) = x.shape[:-2], x.shape[-2:]
        e = self.act(self.conv(x.reshape(-1, t, d).transpose(1, 2))).transpose(1, 2)
        out, (h, _) = self.lstm(e)
        return out.reshape(*lead, t, self.hidden), h[-1].reshape(*lead, self.hidden)


def _grid_stack(enc: int, conv1: int, conv2: int) -> nn.Sequential:
    act = nn.LeakyReLU(0.1)
    return nn.Sequential(nn.Conv2d(enc, conv1, 3), act, nn.MaxPool2d(3, stride=2), nn.Conv2d(conv1, conv2, (3, 1)), act)


class PiP(GridLSTM):
    Options = PiPOptions

    def __init__(self, options: PiPOptions, stats: dict, protocol):
        self.cells = (protocol.grid_cells_lon, protocol.grid_cells_lat)
        super().__init__(options, stats, protocol)

    def build_encoder(self):
        return TemporalConvEncoder(self.options.input_embedding, self.options.encoder_size)

    def build_social(self) -> None:
        o = self.options
        self.plan_encoder = TemporalConvEncoder(o.input_embedding, o.encoder_size)
        self.nbr_conv = _grid_stack(o.encoder_size, o.conv1_filters, o.conv2_filters)
        self.plan_conv = _grid_stack(o.encoder_size, o.conv1_filters, o.conv2_filters)
        self.merge_pool = nn.MaxPool2d(2, padding=(1, 0))
        with torch.no_grad():  # the pooled size for this grid (80 for 25 x 5)
            g = torch.zeros(1, o.encoder_size, *self.cells)
            self.social_dim = self._merge(g, g).shape[1]

    def _merge(self, nbr_grid: torch.Tensor, plan_grid: torch.Tensor) -> torch.Tensor:
        return self.merge_pool(torch.cat([self.nbr_conv(nbr_grid), self.plan_conv(plan_grid)], 3)).flatten(1)

    def _grid(self, enc: torch.Tensor, cell: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """enc [B, N, C] at cells [B, N, 2] (lon, lat) -> [B, C, lon cells, lat cells]; invalid add nothing."""
        b, _, c = enc.shape
        n_lon, n_lat = self.cells
        flat = (cell[..., 0] * n_lat + cell[..., 1]).long()
        grid = enc.new_zeros(b, n_lon * n_lat, c).scatter_add(1, flat[..., None].expand(-1, -1, c), enc * valid[..., None].to(enc.dtype))
        return grid.view(b, n_lon, n_lat, c).permute(0, 3, 1, 2)

    def context(self, batch: dict) -> torch.Tensor:
        pos_mean, pos_std = self.hist_mean[:2], self.hist_std[:2]
        _, h = self.encoder((batch["hist"][..., :2] - pos_mean) / pos_std)
        nbr = (batch["nbr_hist"][..., :2] - pos_mean) / pos_std
        h_nbr = apply_valid(lambda x: self.encoder(x)[1], nbr, batch["nbr_mask"])  # [B, N, enc]
        nbr_grid = self._grid(h_nbr, batch["nbr_cell"], batch["nbr_mask"])
        d = self.decoding
        _, h_plan = self.plan_encoder((batch["ego_fut"] - d.fut_mean) / d.fut_std)
        plan_grid = self._grid(h_plan[:, None], batch["ego_cell"][:, None], batch["ego_mask"][:, None])
        return torch.cat([self.act(self.dyn_emb(h)), self._merge(nbr_grid, plan_grid)], -1)

    def prediction_set(self, split):
        from granp.datasets.ego import EgoSet

        return split if isinstance(split, EgoSet) else EgoSet(split)

    def make_loader(self, split, batch_size: int, training: bool, seed: int = 0, num_workers: int = 0,
                    drop_last: bool = False):  # fmt: skip
        return super().make_loader(self.prediction_set(split), batch_size, training, seed, num_workers, drop_last)
