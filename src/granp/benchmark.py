"""`granp benchmark`: train (or load) and evaluate several models on one prepared dataset.

    run_benchmark(data, ["cv", "slstm", "cslstm"], "runs/bench", max_minutes_per_model=20, seed=0)

For each model: `cv` needs no training; a trained model is trained into
OUT/runs/NAME with its configuration (below), `max_minutes_per_model` and `seed`, or,
with `ckpt_dir`, loaded from CKPT_DIR/NAME.ckpt. Each is evaluated on the test split
with `granp.evaluate.evaluate` (the same metrics and seed for all). Writes
OUT/benchmark.json ({"models": [one evaluation per model], "max_minutes_per_model",
"seed", ...}) and OUT/benchmark.md (the paper's Table I layout), both atomically.

Configurations: NAME.yaml from the folder `configs` (argument), else from the folder
in the environment variable GRANP_BENCHMARK_CONFIGS (for the command line), else the
packaged one (granp/configs/NAME.yaml, the paper's settings), else TrainConfig's
defaults with `model: NAME`. The time budget and seed always come from the arguments.

Resuming: a run is finished when `train` returned normally (its epochs done or its
time budget spent; its run.json then says "finished"). A later call reuses it without
training only if its configuration, budget, seed and data (hash) are the same; another
is an error (choose another OUT). An unfinished run with a checkpoint (an interrupted
benchmark) is resumed, one without any is started again (see granp.runs).
Evaluations are always recomputed, so every number in the outputs comes from this call.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import granp
from granp.atomic import atomic_path
from granp.config import TrainConfig
from granp.errors import GranpError
from granp.metrics.trajectory import HORIZONS_S
from granp.table import DASH, finite, fmt, markdown, row, table_one

CONFIG_ENV = "GRANP_BENCHMARK_CONFIGS"
PACKAGED_CONFIGS = Path(granp.__file__).resolve().parent / "configs"

# Keys of every evaluation (granp.evaluate.evaluate); anything else is a model's extra figure.
STANDARD_KEYS = {
    "model", "split", "n_samples", "horizons_s", "rmse_m", "nll_nats_m", "nll_nats_ft", "coverage95",
    "agent", "by_maneuver", "checkpoint", "inference_ms_per_1000", "note", "data_sha256", "seed", "device",
}  # fmt: skip
EXTRA_LABELS = {
    "nll_zsamples_nats_m": "NLL of the mixture over z samples (nats, m)",
    "rmse_mean_of_k_m": "RMSE of the mean of K samples (m)",
    "min_of_k_rmse_m": "min-of-K RMSE (m)",
    "nll_fitted_gaussian_nats_m": "NLL of the Gaussian fitted to K samples (nats, m)",
    "min_of_k_ade_m": "min-of-K ADE, 0-5 s (m)",
    "min_of_k_fde_m": "min-of-K FDE, 5 s (m)",
    "sgan_samples_k": "K (samples per target)",
    "inference_ms_per_1000_k_samples": "inference, K samples (ms per 1000 samples)",
    "inference_ms_per_1000_one_sample": "inference, one sample (ms per 1000 samples)",
}


def model_config(name: str, max_minutes: float | None, seed: int, configs: str | Path | None = None,
                 trainer: dict | None = None) -> tuple[TrainConfig, Path | None]:  # fmt: skip
    """The training configuration of `name` and the YAML file it came from (None: defaults);
    `trainer` (hardware options, see granp.config.TRAINER_KEYS) overrides the file's."""
    folders = [Path(f) for f in (configs, os.environ.get(CONFIG_ENV)) if f] + [PACKAGED_CONFIGS]
    path = next((f / f"{name}.yaml" for f in folders if (f / f"{name}.yaml").exists()), None)
    cfg = TrainConfig.load(path, max_minutes=max_minutes, seed=seed, model=None if path else name, **(trainer or {}))
    if cfg.model != name:
        raise GranpError(f"{path}: a configuration of model '{cfg.model}', not '{name}'")
    return cfg, path


def trained_checkpoint(data: str | Path, run: Path, cfg: TrainConfig, data_sha256: str, log=print) -> Path:
    """Train `cfg` into `run` unless a run finished with the same configuration, budget and data is there."""
    from granp.runs import finished_checkpoint, resume_checkpoint
    from granp.training.train import train

    ckpt = finished_checkpoint(run, cfg, data_sha256)
    if ckpt is not None:
        log(f"{cfg.model}: reusing the finished run in {run}")
        return ckpt
    resume = resume_checkpoint(run) is not None
    if resume:
        log(f"{cfg.model}: resuming the unfinished run in {run}")
    else:
        log(f"{cfg.model}: training into {run} (at most {cfg.max_minutes} min, {cfg.max_epochs} epochs)")
    return train(data, run, cfg, resume=resume, progress=False)


