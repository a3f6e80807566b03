"""`granp plot FIGURE`: the paper's figures for a checkpoint."""

from __future__ import annotations

import argparse

from granp.commands.args import (
    add_ckpt,
    add_data,
    add_inference_arguments,
    add_out,
    add_split,
    add_subcommand,
    inference_device,
)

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
    for name, text in FIGURES:
        writes = "calibration" if name == "calibration" else f"{name}_CASE_RECORDING-VEHICLE-FRAME"
        model = "a model with graph attention: granp or granp-paper" if name == "attention" else "any trained model"
        q = add_subcommand(p, "figure", name, text, f"{text.replace('%%', '%')}. Reads --ckpt FILE ({model}) and "
                           f"--data DIR; writes OUT/{writes}.png and .svg and prints where.")  # fmt: skip
        add_ckpt(q)
        add_data(q)
        add_split(q, "split")
        add_out(q, "output folder (default ./figures)", default="figures")
        add_inference_arguments(q)
        if name != "calibration":
            g = q.add_mutually_exclusive_group()
            g.add_argument("--sample", default=None, help="RECORDING:VEHICLE:FRAME, the ids granp prepare records")
            g.add_argument("--case", default="lane-change", choices=("lane-change", "straight"),
                           help="pick a clear example by manoeuvre label (default lane-change)")  # fmt: skip
        q.set_defaults(sample=None, case=None)


def run(args: argparse.Namespace) -> None:
    from pathlib import Path

    from granp.core.devices import OnDevice
    from granp.data.prepared import PreparedData
    from granp.plots.cases import select_sample
    from granp.training.checkpoints import load_checkpoint

    ckpt, device = Path(args.ckpt), inference_device(args)
    net = load_checkpoint(ckpt, needs_graph_attention=args.figure == "attention", device=device).model
    model = net if device.type == "cpu" else OnDevice(net, device)  # the figures take CPU batches and results
    split = model.prediction_set(PreparedData(args.data).split(args.split))  # scene context: batches carry it
    title = f"{net.__class__.__name__} ({ckpt.name})"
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
