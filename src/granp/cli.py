"""The `granp` command. Each subcommand parses its options and calls the library."""

from __future__ import annotations

import argparse
import json
import math
import sys

from granp import __version__
from granp.errors import GranpError


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def _seed(text: str) -> int:
    value = int(text)
    if not 0 <= value < 2**32:
        raise argparse.ArgumentTypeError(f"must be in 0 .. 2^32 - 1, got {value}")
    return value


def cmd_simulate(args: argparse.Namespace) -> None:
    from granp.datasets.simulated import DatasetConfig, simulate_dataset

    cfg = DatasetConfig(
        recordings=args.recordings,
        minutes=args.minutes,
        seed=args.seed,
        lanes_per_direction=args.lanes_per_direction,
        flow=args.flow,
        profile=args.profile,
    )
    simulate_dataset(args.out, cfg, workers=args.workers, progress=not args.quiet)
    print(f"wrote {cfg.recordings} recording(s) to {args.out}")


def cmd_inspect(args: argparse.Namespace) -> None:
    from granp.datasets.highd import list_recordings, read_recording
    from granp.datasets.inspect import format_stats, recording_stats

    stats, recordings = [], []
    for i in list_recordings(args.dir):
        rec = read_recording(args.dir, i)
        stats.append(recording_stats(rec))
        if args.plot:  # only then are all recordings held at once
            recordings.append(rec)
    if args.plot:
        from granp.plots.time_space import time_space_figure

        print(f"wrote {time_space_figure(recordings, args.plot)}", file=sys.stderr)
    if args.json:
        print(json.dumps({"recordings": stats}, indent=2))
    else:
        print("\n".join(format_stats(s) for s in stats))


def cmd_realism(args: argparse.Namespace) -> None:
    from granp.datasets.prepared import PreparedData
    from granp.datasets.realism import format_realism, realism

    result = realism(PreparedData(args.prepared).split(args.split))
    print(json.dumps(result, indent=2) if args.json else format_realism(result))


def cmd_convert_ngsim(args: argparse.Namespace) -> None:
    from granp.datasets.ngsim import ConvertOptions, convert_ngsim

    locations = tuple(v.strip() for v in args.locations.split(",") if v.strip()) if args.locations else None
    record = convert_ngsim(args.inputs, args.out, ConvertOptions(smooth=args.smooth, locations=locations))
    print(f"wrote {len(record['recordings'])} recording(s) to {args.out}")


def cmd_prepare(args: argparse.Namespace) -> None:
    from granp.datasets.prepare import parse_recording_list, prepare
    from granp.datasets.protocol import Protocol
    from granp.progress import say

    ids = parse_recording_list(args.recordings) if args.recordings else None
    summary = prepare(
        args.highd, args.out, ids, Protocol(stride=args.stride), workers=args.workers, skip_bad=args.skip_bad,
        log=say, progress=not args.quiet,
    )
    for name, s in summary["splits"].items():
        print(
            f"{name:5s}: {s['n_samples']} samples, {s['n_vehicles']} vehicles, "
            f"lane changes {100 * s['lane_change_share']:.1f} %, braking {100 * s['brake_share']:.1f} %"
        )
    if summary["skipped"]:
        print("skipped: " + ", ".join(f"{r['recording']:02d}" for r in summary["skipped"]))
    print(f"wrote {args.out}")


def cmd_verify(args: argparse.Namespace) -> None:
    from granp.datasets.prepared import PreparedData

    data = PreparedData(args.dir)
    data.verify()
    print(f"{args.dir}: {len(data.summary['files'])} files match summary.json (sizes, SHA-256, structure); data hash {data.sha256[:16]}")


