"""`granp benchmark`: several models trained alike over several seeds, evaluated alike: the paper's Table I.

    run_benchmark(data, ["cv", "slstm", "cslstm"], "runs/bench", seeds=[0, 1, 2],
                  budget={"max_samples": 200_000, "patience": 5, "val_every_n_samples": 20_000})

Every trained model gets the same budget (granp.training.budget: optimiser steps,
training samples seen, early stopping on validation; the config files' epochs and
minutes do not count) and, per seed, one run in OUT/runs/NAME/seedS. Each run
is evaluated on the test split and on its samples that have an ego
(granp.datasets.ego, the subset PiP's figures are comparable on), with the same
metrics, batch size and inference threads for every model (granp.evaluate).
Writes OUT/benchmark.json (schema: docs/benchmark_schema.md), OUT/benchmark.md and
OUT/benchmark.png/.svg (RMSE and NLL against horizon, mean and seed band), atomically.

Configurations: NAME.yaml from the folder `configs` (argument), else from the folder
in the environment variable GRANP_BENCHMARK_CONFIGS (for the command line), else the
packaged one (granp/configs/NAME.yaml, the paper's settings), else TrainConfig's
defaults with `model: NAME`. `overrides` (a YAML file: model name -> options) changes
some of them for this benchmark (e.g. a pre-training schedule that fits the budget);
budget and seed always come from the arguments.

Resuming, across sessions too: a finished run (run.json "finished") is reused when its
config.yaml and run.json match the asked configuration, budget, seed and data SHA-256
(granp.runs.finished_checkpoint); a run with other settings is moved aside to
seedS.replaced-N and trained again, so a rerun after a model's options changed redoes
only that model. An interrupted run resumes from its last checkpoint. A run's evaluations are kept in its folder and reused while
the checkpoint's SHA-256, data, seed and inference settings are the same.
"""

from __future__ import annotations

import hashlib
import json
import os
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import granp
from granp.atomic import atomic_path
from granp.config import TrainConfig
from granp.errors import GranpError
from granp.metrics.trajectory import HORIZONS_S
from granp.table import finite, fmt, inference_row, markdown, table_one, training_rows
from granp.training.budget import BUDGET_ARGS, full_budget

SCHEMA = "granp.benchmark/2"
CONFIG_ENV = "GRANP_BENCHMARK_CONFIGS"
PACKAGED_CONFIGS = Path(granp.__file__).resolve().parent / "configs"
INFERENCE_THREADS = 1  # every model's inference is timed on one thread, whatever training used
INFERENCE_BATCH = 512

# Keys of every evaluation (granp.evaluate.evaluate); anything else numeric is a model's extra figure.
STANDARD_KEYS = {
    "model", "split", "n_samples", "horizons_s", "rmse_m", "nll_nats_m", "nll_nats_ft", "coverage95",
    "agent", "by_maneuver", "checkpoint", "inference_ms_per_1000", "note", "data_sha256", "seed", "device",
    "likelihood", "inference", "subset",
}  # fmt: skip
METRIC_KEYS = ("rmse_m", "nll_nats_m", "coverage95", "inference_ms_per_1000")
EXTRA_LABELS = {
    "nll_zsamples_nats_m": "NLL of the mixture over z samples (nats, m)",
    "rmse_mean_of_k_m": "RMSE of the mean of K samples (m)",
    "min_of_k_rmse_m": "min-of-K RMSE (m)",
    "nll_fitted_gaussian_nats_m": "NLL of the Gaussian fitted to K samples (nats, m)",
    "min_of_k_ade_m": "min-of-K ADE, 0-5 s (m)",
    "min_of_k_fde_m": "min-of-K FDE, 5 s (m)",
    "sgan_samples_k": "K (samples per target)",
    "inference_ms_per_1000_k_samples": "inference, K samples, timed by the model (ms per 1000 samples)",
    "inference_ms_per_1000_one_sample": "inference, one sample, timed by the model (ms per 1000 samples)",
}


