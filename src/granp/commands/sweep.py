"""`granp sweep`: GRANP trained and evaluated for every hidden size x heads (the paper's Fig. 4)."""

from __future__ import annotations

import argparse

from granp.commands.args import add_budget_arguments, add_trainer_arguments, budget_options, seed, trainer_options
from granp.training.config import BENCHMARK_BUDGET


def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got '{text}'") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got '{text}'")
    return values


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Train every combination with the same budget (optimiser steps, training samples seen, early stopping) and seed, evaluate each on the test split, "
        "write OUT/sweep.json and Fig. 4 (RMSE and NLL against heads and against hidden size, one line per horizon). "
        "Finished runs are kept on a rerun; an interrupted one resumes."
    )
    p.add_argument("--data", required=True, help="prepared dataset folder")
    p.add_argument("--hidden", type=_int_list, default=[16, 32, 64, 128], help="hidden sizes (default 16,32,64,128)")
    p.add_argument("--heads", type=_int_list, default=[2, 4, 8], help="attention heads (default 2,4,8)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=seed, default=0, help="random seed (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_budget_arguments(p, BENCHMARK_BUDGET)
    add_trainer_arguments(p)


def run(args: argparse.Namespace) -> None:
    from pathlib import Path

    from granp.core.progress import say
    from granp.experiments.sweep import run_sweep
    from granp.plots.sweep import sweep_figure

    sweep = run_sweep(args.data, args.hidden, args.heads, args.out, budget_options(args), args.seed,
                      trainer=trainer_options(args), log=say, progress=not args.quiet)  # fmt: skip
    for path in sweep_figure(sweep, Path(args.out) / "sweep"):
        print(f"wrote {path}")
    print(f"wrote {Path(args.out) / 'sweep.json'}")
