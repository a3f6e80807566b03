"""S-GAN: Social GAN (Gupta, Johnson, Fei-Fei, Savarese & Alahi, CVPR 2018).

Follows the paper and its released code: the generator encodes each vehicle's history
of displacements (a 16-dimensional linear embedding into an LSTM with hidden 16), pools
over the target and its neighbours (each one's position relative to the target,
embedded in 16 dimensions, with its encoder state, through an MLP 512 -> bottleneck 32,
then an element-wise max), maps the target's state and the pooled vector through an
MLP (64) to the decoder's initial state, with 8 dimensions of Gaussian noise (one draw
per trajectory, the code's "global" mix); the LSTM decoder (hidden 32) feeds its own
displacements back; the discriminator is an LSTM encoder (hidden 64) over the whole
trajectory of displacements (history and future; the code's "local" discriminator)
and an MLP (64) to a real/fake logit.

Trained as the original (scripts/train.py and run_traj.sh of the code) by
granp.training.lit_gan.AdversarialLitModel: two Adam optimisers (learning rate 1e-3
each, granp/configs/sgan.yaml), and each training batch is one step of one network:
`d_steps` = 2 discriminator steps then `g_steps` = 1 generator step, in turn. A
discriminator step scores the real future and one generated future (generator not
updated) with the code's labels: real one draw of U(0.7, 1.2) per batch, fake 0 (the
code's zeros * U(0, 0.3)). A generator step draws `best_k` = 20 futures per target (the
paper's k = 20; run_traj.sh uses 10) for the variety loss, the code's: per target the
smallest over the k futures of the mean over the 25 steps of the squared error of the
displacements (metres^2), summed over the batch's targets (the code sums over its
sequences; each of our targets is one), times `l2_weight`; plus the adversarial loss of
the last of the k futures against one draw of U(0.7, 1.2); its gradient norm is clipped
at `grad_clip` = 1.5 (the generator's parameters only; the discriminator is not clipped,
as the code). The best checkpoint is the one with the lowest validation ADE of one
generated future per target (`val_ade_m`, the code's check_accuracy), which also drives
early stopping. A budget in optimiser steps counts both networks' steps, one per batch
(as the code's loop consumes one batch per step).

No closed-form likelihood: `predict` draws K = `eval_samples` = 20 futures per target
(noise from a generator seeded with `sample_seed` at every call, so a prediction is a
deterministic function of the batch) and returns the Gaussian fitted to them per step
(their mean and covariance, plus `var_floor_m2` on the diagonal): RMSE, NLL and
coverage in the main table are those of this fitted Gaussian. `evaluation_extras`
adds the usual GAN figures (min-of-K errors) from the same draws and the inference
time of K draws beside one.

Our choices: the encoder reads by option `inputs` the original's `displacements` or, the
default, `kinematics` (each step also carries the z-scored speed and acceleration, as
GRANP's and the CS-LSTM family's encoders; the decoder still feeds back displacements
alone); displacements are z-scored with the training split's displacement
statistics (computed in `setup_training`, stored as buffers); relative positions for
pooling are divided by the half-length and half-width of the prepared grid; the
decoder's outputs become positions by option `decoding` (granp.models.decoding:
`displacement` is the original's, summed steps z-scored with the training futures' step
statistics; the default `cv_residual` decodes around constant velocity), its first input
is the history's last displacement and then its own raw output in every mode; the
generator's adversarial term scores the last of the k futures, as the code; the discriminator's last layer has no
ReLU (the code's MLP ends in one, which keeps every logit >= 0); noise of the evaluation
and the validation ADE from a generator seeded with `sample_seed` at every call.

Evaluation extras (granp.models.sgan_evaluation.SGANExtras, keys of the evaluation JSON): min_of_k_ade_m,
min_of_k_fde_m, min_of_k_rmse_m, rmse_mean_of_k_m, nll_fitted_gaussian_nats_m, sgan_samples_k,
inference_ms_per_1000_k_samples, inference_ms_per_1000_one_sample. `has_likelihood` is False:
tables show its NLL and coverage as "-" (granp.evaluation.table), as the paper's Table I.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from granp.core.distributions import BivariateGaussian
from granp.core.options import at_least, check_types, positive, require
from granp.layers.lstm_encoder import TrackEncoder, apply_valid
from granp.models.base import TrajectoryModel
from granp.models.cslstm import check_inputs
from granp.models.decoding import Decoding, check_decoding
from granp.models.sgan_evaluation import SGANExtras


@dataclass
class SGANOptions:
    embedding: int = 16  # paper: 16
    encoder_hidden: int = 16  # paper: 16
    decoder_hidden: int = 32  # paper: 32
    mlp_dim: int = 64  # code (released models): 64
    bottleneck_dim: int = 32  # code (run_traj.sh): 32
    pool_hidden: int = 512  # code: the pooling MLP's hidden layer
    noise_dim: int = 8  # code: 8
    disc_hidden: int = 64  # code (run_traj.sh): encoder_h_dim_d 64
    best_k: int = 20  # variety loss (paper: k = 20)
    l2_weight: float = 1.0  # code: l2_loss_weight 1
    d_steps: int = 2  # code: discriminator steps, then ...
    g_steps: int = 1  # ... generator steps, one batch each
    eval_samples: int = 20  # K for the fitted Gaussian and the min-of-K figures
    sample_seed: int = 0
    var_floor_m2: float = 1e-4
    decoding: str = "cv_residual"  # displacement (the original) | absolute | cv_residual (granp.models.decoding)
    inputs: str = "kinematics"  # displacements (the original) | kinematics (also speed and acceleration)

    def __post_init__(self):
        check_types(self)
        at_least(self, 1, "embedding", "encoder_hidden", "decoder_hidden", "mlp_dim", "bottleneck_dim", "pool_hidden",
                 "noise_dim", "disc_hidden", "best_k", "eval_samples", "d_steps", "g_steps")  # fmt: skip
        at_least(self, 0, "sample_seed")
        require(self, "l2_weight", self.l2_weight >= 0, "0 or positive")
        positive(self, "var_floor_m2")
        require(
            self,
            "noise_dim",
            self.noise_dim < self.decoder_hidden,
            f"smaller than decoder_hidden ({self.decoder_hidden})",
        )
        check_decoding(self.decoding)
        check_inputs(self.inputs, ("displacements", "kinematics"))


def _mlp(dims: list[int], last_act: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
        layers.append(nn.Linear(a, b))
        if last_act or i < len(dims) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class Discriminator(nn.Module):
    """An LSTM encoder over a trajectory's normalised displacements and an MLP: one logit per trajectory."""

    def __init__(self, embedding: int, hidden: int, mlp_dim: int):
        super().__init__()
        self.encoder = TrackEncoder(2, embedding, hidden, nn.Identity())
        self.classifier = _mlp([hidden, mlp_dim, 1], last_act=False)

    def forward(self, seq: torch.Tensor) -> torch.Tensor:
        return self.classifier(self.encoder(seq)[1])[:, 0]


