"""`granp convert DATASET`: other datasets to highD-format recordings (NGSIM today)."""

from __future__ import annotations

import argparse

from granp.commands.args import add_out, add_subcommand

NGSIM_HELP = "NGSIM US-101 / I-80 vehicle trajectories to highD-format recordings"
NGSIM_DESCRIPTION = (
    "Convert NGSIM vehicle trajectory files (the original whitespace-separated 18-column files "
    "without header, or the CSV export with its 25-column header) into highD-format recordings at 10 Hz that "
    "inspect, prepare and the API read: one recording per input file and period (per Location in the CSV), "
    "feet to metres, the one-way road as highD's lower carriageway (drivingDirection 2), lanes renumbered "
    "left to right (NGSIM's lane id kept in ngsimLaneId), markings estimated from the data, motorcycles as "
    "Car (class kept in ngsimClass). Reads the INPUT files; writes the highD-format recordings and "
    "conversion.json to --out DIR (the --recordings DIR of inspect and prepare); all recordings appear or none."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    q = add_subcommand(p, "dataset", "ngsim", NGSIM_HELP, NGSIM_DESCRIPTION)
    q.add_argument("inputs", nargs="+", metavar="INPUT", help="NGSIM trajectory files (.txt or .csv)")
    add_out(q, "output folder of the recordings (must not exist or be empty)")
    q.add_argument(
        "--smooth",
        action="store_true",
        help="smooth positions (symmetric exponential moving average, 0.5 s, as Thiemann et al. 2008) and derive "
        "speeds and accelerations from them; off by default so numbers compare with the papers",
    )
    q.add_argument(
        "--locations",
        default=None,
        help="CSV Location values to convert, e.g. us-101,i-80,lankershim (default: us-101,i-80; the arterials "
        "lankershim and peachtree are skipped unless named, and then only their northbound tracks are kept)",
    )


def run(args: argparse.Namespace) -> None:
    # NGSIM is the only DATASET so far; a second one dispatches on args.dataset here.
    from granp.io.ngsim_convert import ConvertOptions, convert_ngsim

    locations = tuple(v.strip() for v in args.locations.split(",") if v.strip()) if args.locations else None
    record = convert_ngsim(args.inputs, args.out, ConvertOptions(smooth=args.smooth, locations=locations))
    print(f"wrote {len(record['recordings'])} recording(s) to {args.out}")
