"""GRANP: the recurrent graph embedding, deterministic and latent paths, Gaussian decoder.

Three readings of the context set (option `context`; the harness builds the context
source, granp.data.context, and passes it in):

- `paper`: pairs of training vehicles drawn at random (at training from the batch,
  at evaluation a fixed set stored in the checkpoint), as the paper reads it;
- `scene`: the causal context of each target's own scene (granp.data.scenes,
  granp.models.scene_context): windows of the vehicles around it over the last
  seconds, with their observed errors against constant velocity; one z per scene;
- `similar`: each target's k training pairs nearest to its history, read as windows
  of a one-target scene (the same encoder, attention and latent path as `scene`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from granp.core.distributions import BivariateGaussian, GaussianMixture
from granp.core.errors import GranpError
from granp.losses.elbo import elbo_loss
from granp.models.base import TrajectoryModel
from granp.models.decoder import GaussianDecoder, MixtureDecoder
from granp.models.decoding import Decoding
from granp.models.deterministic_path import DeterministicPath
from granp.models.embedding import RecurrentGraphEmbedding
from granp.models.granp_compat import upgrade_state
from granp.models.granp_evaluation import ZSampleNLL, split_average
from granp.models.granp_options import ABLATIONS, GranpOptions
from granp.models.latent_path import LatentPath
from granp.models.scene_context import SceneAttention, SceneLatent, WindowEncoder, offset_features, rbf_basis


@dataclass
class ContextRepresentation:
    """A context set encoded once and reused for every target batch."""

    h: torch.Tensor  # [M, T, hidden]
    r: torch.Tensor  # [M, T, hidden]
    y: torch.Tensor  # [M, T, 2] normalised futures
    prior: torch.distributions.Normal


@dataclass
class SceneRepresentation:
    """The encoded windows of a batch's scenes, reused for every target of a scene."""

    e: torch.Tensor  # [n, hidden]: the real windows, packed in the order of valid.nonzero()
    valid: torch.Tensor  # [S, M]: which window slots of each scene are real
    point: torch.Tensor  # [S, M, 3] lon, lat, k of each window's reference point
    vehicle: torch.Tensor  # [S, M]
    prior: torch.distributions.Normal  # q(z | C) per scene: [S, hidden]
    e_latent: torch.Tensor  # [n, hidden]: the windows as the latent path encodes them


