"""`granp sweep`: the sensitivity analysis of the paper (hidden size x attention heads), resumable."""

from __future__ import annotations

import json
from pathlib import Path

from granp.core.atomic import atomic_path
from granp.core.errors import GranpError
from granp.metrics.trajectory import HORIZONS_S
from granp.training.config import TrainConfig


def run_name(hidden: int, heads: int) -> str:
    return f"hidden{hidden}_heads{heads}"


def run_sweep(data: str | Path, hidden: list[int], heads: list[int], out: str | Path, budget: dict | None = None,
              seed: int = 0, log=print, trainer: dict | None = None, progress: bool = False) -> dict:  # fmt: skip
    """Train and evaluate every combination with the same budget (granp.training.budget.full_budget; None:
    granp.training.config.BENCHMARK_BUDGET) and seed; finished runs are kept.
    `trainer`: hardware options (granp.training.config.TRAINER_KEYS) for every run; `progress`: a bar over runs on
    stderr (when it is a terminal), and `log` gets one line per finished run with its figures."""
    from granp.core.progress import bar
    from granp.data.prepared import PreparedData
    from granp.evaluation.evaluate import evaluate, summary_line, write_json
    from granp.experiments.benchmark.plan import model_config
    from granp.training.budget import full_budget
    from granp.training.run_folder import finished_checkpoint, resume_checkpoint
    from granp.training.train import check_hardware, train

    out = Path(out)
    bad = [(h, k) for h in hidden for k in heads if h % k]  # checked before any run is trained
    if bad:
        raise GranpError(
            f"hidden size {bad[0][0]} is not divisible by {bad[0][1]} heads (the cross-attention needs it)"
        )
    trainer, budget = trainer or {}, full_budget(budget)
    check_hardware(TrainConfig(seed=seed, **budget, **trainer))  # before any run is trained
    data_sha256 = PreparedData(data).sha256
    runs = []
    combinations = [(h, k) for h in hidden for k in heads]
    for h, k in bar(combinations, "sweep", "run", progress):
        run = out / "runs" / run_name(h, k)
        result_path = run / "eval_test.json"
        # GRANP as `granp benchmark` trains it (its packaged config), at this grid point
        cfg = model_config("granp", seed, budget, trainer=trainer, overrides={"options": {"hidden": h, "heads": k}})[0]
        # A finished run is reused only with the same options, budget, seed and data (else refused).
        best = finished_checkpoint(run, cfg, data_sha256)
        if best is None:
            resume = resume_checkpoint(run) is not None
            limits = ", ".join(f"{key} {v}" for key, v in budget.items() if v is not None)
            log(f"{run_name(h, k)}: {'resuming' if resume else 'training'} ({limits})")
            best = train(data, run, cfg, resume=resume, progress=False)
        r = _earlier_result(result_path)
        if r.get("data_sha256") == data_sha256 and r.get("checkpoint") == str(best) and r.get("seed") == seed:
            log(f"{run_name(h, k)}: done before, kept")
        else:
            r = evaluate("granp", data, "test", best, seed=seed, calibrate="none")
            write_json(r, result_path)
        log(f"{run_name(h, k)}: {summary_line(r)}")
        runs.append({"hidden": h, "heads": k, "rmse_m": r["rmse_m"], "nll_nats_m": r["nll_nats_m"],
                     "coverage95": r["coverage95"], "n_samples": r["n_samples"]})  # fmt: skip
    sweep = {"data": str(Path(data).resolve()), "budget": budget, "seed": seed,
             "horizons_s": HORIZONS_S, "runs": runs}  # fmt: skip
    with atomic_path(out / "sweep.json") as tmp:
        tmp.write_text(json.dumps(sweep, indent=2) + "\n")
    return sweep


def _earlier_result(path: Path) -> dict:
    """An earlier evaluation, or {} when there is none or it is unreadable (then it is recomputed)."""
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return {}
