import numpy as np
import pytest
import torch

from conftest import elbo_steps
from granp.core.distributions import BivariateGaussian
from granp.data.prepared import PreparedData
from granp.layers.conv_mlp import ConvMLP
from granp.layers.gat import NO_EDGE, GATLayer, edge_bias
from granp.models.cv import CVOptions, cv_extrapolation, residual_cov
from granp.models.granp_options import GranpOptions
from granp.models.registry import build_model


def test_edge_bias_is_the_log_weight_of_an_edge_and_no_edge_elsewhere():
    adj = torch.tensor([[1.0, 0.5, 0.0], [1e-3, 0.0, 2.0]])
    expected = torch.tensor([[0.0, np.log(0.5), NO_EDGE], [np.log(1e-3), NO_EDGE, np.log(2.0)]], dtype=torch.float32)
    torch.testing.assert_close(edge_bias(adj), expected)
    assert (edge_bias(adj)[adj == 0] == NO_EDGE).all()  # exactly: exp of it beside a real edge is exactly 0


def test_gat_attention_respects_adjacency():
    torch.manual_seed(0)
    layer = GATLayer(4, 8, heads=3)
    h = torch.randn(2, 4, 4)
    adj = torch.tensor([[1.0, 0.5, 0.0, 0.2], [0.5, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.2, 0.0, 0.0, 1.0]])
    out, alpha = layer(h, adj.expand(2, 4, 4))
    assert out.shape == (2, 4, 8) and alpha.shape == (2, 3, 4, 4)
    # Rows of present nodes sum to one over their edges; no weight where A = 0; absent node 2 gets nothing.
    torch.testing.assert_close(alpha[:, :, [0, 1, 3]].sum(-1), torch.ones(2, 3, 3))
    assert (alpha[..., adj == 0] == 0).all()
    assert (out[:, 2] == 0).all()
    # The RBF weight scales the attention: with equal logits alpha is proportional to A.
    # The output is the textbook formula: mean over heads of sum_j alpha_ij W^k h_j.
    wh = torch.einsum("kdf,gjf->gkjd", layer.weight, h)
    ref = torch.einsum("gkij,gkjd->gid", alpha, wh) / 3
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-6)
    first, alpha0 = layer(h, adj.expand(2, 4, 4), first_only=True)
    torch.testing.assert_close(first[:, 0], out[:, 0])
    torch.testing.assert_close(alpha0[:, :, 0], alpha[:, :, 0])
    with torch.no_grad():
        layer.a_src.zero_()
        layer.a_dst.zero_()
    _, alpha = layer(h, adj.expand(2, 4, 4))
    torch.testing.assert_close(alpha[0, 0, 0], adj[0] / adj[0].sum())


def test_conv_mlp_shape():
    assert ConvMLP(66, 64)(torch.randn(5, 25, 66)).shape == (5, 25, 64)


def test_cv_is_exact_for_constant_velocity():
    hist = torch.zeros(3, 16, 4)
    hist[..., 1] = torch.arange(-15, 1) * 0.2 * 30.0  # 30 m/s
    hist[..., 0] = torch.arange(-15, 1) * 0.2 * 0.5
    pred = cv_extrapolation(hist, 25, 0.2)
    torch.testing.assert_close(pred[:, -1], torch.tensor([[2.5, 150.0]] * 3))


def _model(data, **kw):
    model = build_model(
        "granp",
        GranpOptions(hidden=16, heads=2, eval_context_size=20, **{"context": "paper", **kw}),
        data.stats,
        data.protocol,
    )
    model.setup_training(data.split("train"), seed=0)
    return model


@pytest.mark.parametrize("decoding", ["cv_residual", "absolute", "absolute_per_step", "displacement"])
def test_granp_shapes_and_untrained_prediction(tiny_prepared, decoding):
    torch.manual_seed(0)
    data = PreparedData(tiny_prepared)
    model = _model(data, decoding=decoding, modes=1).eval()  # the mixture's start: test_mixture_decoder.py
    batch = data.split("test")[np.arange(6)]
    pred = model.predict(batch)
    assert pred.mean.shape == (6, 25, 2) and pred.sigma.shape == (6, 25, 2) and pred.rho.shape == (6, 25)
    assert (pred.sigma > 0).all() and (pred.rho.abs() < 1).all()
    # The decoder's last layer starts at zero: an untrained model predicts its base.
    d = model.decoding
    base = {"cv_residual": cv_extrapolation(batch["hist"], 25, 0.2), "absolute": d.fut_mean.expand(6, 25, 2),
            "absolute_per_step": d.per_step_mean.expand(6, 25, 2),
            "displacement": batch["hist"][:, -1:, :2] + torch.cumsum(d.step_mean.expand(6, 25, 2), 1)}[decoding]  # fmt: skip
    torch.testing.assert_close(pred.mean, base)
    samples = model.predict_samples(batch, 3, torch.Generator().manual_seed(0))
    assert len(samples) == 3 and samples[0].mean.shape == (6, 25, 2)


