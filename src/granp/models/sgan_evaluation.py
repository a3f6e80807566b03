"""What S-GAN's evaluations compute beside its fitted Gaussian: min-of-K errors and its own timings."""

from __future__ import annotations

import time

import torch


class SGANExtras:
    """Evaluation extra: min-of-K figures and timings from the same K draws as `predict`."""

    def __init__(self, model, rate_hz: int):
        from granp.metrics.trajectory import horizon_steps

        self.model, self.steps = model, horizon_steps(rate_hz)
        self.k = model.options.eval_samples
        self.sq_mean, self.sq_min, self.nll, self.ade, self.fde = [], [], [], [], []
        self.n, self.t_k, self.t_1 = 0, 0.0, 0.0

    @torch.no_grad()
    def update(self, batch: dict) -> None:
        m, s = self.model, self.steps
        t0 = time.perf_counter()
        samples = m.sample(batch, self.k, m.generator())
        fitted = m.fit_gaussian(samples)
        t1 = time.perf_counter()
        m.sample(batch, 1, m.generator())
        t2 = time.perf_counter()
        self.t_k += t1 - t0
        self.t_1 += t2 - t1
        fut = batch["fut"]
        sq = ((samples - fut) ** 2).sum(-1)  # [K, B, T]
        err = sq.sqrt()
        self.sq_mean.append(((samples.mean(0) - fut) ** 2).sum(-1)[:, s].double())
        self.sq_min.append(sq[:, :, s].min(0).values.double())
        self.nll.append(fitted.nll(fut)[:, s].double())
        self.ade.append(err.mean(-1).min(0).values.double())
        self.fde.append(err[:, :, -1].min(0).values.double())
        self.n += len(fut)

    def compute(self) -> dict:
        cat = torch.cat
        k = self.k
        return {
            "sgan_samples_k": k,
            "rmse_mean_of_k_m": cat(self.sq_mean).mean(0).sqrt().round(decimals=4).tolist(),
            "min_of_k_rmse_m": cat(self.sq_min).mean(0).sqrt().round(decimals=4).tolist(),
            "min_of_k_ade_m": round(cat(self.ade).mean().item(), 4),
            "min_of_k_fde_m": round(cat(self.fde).mean().item(), 4),
            "nll_fitted_gaussian_nats_m": cat(self.nll).mean(0).round(decimals=4).tolist(),
            "inference_ms_per_1000_k_samples": round(1e6 * self.t_k / self.n, 2),
            "inference_ms_per_1000_one_sample": round(1e6 * self.t_1 / self.n, 2),
            "note": (
                f"S-GAN has no likelihood: rmse_m, nll_nats_m and coverage95 are those of the Gaussian fitted per step "
                f"to K={k} generated futures (their mean and covariance); rmse_mean_of_k_m: RMSE of the mean of the "
                f"K futures (the same as rmse_m); min_of_k_rmse_m: per horizon, the RMSE of the closest of the K "
                f"futures at that horizon; min_of_k_ade_m / min_of_k_fde_m: displacement error over all 25 steps / "
                f"at 5 s of the closest of the K futures (chosen separately for each, as the S-GAN paper's best-of-K); "
                f"nll_fitted_gaussian_nats_m: NLL of the fitted Gaussian (the same as nll_nats_m); "
                f"inference_ms_per_1000_k_samples / _one_sample: time of drawing K futures (and fitting) / one future, "
                f"per 1000 targets; the K draws are the same as the main table's (noise seeded with "
                f"sample_seed={self.model.options.sample_seed} per batch)"
            ),
        }
