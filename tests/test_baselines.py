import math

import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal

from conftest import TINY_MODEL_OPTIONS as TINY
from granp.core.distributions import BivariateGaussian, GaussianMixture
from granp.core.errors import GranpError
from granp.data.ego import EgoSet
from granp.data.prepared import PreparedData
from granp.evaluation.evaluate import evaluate
from granp.layers.social_pooling import CELL_LENGTH_M, lane_grid_index, social_tensor
from granp.models.registry import build_model, model_class
from granp.training.checkpoints import load_checkpoint
from granp.training.config import TrainConfig
from granp.training.train import train

BASELINES = ["slstm", "slstm-ar", "cslstm", "nlslstm", "sgan"]


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def data(tiny_prepared):
    return PreparedData(tiny_prepared)


def _model(name, data, **kw):
    model = build_model(name, model_class(name).Options(**{**TINY[name], **kw}), data.stats, data.protocol)
    model.setup_training(data.split("train"), seed=0)
    return model


def _mixture(b=3, k=4, t=5, seed=0, per_step=False):
    g = torch.Generator().manual_seed(seed)
    w = torch.rand((b, k, t) if per_step else (b, k), generator=g).softmax(1)
    mean = torch.randn(b, k, t, 2, generator=g) * 3
    sigma = torch.rand(b, k, t, 2, generator=g) + 0.2
    rho = torch.rand(b, k, t, generator=g) * 1.6 - 0.8
    return GaussianMixture(w, BivariateGaussian(mean, sigma, rho))


@pytest.mark.parametrize("per_step", [False, True])
def test_mixture_nll_and_mean_match_an_independent_computation(per_step):
    gm = _mixture(per_step=per_step)
    y = torch.randn(3, 5, 2, generator=torch.Generator().manual_seed(1)) * 3
    nll = gm.nll(y).numpy()
    w = gm.weights if per_step else gm.weights[..., None].expand(3, 4, 5)
    c = gm.components
    for b in range(3):
        for t in range(5):
            p = 0.0
            for k in range(4):
                sx, sy = c.sigma[b, k, t].tolist()
                r = c.rho[b, k, t].item()
                cov = [[sx**2, r * sx * sy], [r * sx * sy, sy**2]]
                p += w[b, k, t].item() * multivariate_normal(c.mean[b, k, t].numpy(), cov).pdf(y[b, t].numpy())
            assert nll[b, t] == pytest.approx(-math.log(p), abs=1e-4)
            best = int(w[b, :, t].argmax())
            torch.testing.assert_close(gm.mean[b, t], c.mean[b, best, t])


def test_mixture_inside_covers_95_percent_of_its_own_samples():
    gm = _mixture(b=4, k=3, t=6, seed=2)
    draws = gm.sample(600, torch.Generator().manual_seed(7))  # independent of the HDR's own draws
    assert draws.shape == (600, 4, 6, 2)
    inside = torch.stack([gm.inside(x) for x in draws]).float()
    assert inside.mean().item() == pytest.approx(0.95, abs=0.015)
    # Deterministic: the threshold uses its own seeded draws.
    torch.testing.assert_close(gm.log_density_threshold(), gm.log_density_threshold())


def test_mixture_sampling_moments():
    gm = _mixture(b=2, k=2, t=1, seed=3)
    x = gm.sample(40000, torch.Generator().manual_seed(0))[:, :, 0]  # [n, B, 2]
    w, c = gm.weights, gm.components
    mean = (w[..., None] * c.mean[:, :, 0]).sum(1)
    torch.testing.assert_close(x.mean(0), mean, atol=0.08, rtol=0)


def test_lane_grid_cells():
    lane = 3.75
    rel = torch.tensor([[0.0, 0.0], [-lane, 0.0], [lane, 0.0], [0.0, 5.9 * CELL_LENGTH_M], [lane, -5.9 * CELL_LENGTH_M],
                        [0.0, 30.0], [2 * lane, 0.0], [-0.4 * lane, 1.2 * CELL_LENGTH_M]])  # fmt: skip
    idx, inside = lane_grid_index(rel)
    # lon cell * 3 + lane (0 left, 1 own, 2 right); 6 is the target's row.
    assert idx[:5].tolist() == [19, 18, 20, 37, 2]
    assert inside.tolist() == [True] * 5 + [False, False, True]  # 30 m is beyond 90 ft; two lanes away is out
    assert idx[7].item() == 7 * 3 + 1
    grid = social_tensor(torch.ones(1, 2, 4), rel[None, [1, 3]], torch.tensor([[True, True]]))
    assert grid.shape == (1, 4, 13, 3)
    assert grid[0, 0, 6, 0] == 1 and grid[0, 0, 12, 1] == 1 and grid.sum() == 8


