"""The whole benchmark: plan, then per seed and model execute, then aggregate and write (see the package's docstring)."""

from __future__ import annotations

from pathlib import Path

import granp
from granp.experiments.benchmark.aggregate import aggregate
from granp.experiments.benchmark.execute import INFERENCE_BATCH, INFERENCE_THREADS, evaluations, trained_checkpoint
from granp.experiments.benchmark.plan import check_request, model_config, read_overrides, shipped_checkpoint
from granp.experiments.benchmark.results import SCHEMA, write_results
from granp.training.budget import full_budget


def run_benchmark(data, models: list[str], out, seeds: list[int] = (0,), budget: dict | None = None,
                  ckpt_dir: str | None = None, *, configs: str | Path | None = None, overrides: str | Path | None = None,
                  trainer: dict | None = None, log=print, progress: bool = False) -> Path:  # fmt: skip
    """Train or load, evaluate and tabulate `models` over `seeds`; returns `out`. See the package's docstring.
    `ckpt_dir`: evaluate its checkpoints instead of training (plan.shipped_checkpoint: CKPT_DIR/seedS/NAME.ckpt,
    or CKPT_DIR/NAME.ckpt for one seed). `progress`: a bar over runs on
    stderr (when it is a terminal); `log` gets one line per run with its figures."""
    from granp.core.progress import bar
    from granp.data.prepared import PreparedData

    seeds = list(seeds)
    classes = check_request(models, seeds, ckpt_dir)
    budget = full_budget(budget)
    over = read_overrides(overrides)  # entries of models not benchmarked in this call are left unused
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
        if (name, seed) in configs_of:
            cfg, path = configs_of[(name, seed)]
            train_configs.setdefault(name, {"file": str(path) if path else None, **cfg.to_dict(), "seed": None})
        test, with_ego = _one_run(data, out, name, seed, classes[name].needs_training, ckpt_dir,
                                  configs_of.get((name, seed), (None, None))[0], data_sha256, log)  # fmt: skip
        per_model[name].append(test)
        ego[name].append(with_ego)
    labels = {n: classes[n].extra_figures for n in models}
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
        "models": [aggregate(n, per_model[n], labels[n]) for n in models],
        "ego_subset": {
            "description": "test samples that have an ego (granp.data.ego)",
            "models": [aggregate(n, ego[n], labels[n]) for n in models],
        },
    }
    write_results(summary, out)
    from granp.plots.benchmark import benchmark_figure

    benchmark_figure(summary, out / "benchmark")
    return out


def _one_run(data, out: Path, name: str, seed: int, needs_training: bool, ckpt_dir, cfg, data_sha256: str,
             log) -> tuple[dict, dict]:  # fmt: skip
    """One model and seed: its checkpoint (none, loaded from `ckpt_dir`, or trained or reused in
    OUT/runs/NAME/seedS) and its two evaluations, as the runs' entries of the test and ego tables."""
    from granp.evaluation.evaluate import summary_line
    from granp.training.run_folder import run_info

    run_dir, info = None, {}
    # Evaluations of runs not trained here are kept too, so that a later call (another --models) reuses them.
    keep = out / "evaluations" / name / f"seed{seed}"
    if not needs_training:
        ckpt = None
    elif ckpt_dir is not None:
        ckpt = shipped_checkpoint(ckpt_dir, name, seed)
    else:
        run_dir = out / "runs" / name / f"seed{seed}"
        ckpt = trained_checkpoint(data, run_dir, cfg, data_sha256, log)
        info = {"used": (run_info(run_dir) or {}).get("used"), "batch_size": cfg.batch_size}
        keep = run_dir
    keep.mkdir(parents=True, exist_ok=True)
    ev = evaluations(name, data, ckpt, seed, keep, log)
    log(f"{name}, seed {seed}: {summary_line(ev['test'])}")
    common = {"seed": seed, "run": str(run_dir) if run_dir else None, "checkpoint": str(ckpt) if ckpt else None, **info}
    return {**common, "evaluation": ev["test"]}, {**common, "evaluation": ev["ego"]}
