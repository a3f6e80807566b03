"""`granp report`: RUN_DIR/report.md (and report.html), the metrics table and figures of a run."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Collect RUN_DIR/eval_*.json (from granp evaluate --json) into the paper's table layout and draw "
        "the predictions of the best checkpoint for a lane-change and a straight-driving test case."
    )
    p.add_argument("--run", required=True, help="run folder (from granp train)")
    p.add_argument("--benchmark", default=None, help="folder of a granp benchmark, to include its table")
    p.add_argument("--sweep", default=None, help="folder of a granp sweep, to include its figure")


def run(args: argparse.Namespace) -> None:
    from granp.experiments.report import write_report

    for path in write_report(args.run, args.benchmark, args.sweep):
        print(f"wrote {path}")
