"""PiP: Planning-informed trajectory prediction (Song, Ding, Chen, Shen, Wang & Chen, ECCV 2020).

Follows the paper and its code: each trajectory through a temporal convolution (kernel
3, 32 channels, leaky ReLU 0.1) and an LSTM (64), weights shared by the target and its
neighbours; the target's state through a dynamics embedding (32); the planning coupled
module: the neighbours' encodings placed in the 25 x 5 grid (the prepared grid) and the
ego's planned future, encoded by its own temporal convolution and LSTM (64), placed at
the ego's cell of a second grid; each grid through a 3x3 convolution (64), a 3x3
max-pool with stride 2 and a 3x1 convolution (16); the two merged side by side and
max-pooled 2x2 (80 numbers), which with the dynamics embedding is the target's encoding
(112); the target fusion module (the code's `use_fusion`, `TargetFusion`): vehicle
encodings placed in the ego-centred 25 x 5 grid, a fully convolutional encoder-decoder
(3x3 convolutions to 2 and 4 x `fuse_enc_size` = 112 channels, each with ReLU, batch
norm and a 2x2 max-pool, then two stride-2 transposed convolutions back to the grid,
the first added to the first convolution's output), read at the target's cell
(112 numbers); the manoeuvre-based LSTM decoder (128) of CS-LSTM on the target's
encoding and its fused one (224), with MSE pre-training then NLL plus the manoeuvre
cross-entropies (code: 5 + 10 epochs, Adam 1e-3, batch 64, clipping at 10;
granp/configs/pip.yaml).

The ego (granp.data.ego): the target's nearest grid neighbour whose recorded future
is fully present; its recorded future is the plan, as the authors do on highD. A sample
without one gets an empty plan grid (`ego_mask` false).

Target fusion with one target per sample: the code predicts every target around an ego
together and fills the ego-centred grid with each target's full encoding (its dynamics
and its own social context). Our samples hold one target and its grid neighbours, so
the fusion grid holds the vehicles of the sample that lie in the ego's grid: the target
and its neighbours, the ego left out (it is the plan), each with its dynamics encoding
(the shared encoder's state through the dynamics embedding: 32 channels; a neighbour's
own social context would need its neighbours, which the sample does not carry).
Vehicles of the ego's grid outside the target's are missing. A sample without an ego
centres that grid on the target. `fusion: false` is the code's `--use_fusion false`.

Our choices: histories read by option `inputs` as CS-LSTM's (granp.models.cslstm; the
default `kinematics` adds speed and acceleration to the code's positions), z-scored with the
history statistics, the plan with the pooled future statistics; the plan's own temporal convolution (the code shares one);
outputs by option `decoding` (granp.models.decoding), CS-LSTM's losses and mixture.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from granp.layers.lstm_encoder import apply_valid
from granp.models.cslstm import INPUTS, GridLSTM, GridLSTMOptions


@dataclass
class PiPOptions(GridLSTMOptions):
    # The base's sizes are PiP's code's too (temporal_embedding_size 32, encoder 64, decoder 128,
    # dynamics_encoding_size 32; 5 MSE epochs, then 10 NLL epochs).
    conv1_filters: int = 64  # code: soc_conv_depth 64
    conv2_filters: int = 16  # code: soc_conv2_depth 16
    fusion: bool = True  # code: use_fusion (the target fusion module)
    fuse_enc_size: int = 112  # code: fuse_enc_size 112

    SIZES = ("conv1_filters", "conv2_filters", "fuse_enc_size")


class TemporalConvEncoder(nn.Module):
    """x [..., T, in_dim] -> (outputs [..., T, hidden], final hidden state [..., hidden])."""

    def __init__(self, in_dim: int, emb: int, hidden: int):
        super().__init__()
        self.conv = nn.Conv1d(in_dim, emb, 3, padding=1)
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


class TargetFusion(nn.Module):
    """The code's fully convolutional fusion network: grid [B, C, lon, lat] -> [B, fuse, lon, lat]."""

    def __init__(self, channels: int, fuse: int):
        super().__init__()
        self.conv1, self.bn1 = nn.Conv2d(channels, 2 * fuse, 3, padding=1), nn.BatchNorm2d(2 * fuse)
        self.conv2, self.bn2 = nn.Conv2d(2 * fuse, 4 * fuse, 3, padding=1), nn.BatchNorm2d(4 * fuse)
        self.pool = nn.MaxPool2d(2, stride=2, ceil_mode=True)
        self.up1, self.back_bn1 = (
            nn.ConvTranspose2d(4 * fuse, 2 * fuse, 3, stride=2, padding=1),
            nn.BatchNorm2d(2 * fuse),
        )
        self.up2, self.back_bn2 = nn.ConvTranspose2d(2 * fuse, fuse, 3, stride=2, padding=1), nn.BatchNorm2d(fuse)
        self.act = nn.ReLU()

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        c1 = self.pool(self.bn1(self.act(self.conv1(grid))))
        c2 = self.pool(self.bn2(self.act(self.conv2(c1))))
        u1 = self.back_bn1(self.act(self.up1(c2, output_size=c1.shape[-2:])) + c1)
        return self.back_bn2(self.act(self.up2(u1, output_size=grid.shape[-2:])))


