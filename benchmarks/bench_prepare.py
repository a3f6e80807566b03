"""Speed, memory and size of `granp prepare` and of the loader.

    python benchmarks/bench_prepare.py [--highd DIR]

Without --highd it simulates one 15-minute recording first (seed 0, default flow).
Prints: rows, seconds and peak memory to prepare one recording in one process,
prepared size against the tracks CSV, the extrapolation to the full highD dataset
(about 45 M rows; time scales with rows, as every step is linear in them), and the
loader's samples per second on one core.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HIGHD_ROWS = 45_000_000


def _dir_bytes(path: Path, exclude: str = "parts") -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file() and exclude not in p.parts)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--highd", type=Path, default=None)
    ap.add_argument("--child", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args.child:  # measured in a fresh process so peak RSS is prepare's own
        from granp.data.preparation import prepare

        t0 = time.perf_counter()
        prepare(args.highd, args.child, recordings=[1], log=lambda *_: None)
        dt = time.perf_counter() - t0
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(json.dumps({"seconds": dt, "peak_mb": peak_mb}))
        return

    work = Path(tempfile.mkdtemp(prefix="granp-bench-prepare-"))
    try:
        highd = args.highd
        if highd is None:
            highd = work / "highd"
            subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "granp.cli",
                    "simulate",
                    "--out",
                    str(highd),
                    "--minutes",
                    "15",
                    "--seed",
                    "0",
                    "--flow",
                    "3000",
                    "--quiet",
                ],  # fmt: skip
                check=True,
            )
        out = work / "prep"
        res = subprocess.run(
            [sys.executable, __file__, "--highd", str(highd), "--child", str(out)],
            check=True,
            capture_output=True,
            text=True,
        )
        m = json.loads(res.stdout.strip().splitlines()[-1])
        summary = json.loads((out / "summary.json").read_text())
        rows = summary["inputs"][0]["tracks_rows"]
        csv_bytes = summary["inputs"][0]["tracks_bytes"]
        prepared = _dir_bytes(out)
        print(
            f"prepare: {rows} rows in {m['seconds']:.2f} s ({rows / m['seconds']:.0f} rows/s), peak memory {m['peak_mb']:.0f} MB"
        )
        print(
            f"size: prepared {prepared / 1e6:.1f} MB vs tracks CSV {csv_bytes / 1e6:.1f} MB (ratio {prepared / csv_bytes:.2f})"
        )
        est = HIGHD_ROWS / rows * m["seconds"]
        print(f"full highD (~{HIGHD_ROWS / 1e6:.0f} M rows), one process: about {est / 60:.1f} min (linear in rows)")

        import torch

        from granp.data.loaders import make_loader
        from granp.data.prepared import PreparedData

        torch.set_num_threads(1)
        split = PreparedData(out).split("train")
        loader = make_loader(split, batch_size=256, shuffle=True, seed=0)
        n, t0 = 0, time.perf_counter()
        for _ in range(3):
            for batch in loader:
                n += len(batch["hist"])
        dt = time.perf_counter() - t0
        print(f"loader: {n / dt:.0f} samples/s on one core (batch 256, {len(split)} training samples x 3 epochs)")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
