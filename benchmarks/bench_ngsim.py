"""Speed and memory of `granp convert ngsim` followed by `granp prepare`.

    python benchmarks/bench_ngsim.py [--sim DIR] [--layout raw|csv|both]

Without --sim it simulates four 20-minute recordings first (seed 0, 3200 veh/h per
direction, one worker). Each direction of each recording becomes one period of
one-way 10 Hz traffic in NGSIM's layout: one whitespace file per period ('raw'), or
all periods in one CSV export with two Locations and Global_Time an hour apart
('csv'; vehicle ids repeat across periods, as in NGSIM). Each layout is converted and
prepared in a fresh process (one worker); prints rows, wall seconds per stage, CPU seconds, peak
memory (after converting, and in all: prepare holds every recording's 5 Hz states), and the extrapolation to the full NGSIM US-101 + I-80 (about 11 M rows; every
stage is linear in rows).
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

NGSIM_ROWS = 11_000_000
TARGET_S = 300.0


def write_inputs(sim: Path, work: Path) -> dict[str, list[Path]]:
    import pandas as pd

    from granp.io.highd import list_recordings, read_recording
    from granp.io.ngsim_writer import DEFAULT_START_MS, ngsim_rows, one_way_10hz, write_ngsim

    raw_files, parts = [], []
    for rec_id in list_recordings(sim):
        rec = read_recording(sim, rec_id)
        for direction in (2, 1):
            start = DEFAULT_START_MS + len(parts) * 3_600_000
            rows = ngsim_rows(one_way_10hz(rec, direction, recording_id=len(parts) + 1), start_ms=start)
            path = write_ngsim(rows, work / "raw" / f"trajectories-{len(parts) + 1:02d}.txt", "raw")
            raw_files.append(path)
            rows["Location"] = ("i-80", "us-101")[len(parts) % 2]
            parts.append(rows)
    csv_path = write_ngsim(pd.concat(parts, ignore_index=True), work / "csv" / "ngsim.csv", "csv")
    return {"raw": raw_files, "csv": [csv_path]}


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def child(inputs: list[Path], out: Path) -> None:
    from granp.data.preparation import prepare
    from granp.io.ngsim_convert import convert_ngsim

    t0, c0 = time.perf_counter(), _cpu_s()
    record = convert_ngsim(inputs, out / "highd", log=lambda *_: None)
    t1 = time.perf_counter()
    convert_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    summary = prepare(out / "highd", out / "prep", log=lambda *_: None)
    t2, c2 = time.perf_counter(), _cpu_s()
    rows = sum(r["tracks_rows"] for r in summary["inputs"])
    samples = sum(s["n_samples"] for s in summary["splits"].values())
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"convert_s": t1 - t0, "prepare_s": t2 - t1, "cpu_s": c2 - c0, "rows": rows, "samples": samples,
                      "recordings": len(record["recordings"]), "convert_peak_mb": convert_mb, "peak_mb": peak_mb}))  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sim", type=Path, default=None, help="highD-format simulated recordings to use")
    ap.add_argument("--layout", choices=("raw", "csv", "both"), default="both")
    ap.add_argument("--child", nargs="+", type=Path, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--write", nargs=2, type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child[1:], args.child[0])
        return
    if args.write:  # in its own process: Linux keeps a parent's peak RSS in ru_maxrss across exec
        print(json.dumps({k: [str(p) for p in v] for k, v in write_inputs(*args.write).items()}))
        return

    work = Path(tempfile.mkdtemp(prefix="granp-bench-ngsim-"))
    try:
        sim = args.sim
        if sim is None:
            sim = work / "sim"
            subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "granp.cli",
                    "simulate",
                    "--out",
                    str(sim),
                    "--recordings",
                    "4",
                    "--minutes",
                    "20",
                    "--flow",
                    "3200",
                    "--seed",
                    "0",
                    "--workers",
                    "1",
                    "--quiet",
                ],  # fmt: skip
                check=True,
            )
        res = subprocess.run(
            [sys.executable, __file__, "--write", str(sim), str(work)], check=True, capture_output=True, text=True
        )
        inputs = {k: [Path(p) for p in v] for k, v in json.loads(res.stdout.strip().splitlines()[-1]).items()}
        for layout in ("raw", "csv") if args.layout == "both" else (args.layout,):
            out = work / f"out_{layout}"
            res = subprocess.run(
                [sys.executable, __file__, "--child", str(out), *map(str, inputs[layout])],
                check=True, capture_output=True, text=True,
            )  # fmt: skip
            m = json.loads(res.stdout.strip().splitlines()[-1])
            total = m["convert_s"] + m["prepare_s"]
            in_mb = sum(p.stat().st_size for p in inputs[layout]) / 1e6
            print(
                f"{layout}: {len(inputs[layout])} file(s), {in_mb:.0f} MB, {m['rows']} rows -> {m['recordings']} recordings, "
                f"{m['samples']} samples; convert {m['convert_s']:.1f} s + prepare {m['prepare_s']:.1f} s = {total:.1f} s "
                f"({m['rows'] / total:.0f} rows/s), peak memory {m['convert_peak_mb']:.0f} MB converting, {m['peak_mb']:.0f} MB in all"
            )
            est = NGSIM_ROWS / m["rows"] * total
            verdict = "within" if est <= TARGET_S else "OVER"
            cpu_est = NGSIM_ROWS / m["rows"] * m["cpu_s"]
            print(
                f"  CPU time {m['cpu_s']:.1f} s (the wall time of an otherwise idle core; wall above CPU means a busy machine)"
            )
            print(
                f"  full NGSIM US-101 + I-80 (~{NGSIM_ROWS / 1e6:.0f} M rows): about {est / 60:.1f} min wall as measured, "
                f"{cpu_est / 60:.1f} min of CPU ({verdict} the 5-minute target as measured)"
            )
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