# -- configurations and runs ------------------------------------------------------------------
def read_overrides(path: str | Path | None) -> dict:
    """model name -> {training option: value, options: {...}} from a YAML file; budget keys are refused
    (the budget is the same for every model)."""
    if path is None:
        return {}
    import yaml

    path = Path(path)
    if not path.is_file():
        raise GranpError(f"{path}: overrides file not found")
    try:
        loaded = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise GranpError(f"{path}: not valid YAML ({' '.join(str(exc).split())})") from None
    if not isinstance(loaded, dict) or not all(isinstance(v, dict) for v in loaded.values()):
        raise GranpError(f"{path}: expected a mapping of model name -> mapping of options")
    for name, values in loaded.items():
        bad = sorted(set(values) & {*BUDGET_ARGS, "seed", "model"})
        if bad:
            raise GranpError(
                f"{path}: {name}: option '{bad[0]}' cannot be overridden (the benchmark sets it for every model)"
            )
    return loaded


def model_config(name: str, seed: int, budget: dict | None = None, configs: str | Path | None = None,
                 trainer: dict | None = None, overrides: dict | None = None) -> tuple[TrainConfig, Path | None]:  # fmt: skip
    """The training configuration of `name` and the YAML file it came from (None: defaults), with the
    benchmark's budget and seed; `trainer` (hardware options, see granp.config.TRAINER_KEYS) and
    `overrides` (this model's entry of read_overrides) change the file's."""
    folders = [Path(f) for f in (configs, os.environ.get(CONFIG_ENV)) if f] + [PACKAGED_CONFIGS]
    path = next((f / f"{name}.yaml" for f in folders if (f / f"{name}.yaml").exists()), None)
    over = dict(overrides or {})
    options = over.pop("options", None)
    cfg = TrainConfig.load(path, options=options, seed=seed, model=None if path else name, **over, **(trainer or {}))
    if cfg.model != name:
        raise GranpError(f"{path}: a configuration of model '{cfg.model}', not '{name}'")
    return replace(cfg, **full_budget(budget)), path


def trained_checkpoint(data: str | Path, run: Path, cfg: TrainConfig, data_sha256: str, log=print) -> Path:
    """Train `cfg` into `run` unless a run finished with the same configuration, budget, seed and data is
    there (and its checkpoint still fits the model's code); an unfinished one with the same settings
    resumes. Another run is moved aside to `run`.replaced-N (kept, never deleted) and `cfg` trained afresh."""
    from granp.runs import (
        CONFIG_NAME,
        check_resumable,
        finished_checkpoint,
        load_checkpoint,
        resume_checkpoint,
        run_info,
    )
    from granp.training.train import train

    try:
        ckpt = finished_checkpoint(run, cfg, data_sha256)
        if ckpt is not None:
            load_checkpoint(ckpt, cfg.model)  # a model whose parameters changed since cannot load it
            log(f"{cfg.model}, seed {cfg.seed}: reusing the finished run in {run}")
            return ckpt
        resume = resume_checkpoint(run) is not None and check_resumable(run, cfg, data_sha256) is not None
        if resume and TrainConfig.load(run / CONFIG_NAME).budget != cfg.budget:
            # `granp train --resume` may change the budget; a benchmark's runs all have the same one.
            raise GranpError(f"{run}: holds an unfinished run with another budget")
    except GranpError as exc:  # other options, budget or data than asked
        aside = next(run.with_name(f"{run.name}.replaced-{i}") for i in range(1, 10**6)
                     if not run.with_name(f"{run.name}.replaced-{i}").exists())  # fmt: skip
        run.rename(aside)
        log(f"{cfg.model}, seed {cfg.seed}: {str(exc).split('; ')[0]}; moved it to {aside}")
        resume = False
    if not resume and run_info(run) is not None:
        log(f"{cfg.model}, seed {cfg.seed}: {run} holds an unfinished run without a checkpoint; starting it again")
    limits = ", ".join(f"{k} {v}" for k, v in cfg.budget.items() if v is not None)
    log(f"{cfg.model}, seed {cfg.seed}: {'resuming the unfinished run' if resume else 'training'} in {run} ({limits})")
    return train(data, run, cfg, resume=resume, progress=False)


