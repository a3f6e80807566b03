"""`granp realism`: how predictable a prepared split's traffic is, next to real highD."""

from __future__ import annotations

import argparse
import json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Print, for one split of a prepared dataset, the figures that compare its traffic with real "
        "highD: constant-velocity RMSE at 1-5 s (lateral, longitudinal; all samples and by the target's speed at t, "
        "above or below 80 km/h), RMS acceleration over the 3 s histories, RMS speed change v(t) - v(t - 3 s), share "
        "of samples below 80 km/h, brake share (CS-LSTM's label) and lane-change share, with the values measured on "
        "real highD beside them."
    )
    p.add_argument("prepared", help="prepared dataset folder (from granp prepare)")
    p.add_argument("--split", default="test", choices=("train", "val", "test"), help="split (default test)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")


def run(args: argparse.Namespace) -> None:
    from granp.analysis.realism import format_realism, realism
    from granp.data.prepared import PreparedData

    result = realism(PreparedData(args.prepared).split(args.split))
    print(json.dumps(result, indent=2) if args.json else format_realism(result))
