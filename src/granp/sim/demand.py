"""Heterogeneous vehicle population and platooned Poisson demand for the SUMO run.

All randomness is drawn from one seeded numpy Generator so that a seed fixes
the vehicle types, departure times and desired speeds exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.special import ndtri

from granp.sim.drift import Drift
from granp.sim.network import SPEED_LIMIT

N_CAR_TYPES = 80
N_TRUCK_TYPES = 16


@dataclass(frozen=True)
class Spread:
    """Normal distribution clipped to [low, high]."""

    mean: float
    sd: float
    low: float
    high: float

    def sample(self, rng: np.random.Generator, size: int) -> np.ndarray:
        return np.clip(rng.normal(self.mean, self.sd, size), self.low, self.high)

    def quantile(self, q: np.ndarray) -> np.ndarray:
        """The value at quantile ``q`` of the unclipped normal, clipped (what ``sample`` draws from)."""
        return np.clip(self.mean + self.sd * ndtri(q), self.low, self.high)


# Per-type parameters, named as SUMO's vType attributes except lc_duration
# (seconds), which becomes the lateral speed maxSpeedLat. IDM (Treiber's Intelligent
# Driver Model): accel = a, decel = comfortable b, tau = desired time gap T, minGap =
# s0. Drivers do not hold a speed: each one's desired speed drifts (DRIFT below), which
# is what makes real longitudinal motion hard to extrapolate. (SUMO's EIDM with its
# driving error does that too, but leaves single vehicles crawling at a constant
# 1.6-1.8 m/s downstream of the merge with an empty road ahead, holding the merge's
# discharge for minutes, so that a breakdown is all or nothing; IDM has none:
# docs/experiments/2026-12-15-eidm-crawl-and-scheduled-closures.md.)
# LC2013: lcSpeedGain/lcKeepRight trade overtaking against returning to the right;
# with fluctuating speeds, a smaller lcSpeedGain keeps the lane-change rate near
# highD's, and a keepRight of 0.5 rather than SUMO's 1.2 (drivers stay out a while after
# overtaking) gives 0.106 lane changes per vehicle in the window in free flow, 0.138
# with 1.2. Lorries keep right strongly and, their desired speeds being close, rarely
# find an overtaking worthwhile. Cars' comfortable deceleration b is 1.3 m/s^2:
# drivers brake for the slow traffic of `mixed`'s waves earlier and softer than with 2.0 (IDM brakes
# towards a lower limit ahead as towards a standing obstacle); with 2.0 the fast drivers
# braking for them make the >= 80 km/h extrapolation errors too large (constant-velocity
# RMSE at 5 s of the training splits 7.7 / 8.1 m, seeds 0 / 1, against highD's 5.89).
CAR_SPREADS = {
    "length": Spread(4.6, 0.4, 3.6, 5.6),
    "width": Spread(1.85, 0.08, 1.6, 2.05),
    "accel": Spread(1.8, 0.4, 1.0, 3.0),
    "decel": Spread(1.3, 0.3, 0.9, 2.2),
    "tau": Spread(1.0, 0.25, 0.6, 1.8),
    "minGap": Spread(2.5, 0.5, 1.5, 4.0),
    "lcSpeedGain": Spread(0.6, 0.25, 0.1, 1.5),
    "lcKeepRight": Spread(0.5, 0.2, 0.1, 1.5),
    "lcAssertive": Spread(1.3, 0.2, 1.0, 2.0),
    "lcCooperative": Spread(0.8, 0.2, 0.3, 1.0),
    "lc_duration": Spread(3.5, 0.6, 2.5, 5.0),
}
TRUCK_SPREADS = {
    "length": Spread(14.5, 3.0, 9.0, 18.75),
    "width": Spread(2.5, 0.04, 2.4, 2.6),
    "accel": Spread(0.7, 0.15, 0.4, 1.1),
    "decel": Spread(2.0, 0.3, 1.4, 3.0),
    "tau": Spread(1.4, 0.25, 1.0, 2.2),
    "minGap": Spread(3.0, 0.5, 2.0, 4.5),
    "lcSpeedGain": Spread(0.3, 0.1, 0.1, 0.8),
    "lcKeepRight": Spread(6.0, 2.0, 3.0, 10.0),
    "lcAssertive": Spread(1.0, 0.1, 0.8, 1.2),
    "lcCooperative": Spread(0.9, 0.1, 0.5, 1.0),
    "lc_duration": Spread(4.5, 0.6, 3.5, 6.0),
}
# Desired speeds in km/h, drawn per vehicle. German lorries are limited to
# 80 km/h by law but to about 90 km/h by their governors; drivers choose
# anything between (and a loaded one a little less). Cars on sections without a
# speed limit spread widely.
CAR_DESIRED_SPEED = Spread(135.0, 18.0, 100.0, 200.0)
TRUCK_DESIRED_SPEED = Spread(84.0, 4.0, 74.0, 92.0)

# Each car driver's desired speed drifts around the sampled one (sim/drift.py): a
# deviation of 15 % (sd) with a memory of 10 s. IDM follows its desired speed with a lag
# of a few seconds, so speeds change over 3 s about as much as highD's drivers' do; a
# memory of 5 s made the 1 s extrapolation errors too large (constant-velocity RMSE at
# 1 s, >= 80 km/h, 0.40 m against highD's 0.28), 10 % and 20 s left traffic too regular
# (RMS acceleration 0.34 m/s^2, speed change over 3 s 0.65 m/s, 2 x 5 minutes of `mixed`).
# Lorries hold their governed speed: with a drift they would overtake each other (lane
# changes per slow lorry 0.29 against 0.17). The desired speed follows the process with a lag of 3 s:
# drivers change their chosen speed smoothly, and SUMO brings a car down to a desired
# speed that falls below its speed at once (`mixed`, seed 0: RMSE at 1 s, >= 80 km/h,
# 0.33 m against 0.36-0.37 without the lag, highD 0.28; `freeflow` has less variation with it:
# docs/experiments/2026-12-15-desired-speed-drift-with-idm.md).
DRIFT = {"Car": Drift(sd=0.15, tau_s=10.0, lag_s=3.0), "Truck": Drift(sd=0.0, tau_s=10.0)}

# Vehicles arrive in platoons of geometrically distributed size (Cowan-like
# bunching): without it, headways at low flows are far longer than in highD.
MEAN_PLATOON_SIZE = 3.0
PLATOON_GAP_S = (0.8, 1.6)  # time between the departures of platoon members
# Entry lane of a platoon, rightmost first. Entering all lorries on the right
# lane, as the upstream traffic would have sorted them, keeps the other lanes
# from being blocked by lorries moving right in front of the window.
# Four lanes spread their traffic more evenly, the median lane a little below the middle
# ones as on three lanes.
ENTRY_LANE_SHARES = {2: (0.45, 0.55), 3: (0.30, 0.37, 0.33), 4: (0.22, 0.27, 0.27, 0.24)}
# Upstream traffic has also sorted cars by speed: a car's desired speed is drawn from the
# stratum of the car population that its entry lane carries (the slowest on the right),
# except for this share, drawn from the whole population. Measured in free flow (4 x 4
# minutes): lane changes to the right 0.064 -> 0.037 per vehicle in the window, to the
# left 0.074 -> 0.095 (slow cars entering behind lorries overtake them), lane-change
# share of the training split 8.2 -> 7.4 %.
UNSORTED_CAR_SHARE = 0.3


def sample_types(rng: np.random.Generator) -> pd.DataFrame:
    """One row per vehicle type: id, class and the sampled parameters."""
    tables = []
    for cls, spreads, count in (
        ("Car", CAR_SPREADS, N_CAR_TYPES),
        ("Truck", TRUCK_SPREADS, N_TRUCK_TYPES),
    ):
        # Rounded so that the values written to SUMO are exactly those kept here.
        table = pd.DataFrame({name: s.sample(rng, count) for name, s in spreads.items()}).round(3)
        table.insert(0, "class", cls)
        table.insert(0, "type_id", [f"{cls.lower()}{i:03d}" for i in range(count)])
        tables.append(table)
    return pd.concat(tables, ignore_index=True)


def _lane_shares(n_lanes: int, truck_share: float) -> np.ndarray:
    """Share of a direction's vehicles entering on each lane, rightmost first."""
    shares = np.array(ENTRY_LANE_SHARES[n_lanes])
    # Every truck enters on the right lane, which must carry at least their share.
    if shares[0] < truck_share:
        shares = np.r_[truck_share, shares[1:] * (1 - truck_share) / shares[1:].sum()]
    return shares