# -- evaluations ------------------------------------------------------------------------------
@contextmanager
def inference_threads(n: int):
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def file_sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def evaluations(name: str, data, ckpt: Path | None, seed: int, keep: Path | None, log=print) -> dict[str, dict]:
    """{"test": ..., "ego": ...}: the evaluations of one run on the test split and on its samples with an
    ego, reused from `keep` (the run folder) while checkpoint, data, seed and inference settings match."""
    from granp.datasets.prepared import PreparedData
    from granp.evaluate import evaluate, write_json

    key = {"checkpoint_sha256": file_sha256(ckpt) if ckpt else None, "data_sha256": PreparedData(data).sha256,
           "seed": seed, "threads": INFERENCE_THREADS, "batch_size": INFERENCE_BATCH}  # fmt: skip
    out = {}
    for subset in ("test", "ego"):
        path = keep / f"benchmark_eval_{subset}.json" if keep else None  # not eval_*.json: granp report reads those
        kept = _read_kept(path)
        if kept.get("key") == key:
            out[subset] = kept["result"]
            continue
        log(
            f"{name}, seed {seed}: evaluating on the {'test split' if subset == 'test' else 'test samples with an ego'}"
        )
        with inference_threads(INFERENCE_THREADS):
            # One protocol for every model of the table, the published tables' offline one: the mixtures
            # (CS-LSTM, ...) cannot be calibrated online, so none is.
            out[subset] = evaluate(name, data, "test", ckpt, batch_size=INFERENCE_BATCH, seed=seed,
                                   ego_only=subset == "ego", calibrate="none")  # fmt: skip
        if path is not None:
            write_json({"key": key, "result": out[subset]}, path)
    return out


def _read_kept(path: Path | None) -> dict:
    """An evaluation kept from an earlier call, or {} (none, or unreadable: then it is recomputed)."""
    try:
        return json.loads(path.read_text()) if path else {}
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return {}


# -- mean and standard deviation over seeds ---------------------------------------------------
def _mean_std(values: list) -> tuple:
    """Mean and sample standard deviation (ddof 1; None for one seed) of numbers or of equal-length lists."""
    import numpy as np

    if any(v is None for v in values):
        return None, None
    a = np.asarray(values, dtype=float)
    mean = a.mean(0)
    std = a.std(0, ddof=1) if len(a) > 1 else None
    as_json = (lambda x: [round(float(v), 4) for v in x]) if a.ndim > 1 else (lambda x: round(float(x), 4))
    return as_json(mean), (as_json(std) if std is not None else None)


def aggregate(name: str, runs: list[dict]) -> dict:
    """One model's entry: per metric the mean over seeds (KEY) and the standard deviation (KEY_std), the
    numeric extras likewise under `extras`, what training used per seed, and every run's evaluation."""
    evals = [r["evaluation"] for r in runs]
    first = evals[0]
    entry = {"model": name, "seeds": [r["seed"] for r in runs], "n_samples": first["n_samples"],
             "horizons_s": first["horizons_s"], "likelihood": first.get("likelihood", True)}  # fmt: skip
    for key in METRIC_KEYS:
        entry[key], entry[f"{key}_std"] = _mean_std([e.get(key) for e in evals])
    extras = {}
    for key, value in first.items():
        if key in STANDARD_KEYS or not (
            finite(value) or (isinstance(value, list) and value and all(finite(v) for v in value))
        ):
            continue
        mean, std = _mean_std([e.get(key) for e in evals])
        if mean is not None:
            extras[key] = {"mean": mean, "std": std}
    entry["extras"] = extras
    entry["notes"] = sorted({e["note"] for e in evals if e.get("note")})
    entry["used"] = {
        k: [(r.get("used") or {}).get(k) for r in runs] for k in ("steps", "samples_seen", "epochs", "stopped_by")
    }
    entry["used"]["batch_size"] = [r.get("batch_size") for r in runs]
    entry["runs"] = runs
    return entry


