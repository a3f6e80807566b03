import math

import numpy as np
import pytest
import torch
from scipy.stats import chi2, multivariate_normal

from granp.core.distributions import CHI2_2DOF_95, BivariateGaussian
from granp.metrics.trajectory import NATS_M_TO_FT, TrajectoryMetrics, horizon_steps


def _random_gaussian(shape, seed=0):
    g = torch.Generator().manual_seed(seed)
    mean = torch.randn(*shape, 2, generator=g, dtype=torch.float64)
    sigma = torch.rand(*shape, 2, generator=g, dtype=torch.float64) + 0.2
    rho = torch.rand(*shape, generator=g, dtype=torch.float64) * 1.6 - 0.8
    return BivariateGaussian(mean, sigma, rho)


def test_nll_matches_scipy():
    g = _random_gaussian((50,))
    y = torch.randn(50, 2, dtype=torch.float64)
    ours = g.nll(y).numpy()
    cov = g.cov.numpy()
    ref = [-multivariate_normal(g.mean[i].numpy(), cov[i]).logpdf(y[i].numpy()) for i in range(50)]
    np.testing.assert_allclose(ours, ref, rtol=1e-10)


def test_chi2_quantile_and_from_cov_round_trip():
    assert CHI2_2DOF_95 == pytest.approx(chi2.ppf(0.95, 2))
    g = _random_gaussian((10,))
    back = BivariateGaussian.from_cov(g.mean, g.cov)
    torch.testing.assert_close(back.sigma, g.sigma)
    torch.testing.assert_close(back.rho, g.rho)


def test_feet_conversion_equals_nll_of_the_same_gaussian_in_feet():
    g = _random_gaussian((20,))
    y = torch.randn(20, 2, dtype=torch.float64)
    ft = 1 / 0.3048
    g_ft = BivariateGaussian(g.mean * ft, g.sigma * ft, g.rho)
    np.testing.assert_allclose(g_ft.nll(y * ft).numpy(), g.nll(y).numpy() + NATS_M_TO_FT, rtol=1e-12)
    assert NATS_M_TO_FT == pytest.approx(2.3762, abs=1e-4)


def _batch(recording, vehicle, lat, lon=None):
    lon = [0] * len(lat) if lon is None else lon  # no braking unless given
    return {"recording": torch.tensor(recording), "vehicle": torch.tensor(vehicle), "lat_label": torch.tensor(lat),
            "lon_label": torch.tensor(lon)}  # fmt: skip


def test_rmse_nll_coverage_per_sample_and_per_agent():
    assert horizon_steps(5) == [4, 9, 14, 19, 24]
    # Three samples, unit Gaussians centred at zero; errors only along lon.
    err = torch.zeros(3, 25, 2, dtype=torch.float64)
    err[0, :, 1], err[1, :, 1], err[2, :, 1] = 1.0, 3.0, 0.0
    g = BivariateGaussian(
        torch.zeros(3, 25, 2, dtype=torch.float64),
        torch.ones(3, 25, 2, dtype=torch.float64),
        torch.zeros(3, 25, dtype=torch.float64),
    )
    m = TrajectoryMetrics()
    # Samples 0 and 1 are the same agent (recording 1, vehicle 7); sample 2 is another.
    m.update(g, err, _batch([1, 1, 1], [7, 7, 8], [0, 1, 0], [1, 0, 1]))
    out = m.compute()
    assert out["n_samples"] == 3
    assert out["rmse_m"] == pytest.approx([math.sqrt((1 + 9 + 0) / 3)] * 5, abs=1e-4)
    nll = [math.log(2 * math.pi) + 0.5 * e**2 for e in (1.0, 3.0, 0.0)]
    assert out["nll_nats_m"] == pytest.approx([sum(nll) / 3] * 5, abs=1e-4)
    assert out["nll_nats_ft"] == pytest.approx([sum(nll) / 3 + NATS_M_TO_FT] * 5, abs=1e-4)
    # Inside the 95 % ellipse: d^2 = 1, 9, 0 against 5.99.
    assert out["coverage95"] == pytest.approx([2 / 3] * 5, abs=1e-4)
    # Per agent: agent 7 has mean squared error 5, agent 8 has 0.
    assert out["agent"]["rmse_m"] == pytest.approx([math.sqrt(2.5)] * 5, abs=1e-4)
    assert out["agent"]["coverage95"] == pytest.approx([0.75] * 5, abs=1e-4)
    assert out["agent"]["n_agents"] == 2
    assert out["by_maneuver"]["lane_change"]["rmse_m"] == pytest.approx([3.0] * 5, abs=1e-4)
    assert out["by_maneuver"]["lane_keep"]["n_samples"] == 2
    # Braking (samples 0 and 2, lane keep both): errors 1 and 0.
    assert out["by_maneuver"]["braking"]["n_samples"] == 2
    assert out["by_maneuver"]["braking"]["rmse_m"] == pytest.approx([math.sqrt(0.5)] * 5, abs=1e-4)
    assert out["by_maneuver"]["braking"]["coverage95"] == pytest.approx([1.0] * 5, abs=1e-4)


def test_calibrated_gaussian_covers_95_percent():
    g = torch.Generator().manual_seed(1)
    n = 20000
    pred = BivariateGaussian(torch.zeros(n, 25, 2), torch.full((n, 25, 2), 0.5), torch.full((n, 25), 0.6))
    z = torch.randn(n, 25, 2, generator=g)
    L = torch.linalg.cholesky(pred.cov)
    y = (L @ z[..., None])[..., 0]
    m = TrajectoryMetrics()
    m.update(pred, y, _batch([1] * n, list(range(n)), [0] * n))
    cov = m.compute()["coverage95"]
    assert all(abs(c - 0.95) < 0.01 for c in cov)
