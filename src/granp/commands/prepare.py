"""`granp prepare`: highD-format recordings to train/val/test samples (the paper's protocol)."""

from __future__ import annotations

import argparse

from granp.commands.args import positive_int


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Resample every recording to 5 Hz and write samples of a 3 s history (16 points) and a 5 s "
        "future (25 points), with the neighbours in the 200 ft x 35 ft grid, manoeuvre labels and ids; split per "
        "recording by vehicle id 70/10/20; z-score statistics from the training split. Recordings already prepared "
        "with the same inputs and options are reused, so an interrupted run resumes."
    )
    p.add_argument("--highd", required=True, help="folder of highD-format recordings")
    p.add_argument("--out", required=True, help="output folder of the prepared dataset")
    p.add_argument("--recordings", default=None, help="recordings to use, e.g. 1,2,5-9 (default: all)")
    p.add_argument("--stride", type=positive_int, default=1, help="keep every K-th 5 Hz sample time (default 1)")
    p.add_argument("--workers", type=positive_int, default=1, help="recordings prepared in parallel (default 1)")
    p.add_argument(
        "--skip-bad", action="store_true", help="skip recordings that fail validation (listed in summary.json)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> None:
    from granp.core.progress import say
    from granp.core.protocol import Protocol
    from granp.data.preparation import parse_recording_list, prepare

    ids = parse_recording_list(args.recordings) if args.recordings else None
    summary = prepare(
        args.highd,
        args.out,
        ids,
        Protocol(stride=args.stride),
        workers=args.workers,
        skip_bad=args.skip_bad,
        log=say,
        progress=not args.quiet,
    )
    for name, s in summary["splits"].items():
        print(
            f"{name:5s}: {s['n_samples']} samples, {s['n_vehicles']} vehicles, "
            f"lane changes {100 * s['lane_change_share']:.1f} %, braking {100 * s['brake_share']:.1f} %"
        )
    if summary["skipped"]:
        print("skipped: " + ", ".join(f"{r['recording']:02d}" for r in summary["skipped"]))
    print(f"wrote {args.out}")
