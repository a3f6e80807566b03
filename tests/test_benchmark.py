import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from granp.cli import main
from granp.core.errors import GranpError
from granp.experiments.benchmark.aggregate import aggregate
from granp.experiments.benchmark.plan import CONFIG_ENV, model_config
from granp.experiments.benchmark.results import SCHEMA, format_markdown, read_benchmark
from granp.experiments.benchmark.run import run_benchmark

TINY_SLSTM = {
    "model": "slstm",
    "batch_size": 64,
    "max_epochs": 1,
    "options": {
        "encoder_size": 8,
        "decoder_size": 16,
        "input_embedding": 8,
        "dyn_embedding": 8,
        "social_fc": 8,
        "pretrain_epochs": 0,
    },
}
BUDGET = {"max_steps": 3, "patience": 2, "val_every_n_samples": 128}
BUDGET_ARGS = ["--max-steps", "3", "--patience", "2", "--val-every", "128", "--max-samples", "1000000"]


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def tiny_configs(tmp_path_factory):
    d = tmp_path_factory.mktemp("configs")
    (d / "slstm.yaml").write_text(yaml.safe_dump(TINY_SLSTM))
    return d


@pytest.fixture(scope="module")
def bench(tiny_prepared, tiny_configs, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    run_benchmark(tiny_prepared, ["cv", "slstm"], out, seeds=[0, 1], budget={**BUDGET, "max_samples": 1_000_000},
                  configs=tiny_configs, log=lambda *_: None)  # fmt: skip
    return out


def test_config_lookup_budget_and_overrides(tiny_configs, monkeypatch, tmp_path):
    cfg, path = model_config("slstm", 3, BUDGET, tiny_configs)
    assert path == tiny_configs / "slstm.yaml" and cfg.options["decoder_size"] == 16 and cfg.seed == 3
    # The benchmark's budget, not the file's epochs: the same for every model.
    assert (cfg.max_steps, cfg.patience, cfg.val_every_n_samples, cfg.max_epochs, cfg.max_samples) == (
        3,
        2,
        128,
        None,
        None,
    )
    cfg, path = model_config("cslstm", 0, BUDGET, overrides={"options": {"pretrain_epochs": 1}, "lr": 0.002})
    assert (
        path.name == "cslstm.yaml"
        and cfg.lr == 0.002
        and cfg.options["pretrain_epochs"] == 1
        and cfg.max_epochs is None
    )
    monkeypatch.setenv(CONFIG_ENV, str(tiny_configs))
    assert model_config("slstm", 0, BUDGET)[1] == tiny_configs / "slstm.yaml"
    cfg, path = model_config("granp", 0, BUDGET)  # not in that folder: the packaged file
    assert path.parent.name == "configs" and path.name == "granp.yaml" and cfg.spread_holdout == 0.15
    bad = tmp_path / "wrong"
    bad.mkdir()
    (bad / "sgan.yaml").write_text(yaml.safe_dump({"model": "slstm"}))
    with pytest.raises(GranpError, match="not 'sgan'"):
        model_config("sgan", 0, BUDGET, bad)
    with pytest.raises(GranpError, match="unknown key 'max_hours'"):
        model_config("slstm", 0, {"max_hours": 1}, tiny_configs)
    with pytest.raises(GranpError, match="at least one of max_steps"):
        model_config("slstm", 0, {"patience": 3}, tiny_configs)
    over = tmp_path / "over.yaml"
    over.write_text(yaml.safe_dump({"slstm": {"max_steps": 10}}))
    with pytest.raises(GranpError, match="slstm: option 'max_steps' cannot be overridden"):
        run_benchmark("unused", ["slstm"], tmp_path / "o", overrides=over, log=lambda *_: None)
    over.write_text(yaml.safe_dump({"slstmm": {"lr": 0.1}}))
    with pytest.raises(GranpError, match="over.yaml: unknown model 'slstmm'"):
        run_benchmark("unused", ["slstm"], tmp_path / "o", overrides=over, log=lambda *_: None)


@pytest.mark.slow
def test_benchmark_json_means_and_stds_over_seeds(bench):
    summary = read_benchmark(bench)
    assert summary["schema"] == SCHEMA and summary["seeds"] == [0, 1]
    assert summary["budget"]["max_steps"] == 3 and summary["budget"]["max_epochs"] is None
    assert (
        [r["model"] for r in summary["models"]]
        == [r["model"] for r in summary["ego_subset"]["models"]]
        == ["cv", "slstm"]
    )
    slstm = summary["models"][1]
    per_seed = np.array([run["evaluation"]["rmse_m"] for run in slstm["runs"]])
    assert [run["seed"] for run in slstm["runs"]] == [0, 1]
    assert np.allclose(slstm["rmse_m"], per_seed.mean(0), atol=1e-4)
    assert np.allclose(slstm["rmse_m_std"], per_seed.std(0, ddof=1), atol=1e-4)
    assert not np.allclose(per_seed[0], per_seed[1])  # two seeds, two different runs
    assert slstm["used"]["steps"] == [3, 3] and slstm["used"]["samples_seen"] == [192, 192]
    assert slstm["used"]["stopped_by"] == ["max_steps", "max_steps"] and slstm["used"]["batch_size"] == [64, 64]
    assert slstm["inference_ms_per_1000"] > 0 and slstm["runs"][0]["evaluation"]["inference"]["threads"] == 1
    n_test, n_ego = summary["models"][0]["n_samples"], summary["ego_subset"]["models"][0]["n_samples"]
    assert 0 < n_ego < n_test
    assert summary["models"][0]["rmse_m_std"] == [0.0] * 5  # constant velocity has nothing random
    md = (bench / "benchmark.md").read_text()
    assert "| Metric | Time | cv | slstm |" in md and " ± " in md and f"({n_ego} samples" in md
    assert (
        "| Optimiser steps |  | — | 3 |" in md and "| Stopped by |  | — | max_steps |" in md
    )  # the same for both seeds
    for label in ("RMSE (m)", "NLL (nats, m)", "95 % coverage", "Inference (ms per 1000 samples)"):
        assert label in md
    assert (bench / "benchmark.png").stat().st_size > 10_000 and (bench / "benchmark.svg").exists()
    # By manoeuvre: each group's mean over seeds of the seeds' own group figures, and its table.
    for group in ("lane_keep", "lane_change"):
        runs = np.array([run["evaluation"]["by_maneuver"][group]["nll_nats_m"] for run in slstm["runs"]])
        assert np.allclose(slstm["by_maneuver"][group]["nll_nats_m"], runs.mean(0), atol=1e-4)
        n = slstm["by_maneuver"][group]["n_samples"]
        assert (
            f"### By manoeuvre: {group.replace('_', ' ').replace('keep', 'keeping').replace('change', 'changes')}" in md
        )
        assert f", {n} samples" in md
    n_keep, n_change = (slstm["by_maneuver"][g]["n_samples"] for g in ("lane_keep", "lane_change"))
    assert n_keep + n_change == n_test
    for seed in (0, 1):
        run = bench / "runs" / "slstm" / f"seed{seed}"
        assert json.loads((run / "run.json").read_text())["finished"] is True
        assert yaml.safe_load((run / "config.yaml").read_text())["max_steps"] == 3


@pytest.mark.slow
def test_benchmark_reuses_resumes_and_redoes_only_what_changed(bench, tiny_prepared, tiny_configs, monkeypatch, capsys):
    seed0, seed1 = bench / "runs" / "slstm" / "seed0", bench / "runs" / "slstm" / "seed1"
    before = {
        p: p.stat().st_mtime_ns for p in (seed0 / "checkpoints" / "best.ckpt", seed0 / "benchmark_eval_test.json")
    }
    first = read_benchmark(bench)["models"][1]["rmse_m"]
    monkeypatch.setenv(CONFIG_ENV, str(tiny_configs))
    argv = [
        "benchmark",
        "--data",
        str(tiny_prepared),
        "--models",
        "slstm",
        "--out",
        str(bench),
        "--seeds",
        "0,1",
        "--quiet",
    ]
    # An interrupted benchmark: seed 1's run never finished; it resumes from its checkpoint.
    info = json.loads((seed1 / "run.json").read_text())
    (seed1 / "run.json").write_text(json.dumps({**info, "finished": False}))
    assert main(argv + BUDGET_ARGS) == 0
    out = capsys.readouterr().out
    assert "slstm, seed 0: reusing the finished run" in out and "slstm, seed 1: resuming the unfinished run" in out
    assert before == {p: p.stat().st_mtime_ns for p in before}  # nothing retrained, the evaluation kept
    assert read_benchmark(bench)["models"][0]["rmse_m"] == first
    # Another budget: the old runs are moved aside (kept) and trained again.
    assert main(argv + ["--max-steps", "2", "--patience", "2", "--val-every", "128"]) == 0
    assert "moved it to" in capsys.readouterr().out
    assert (bench / "runs" / "slstm" / "seed0.replaced-1" / "checkpoints" / "best.ckpt").exists()
    assert read_benchmark(bench)["models"][0]["used"]["steps"] == [2, 2]
    # An unfinished run is resumed only with the same budget, so every run of a benchmark has the one asked.
    info = json.loads((seed1 / "run.json").read_text())
    (seed1 / "run.json").write_text(json.dumps({**info, "finished": False}))
    assert main(argv + BUDGET_ARGS) == 0
    assert "holds an unfinished run with another budget; moved it to" in capsys.readouterr().out
    assert read_benchmark(bench)["models"][0]["used"]["steps"] == [3, 3]


@pytest.mark.slow
def test_checkpoints_from_a_folder(bench, tiny_prepared, tmp_path):
    ckpts = tmp_path / "ckpts"
    ckpts.mkdir()
    shutil.copy(bench / "runs" / "slstm" / "seed0" / "checkpoints" / "best.ckpt", ckpts / "slstm.ckpt")
    out = tmp_path / "loaded"
    run_benchmark(tiny_prepared, ["slstm", "cv"], out, seeds=[0], ckpt_dir=str(ckpts), log=lambda *_: None)
    summary = read_benchmark(out)
    assert [r["model"] for r in summary["models"]] == ["slstm", "cv"] and not (out / "runs").exists()
    # Their evaluations are kept: another call, with another list of models, evaluates none again.
    lines = []
    run_benchmark(tiny_prepared, ["cv", "slstm"], out, seeds=[0], ckpt_dir=str(ckpts), log=lines.append)
    assert not [line for line in lines if "evaluating" in line], lines
    assert [m["rmse_m"] for m in read_benchmark(out)["models"]] == [m["rmse_m"] for m in summary["models"]][::-1]
    assert summary["budget"] is None and summary["models"][0]["rmse_m_std"] is None  # one seed: no spread
    with pytest.raises(GranpError, match="checkpoint not found"):
        run_benchmark(tiny_prepared, ["sgan"], tmp_path / "x", ckpt_dir=str(ckpts), log=lambda *_: None)
    with pytest.raises(GranpError, match="no seedS folders.*give one seed"):
        run_benchmark(tiny_prepared, ["slstm"], tmp_path / "x", seeds=[0, 1], ckpt_dir=str(ckpts), log=lambda *_: None)
    # One folder per seed (checkpoints/table1's layout): each seed's runs load their own checkpoint.
    seeds = tmp_path / "by_seed"
    for s in (0, 1):
        (seeds / f"seed{s}").mkdir(parents=True)
    shutil.copy(ckpts / "slstm.ckpt", seeds / "seed0" / "slstm.ckpt")
    with pytest.raises(GranpError, match=r"seed1/slstm.ckpt: checkpoint not found"):
        run_benchmark(tiny_prepared, ["slstm"], tmp_path / "z", seeds=[0, 1], ckpt_dir=str(seeds), log=lambda *_: None)
    shutil.copy(bench / "runs" / "slstm" / "seed1" / "checkpoints" / "best.ckpt", seeds / "seed1" / "slstm.ckpt")
    both = read_benchmark(run_benchmark(tiny_prepared, ["slstm"], tmp_path / "z", seeds=[0, 1], ckpt_dir=str(seeds),
                                        log=lambda *_: None))["models"][0]  # fmt: skip
    assert [Path(r["checkpoint"]).parent.name for r in both["runs"]] == ["seed0", "seed1"]
    trained = next(m for m in read_benchmark(bench)["models"] if m["model"] == "slstm")  # the same two checkpoints
    assert both["rmse_m"] == trained["rmse_m"] and both["rmse_m_std"] == trained["rmse_m_std"] is not None
    with pytest.raises(GranpError, match="unknown model"):
        run_benchmark(tiny_prepared, ["cv", "nope"], tmp_path / "y", log=lambda *_: None)
    with pytest.raises(GranpError, match="a seed is listed twice"):
        run_benchmark(tiny_prepared, ["cv"], tmp_path / "y", seeds=[1, 1], log=lambda *_: None)


def test_read_benchmark_refuses_other_files(tmp_path):
    with pytest.raises(GranpError, match="not found"):
        read_benchmark(tmp_path)
    (tmp_path / "benchmark.json").write_text(json.dumps({"models": []}))  # the format before seeds
    with pytest.raises(GranpError, match="schema None, expected 'granp.benchmark/2'"):
        read_benchmark(tmp_path)
    (tmp_path / "benchmark.json").write_text("{")
    with pytest.raises(GranpError, match="not valid JSON"):
        read_benchmark(tmp_path)


def _evaluation(model, base, **extra):
    return {"model": model, "split": "test", "n_samples": 10, "horizons_s": [1, 2, 3, 4, 5],
            "rmse_m": [base + i for i in range(5)], "nll_nats_m": [base - i for i in range(5)],
            "nll_nats_ft": [0.0] * 5, "coverage95": [0.9, 0.95, 0.97, 0.5, 0.99], "agent": {}, "by_maneuver": {},
            "inference_ms_per_1000": 12.5, **extra}  # fmt: skip


def _entry(model, *evaluations):
    from granp.models.registry import model_class

    labels = model_class(model).extra_figures if model != "x" else {}  # each model labels its own extras
    runs = [{"seed": s, "run": None, "checkpoint": None, "evaluation": e} for s, e in enumerate(evaluations)]
    return aggregate(model, runs, labels)


def test_markdown_marks_best_dashes_what_a_model_lacks_and_never_invents_figures():
    sgan = _entry("sgan", _evaluation("sgan", 2.0, likelihood=False, min_of_k_ade_m=0.7, sgan_samples_k=20,
                                      min_of_k_rmse_m=[0.5] * 5, note="fitted Gaussian"),
                  _evaluation("sgan", 2.2, likelihood=False, min_of_k_ade_m=0.9, sgan_samples_k=20,
                              min_of_k_rmse_m=[0.5] * 5, note="fitted Gaussian"))  # fmt: skip
    granp = _entry("granp", _evaluation("granp", 1.0), _evaluation("granp", 1.0))
    partial = _evaluation("x", 3.0)
    del partial["nll_nats_m"], partial["inference_ms_per_1000"]
    md = format_markdown({"models": [sgan, granp, _entry("x", partial)], "seeds": [0, 1], "data": "d",
                          "budget": {"max_steps": 5}, "inference": {"threads": 1}})  # fmt: skip
    lines = md.splitlines()
    assert "| RMSE (m) | 1 s | 2.10 ± 0.14 | **1.00 ± 0.00** | 3.00 |" in lines
    assert "| NLL (nats, m) | 1 s | — | 1.00 ± 0.00 | — |" in lines  # S-GAN has no likelihood; x has no figure
    assert "| 95 % coverage | 1 s | — | **0.900 ± 0.000** | **0.900** |" in lines  # equal as shown: both best
    assert "| Inference (ms per 1000 samples) |  | 12.5 ± 0.0 | 12.5 ± 0.0 | — |" in lines
    assert "## sgan: extra figures" in md and "## granp: extra figures" not in md and "## x: extra figures" not in md
    assert "| min-of-K ADE, 0-5 s (m) (`min_of_k_ade_m`) | 0.800 ± 0.141 |" in lines
    assert "| K (samples per target) (`sgan_samples_k`) | 20.000 |" in lines
    assert "- **sgan**: fitted Gaussian" in lines


@pytest.mark.slow
def test_report_reads_the_benchmark(bench, tiny_run, tmp_path):
    from granp.evaluation.evaluate import evaluate, write_json
    from granp.experiments.report import write_report

    run = tmp_path / "run"
    shutil.copytree(tiny_run["out"], run)
    write_json(evaluate("granp", tiny_run["data"], "test", run / "checkpoints" / "best.ckpt"), run / "eval_granp.json")
    md = write_report(run, benchmark=bench)[0].read_text()
    summary = read_benchmark(bench)  # the earlier tests may have rerun it with fewer models
    header = "| Metric | Time | " + " | ".join(r["model"] for r in summary["models"]) + " |"
    n_ego = summary["ego_subset"]["models"][0]["n_samples"]
    assert header in md and " ± " in md and f"Test samples with an ego ({n_ego}," in md
    assert "Inference (ms per 1000 samples)" in md and "benchmark.png)" in md
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "benchmark.json").write_text(json.dumps({"models": []}))
    with pytest.raises(GranpError, match="schema None"):
        write_report(run, benchmark=tmp_path / "old")


TABLE1 = ["cv", "granp", "granp-paper", "cslstm", "nlslstm", "slstm", "pip", "sgan"]


@pytest.mark.slow
def test_shipped_table1_checkpoints_evaluate(tiny_prepared, tmp_path):
    """checkpoints/table1 holds every trained model of Table I for both seeds, and the documented
    `granp benchmark --ckpt-dir checkpoints/table1` evaluates all of them on other prepared data."""
    shipped = Path(__file__).parents[1] / "checkpoints" / "table1"
    for s in (0, 1):
        assert sorted(p.stem for p in (shipped / f"seed{s}").glob("*.ckpt")) == sorted(TABLE1[1:])
    out = run_benchmark(
        tiny_prepared, TABLE1, tmp_path / "t1", seeds=[0, 1], ckpt_dir=str(shipped), log=lambda *_: None
    )
    models = read_benchmark(out)["models"]
    assert [m["model"] for m in models] == TABLE1
    for m in models:
        assert len(m["rmse_m"]) == 5 and np.isfinite(m["rmse_m"]).all() and all(0 <= c <= 1 for c in m["coverage95"])
        if m["model"] != "cv":  # two different checkpoints per model: the seeds' figures differ
            assert max(m["rmse_m_std"]) > 0, m["model"]
