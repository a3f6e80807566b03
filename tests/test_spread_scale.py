"""The held-out spread scale (TrainConfig.spread_holdout, granp.training.spread_scale)."""

import json

import numpy as np
import pytest
import torch
from tests.conftest import TINY_MODEL_OPTIONS

from granp.core.distributions import stretched
from granp.core.errors import GranpError
from granp.data.prepared import PreparedData
from granp.evaluation.evaluate import evaluate
from granp.models.registry import build_model, model_options
from granp.training.checkpoints import load_checkpoint, strip_checkpoint
from granp.training.config import TrainConfig
from granp.training.spread_scale import COVERAGE, fit_spread_scale, split_holdout
from granp.training.train import train

pytestmark = pytest.mark.usefixtures("one_thread")


def _ids(split):
    fr = split.frames
    return fr["recording"][split.s["row"]], fr["vehicle"][split.s["row"]]


def test_the_holdout_is_the_last_vehicles_of_each_recording_and_a_subset_serves_the_same_batches(tiny_prepared):
    full = PreparedData(tiny_prepared).split("train")
    kept, held = split_holdout(full, 0.25)
    assert len(kept) + len(held) == len(full) and len(held) > 0
    (rk, vk), (rh, vh) = _ids(kept), _ids(held)
    for rec in np.unique(_ids(full)[0]):
        ids = np.unique(_ids(full)[1][_ids(full)[0] == rec])
        n = int(round(0.25 * len(ids)))
        assert set(vh[rh == rec]) == set(ids[-n:])  # a period of time: the last vehicles to appear
        assert not set(vk[rk == rec]) & set(vh[rh == rec])
    # A subset's sample is the full set's sample: neighbours (the CSR rebuilt) and all.
    where = np.flatnonzero(np.isin(np.arange(len(full)), np.flatnonzero(~np.isin(_ids(full)[1], vh))))
    pick = [0, 7, len(kept) - 1]
    a, b = kept.batch(np.array(pick)), full.batch(where[pick])
    for key in a:
        if key != "index":
            assert torch.equal(a[key], b[key]), key
    with pytest.raises(GranpError, match="option 'spread_holdout': .* holds out every training vehicle"):
        split_holdout(full.subset(_ids(full)[1] == _ids(full)[1][0], "train"), 0.5)


@pytest.mark.parametrize("model", ["cv", "granp"])  # one Gaussian per step; a mixture of three (sampled regions)
def test_the_fitted_factor_is_the_smallest_that_covers_095(tiny_prepared, model):
    data = PreparedData(tiny_prepared)
    options = {**TINY_MODEL_OPTIONS[model], **({"modes": 3} if model == "granp" else {})}
    net = build_model(model, model_options(model, options), data.stats, data.protocol)
    net.setup_training(data.split("train"), 0)
    net.register_buffer("spread_scale", torch.ones(data.protocol.fut_steps))
    net.eval()
    val = data.split("val")
    scale = fit_spread_scale(net, val)
    assert scale.shape == (25,) and not torch.allclose(scale, torch.ones(25))
    batch = val.batch(np.arange(len(val)))
    with torch.no_grad():
        pred = net.predict(batch)  # the buffer still ones: fit_spread_scale left the model unscaled
        # What evaluation measures (the stretched distribution's own 95 % region): 0.95 reached at the factor,
        # not reached just below it.
        at = stretched(pred, scale).inside(batch["fut"]).float().mean(0)
        below = stretched(pred, scale * 0.97).inside(batch["fut"]).float().mean(0)
    assert (at >= COVERAGE - 1e-6).all(), at
    assert (below < COVERAGE).float().mean() > 0.8, below


