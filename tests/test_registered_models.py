"""Every registered model: a finite loss, a prediction that never reads the target's future or
labels, and a checkpoint round trip. A model added to the registry without tiny options fails here."""

import math

import pytest
import torch

from conftest import TINY_MODEL_OPTIONS
from granp.data.prepared import PreparedData
from granp.models.registry import _models, build_model, model_class
from granp.training.checkpoints import load_checkpoint, read_checkpoint
from granp.training.config import TrainConfig
from granp.training.train import train

MODELS = sorted(_models())
TRAINED = [name for name in MODELS if model_class(name).needs_training]  # cv: fitted, not trained
HIDDEN = ("fut", "lat_label", "lon_label")  # what a prediction must not read (the target's own future and labels)

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def data(tiny_prepared):
    return PreparedData(tiny_prepared)


def _fresh(name, data, options=None):
    options = model_class(name).Options(**(options if options is not None else TINY_MODEL_OPTIONS[name]))
    return build_model(name, options, data.stats, data.protocol)


def _first(loader):
    return next(iter(loader))


def _test_batch(model, data, n=24):
    ds = model.prediction_set(data.split("test"))
    return _first(model.make_loader(ds, n, training=False))


def _same(a, b):
    torch.testing.assert_close(a.mean, b.mean)
    torch.testing.assert_close(a.nll(b.mean), b.nll(b.mean))


def test_every_model_has_tiny_options():
    assert set(TINY_MODEL_OPTIONS) == set(MODELS)


@pytest.mark.parametrize("name", TRAINED)
def test_training_loss_is_finite(name, data):
    torch.manual_seed(0)
    model = _fresh(name, data)
    model.setup_training(data.split("train"), seed=0)
    model.train()
    batch = _first(model.make_loader(data.split("train"), model.loader_batch_size(16), training=True, seed=0))
    # A GAN (granp.training.lit_gan) has one loss per network.
    for loss in (
        (model.discriminator_loss, model.generator_loss)
        if model.adversarial
        else (lambda b: model.training_loss(b, epoch=0),)
    ):
        model.zero_grad()
        out = loss(batch)
        assert out["loss"].dim() == 0 and math.isfinite(out["loss"].item())
        out["loss"].backward()
        grads = [p.grad for p in model.parameters() if p.grad is not None]
        assert grads and all(torch.isfinite(g).all() for g in grads)


@pytest.mark.parametrize("name", MODELS)
def test_prediction_never_reads_the_future_or_labels(name, data):
    torch.manual_seed(0)
    model = _fresh(name, data)
    model.setup_training(data.split("train"), seed=0)
    model.eval()
    batch = _test_batch(model, data)
    pred = model.predict(batch)
    assert pred.mean.shape == (len(batch["hist"]), 25, 2) and torch.isfinite(pred.mean).all()
    poisoned = {**batch, "fut": torch.full_like(batch["fut"], float("nan"))}
    poisoned["lat_label"] = torch.full_like(batch["lat_label"], 10**9)  # any use would fail or change the output
    poisoned["lon_label"] = torch.full_like(batch["lon_label"], -(10**9))
    removed = {k: v for k, v in batch.items() if k not in HIDDEN}
    for other in (model.predict(poisoned), model.predict(removed)):
        assert torch.isfinite(other.mean).all()
        _same(other, pred)


@pytest.mark.slow
@pytest.mark.parametrize("name", TRAINED)
def test_checkpoint_round_trip(name, data, tiny_prepared, tmp_path):
    cfg = TrainConfig(model=name, batch_size=32, max_epochs=1, max_steps=3, options=TINY_MODEL_OPTIONS[name])
    best = train(tiny_prepared, tmp_path / "run", cfg, progress=False)
    module = load_checkpoint(best, name)
    stored = read_checkpoint(best)["state_dict"]
    for key, value in module.state_dict().items():
        if torch.is_tensor(value):
            torch.testing.assert_close(value, stored[key], msg=key)
    net = module.model
    batch = _test_batch(net, data)
    pred = net.predict(batch)
    assert torch.isfinite(pred.mean).all()
    # A fresh model of the same options predicts otherwise until it is given the loaded state.
    torch.manual_seed(123)
    fresh = _fresh(name, data, net.options.__dict__)
    fresh.setup_training(data.split("train"), seed=1)  # GRANP needs a context set to predict at all
    fresh.eval()
    assert not torch.allclose(fresh.predict(batch).mean, pred.mean)
    fresh.load_state_dict(net.state_dict())
    _same(fresh.predict(batch), pred)
