"""Online spread calibration: scale a model's Gaussian covariances at time t by how wrong they were on
the truths observed by t in the same recording and driving direction.

A predictor running online at 5 Hz step t has seen the truths of its own earlier predictions whose
future step had ended by t. For future step j (0-based, ending 0.2 (j + 1) s after its prediction)
the evidence at t is every earlier prediction of the same recording and direction, any vehicle
(the target's own earlier predictions included: they are observed past), whose step j ended within
the last `window_s` seconds: k_s + j + 1 in (t - W, t]. Nothing after t is read, and a prediction
made at t never sees its own truth (its steps end after t).

From that evidence the squared Mahalanobis distance d2 of the truth under the predicted
covariance (chi-square with 2 dof when calibrated: mean 2, 95 % quantile 5.991) gives an observed
variance factor, `mean`: mean(d2) / 2 (the factor that maximises the evidence's likelihood), or
`quantile`: q95(d2) / 5.991 (the factor that puts 95 % of the evidence inside the 95 % ellipse;
robust to heavy tails). It is shrunk toward 1 (the model's own spread) with `prior_weight`
pseudo-observations, s2 = (prior_weight + n * factor) / (prior_weight + n), so that little evidence
means little change; `upward_only` never narrows. The mean is untouched: covariance times s2.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

from granp.core.errors import GranpError

if TYPE_CHECKING:  # torch is imported where it is used: `granp evaluate --help` reads this module's defaults
    import torch


STATISTICS = ("mean", "quantile")
# auto: online for a model whose likelihood is a Gaussian or a mixture per step, none for the others (S-GAN;
# granp.evaluation.evaluate decides); a mixture is stretched by its moment-matched Gaussian's errors (OnlineEvidence).
CALIBRATIONS = ("auto", "online", "none")
# Log-spaced bins of d2 for the windowed 95 % quantile (cumulative counts make every window O(bins));
# 30 bins per decade (8 % each), linear in log d2 inside a bin.
_EDGES = np.geomspace(1e-3, 1e5, 241)


@dataclass(frozen=True)
class OnlineCalibration:
    # Defaults chosen on the validation splits of five simulated sets, GRANP and constant velocity
    # (docs/experiments/2026-12-15-online-spread-calibration.md): a short window follows traffic best, the mean
    # beats the quantile in NLL, and narrowing costs the calibrated GRANP more NLL (heavy-tailed errors) than
    # it gains anywhere.
    window_s: float = 20.0  # how far back evidence reaches (by the time its truth is observed)
    prior_weight: float = 50.0  # pseudo-observations at the model's own spread (s2 = 1)
    statistic: str = "mean"  # mean | quantile
    upward_only: bool = True  # never narrow the model's spread
    rate_hz: int = 5

    def __post_init__(self):
        if not self.window_s > 0:
            raise GranpError(f"calibration window_s must be positive seconds, not {self.window_s}")
        if not self.prior_weight >= 0:
            raise GranpError(f"calibration prior_weight must be 0 or positive, not {self.prior_weight}")
        if self.statistic not in STATISTICS:
            raise GranpError(f"calibration statistic must be one of {', '.join(STATISTICS)}, not '{self.statistic}'")

    def to_dict(self) -> dict:
        return asdict(self)

    def scale_factors(self, d2: np.ndarray, keys: np.ndarray, query_keys: np.ndarray | None = None) -> np.ndarray:
        """Variance factors s2 [Q, T] of the predictions made at `query_keys` [Q, 3] (recording,
        direction, 5 Hz step t; default: `keys`), from the evidence: d2 [N, T] (squared Mahalanobis
        distance of each earlier prediction's truth, NaN where not observed) made at `keys` [N, 3]."""
        # An absurd error (a collapsed sigma) counts as very large, not infinite: one truth cannot blow up the factor.
        d2, keys = np.minimum(np.asarray(d2, np.float64), _EDGES[-1]), np.asarray(keys, np.int64)
        query_keys = keys if query_keys is None else np.asarray(query_keys, np.int64)
        if d2.ndim != 2 or len(d2) != len(keys) or keys.shape[1:] != (3,) or query_keys.shape[1:] != (3,):
            raise GranpError(f"calibration: d2 [N, T] and keys [N, 3] expected, got {d2.shape} and {keys.shape}")
        s2 = np.ones((len(query_keys), d2.shape[1]))
        group = keys[:, 0] * 4 + keys[:, 1]
        q_group = query_keys[:, 0] * 4 + query_keys[:, 1]
        window = int(round(self.window_s * self.rate_hz))
        for g in np.unique(q_group):
            q_sel = np.flatnonzero(q_group == g)
            e_sel = np.flatnonzero(group == g)
            if not len(e_sel):
                continue
            order = e_sel[np.argsort(keys[e_sel, 2], kind="stable")]
            times, inverse = np.unique(query_keys[q_sel, 2], return_inverse=True)
            s2[q_sel] = self._group_factors(d2[order], keys[order, 2], times, window)[inverse.ravel()]
        return np.maximum(s2, 1.0) if self.upward_only else s2

    def _group_factors(self, d2: np.ndarray, k: np.ndarray, times: np.ndarray, window: int) -> np.ndarray:
        """s2 [U, T] at each query time of one group; evidence d2 [N, T] sorted by its step k [N]. Computed
        at the first step and every second (the horizons), log-linear in between: neighbouring steps'
        errors move together, and the quantile costs one pass per computed step."""
        n_steps = d2.shape[1]
        anchors = np.unique(np.r_[0, np.arange(self.rate_hz - 1, n_steps, self.rate_hz), n_steps - 1])
        d2 = d2[:, anchors]
        steps = anchors + 1
        # Step j of a prediction made at k ends at k + j + 1: within (t - W, t] iff k in (t - W - j - 1, t - j - 1].
        hi = np.searchsorted(k, times[:, None] - steps[None, :], side="right")  # [U, T]
        lo = np.searchsorted(k, times[:, None] - steps[None, :] - window, side="right")
        seen = ~np.isnan(d2)
        count = _window_sum(seen.astype(np.float64), lo, hi)
        if self.statistic == "mean":
            factor = _window_sum(np.where(seen, d2, 0.0), lo, hi) / np.maximum(count, 1) / 2.0
        else:
            from granp.core.distributions import CHI2_2DOF_95

            factor = _window_quantile(d2, seen, lo, hi, 0.95) / CHI2_2DOF_95
        s2 = np.where(count > 0, (self.prior_weight + count * factor) / (self.prior_weight + np.maximum(count, 1)), 1.0)
        interp = np.stack([np.interp(np.arange(n_steps), anchors, e) for e in np.eye(len(anchors))])  # [A, T]
        return np.exp(np.log(s2) @ interp)

    def calibrate(self, mean, cov, truth, keys, query_keys=None, query_cov=None) -> torch.Tensor:
        """Scaled covariances: `query_cov` [Q, T, 2, 2] (default `cov`, the evidence's own) times the
        factors from the evidence's mean [N, T, 2], cov [N, T, 2, 2] and truth [N, T, 2] (NaN where
        not observed yet). The means are the caller's, unchanged."""
        import torch

        from granp.core.distributions import BivariateGaussian

        mean, cov, truth = (torch.as_tensor(x, dtype=torch.float64) for x in (mean, cov, truth))
        d2 = BivariateGaussian.from_cov(mean, cov).mahalanobis2(truth).numpy()
        s2 = self.scale_factors(d2, keys, query_keys)
        target = cov if query_cov is None else torch.as_tensor(query_cov, dtype=torch.float64)
        return target * torch.from_numpy(s2)[..., None, None]


def _window_sum(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Sum of x[lo:hi, j] for every (query, j): lo, hi [U, T] over x [N, T]."""
    c = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, 0)])
    return np.take_along_axis(c, hi, 0) - np.take_along_axis(c, lo, 0)


def _window_quantile(d2: np.ndarray, seen: np.ndarray, lo: np.ndarray, hi: np.ndarray, q: float) -> np.ndarray:
    """The q-quantile of d2[lo:hi, j] for every (query, j), from cumulative counts of log-spaced bins,
    kept only at the windows' bounds (O(N + U * bins) per step)."""
    out = np.ones(lo.shape)
    log_edges, n_bins = np.log(_EDGES), len(_EDGES) - 1
    for j in range(d2.shape[1]):
        bounds, where = np.unique(np.r_[lo[:, j], hi[:, j]], return_inverse=True)
        segment = np.searchsorted(bounds, np.arange(len(d2)), side="right")[seen[:, j]]  # bounds at or before a row
        b = np.clip(np.searchsorted(_EDGES, d2[seen[:, j], j]) - 1, 0, n_bins - 1)
        hist = np.bincount(segment * n_bins + b, minlength=(len(bounds) + 1) * n_bins).reshape(-1, n_bins)
        c = np.cumsum(hist, 0)  # c[i]: rows before bounds[i]
        where = where.ravel()
        counts = c[where[len(lo) :]] - c[where[: len(lo)]]  # [U, bins]
        below = np.cumsum(counts, 1)
        rank = q * below[:, -1]
        bin_ = np.minimum((below < rank[:, None]).sum(1), n_bins - 1)
        inside = np.take_along_axis(counts, bin_[:, None], 1)[:, 0]
        before = np.take_along_axis(below, bin_[:, None], 1)[:, 0] - inside
        frac = np.clip((rank - before) / np.maximum(inside, 1), 0, 1)
        out[:, j] = np.exp(log_edges[bin_] + frac * (log_edges[bin_ + 1] - log_edges[bin_]))
    return out


class OnlineEvidence:
    """Collects a split's predictions batch by batch (in any order), then scales them all: the second pass
    of an evaluation with online calibration. `keys` [N, 3]: every sample's (recording, direction, 5 Hz
    step t), indexed by the batches' `index`.

    A Gaussian's covariance is scaled by s2; a mixture (GaussianMixture) is stretched by s = sqrt(s2)
    about its point prediction (every component's mean and sigma, so its covariance grows by s2 and its weights and
    point stay),
    with the evidence d2 taken under its moment-matched Gaussian."""

    KEPT = ("fut", "recording", "vehicle", "lat_label", "lon_label", "index")

    def __init__(self, keys: np.ndarray):
        self.keys, self.parts = np.asarray(keys, np.int64), []

    def add(self, pred, batch: dict) -> None:
        from granp.core.distributions import GaussianMixture

        if isinstance(pred, GaussianMixture):
            c = pred.components
            tensors = (pred.weights.cpu(), c.mean.cpu(), c.sigma.cpu(), c.rho.cpu())
            kind = ("mixture", pred.point)
        else:
            tensors, kind = (pred.mean.cpu(), pred.sigma.cpu(), pred.rho.cpu()), ("gaussian", None)
        if self.parts and self.parts[0][0] != kind:
            raise ValueError("OnlineEvidence: every batch must predict the same kind of distribution")
        self.parts.append((kind, tensors, {k: batch[k].cpu() for k in self.KEPT}))

    def calibrated(self, calibration: OnlineCalibration):
        """(scaled predictions, truths, batch fields) of every collected sample, in collection order."""
        import torch

        from granp.core.distributions import BivariateGaussian, GaussianMixture

        kind, point = self.parts[0][0]
        cat = [torch.cat([p[1][i] for p in self.parts]) for i in range(len(self.parts[0][1]))]
        batch = {k: torch.cat([p[2][k] for p in self.parts]) for k in self.KEPT}
        if kind == "mixture":
            pred = GaussianMixture(cat[0], BivariateGaussian(*cat[1:]), point=point)
        else:
            pred = BivariateGaussian(*cat)
        keys = self.keys[batch["index"].numpy()]
        s2 = calibration.scale_factors(pred.mahalanobis2(batch["fut"]).double().numpy(), keys)
        scale = torch.from_numpy(np.sqrt(s2)).to(cat[1].dtype)
        if kind == "mixture":
            return pred.scaled(scale), batch["fut"], batch
        return BivariateGaussian(pred.mean, pred.sigma * scale[..., None], pred.rho), batch["fut"], batch
