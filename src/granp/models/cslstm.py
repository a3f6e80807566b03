"""CS-LSTM: Convolutional Social Pooling (Deo & Trivedi, CVPR Workshops 2018).

Follows the paper and its code: an LSTM encoder shared by the target and its neighbours
(input embedding 32, leaky ReLU 0.1, LSTM 64), the target's final state through a
dynamics embedding (32); the neighbours' final states placed in the 13 x 3 lane grid
(see granp.layers.social_pooling), pooled by a 3x3 convolution with 64 filters, a 3x1
convolution with 16 filters and a 2x1 max-pool (80 numbers); lateral (keep, left,
right) and longitudinal (normal, brake) manoeuvre classifiers on the concatenation (112);
an LSTM decoder (128) fed the context and the one-hot manoeuvre at every future step,
giving a bivariate Gaussian per step. Training conditions the decoder on the true
manoeuvre (teacher forcing, as the original): MSE for the first `pretrain_epochs`
epochs, then NLL plus the two cross-entropies (original: 5 pre-training epochs of 8,
Adam with learning rate 1e-3, batch 128, gradient norm clipped at 10; see
granp/configs/cslstm.yaml). Prediction never reads the labels: the six manoeuvres'
Gaussians form a mixture weighted by P(lat) P(lon) (a GaussianMixture: its mean is the
most probable manoeuvre's, as the original's RMSE; its NLL the mixture's, as the
original's NLL).

Our choices: inputs by option `inputs`: `positions` (the original's (lat, lon) relative to
the target at t) or `kinematics` (the default: also speed and acceleration, the four
features GRANP reads), z-scored with the training split's history statistics (the
original used raw feet); outputs
follow option `decoding` (granp.models.decoding: `absolute` is the original's, in units
of the training split's pooled future statistics; the default `cv_residual` decodes
around constant velocity; sigma = unit * exp(raw) + `sigma_floor_m`); the lane of a neighbour comes from its lateral offset (no
lane ids in our batches); neighbours whose history is shorter than 3 s are kept with the
prepared data's padding (the original dropped them); the manoeuvre losses are softmax
cross-entropies (the original applied BCE to the softmax outputs). At 5 Hz the encoder
reads 16 history steps and the decoder writes 25 future steps, as the original.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F

from granp.core.distributions import GaussianMixture
from granp.core.errors import GranpError
from granp.core.options import at_least, check_types, positive
from granp.layers.lstm_encoder import TrackEncoder, apply_valid
from granp.layers.maneuver_decoder import ManeuverDecoder
from granp.layers.social_pooling import LANE_WIDTH_M, ConvSocialPooling, social_tensor
from granp.models.base import TrajectoryModel
from granp.models.decoding import Decoding, check_decoding


@dataclass
class GridLSTMOptions:
    """What every model of CS-LSTM's family shares (S-LSTM, CS-LSTM, NLS-LSTM, PiP): the encoder and
    decoder sizes of CS-LSTM's paper and code, its MSE pre-training epochs before the NLL ones, the
    spread floor, the decoding (granp.models.decoding) and what the encoder reads (INPUTS). Each model
    adds its own fields and lists in SIZES those that must be at least 1."""

    encoder_size: int = 64  # CS-LSTM: 64
    decoder_size: int = 128  # CS-LSTM: 128
    input_embedding: int = 32  # CS-LSTM: 32
    dyn_embedding: int = 32  # CS-LSTM: 32
    pretrain_epochs: int = 5  # CS-LSTM's code: 5 MSE epochs, then the NLL ones
    sigma_floor_m: float = 0.01
    decoding: str = "cv_residual"  # absolute (the original) | displacement | cv_residual (granp.models.decoding)
    inputs: str = "kinematics"  # positions (the original) | kinematics (see INPUTS)

    SIZES: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self):
        check_types(self)
        check_inputs(self.inputs)
        at_least(self, 1, "encoder_size", "decoder_size", "input_embedding", "dyn_embedding", *self.SIZES)
        at_least(self, 0, "pretrain_epochs")
        positive(self, "sigma_floor_m", *(("lane_width_m",) if hasattr(self, "lane_width_m") else ()))
        check_decoding(self.decoding)


@dataclass
class CSLSTMOptions(GridLSTMOptions):
    conv1_filters: int = 64  # paper: 64 filters 3x3
    conv2_filters: int = 16  # paper: 16 filters 3x1
    lane_width_m: float = LANE_WIDTH_M  # lateral offset -> lane of the 13 x 3 grid

    SIZES = ("conv1_filters", "conv2_filters")


# History features an encoder reads (option `inputs`), the first n of the prepared history's
# (lat, lon, speed, acceleration). From positions alone a short training barely sees what
# constant velocity misses: a 0.5 m/s^2 acceleration moves the last history step 0.1 m, 0.003
# of the z-scored longitudinal spread (about 30 m), while `kinematics` reads it directly.
INPUTS = {"positions": 2, "kinematics": 4}


def check_inputs(kind: str, allowed=INPUTS) -> None:
    if kind not in allowed:
        raise GranpError(f"option inputs: '{kind}' is not one of {', '.join(allowed)}")


class GridLSTM(TrajectoryModel):
    """What CS-LSTM, NLS-LSTM and S-LSTM share: encoders, the lane grid, decoding; here with the
    manoeuvre decoder, its losses and its mixture. A subclass gives `build_social` (setting
    `social_dim`) and `social(target_enc, grid, occupied)`; S-LSTM also its own decoder."""

    def __init__(self, options, stats: dict, protocol):
        super().__init__()
        o = self.options = options
        self.fut_steps = protocol.fut_steps
        self.register_history_stats(stats)
        self.decoding = Decoding(o.decoding, stats, protocol)
        self.encoder = self.build_encoder()
        self.dyn_emb = torch.nn.Linear(o.encoder_size, o.dyn_embedding)
        self.act = torch.nn.LeakyReLU(0.1)
        self.build_social()
        self.build_decoder(o.dyn_embedding + self.social_dim)

    def build_encoder(self):
        return TrackEncoder(INPUTS[self.options.inputs], self.options.input_embedding, self.options.encoder_size)

    def history_inputs(self, hist: torch.Tensor) -> torch.Tensor:
        """hist [..., T, 4] -> the z-scored features the encoder reads [..., T, 2 or 4]."""
        n = INPUTS[self.options.inputs]
        return (hist[..., :n] - self.hist_mean[:n]) / self.hist_std[:n]

    def build_decoder(self, context_dim: int) -> None:
        self.decoder = ManeuverDecoder(context_dim, self.options.decoder_size, self.fut_steps)

    def build_social(self) -> None:
        o = self.options
        self.soc_pool = ConvSocialPooling(o.encoder_size, o.conv1_filters, o.conv2_filters)
        self.social_dim = self.soc_pool.out_dim

    def social(self, target_enc: torch.Tensor, grid: torch.Tensor, occupied: torch.Tensor) -> torch.Tensor:
        """grid [B, C, 13, 3] of neighbour encodings, occupied [B, 13, 3] (a neighbour in the cell)."""
        return self.soc_pool(grid)

    def context(self, batch: dict) -> torch.Tensor:
        """The decoder's context vector [B, dyn + social]."""
        _, h = self.encoder(self.history_inputs(batch["hist"]))
        nbr = self.history_inputs(batch["nbr_hist"])
        h_nbr = apply_valid(lambda x: self.encoder(x)[1], nbr, batch["nbr_mask"])  # [B, N, enc]
        rel = batch["nbr_hist"][:, :, -1, :2]  # relative to the target at t
        grid = social_tensor(h_nbr, rel, batch["nbr_mask"], self.options.lane_width_m)
        occupied = (
            social_tensor(torch.ones_like(h_nbr[..., :1]), rel, batch["nbr_mask"], self.options.lane_width_m)[:, 0] > 0
        )
        return torch.cat([self.act(self.dyn_emb(h)), self.social(h, grid, occupied)], -1)

    def setup_training(self, train_split, seed: int) -> None:
        self.decoding.fit(train_split, seed)

    def gaussian(self, raw: torch.Tensor, batch: dict):
        return self.decoding.gaussian(raw, batch["hist"], self.options.sigma_floor_m)

    def training_loss(self, batch: dict, epoch: int) -> dict:
        enc = self.context(batch)
        lat_logits, lon_logits = self.decoder.classify(enc)
        pred = self.gaussian(self.decoder.decode(enc, batch["lat_label"], batch["lon_label"]), batch)
        fut = batch["fut"]
        mse = ((pred.mean - fut) ** 2).sum(-1).mean()
        ce = F.cross_entropy(lat_logits, batch["lat_label"]) + F.cross_entropy(lon_logits, batch["lon_label"])
        nll = pred.nll(fut).mean()
        pretrain = epoch < self.options.pretrain_epochs
        loss = mse if pretrain else nll + ce
        return {"loss": loss, "mse_m2": mse.detach(), "nll_nats": nll.detach(), "maneuver_ce": ce.detach(),
                "pretrain": torch.tensor(float(pretrain))}  # fmt: skip

    @torch.no_grad()
    def forecast(self, batch: dict) -> GaussianMixture:
        enc = self.context(batch)
        lat_logits, lon_logits = self.decoder.classify(enc)
        comps = self.gaussian(self.decoder.decode_all(enc), batch)  # [B, 6, T, ...]
        return GaussianMixture(ManeuverDecoder.weights(lat_logits, lon_logits), comps)


class CSLSTM(GridLSTM):
    Options = CSLSTMOptions
