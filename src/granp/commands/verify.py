"""`granp verify`: a prepared dataset folder against its summary.json."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Check that every file summary.json lists exists with its recorded size and SHA-256 and that the "
        "splits' indices fit the frames. Opening a folder in any other command checks sizes and structure, not hashes."
    )
    p.add_argument("dir", help="prepared dataset folder (from granp prepare)")


def run(args: argparse.Namespace) -> None:
    from granp.data.prepared import PreparedData

    data = PreparedData(args.dir)
    data.verify()
    print(
        f"{args.dir}: {len(data.summary['files'])} files match summary.json (sizes, SHA-256, structure); data hash {data.sha256[:16]}"
    )