# -- the benchmark ----------------------------------------------------------------------------
def run_benchmark(data, models: list[str], out, seeds: list[int] = (0,), budget: dict | None = None,
                  ckpt_dir: str | None = None, *, configs: str | Path | None = None, overrides: str | Path | None = None,
                  trainer: dict | None = None, log=print, progress: bool = False) -> Path:  # fmt: skip
    """Train or load, evaluate and tabulate `models` over `seeds`; returns `out`. See the module's docstring.
    `ckpt_dir`: evaluate CKPT_DIR/NAME.ckpt instead of training (one seed). `progress`: a bar over runs on
    stderr (when it is a terminal); `log` gets one line per run with its figures."""
    from granp.datasets.prepared import PreparedData
    from granp.evaluate import summary_line
    from granp.models.registry import model_class
    from granp.progress import bar
    from granp.runs import run_info

    seeds = list(seeds)
    if not models:
        raise GranpError("no models to benchmark")
    for what, items in (("model", models), ("seed", seeds)):
        if len(set(items)) != len(items):
            raise GranpError(f"a {what} is listed twice: {', '.join(map(str, items))}")
    if not seeds:
        raise GranpError("no seeds")
    if ckpt_dir is not None and len(seeds) > 1:
        raise GranpError("--ckpt-dir holds one checkpoint per model: give one seed")
    classes = {name: model_class(name) for name in models}  # fails clearly on an unknown name, before any training
    budget = full_budget(budget)
    over = read_overrides(overrides)  # entries of models not benchmarked in this call are left unused
    for name in over:
        try:
            model_class(name)
        except GranpError as exc:
            raise GranpError(f"{overrides}: {exc}") from None
    data_sha256 = PreparedData(data).sha256
    trained = [n for n in models if classes[n].needs_training] if ckpt_dir is None else []
    configs_of = {(n, s): model_config(n, s, budget, configs, trainer, over.get(n)) for n in trained for s in seeds}
    if configs_of:
        from granp.training.train import check_hardware

        for cfg, _ in configs_of.values():
            check_hardware(cfg)  # before the first run is trained
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    per_model: dict[str, list] = {n: [] for n in models}
    ego: dict[str, list] = {n: [] for n in models}
    train_configs = {}
    # Seed by seed, so that an interrupted benchmark has every model's first seeds before any model's last.
    for seed, name in bar([(s, n) for s in seeds for n in models], "benchmark", "run", progress):
        run_dir, info = None, {}
        if not classes[name].needs_training:
            ckpt = None
        elif ckpt_dir is not None:
            ckpt = Path(ckpt_dir) / f"{name}.ckpt"
            if not ckpt.exists():
                raise GranpError(f"{ckpt}: checkpoint not found (--ckpt-dir needs NAME.ckpt for every trained model)")
        else:
            cfg, path = configs_of[(name, seed)]
            train_configs.setdefault(name, {"file": str(path) if path else None, **cfg.to_dict(), "seed": None})
            run_dir = out / "runs" / name / f"seed{seed}"
            ckpt = trained_checkpoint(data, run_dir, cfg, data_sha256, log)
            info = {"used": (run_info(run_dir) or {}).get("used"), "batch_size": cfg.batch_size}
        ev = evaluations(name, data, ckpt, seed, run_dir, log)
        log(f"{name}, seed {seed}: {summary_line(ev['test'])}")
        common = {
            "seed": seed,
            "run": str(run_dir) if run_dir else None,
            "checkpoint": str(ckpt) if ckpt else None,
            **info,
        }
        per_model[name].append({**common, "evaluation": ev["test"]})
        ego[name].append({**common, "evaluation": ev["ego"]})
    summary = {
        "schema": SCHEMA,
        "data": str(Path(data).resolve()),
        "data_sha256": data_sha256,
        "seeds": seeds,
        "budget": None if ckpt_dir is not None else budget,
        "inference": {"threads": INFERENCE_THREADS, "batch_size": INFERENCE_BATCH, "warmup_batches": 1},
        "ckpt_dir": str(Path(ckpt_dir).resolve()) if ckpt_dir is not None else None,
        "overrides": {n: v for n, v in over.items() if n in models},
        "train_configs": train_configs,
        "granp_version": granp.__version__,
        "models": [aggregate(n, per_model[n]) for n in models],
        "ego_subset": {
            "description": "test samples that have an ego (granp.datasets.ego)",
            "models": [aggregate(n, ego[n]) for n in models],
        },  # fmt: skip
    }
    with atomic_path(out / "benchmark.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
    with atomic_path(out / "benchmark.md") as tmp:
        tmp.write_text(format_markdown(summary))
    from granp.plots.benchmark import benchmark_figure

    benchmark_figure(summary, out / "benchmark")
    return out


def read_benchmark(folder: str | Path) -> dict:
    """OUT/benchmark.json of `granp benchmark`, checked against the schema version it was written with."""
    path = Path(folder) / "benchmark.json"
    if not path.is_file():
        raise GranpError(f"{path}: not found; is {path.parent} a folder made by `granp benchmark`?")
    try:
        summary = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise GranpError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(summary, dict) or summary.get("schema") != SCHEMA:
        found = summary.get("schema") if isinstance(summary, dict) else None
        raise GranpError(
            f"{path}: schema {found!r}, expected {SCHEMA!r} (docs/benchmark_schema.md); rerun `granp benchmark`"
        )
    for key in ("models", "ego_subset", "seeds"):
        if key not in summary:
            raise GranpError(f"{path}: no '{key}' (docs/benchmark_schema.md)")
    return summary


# -- the tables -------------------------------------------------------------------------------
def describe(summary: dict) -> str:
    """One paragraph: data, seeds, budget and how inference was timed."""
    if summary.get("ckpt_dir"):
        how = f"loaded from `{summary['ckpt_dir']}`"
    else:
        limits = ", ".join(f"{k} {v}" for k, v in (summary.get("budget") or {}).items() if v is not None)
        how = f"trained with the same budget ({limits})"
    inf = summary.get("inference", {})
    return (f"Data `{summary.get('data', '')}` (SHA-256 {str(summary.get('data_sha256', ''))[:16]}); models {how}; "
            f"seeds {', '.join(map(str, summary.get('seeds', [])))}: mean ± standard deviation over seeds. "
            f"Inference timed on {inf.get('threads')} thread(s), batches of {inf.get('batch_size')}, after "
            f"{inf.get('warmup_batches')} warm-up batch.")  # fmt: skip


def format_markdown(summary: dict) -> str:
    """Table I on the test split (primary) and on the samples with an ego, what training used, each model's extras."""
    results = summary["models"]
    n = results[0]["n_samples"] if results else 0
    lines = ["# Benchmark", "", describe(summary), "",
             f"## Test split ({n} samples)", "",
             "Per-sample averages. Bold: lowest RMSE and NLL, 95 % coverage closest to 0.95 (on the means). "
             "—: the model has no such figure (S-GAN has no likelihood).", ""]  # fmt: skip
    header, rows = table_one(results)
    lines.append(markdown(header, rows + [inference_row(results)]))
    if not summary.get("ckpt_dir"):
        lines += [
            "",
            "## Training used (per seed; one value: the same for every seed)",
            "",
            markdown(["Training", "", *header[2:]], training_rows(results)),
        ]
    ego = (summary.get("ego_subset") or {}).get("models")
    if ego:
        lines += [
            "",
            f"## Test samples with an ego ({ego[0]['n_samples']} samples, the subset PiP is comparable on)",
            "",
        ]
        header, rows = table_one(ego)
        lines.append(markdown(header, rows))
    horizons = results[0].get("horizons_s", HORIZONS_S) if results else HORIZONS_S
    for r in results:
        per_h = {
            k: v
            for k, v in r.get("extras", {}).items()
            if isinstance(v["mean"], list) and len(v["mean"]) == len(horizons)
        }
        scalars = {k: v for k, v in r.get("extras", {}).items() if not isinstance(v["mean"], list)}
        if not per_h and not scalars:
            continue
        lines += ["", f"## {r['model']}: extra figures", ""]

        def cell(mean, std):
            return fmt(mean, 3) + (f" ± {fmt(std, 3)}" if std else "")  # no spread over seeds: the value alone

        if per_h:
            lines += ["| Figure | " + " | ".join(f"{h} s" for h in horizons) + " |", "|---|" + "---:|" * len(horizons)]
            for k, v in per_h.items():
                stds = v["std"] or [None] * len(v["mean"])
                lines.append(
                    f"| {EXTRA_LABELS.get(k, k)} (`{k}`) | "
                    + " | ".join(cell(m, s) for m, s in zip(v["mean"], stds))
                    + " |"
                )
            lines.append("")
        if scalars:
            lines += ["| Figure | Value |", "|---|---:|"]
            for k, v in scalars.items():
                lines.append(f"| {EXTRA_LABELS.get(k, k)} (`{k}`) | {cell(v['mean'], v['std'])} |")
    notes = [(r["model"], t) for r in results for t in r.get("notes", [])]
    if notes:
        lines += ["", "## Notes", ""] + [f"- **{m}**: {t}" for m, t in notes]
    runs = [
        (r["model"], x["seed"], x["run"] or x["checkpoint"])
        for r in results
        for x in r.get("runs", [])
        if x.get("run") or x.get("checkpoint")
    ]
    if runs:
        lines += ["", "## Runs", ""] + [f"- **{m}**, seed {s}: `{p}`" for m, s, p in runs]
    return "\n".join(lines) + "\n"
