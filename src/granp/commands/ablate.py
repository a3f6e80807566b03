"""`granp ablate`: GRANP's neural process part by part."""

from __future__ import annotations

import argparse

from granp.commands.args import (
    add_ckpt,
    add_data,
    add_inference_arguments,
    add_out,
    add_seed,
    add_split,
    inference_device,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Evaluate a GRANP checkpoint on a split as it is and with each of --ablate deterministic, latent "
        "and context, always with the model's own spread (--calibrate none). Reads --ckpt FILE and --data DIR; "
        "writes OUT/ablation.json (the four evaluations) and OUT/ablation.md (NLL at 1-5 s and what each ablation "
        "costs at 5 s)."
    )
    add_ckpt(p, "checkpoint of a granp model (the model is read from it)")
    add_data(p)
    add_out(p, "output folder")
    add_split(p)
    add_seed(p, "seed of the z samples")
    add_inference_arguments(p)


def run(args: argparse.Namespace) -> None:
    from granp.experiments.ablation import ablatable_model, run_ablation

    ablatable_model(args.ckpt)  # a model without parts to knock out is refused before anything runs
    # The evaluations run on the chosen device; the context figures on the CPU.
    run_ablation(args.ckpt, args.data, args.out, args.split, args.seed, device=inference_device(args))
    print(f"wrote {args.out}/ablation.md and {args.out}/ablation.json")
