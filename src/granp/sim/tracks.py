"""SUMO's floating-car output to highD-like tracks: lateral positions smoothed into S-shaped lane changes with a slow wander inside the lane, vehicles numbered as they enter."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from scipy.ndimage import gaussian_filter1d

from granp.sim.network import WINDOW_LENGTH, RoadLayout

FRAME_RATE = 25
# SUMO's continuous lane change moves vehicles sideways at constant speed; the
# smoothing rounds the kinks into S-curves like those of real drivers.
LATERAL_SMOOTHING_S = 0.8
# SUMO keeps a car exactly on its lane's centre line; real drivers wander within the
# lane. A slow random lateral offset (Gaussian-filtered noise, before the smoothing)
# makes lane keeping as imperfectly predictable as in highD. A time scale of 1.5 s instead
# of 1.0 s brought the lateral constant-velocity RMSE at 1 s to highD's (0.057 / 0.055 m
# instead of 0.07 / 0.06, test split of four 10-minute `mixed` recordings, seeds 0 / 1;
# at 5 s 0.71 / 0.72 m instead of 0.75 / 0.76, highD 0.05 and 0.70).
WANDER_SD_M = 0.15
WANDER_TIME_S = 1.5
# scipy's Gaussian kernel reaches 4 sigma: keep that much history on both sides
# of the recorded window (in time and, at up to 60 m/s, in space).
SMOOTHING_REACH_S = 4 * LATERAL_SMOOTHING_S
SPATIAL_MARGIN = 60.0 * SMOOTHING_REACH_S

TRACK_COLUMNS = [
    "id",
    "frame",
    "x_center",
    "y_center",
    "xVelocity",
    "yVelocity",
    "xAcceleration",
    "yAcceleration",
    "laneId",
]


def recorded_x_range(layout: RoadLayout) -> tuple[float, float]:
    """SUMO x range whose front-bumper positions the tracks need: the window and the smoothing's reach."""
    return layout.window_start - SPATIAL_MARGIN, layout.window_start + WINDOW_LENGTH + SPATIAL_MARGIN


def tracks_from_fcd(fcd_path: Path, demand: pd.DataFrame, layout: RoadLayout, seed: int, warmup_s: float,
                    n_frames: int) -> pd.DataFrame:  # fmt: skip
    """Convert SUMO's front-bumper FCD to centre tracks in highD image coordinates.

    Returns the rows inside the window and the recorded period, sorted by
    (``sumo_index``, ``frame``) where ``sumo_index`` is the row in ``demand``.
    """
    x_low, x_high = recorded_x_range(layout)
    fcd = pd.read_parquet(
        fcd_path,
        columns=["timestep_time", "vehicle_id", "vehicle_x", "vehicle_y", "vehicle_speed", "vehicle_acceleration"],
        filters=[("vehicle_x", ">=", x_low), ("vehicle_x", "<=", x_high)],
    )
    sumo_index = pd.Categorical(fcd["vehicle_id"], categories=demand["sumo_id"]).codes
    step = np.rint(fcd["timestep_time"].to_numpy() * FRAME_RATE).astype(np.int64)
    order = np.lexsort((step, sumo_index))
    sumo_index, step = sumo_index[order].astype(np.int64), step[order]

    def column(name: str) -> np.ndarray:
        return fcd[name].to_numpy(dtype=np.float64)[order]

    direction = demand["direction"].to_numpy()[sumo_index]
    length = demand["length"].to_numpy()[sumo_index]
    sign = np.where(direction == 1, -1.0, 1.0)  # image x grows to the right, like SUMO's
    x_center = column("vehicle_x") - sign * length / 2 - layout.window_start
    wander = _lateral_wander(sumo_index, np.random.default_rng([seed, 1]))
    y_smooth, y_velocity, y_acceleration = _smooth_lateral(-column("vehicle_y") + wander, sumo_index)

    frame = step - round(warmup_s * FRAME_RATE) + 1
    in_window = (x_center >= 0) & (x_center <= WINDOW_LENGTH)
    keep = in_window & (frame >= 1) & (frame <= n_frames)
    markings = np.array(layout.upper_markings + layout.lower_markings)
    return pd.DataFrame(
        {
            "sumo_index": sumo_index[keep],
            "frame": frame[keep],
            "x_center": x_center[keep],
            "y_center": y_smooth[keep],
            "xVelocity": sign[keep] * column("vehicle_speed")[keep],
            "yVelocity": y_velocity[keep],
            "xAcceleration": sign[keep] * column("vehicle_acceleration")[keep],
            "yAcceleration": y_acceleration[keep],
            # highD counts lanes over all regions cut by the markings, top down.
            "laneId": 1 + np.searchsorted(markings, y_smooth[keep], side="right"),
        }
    )


