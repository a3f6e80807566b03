"""`granp evaluate`: RMSE, NLL and 95 % coverage of a model on a prepared split."""

from __future__ import annotations

import argparse

from granp.commands.args import seed
from granp.core.errors import GranpError
from granp.evaluation.online_calibration import CALIBRATIONS, STATISTICS, OnlineCalibration


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Evaluate a model on a prepared split: RMSE (m), NLL (nats, in metres and in feet) and the share "
        "of ground truth inside the 95 % ellipse at 1-5 s, averaged per sample and per agent, and by manoeuvre."
    )
    p.add_argument(
        "--model",
        required=True,
        help="cv (constant velocity, no checkpoint) or a trained model's name (granp, ...), with --ckpt",
    )
    p.add_argument("--ckpt", default=None, help="checkpoint of a trained model")
    p.add_argument("--data", required=True, help="prepared dataset folder")
    p.add_argument("--split", default="test", choices=("train", "val", "test"), help="split to evaluate (default test)")
    p.add_argument("--json", default=None, help="write the metrics to this JSON file")
    p.add_argument("--seed", type=seed, default=0, help="seed of the z samples (default 0)")
    p.add_argument("--ablate", default=None, choices=("deterministic", "latent", "context"),
                   help="GRANP: replace r* (deterministic) or z (latent) by its average over the split's scenes, or take "
                   "each scene's context from another scene (context: the same recording 60 s away)")  # fmt: skip
    p.add_argument(
        "--device",
        default="auto",
        help="where a trained model runs: auto (cuda if there is a GPU, else cpu), cpu, cuda, cuda:1, ...",
    )
    p.add_argument("--ego-only", action="store_true", help="only the samples that have an ego (PiP's planning input; "
                   "the nearest grid neighbour whose recorded future is complete)")  # fmt: skip
    g = p.add_argument_group("online spread calibration (granp.evaluation.online_calibration)")
    g.add_argument("--calibrate", default="auto", choices=CALIBRATIONS,
                   help="online: scale each prediction's covariance at time t by how wrong the split's earlier "
                   "predictions of the same recording and direction were on the truths observed by t; auto (default): "
                   "online for a model that predicts one Gaussian per step, none for a mixture (CS-LSTM, ...)")  # fmt: skip
    g.add_argument("--calibration-window-s", type=float, default=None,
                   help=f"seconds of observed truths used (default {OnlineCalibration.window_s:g})")  # fmt: skip
    g.add_argument("--calibration-prior", type=float, default=None,
                   help="pseudo-observations at the model's own spread: little evidence, little change "
                   f"(default {OnlineCalibration.prior_weight:g})")  # fmt: skip
    g.add_argument("--calibration-statistic", default=None, choices=STATISTICS,
                   help="quantile: 95 %% of the observed truths inside the 95 %% ellipse; mean: the likelihood's "
                   f"variance factor, mean d2 / 2 (default {OnlineCalibration.statistic})")  # fmt: skip
    g.add_argument("--calibration-upward-only", action=argparse.BooleanOptionalAction, default=None,
                   help="never narrow the model's spread (default on; --no-calibration-upward-only also narrows)")  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress bar")


_OPTIONS = {
    "calibration_window_s": "window_s",
    "calibration_prior": "prior_weight",
    "calibration_statistic": "statistic",
    "calibration_upward_only": "upward_only",
}


def calibration_of(args: argparse.Namespace) -> OnlineCalibration:
    given = {field: getattr(args, name) for name, field in _OPTIONS.items() if getattr(args, name) is not None}
    if given and args.calibrate == "none":
        flags = ", ".join("--" + name.replace("_", "-") for name in _OPTIONS if getattr(args, name) is not None)
        raise GranpError(f"{flags}: calibration options need --calibrate online or auto, not none")
    return OnlineCalibration(**given)


def run(args: argparse.Namespace) -> None:
    from granp.evaluation.evaluate import evaluate, format_table, write_json

    calibration = calibration_of(args)  # a bad option fails before the model is loaded
    result = evaluate(args.model, args.data, args.split, args.ckpt, seed=args.seed, ablate=args.ablate,
                      device=args.device, progress=not args.quiet, ego_only=args.ego_only,
                      calibrate=args.calibrate, calibration=calibration)  # fmt: skip
    ablated = (f", ablated: {args.ablate}" if args.ablate else "") + (", those with an ego" if args.ego_only else "")
    ablated += ", online calibration" if result["calibration"]["method"] == "online" else ""
    print(f"{args.model} on the {args.split} split ({result['n_samples']} samples{ablated}), per-sample averaging:")
    print(format_table([result]))
    if args.json:
        write_json(result, args.json)
        print(f"wrote {args.json}")
