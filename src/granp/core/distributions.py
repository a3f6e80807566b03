"""What models predict per future step, in metres: a bivariate Gaussian, or a mixture of them."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

LOG_2PI = math.log(2 * math.pi)
CHI2_2DOF_95 = 5.991464547107979  # scipy.stats.chi2.ppf(0.95, 2)


@dataclass
class BivariateGaussian:
    """mean [..., 2], sigma [..., 2] (> 0), rho [...] in (-1, 1); axes (lat, lon)."""

    mean: torch.Tensor
    sigma: torch.Tensor
    rho: torch.Tensor

    @property
    def cov(self) -> torch.Tensor:
        sx, sy = self.sigma[..., 0], self.sigma[..., 1]
        c = self.rho * sx * sy
        return torch.stack([torch.stack([sx**2, c], -1), torch.stack([c, sy**2], -1)], -2)

    def mahalanobis2(self, y: torch.Tensor) -> torch.Tensor:
        zx = (y[..., 0] - self.mean[..., 0]) / self.sigma[..., 0]
        zy = (y[..., 1] - self.mean[..., 1]) / self.sigma[..., 1]
        return (zx**2 - 2 * self.rho * zx * zy + zy**2) / (1 - self.rho**2)

    def nll(self, y: torch.Tensor) -> torch.Tensor:
        """Negative log density in nats (per point)."""
        log_det = 2 * torch.log(self.sigma).sum(-1) + torch.log1p(-(self.rho**2))
        return 0.5 * (self.mahalanobis2(y) + log_det) + LOG_2PI

    def inside(self, y: torch.Tensor, chi2_quantile: float = CHI2_2DOF_95) -> torch.Tensor:
        """Whether y lies inside the ellipse holding the given probability mass."""
        return self.mahalanobis2(y) <= chi2_quantile

    @staticmethod
    def from_cov(mean: torch.Tensor, cov: torch.Tensor) -> BivariateGaussian:
        sx = cov[..., 0, 0].clamp_min(1e-12).sqrt()
        sy = cov[..., 1, 1].clamp_min(1e-12).sqrt()
        rho = (cov[..., 0, 1] / (sx * sy)).clamp(-0.999, 0.999)
        return BivariateGaussian(mean, torch.stack([sx, sy], -1), rho)


def lower_quantile(x: torch.Tensor, q: float) -> torch.Tensor:
    """torch.quantile(x, q, dim=0) with linear interpolation, bit for bit for finite x and a small q: from the few
    smallest values (topk) rather than a sort of every column, five times faster for q = 0.05 of 200."""
    rank = torch.tensor(q, dtype=x.dtype) * (x.shape[0] - 1)  # as torch.quantile computes it
    lo, hi = int(rank.floor()), int(rank.ceil())
    smallest = x.movedim(0, -1).topk(hi + 1, dim=-1, largest=False, sorted=True).values
    return smallest[..., lo].lerp(smallest[..., hi], rank - lo)


HDR_SAMPLES = 200  # Monte Carlo samples per sample and step for a mixture's 95 % region
HDR_SEED = 0


@dataclass
class GaussianMixture:
    """A mixture of bivariate Gaussians per future step, in metres; axes (lat, lon).

    weights [B, K] (one set per sample, as CS-LSTM's manoeuvre probabilities) or
    [B, K, T] (per step), summing to one over K; components: a BivariateGaussian with
    mean [B, K, T, 2], sigma [B, K, T, 2], rho [B, K, T].

    - `mean` [B, T, 2], the point prediction RMSE is measured on: with `point` "mode" the
      mean of the most probable component (CS-LSTM's; with per-step weights, the most
      probable component at each step), with "mean" the mixture's own mean (the point
      with the least expected squared error, GRANP's);
    - `moment_matched()`: the Gaussian with the mixture's mean and covariance (`cov`);
    - `nll(y)` [B, T]: the mixture's negative log density in nats;
    - `inside(y)` [B, T]: whether y lies in the mixture's 95 % highest-density region
      {x : p(x) >= tau}, with tau the 5 % quantile of p(X), X ~ the mixture, estimated
      per sample and step from `hdr_samples` draws of a generator seeded with `seed`
      (the same draws every call, so the result is a deterministic function of the
      batch's mixtures; independent draws per sample, so that the estimation errors of a
      split's samples average out rather than add up). With n draws the expected coverage of the estimated region is that of
      the exact one up to O(1/n) (about 0.95 +- 0.015 per point for n = 200, unbiased
      on average).
    """

    weights: torch.Tensor
    components: BivariateGaussian
    hdr_samples: int = HDR_SAMPLES
    seed: int = HDR_SEED
    point: str = "mode"

    def _weights(self) -> torch.Tensor:
        """[B, K, T]"""
        w = self.weights if self.weights.dim() == 3 else self.weights[..., None]
        return w.expand(self.components.rho.shape)

    def _log_weights(self) -> torch.Tensor:
        return torch.log(self._weights().clamp_min(1e-30))  # [B, K, T]

    @property
    def mean(self) -> torch.Tensor:
        if self.point == "mean":
            return self.mixture_mean
        mu = self.components.mean  # [B, K, T, 2]
        best = self._weights().argmax(1)  # [B, T]
        return torch.gather(mu, 1, best[:, None, :, None].expand(-1, 1, -1, 2))[:, 0]

    @property
    def mixture_mean(self) -> torch.Tensor:
        """[B, T, 2]: sum_k w_k mu_k."""
        return (self._weights()[..., None] * self.components.mean).sum(1)

    @property
    def cov(self) -> torch.Tensor:
        """[B, T, 2, 2]: the mixture's covariance, sum_k w_k (Sigma_k + (mu_k - m)(mu_k - m)^T)."""
        w = self._weights()[..., None, None]
        d = self.components.mean - self.mixture_mean[:, None]
        return (w * (self.components.cov + d[..., :, None] * d[..., None, :])).sum(1)

    def moment_matched(self) -> BivariateGaussian:
        """The Gaussian with the mixture's mean and covariance."""
        return BivariateGaussian.from_cov(self.mixture_mean, self.cov)

    def mahalanobis2(self, y: torch.Tensor) -> torch.Tensor:
        """[B, T]: y's squared Mahalanobis distance under the moment-matched Gaussian: the error measure
        online calibration gathers its evidence with (chi-square with 2 dof when the spread is right and
        the mixture near Gaussian)."""
        return self.moment_matched().mahalanobis2(y)

    def scaled(self, scale: torch.Tensor) -> GaussianMixture:
        """The mixture stretched by `scale` [B, T] about its point prediction p (`mean`; X' = p + scale (X - p)):
        every component's mean moves away from p and its sigma grows by the factor, so the mixture's
        covariance grows by scale^2 and its weights and its point prediction stay (a spread calibration
        leaves the forecast, and its RMSE, as they are; with point "mode" the mixture's own mean moves to
        p + scale (m - p)); online calibration's scale on a mixture, and the held-out spread scale."""
        c, m, s = self.components, self.mean[:, None], scale[:, None]
        mean = m + s[..., None] * (c.mean - m)
        return GaussianMixture(self.weights, BivariateGaussian(mean, c.sigma * s[..., None], c.rho),
                               self.hdr_samples, self.seed, self.point)  # fmt: skip

    def log_prob(self, y: torch.Tensor) -> torch.Tensor:
        """y [..., B, T, 2] -> log density [..., B, T]."""
        comp_nll = self.components.nll(y.unsqueeze(-3))  # [..., B, K, T]
        return torch.logsumexp(self._log_weights() - comp_nll, dim=-2)

    def nll(self, y: torch.Tensor) -> torch.Tensor:
        return -self.log_prob(y)

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """n draws per sample and step (each step's marginal): [n, B, T, 2]."""
        c = self.components
        logw = self._log_weights()  # [B, K, T]
        b, k, t = logw.shape
        dev = c.mean.device
        w = logw.permute(0, 2, 1).reshape(b * t, k).softmax(-1)
        idx = torch.multinomial(w.float().cpu(), n, replacement=True, generator=generator).to(dev)  # [B*T, n]
        idx = idx.reshape(b, t, n).permute(2, 0, 1)  # [n, B, T]
        z = torch.randn((n, b, t, 2), generator=generator).to(dev, c.mean.dtype)
        # each draw's component as a row of the [B, K, T] layout flattened: one index_select per field
        # instead of a gather from an n-fold expanded copy
        rows = (torch.arange(b, device=dev)[:, None] * (k * t) + torch.arange(t, device=dev) + idx * t).reshape(-1)

        def pick(x):  # [B, K, T, ...] -> [n, B, T, ...]
            return x.reshape(b * k * t, -1).index_select(0, rows).reshape(n, b, t, *x.shape[3:])

        mu, sigma, rho = pick(c.mean), pick(c.sigma), pick(c.rho)
        x0 = mu[..., 0] + sigma[..., 0] * z[..., 0]
        x1 = mu[..., 1] + sigma[..., 1] * (rho * z[..., 0] + torch.sqrt(1 - rho**2) * z[..., 1])
        return torch.stack([x0, x1], -1)

    def log_density_threshold(self, prob: float = 0.95) -> torch.Tensor:
        """[B, T]: the (1 - prob) quantile of log p(X), X ~ the mixture (Monte Carlo)."""
        gen = torch.Generator().manual_seed(self.seed)
        with torch.no_grad():
            x = self.sample(self.hdr_samples, gen)  # [n, B, T, 2]
            logp = torch.cat([self.log_prob(chunk) for chunk in x.split(25)])  # [n, B, T]
            return lower_quantile(logp, 1.0 - prob)

    def inside(self, y: torch.Tensor, prob: float = 0.95) -> torch.Tensor:
        return self.log_prob(y) >= self.log_density_threshold(prob)


def stretched(pred, scale: torch.Tensor):
    """`pred` (a BivariateGaussian or a GaussianMixture, [B, T, ...]) stretched about its point prediction by `scale` [T] per
    future step: a Gaussian's sigmas times scale_t, a mixture as GaussianMixture.scaled (its covariance times
    scale_t^2, its weights kept). The held-out spread scale of a model trained with `spread_holdout`."""
    if isinstance(pred, GaussianMixture):
        return pred.scaled(scale.expand(pred.weights.shape[0], -1))
    return BivariateGaussian(pred.mean, pred.sigma * scale[:, None], pred.rho)