def run_benchmark(data, models: list[str], out, max_minutes_per_model: float = 20.0, seed: int = 0,
                  ckpt_dir: str | None = None, *, configs: str | Path | None = None, trainer: dict | None = None,
                  log=print, progress: bool = False) -> Path:  # fmt: skip
    """Train or load, evaluate and tabulate `models`; returns `out`. See the module's docstring.
    `progress`: a bar over models on stderr (when it is a terminal); `log` gets one line per model with its figures."""
    from granp.evaluate import evaluate, summary_line
    from granp.models.registry import model_class
    from granp.progress import bar

    if not models:
        raise GranpError("no models to benchmark")
    if len(set(models)) != len(models):
        raise GranpError(f"a model is listed twice: {', '.join(models)}")
    for name in models:
        if name != "cv":
            model_class(name)  # fails clearly on an unknown name, before any training
    from granp.datasets.prepared import PreparedData

    data_sha256 = PreparedData(data).sha256
    configs_of = {name: model_config(name, max_minutes_per_model, seed, configs, trainer) for name in models
                  if name != "cv" and ckpt_dir is None}  # fmt: skip
    if configs_of:
        from granp.training.train import check_hardware

        for cfg, _ in configs_of.values():
            check_hardware(cfg)  # before the first run is trained
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results, train_configs = [], {}
    for name in bar(models, "benchmark", "model", progress):
        if name == "cv":
            ckpt = None
        elif ckpt_dir is not None:
            ckpt = Path(ckpt_dir) / f"{name}.ckpt"
            if not ckpt.exists():
                raise GranpError(f"{ckpt}: checkpoint not found (--ckpt-dir needs NAME.ckpt for every trained model)")
        else:
            cfg, path = configs_of[name]
            train_configs[name] = {"file": str(path) if path else None, **cfg.to_dict()}
            ckpt = trained_checkpoint(data, out / "runs" / name, cfg, data_sha256, log)
        log(f"{name}: evaluating on the test split")
        results.append(evaluate(name, data, "test", ckpt, seed=seed))
        log(f"{name}: {summary_line(results[-1])}")
    summary = {
        "models": results,
        "max_minutes_per_model": None if ckpt_dir is not None else max_minutes_per_model,
        "seed": seed,
        "data": str(Path(data).resolve()),
        "data_sha256": data_sha256,
        "ckpt_dir": str(Path(ckpt_dir).resolve()) if ckpt_dir is not None else None,
        "train_configs": train_configs,
    }
    with atomic_path(out / "benchmark.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
    with atomic_path(out / "benchmark.md") as tmp:
        tmp.write_text(format_markdown(summary))
    return out


# -- the table --------------------------------------------------------------------------------
def format_markdown(summary: dict) -> str:
    """The paper's Table I layout (metrics x horizons, one column per model) and each model's extras."""
    results = summary["models"]
    horizons = results[0].get("horizons_s", HORIZONS_S) if results else HORIZONS_S
    if summary.get("ckpt_dir"):
        how = f"loaded from `{summary['ckpt_dir']}`"
    else:
        how = f"trained for at most {summary.get('max_minutes_per_model')} min each"
    n = results[0]["n_samples"] if results else 0
    lines = [
        "# Benchmark",
        "",
        f"Test split of `{summary.get('data', '')}` ({n} samples); models {how}, seed {summary.get('seed')}. "
        "Per-sample averages. Bold: lowest RMSE and NLL, 95 % coverage closest to 0.95. "
        f"{DASH}: the model has no such figure.",
        "",
    ]
    header, rows = table_one(results)
    rows.append(row("Inference (ms per 1000 samples)", "", [r.get("inference_ms_per_1000") for r in results], 1, None))
    lines.append(markdown(header, rows))
    for r in results:
        extras = {k: v for k, v in r.items() if k not in STANDARD_KEYS}
        per_h = {k: v for k, v in extras.items() if isinstance(v, list) and len(v) == len(horizons)}
        scalars = {k: v for k, v in extras.items() if finite(v) or isinstance(v, float)}
        if not per_h and not scalars:
            continue
        lines += ["", f"## {r['model']}: extra figures", ""]
        if per_h:
            lines += ["| Figure | " + " | ".join(f"{h} s" for h in horizons) + " |", "|---|" + "---:|" * len(horizons)]
            for k, v in per_h.items():
                lines.append(f"| {EXTRA_LABELS.get(k, k)} (`{k}`) | " + " | ".join(fmt(x, 3) for x in v) + " |")
            lines.append("")
        if scalars:
            lines += ["| Figure | Value |", "|---|---:|"]
            for k, v in scalars.items():
                lines.append(f"| {EXTRA_LABELS.get(k, k)} (`{k}`) | {fmt(v, 3)} |")
    notes = [(r["model"], r["note"]) for r in results if r.get("note")]
    if notes:
        lines += ["", "## Notes", ""] + [f"- **{m}**: {t}" for m, t in notes]
    sources = [(r["model"], r["checkpoint"]) for r in results if r.get("checkpoint")]
    if sources:
        lines += ["", "## Checkpoints", ""] + [f"- **{m}**: `{c}`" for m, c in sources]
    return "\n".join(lines) + "\n"
