"""`granp benchmark`: several models trained (or loaded) and evaluated alike: the paper's Table I."""

from __future__ import annotations

import argparse

from granp.cli_args import add_trainer_arguments, positive_float, seed, trainer_options


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Train each model with the same time budget and seed (or load DIR/NAME.ckpt from --ckpt-dir), "
        "evaluate each on the test split with the same metrics, and write OUT/benchmark.json (one evaluation per "
        "model, as from granp evaluate) and OUT/benchmark.md (RMSE and NLL at 1-5 s, one column per model, best in "
        "bold, 95 %% coverage and inference time per 1000 samples)."
    )
    p.add_argument("--data", required=True, help="prepared dataset folder")
    p.add_argument("--models", default="cv,slstm,cslstm,nlslstm,pip,sgan,granp", help="comma-separated model names")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--max-minutes-per-model", type=positive_float, default=20.0, help="training budget per model (default 20)")
    p.add_argument("--seed", type=seed, default=0, help="random seed (default 0)")
    p.add_argument("--ckpt-dir", default=None, help="load NAME.ckpt from this folder instead of training")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_trainer_arguments(p)


def run(args: argparse.Namespace) -> None:
    from granp.benchmark import run_benchmark
    from granp.progress import say

    models = [m.strip() for m in args.models.split(",") if m.strip()]
    out = run_benchmark(args.data, models, args.out, args.max_minutes_per_model, args.seed, args.ckpt_dir,
                        trainer=trainer_options(args), log=say, progress=not args.quiet)  # fmt: skip
    print(f"wrote {out / 'benchmark.json'} and {out / 'benchmark.md'}")
