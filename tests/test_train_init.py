"""`granp train --init CKPT`: weights and normalisation from the checkpoint, training-split fits from the new data."""

import pytest
import torch
import yaml

from conftest import TINY_CONFIG, synthetic_recording, traffic_vehicles
from granp.cli import main
from granp.training.checkpoints import read_checkpoint


@pytest.fixture(scope="module")
def other_prepared(tmp_path_factory):
    """Another small dataset (other traffic, so other statistics) with the same protocol."""
    from granp.data.preparation import prepare
    from granp.io.highd import write_recording

    root = tmp_path_factory.mktemp("other")
    for rid in (1, 2):
        write_recording(synthetic_recording(traffic_vehicles(seed=10 + rid, n=30), recording_id=rid), root / "highd")
    prepare(root / "highd", root / "prep", log=lambda *_: None)
    return root / "prep"


def expected_start(init_ckpt, data, seed):
    """The module --init should start from: checkpoint weights, then the model's own fits on `data`."""
    from granp.data.prepared import PreparedData
    from granp.training.lit_model import LitModel

    ckpt = read_checkpoint(init_ckpt)
    hp = ckpt["hyper_parameters"]
    module = LitModel(hp["config"], hp["stats"], hp["protocol"])
    module.load_state_dict(ckpt["state_dict"])
    module.model.setup_training(PreparedData(data).split("train"), seed)
    return module.state_dict()


@pytest.mark.slow
def test_init_keeps_weights_and_stats_and_refits_on_new_data(tiny_run, other_prepared, tmp_path, one_thread):
    init = tiny_run["out"] / "checkpoints" / "best.ckpt"
    cfg = tmp_path / "slow.yaml"
    # A vanishing learning rate: after one epoch the weights are still the ones training started from.
    cfg.write_text(yaml.safe_dump({"lr": 1e-12, "batch_size": TINY_CONFIG["batch_size"]}))
    out = tmp_path / "ft"
    argv = ["train", "--data", str(other_prepared), "--out", str(out), "--config", str(cfg), "--init", str(init),
            "--max-epochs", "1", "--seed", "3", "--quiet"]  # fmt: skip
    assert main(argv) == 0

    run = yaml.safe_load((out / "config.yaml").read_text())
    src = read_checkpoint(init)["hyper_parameters"]
    assert run["init"] == str(init.resolve()) and run["options"] == src["config"]["options"] and run["lr"] == 1e-12
    new = read_checkpoint(out / "checkpoints" / "last.ckpt")
    from granp.data.prepared import PreparedData

    assert new["hyper_parameters"]["stats"] == src["stats"] != PreparedData(other_prepared).stats

    start = expected_start(init, other_prepared, seed=3)
    old = read_checkpoint(init)["state_dict"]
    refit = [k for k, v in start.items() if torch.is_tensor(v) and not torch.equal(v, old[k])]
    assert refit, "setup_training on other data changed nothing"
    for key, value in new["state_dict"].items():
        if torch.is_tensor(value):
            assert torch.allclose(value.float(), start[key].float(), atol=1e-6), key
    # A fresh optimiser: the new run counts its own steps only.
    assert new["global_step"] == len(PreparedData(other_prepared).split("train")) // (
        TINY_CONFIG["batch_size"] + TINY_CONFIG["options"]["context_size"]
    )


def test_init_refuses_another_model_or_other_options(tiny_run, tiny_prepared, tmp_path, capsys):
    init = tiny_run["out"] / "checkpoints" / "best.ckpt"
    for i, config in enumerate(({"model": "slstm"}, {"options": {"hidden": 32}})):
        cfg = tmp_path / f"c{i}.yaml"
        cfg.write_text(yaml.safe_dump(config))
        argv = [
            "train",
            "--data",
            str(tiny_prepared),
            "--out",
            str(tmp_path / f"r{i}"),
            "--config",
            str(cfg),
            "--init",
            str(init),
        ]
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert str(init) in err and ("slstm" in err or "hidden=16" in err)
        assert not (tmp_path / f"r{i}").exists()


def test_init_of_a_missing_checkpoint_is_one_line(tiny_prepared, tmp_path, capsys):
    argv = ["train", "--data", str(tiny_prepared), "--out", str(tmp_path / "r"), "--init", str(tmp_path / "none.ckpt")]
    assert main(argv) == 2
    assert "checkpoint not found" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_init_takes_the_runs_loss_weights_and_the_checkpoints_architecture(tiny_run):
    from granp.training.config import TrainConfig
    from granp.training.finetune import init_config

    init = tiny_run["out"] / "checkpoints" / "best.ckpt"
    saved = read_checkpoint(init)["hyper_parameters"]["config"]["options"]
    cfg = init_config(TrainConfig(model="granp", options={"prior_nll_weight": 1.0, "kl_weight": 0.5}), init)
    assert cfg.options["prior_nll_weight"] == 1.0 and cfg.options["kl_weight"] == 0.5
    assert {k: cfg.options[k] for k in ("hidden", "heads", "context")} == {
        k: saved[k] for k in ("hidden", "heads", "context")
    }


def test_init_from_a_checkpoint_saved_before_an_option_existed_keeps_its_value_then(tiny_run, tmp_path):
    from granp.models.granp_options import GranpOptions
    from granp.training.config import TrainConfig
    from granp.training.finetune import init_config, load_init_weights
    from granp.training.lit_model import LitModel

    ckpt = read_checkpoint(tiny_run["out"] / "checkpoints" / "best.ckpt")
    hp = ckpt["hyper_parameters"]
    assert hp["config"]["options"]["spread_from"] == "h_z"  # today's default: its own spread network
    # A checkpoint of a model with one network for mean and spread, saved before `spread_from` existed.
    old = LitModel({**hp["config"], "options": {**hp["config"]["options"], "spread_from": "all"}},
                   hp["stats"], hp["protocol"])  # fmt: skip
    del old.hparams["config"]["options"]["spread_from"]
    path = tmp_path / "old.ckpt"
    torch.save({"state_dict": old.state_dict(), "hyper_parameters": dict(old.hparams)}, path)
    cfg = init_config(TrainConfig(model="granp", options={"prior_nll_weight": 1.0}), path)
    assert cfg.options["spread_from"] == GranpOptions.SAVED_BEFORE["spread_from"] == "all"
    module = LitModel(cfg.to_dict(), hp["stats"], hp["protocol"])
    load_init_weights(module, path)  # strict: the architecture is the checkpoint's
    assert module.model.decoder.spread_net is None
