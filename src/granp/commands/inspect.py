"""`granp inspect`: traffic statistics of highD-format recordings."""

from __future__ import annotations

import argparse
import json
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Validate every recording in DIR and print per recording: vehicles, cars/trucks, duration, "
        "flow per direction (vehicles crossing the window's middle), speed statistics per class, lane changes per "
        "vehicle, median time headway, collisions (pairs of overlapping boxes) and the 99.9th percentile of "
        "|lateral acceleration|."
    )
    p.add_argument("dir", help="folder holding NN_tracks.csv, NN_tracksMeta.csv, NN_recordingMeta.csv")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.add_argument("--plot", default=None, metavar="OUT.png",
                   help="also draw a time-space diagram (position vs time coloured by speed) per recording and direction")  # fmt: skip


def run(args: argparse.Namespace) -> None:
    from granp.analysis.inspect import format_stats, recording_stats
    from granp.io.highd import list_recordings, read_recording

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
