import json
import shutil

import pytest
import yaml

from granp.benchmark import CONFIG_ENV, format_markdown, model_config, run_benchmark
from granp.cli import main
from granp.errors import GranpError

TINY_SLSTM = {"model": "slstm", "batch_size": 64, "max_epochs": 1, "options": {"encoder_size": 8, "decoder_size": 16, "input_embedding": 8, "dyn_embedding": 8, "social_fc": 8}}


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def tiny_configs(tmp_path_factory):
    d = tmp_path_factory.mktemp("configs")
    (d / "slstm.yaml").write_text(yaml.safe_dump(TINY_SLSTM))
    return d


@pytest.fixture(scope="module")
def bench(tiny_prepared, tiny_configs, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    run_benchmark(tiny_prepared, ["cv", "slstm"], out, max_minutes_per_model=0.3, seed=0, configs=tiny_configs, log=lambda *_: None)
    return out


def test_config_lookup(tiny_configs, monkeypatch):
    cfg, path = model_config("slstm", 0.5, 3, tiny_configs)
    assert path == tiny_configs / "slstm.yaml" and cfg.options["decoder_size"] == 16 and cfg.max_minutes == 0.5 and cfg.seed == 3
    cfg, path = model_config("cslstm", 1.0, 0)  # the packaged paper configuration
    assert path.name == "cslstm.yaml" and cfg.lr == 1e-3 and cfg.max_epochs == 8 and cfg.options["pretrain_epochs"] == 5
    monkeypatch.setenv(CONFIG_ENV, str(tiny_configs))
    assert model_config("slstm", 1.0, 0)[1] == tiny_configs / "slstm.yaml"
    cfg, path = model_config("granp", 1.0, 0)  # no file: TrainConfig's defaults
    assert path is None and cfg.model == "granp"
    bad = tiny_configs / "wrong"
    bad.mkdir()
    (bad / "sgan.yaml").write_text(yaml.safe_dump({"model": "slstm"}))
    with pytest.raises(GranpError, match="not 'sgan'"):
        model_config("sgan", 1.0, 0, bad)


def test_benchmark_writes_json_and_table(bench):
    summary = json.loads((bench / "benchmark.json").read_text())
    assert [r["model"] for r in summary["models"]] == ["cv", "slstm"]
    assert summary["max_minutes_per_model"] == 0.3 and summary["seed"] == 0
    assert summary["train_configs"]["slstm"]["options"]["decoder_size"] == 16
    for r in summary["models"]:
        assert len(r["rmse_m"]) == len(r["nll_nats_m"]) == len(r["coverage95"]) == 5 and r["inference_ms_per_1000"] > 0
    md = (bench / "benchmark.md").read_text()
    assert "| Metric | Time | cv | slstm |" in md
    for label in ("RMSE (m)", "NLL (nats, m)", "95 % coverage", "Inference (ms per 1000 samples)"):
        assert label in md
    rows = [line for line in md.splitlines() if line.startswith("| ") and " s |" in line]
    assert len(rows) == 15 and all(line.count("|") == 5 for line in rows)
    assert all("**" in line for line in rows)  # a best value per row
    assert json.loads((bench / "runs" / "slstm" / "run.json").read_text())["finished"] is True


def test_benchmark_reuses_a_finished_run_and_loads_checkpoints(bench, tiny_prepared, tiny_configs, tmp_path, monkeypatch, capsys):
    ckpt = bench / "runs" / "slstm" / "checkpoints" / "best.ckpt"
    before = ckpt.stat().st_mtime_ns
    trained = json.loads((bench / "benchmark.json").read_text())["models"][1]
    monkeypatch.setenv(CONFIG_ENV, str(tiny_configs))
    assert main(["benchmark", "--data", str(tiny_prepared), "--models", "slstm", "--out", str(bench), "--max-minutes-per-model", "0.3"]) == 0
    assert "reusing the finished run" in capsys.readouterr().out
    assert ckpt.stat().st_mtime_ns == before
    # Other options than the finished run's: refused rather than mixed.
    assert main(["benchmark", "--data", str(tiny_prepared), "--models", "slstm", "--out", str(bench), "--max-minutes-per-model", "0.4"]) == 2
    # --ckpt-dir: NAME.ckpt is loaded, nothing is trained.
    ckpts = tmp_path / "ckpts"
    ckpts.mkdir()
    shutil.copy(ckpt, ckpts / "slstm.ckpt")
    out = tmp_path / "loaded"
    run_benchmark(tiny_prepared, ["slstm", "cv"], out, seed=0, ckpt_dir=str(ckpts), log=lambda *_: None)
    summary = json.loads((out / "benchmark.json").read_text())
    assert [r["model"] for r in summary["models"]] == ["slstm", "cv"] and not (out / "runs").exists()
    assert summary["models"][0]["rmse_m"] == trained["rmse_m"]
    assert json.loads((bench / "benchmark.json").read_text())["models"][0]["rmse_m"] == trained["rmse_m"]
    with pytest.raises(GranpError, match="checkpoint not found"):
        run_benchmark(tiny_prepared, ["sgan"], tmp_path / "x", ckpt_dir=str(ckpts), log=lambda *_: None)
    with pytest.raises(GranpError, match="unknown model"):
        run_benchmark(tiny_prepared, ["cv", "nope"], tmp_path / "y", log=lambda *_: None)


def _result(model, base, **extra):
    return {"model": model, "split": "test", "n_samples": 10, "horizons_s": [1, 2, 3, 4, 5],
            "rmse_m": [base + i for i in range(5)], "nll_nats_m": [base - i for i in range(5)],
            "nll_nats_ft": [0.0] * 5, "coverage95": [0.9, 0.95, 0.97, 0.5, 0.99], "agent": {}, "by_maneuver": {},
            "inference_ms_per_1000": 12.5, **extra}  # fmt: skip


def test_markdown_marks_best_and_never_invents_figures():
    sgan = _result("sgan", 2.0, rmse_mean_of_k_m=[1.0, 2.0, 3.0, 4.0, 5.0], min_of_k_rmse_m=[0.5] * 5, min_of_k_ade_m=0.7,
                   min_of_k_fde_m=1.4, sgan_samples_k=20, note="fitted Gaussian")  # fmt: skip
    granp = _result("granp", 1.0, nll_zsamples_nats_m=[0.1] * 5)
    partial = _result("x", 3.0)
    del partial["nll_nats_m"], partial["inference_ms_per_1000"]
    md = format_markdown({"models": [sgan, granp, partial], "max_minutes_per_model": 1.0, "seed": 0, "data": "d"})
    lines = md.splitlines()
    assert "| RMSE (m) | 1 s | 2.00 | **1.00** | 3.00 |" in lines
    assert "| NLL (nats, m) | 1 s | 2.00 | **1.00** | — |" in lines
    assert "|  | 2 s | 0.950 | 0.950 | 0.950 |".replace("0.950 |", "**0.950** |") in lines
    assert "| Inference (ms per 1000 samples) |  | 12.5 | 12.5 | — |" in lines
    assert "## sgan: extra figures" in md and "## granp: extra figures" in md and "## x: extra figures" not in md
    assert any(line.startswith("| min-of-K RMSE (m) (`min_of_k_rmse_m`) | 0.500 |") for line in lines)
    assert "| min-of-K ADE, 0-5 s (m) (`min_of_k_ade_m`) | 0.700 |" in lines
    assert "| K (samples per target) (`sgan_samples_k`) | 20 |" in lines
    assert "- **sgan**: fitted Gaussian" in lines