class GRANP(TrajectoryModel):
    Options = GranpOptions
    takes_context_source = True  # the harness passes one in (granp.models.registry.build_model)
    has_graph_attention = True
    ablations = ABLATIONS
    extra_figures = {"nll_zsamples_nats_m": "NLL of the mixture over z samples (nats, m)"}

    def __init__(self, options: GranpOptions, stats: dict, protocol, context_source):
        super().__init__()
        o = self.options = options
        if context_source.name != o.context:
            raise GranpError(f"option context: '{o.context}', but a '{context_source.name}' context source was given")
        self.context_source = context_source
        hidden, heads = o.hidden, o.heads
        hist_steps, fut_steps = protocol.hist_steps, protocol.fut_steps
        self.fut_steps, self.dt = fut_steps, 1.0 / protocol.rate_hz
        self.register_history_stats(stats)
        self.decoding = Decoding(o.decoding, stats, protocol)
        self.register_load_state_dict_pre_hook(upgrade_state)
        self.embedding = RecurrentGraphEmbedding(4, hidden, heads, hist_steps, fut_steps)
        if o.context == "paper":
            self.deterministic = DeterministicPath(hidden, 2, heads)
            self.latent = LatentPath(hidden, 2, o.z_sigma_min)
        else:
            if o.residuals_to not in ("both", "latent"):
                raise GranpError(f"option residuals_to: '{o.residuals_to}' is not one of both, latent")
            self.window_encoder = WindowEncoder(hist_steps, fut_steps, hidden)
            if o.residuals_to == "latent":
                self.latent_window_encoder = WindowEncoder(hist_steps, fut_steps, hidden)
            self.scene_attention = SceneAttention(hidden, heads)
            # Not persistent: derived from the options, so checkpoints stay as they are.
            select, shift = rbf_basis(o.scene_range_m, o.scene_window_s)
            self.register_buffer("offset_select", select, persistent=False)
            self.register_buffer("offset_shift", shift, persistent=False)
            self.scene_latent = SceneLatent(hidden, o.z_sigma_min)
        if o.modes == 1:
            self.decoder = GaussianDecoder(hidden, o.sigma_floor, spread_from=o.spread_from)
        else:
            self.decoder = MixtureDecoder(hidden, o.modes, o.sigma_floor, spread_from=o.spread_from)
        # Set by set_ablation for `granp evaluate --ablate`: which part is replaced, and by what.
        self.ablation: str | None = None
        self.ablation_value: torch.Tensor | None = None
        self._ctx_cache: ContextRepresentation | None = None

    # -- harness interface ----------------------------------------------------------------
    @property
    def scene(self) -> bool:
        """Batches carry their own context windows (scene and similar context), not a stored set."""
        return self.options.context != "paper"

    @property
    def eval_context(self) -> dict | None:
        """Paper context: the stored set of training-split pairs (drawn with the run's seed; in the checkpoint)."""
        return getattr(self.context_source, "pairs", None)

    def loader_batch_size(self, batch_size: int) -> int:
        return self.context_source.training_batch_size(batch_size)

    def prediction_set(self, split):
        """`split` as a set whose batches carry their context (scene: every vehicle's observed past)."""
        return self.context_source.prediction_set(split, self.ablation)

    def make_loader(self, split, batch_size: int, training: bool, seed: int = 0, num_workers: int = 0,
                    drop_last: bool = False):  # fmt: skip
        """Batches as the context source serves them (see granp.data.context)."""
        return self.context_source.loader(split, batch_size, training, seed, num_workers, drop_last, self.ablation)

    def setup_training(self, train_split, seed: int) -> None:
        self.decoding.fit(train_split, seed)
        self.context_source.fit(train_split, seed)
        self._ctx_cache = None

    def training_loss(self, batch: dict, epoch: int) -> dict:
        if self.scene:
            return self.scene_training_loss(batch)
        context, target = self.split_training_batch(batch)
        if not len(context["hist"]) or not len(target["hist"]):
            return None  # every context pair shares a vehicle with a target (few vehicles): nothing to learn from
        return self._loss(target["fut"], *self.training_forward(context, target))

    def split_training_batch(self, batch: dict) -> tuple[dict, dict]:
        """Paper context: the batch's first `context_size` samples are the context, the rest the targets;
        context pairs of a target's own vehicle are dropped, so no target's own future is in its context."""
        m = self.options.context_size
        ckey = batch["recording"][:m] * 2**32 + batch["vehicle"][:m]
        keep = ~torch.isin(ckey, batch["recording"][m:] * 2**32 + batch["vehicle"][m:])
        return {k: v[:m][keep] for k, v in batch.items()}, {k: v[m:] for k, v in batch.items()}

    def scene_training_loss(self, batch: dict) -> dict:
        n_scenes = len(batch["scene_key"])
        losses = self._loss(batch["fut"], *self.scene_training_forward(batch), n_scenes=n_scenes)
        return {**losses, "scenes": float(n_scenes)}

    def _loss(self, fut, pred, posterior, prior, pred_prior, n_scenes: int = 1) -> dict:
        """The training loss and what is logged of it: the KL per scene (paper context: one set)."""
        o = self.options
        out = elbo_loss(pred, fut, posterior, prior, o.kl_weight, pred_prior, o.prior_nll_weight)
        losses = {"loss": out["loss"], "nll_nats": out["nll"], "kl_nats": out["kl"] / n_scenes}
        return {**losses, "nll_prior_nats": out["nll_prior"]} if "nll_prior" in out else losses

    def set_context(self, context: dict) -> None:
        """Paper context: replace the stored set."""
        self.context_source.pairs = {k: v.detach().clone() for k, v in context.items()}
        self._ctx_cache = None

    def context(self) -> ContextRepresentation:
        """The stored context set, encoded once per set of weights (training invalidates it)."""
        if self.scene:
            raise GranpError(
                "a scene-context GRANP predicts batches that carry their scene's context "
                "(from model.prediction_set or model.make_loader)"
            )
        if self.eval_context is None:
            raise RuntimeError("GRANP has no context set: call setup_training or load a checkpoint")
        if self._ctx_cache is None or self.training:
            device = self.hist_mean.device
            with torch.no_grad():
                self._ctx_cache = self.encode_context({k: v.to(device) for k, v in self.eval_context.items()})
        return self._ctx_cache

    def train(self, mode: bool = True):
        self._ctx_cache = None
        return super().train(mode)

    def evaluation_extras(self, protocol, seed: int) -> ZSampleNLL:
        return ZSampleNLL(self, protocol.rate_hz, seed)

    def get_extra_state(self):
        return self.context_source.state()

    def set_extra_state(self, state):
        self.context_source.load_state(state)
        self._ctx_cache = None

    # -- pieces ---------------------------------------------------------------------------
    def embed(self, batch: dict, return_attention: bool = False):
        hist = (batch["hist"] - self.hist_mean) / self.hist_std
        nbr = (batch["nbr_hist"] - self.hist_mean) / self.hist_std * batch["nbr_mask"][..., None, None]
        return self.embedding(
            hist, nbr, batch["adj"], return_attention=return_attention, counts=batch["nbr_mask"].sum(1)
        )

    def normalised_future(self, batch: dict) -> torch.Tensor:
        return self.decoding.normalise(batch["fut"], batch["hist"])

    def encode_context(self, context: dict) -> ContextRepresentation:
        h = self.embed(context)
        y = self.normalised_future(context)
        return ContextRepresentation(h, self.deterministic.encode(h, y), y, self.latent(h, y))

    def decode_r(self, batch: dict, h: torch.Tensor, r: torch.Tensor, z: torch.Tensor) -> BivariateGaussian:
        if self.ablation == "deterministic":
            r = self.ablation_value.expand_as(r)
        if self.ablation == "latent":
            z = self.ablation_value
        return self.decoder(r, h, z, self.decoding, batch["hist"])

    # -- scene context ----------------------------------------------------------------------
    def _cv_residual(self, hist: torch.Tensor, fut: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Normalised constant-velocity residuals, zero where unobserved: hist [..., 16, 4], fut [..., 25, 2]."""
        return self.decoding.cv_residuals(hist, fut) * mask[..., None].to(fut.dtype)

    def _encode_windows(
        self, hist: torch.Tensor, fut: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Window encodings for the deterministic path and for the latent path (the same unless residuals_to: latent)."""
        x, res = (hist - self.hist_mean) / self.hist_std, self._cv_residual(hist, fut, mask)
        if self.options.residuals_to == "both":
            e = self.window_encoder(x, res, mask)
            return e, e
        return self.window_encoder(x, torch.zeros_like(res), torch.zeros_like(mask)), self.latent_window_encoder(
            x, res, mask
        )

    def encode_scene(self, batch: dict) -> SceneRepresentation:
        """Only the real windows are encoded (packed): a batch's scenes are padded to its largest."""
        valid = batch["ctx_mask"]
        e, e_latent = self._encode_windows(
            batch["ctx_hist"][valid], batch["ctx_fut"][valid], batch["ctx_fut_mask"][valid]
        )
        prior = self.scene_latent([(e_latent, valid.nonzero()[:, 0])], len(valid))
        return SceneRepresentation(e, valid, batch["ctx_point"], batch["ctx_vehicle"], prior, e_latent)

    def scene_r(self, batch: dict, h: torch.Tensor, rep: SceneRepresentation) -> torch.Tensor:
        """r* [B, 1, hidden] (the same at every future step): each target attends over its scene's windows,
        placed relative to it."""
        o, scene = self.options, batch["scene"]
        d = rep.point[scene] - batch["point"][:, None]  # [B, M, 3]: d_lon, d_lat (m), d_k (steps)
        d = torch.cat([d[..., :2], d[..., 2:] * self.dt], -1)
        same = rep.vehicle[scene] == batch["vehicle"][:, None]
        valid = rep.valid[scene] & (d[..., 0].abs() <= o.scene_range_m)
        if o.deterministic_window_s is not None:
            valid = valid & (d[..., 2] >= -o.deterministic_window_s - 1e-3)  # d_k is a multiple of dt: no rounding
        feats = offset_features(d, same, (self.offset_select, self.offset_shift))
        # .get: a traced batch (granp export) has no scene_slot, and the attention then gathers per target
        r = self.scene_attention(h.mean(1), rep.e, rep.valid, scene, feats, valid, batch.get("scene_slot"))
        return r[:, None]

    def scene_training_forward(self, batch: dict):
        """Prediction with z ~ q(z | C u T) per scene, the posterior and the prior, for the ELBO, and (with
        prior_nll_weight) the prediction with z at the mean of the prior."""
        rep = self.encode_scene(batch)
        h = self.embed(batch)
        full = torch.ones(batch["fut"].shape[:2], dtype=torch.bool, device=h.device)
        targets = self._encode_windows(batch["hist"], batch["fut"], full)[1]
        posterior = self.scene_latent(
            [(rep.e_latent, rep.valid.nonzero()[:, 0]), (targets, batch["scene"])], len(rep.valid)
        )
        scene = batch["scene"]
        r = self.scene_r(batch, h, rep)
        pred = self.decode_r(batch, h, r, posterior.rsample()[scene])
        pred_prior = self.decode_r(batch, h, r, rep.prior.mean[scene]) if self.options.prior_nll_weight else None
        return pred, posterior, rep.prior, pred_prior

    # -- use ------------------------------------------------------------------------------
    def training_forward(self, context: dict, target: dict):
        """Prediction with z ~ q(z | C u T), the posterior and the prior, for the ELBO, and (with
        prior_nll_weight) the prediction with z at the mean of the prior."""
        ctx = self.encode_context(context)
        h = self.embed(target)
        y = self.normalised_future(target)
        posterior = self.latent(torch.cat([ctx.h, h]), torch.cat([ctx.y, y]))
        r = self.deterministic(h, ctx.h, ctx.r)
        pred = self.decode_r(target, h, r, posterior.rsample())
        pred_prior = self.decode_r(target, h, r, ctx.prior.mean) if self.options.prior_nll_weight else None
        return pred, posterior, ctx.prior, pred_prior

    @torch.no_grad()
    def graph_attention(self, batch: dict) -> torch.Tensor:
        """The target's attention in the second GAT layer per history step: [B, T, heads, V]."""
        _, attention = self.embed(batch, return_attention=True)
        return attention[-1][:, :, :, 0]

    @torch.no_grad()
    def forecast(self, batch: dict) -> BivariateGaussian | GaussianMixture:
        """The decoder's Gaussian with z at the mean of q(z | context) (the stored context by default;
        with `context: scene`, the batch's own scene context)."""
        return self.predict_samples(batch, 0)[0]

    @torch.no_grad()
    def predict_samples(
        self, batch: dict, n: int, generator=None, ctx: ContextRepresentation | None = None
    ) -> list[BivariateGaussian]:
        """One Gaussian per z drawn from q(z | context): together, an equal-weight mixture; n = 0: z at the mean."""
        h = self.embed(batch)
        if self.scene:
            rep = self.encode_scene(batch)
            r, prior, scene = self.scene_r(batch, h, rep), rep.prior, batch["scene"]
        else:
            ctx = ctx or self.context()
            r, prior, scene = self.deterministic(h, ctx.h, ctx.r), ctx.prior, None
        zs = (
            [prior.mean]
            if n == 0
            else prior.mean + prior.stddev * torch.randn((n, *prior.mean.shape), generator=generator)
        )
        return [self.decode_r(batch, h, r, z if scene is None else z[scene]) for z in zs]

    # -- ablations (granp evaluate --ablate) ------------------------------------------------
    @torch.no_grad()
    def set_ablation(self, kind: str | None, split, train_split, batch_size: int = 512, seed: int = 0) -> None:
        """Replace r* or z by its average over the scenes of `split` (keeps what is common, drops what is
        scene-specific), or take each scene's context from another scene; None undoes it.

        Paper context (one stored set): scenes are context sets drawn from the training split
        for the latent ablation, and another draw replaces the stored set for the context one.
        """
        if kind not in (None, *ABLATIONS):
            raise GranpError(f"--ablate: '{kind}' is not one of {', '.join(ABLATIONS)}")
        if self.ablation == "context" and not self.scene:
            self.set_context(self._stored_context)
        self.ablation, self.ablation_value = None, None
        if kind == "context":
            if not self.scene:
                self._stored_context = self.eval_context
                self.set_context(self.context_source.draw(train_split, seed + 10_000))
        elif kind == "latent" and not self.scene:
            draws = [self.context_source.draw(train_split, seed + 10_000 + i) for i in range(16)]
            self.ablation_value = torch.stack([self.encode_context(c).prior.mean for c in draws]).mean(0)
        elif kind is not None:
            self.ablation_value = split_average(self, kind, split, batch_size)
        self.ablation = kind
