"""`granp realism`: how predictable a prepared split's traffic is, next to real highD."""

from __future__ import annotations

import argparse

from granp.commands.args import add_data, add_json, add_split, required, show


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Print, for one split of a prepared dataset, the figures that compare its traffic with real "
        "highD: constant-velocity RMSE at 1-5 s (lateral, longitudinal; all samples and by the target's speed at t, "
        "above or below 80 km/h), RMS acceleration over the 3 s histories, RMS speed change v(t) - v(t - 3 s), share "
        "of samples below 80 km/h, brake share (CS-LSTM's label) and lane-change share, with the values measured on "
        "real highD beside them. Reads --data DIR; writes only what --json PATH names."
    )
    add_data(p, old_positional=True)
    add_split(p, "split")
    add_json(p, "the figures", bare_prints=True)


def run(args: argparse.Namespace) -> None:
    from granp.analysis.realism import format_realism, realism
    from granp.data.prepared import PreparedData

    result = realism(PreparedData(required(args, "data", "--data")).split(args.split))
    show(result, args.json, lambda: format_realism(result))
