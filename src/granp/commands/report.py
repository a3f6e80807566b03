"""`granp report`: RUN/report.md and RUN/report.html, the metrics table and figures of a run."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Collect a run's evaluations into the paper's table layout and draw the predictions of its best "
        "checkpoint for a lane-change and a straight-driving test case, and its reliability diagram. Reads "
        "RUN/eval_*.json (from granp evaluate --json RUN/eval_NAME.json), RUN/checkpoints/best.ckpt (the model "
        "is read from it) and RUN/run.json (the data folder); with --benchmark DIR/--sweep DIR also their "
        "benchmark.json/sweep.json and figures. Writes RUN/report.md, the self-contained RUN/report.html and "
        "RUN/figures/. The figures are drawn on the CPU."
    )
    p.add_argument("--run", required=True, metavar="RUN", help="run folder (from granp train)")
    p.add_argument("--benchmark", default=None, metavar="DIR", help="folder of a granp benchmark, to include its table")
    p.add_argument("--sweep", default=None, metavar="DIR", help="folder of a granp sweep, to include its figure")


def run(args: argparse.Namespace) -> None:
    from granp.experiments.report import write_report

    for path in write_report(args.run, args.benchmark, args.sweep):
        print(f"wrote {path}")
