"""The `granp` command: wires the subcommands of granp.commands and turns errors into exit codes."""

from __future__ import annotations

import argparse
import sys

from granp import __version__
from granp.commands import (
    ablate,
    benchmark,
    convert,
    evaluate,
    export,
    inspect,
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
    ("train", "train a model on a prepared dataset", train),
    ("evaluate", "RMSE, NLL and 95 %% coverage of a model at 1-5 s", evaluate),
    ("ablate", "GRANP's neural process part by part: evaluations with r*, z or the context knocked out", ablate),
    (
        "benchmark",
        "train (or load) and evaluate several models on one prepared dataset: the paper's Table I",
        benchmark,
    ),
    ("report", "write RUN_DIR/report.md: metrics table and figures of a run", report),
    ("plot", "the paper's figures for a checkpoint: uncertainty, attention, calibration", plot),
    ("sweep", "sensitivity analysis: train and evaluate GRANP for every hidden size x heads", sweep),
    ("export", "write a trained model to one ONNX file that onnxruntime runs", export),
)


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