def _lateral_wander(vehicle: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Per-vehicle slow lateral offset with standard deviation WANDER_SD_M (rows sorted by vehicle)."""
    sigma = WANDER_TIME_S * FRAME_RATE
    # Unit white noise filtered by a Gaussian of sigma samples has variance 1 / (2 sqrt(pi) sigma).
    noise = rng.standard_normal(len(vehicle)) * WANDER_SD_M * np.sqrt(2 * np.sqrt(np.pi) * sigma)
    out = np.empty_like(noise)
    starts = np.flatnonzero(np.diff(vehicle, prepend=-1))
    for start, stop in zip(starts, np.append(starts[1:], len(vehicle))):
        out[start:stop] = gaussian_filter1d(noise[start:stop], sigma, mode="reflect")
    return np.clip(out, -3 * WANDER_SD_M, 3 * WANDER_SD_M)


def _smooth_lateral(y: np.ndarray, vehicle: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gaussian-smoothed lateral position with its rate and acceleration, per vehicle.

    ``vehicle`` must be sorted so that each vehicle's rows are one consecutive run.
    """
    smooth = np.empty_like(y)
    velocity = np.empty_like(y)
    acceleration = np.empty_like(y)
    sigma = LATERAL_SMOOTHING_S * FRAME_RATE
    dt = 1 / FRAME_RATE
    starts = np.flatnonzero(np.diff(vehicle, prepend=-1))
    for start, stop in zip(starts, np.append(starts[1:], len(y))):
        piece = gaussian_filter1d(y[start:stop], sigma, mode="nearest")
        smooth[start:stop] = piece
        if stop - start < 2:  # np.gradient needs two samples
            velocity[start:stop] = acceleration[start:stop] = 0.0
            continue
        velocity[start:stop] = np.gradient(piece, dt)
        acceleration[start:stop] = np.gradient(velocity[start:stop], dt)
    return smooth, velocity, acceleration


def number_vehicles(tracks: pd.DataFrame, demand: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Number vehicles 1..N by first frame in the window, ties by SUMO id."""
    first = tracks.groupby("sumo_index", sort=True)["frame"].min()
    ranked = first.reset_index().sort_values(["frame", "sumo_index"], kind="stable")
    new_id = pd.Series(np.arange(1, len(ranked) + 1, dtype=np.int64), index=ranked["sumo_index"])

    tracks = tracks.assign(id=new_id.loc[tracks["sumo_index"]].to_numpy())
    tracks = tracks.sort_values(["id", "frame"], kind="stable", ignore_index=True)[TRACK_COLUMNS]

    chosen = demand.loc[new_id.index]
    vehicles = pd.DataFrame(
        {
            "id": new_id.to_numpy(),
            "class": chosen["class"].to_numpy(),
            "drivingDirection": chosen["direction"].to_numpy(dtype=np.int64),
            "length": chosen["length"].to_numpy(dtype=np.float64),
            "width": chosen["width"].to_numpy(dtype=np.float64),
        }
    )
    return tracks, vehicles
