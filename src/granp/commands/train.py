"""`granp train`: a model trained on a prepared dataset."""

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
    model_name,
    model_names,
    positive_float,
    positive_int,
    trainer_options,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Train a model with PyTorch Lightning: --model NAME (default granp) with its packaged configuration "
        "(granp/configs/NAME.yaml, the paper's settings; `granp models` lists them), or --config FILE, your own. "
        "Options given here override the configuration's. Reads --data DIR; writes RUN/config.yaml (the resolved "
        "configuration), RUN/run.json, RUN/checkpoints/best.ckpt (lowest validation NLL) and last.ckpt (the resume "
        "point), and the training curves in RUN/logs."
    )
    add_data(p)
    add_out(p, "run folder: config.yaml, run.json, checkpoints/, logs/", metavar="RUN")
    p.add_argument("--model", type=model_name, choices=model_names(), default=None, metavar="NAME",
                   help="the model to train, one of %(choices)s (default granp, or the model --config or --init names); "
                   "its packaged configuration is used")  # fmt: skip
    p.add_argument("--config", default=None, metavar="FILE",
                   help="your own YAML file instead of the packaged one: training options at the top level, the "
                   "model's under `options:` (docs/training.md)")  # fmt: skip
    p.add_argument("--max-epochs", type=positive_int, default=None, help="epochs (default: the config's, else 100)")
    p.add_argument("--max-minutes", type=positive_float, default=None, help="stop after this much training time")
    p.add_argument(
        "--checkpoint-every",
        type=positive_int,
        default=None,
        help="save the resume point checkpoints/last.ckpt every N steps (default 200), besides every epoch's end",
    )
    add_seed(p, default=None)
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument(
        "--init",
        default=None,
        metavar="CKPT",
        help="start from this checkpoint's weights (fine-tuning): its model, options and normalisation are kept, "
        "the model's training-split fits (GRANP: residual scale, context set) are redone on --data, the optimiser "
        "starts fresh",
    )
    add_quiet(p)
    add_budget_arguments(p)
    add_trainer_arguments(p, from_config=True)


def config_of(args: argparse.Namespace):
    """The run's TrainConfig: --config FILE, else the packaged configuration of --model (default: --init's
    model, else granp), else TrainConfig's defaults for that model; the command line's options over it."""
    from granp.core.errors import GranpError
    from granp.models.registry import canonical_name
    from granp.training.config import TrainConfig, packaged_config

    name = args.model
    if name is None and args.init and args.config is None:
        from granp.training.checkpoints import checkpoint_model

        name = checkpoint_model(args.init)  # fine-tuning goes on with the checkpoint's model
    name = name or "granp"
    path = args.config if args.config is not None else packaged_config(name)
    cfg = TrainConfig.load(path, model=None if path else name, max_epochs=args.max_epochs,
                           max_minutes=args.max_minutes, seed=args.seed, checkpoint_every_n_steps=args.checkpoint_every,
                           **budget_options(args), **trainer_options(args))  # fmt: skip
    if args.model is not None and canonical_name(cfg.model) != args.model:
        raise GranpError(f"--model {args.model}: {path} configures model '{cfg.model}'; give one of the two")
    return cfg


def run(args: argparse.Namespace) -> None:
    from granp.training.train import train

    cfg = config_of(args)
    if args.init:
        from granp.training.finetune import init_config

        cfg = init_config(cfg, args.init)
    best = train(args.data, args.out, cfg, resume=args.resume, progress=not args.quiet)
    from lightning.pytorch.utilities.rank_zero import rank_zero_only

    if rank_zero_only.rank == 0:  # under DDP every process runs this command; one reports
        print(f"best checkpoint: {best}")
