"""GRANP: the recurrent graph embedding, deterministic and latent paths, Gaussian decoder.

Three readings of the context set (option `context`; the harness builds the context
source, granp.datasets.context, and passes it in):

- `paper`: pairs of training vehicles drawn at random (at training from the batch,
  at evaluation a fixed set stored in the checkpoint), as the paper reads it;
- `scene`: the causal context of each target's own scene (granp.datasets.scenes,
  granp.models.scene_context): windows of the vehicles around it over the last
  seconds, with their observed errors against constant velocity; one z per scene;
- `similar`: each target's k training pairs nearest to its history, read as windows
  of a one-target scene (the same encoder, attention and latent path as `scene`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from granp.distributions import BivariateGaussian
from granp.errors import GranpError
from granp.losses.elbo import elbo_loss
from granp.models.base import TrajectoryModel
from granp.models.decoder import SPREAD_FROM, GaussianDecoder
from granp.models.decoding import Decoding, check_decoding
from granp.models.deterministic_path import DeterministicPath
from granp.models.embedding import RecurrentGraphEmbedding
from granp.models.latent_path import LatentPath
from granp.models.scene_context import SceneAttention, SceneLatent, WindowEncoder, offset_features
from granp.options import at_least, check_types, positive, require

ABLATIONS = ("deterministic", "latent", "context")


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


@dataclass
class GranpOptions:
    hidden: int = 64  # paper: 64
    heads: int = 4  # paper's sensitivity grid: 2, 4, 8
    sigma_floor: float = 0.05  # lower bound of the predicted sigma, in units of the decoder's scale
    z_sigma_min: float = 0.1  # lower bound of sigma of q(z | .)
    decoding: str = (
        "cv_residual"  # absolute (the paper) | absolute_per_step | displacement | cv_residual (granp.models.decoding)
    )
    context_size: int = 32  # context pairs per training batch (taken from the same training batch)
    eval_context_size: int = 256  # fixed context set from the training split for validation and evaluation
    z_samples: int = 8  # z samples for the sample-averaged NLL at evaluation
    kl_weight: float = 1.0
    # Weight of a second NLL term: the prediction with z at the mean of q(z | C), the one evaluation makes.
    # The ELBO alone fits the decoder with z ~ q(z | C u T), which has seen the targets' futures, so with an
    # informative latent path (KL of nats per scene) its spread is too narrow once those futures are unknown.
    prior_nll_weight: float = 1.0  # 1.0 won on validation (README "Training for the prediction evaluation makes")
    context: str = "scene"  # paper | scene | similar (see the module docstring); scene won on validation
    scene_window_s: float = 10.0  # scene: reference steps of the windows reach this far back from t
    scene_ref_every_s: float = 2.0  # scene: spacing of the reference steps
    scene_range_m: float = 100.0  # scene: a target attends to windows within this longitudinal distance
    scene_max_pairs: int = 256  # scene: windows per scene at most
    scene_targets: int = 16  # scene: targets per scene in a training batch at most
    similar_k: int = 32  # similar: nearest training pairs per target
    similar_bank: int = 8192  # similar: training pairs in the bank (stored in the checkpoint)
    # scene / similar: which paths read the windows' observed constant-velocity residuals: "both", or
    # "latent" (the deterministic path then sees where the windows' vehicles were and went before k, not
    # their errors, so how predictable traffic is now reaches the decoder through z alone)
    residuals_to: str = "both"
    # which inputs the decoder's spread reads: "all" ([r*, H, z], as its mean), or "h_z" (H and z: what the
    # context says about how unpredictable traffic is now reaches the spread through z alone)
    spread_from: str = "h_z"
    # scene: the deterministic path reads only the windows whose reference step is at most this many seconds
    # before t (None: all of scene_window_s); the latent path still pools them all, so how traffic here
    # deviated from constant velocity over the whole window (the older windows' 5 s futures) reaches the
    # decoder through z alone, while r* reads where the vehicles around the target are and what they just did
    deterministic_window_s: float | None = None

    def __post_init__(self):
        check_types(self)
        at_least(self, 1, "hidden", "heads", "context_size", "eval_context_size", "z_samples", "scene_max_pairs",
                 "scene_targets", "similar_k", "similar_bank")  # fmt: skip
        positive(self, "sigma_floor", "z_sigma_min", "scene_window_s", "scene_ref_every_s", "scene_range_m")
        require(self, "kl_weight", self.kl_weight >= 0, "0 or positive")
        require(self, "prior_nll_weight", self.prior_nll_weight >= 0, "0 or positive")
        require(self, "heads", self.hidden % self.heads == 0, f"a divisor of hidden ({self.hidden})")
        check_decoding(self.decoding)
        require(self, "spread_from", self.spread_from in SPREAD_FROM, f"one of {', '.join(SPREAD_FROM)}")
        w = self.deterministic_window_s
        require(self, "deterministic_window_s", w is None or w > 0, "positive or null")

    # Options whose default changed (spread_from h_z and scene_range_m 100 won on validation, README "Shipped
    # checkpoint"), with the value a checkpoint saved before meant: its options list every value then in use,
    # so one that lacks a key was saved before the key existed and used this value
    SAVED_BEFORE = {"spread_from": "all", "scene_range_m": 300.0, "prior_nll_weight": 0.0}

    @staticmethod
    def upgrade(values: dict) -> dict:
        """Options as configs and checkpoints from before `decoding` wrote them: `cv_prior: true` is
        `decoding: cv_residual`, `cv_prior: false` the paper's `decoding: absolute`."""
        if "cv_prior" not in values:
            return values
        values = dict(values)
        old = values.pop("cv_prior")
        if not isinstance(old, bool):
            raise GranpError(f"option 'cv_prior': expected bool, got {old!r}")
        if "decoding" in values:
            raise GranpError("option 'cv_prior' is the old name of 'decoding': give only 'decoding'")
        values["decoding"] = "cv_residual" if old else "absolute"
        return values


