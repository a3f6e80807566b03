"""`granp inspect`: traffic statistics of highD-format recordings."""

from __future__ import annotations

import argparse
import sys

from granp.commands.args import add_json, add_recordings, required, show


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Validate every recording in --recordings DIR and print per recording: vehicles, cars/trucks, duration, "
        "flow per direction (vehicles crossing the window's middle), speed statistics per class, lane changes per "
        "vehicle, median time headway, collisions (pairs of overlapping boxes) and the 99.9th percentile of "
        "|lateral acceleration|. Reads DIR/NN_tracks.csv, NN_tracksMeta.csv, NN_recordingMeta.csv; writes only "
        "what --json PATH and --plot name."
    )
    add_recordings(p, old_positional=True)
    add_json(p, "the statistics", bare_prints=True)
    p.add_argument("--plot", default=None, metavar="OUT.png",
                   help="also draw a time-space diagram (position vs time coloured by speed) per recording and direction")  # fmt: skip


def run(args: argparse.Namespace) -> None:
    from granp.analysis.inspect import format_stats, recording_stats
    from granp.io.highd import list_recordings, read_recording

    folder = required(args, "recordings", "--recordings")
    stats, recordings = [], []
    for i in list_recordings(folder):
        rec = read_recording(folder, i)
        stats.append(recording_stats(rec))
        if args.plot:  # only then are all recordings held at once
            recordings.append(rec)
    if args.plot:
        from granp.plots.time_space import time_space_figure

        print(f"wrote {time_space_figure(recordings, args.plot)}", file=sys.stderr)
    show({"recordings": stats}, args.json, lambda: "\n".join(format_stats(s) for s in stats))
