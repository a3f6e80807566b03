"""Speed and memory of `granp simulate`.

    python benchmarks/bench_simulate.py

Prints the wall time and peak memory (this process and its children: the worker, which
runs SUMO in-process through libsumo) for one 15-minute free-flow recording, then the wall time of two 15-minute
recordings with one worker and with two, to show `--recordings N` using both cores, and
of one 15-minute congested recording (the slowest profile: most vehicles on the road),
and where that recording's time goes: SUMO's own run (from its statistics; it includes
the speed-factor updates between its steps) against the rest of `simulate` (network, demand, reading the floating-car data, smoothing) and
building and writing the highD files.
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


def congested_stages(work: Path) -> None:
    """Time the stages of recording 1 of a 15-minute congested call, run in this process."""
    from granp.io.derive import build_recording
    from granp.io.highd import write_recording
    from granp.sim import simulate
    from granp.sim.recordings import (
        WINDOW_LENGTH_M,
        DatasetConfig,
        recording_flows,
        recording_phases,
        recording_sim_config,
    )

    cfg = DatasetConfig(recordings=1, minutes=15, seed=0, profile="congested")
    sim_cfg = recording_sim_config(cfg, 1, recording_flows(cfg)[0], recording_phases(cfg)[0])
    t0 = time.perf_counter()
    raw = simulate(sim_cfg, work / "stages_sumo")
    t1 = time.perf_counter()
    rec = build_recording(raw.tracks, raw.vehicles, raw.upper_markings, raw.lower_markings, raw.frame_rate,
                          recording_id=1, window_length=WINDOW_LENGTH_M, location_id=0, week_day="Tue")  # fmt: skip
    write_recording(rec, work / "stages_out")
    t2 = time.perf_counter()
    print(f"  its stages: simulate {t1 - t0:.1f} s (SUMO's own run {raw.sumo_seconds:.1f} s), "
          f"building and writing the highD files {t2 - t1:.1f} s")  # fmt: skip


def main() -> None:
    work = Path(tempfile.mkdtemp(prefix="granp-bench-sim-"))
    try:
        dt = run(work / "one", 1, 1)
        # Peak resident memory of the largest child process (the worker, SUMO inside it), in MB.
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        rows = sum(1 for _ in (work / "one" / "01_tracks.csv").open()) - 1
        print(f"one 15-minute recording (3000 veh/h per direction): {dt:.1f} s, {rows} rows, peak memory {peak:.0f} MB")
        t1 = run(work / "two_serial", 2, 1)
        t2 = run(work / "two_parallel", 2, 2)
        print(f"two recordings: {t1:.1f} s with 1 worker, {t2:.1f} s with 2 workers (speed-up {t1 / t2:.2f}x)")
        tc = run(work / "congested", 1, 1, "congested")
        rows = sum(1 for _ in (work / "congested" / "01_tracks.csv").open()) - 1
        print(f"one 15-minute congested recording: {tc:.1f} s, {rows} rows")
        congested_stages(work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
