"""Fill every highD column from vehicle centre trajectories.

The simulator (and any other source of raw positions) only knows where each vehicle
is; highD also ships bounding boxes, neighbour ids, headways and per-vehicle and
per-recording summaries. This module derives all of them from positions, with
highD's definitions.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from granp.io.highd import Recording
from granp.io.highd_schema import format_markings

NEIGHBOUR_COLUMNS = [
    "precedingId", "followingId",
    "leftPrecedingId", "leftAlongsideId", "leftFollowingId",
    "rightPrecedingId", "rightAlongsideId", "rightFollowingId",
]  # fmt: skip
# Precision highD itself ships: centimetres for positions and speeds, 1e-4 for accelerations.
_DECIMALS = {"x": 2, "y": 2, "width": 2, "height": 2, "xVelocity": 2, "yVelocity": 2,
             "xAcceleration": 4, "yAcceleration": 4}  # fmt: skip


def lane_shift(direction: np.ndarray, side: str) -> np.ndarray:
    """laneId offset of the lane to the driver's `side` ('left' or 'right').

    highD numbers lanes top to bottom with y growing downward. Direction 2 drives
    towards +x, so its left is up (laneId - 1); direction 1 drives towards -x, so its
    left is down (laneId + 1), towards the median in both cases.
    """
    left = np.where(direction == 1, 1, -1)
    return left if side == "left" else -left


def neighbours(frame, lane, x_rear, x_front, direction) -> dict[str, np.ndarray]:
    """Row indices of highD's eight neighbours for every row (-1 = none).

    `x_rear`/`x_front` are the bounding-box ends in image x (rear < front for
    direction 2, rear > front for direction 1). A vehicle in another lane is
    'alongside' when the boxes overlap longitudinally, else preceding/following.
    """
    n = len(frame)
    sign = np.where(direction == 2, 1.0, -1.0)
    # Travel coordinate: grows in the driving direction, so "ahead" is always larger.
    rear, front = sign * x_rear, sign * x_front
    # Directions never share a lane, so (frame, lane) groups are direction-pure.
    span = float(max(np.abs(rear).max(), np.abs(front).max())) * 2 + 10.0
    group = frame.astype(np.float64) * 16 + lane
    order_r = np.lexsort((rear, group))
    order_f = np.lexsort((front, group))
    key_r = group[order_r] * span + rear[order_r]
    key_f = group[order_f] * span + front[order_f]
    centre = (rear + front) / 2

    out: dict[str, np.ndarray] = {}
    for side, shift in (("", 0), ("left", lane_shift(direction, "left")), ("right", lane_shift(direction, "right"))):
        qgroup = frame.astype(np.float64) * 16 + lane + shift
        # First vehicle whose rear is at or beyond our front: the one ahead.
        i_ahead = np.searchsorted(key_r, qgroup * span + front, side="left")
        ahead = _take(order_r, key_r, i_ahead, qgroup, span)
        # Last vehicle whose front is at or behind our rear: the one behind.
        i_behind = np.searchsorted(key_f, qgroup * span + rear, side="right") - 1
        behind = _take(order_f, key_f, i_behind, qgroup, span)
        if side == "":
            out["precedingId"], out["followingId"] = ahead, behind
            continue
        # Overlapping boxes lie between those two; take the one with the closest centre.
        cand_a = _take(order_r, key_r, i_ahead - 1, qgroup, span)
        cand_b = _take(order_f, key_f, i_behind + 1, qgroup, span)
        along = np.full(n, -1)
        for cand in (cand_a, cand_b):
            ok = cand >= 0
            ok[ok] &= (rear[cand[ok]] < front[ok]) & (front[cand[ok]] > rear[ok])
            closer = ok & (
                (along < 0)
                | (np.abs(centre[np.maximum(cand, 0)] - centre) < np.abs(centre[np.maximum(along, 0)] - centre))
            )
            along = np.where(closer, cand, along)
        out[f"{side}PrecedingId"], out[f"{side}AlongsideId"], out[f"{side}FollowingId"] = ahead, along, behind
    return out


def _take(order, keys, idx, qgroup, span) -> np.ndarray:
    """Row index at sorted position `idx` if it lies in the queried (frame, lane) group."""
    valid = (idx >= 0) & (idx < len(order))
    safe = np.clip(idx, 0, len(order) - 1)
    # keys = group * span + coordinate with |coordinate| < span / 2, so rounding recovers the group.
    same_group = np.rint(keys[safe] / span) == qgroup
    return np.where(valid & same_group, order[safe], -1)


def build_recording(
    tracks: pd.DataFrame,
    vehicles: pd.DataFrame,
    upper_markings: list[float],
    lower_markings: list[float],
    frame_rate: int,
    recording_id: int,
    window_length: float,
    location_id: int = 0,
    speed_limit: float = -1.0,
    month: str = "01.2026",
    week_day: str = "Mon",
    start_time: str = "08:00",
) -> Recording:
    """A complete highD recording from centre trajectories.

    `tracks`: id, frame, x_center, y_center, xVelocity, yVelocity, xAcceleration,
    yAcceleration, laneId (sorted by id, frame). `vehicles`: id, class, drivingDirection,
    length, width.
    """
    veh = vehicles.set_index("id").loc[tracks["id"].to_numpy()]
    length = veh["length"].to_numpy(np.float64)
    width = veh["width"].to_numpy(np.float64)
    direction = veh["drivingDirection"].to_numpy(np.int64)
    xc = tracks["x_center"].to_numpy(np.float64)
    frame = tracks["frame"].to_numpy(np.int64)
    lane = tracks["laneId"].to_numpy(np.int64)
    vx = tracks["xVelocity"].to_numpy(np.float64)
    speed = np.abs(vx)
    sign = np.where(direction == 2, 1.0, -1.0)
    x_front = xc + sign * length / 2
    x_rear = xc - sign * length / 2

    nb = neighbours(frame, lane, x_rear, x_front, direction)
    prec = nb["precedingId"]
    has_prec = prec >= 0
    p = np.maximum(prec, 0)
    dhw = np.where(has_prec, np.abs(x_rear[p] - x_front), 0.0)
    thw = np.where(has_prec & (speed > 0), dhw / np.maximum(speed, 1e-9), 0.0)
    closing = speed - speed[p]
    # highD leaves ttc at 0 when there is no leader or the gap is not closing.
    ttc = np.where(has_prec & (closing > 0), dhw / np.where(closing > 0, closing, 1.0), 0.0)
    ids = tracks["id"].to_numpy(np.int64)

    out = pd.DataFrame(
        {
            "frame": frame,
            "id": ids,
            "x": xc - length / 2,
            "y": tracks["y_center"].to_numpy(np.float64) - width / 2,
            "width": length,
            "height": width,
            "xVelocity": vx,
            "yVelocity": tracks["yVelocity"].to_numpy(np.float64),
            "xAcceleration": tracks["xAcceleration"].to_numpy(np.float64),
            "yAcceleration": tracks["yAcceleration"].to_numpy(np.float64),
            "frontSightDistance": np.where(direction == 2, window_length - x_front, x_front).clip(min=0),
            "backSightDistance": np.where(direction == 2, x_rear, window_length - x_rear).clip(min=0),
            "dhw": dhw,
            "thw": thw,
            "ttc": ttc,
            "precedingXVelocity": np.where(has_prec, vx[p], 0.0),
        }
    )
    for col in NEIGHBOUR_COLUMNS:
        idx = nb[col]
        out[col] = np.where(idx >= 0, ids[np.maximum(idx, 0)], 0)
    out["laneId"] = lane
    for col, dec in _DECIMALS.items():
        out[col] = out[col].round(dec)
    for col in ("frontSightDistance", "backSightDistance", "dhw", "thw", "ttc", "precedingXVelocity"):
        out[col] = out[col].round(2)

    tracks_meta = _tracks_meta(out, vehicles)
    n_frames = int(frame.max()) if len(frame) else 0
    duration = n_frames / frame_rate
    recording_meta = pd.DataFrame(
        {
            "id": [recording_id],
            "frameRate": [frame_rate],
            "locationId": [location_id],
            "speedLimit": [speed_limit],
            "month": [month],
            "weekDay": [week_day],
            "startTime": [start_time],
            "duration": [round(duration, 2)],
            "totalDrivenDistance": [round(float(tracks_meta["traveledDistance"].sum()), 2)],
            "totalDrivenTime": [round(float(tracks_meta["numFrames"].sum()) / frame_rate, 2)],
            "numVehicles": [len(tracks_meta)],
            "numCars": [int((tracks_meta["class"] == "Car").sum())],
            "numTrucks": [int((tracks_meta["class"] == "Truck").sum())],
            "upperLaneMarkings": [format_markings(upper_markings)],
            "lowerLaneMarkings": [format_markings(lower_markings)],
        }
    )
    return Recording(out, tracks_meta, recording_meta)


def _tracks_meta(tracks: pd.DataFrame, vehicles: pd.DataFrame) -> pd.DataFrame:
    g = tracks.groupby("id", sort=True)
    speed = tracks["xVelocity"].abs().groupby(tracks["id"])
    first_x, last_x = g["x"].first(), g["x"].last()

    def positive_min(col: str) -> pd.Series:
        v = tracks[col].where(tracks[col] > 0)
        return v.groupby(tracks["id"]).min().fillna(-1.0).round(2)

    lane = tracks["laneId"].to_numpy()
    ids = tracks["id"].to_numpy()
    changed = np.r_[False, (lane[1:] != lane[:-1]) & (ids[1:] == ids[:-1])]
    veh = vehicles.set_index("id").loc[first_x.index]
    meta = pd.DataFrame(
        {
            "id": first_x.index.to_numpy(),
            "width": veh["length"].round(2).to_numpy(),
            "height": veh["width"].round(2).to_numpy(),
            "initialFrame": g["frame"].min().to_numpy(),
            "finalFrame": g["frame"].max().to_numpy(),
            "numFrames": g["frame"].size().to_numpy(),
            "class": veh["class"].to_numpy(),
            "drivingDirection": veh["drivingDirection"].to_numpy(np.int64),
            "traveledDistance": (last_x - first_x).abs().round(2).to_numpy(),
            "minXVelocity": speed.min().round(2).to_numpy(),
            "maxXVelocity": speed.max().round(2).to_numpy(),
            "meanXVelocity": speed.mean().round(2).to_numpy(),
            "minDHW": positive_min("dhw").to_numpy(),
            "minTHW": positive_min("thw").to_numpy(),
            "minTTC": positive_min("ttc").to_numpy(),
            "numLaneChanges": pd.Series(changed).groupby(ids).sum().to_numpy(np.int64),
        }
    )
    return meta
