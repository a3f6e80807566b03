"""Speed of the online spread calibration (granp.evaluation.online_calibration) on 30 000 samples.

    python benchmarks/bench_calibration.py

Prints the time of `scale_factors` (the second pass of `granp evaluate --calibrate online`)
for each statistic, on 30 000 predictions of 25 steps: 12 recording-directions, 2.5 minutes
each, 20 targets per second (as a prepared split at --stride 5). Best of three runs.
"""

from __future__ import annotations

import time

import numpy as np

from granp.evaluation.online_calibration import STATISTICS, OnlineCalibration


def main() -> None:
    rng = np.random.default_rng(0)
    n, steps = 30_000, 25
    group = rng.integers(0, 12, n)
    keys = np.stack([group // 2 + 1, group % 2 + 1, rng.integers(0, 150, n) * 5], 1)
    d2 = rng.chisquare(2, (n, steps)) * rng.uniform(0.5, 4.0, (n, 1))
    for statistic in STATISTICS:
        cal = OnlineCalibration(statistic=statistic)
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            cal.scale_factors(d2, keys)
            best = min(best, time.perf_counter() - t0)
        print(f"{statistic}: {best * 1000:.0f} ms for {n} samples x {steps} steps ({n / best:.0f} samples/s)")


if __name__ == "__main__":
    main()
