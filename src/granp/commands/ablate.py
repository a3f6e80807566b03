"""`granp ablate`: GRANP's neural process part by part."""

from __future__ import annotations

import argparse

from granp.commands.args import seed


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Evaluate a GRANP checkpoint on a split as it is and with each of --ablate deterministic, latent "
        "and context, and write OUT/ablation.json (the four evaluations) and OUT/ablation.md (NLL at 1-5 s and "
        "what each ablation costs at 5 s)."
    )
    p.add_argument("--ckpt", required=True, help="GRANP checkpoint")
    p.add_argument("--data", required=True, help="prepared dataset folder")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--split", default="test", choices=("train", "val", "test"), help="split to evaluate (default test)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the z samples (default 0)")


def run(args: argparse.Namespace) -> None:
    from granp.experiments.ablation import run_ablation

    run_ablation(args.ckpt, args.data, args.out, args.split, args.seed)
    print(f"wrote {args.out}/ablation.md and {args.out}/ablation.json")
