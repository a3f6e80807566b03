"""Speed and memory of `granp simulate`.

    python benchmarks/bench_simulate.py

Prints the wall time and peak memory (this process and its children: SUMO and the
worker) for one 15-minute free-flow recording, then the wall time of two 15-minute
recordings with one worker and with two, to show `--recordings N` using both cores, and
of one 15-minute congested recording (the slowest profile: most vehicles on the road).
"""

from __future__ import annotations

import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run(out: Path, recordings: int, workers: int, profile: str = "freeflow") -> float:
    cmd = [sys.executable, "-m", "granp.cli", "simulate", "--out", str(out), "--recordings", str(recordings),
           "--minutes", "15", "--seed", "0", "--workers", str(workers), "--quiet", "--profile", profile]  # fmt: skip
    if profile == "freeflow":
        cmd += ["--flow", "3000"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    work = Path(tempfile.mkdtemp(prefix="granp-bench-sim-"))
    try:
        dt = run(work / "one", 1, 1)
        # Peak resident memory of the largest child process (the worker or SUMO), in MB.
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        rows = sum(1 for _ in (work / "one" / "01_tracks.csv").open()) - 1
        print(f"one 15-minute recording (3000 veh/h per direction): {dt:.1f} s, {rows} rows, peak memory {peak:.0f} MB")
        t1 = run(work / "two_serial", 2, 1)
        t2 = run(work / "two_parallel", 2, 2)
        print(f"two recordings: {t1:.1f} s with 1 worker, {t2:.1f} s with 2 workers (speed-up {t1 / t2:.2f}x)")
        tc = run(work / "congested", 1, 1, "congested")
        rows = sum(1 for _ in (work / "congested" / "01_tracks.csv").open()) - 1
        print(f"one 15-minute congested recording: {tc:.1f} s, {rows} rows")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
