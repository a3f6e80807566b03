"""`granp benchmark`: several models trained (or loaded) and evaluated alike over seeds: the paper's Table I."""

from __future__ import annotations

import argparse

from granp.commands.args import (
    add_budget_arguments,
    add_data,
    add_out,
    add_quiet,
    add_trainer_arguments,
    budget_options,
    model_name,
    model_names,
    seed_list,
    trainer_options,
)

DEFAULT_MODELS = "cv,slstm,cslstm,nlslstm,pip,sgan,granp,granp-paper"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Train each model once per seed with its packaged configuration and the same budget (optimiser steps, "
        "training samples seen, early stopping on validation; the configurations' epochs do not count), or load "
        "DIR/seedS/NAME.ckpt (or DIR/NAME.ckpt, one seed) from --ckpt-dir; evaluate every run on the test split and on its samples that have an ego, "
        "with the same metrics and inference timing and the model's own spread (--calibrate none). Reads --data DIR "
        "(and --overrides, --ckpt-dir); writes OUT/benchmark.json (mean and standard deviation over seeds; schema in "
        "docs/benchmark_schema.md), OUT/benchmark.md (Table I: RMSE, NLL and 95 % coverage at 1-5 s, one column "
        "per model, best in bold, inference time per 1000 samples; the ego-subset table; what training used), "
        "OUT/benchmark.png/.svg and the runs in OUT/runs/NAME/seedS. Finished runs are kept and reused while data, "
        "seed, budget and configuration are the same, also in a later session; an interrupted benchmark resumes."
    )
    add_data(p)
    p.add_argument("--models", default=DEFAULT_MODELS, metavar="NAMES",
                   help=f"comma-separated model names from {', '.join(model_names())} "
                   f"(default {DEFAULT_MODELS}: Table I, cv and both GRANP variants)")  # fmt: skip
    add_out(p, "output folder")
    p.add_argument(
        "--seeds", type=seed_list, default=[0], help="comma-separated seeds, one run per model and seed (default 0)"
    )
    p.add_argument("--overrides", default=None, metavar="YAML",
                   help="model name -> options changed for this benchmark (e.g. a pre-training schedule that fits the "
                   "budget); recorded in benchmark.json")  # fmt: skip
    p.add_argument("--ckpt-dir", default=None, metavar="DIR",
                   help="load seedS/NAME.ckpt for every seed from this folder instead of training, or NAME.ckpt "
                   "from a folder without seed folders (one seed)")  # fmt: skip
    add_quiet(p)
    add_budget_arguments(p, comparison=True)
    add_trainer_arguments(p)


def run(args: argparse.Namespace) -> None:
    from granp.core.progress import say
    from granp.experiments.benchmark.run import run_benchmark

    models = [model_name(m.strip()) for m in args.models.split(",") if m.strip()]
    out = run_benchmark(args.data, models, args.out, args.seeds, budget_options(args), args.ckpt_dir,
                        overrides=args.overrides, trainer=trainer_options(args), log=say, progress=not args.quiet)  # fmt: skip
    print(f"wrote {out / 'benchmark.json'}, {out / 'benchmark.md'} and {out / 'benchmark.png'} (.svg)")