def _sorted_car_speeds(
    rng: np.random.Generator, lane: np.ndarray, lane_shares: np.ndarray, truck_share: float
) -> np.ndarray:
    """Desired car speeds (km/h) by entry lane: lane k's cars hold the k-th slowest stratum of cars."""
    car_shares = lane_shares - np.r_[truck_share, np.zeros(len(lane_shares) - 1)]
    bounds = np.r_[0.0, np.cumsum(car_shares)] / car_shares.sum()
    q = bounds[lane] + (bounds[lane + 1] - bounds[lane]) * rng.random(len(lane))
    q = np.where(rng.random(len(lane)) < UNSORTED_CAR_SHARE, rng.random(len(lane)), q)
    return CAR_DESIRED_SPEED.quantile(q)


def demand_rate(flow: float, knots: tuple[tuple[float, float], ...], t: np.ndarray) -> np.ndarray:
    """Demand in veh/h at times t: ``flow`` times the multiplier interpolated between ``knots`` (time s, factor)."""
    if not knots:
        return np.full(len(t), flow)
    times, factors = zip(*knots)
    return flow * np.interp(t, times, factors)


def _platoon_departures(
    rng: np.random.Generator,
    flow: float,
    knots: tuple[tuple[float, float], ...],
    duration: float,
    lane_shares: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Departure times and lanes of vehicles arriving in Poisson-distributed platoons.

    Traffic reaching a motorway section has been bunched by kilometres of
    upstream interactions; our short upstream road cannot form that itself.
    Platoons arrive at the time-varying rate ``demand_rate`` / MEAN_PLATOON_SIZE:
    unit-rate Poisson times mapped through the inverse of the cumulative rate.
    """
    grid = np.arange(0.0, duration + 1.0, 1.0)
    rate = demand_rate(flow, knots, grid) / 3600.0 / MEAN_PLATOON_SIZE
    cumulative = np.r_[0.0, np.cumsum((rate[1:] + rate[:-1]) / 2)]
    total = cumulative[-1]
    if total <= 0:
        return np.empty(0), np.empty(0, dtype=np.int64)
    # Draw comfortably more platoons than expected, then cut at the end time.
    n = int(total + 6 * np.sqrt(total) + 10)
    arrivals = np.cumsum(rng.exponential(1.0, n))
    starts = np.interp(arrivals, cumulative, grid, right=np.inf)
    sizes = rng.geometric(1.0 / MEAN_PLATOON_SIZE, n)
    lanes = rng.choice(len(lane_shares), n, p=lane_shares)
    platoon = np.repeat(np.arange(n), sizes)
    first = np.repeat(np.cumsum(sizes) - sizes, sizes)
    gaps = rng.uniform(*PLATOON_GAP_S, len(platoon))
    gaps[first == np.arange(len(platoon))] = 0.0
    gap_sum = np.cumsum(gaps)
    depart = starts[platoon] + gap_sum - gap_sum[first]
    keep = depart < duration
    return depart[keep], lanes[platoon][keep]


def sample_vehicles(
    rng: np.random.Generator,
    types: pd.DataFrame,
    flows: dict[int, float],
    truck_share: float,
    duration: float,
    n_lanes: int,
    knots: dict[int, tuple[tuple[float, float], ...]] | None = None,
    ramp_share: float = 0.0,
) -> pd.DataFrame:
    """One row per vehicle, sorted by departure; ``flows`` maps direction to veh/h, scaled over time by its knots.

    ``route`` is "" for through traffic; with a ``ramp_share`` (the ramps' demand, see
    ``_add_ramp_traffic``) it is "on" for vehicles from the on-ramp and "off" for those
    taking the off-ramp.
    """
    lane_shares = _lane_shares(n_lanes, truck_share)
    parts = []
    for direction, flow in flows.items():
        depart, lane = _platoon_departures(rng, flow, (knots or {}).get(direction, ()), duration, lane_shares)
        parts.append(pd.DataFrame({"direction": direction, "depart": depart, "lane": lane}))
    vehicles = pd.concat(parts, ignore_index=True)
    vehicles = vehicles.sort_values(["depart", "direction"], kind="stable", ignore_index=True)
    n = len(vehicles)
    on_right_lane = vehicles["lane"].to_numpy() == 0
    is_truck = on_right_lane & (rng.random(n) < truck_share / lane_shares[0])
    car_types = types.index[types["class"] == "Car"].to_numpy()
    truck_types = types.index[types["class"] == "Truck"].to_numpy()
    type_row = np.where(is_truck, rng.choice(truck_types, n), rng.choice(car_types, n))
    car_kmh = _sorted_car_speeds(rng, vehicles["lane"].to_numpy(), lane_shares, truck_share)
    desired_kmh = np.where(is_truck, TRUCK_DESIRED_SPEED.sample(rng, n), car_kmh)
    vehicles = _with_types(vehicles, types, type_row, desired_kmh)
    vehicles["route"] = ""
    if ramp_share > 0:
        vehicles = _add_ramp_traffic(
            rng, vehicles, types, flows, truck_share, duration, knots or {}, ramp_share, lane_shares[0]
        )
    vehicles.insert(3, "sumo_id", [f"v{i:06d}" for i in range(len(vehicles))])
    return vehicles


def _with_types(vehicles: pd.DataFrame, types: pd.DataFrame, type_row: np.ndarray, desired_kmh: np.ndarray):
    chosen = types.loc[type_row].reset_index(drop=True)
    for column in ("type_id", "class", "length", "width"):
        vehicles[column] = chosen[column]
    # Rounded as written to SUMO, so that the drift moves around exactly the departure factor.
    vehicles["speed_factor"] = (desired_kmh / 3.6 / SPEED_LIMIT).round(4)
    return vehicles


def _add_ramp_traffic(
    rng: np.random.Generator,
    vehicles: pd.DataFrame,
    types: pd.DataFrame,
    flows: dict[int, float],
    truck_share: float,
    duration: float,
    knots: dict[int, tuple[tuple[float, float], ...]],
    share: float,
    outer_lane_share: float,
) -> pd.DataFrame:
    """Through traffic with a ``share`` of it leaving by the off-ramp, and the on-ramp's own traffic.

    The on-ramp brings ``share`` times each direction's demand (in platoons, following
    its demand over time) and the same number of through vehicles leave: the road
    downstream of the exit carries the demand it carries without ramps, so a profile's
    bottleneck sees the load it is made for. Vehicles from the on-ramp do not take the
    next exit (that would be a weave through every lane in a few hundred metres). Their
    lorries are ``truck_share`` of them and their cars' desired speeds are drawn from
    the whole car population, since no lane has sorted them.
    """
    # Drivers taking the exit keep to the outer lane from its first signs, kilometres
    # upstream: they are drawn from the vehicles entering on it. Drawn from every lane,
    # those on the median lanes fail to cross the dense lanes in time, stop at the
    # deceleration lane's end and jam the carriageway.
    outer = vehicles["lane"].to_numpy() == 0
    vehicles.loc[outer & (rng.random(len(vehicles)) < share / outer_lane_share), "route"] = "off"
    parts = []
    for direction, flow in flows.items():
        depart, _ = _platoon_departures(rng, flow * share, knots.get(direction, ()), duration, np.ones(1))
        parts.append(pd.DataFrame({"direction": direction, "depart": depart, "lane": 0}))
    ramp = pd.concat(parts, ignore_index=True)
    n = len(ramp)
    is_truck = rng.random(n) < truck_share
    car_types = types.index[types["class"] == "Car"].to_numpy()
    truck_types = types.index[types["class"] == "Truck"].to_numpy()
    type_row = np.where(is_truck, rng.choice(truck_types, n), rng.choice(car_types, n))
    desired_kmh = np.where(is_truck, TRUCK_DESIRED_SPEED.sample(rng, n), CAR_DESIRED_SPEED.quantile(rng.random(n)))
    ramp = _with_types(ramp, types, type_row, desired_kmh)
    ramp["route"] = "on"
    merged = pd.concat([vehicles, ramp], ignore_index=True)
    return merged.sort_values(["depart", "direction", "route"], kind="stable", ignore_index=True)