def cmd_train(args: argparse.Namespace) -> None:
    from granp.config import TrainConfig
    from granp.training.train import train

    cfg = TrainConfig.load(args.config, max_epochs=args.max_epochs, max_steps=args.max_steps, max_minutes=args.max_minutes,
                           seed=args.seed, checkpoint_every_n_steps=args.checkpoint_every, **_trainer_options(args))  # fmt: skip
    if args.init:
        from granp.training.init import init_config

        cfg = init_config(cfg, args.init)
    best = train(args.data, args.out, cfg, resume=args.resume, progress=not args.quiet)
    print(f"best checkpoint: {best}")


def cmd_evaluate(args: argparse.Namespace) -> None:
    from granp.evaluate import evaluate, format_table, write_json

    result = evaluate(args.model, args.data, args.split, args.ckpt, seed=args.seed, ablate=args.ablate,
                      device=args.device, progress=not args.quiet, ego_only=args.ego_only)  # fmt: skip
    ablated = (f", ablated: {args.ablate}" if args.ablate else "") + (", those with an ego" if args.ego_only else "")
    print(f"{args.model} on the {args.split} split ({result['n_samples']} samples{ablated}), per-sample averaging:")
    print(format_table([result]))
    if args.json:
        write_json(result, args.json)
        print(f"wrote {args.json}")


def cmd_ablate(args: argparse.Namespace) -> None:
    from granp.ablation import run_ablation

    run_ablation(args.ckpt, args.data, args.out, args.split, args.seed)
    print(f"wrote {args.out}/ablation.md and {args.out}/ablation.json")


def cmd_benchmark(args: argparse.Namespace) -> None:
    from granp.benchmark import run_benchmark
    from granp.progress import say

    models = [m.strip() for m in args.models.split(",") if m.strip()]
    out = run_benchmark(args.data, models, args.out, args.max_minutes_per_model, args.seed, args.ckpt_dir,
                        trainer=_trainer_options(args), log=say, progress=not args.quiet)  # fmt: skip
    print(f"wrote {out / 'benchmark.json'} and {out / 'benchmark.md'}")


def cmd_report(args: argparse.Namespace) -> None:
    from granp.report import write_report

    for path in write_report(args.run, args.benchmark, args.sweep):
        print(f"wrote {path}")


def cmd_plot(args: argparse.Namespace) -> None:
    from pathlib import Path

    from granp.datasets.prepared import PreparedData
    from granp.plots.cases import select_sample
    from granp.runs import load_checkpoint

    ckpt = Path(args.ckpt)
    model = load_checkpoint(ckpt, needs="attention" if args.figure == "attention" else None).model
    split = model.prediction_set(PreparedData(args.data).split(args.split))  # scene context: batches carry it
    title = f"{model.__class__.__name__} ({ckpt.name})"
    out = Path(args.out)
    if args.figure == "calibration":
        from granp.plots.calibration import calibration_data, calibration_figure

        paths = calibration_figure(calibration_data(model, split), out / "calibration", f"{title}, {args.split} split")
    else:
        index = select_sample(split, args.sample, args.case)
        label = args.case if args.sample is None else "sample"
        if args.figure == "uncertainty":
            from granp.plots.uncertainty import uncertainty_figure

            paths = uncertainty_figure(model, split, index, out / f"uncertainty_{label}", f"{title}: {label}")
        else:
            from granp.plots.attention import attention_figure

            paths = attention_figure(model, split, index, out / f"attention_{label}", f"{title}: {label}")
    for path in paths:
        print(f"wrote {path}")


def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got '{text}'") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got '{text}'")
    return values


def cmd_sweep(args: argparse.Namespace) -> None:
    from pathlib import Path

    from granp.progress import say
    from granp.sweep import run_sweep, sweep_figure

    sweep = run_sweep(args.data, args.hidden, args.heads, args.out, args.max_minutes_per_run, args.seed,
                      trainer=_trainer_options(args), log=say, progress=not args.quiet)  # fmt: skip
    for path in sweep_figure(sweep, Path(args.out) / "sweep"):
        print(f"wrote {path}")
    print(f"wrote {Path(args.out) / 'sweep.json'}")


