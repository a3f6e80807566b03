"""The paper's ELBO: E_q(z|S_T)[log p(Y_T | X_T, r*, z)] - KL(q(z|S_T) || q(z|S_C)), per target, and the
NLL of the prediction evaluation makes (z at the mean of q(z|S_C); GranpOptions.prior_nll_weight says why)."""

from __future__ import annotations

import torch

from granp.core.distributions import BivariateGaussian


def elbo_loss(
    pred: BivariateGaussian,
    fut: torch.Tensor,
    posterior,
    prior,
    kl_weight: float = 1.0,
    pred_prior: BivariateGaussian | None = None,
    prior_nll_weight: float = 0.0,
) -> dict:
    """Negative ELBO per target sample (nats): summed NLL over the future steps plus the
    KL of the one set-level z shared out over the targets; with `pred_prior`, plus
    `prior_nll_weight` times its summed NLL (returned as nll_prior)."""
    nll_steps = pred.nll(fut)  # [B, T]
    nll = nll_steps.sum(-1).mean()
    kl = torch.distributions.kl_divergence(posterior, prior).sum()
    loss = nll + kl_weight * kl / fut.shape[0]
    out = {"loss": loss, "nll": nll, "kl": kl, "nll_per_step": nll_steps.mean(0).detach()}
    if pred_prior is not None:
        out["nll_prior"] = pred_prior.nll(fut).sum(-1).mean()
        out["loss"] = loss + prior_nll_weight * out["nll_prior"]
    return out
