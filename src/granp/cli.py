"""The `granp` command: wires the subcommands of granp.commands and turns errors into exit codes."""

from __future__ import annotations

import argparse
import sys

from granp import __version__
from granp.commands import (
    ablate,
    benchmark,
    checkpoint,
    convert,
    evaluate,
    export,
    inspect,
    models,
    plot,
    prepare,
    realism,
    report,
    simulate,
    sweep,
    train,
    verify,
)
from granp.core.errors import GranpError

# (name, one-line help, module with add_arguments(parser) and run(args)), in the order `granp --help` lists them.
COMMANDS = (
    ("simulate", "simulate highD-format recordings with Eclipse SUMO", simulate),
    ("inspect", "print traffic statistics of highD-format recordings", inspect),
    ("convert", "convert other datasets to highD-format recordings", convert),
    ("prepare", "turn highD-format recordings into train/val/test samples (the paper's protocol)", prepare),
    ("realism", "how predictable a prepared split's traffic is, next to real highD", realism),
    ("verify", "check a prepared dataset folder against its summary.json (sizes, SHA-256, structure)", verify),
    ("models", "every model: name, one line, packaged config, needs training, has a likelihood", models),
    ("train", "train a model on a prepared dataset (--model NAME, default granp)", train),
    ("evaluate", "RMSE, NLL and 95 %% coverage of a model at 1-5 s", evaluate),
    ("ablate", "GRANP's neural process part by part: evaluations with r*, z or the context knocked out", ablate),
    ("plot", "the paper's figures for a checkpoint: uncertainty, attention, calibration", plot),
    (
        "benchmark",
        "train (or load) and evaluate several models on one prepared dataset: the paper's Table I",
        benchmark,
    ),
    ("sweep", "sensitivity analysis: train and evaluate GRANP for every hidden size x heads", sweep),
    ("report", "write RUN/report.md and RUN/report.html: metrics table and figures of a run", report),
    ("export", "write a trained model to one ONNX file that onnxruntime runs", export),
    ("checkpoint", "checkpoint tools: strip (a checkpoint without its optimiser state)", checkpoint),
)

EPILOG = (
    "The same names everywhere: --recordings DIR is a folder of highD-format recordings, --data DIR a prepared "
    "folder (from granp prepare), --ckpt FILE a checkpoint, --run DIR a run folder (from granp train); what a "
    "command writes is --out; --json PATH writes JSON to PATH and --json - prints it. Every command that runs a "
    "model takes --accelerator and --devices. Old spellings (prepare --highd, the positional folder of inspect, "
    "realism and verify, simulate --recordings N, evaluate --device, the model name slstm_ar) work for this "
    "version and say on stderr what replaced them. granp SUBCOMMAND --help describes every option."
)


class _Parser(argparse.ArgumentParser):
    """Usage errors on one line (`granp train: error: ...`, exit 2); --help still shows the usage."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="granp",
        description="Highway trajectory prediction with calibrated uncertainty (GRANP) and its experiments.",
        epilog=EPILOG,
    )
    parser.add_argument("--version", action="version", version=f"granp {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="SUBCOMMAND")
    for name, text, module in COMMANDS:
        p = sub.add_parser(name, help=text)
        module.add_arguments(p)
        p.set_defaults(func=module.run)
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