def _add_trainer_arguments(p: argparse.ArgumentParser) -> None:
    """Lightning's hardware options; each overrides the config's (a YAML `trainer:` section or top-level key)."""
    g = p.add_argument_group("hardware and logging (Lightning's Trainer options; default: the config's, else as named)")
    g.add_argument("--accelerator", default=None, help="cpu, gpu, cuda, mps, tpu or auto (default auto)")
    g.add_argument("--devices", default=None, help="number of devices, -1 (all) or indices such as 0,1 (default auto)")
    g.add_argument("--strategy", default=None, help="auto, ddp, ddp_spawn, fsdp, ... (default auto)")
    g.add_argument("--precision", default=None, help="32-true, 16-mixed, bf16-mixed, 64-true, ... (default 32-true)")
    g.add_argument("--num-workers", type=int, default=None, help="data-loader worker processes (default 0)")
    g.add_argument("--deterministic", action=argparse.BooleanOptionalAction, default=None,
                   help="deterministic algorithms (default on; --no-deterministic may be faster on a GPU)")  # fmt: skip
    g.add_argument("--logger", default=None,
                   help="training curves in RUN_DIR/logs: CSV (default) or TensorBoard (pip install 'granp[tensorboard]')")  # fmt: skip


def _trainer_options(args: argparse.Namespace) -> dict:
    from granp.config import TRAINER_KEYS

    return {k: getattr(args, k) for k in TRAINER_KEYS if getattr(args, k) is not None}