@dataclass
class FittedGaussian(BivariateGaussian):
    """The Gaussian fitted per step to K generated futures (`samples` [K, B, T, 2])."""

    samples: torch.Tensor | None = None


class SGAN(TrajectoryModel):
    extra_figures = {
        "rmse_mean_of_k_m": "RMSE of the mean of K samples (m)",
        "min_of_k_rmse_m": "min-of-K RMSE (m)",
        "nll_fitted_gaussian_nats_m": "NLL of the Gaussian fitted to K samples (nats, m)",
        "min_of_k_ade_m": "min-of-K ADE, 0-5 s (m)",
        "min_of_k_fde_m": "min-of-K FDE, 5 s (m)",
        "sgan_samples_k": "K (samples per target)",
        "inference_ms_per_1000_k_samples": "inference, K samples, timed by the model (ms per 1000 samples)",
        "inference_ms_per_1000_one_sample": "inference, one sample, timed by the model (ms per 1000 samples)",
    }
    Options = SGANOptions
    adversarial = True  # trained by granp.training.lit_gan.AdversarialLitModel
    has_likelihood = False  # its NLL and coverage are a fitted Gaussian's: tables show none, as the paper
    monitor = ("val_ade_m", "min")  # the code keeps the checkpoint of the lowest validation ADE

    def __init__(self, options: SGANOptions, stats: dict, protocol):
        super().__init__()
        o = self.options = options
        self.fut_steps = protocol.fut_steps
        self.register_buffer("disp_mean", torch.zeros(2))
        self.register_buffer("disp_std", torch.ones(2))
        self.register_buffer(
            "rel_scale", torch.tensor([protocol.half_width_m, protocol.half_length_m]), persistent=False
        )
        self.decoding = Decoding(o.decoding, stats, protocol)
        self.register_history_stats(stats)
        # generator
        self.encoder = TrackEncoder(4 if o.inputs == "kinematics" else 2, o.embedding, o.encoder_hidden, nn.Identity())
        self.pool_emb = nn.Linear(2, o.embedding)
        self.pool_mlp = _mlp([o.embedding + o.encoder_hidden, o.pool_hidden, o.bottleneck_dim])
        self.context_mlp = _mlp([o.encoder_hidden + o.bottleneck_dim, o.mlp_dim, o.decoder_hidden - o.noise_dim])
        self.dec_emb = nn.Linear(2, o.embedding)
        self.decoder = nn.LSTM(o.embedding, o.decoder_hidden, batch_first=True)
        self.hidden2disp = nn.Linear(o.decoder_hidden, 2)
        self.discriminator = Discriminator(o.embedding, o.disc_hidden, o.mlp_dim)

    # -- harness interface ----------------------------------------------------------------
    def setup_training(self, train_split, seed: int) -> None:
        rng = np.random.default_rng(seed)
        idx = np.sort(rng.choice(len(train_split), size=min(20_000, len(train_split)), replace=False))
        b = train_split.batch(idx)
        track = torch.cat([b["hist"][..., :2], b["fut"]], 1)
        d = (track[:, 1:] - track[:, :-1]).reshape(-1, 2).double()
        self.disp_mean.copy_(d.mean(0).float())
        self.disp_std.copy_(d.std(0).clamp_min(1e-3).float())
        self.decoding.fit(train_split, seed)

    def step_kind(self, step: int) -> str:
        """ "d" or "g": which network optimiser step `step` (counted over both) trains."""
        o = self.options
        return "d" if step % (o.d_steps + o.g_steps) < o.d_steps else "g"

    def generator_parameters(self) -> list[nn.Parameter]:
        return [p for name, p in self.named_parameters() if not name.startswith("discriminator.")]

    def discriminator_loss(self, batch: dict) -> dict:
        """The discriminator's loss on the real future and one generated future (the generator gets no gradient)."""
        with torch.no_grad():
            fake = self._track_disp(batch, self.sample(batch, 1)[0])
        s_real = self.discriminator(self._track_disp(batch, batch["fut"]))
        s_fake = self.discriminator(fake)
        y_real = torch.empty((), device=s_real.device).uniform_(0.7, 1.2).expand_as(s_real)
        loss = F.binary_cross_entropy_with_logits(s_real, y_real) + F.binary_cross_entropy_with_logits(
            s_fake, torch.zeros_like(s_fake)
        )
        return {"loss": loss, "real_logit": s_real.mean().detach(), "fake_logit": s_fake.mean().detach()}

    def generator_loss(self, batch: dict) -> dict:
        """The generator's loss: l2_weight * variety over best_k futures + adversarial loss of the last one."""
        fut = batch["fut"]
        pos = self.sample(batch, self.options.best_k)  # [k, B, T, 2]
        step_err = torch.diff(pos - fut, dim=-2, prepend=torch.zeros_like(fut[:, :1]).expand(len(pos), -1, -1, -1))
        variety = (step_err**2).sum(-1).mean(-1).min(0).values.sum()  # m^2, summed over targets
        s_fake = self.discriminator(self._track_disp(batch, pos[-1]))
        y = torch.empty((), device=s_fake.device).uniform_(0.7, 1.2).expand_as(s_fake)
        adversarial = F.binary_cross_entropy_with_logits(s_fake, y)
        loss = self.options.l2_weight * variety + adversarial
        return {"loss": loss, "variety_m2": variety.detach(), "adversarial": adversarial.detach()}

    @torch.no_grad()
    def validation_ade(self, batch: dict) -> torch.Tensor:
        """Per target [B]: the mean displacement error over the 25 steps of one generated future (metres)."""
        pos = self.sample(batch, 1, self.generator())[0]
        return (pos - batch["fut"]).norm(dim=-1).mean(-1)

    def generator(self) -> torch.Generator:
        return torch.Generator(device=self.disp_mean.device).manual_seed(self.options.sample_seed)

    @torch.no_grad()
    def forecast(self, batch: dict) -> FittedGaussian:
        return self.fit_gaussian(self.sample(batch, self.options.eval_samples, self.generator()))

    def evaluation_extras(self, protocol, seed: int) -> SGANExtras:
        return SGANExtras(self, protocol.rate_hz)

    # -- pieces ---------------------------------------------------------------------------
    def _norm_disp(self, d: torch.Tensor) -> torch.Tensor:
        return (d - self.disp_mean) / self.disp_std

    def _track_disp(self, batch: dict, fut: torch.Tensor) -> torch.Tensor:
        """Normalised displacements of history then future: [B, 15 + 25, 2]."""
        track = torch.cat([batch["hist"][..., :2], fut], 1)
        return self._norm_disp(track[:, 1:] - track[:, :-1])

    def encoder_inputs(self, hist: torch.Tensor) -> torch.Tensor:
        """hist [..., T, 4] -> [..., T - 1, 2 or 4]: z-scored displacements, with `kinematics` also the
        z-scored speed and acceleration at the displacement's end."""
        x = self._norm_disp(hist[..., 1:, :2] - hist[..., :-1, :2])
        if self.options.inputs == "kinematics":
            x = torch.cat([x, (hist[..., 1:, 2:] - self.hist_mean[2:]) / self.hist_std[2:]], -1)
        return x

    def encode(self, batch: dict) -> torch.Tensor:
        """The decoder's context (without noise) [B, decoder_hidden - noise_dim]."""
        hist, nbr = batch["hist"][..., :2], batch["nbr_hist"][..., :2]
        _, h = self.encoder(self.encoder_inputs(batch["hist"]))
        nbr_in = self.encoder_inputs(batch["nbr_hist"])
        h_nbr = apply_valid(lambda x: self.encoder(x)[1], nbr_in, batch["nbr_mask"])  # [B, N, H]
        rel = torch.cat([torch.zeros_like(nbr[:, :1, -1]), nbr[:, :, -1] - hist[:, None, -1]], 1) / self.rel_scale
        h_all = torch.cat([h[:, None], h_nbr], 1)
        valid = torch.cat([torch.ones_like(batch["nbr_mask"][:, :1]), batch["nbr_mask"]], 1)
        pooled = self.pool_mlp(torch.cat([self.pool_emb(rel), h_all], -1))
        pooled = pooled.masked_fill(~valid[..., None], float("-inf")).max(1).values
        return self.context_mlp(torch.cat([h, pooled], -1))

    def sample(
        self, batch: dict, k: int, generator: torch.Generator | None = None, noise: torch.Tensor | None = None
    ) -> torch.Tensor:
        """k generated futures per target: positions [k, B, T, 2] in metres. `noise` [k, B, noise_dim]: the
        generator's standard normal input, drawn here (from `generator`) unless given (granp export)."""
        ctx = self.encode(batch)
        b = len(ctx)
        if noise is None:
            noise = torch.randn((k, b, self.options.noise_dim), generator=generator, device=ctx.device)
        h0 = torch.cat([ctx.expand(k, -1, -1), noise], -1).reshape(1, k * b, -1)
        state = (h0, torch.zeros_like(h0))
        hist = batch["hist"][..., :2]
        disp = self._norm_disp(hist[:, -1] - hist[:, -2]).repeat(k, 1)  # [k*B, 2]
        out = []
        for _ in range(self.fut_steps):
            h, state = self.decoder(self.dec_emb(disp)[:, None], state)
            disp = self.hidden2disp(h[:, 0])
            out.append(disp)
        raw = torch.stack(out, 1).reshape(k, b, self.fut_steps, 2).transpose(0, 1)  # [B, k, T, 2]
        return self.decoding.positions(raw, batch["hist"]).transpose(0, 1)

    def fit_gaussian(self, samples: torch.Tensor) -> FittedGaussian:
        k = len(samples)
        mean = samples.mean(0)
        c = samples - mean
        cov = torch.einsum("kbti,kbtj->btij", c, c) / max(k - 1, 1)
        cov = cov + self.options.var_floor_m2 * torch.eye(2, device=cov.device)
        g = BivariateGaussian.from_cov(mean, cov)
        return FittedGaussian(g.mean, g.sigma, g.rho, samples)
