"""The Lightning module outside `granp train`: trainer.test logs the metrics `granp evaluate` computes,
trainer.predict returns every test sample's prediction once."""

import lightning as L
import numpy as np
import pytest
import torch

from granp.data.datamodule import PreparedDataModule
from granp.evaluation.evaluate import evaluate
from granp.training.checkpoints import load_checkpoint


def _trainer():
    return L.Trainer(accelerator="cpu", devices=1, logger=False, enable_progress_bar=False, enable_model_summary=False,
                     use_distributed_sampler=False)  # fmt: skip


def _data(tiny_run, module):
    dm = PreparedDataModule(tiny_run["data"], batch_size=200)
    dm.setup()
    dm.model = module.model
    return dm


def test_trainer_test_logs_the_evaluate_metrics(tiny_run):
    ckpt = tiny_run["out"] / "checkpoints" / "best.ckpt"
    module = load_checkpoint(ckpt)
    logged = _trainer().test(module, _data(tiny_run, module), verbose=False)[0]
    single = evaluate("granp", tiny_run["data"], split="test", ckpt=ckpt, calibrate="none")
    assert logged["test_n_samples"] == single["n_samples"]
    for h in range(1, 6):
        assert logged[f"test_rmse_m_{h}s"] == pytest.approx(single["rmse_m"][h - 1], abs=1e-4)
        assert logged[f"test_nll_nats_m_{h}s"] == pytest.approx(single["nll_nats_m"][h - 1], abs=1e-4)
        # A mixture's 95 % region is estimated from seeded draws per batch: batched otherwise, the two
        # loops agree within its Monte Carlo error (about 0.015 per sample), not to the digit.
        assert logged[f"test_coverage95_{h}s"] == pytest.approx(single["coverage95"][h - 1], abs=0.01)
    assert logged["test_rmse_m"] == pytest.approx(sum(single["rmse_m"]) / 5, abs=1e-4)


def test_trainer_predict_returns_each_sample_once_with_the_models_prediction(tiny_run):
    module = load_checkpoint(tiny_run["out"] / "checkpoints" / "best.ckpt")
    dm = _data(tiny_run, module)
    out = _trainer().predict(module, dm)
    index = torch.cat([b["index"] for b in out])
    assert sorted(index.tolist()) == list(range(len(dm.splits["test"])))
    first = out[0]
    assert first["prediction"].mean.shape == (len(first["index"]), 25, 2)
    with torch.no_grad():
        direct = module.model.predict(dm.splits["test"].batch(first["index"].numpy()))
    torch.testing.assert_close(first["prediction"].mean, direct.mean)
    torch.testing.assert_close(first["prediction"].cov, direct.cov)


def test_a_step_another_process_skips_is_skipped_here_too(tiny_run):
    """Under DDP one process's empty batch (paper context: no usable context pair) must skip every
    process's step, or the others would wait for its gradients forever."""
    from types import SimpleNamespace

    from granp.data.prepared import PreparedData

    module = load_checkpoint(tiny_run["out"] / "checkpoints" / "best.ckpt")
    module.train()
    train = PreparedData(tiny_run["data"]).split("train")
    batch = train[np.sort(np.random.default_rng(0).choice(len(train), 64, replace=False))]  # many vehicles
    asked = []

    def any_process(decision, all=True):
        asked.append((decision, all))
        return True  # as if another process had nothing to learn from

    module._trainer = SimpleNamespace(strategy=SimpleNamespace(reduce_boolean_decision=any_process), current_epoch=0)
    assert module.training_step(batch, 0) is None
    assert asked == [(False, False)]  # this process had a loss, and asked whether any process skips
