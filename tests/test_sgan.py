"""S-GAN trained as the original: alternating discriminator and generator steps with their own
optimisers, the generator's gradient clipped, best checkpoint by validation ADE."""

from dataclasses import replace

import numpy as np
import pytest
import torch
from lightning.pytorch.callbacks import Callback

from conftest import TINY_MODEL_OPTIONS
from granp.data.prepared import PreparedData
from granp.models.sgan import SGAN, SGANOptions
from granp.training import train as train_module
from granp.training.checkpoints import read_checkpoint
from granp.training.config import TrainConfig

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def data(tiny_prepared):
    return PreparedData(tiny_prepared)


def _model(data, fit=True, **kw):
    torch.manual_seed(0)
    m = SGAN(SGANOptions(**{**TINY_MODEL_OPTIONS["sgan"], **kw}), data.stats, data.protocol)
    if fit:
        m.setup_training(data.split("train"), seed=0)
    return m


def test_schedule_alternates_d_steps_then_g_steps(data):
    assert [_model(data, fit=False).step_kind(s) for s in range(7)] == list("ddgddgd")
    assert [_model(data, fit=False, d_steps=1, g_steps=2).step_kind(s) for s in range(6)] == list("dggdgg")


def test_each_loss_reaches_its_own_network(data):
    m = _model(data)
    batch = data.split("train")[np.arange(16)]
    d_params, g_params = list(m.discriminator.parameters()), m.generator_parameters()
    assert len(d_params) + len(g_params) == len(list(m.parameters()))
    m.zero_grad()
    m.discriminator_loss(batch)["loss"].backward()
    assert all(p.grad is None for p in g_params)  # the fake future is drawn without the generator's graph
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in d_params)
    m.zero_grad()
    out = m.generator_loss(batch)
    out["loss"].backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in g_params)
    # The variety loss is the best of k per target, summed over targets: more futures, no larger.
    variety = {}
    for k in (1, 12):
        m.options = replace(m.options, best_k=k)
        torch.manual_seed(1)
        variety[k] = m.generator_loss(batch)["variety_m2"]
    assert variety[12] < variety[1]


class StepLog(Callback):
    """Which optimiser stepped at each step, and the generator's gradient norm when it did."""

    def __init__(self):
        self.kinds, self.g_norms = [], []

    def on_before_optimizer_step(self, trainer, pl_module, optimizer):
        g_ids = {id(p) for p in pl_module.model.generator_parameters()}
        params = [p for group in optimizer.param_groups for p in group["params"]]
        kind = "g" if id(params[0]) in g_ids else "d"
        self.kinds.append(kind)
        if kind == "g":
            grads = [p.grad for p in params if p.grad is not None]
            self.g_norms.append(
                torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads])).item()
            )


@pytest.mark.slow
def test_training_alternates_clips_the_generator_and_keeps_the_best_validation_ade(
    tiny_prepared, tmp_path, monkeypatch
):
    log = StepLog()
    make = train_module.make_trainer
    monkeypatch.setattr(
        train_module, "make_trainer", lambda cfg, **kw: make(cfg, **{**kw, "callbacks": [*kw["callbacks"], log]})
    )
    clip = 0.05  # far below the tiny generator's gradient norm, so clipping shows
    cfg = TrainConfig(model="sgan", batch_size=32, max_epochs=None, max_steps=9, grad_clip=clip, val_every_n_samples=96,
                      options=TINY_MODEL_OPTIONS["sgan"])  # fmt: skip
    best = train_module.train(tiny_prepared, tmp_path / "run", cfg, progress=False)
    assert log.kinds == list("ddgddgddg")
    assert len(log.g_norms) == 3 and max(log.g_norms) <= clip * (1 + 1e-4)
    ckpt = read_checkpoint(best)
    assert [len(s["state"]) > 0 for s in ckpt["optimizer_states"]] == [True, True]  # generator's, discriminator's
    monitor = next(v for k, v in ckpt["callbacks"].items() if k.startswith("ModelCheckpoint"))
    assert monitor["monitor"] == "val_ade_m" and np.isfinite(float(monitor["best_model_score"]))


@pytest.mark.slow
def test_an_interrupted_run_resumes_exactly(tiny_prepared, tmp_path, monkeypatch):
    """Both optimisers' states and the D/G turn (from the step count) come back from last.ckpt."""

    class Interrupt(Callback):
        def on_train_batch_end(self, trainer, *_):
            if trainer.global_step == 6:
                raise RuntimeError("interrupted")

    cfg = TrainConfig(model="sgan", batch_size=32, max_epochs=None, max_steps=10, val_every_n_samples=96,
                      checkpoint_every_n_steps=4, options=TINY_MODEL_OPTIONS["sgan"])  # fmt: skip
    train_module.train(tiny_prepared, tmp_path / "full", cfg, progress=False)
    make = train_module.make_trainer
    monkeypatch.setattr(
        train_module, "make_trainer", lambda c, **kw: make(c, **{**kw, "callbacks": [*kw["callbacks"], Interrupt()]})
    )
    with pytest.raises(RuntimeError, match="interrupted"):
        train_module.train(tiny_prepared, tmp_path / "part", cfg, progress=False)
    monkeypatch.setattr(train_module, "make_trainer", make)
    assert read_checkpoint(tmp_path / "part" / "checkpoints" / "last.ckpt")["global_step"] == 4
    train_module.train(tiny_prepared, tmp_path / "part", cfg, resume=True, progress=False)
    a, b = (read_checkpoint(tmp_path / run / "checkpoints" / "last.ckpt") for run in ("full", "part"))
    assert a["global_step"] == b["global_step"] == 10
    for key, value in a["state_dict"].items():
        torch.testing.assert_close(b["state_dict"][key], value, rtol=0, atol=0, msg=key)
