"""Desired-speed drift: each driver's speed factor wanders around its own mean.

Real drivers do not hold a speed: their chosen speed drifts over tens of seconds (they
look around, talk, notice they are fast or slow). Each vehicle's speed factor follows an
Ornstein-Uhlenbeck process around the factor it was given at departure, advanced every
``period_s`` seconds of simulated time; SUMO's car following then tracks the moving
desired speed, with its own acceleration limits, so speeds and gaps drift smoothly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Drift:
    """Relative speed-factor process of one vehicle class."""

    sd: float  # stationary standard deviation of factor / mean_factor - 1
    tau_s: float  # mean-reversion time
    clip_sd: float = 2.5  # the relative deviation stays within +-clip_sd * sd
    # The desired speed follows the process through a first-order lag of this time
    # constant (0: directly): drivers change their chosen speed smoothly.
    lag_s: float = 0.0


class SpeedFactorDrift:
    """Per-vehicle speed factors, advanced together at each update.

    ``mean_factor`` and ``drift`` map a SUMO vehicle id to its sampled speed factor and
    its class's process. Vehicles are drawn for in sorted id order, so a seed and the same
    set of vehicles on the road give the same factors.
    """

    def __init__(
        self, mean_factor: dict[str, float], drift: dict[str, Drift], rng: np.random.Generator, period_s: float
    ):
        self.mean_factor = mean_factor
        self.drift = drift
        self.rng = rng
        self.period_s = period_s
        self.deviation: dict[str, float] = {}  # relative deviation of the vehicles seen so far
        self.followed: dict[str, float] = {}  # the deviation behind the lag, which the factor takes

    def update(self, ids: list[str]) -> list[tuple[str, float]]:
        """New speed factors of the vehicles ``ids`` now on the road, one ``period_s`` after the last update."""
        ids = sorted(ids)
        noise = self.rng.standard_normal(len(ids))
        out = []
        for vid, z in zip(ids, noise):
            d = self.drift[vid]
            x = self.deviation.get(vid)
            if x is None:  # a new vehicle starts from the stationary distribution
                x = d.sd * z
            else:
                keep = np.exp(-self.period_s / d.tau_s)
                x = keep * x + d.sd * np.sqrt(1 - keep * keep) * z
            x = float(np.clip(x, -d.clip_sd * d.sd, d.clip_sd * d.sd))
            self.deviation[vid] = x
            y = self.followed.get(vid)
            y = x if y is None or d.lag_s == 0 else y + (x - y) * (1 - np.exp(-self.period_s / d.lag_s))
            self.followed[vid] = y
            out.append((vid, self.mean_factor[vid] * (1 + y)))
        return out
