"""What every registered model offers the harness (training, evaluation, benchmark, report, API).

The harness (granp.training, granp.evaluation.evaluate, granp.experiments.benchmark, granp.experiments.report, granp.serving.predictor,
the plots) calls a model only through `TrajectoryModel`: the class attributes say what
a model can do, the methods are what the harness calls. A model is built by
granp.models.registry.build_model as `cls(options, stats, protocol)` (plus the context
source when `takes_context_source`): `options` an instance of `cls.Options`, `stats` the
training split's z-score statistics, `protocol` the prepared data's `Protocol`.

State beyond parameters and buffers (e.g. GRANP's context set) travels in the
checkpoint through nn.Module's get_extra_state / set_extra_state.
"""

from __future__ import annotations

from typing import ClassVar

import torch
from torch import nn

from granp.core.distributions import stretched


class TrajectoryModel(nn.Module):
    Options: ClassVar[type]  # dataclass of the model's hyperparameters (defaults from its paper)
    options: object  # the instance of Options the model is built with

    # False: nothing is learnt by gradient steps; `setup_training` fits all there is (constant
    # velocity), so `granp train` refuses it and evaluate/benchmark fit it on the training split.
    needs_training: ClassVar[bool] = True
    # True: __init__ takes a fourth argument, the context source the harness builds
    # (granp.data.context.context_source).
    takes_context_source: ClassVar[bool] = False
    # True: `graph_attention(batch)` gives the target's graph attention (Fig. 3).
    has_graph_attention: ClassVar[bool] = False
    # The parts `set_ablation` can knock out (granp evaluate --ablate); empty: none.
    ablations: ClassVar[tuple[str, ...]] = ()
    # True: trained as a GAN by granp.training.lit_gan.AdversarialLitModel (two optimisers, alternating
    # steps): `step_kind`, `generator_parameters`, `discriminator`, `discriminator_loss`, `generator_loss`
    # and `validation_ade` instead of `training_loss` (S-GAN).
    adversarial: ClassVar[bool] = False
    # The validation figure that selects best.ckpt and drives early stopping: (logged name, "min" | "max").
    monitor: ClassVar[tuple[str, str]] = ("val_nll_nats_m", "min")
    # False: the prediction's spread is a Gaussian fitted to samples, not the model's own likelihood
    # (S-GAN): its NLL and coverage are computed but tables show none (granp.evaluation.table).
    has_likelihood: ClassVar[bool] = True
    # A line every evaluation records about how the model predicts (its "note"), or None.
    note: ClassVar[str | None] = None
    # Labels of the model's own evaluation figures (`evaluation_extras` keys -> what tables call them).
    extra_figures: ClassVar[dict[str, str]] = {}

    def register_history_stats(self, stats: dict) -> None:
        """The training split's history z-score statistics as buffers, so they travel in the checkpoint."""
        for name in ("hist_mean", "hist_std"):
            self.register_buffer(name, torch.tensor(stats[name], dtype=torch.float32))

    # -- training -----------------------------------------------------------------------------
    def setup_training(self, train_split, seed: int) -> None:
        """Fit what comes from the training split before training (residual scales, context sets).
        Called once for a new run (never for a loaded checkpoint); for a model whose
        `needs_training` is False, before every evaluation instead."""

    def loader_batch_size(self, batch_size: int) -> int:
        """Samples per training batch from the loader, for `batch_size` targets."""
        return batch_size

    def make_loader(self, split, batch_size: int, training: bool, seed: int = 0, num_workers: int = 0,
                    drop_last: bool = False):  # fmt: skip
        """Batches of `split`: shuffled with `seed` for training, in order otherwise."""
        from granp.data.loaders import make_loader

        return make_loader(split, batch_size, training, seed, num_workers, drop_last)

    def training_loss(self, batch: dict, epoch: int) -> dict | None:
        """{"loss": scalar tensor, further values to log}, or None for a batch with nothing to learn
        from (the optimiser step is skipped)."""
        raise NotImplementedError

    # -- prediction ---------------------------------------------------------------------------
    def prediction_set(self, split):
        """A set whose `[indices]` are batches `predict` accepts (GRANP with scene context adds each
        scene's context to them)."""
        return split

    def predict(self, batch: dict):
        """The predicted distribution of the 5 s future: `.mean` [B, T, 2] (metres, travel frame),
        `.nll(y)` and `.inside(y)` per sample and horizon (see granp.metrics.trajectory): the model's
        `forecast`, its spread stretched per future step by `spread_scale` where the model has one (a
        buffer [T] of models trained with the training option `spread_holdout`, fitted after training on
        the held-out slice of the training split: granp.training.spread_scale)."""
        pred = self.forecast(batch)
        scale = getattr(self, "spread_scale", None)
        return pred if scale is None else stretched(pred, scale)

    def forecast(self, batch: dict):
        """What the network predicts for `batch`, as `predict` describes it, before any held-out spread scale."""
        raise NotImplementedError

    def evaluation_extras(self, protocol, seed: int):
        """An accumulator of the model's own evaluation figures (`update(batch)` per batch, then
        `compute() -> dict` of JSON values), or None: the model has none (GRANP: the z-sampled NLL)."""
        return None

    def set_ablation(self, kind: str | None, split, train_split, batch_size: int = 512, seed: int = 0) -> None:
        """Knock out part `kind` (one of `ablations`) of the model for predictions on `split`; None
        restores it. Only models with `ablations` implement it."""
        raise NotImplementedError(f"{type(self).__name__} has no parts to ablate")

    def graph_attention(self, batch: dict) -> torch.Tensor:
        """The target's attention weights over the nodes of its graph per history step, [B, T, heads, V]
        (node 0 the target). Only models with `has_graph_attention` implement it."""
        raise NotImplementedError(f"{type(self).__name__} has no graph attention")
