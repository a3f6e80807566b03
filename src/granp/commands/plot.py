"""`granp plot FIGURE`: the paper's figures for a checkpoint."""

from __future__ import annotations

import argparse

# Help texts go through %-formatting (hence %%), descriptions are printed as they are.
FIGURES = (
    (
        "uncertainty",
        "Fig. 2: history, prediction, ground truth and the 95 %% region in 3-D (lateral, longitudinal, time)",
    ),
    ("attention", "Fig. 3: the 200 ft x 35 ft grid with the target's three largest GAT attention weights"),
    ("calibration", "reliability diagram (coverage of 50-99 %% ellipses per horizon) and RMSE by manoeuvre"),
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    plots = p.add_subparsers(dest="figure", required=True, metavar="FIGURE")
    for name, text in FIGURES:
        q = plots.add_parser(
            name, help=text, description=text.replace("%%", "%") + ". Writes PNG and SVG and prints where."
        )
        q.add_argument("--ckpt", required=True, help="checkpoint")
        q.add_argument("--data", required=True, help="prepared dataset folder")
        q.add_argument("--split", default="test", choices=("train", "val", "test"), help="split (default test)")
        q.add_argument("--out", default="figures", help="output folder (default ./figures)")
        if name != "calibration":
            g = q.add_mutually_exclusive_group()
            g.add_argument("--sample", default=None, help="RECORDING:VEHICLE:FRAME, the ids granp prepare records")
            g.add_argument("--case", default="lane-change", choices=("lane-change", "straight"),
                           help="pick a clear example by manoeuvre label (default lane-change)")  # fmt: skip
        q.set_defaults(sample=None, case=None)


def run(args: argparse.Namespace) -> None:
    from pathlib import Path

    from granp.data.prepared import PreparedData
    from granp.plots.cases import select_sample
    from granp.training.checkpoints import load_checkpoint

    ckpt = Path(args.ckpt)
    model = load_checkpoint(ckpt, needs_graph_attention=args.figure == "attention").model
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