class GRANP(TrajectoryModel):
    Options = GranpOptions
    takes_context_source = True  # the harness passes one in (granp.models.registry.build_model)
    has_graph_attention = True
    ablations = ABLATIONS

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
        self.register_load_state_dict_pre_hook(_upgrade_state)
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
            self.scene_latent = SceneLatent(hidden, o.z_sigma_min)
        self.decoder = GaussianDecoder(hidden, o.sigma_floor, spread_from=o.spread_from)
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
        """Batches as the context source serves them (see granp.datasets.context)."""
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
        feats = offset_features(d, same, o.scene_range_m, o.scene_window_s)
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
    def predict(self, batch: dict, ctx: ContextRepresentation | None = None) -> BivariateGaussian:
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
            total, count = 0.0, 0
            for batch in self.make_loader(split, batch_size, training=False):
                h = self.embed(batch)
                if kind == "latent":
                    z = self.encode_scene(batch).prior.mean  # whole scenes per batch: each scene once
                    total, count = total + z.sum(0), count + len(z)
                else:
                    r = (
                        self.scene_r(batch, h, self.encode_scene(batch))
                        if self.scene
                        else self.deterministic(h, self.context().h, self.context().r)
                    )
                    total, count = total + r.sum(0), count + len(r)
            self.ablation_value = total / count
        self.ablation = kind


def _upgrade_state(module, state_dict, prefix, *_):
    """Checkpoints from before `decoding` (option cv_prior) kept its statistics on GRANP itself:
    fut_mean, fut_std and residual_scale (the constant-velocity residual RMS, fitted whatever cv_prior)."""
    if prefix + "residual_scale" not in state_dict:
        return
    scale, d = state_dict.pop(prefix + "residual_scale"), prefix + "decoding."
    for name in ("fut_mean", "fut_std"):
        state_dict[d + name] = state_dict.pop(prefix + name)
    state_dict[d + "cv_scale"] = scale
    state_dict[d + "spread"] = scale if module.decoding.kind == "cv_residual" else module.decoding.spread.clone()
    for name in ("step_mean", "step_std", "per_step_mean"):  # decodings those checkpoints could not have
        state_dict[d + name] = getattr(module.decoding, name).clone()


class EqualMixture:
    """Equal-weight mixture of Gaussians (one per z sample); its mean is the first part's."""

    def __init__(self, parts: list[BivariateGaussian]):
        self.parts, self.mean = parts, parts[0].mean

    def nll(self, y: torch.Tensor) -> torch.Tensor:
        logp = torch.stack([-p.nll(y) for p in self.parts])
        return -(torch.logsumexp(logp, 0) - math.log(len(self.parts)))

    def inside(self, y: torch.Tensor) -> torch.Tensor:
        return self.parts[0].inside(y)


class ZSampleNLL:
    """Evaluation extra: NLL of the mixture over z ~ q(z | context), beside the z-at-mean figures."""

    def __init__(self, model: GRANP, rate_hz: int, seed: int):
        from granp.metrics.trajectory import TrajectoryMetrics

        self.model, self.metrics = model, TrajectoryMetrics(rate_hz)
        self.gen = torch.Generator().manual_seed(seed)

    def update(self, batch: dict) -> None:
        parts = self.model.predict_samples(batch, self.model.options.z_samples, self.gen)
        self.metrics.update(EqualMixture(parts), batch["fut"], batch)

    def compute(self) -> dict:
        o = self.model.options
        if o.context == "similar":
            context = f"each target's {o.similar_k} nearest of {o.similar_bank} training-split pairs (by history)"
        elif self.model.scene:
            context = (f"each scene's causal context: windows of every vehicle of the recording and direction at "
                       f"reference steps every {o.scene_ref_every_s:g} s over the last {o.scene_window_s:g} s, "
                       f"no state after t, attended within +-{o.scene_range_m:g} m")  # fmt: skip
        else:
            context = f"{len(self.model.eval_context['hist'])} training-split pairs stored in the checkpoint"
        return {
            "nll_zsamples_nats_m": self.metrics.compute()["nll_nats_m"],
            "context": o.context,
            "ablation": self.model.ablation,
            "note": (
                "rmse_m, nll_nats_m, coverage95: the decoder's Gaussian with z at the mean of q(z | context); "
                f"nll_zsamples_nats_m: NLL of the equal-weight mixture over {o.z_samples} z ~ q(z | context); "
                f"context: {context}"
            ),
        }
