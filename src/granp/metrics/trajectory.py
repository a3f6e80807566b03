"""RMSE, NLL and 95 % coverage at 1-5 s, per sample and per agent, and by manoeuvre.

A prediction is anything with `.mean` [B, T, 2] (the point prediction, metres),
`.nll(y)` [B, T] (nats, metres) and `.inside(y)` [B, T] (inside its 95 % region).

The accumulators are torchmetrics Metrics with list states ("cat"): under several
processes (DDP) `compute()` gathers every process's samples first, so each process
gets the figures of the whole split.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torchmetrics

from granp.core.protocol import FT, LAT_KEEP, LON_BRAKE

HORIZONS_S = [1, 2, 3, 4, 5]
MANEUVERS = ("lane_keep", "lane_change")  # the lateral groups of `by_maneuver`, by the truth's lateral manoeuvre
# `by_maneuver` also has "braking": the samples whose future brakes (CS-LSTM's longitudinal class), any lateral one.
GROUPS = (*MANEUVERS, "braking")
NATS_M_TO_FT = 2 * math.log(1 / FT)  # NLL_ft = NLL_m + 2 ln(1 / 0.3048)


def horizon_steps(rate_hz: int = 5) -> list[int]:
    """Future indices of the horizons: 4, 9, 14, 19, 24 at 5 Hz."""
    return [h * rate_hz - 1 for h in HORIZONS_S]


def squared_error(pred, fut: torch.Tensor, steps: list[int]) -> torch.Tensor:
    """Squared distance of the point prediction from the truth at `steps`, [B, len(steps)], float64."""
    return ((pred.mean[:, steps] - fut[:, steps]) ** 2).sum(-1).double()


class SampleStates(torchmetrics.Metric):
    """A Metric whose states are per-sample tensors, concatenated across batches and processes."""

    full_state_update = False

    def __init__(self, names: tuple[str, ...]):
        super().__init__()
        self.names = names
        for name in names:
            self.add_state(name, default=[], dist_reduce_fx="cat")

    def _append(self, **values: torch.Tensor) -> None:
        for name, value in values.items():
            getattr(self, name).append(value.detach())

    def arrays(self) -> dict[str, np.ndarray]:
        """Every state as one numpy array over all samples seen (after the processes' gather)."""
        out = {}
        for name in self.names:
            value = getattr(self, name)  # a list before the gather, one tensor after it
            value = torch.cat(value) if isinstance(value, list) else value
            out[name] = value.cpu().numpy()
        return out


class TrajectoryMetrics(SampleStates):
    """Accumulates per-sample errors at the horizons; `compute()` averages them."""

    def __init__(self, rate_hz: int = 5):
        super().__init__(("sq_err", "nll", "inside", "agent", "lat", "lon"))
        self.steps = horizon_steps(rate_hz)

    @torch.no_grad()
    def update(self, pred, fut: torch.Tensor, batch: dict) -> None:
        s = self.steps
        self._append(sq_err=squared_error(pred, fut, s), nll=pred.nll(fut)[:, s].double(), inside=pred.inside(fut)[:, s],
                     agent=torch.stack([batch["recording"], batch["vehicle"]], -1), lat=batch["lat_label"],
                     lon=batch["lon_label"])  # fmt: skip

    def compute(self) -> dict:
        a = self.arrays()
        sq, nll, inside, agent, lat, lon = (a[k] for k in self.names)
        out = _summary(sq, nll, inside)
        _, groups = np.unique(agent, axis=0, return_inverse=True)
        groups = groups.ravel()
        per_agent = [np.stack([np.bincount(groups, x[:, h]) / np.bincount(groups) for h in range(len(self.steps))], 1)
                     for x in (sq, nll, inside.astype(np.float64))]  # fmt: skip
        out["agent"] = {**_summary(*per_agent), "n_agents": int(groups.max() + 1)}
        out["by_maneuver"] = {
            name: _summary(sq[sel], nll[sel], inside[sel])
            for name, sel in zip(GROUPS, (lat == LAT_KEEP, lat != LAT_KEEP, lon == LON_BRAKE))
        }
        return out


def _summary(sq: np.ndarray, nll: np.ndarray, inside: np.ndarray) -> dict:
    if len(sq) == 0:
        return {"n_samples": 0}
    nll_m = nll.mean(0)
    return {
        "n_samples": int(len(sq)),
        "rmse_m": np.sqrt(sq.mean(0)).round(4).tolist(),
        "nll_nats_m": nll_m.round(4).tolist(),
        "nll_nats_ft": (nll_m + NATS_M_TO_FT).round(4).tolist(),
        "coverage95": inside.mean(0).round(4).tolist(),
    }
