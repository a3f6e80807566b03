"""GRANP's multimodal decoder (option `modes`) and the mixture it predicts: moments, scaling, the untrained
start, training, labels never read, the checkpoint round trip and online calibration."""

import numpy as np
import pytest
import torch

from conftest import elbo_steps
from granp.core.distributions import BivariateGaussian, GaussianMixture, lower_quantile
from granp.data.prepared import PreparedData
from granp.evaluation.online_calibration import OnlineCalibration, OnlineEvidence
from granp.models.cv import cv_extrapolation
from granp.models.decoder import MODE_SPACING
from granp.models.granp_options import GranpOptions
from granp.models.registry import build_model


def _mixture(b=4, k=3, t=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    w = torch.softmax(torch.randn(b, k, generator=g), -1)
    comp = BivariateGaussian(
        torch.randn(b, k, t, 2, generator=g), torch.rand(b, k, t, 2, generator=g) + 0.3,
        torch.rand(b, k, t, generator=g) * 0.8 - 0.4,
    )  # fmt: skip
    return GaussianMixture(w, comp, point="mean")


def test_mixture_mean_and_covariance_are_its_moments():
    g = _mixture()
    x = g.sample(200_000, torch.Generator().manual_seed(1))
    torch.testing.assert_close(x.mean(0), g.mean, atol=0.02, rtol=0)
    d = x - x.mean(0)
    torch.testing.assert_close(torch.einsum("nbti,nbtj->btij", d, d) / len(x), g.cov, atol=0.04, rtol=0)
    mm = g.moment_matched()
    torch.testing.assert_close(mm.cov, g.cov, atol=1e-5, rtol=1e-4)
    # A one-component mixture is its component: same NLL, same covariance.
    one = GaussianMixture(torch.ones(4, 1), BivariateGaussian(*(v[:, :1] for v in (g.components.mean,
                          g.components.sigma, g.components.rho))))  # fmt: skip
    y = torch.randn(4, 5, 2)
    c0 = BivariateGaussian(g.components.mean[:, 0], g.components.sigma[:, 0], g.components.rho[:, 0])
    torch.testing.assert_close(one.nll(y), c0.nll(y))
    torch.testing.assert_close(one.cov, c0.cov)


@pytest.mark.parametrize(("n", "q"), [(200, 0.05), (37, 0.05), (200, 0.01), (10, 0.3), (1, 0.05)])
def test_lower_quantile_is_torch_quantile_bit_for_bit(n, q):
    x = torch.randn(n, 64, 25, generator=torch.Generator().manual_seed(n))
    assert torch.equal(lower_quantile(x, q), torch.quantile(x, q, dim=0))
    assert torch.equal(lower_quantile(x[:, 0, 0], q), torch.quantile(x[:, 0, 0], q, dim=0))


def test_each_draw_takes_its_component_parameters():
    """With spreads near zero every draw sits on a component's mean, and each component gets its share."""
    g = _mixture(b=3, k=3, t=4)
    tight = GaussianMixture(g.weights, BivariateGaussian(g.components.mean, torch.full_like(g.components.sigma, 1e-6),
                                                         g.components.rho))  # fmt: skip
    x = tight.sample(20_000, torch.Generator().manual_seed(2))  # [n, B, T, 2]
    d = (x[:, :, None] - g.components.mean[None]).abs().amax(-1)  # [n, B, K, T]
    assert d.amin(2).max() < 1e-4  # on one of the means
    share = torch.nn.functional.one_hot(d.argmin(2), 3).float().mean(0)  # [B, T, K]
    torch.testing.assert_close(share, g.weights[:, None].expand_as(share), atol=0.015, rtol=0)


def test_scaling_stretches_about_the_mean_and_keeps_it_a_density():
    g = _mixture()
    s = torch.full((4, 5), 2.0)
    big = g.scaled(s)
    torch.testing.assert_close(big.mean, g.mean)
    torch.testing.assert_close(big.cov, 4 * g.cov)
    torch.testing.assert_close(big.weights, g.weights)
    # Change of variables: p'(y) = p(m + (y - m) / s) / s^2.
    y = torch.randn(4, 5, 2) * 3
    back = g.mean + (y - g.mean) / 2.0
    torch.testing.assert_close(big.nll(y), g.nll(back) + 2 * np.log(2.0))


def test_scaling_a_mode_point_mixture_keeps_its_point():
    """CS-LSTM's mixtures predict their most probable component's mean: a spread scale must not move it."""
    g = _mixture()
    mode = GaussianMixture(g.weights, g.components, point="mode")
    s = torch.rand(4, 5) + 1.0
    big = mode.scaled(s)
    torch.testing.assert_close(big.mean, mode.mean)
    torch.testing.assert_close(big.cov, s[..., None, None] ** 2 * mode.cov)
    torch.testing.assert_close(big.weights, mode.weights)
    p = mode.mean
    torch.testing.assert_close(big.mixture_mean, p + s[..., None] * (mode.mixture_mean - p))
    y = torch.randn(4, 5, 2) * 3
    torch.testing.assert_close(big.nll(y), mode.nll(p + (y - p) / s[..., None]) + 2 * torch.log(s))


def _model(data, **kw):
    opts = GranpOptions(hidden=16, heads=2, eval_context_size=20, z_samples=2, **{"context": "paper", **kw})
    model = build_model("granp", opts, data.stats, data.protocol)
    model.setup_training(data.split("train"), seed=0)
    return model


def test_untrained_mixture_starts_from_uniform_weights_and_parted_lateral_modes(tiny_prepared):
    torch.manual_seed(0)
    data = PreparedData(tiny_prepared)
    model = _model(data, modes=3).eval()
    batch = data.split("test")[np.arange(6)]
    pred = model.predict(batch)
    assert isinstance(pred, GaussianMixture) and pred.weights.shape == (6, 3)
    assert pred.components.mean.shape == (6, 3, 25, 2) and pred.mean.shape == (6, 25, 2)
    torch.testing.assert_close(pred.weights, torch.full((6, 3), 1 / 3))
    base = cv_extrapolation(batch["hist"], 25, 0.2)
    torch.testing.assert_close(pred.mean, base)  # symmetric starts: the mixture's mean is constant velocity
    unit = model.decoding.unit
    lateral = (pred.components.mean[..., 0] - base[:, None, :, 0]) / unit[..., 0]
    torch.testing.assert_close(lateral, MODE_SPACING * torch.tensor([-1.0, 0.0, 1.0])[None, :, None].expand(6, 3, 25))
    torch.testing.assert_close(pred.components.mean[..., 1], base[:, None, :, 1].expand(6, 3, 25))
    assert torch.isfinite(pred.nll(batch["fut"])).all()


@pytest.mark.slow
def test_mixture_granp_learns_and_reads_no_manoeuvre_label(tiny_prepared):
    torch.manual_seed(0)
    data = PreparedData(tiny_prepared)
    model = _model(data, modes=3)
    train = data.split("train")
    losses = elbo_steps(model, train[np.arange(16)], train[np.arange(16, 112)], 40)
    assert np.mean(losses[-5:]) < np.mean(losses[:5]) - 5.0
    model.eval()
    test = data.split("test")[np.arange(20)]
    pred = model.predict(test)
    torch.testing.assert_close(pred.weights.sum(-1), torch.ones(20))
    assert not torch.allclose(pred.weights, torch.full_like(pred.weights, 1 / 3))  # the weights read the inputs
    changed = {**test, "lat_label": (test["lat_label"] + 1) % 3, "lon_label": 1 - test["lon_label"]}
    unlabelled = {k: v for k, v in test.items() if k not in ("lat_label", "lon_label")}
    for other in (model.predict(changed), model.predict(unlabelled)):
        torch.testing.assert_close(other.mean, pred.mean)
        torch.testing.assert_close(other.nll(test["fut"]), pred.nll(test["fut"]))
    # The state dict round trip rebuilds the same mixture.
    twin = _model(data, modes=3).eval()
    twin.load_state_dict(model.state_dict())
    torch.testing.assert_close(twin.predict(test).nll(test["fut"]), pred.nll(test["fut"]))


def test_a_checkpoint_without_modes_loads_as_one_gaussian():
    from granp.models.registry import saved_options

    assert saved_options("granp", {"hidden": 64})["modes"] == 1
    with pytest.raises(Exception, match="modes"):
        GranpOptions(modes=0)


def test_online_calibration_scales_a_mixture_about_its_mean():
    """Evidence from the moment-matched Gaussian; a mixture twice too narrow is widened by about 2."""
    torch.manual_seed(0)
    n, t = 400, 5
    g = _mixture(b=n, k=2, t=t, seed=3)
    narrow = g.scaled(torch.full((n, t), 0.5))
    truth = g.sample(1, torch.Generator().manual_seed(4))[0]  # the truths follow the wide mixture
    keys = np.stack([np.ones(n), np.ones(n), np.arange(n) * 10], -1).astype(np.int64)  # one recording, steps apart
    ev = OnlineEvidence(keys)
    batch = {"fut": truth, "recording": torch.ones(n, dtype=torch.long), "vehicle": torch.arange(n),
             "lat_label": torch.zeros(n, dtype=torch.long), "lon_label": torch.arange(n) % 2,
             "index": torch.arange(n)}  # fmt: skip
    ev.add(narrow, batch)
    calibrated, fut, fields = ev.calibrated(OnlineCalibration(window_s=1e6, prior_weight=1.0))
    # Every field the metrics group samples by comes back (the braking group reads lon_label).
    assert all(torch.equal(fields[k], batch[k]) for k in batch)
    assert isinstance(calibrated, GaussianMixture)
    late = slice(n // 2, n)  # with the evidence of the first half gathered
    ratio = (calibrated.cov[late, :, 0, 0] / narrow.cov[late, :, 0, 0]).sqrt()
    assert 1.6 < ratio.median().item() < 2.4
    torch.testing.assert_close(calibrated.mean, narrow.mean)
    assert calibrated.nll(fut)[late].mean() < narrow.nll(fut)[late].mean()


@pytest.mark.slow
def test_the_predictor_gives_a_mixtures_modes_and_its_moment_matched_gaussian(tiny_prepared, tmp_path):
    from conftest import TINY_MODEL_OPTIONS
    from granp.evaluation.evaluate import evaluate
    from granp.serving.predictor import Predictor
    from granp.training.config import TrainConfig
    from granp.training.train import train

    options = {**TINY_MODEL_OPTIONS["granp"], "modes": 3, "context": "paper", "eval_context_size": 16}
    cfg = TrainConfig(model="granp", options=options, max_steps=1, batch_size=32)
    ckpt = train(tiny_prepared, tmp_path / "run", cfg, progress=False)
    predictor = Predictor.load(ckpt, device="cpu")
    highd = tiny_prepared.parent / "highd"
    frame = 300
    out = predictor.predict_recording(highd, frame=frame, recording_id=1)
    one = next(iter(out.values()))
    assert one["weights"].shape == (3,) and abs(one["weights"].sum() - 1) < 1e-5
    assert one["modes_mean_xy"].shape == (3, 25, 2) and one["modes_cov_xy"].shape == (3, 25, 2, 2)
    w = one["weights"][:, None, None]
    np.testing.assert_allclose(one["mean_xy"], (w * one["modes_mean_xy"]).sum(0), atol=1e-4)
    d = one["modes_mean_xy"] - one["mean_xy"]
    cov = (w[..., None] * (one["modes_cov_xy"] + d[..., :, None] * d[..., None, :])).sum(0)
    np.testing.assert_allclose(one["cov_xy"], cov, rtol=1e-4, atol=1e-4)
    # evaluate's default calibrates a mixture online too: the means stay, the spreads change.
    auto, own = (evaluate("granp", tiny_prepared, "val", ckpt, calibrate=c) for c in ("auto", "none"))
    assert (auto["calibration"]["method"], own["calibration"]["method"]) == ("online", "none")
    assert auto["rmse_m"] == own["rmse_m"] and auto["nll_nats_m"] != own["nll_nats_m"]
