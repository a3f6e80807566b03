"""`granp train`: a model trained on a prepared dataset."""

from __future__ import annotations

import argparse

from granp.commands.args import (
    add_budget_arguments,
    add_trainer_arguments,
    budget_options,
    positive_float,
    positive_int,
    seed,
    trainer_options,  # fmt: skip
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Train a model with PyTorch Lightning: GRANP by default (Adam, learning rate 5e-4, hidden 64), or "
        "the baseline a config's `model:` names (the paper's settings are in granp/configs/NAME.yaml). Writes "
        "RUN_DIR/config.yaml (the resolved configuration), RUN_DIR/checkpoints/best.ckpt (lowest validation NLL) and "
        "last.ckpt, and CSV logs of loss, NLL, KL and validation metrics in RUN_DIR/logs. Options in --config "
        "(YAML) are overridden by the ones given here."
    )
    p.add_argument("--data", required=True, help="prepared dataset folder (from granp prepare)")
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--config", default=None, help="YAML file: training options and the model's `options:` (see README)")
    p.add_argument("--max-epochs", type=positive_int, default=None, help="epochs (default 100)")
    p.add_argument("--max-minutes", type=positive_float, default=None, help="stop after this much training time")
    p.add_argument(
        "--checkpoint-every",
        type=positive_int,
        default=None,
        help="save the resume point checkpoints/last.ckpt every N steps (default 200), besides every epoch's end",
    )
    p.add_argument("--seed", type=seed, default=None, help="random seed (default 0)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument(
        "--init",
        default=None,
        metavar="CKPT",
        help="start from this checkpoint's weights (fine-tuning): its model, options and normalisation are kept, "
        "the model's training-split fits (GRANP: residual scale, context set) are redone on --data, the optimiser "
        "starts fresh",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_budget_arguments(p)
    add_trainer_arguments(p)


def run(args: argparse.Namespace) -> None:
    from granp.training.config import TrainConfig
    from granp.training.train import train

    cfg = TrainConfig.load(args.config, max_epochs=args.max_epochs, max_minutes=args.max_minutes, seed=args.seed,
                           checkpoint_every_n_steps=args.checkpoint_every, **budget_options(args), **trainer_options(args))  # fmt: skip
    if args.init:
        from granp.training.finetune import init_config

        cfg = init_config(cfg, args.init)
    best = train(args.data, args.out, cfg, resume=args.resume, progress=not args.quiet)
    from lightning.pytorch.utilities.rank_zero import rank_zero_only

    if rank_zero_only.rank == 0:  # under DDP every process runs this command; one reports
        print(f"best checkpoint: {best}")
