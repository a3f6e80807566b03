"""What GRANP's evaluations compute beside its prediction: the z-sampled NLL and the ablations' averages."""

from __future__ import annotations

import math

import torch

from granp.core.distributions import BivariateGaussian
from granp.metrics.trajectory import TrajectoryMetrics


@torch.no_grad()
def split_average(model, kind: str, split, batch_size: int = 512) -> torch.Tensor:
    """The average over `split`'s scenes of r* (kind "deterministic") or of the mean of q(z | C) ("latent"):
    what is common to every scene, which an ablation puts in place of each scene's own."""
    total, count = 0.0, 0
    for batch in model.make_loader(split, batch_size, training=False):
        h = model.embed(batch)
        if kind == "latent":
            z = model.encode_scene(batch).prior.mean  # whole scenes per batch: each scene once
            total, count = total + z.sum(0), count + len(z)
        else:
            r = (
                model.scene_r(batch, h, model.encode_scene(batch))
                if model.scene
                else model.deterministic(h, model.context().h, model.context().r)
            )
            total, count = total + r.sum(0), count + len(r)
    return total / count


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

    def __init__(self, model, rate_hz: int, seed: int):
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