def test_old_cv_prior_configs_read_as_decoding():
    from granp.core.errors import GranpError
    from granp.models.registry import model_options

    assert model_options("granp", {"cv_prior": True}).decoding == "cv_residual"
    assert model_options("granp", {"cv_prior": False}).decoding == "absolute"
    with pytest.raises(GranpError, match="model 'granp': option 'cv_prior' is the old name of 'decoding'"):
        model_options("granp", {"cv_prior": True, "decoding": "absolute"})
    with pytest.raises(GranpError, match="model 'granp': option decoding: 'cv' is not one of"):
        model_options("granp", {"decoding": "cv"})


@pytest.mark.parametrize("decoding", ["cv_residual", "absolute"])
def test_checkpoints_from_before_decoding_load_and_predict_the_same(tiny_prepared, decoding):
    """The state dict as GRANP kept it with cv_prior (fut_mean, fut_std, residual_scale on the model)."""
    torch.manual_seed(0)
    data = PreparedData(tiny_prepared)
    model = _model(data, decoding=decoding, modes=1).eval()  # checkpoints that old had one Gaussian
    for p in model.decoder.parameters():
        torch.nn.init.normal_(p, std=0.3)  # a zero last layer would hide the decoding's scale
    state = model.state_dict()
    old = {k: v for k, v in state.items() if not k.startswith("decoding.")}
    old.update(
        fut_mean=state["decoding.fut_mean"],
        fut_std=state["decoding.fut_std"],
        residual_scale=state["decoding.cv_scale"],
    )
    torch.manual_seed(1)
    fresh = _model(data, decoding=decoding, modes=1).eval()
    fresh.load_state_dict(old)
    batch = data.split("test")[np.arange(6)]
    a, b = model.predict(batch), fresh.predict(batch)
    torch.testing.assert_close(b.mean, a.mean)
    torch.testing.assert_close(b.sigma, a.sigma)


def test_loss_decreases_on_a_tiny_batch(tiny_prepared):
    torch.manual_seed(0)
    data = PreparedData(tiny_prepared)
    train = data.split("train")
    model = _model(data)
    losses = elbo_steps(model, train[np.arange(16)], train[np.arange(16, 48)], 60)
    assert np.mean(losses[-5:]) < np.mean(losses[:5]) - 5.0


def test_cv_fit_spread(tiny_prepared):
    data = PreparedData(tiny_prepared)
    cv = build_model("cv", CVOptions(), data.stats, data.protocol)
    assert not cv.needs_training and torch.equal(cv.cov, torch.eye(2).repeat(25, 1, 1))
    cv.setup_training(data.split("train"), seed=0)
    assert cv.cov.shape == (25, 2, 2)
    torch.testing.assert_close(cv.cov, residual_cov(data.split("train"), seed=0))
    var = cv.cov.diagonal(dim1=-2, dim2=-1)
    assert (var[1:] >= var[:-1] - 1e-6).all()  # spread grows with the horizon


def test_cv_is_evaluated_with_the_spread_of_the_evaluated_sets_training_split(tiny_prepared):
    from granp.core.errors import GranpError
    from granp.evaluation.evaluate import evaluate
    from granp.metrics.trajectory import TrajectoryMetrics
    from granp.training.config import TrainConfig

    data = PreparedData(tiny_prepared)
    result = evaluate("cv", tiny_prepared, "test", calibrate="none")
    test = data.split("test")
    batch = test.batch(np.arange(len(test)))
    cov = residual_cov(data.split("train"), seed=0)
    mean = cv_extrapolation(batch["hist"], 25, 0.2)
    metrics = TrajectoryMetrics(data.protocol.rate_hz)
    metrics.update(BivariateGaussian.from_cov(mean, cov.expand(len(mean), -1, -1, -1)), batch["fut"], batch)
    np.testing.assert_allclose(result["nll_nats_m"], metrics.compute()["nll_nats_m"], rtol=1e-5)
    assert "checkpoint" not in result and result["note"].startswith("constant velocity")
    with pytest.raises(GranpError, match="option 'model': 'cv' is not trained"):
        TrainConfig(model="cv")


def test_paper_context_batch_of_one_vehicle_is_skipped_not_a_crash(tiny_prepared):
    data = PreparedData(tiny_prepared)
    train = data.split("train")
    model = build_model(
        "granp", GranpOptions(hidden=8, heads=2, context="paper", context_size=4), data.stats, data.protocol
    )
    one_vehicle = np.flatnonzero(train.batch(np.arange(len(train)))["vehicle"].numpy() == int(train[0]["vehicle"]))[:10]
    assert len(one_vehicle) == 10
    assert model.training_loss(train.batch(one_vehicle), epoch=0) is None
    spread = np.linspace(0, len(train) - 1, 40).astype(int)  # many vehicles: context pairs survive
    out = model.training_loss(train.batch(spread), epoch=0)
    assert torch.isfinite(out["loss"])
