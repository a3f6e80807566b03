"""`granp checkpoint strip`: a checkpoint without its optimiser and loop state, for shipping."""

from __future__ import annotations

import argparse

from granp.commands.args import add_out, add_subcommand

STRIP_HELP = "a checkpoint without its optimiser state, for shipping"
STRIP_DESCRIPTION = (
    "Copy a checkpoint with only what loads a model (weights, buffers, the configuration, "
    "normalisation and protocol): the optimiser's moments and the loop state, which only resume a run, are "
    "left out. The copy loads with granp evaluate, granp.Predictor and train --init, not with --resume. "
    "Reads CKPT (safely: weights and plain data only; any other file is refused); writes --out FILE and prints "
    "both sizes."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    q = add_subcommand(p, "action", "strip", STRIP_HELP, STRIP_DESCRIPTION)
    q.add_argument("ckpt", metavar="CKPT", help="checkpoint to strip (e.g. RUN/checkpoints/best.ckpt)")
    add_out(q, "the smaller checkpoint to write", metavar="FILE")


def run(args: argparse.Namespace) -> None:
    from pathlib import Path

    from granp.training.checkpoints import strip_checkpoint

    out = strip_checkpoint(args.ckpt, args.out)
    before, after = Path(args.ckpt).stat().st_size, out.stat().st_size
    print(f"wrote {out}: {after / 1e6:.2f} MB (from {before / 1e6:.2f} MB, {100 * after / before:.0f} %)")
