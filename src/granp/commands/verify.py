"""`granp verify`: a prepared dataset folder against its summary.json."""

from __future__ import annotations

import argparse

from granp.commands.args import add_data, required


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Check that every file summary.json lists exists with its recorded size and SHA-256 and that the "
        "splits' indices fit the frames. Opening a folder in any other command checks sizes and structure, not hashes. "
        "Reads --data DIR; writes nothing."
    )
    add_data(p, old_positional=True)


def run(args: argparse.Namespace) -> None:
    from granp.data.prepared import PreparedData

    folder = required(args, "data", "--data")
    data = PreparedData(folder)
    data.verify()
    print(
        f"{folder}: {len(data.summary['files'])} files match summary.json (sizes, SHA-256, structure); data hash {data.sha256[:16]}"
    )