@pytest.mark.parametrize("name", BASELINES)
def test_predict_shapes(name, data):
    torch.manual_seed(0)
    model = _model(name, data).eval()
    batch = data.split("test")[np.arange(6)]
    pred = model.predict(batch)
    assert pred.mean.shape == (6, 25, 2)
    nll, inside = pred.nll(batch["fut"]), pred.inside(batch["fut"])
    assert nll.shape == (6, 25) and torch.isfinite(nll).all()
    assert inside.shape == (6, 25) and inside.dtype == torch.bool
    # A pure function of the batch (S-GAN: seeded noise).
    torch.testing.assert_close(model.predict(batch).mean, pred.mean)


@pytest.mark.slow
@pytest.mark.parametrize("name", BASELINES)
def test_loss_decreases_on_a_tiny_batch(name, data):
    torch.manual_seed(0)
    # S-GAN's watched term is its variety loss, which starts at constant velocity's error with
    # cv_residual: its original decoding shows the learning.
    model = _model(name, data, **({"decoding": "displacement"} if name == "sgan" else {})).train()
    batch = data.split("train")[np.arange(32)]
    # S-GAN: its generator's steps alone (the adversarial game is test_sgan's)
    opt = torch.optim.Adam(model.generator_parameters() if model.adversarial else model.parameters(), lr=3e-3)
    watch = "variety_m2" if model.adversarial else "loss"
    values = []
    for _ in range(30):
        out = model.generator_loss(batch) if model.adversarial else model.training_loss(batch, epoch=0)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        values.append(out[watch].item())
        assert math.isfinite(values[-1])
    assert np.mean(values[-5:]) < np.mean(values[:5]) - 0.1 * abs(np.mean(values[:5]))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cslstm", "nlslstm"])
def test_mse_pretraining_then_nll(name, data):
    model = _model(name, data, pretrain_epochs=2)
    batch = data.split("train")[np.arange(16)]
    first, later = model.training_loss(batch, epoch=1), model.training_loss(batch, epoch=2)
    torch.testing.assert_close(first["loss"].detach(), first["mse_m2"])
    torch.testing.assert_close(later["loss"].detach(), later["nll_nats"] + later["maneuver_ce"])


@pytest.mark.slow
@pytest.mark.parametrize("name", ["slstm", "cslstm", "nlslstm", "pip", "sgan"])
def test_inputs_option_chooses_what_the_encoder_reads(name, data):
    """`kinematics` reads the history's speed and acceleration; the original's inputs do not."""
    split = data.split("test")
    batch = (EgoSet(split) if name == "pip" else split)[np.arange(8)]
    with_kin = {**batch, "hist": batch["hist"].clone(), "nbr_hist": batch["nbr_hist"].clone()}
    with_kin["hist"][..., 2:] += 3.0
    with_kin["nbr_hist"][..., 2:] += 3.0
    original = "displacements" if name == "sgan" else "positions"
    for inputs, n_in in ((original, 2), ("kinematics", 4)):
        torch.manual_seed(0)
        model = _model(name, data, inputs=inputs).eval()
        if name == "sgan":
            assert model.encoder_inputs(batch["hist"]).shape == (8, 15, n_in)
        else:
            assert model.history_inputs(batch["hist"]).shape == (8, 16, n_in)
        moved = (model.predict(with_kin).mean - model.predict(batch).mean).abs().max().item()
        assert (moved > 1e-4) == (inputs == "kinematics"), (inputs, moved)
    with pytest.raises(GranpError, match=f"option inputs: 'speed' is not one of {original}, kinematics"):
        model_class(name).Options(inputs="speed")


