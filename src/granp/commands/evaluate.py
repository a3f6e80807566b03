"""`granp evaluate`: RMSE, NLL and 95 % coverage of a model on a prepared split."""

from __future__ import annotations

import argparse
import sys

from granp.commands.args import (
    Deprecated,
    add_ckpt,
    add_data,
    add_inference_arguments,
    add_json,
    add_quiet,
    add_seed,
    add_split,
    emit_json,
    inference_device,
    model_name,
    model_names,
)
from granp.core.errors import GranpError

# granp.evaluation.online_calibration's CALIBRATIONS, STATISTICS and OnlineCalibration's defaults, copied
# so that `granp --help` loads no numpy (a test compares them).
CALIBRATIONS = ("auto", "online", "none")
STATISTICS = ("mean", "quantile")
DEFAULTS = {"window_s": 20.0, "prior_weight": 50.0, "statistic": "mean", "upward_only": True}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Evaluate a model on a prepared split: RMSE (m), NLL (nats, in metres and in feet) and the share "
        "of ground truth inside the 95 % ellipse at 1-5 s, averaged per sample and per agent, and by manoeuvre. "
        "The model is the one --ckpt records (--model cv needs no checkpoint). Spreads are calibrated online by "
        "default (--calibrate); the table's heading says which spread it shows. Reads --ckpt FILE and --data DIR; "
        "writes only what --json PATH names (the file granp report reads as RUN/eval_*.json)."
    )
    add_ckpt(p, required=False, what="checkpoint of a trained model; it records which model (any but cv)")
    p.add_argument("--model", type=model_name, choices=model_names(), default=None, metavar="NAME",
                   help="needed only for cv (constant velocity: no checkpoint, fitted on --data's training split); "
                   "with --ckpt it must match the checkpoint's model. One of %(choices)s")  # fmt: skip
    add_data(p)
    add_split(p)
    add_json(p, "the metrics")
    add_seed(p, "seed of the z samples")
    p.add_argument("--ablate", default=None, choices=("deterministic", "latent", "context"),
                   help="GRANP: replace r* (deterministic) or z (latent) by its average over the split's scenes, or take "
                   "each scene's context from another scene (context: the same recording 60 s away)")  # fmt: skip
    p.add_argument("--ego-only", action="store_true", help="only the samples that have an ego (PiP's planning input; "
                   "the nearest grid neighbour whose recorded future is complete)")  # fmt: skip
    g = p.add_argument_group("online spread calibration (granp.evaluation.online_calibration)")
    g.add_argument("--calibrate", default="auto", choices=CALIBRATIONS,
                   help="online: scale each prediction's covariance at time t by how wrong the split's earlier "
                   "predictions of the same recording and direction were on the truths observed by t; auto (default): "
                   "online for a model that predicts a Gaussian or a mixture per step, none for the others (S-GAN); "
                   "none: the model's own spread, as published tables")  # fmt: skip
    g.add_argument("--calibration-window-s", type=float, default=None,
                   help=f"seconds of observed truths used (default {DEFAULTS['window_s']:g})")  # fmt: skip
    g.add_argument("--calibration-prior", type=float, default=None,
                   help="pseudo-observations at the model's own spread: little evidence, little change "
                   f"(default {DEFAULTS['prior_weight']:g})")  # fmt: skip
    g.add_argument("--calibration-statistic", default=None, choices=STATISTICS,
                   help="quantile: 95 %% of the observed truths inside the 95 %% ellipse; mean: the likelihood's "
                   f"variance factor, mean d2 / 2 (default {DEFAULTS['statistic']})")  # fmt: skip
    g.add_argument("--calibration-upward-only", action=argparse.BooleanOptionalAction, default=None,
                   help="never narrow the model's spread (default on; --no-calibration-upward-only also narrows)")  # fmt: skip
    add_quiet(p)
    add_inference_arguments(p)
    p.add_argument("--device", default=None, action=Deprecated, use="--accelerator and --devices")


_OPTIONS = {
    "calibration_window_s": "window_s",
    "calibration_prior": "prior_weight",
    "calibration_statistic": "statistic",
    "calibration_upward_only": "upward_only",
}


def calibration_of(args: argparse.Namespace):
    from granp.evaluation.online_calibration import OnlineCalibration

    given = {field: getattr(args, name) for name, field in _OPTIONS.items() if getattr(args, name) is not None}
    if given and args.calibrate == "none":
        flags = ", ".join("--" + name.replace("_", "-") for name in _OPTIONS if getattr(args, name) is not None)
        raise GranpError(f"{flags}: calibration options need --calibrate online or auto, not none")
    return OnlineCalibration(**given)


def model_of(args: argparse.Namespace) -> str:
    """The model to evaluate: the one --ckpt records, cross-checked against --model when both are given."""
    if args.ckpt is None:
        if args.model is None:
            raise GranpError("give --ckpt FILE (a trained model) or --model cv")
        return args.model
    from granp.training.checkpoints import checkpoint_model

    kind = checkpoint_model(args.ckpt)
    if args.model is not None and args.model != kind:
        raise GranpError(
            f"{args.ckpt}: a {kind} checkpoint, not {args.model} (--model: leave it out, the checkpoint says)"
        )
    return kind


def device_of(args: argparse.Namespace):
    """Where the model runs: --accelerator/--devices, or the deprecated --device NAME (cpu, cuda:1, ...)."""
    if args.device is None:
        return inference_device(args)
    if args.accelerator is not None or args.devices is not None:
        raise GranpError("--device: give --accelerator and --devices instead, not both")
    from granp.core.devices import resolve_device

    return resolve_device(args.device)


def spread_heading(calibration: dict) -> str:
    """Which spread the table shows, from the result's `calibration`."""
    if calibration["method"] == "online":
        return "spreads: online calibration"
    if calibration.get("requested") == "none":
        return "spreads: the model's own (--calibrate none)"
    return "spreads: the model's own (no likelihood per step to calibrate)"


def run(args: argparse.Namespace) -> None:
    from granp.evaluation.evaluate import evaluate, format_table

    calibration = calibration_of(args)  # a bad option fails before the model is loaded
    model, device = model_of(args), device_of(args)
    result = evaluate(model, args.data, args.split, args.ckpt, seed=args.seed, ablate=args.ablate,
                      device=device, progress=not args.quiet, ego_only=args.ego_only,
                      calibrate=args.calibrate, calibration=calibration)  # fmt: skip
    ablated = (f", ablated: {args.ablate}" if args.ablate else "") + (", those with an ego" if args.ego_only else "")
    out = sys.stderr if args.json == "-" else sys.stdout  # --json -: stdout is the JSON alone
    print(f"{model} on the {args.split} split ({result['n_samples']} samples{ablated}), per-sample averaging; "
          f"{spread_heading(result['calibration'])}:", file=out)  # fmt: skip
    print(format_table([result]), file=out)
    if args.json is not None:
        emit_json(result, args.json)
