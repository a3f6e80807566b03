"""The held-out spread scale (training option `spread_holdout`): 95 % regions that cover 0.95 of unseen traffic.

A model fits its spreads on the samples it learns from, and on them its 95 % regions
cover about 0.95; on traffic it has not seen they cover less at long horizons
(docs/experiments/2026-12-22-long-horizon-coverage.md). With `spread_holdout` f > 0, the
last f of each recording's training vehicles (in order of appearance, so a period of
time, as the validation and test splits are) are held out of training: of the samples,
the context sets and the residual scales alike. After training, the best checkpoint's
spread is stretched about its point prediction by one factor per future step, the smallest for which
its 95 % region covers 0.95 of the held-out samples, and the factors ship in the
checkpoint (the model's `spread_scale` buffer, applied by TrajectoryModel.predict).

Stretching a distribution about its point m by s maps its 95 % highest-density region onto
the stretched one's, so y lies in the stretched region iff m + (y - m) / s lies in the
original: the coverage of every candidate s is measured from one set of regions (for a
mixture, one Monte Carlo threshold per sample and step: the draws of the stretched
mixture are the stretched draws), and the factor is found by bisection.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from granp.core.atomic import atomic_path
from granp.core.distributions import BivariateGaussian, GaussianMixture
from granp.core.errors import GranpError

COVERAGE = 0.95
SCALE_RANGE = (0.125, 8.0)  # what the bisection searches; a factor at either end is recorded as it is
EDGE_MARGIN = 1e-4
BISECTION_STEPS = 30  # the factor to 2^-30 of the range's log width, far below the coverage's sampling error


def split_holdout(train_split, fraction: float):
    """(the samples to train on, the held-out ones): the last `fraction` of each recording's training vehicles
    (at least one per recording) and their samples are held out."""
    frames, s = train_split.frames, train_split.s
    recording, vehicle = frames["recording"][s["row"]], frames["vehicle"][s["row"]]
    held = np.zeros(len(vehicle), bool)
    for rec in np.unique(recording):
        mine = recording == rec
        ids = np.unique(vehicle[mine])
        n = max(int(round(fraction * len(ids))), 1)
        held |= mine & np.isin(vehicle, ids[len(ids) - n :])
    if held.all():
        raise GranpError(f"option 'spread_holdout': {fraction} holds out every training vehicle")
    return train_split.subset(~held, "train"), train_split.subset(held, "holdout")


class _Regions:
    """The unscaled predictions of the held-out samples, and whether each truth lies in the 95 % region
    stretched by s (a factor per future step)."""

    def __init__(self):
        self.parts: list[tuple] = []

    def add(self, pred, y: torch.Tensor) -> None:
        if not isinstance(pred, (GaussianMixture, BivariateGaussian)):
            raise GranpError(f"option 'spread_holdout': a {type(pred).__name__} prediction has no spread to scale")
        threshold = pred.log_density_threshold(COVERAGE) if isinstance(pred, GaussianMixture) else None
        self.parts.append((pred, y, pred.mean, threshold))  # stretched about its point, as GaussianMixture.scaled

    def coverage(self, scale: torch.Tensor) -> torch.Tensor:
        """[T]: the share of held-out samples inside the region stretched by `scale` [T]."""
        inside, n = 0.0, 0
        for pred, y, mean, threshold in self.parts:
            shrunk = mean + (y - mean) / scale[:, None]
            # a Gaussian's region is exact (its own `inside`); a mixture's threshold is the one drawn in `add`
            hit = pred.inside(shrunk) if threshold is None else pred.log_prob(shrunk) >= threshold
            inside, n = inside + hit.float().sum(0), n + len(y)
        return inside / n


@torch.no_grad()
def fit_spread_scale(model, holdout, batch_size: int = 512) -> torch.Tensor:
    """[T]: per future step the smallest factor whose stretched 95 % region covers COVERAGE of `holdout`
    (bisection in log space within SCALE_RANGE); the model's own `spread_scale` is set to one first."""
    from lightning.fabric.utilities.apply_func import move_data_to_device

    model.spread_scale.fill_(1.0)
    device = model.spread_scale.device
    regions = _Regions()
    for batch in model.make_loader(holdout, batch_size, training=False):
        batch = move_data_to_device(batch, device)
        regions.add(model.predict(batch), batch["fut"])
    steps = model.spread_scale.shape[0]
    lo = torch.full((steps,), math.log(SCALE_RANGE[0]), device=device)
    hi = torch.full((steps,), math.log(SCALE_RANGE[1]), device=device)
    for _ in range(BISECTION_STEPS):
        mid = (lo + hi) / 2
        enough = regions.coverage(mid.exp()) >= COVERAGE
        hi, lo = torch.where(enough, mid, hi), torch.where(enough, lo, mid)
    # The bisection ends on the sample that sits on the region's edge; a margin far below any effect on the
    # spread keeps it inside also in evaluation's arithmetic (the stretched sigmas), where rounding may differ.
    return hi.exp() * (1 + EDGE_MARGIN)


def write_spread_scale(ckpt_path: str | Path, holdout, batch_size: int = 512) -> list[float]:
    """Fits the spread scale of the checkpoint's model on `holdout` and writes it into the checkpoint
    (atomically, in place); returns the factors. Fitted from the unscaled model, so running it again
    gives the same factors."""
    from granp.training.checkpoints import load_checkpoint, read_checkpoint

    module = load_checkpoint(ckpt_path)
    scale = fit_spread_scale(module.model, holdout, batch_size).cpu()
    ckpt = read_checkpoint(ckpt_path)
    ckpt["state_dict"]["model.spread_scale"] = scale
    with atomic_path(Path(ckpt_path)) as tmp:
        torch.save(ckpt, tmp)
    return [round(float(v), 4) for v in scale]