def test_a_run_with_spread_holdout_ships_its_scale_and_evaluates_with_it(tiny_prepared, tmp_path):
    cfg = TrainConfig(model="slstm", batch_size=32, options=TINY_MODEL_OPTIONS["slstm"], max_steps=3,
                      spread_holdout=0.2)  # fmt: skip
    best = train(tiny_prepared, tmp_path / "run", cfg, progress=False)
    used = json.loads((tmp_path / "run" / "run.json").read_text())["used"]
    n_train = len(PreparedData(tiny_prepared).split("train"))
    assert len(used["spread_scale"]) == 25 and 0 < used["holdout_samples"] < n_train / 3
    assert used["epochs"] == round(used["samples_seen"] / (n_train - used["holdout_samples"]), 3)
    shipped = strip_checkpoint(best, tmp_path / "shipped.ckpt")
    model = load_checkpoint(shipped).model
    assert torch.allclose(model.spread_scale, torch.tensor(used["spread_scale"]), atol=1e-4)
    # Evaluation is the scaled model's: its NLL differs from the same weights with the factors at one.
    scaled = evaluate("slstm", tiny_prepared, "val", ckpt=shipped, calibrate="none")
    ckpt = torch.load(shipped, weights_only=True)
    ckpt["state_dict"]["model.spread_scale"] = torch.ones(25)
    torch.save(ckpt, tmp_path / "ones.ckpt")
    ones = evaluate("slstm", tiny_prepared, "val", ckpt=tmp_path / "ones.ckpt", calibrate="none")
    assert scaled["rmse_m"] == ones["rmse_m"] and scaled["nll_nats_m"] != ones["nll_nats_m"]
    # Fine-tuning from it starts from its weights, with a scale of its own to fit (none here).
    tuned = TrainConfig(
        model="slstm", batch_size=32, options=TINY_MODEL_OPTIONS["slstm"], max_steps=1, init=str(shipped)
    )
    assert "spread_scale" not in dict(load_checkpoint(train(tiny_prepared, tmp_path / "tuned", tuned,
                                                            progress=False)).model.named_buffers())  # fmt: skip


def test_spread_holdout_is_checked():
    for value in (-0.1, 0.6):
        with pytest.raises(GranpError, match=r"option 'spread_holdout': must be in 0 \(off\) .. 0.5"):
            TrainConfig(spread_holdout=value)
    with pytest.raises(GranpError, match="option 'spread_holdout': sgan predicts no likelihood"):
        TrainConfig(model="sgan", spread_holdout=0.1)


def test_granp_trains_with_a_held_out_spread_scale_by_default(tiny_prepared, tmp_path):
    from granp.cli import main
    from granp.experiments.benchmark.plan import model_config

    # `granp train`, `granp benchmark` and `granp sweep` read GRANP's packaged config; the paper's variant has none.
    assert model_config("granp", 0, {"max_steps": 1})[0].spread_holdout == 0.15
    assert model_config("granp-paper", 0, {"max_steps": 1})[0].spread_holdout == 0.0
    out = tmp_path / "run"
    assert main(["train", "--data", str(tiny_prepared), "--out", str(out), "--max-steps", "1", "--quiet"]) == 0
    used = json.loads((out / "run.json").read_text())["used"]
    assert len(used["spread_scale"]) == 25 and used["holdout_samples"] > 0
    model = load_checkpoint(out / "checkpoints" / "best.ckpt").model
    assert torch.allclose(model.spread_scale, torch.tensor(used["spread_scale"]), atol=1e-4)


def test_same_seed_same_weights_and_scale(tiny_prepared, tmp_path):
    # GRANP with scene context, its mixture and a held-out scale, trained twice: identical to the bit.
    options = {**TINY_MODEL_OPTIONS["granp"], "modes": 3}
    runs = []
    for name in ("a", "b"):
        cfg = TrainConfig(batch_size=32, options=options, max_steps=6, val_every_n_samples=64, spread_holdout=0.2)
        state = torch.load(train(tiny_prepared, tmp_path / name, cfg, progress=False), weights_only=True)["state_dict"]
        runs.append((state, json.loads((tmp_path / name / "run.json").read_text())["used"]))
    (a, used_a), (b, used_b) = runs
    assert a.keys() == b.keys()
    for k in a:  # weights and buffers; the context source's extra state (scene context: nothing stored)
        same = torch.equal(a[k], b[k]) if torch.is_tensor(a[k]) else repr(a[k]) == repr(b[k])
        assert same, k
    assert used_a == used_b and used_a["best_step"] > 0