def test_cslstm_prediction_ignores_manoeuvre_labels(data):
    model = _model("cslstm", data).eval()
    batch = data.split("test")[np.arange(20)]
    pred = model.predict(batch)
    changed = {**batch, "lat_label": (batch["lat_label"] + 1) % 3, "lon_label": 1 - batch["lon_label"]}
    unlabelled = {k: v for k, v in batch.items() if k not in ("lat_label", "lon_label")}
    for other in (model.predict(changed), model.predict(unlabelled)):
        torch.testing.assert_close(other.mean, pred.mean)
        torch.testing.assert_close(other.nll(batch["fut"]), pred.nll(batch["fut"]))
        assert torch.equal(other.inside(batch["fut"]), pred.inside(batch["fut"]))
    assert pred.weights.shape == (20, 6)
    torch.testing.assert_close(pred.weights.sum(-1), torch.ones(20))


@pytest.fixture(scope="module")
def trained(tiny_prepared, tmp_path_factory):
    """One epoch of each baseline through the harness's `train`."""
    root = tmp_path_factory.mktemp("baselines")
    out = {}
    for name in BASELINES:
        cfg = TrainConfig(model=name, batch_size=64, max_epochs=1, options=TINY[name])
        out[name] = train(tiny_prepared, root / name, cfg, progress=False)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", BASELINES)
def test_save_and_load(name, trained, data):
    best = trained[name]
    assert best.name == "best.ckpt" and best.exists()
    module = load_checkpoint(best, name)
    batch = data.split("test")[np.arange(12)]
    pred = module.model.predict(batch)
    # One epoch: the best and the last checkpoint hold the same weights, loaded into fresh modules.
    again = load_checkpoint(best.parent / "last.ckpt", name).model.predict(batch)
    torch.testing.assert_close(again.mean, pred.mean)
    torch.testing.assert_close(again.nll(batch["fut"]), pred.nll(batch["fut"]))
    # The weights came from the file: an untrained model of the same options predicts otherwise.
    torch.manual_seed(123)
    fresh = build_model(name, type(module.model.options)(**TINY[name]), data.stats, data.protocol).eval()
    assert not torch.allclose(fresh.predict(batch).mean, pred.mean)
    fresh.load_state_dict(module.model.state_dict())
    torch.testing.assert_close(fresh.predict(batch).mean, pred.mean)


@pytest.mark.slow
def test_evaluate_baselines(trained, tiny_prepared):
    for name in ("cslstm", "sgan"):
        r = evaluate(name, tiny_prepared, "test", trained[name], seed=0)
        assert len(r["rmse_m"]) == 5 and all(math.isfinite(x) for x in r["nll_nats_m"])
        assert all(0 <= c <= 1 for c in r["coverage95"])
        # The default calibrates a likelihood online, a mixture's too; S-GAN's fitted Gaussian is none.
        assert r["calibration"]["method"] == ("none" if name == "sgan" else "online")
        if name == "sgan":
            assert r["sgan_samples_k"] == TINY["sgan"]["eval_samples"]
            assert r["rmse_mean_of_k_m"] == pytest.approx(r["rmse_m"], abs=2e-4)
            assert r["nll_fitted_gaussian_nats_m"] == pytest.approx(r["nll_nats_m"], abs=2e-4)
            assert all(m <= a + 1e-6 for m, a in zip(r["min_of_k_rmse_m"], r["rmse_mean_of_k_m"]))
            assert r["min_of_k_ade_m"] > 0 and r["min_of_k_fde_m"] > 0
            assert r["inference_ms_per_1000_k_samples"] > 0 and r["inference_ms_per_1000_one_sample"] > 0
            assert "fitted" in r["note"]


@pytest.mark.slow
def test_report_and_plots_serve_a_baseline_run_or_refuse_in_one_line(trained, tiny_prepared, tmp_path, capsys):
    import shutil

    from granp.cli import main

    run = tmp_path / "run"
    shutil.copytree(trained["slstm"].parents[1], run)
    ckpt, data = run / "checkpoints" / "best.ckpt", str(tiny_prepared)
    assert main(["plot", "attention", "--ckpt", str(ckpt), "--data", data, "--out", str(tmp_path / "fig")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{ckpt}: a slstm checkpoint; this command needs a model with attention" in err[0]
    assert (
        main(
            [
                "evaluate",
                "--model",
                "slstm",
                "--ckpt",
                str(ckpt),
                "--data",
                data,
                "--json",
                str(run / "eval_slstm.json"),
            ]
        )
        == 0
    )
    assert main(["report", "--run", str(run)]) == 0
    md = (run / "report.md").read_text()
    assert "SLSTM has no graph attention to draw." in md and "uncertainty_lane-change" in md
