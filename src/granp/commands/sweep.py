"""`granp sweep`: GRANP trained and evaluated for every hidden size x heads (the paper's Fig. 4)."""

from __future__ import annotations

import argparse

from granp.commands.args import (
    add_budget_arguments,
    add_data,
    add_out,
    add_quiet,
    add_seed,
    add_trainer_arguments,
    budget_options,
    trainer_options,
)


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
        "Train GRANP (its defaults, as granp train --model granp) for every hidden size x heads with the same budget "
        "(optimiser steps, training samples seen, early stopping) and seed, and evaluate each on the test split with "
        "the model's own spread (--calibrate none). Reads --data DIR; writes OUT/sweep.json, the runs in OUT/runs/ and "
        "Fig. 4, OUT/sweep.png and .svg (RMSE and NLL against heads and against hidden size, one line per horizon). "
        "Finished runs are kept on a rerun; an interrupted one resumes."
    )
    add_data(p)
    p.add_argument("--hidden", type=_int_list, default=[16, 32, 64, 128], help="hidden sizes (default 16,32,64,128)")
    p.add_argument("--heads", type=_int_list, default=[2, 4, 8], help="attention heads (default 2,4,8)")
    add_out(p, "output folder")
    add_seed(p)
    add_quiet(p)
    add_budget_arguments(p, comparison=True)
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