class _Parser(argparse.ArgumentParser):
    """Usage errors on one line (`granp train: error: ...`, exit 2); --help still shows the usage."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="granp",
        description="Highway trajectory prediction with calibrated uncertainty (GRANP) and its experiments.",
    )
    parser.add_argument("--version", action="version", version=f"granp {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="SUBCOMMAND")

    p = sub.add_parser(
        "simulate",
        help="simulate highD-format recordings with Eclipse SUMO",
        description="Run Eclipse SUMO on a two-way highway with highD's layout (a 420 m observed window in "
        "the middle of a 2 km road) and write NN_tracks.csv, NN_tracksMeta.csv, NN_recordingMeta.csv and "
        "NN_highway.png per recording, at 25 Hz. --profile sets the traffic: freeflow (constant demand, no bottleneck), "
        "mixed (free flow, demand surges that break down at a lane drop downstream of the window, queues and recovery) "
        "or congested (a standing queue with stop-and-go waves at the lane drop). Recordings of one call differ in "
        "demand unless --flow fixes it. Recordings already finished in --out are kept on a rerun.",
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--recordings", type=_positive_int, default=1, help="number of recordings (default 1)")
    p.add_argument("--minutes", type=_positive_float, default=15.0, help="recorded minutes per recording (default 15)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed; the same seed gives byte-identical files (default 0)")
    p.add_argument("--lanes-per-direction", type=int, choices=(2, 3), default=3, help="lanes per carriageway (default 3)")
    p.add_argument("--profile", choices=("freeflow", "mixed", "congested"), default="mixed", help="traffic profile (default mixed)")
    p.add_argument("--flow", type=_positive_float, default=None, help="base demand in vehicles per hour per direction, overriding the profile's (default: spread over the profile's range)")
    p.add_argument("--workers", type=_positive_int, default=None, help="parallel simulations (default: number of cores)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser(
        "inspect",
        help="print traffic statistics of highD-format recordings",
        description="Validate every recording in DIR and print per recording: vehicles, cars/trucks, duration, "
        "flow per direction (vehicles crossing the window's middle), speed statistics per class, lane changes per "
        "vehicle, median time headway, collisions (pairs of overlapping boxes) and the 99.9th percentile of "
        "|lateral acceleration|.",
    )
    p.add_argument("dir", help="folder holding NN_tracks.csv, NN_tracksMeta.csv, NN_recordingMeta.csv")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.add_argument("--plot", default=None, metavar="OUT.png",
                   help="also draw a time-space diagram (position vs time coloured by speed) per recording and direction")  # fmt: skip
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("convert", help="convert other datasets to highD-format recordings")
    convert = p.add_subparsers(dest="dataset", required=True, metavar="DATASET")
    q = convert.add_parser(
        "ngsim",
        help="NGSIM US-101 / I-80 vehicle trajectories to highD-format recordings",
        description="Convert NGSIM vehicle trajectory files (the original whitespace-separated 18-column files "
        "without header, or the CSV export with its 25-column header) into highD-format recordings at 10 Hz that "
        "inspect, prepare and the API read: one recording per input file and period (per Location in the CSV), "
        "feet to metres, the one-way road as highD's lower carriageway (drivingDirection 2), lanes renumbered "
        "left to right (NGSIM's lane id kept in ngsimLaneId), markings estimated from the data, motorcycles as "
        "Car (class kept in ngsimClass). Writes DIR/conversion.json; all recordings appear or none.",
    )
    q.add_argument("inputs", nargs="+", metavar="INPUT", help="NGSIM trajectory files (.txt or .csv)")
    q.add_argument("--out", required=True, help="output folder (must not exist or be empty)")
    q.add_argument(
        "--smooth",
        action="store_true",
        help="smooth positions (symmetric exponential moving average, 0.5 s, as Thiemann et al. 2008) and derive "
        "speeds and accelerations from them; off by default so numbers compare with the papers",
    )
    q.add_argument(
        "--locations",
        default=None,
        help="CSV Location values to convert, e.g. us-101,i-80,lankershim (default: us-101,i-80; the arterials "
        "lankershim and peachtree are skipped unless named, and then only their northbound tracks are kept)",
    )
    q.set_defaults(func=cmd_convert_ngsim)

    p = sub.add_parser(
        "prepare",
        help="turn highD-format recordings into train/val/test samples (the paper's protocol)",
        description="Resample every recording to 5 Hz and write samples of a 3 s history (16 points) and a 5 s "
        "future (25 points), with the neighbours in the 200 ft x 35 ft grid, manoeuvre labels and ids; split per "
        "recording by vehicle id 70/10/20; z-score statistics from the training split. Recordings already prepared "
        "with the same inputs and options are reused, so an interrupted run resumes.",
    )
    p.add_argument("--highd", required=True, help="folder of highD-format recordings")
    p.add_argument("--out", required=True, help="output folder of the prepared dataset")
    p.add_argument("--recordings", default=None, help="recordings to use, e.g. 1,2,5-9 (default: all)")
    p.add_argument("--stride", type=_positive_int, default=1, help="keep every K-th 5 Hz sample time (default 1)")
    p.add_argument("--workers", type=_positive_int, default=1, help="recordings prepared in parallel (default 1)")
    p.add_argument("--skip-bad", action="store_true", help="skip recordings that fail validation (listed in summary.json)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_prepare)

    p = sub.add_parser(
        "realism",
        help="how predictable a prepared split's traffic is, next to real highD",
        description="Print, for one split of a prepared dataset, the figures that compare its traffic with real "
        "highD: constant-velocity RMSE at 1-5 s (lateral, longitudinal; all samples and by the target's speed at t, "
        "above or below 80 km/h), RMS acceleration over the 3 s histories, RMS speed change v(t) - v(t - 3 s), share "
        "of samples below 80 km/h, brake share (CS-LSTM's label) and lane-change share, with the values measured on "
        "real highD beside them.",
    )
    p.add_argument("prepared", help="prepared dataset folder (from granp prepare)")
    p.add_argument("--split", default="test", choices=("train", "val", "test"), help="split (default test)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=cmd_realism)

    p = sub.add_parser(
        "verify",
        help="check a prepared dataset folder against its summary.json (sizes, SHA-256, structure)",
        description="Check that every file summary.json lists exists with its recorded size and SHA-256 and that the "
        "splits' indices fit the frames. Opening a folder in any other command checks sizes and structure, not hashes.",
    )
    p.add_argument("dir", help="prepared dataset folder (from granp prepare)")
    p.set_defaults(func=cmd_verify)

    p = sub.add_parser(
        "train",
        help="train a model on a prepared dataset",
        description="Train a model with PyTorch Lightning: GRANP by default (Adam, learning rate 5e-4, hidden 64), or "
        "the baseline a config's `model:` names (the paper's settings are in granp/configs/NAME.yaml). Writes "
        "RUN_DIR/config.yaml (the resolved configuration), RUN_DIR/checkpoints/best.ckpt (lowest validation NLL) and "
        "last.ckpt, and CSV logs of loss, NLL, KL and validation metrics in RUN_DIR/logs. Options in --config "
        "(YAML) are overridden by the ones given here.",
    )
    p.add_argument("--data", required=True, help="prepared dataset folder (from granp prepare)")
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--config", default=None, help="YAML file: training options and the model's `options:` (see README)")
    p.add_argument("--max-epochs", type=_positive_int, default=None, help="epochs (default 100)")
    p.add_argument("--max-steps", type=_positive_int, default=None, help="stop after this many optimiser steps")
    p.add_argument("--max-minutes", type=_positive_float, default=None, help="stop after this much training time")
    p.add_argument("--checkpoint-every", type=_positive_int, default=None,
                   help="save the resume point checkpoints/last.ckpt every N steps (default 200), besides every epoch's end")
    p.add_argument("--seed", type=_seed, default=None, help="random seed (default 0)")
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
    _add_trainer_arguments(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser(
        "evaluate",
        help="RMSE, NLL and 95 %% coverage of a model at 1-5 s",
        description="Evaluate a model on a prepared split: RMSE (m), NLL (nats, in metres and in feet) and the share "
        "of ground truth inside the 95 %% ellipse at 1-5 s, averaged per sample and per agent, and by manoeuvre.",
    )
    p.add_argument("--model", required=True, help="cv (constant velocity, no checkpoint) or a trained model's name (granp, ...), with --ckpt")
    p.add_argument("--ckpt", default=None, help="checkpoint of a trained model")
    p.add_argument("--data", required=True, help="prepared dataset folder")
    p.add_argument("--split", default="test", choices=("train", "val", "test"), help="split to evaluate (default test)")
    p.add_argument("--json", default=None, help="write the metrics to this JSON file")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the z samples (default 0)")
    p.add_argument("--ablate", default=None, choices=("deterministic", "latent", "context"),
                   help="GRANP: replace r* (deterministic) or z (latent) by its average over the split's scenes, or take "
                   "each scene's context from another scene (context: the same recording 60 s away)")  # fmt: skip
    p.add_argument("--device", default="auto", help="where a trained model runs: auto (cuda if there is a GPU, else cpu), cpu, cuda, cuda:1, ...")
    p.add_argument("--ego-only", action="store_true", help="only the samples that have an ego (PiP's planning input; "
                   "the nearest grid neighbour whose recorded future is complete)")  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser(
        "ablate",
        help="GRANP's neural process part by part: evaluations with r*, z or the context knocked out",
        description="Evaluate a GRANP checkpoint on a split as it is and with each of --ablate deterministic, latent "
        "and context, and write OUT/ablation.json (the four evaluations) and OUT/ablation.md (NLL at 1-5 s and "
        "what each ablation costs at 5 s).",
    )
    p.add_argument("--ckpt", required=True, help="GRANP checkpoint")
    p.add_argument("--data", required=True, help="prepared dataset folder")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--split", default="test", choices=("train", "val", "test"), help="split to evaluate (default test)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the z samples (default 0)")
    p.set_defaults(func=cmd_ablate)

    p = sub.add_parser(
        "benchmark",
        help="train (or load) and evaluate several models on one prepared dataset: the paper's Table I",
        description="Train each model with the same time budget and seed (or load DIR/NAME.ckpt from --ckpt-dir), "
        "evaluate each on the test split with the same metrics, and write OUT/benchmark.json (one evaluation per "
        "model, as from granp evaluate) and OUT/benchmark.md (RMSE and NLL at 1-5 s, one column per model, best in "
        "bold, 95 %% coverage and inference time per 1000 samples).",
    )
    p.add_argument("--data", required=True, help="prepared dataset folder")
    p.add_argument("--models", default="cv,slstm,cslstm,nlslstm,pip,sgan,granp", help="comma-separated model names")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--max-minutes-per-model", type=_positive_float, default=20.0, help="training budget per model (default 20)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    p.add_argument("--ckpt-dir", default=None, help="load NAME.ckpt from this folder instead of training")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_trainer_arguments(p)
    p.set_defaults(func=cmd_benchmark)

    p = sub.add_parser(
        "report",
        help="write RUN_DIR/report.md: metrics table and figures of a run",
        description="Collect RUN_DIR/eval_*.json (from granp evaluate --json) into the paper's table layout and draw "
        "the predictions of the best checkpoint for a lane-change and a straight-driving test case.",
    )
    p.add_argument("--run", required=True, help="run folder (from granp train)")
    p.add_argument("--benchmark", default=None, help="folder of a granp benchmark, to include its table")
    p.add_argument("--sweep", default=None, help="folder of a granp sweep, to include its figure")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("plot", help="the paper's figures for a checkpoint: uncertainty, attention, calibration")
    plots = p.add_subparsers(dest="figure", required=True, metavar="FIGURE")
    for name, text in (
        ("uncertainty", "Fig. 2: history, prediction, ground truth and the 95 %% region in 3-D (lateral, longitudinal, time)"),
        ("attention", "Fig. 3: the 200 ft x 35 ft grid with the target's three largest GAT attention weights"),
        ("calibration", "reliability diagram (coverage of 50-99 %% ellipses per horizon) and RMSE by manoeuvre"),
    ):
        q = plots.add_parser(name, help=text, description=text + ". Writes PNG and SVG and prints where.")
        q.add_argument("--ckpt", required=True, help="checkpoint")
        q.add_argument("--data", required=True, help="prepared dataset folder")
        q.add_argument("--split", default="test", choices=("train", "val", "test"), help="split (default test)")
        q.add_argument("--out", default="figures", help="output folder (default ./figures)")
        if name != "calibration":
            g = q.add_mutually_exclusive_group()
            g.add_argument("--sample", default=None, help="RECORDING:VEHICLE:FRAME, the ids granp prepare records")
            g.add_argument("--case", default="lane-change", choices=("lane-change", "straight"),
                           help="pick a clear example by manoeuvre label (default lane-change)")  # fmt: skip
        q.set_defaults(func=cmd_plot, sample=None, case=None)

    p = sub.add_parser(
        "sweep",
        help="sensitivity analysis: train and evaluate GRANP for every hidden size x heads",
        description="Train every combination with the same time budget and seed, evaluate each on the test split, "
        "write OUT/sweep.json and Fig. 4 (RMSE and NLL against heads and against hidden size, one line per horizon). "
        "Finished runs are kept on a rerun; an interrupted one resumes.",
    )
    p.add_argument("--data", required=True, help="prepared dataset folder")
    p.add_argument("--hidden", type=_int_list, default=[16, 32, 64, 128], help="hidden sizes (default 16,32,64,128)")
    p.add_argument("--heads", type=_int_list, default=[2, 4, 8], help="attention heads (default 2,4,8)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--max-minutes-per-run", type=_positive_float, default=10.0, help="training budget per run (default 10)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_trainer_arguments(p)
    p.set_defaults(func=cmd_sweep)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except GranpError as exc:
        print(f"granp {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        how = "rerun with --resume" if args.command == "train" else "rerun the same command to resume"
        print(f"granp {args.command}: interrupted; {how}", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