class PiP(GridLSTM):
    Options = PiPOptions

    def __init__(self, options: PiPOptions, stats: dict, protocol):
        self.cells = (protocol.grid_cells_lon, protocol.grid_cells_lat)
        self.cell_size = torch.tensor([protocol.cell_length_m, protocol.cell_width_m])
        self.half_extent = torch.tensor([protocol.half_length_m, protocol.half_width_m])  # not "half": Module.half
        super().__init__(options, stats, protocol)

    def build_encoder(self):
        return TemporalConvEncoder(INPUTS[self.options.inputs], self.options.input_embedding, self.options.encoder_size)

    def build_social(self) -> None:
        o = self.options
        self.plan_encoder = TemporalConvEncoder(2, o.input_embedding, o.encoder_size)
        self.nbr_conv = _grid_stack(o.encoder_size, o.conv1_filters, o.conv2_filters)
        self.plan_conv = _grid_stack(o.encoder_size, o.conv1_filters, o.conv2_filters)
        self.merge_pool = nn.MaxPool2d(2, padding=(1, 0))
        with torch.no_grad():  # the pooled size for this grid (80 for 25 x 5)
            g = torch.zeros(1, o.encoder_size, *self.cells)
            self.social_dim = self._merge(g, g).shape[1]
        if o.fusion:
            self.fusion = TargetFusion(o.dyn_embedding, o.fuse_enc_size)
            self.social_dim += o.fuse_enc_size

    def _merge(self, nbr_grid: torch.Tensor, plan_grid: torch.Tensor) -> torch.Tensor:
        return self.merge_pool(torch.cat([self.nbr_conv(nbr_grid), self.plan_conv(plan_grid)], 3)).flatten(1)

    def _grid(self, enc: torch.Tensor, cell: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """enc [B, N, C] at cells [B, N, 2] (lon, lat) -> [B, C, lon cells, lat cells]; invalid add nothing."""
        b, _, c = enc.shape
        n_lon, n_lat = self.cells
        flat = (cell[..., 0] * n_lat + cell[..., 1]).long()
        grid = enc.new_zeros(b, n_lon * n_lat, c).scatter_add(
            1, flat[..., None].expand(-1, -1, c), enc * valid[..., None].to(enc.dtype)
        )
        return grid.view(b, n_lon, n_lat, c).permute(0, 3, 1, 2)

    def context(self, batch: dict) -> torch.Tensor:
        _, h = self.encoder(self.history_inputs(batch["hist"]))
        nbr = self.history_inputs(batch["nbr_hist"])
        h_nbr = apply_valid(lambda x: self.encoder(x)[1], nbr, batch["nbr_mask"])  # [B, N, enc]
        nbr_grid = self._grid(h_nbr, batch["nbr_cell"], batch["nbr_mask"])
        d = self.decoding
        _, h_plan = self.plan_encoder((batch["ego_fut"] - d.fut_mean) / d.fut_std)
        plan_grid = self._grid(h_plan[:, None], batch["ego_cell"][:, None], batch["ego_mask"][:, None])
        dyn = self.act(self.dyn_emb(h))
        parts = [dyn, self._merge(nbr_grid, plan_grid)]
        if self.options.fusion:
            parts.append(self.fuse(batch, torch.cat([dyn[:, None], self.act(self.dyn_emb(h_nbr))], 1)))
        return torch.cat(parts, -1)

    def fusion_cells(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """The cells [B, 1 + N, 2] (lon, lat) of the target and its neighbours in the ego-centred grid
        (target-centred without an ego), and which are in it [B, 1 + N] (the ego itself is not)."""
        pos = torch.cat(
            [torch.zeros_like(batch["hist"][:, -1:, :2]), batch["nbr_hist"][:, :, -1, :2]], 1
        )  # lat, lon at t
        has = batch["ego_mask"]
        ego = pos[torch.arange(len(pos)), batch["ego_slot"] + 1] * has[:, None].to(pos.dtype)
        d = (pos - ego[:, None]).flip(-1)  # lon, lat relative to the ego
        half, size = self.half_extent.to(d), self.cell_size.to(d)
        n_cells = torch.tensor(self.cells, device=d.device)
        cell = torch.minimum(torch.floor((d + half) / size).clamp_min(0).long(), n_cells - 1)
        slot = torch.arange(pos.shape[1], device=d.device)
        is_ego = (slot[None] == batch["ego_slot"][:, None] + 1) & has[:, None]
        present = torch.cat([torch.ones_like(has[:, None]), batch["nbr_mask"]], 1)
        inside = (d.abs() <= half + 1e-3).all(-1)
        return cell, present & inside & ~is_ego

    def fuse(self, batch: dict, enc: torch.Tensor) -> torch.Tensor:
        """enc [B, 1 + N, C] of the target and its neighbours -> the fused encoding at the target's cell [B, fuse]."""
        cell, valid = self.fusion_cells(batch)
        out = self.fusion(self._grid(enc, cell, valid))
        return out[torch.arange(len(out)), :, cell[:, 0, 0], cell[:, 0, 1]]

    def prediction_set(self, split):
        from granp.data.ego import EgoSet

        return split if isinstance(split, EgoSet) else EgoSet(split)

    def make_loader(self, split, batch_size: int, training: bool, seed: int = 0, num_workers: int = 0,
                    drop_last: bool = False):  # fmt: skip
        return super().make_loader(self.prediction_set(split), batch_size, training, seed, num_workers, drop_last)
