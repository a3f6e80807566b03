"""A recording's states on a regular time grid, in the travel frame.

Both driving directions become one direction of travel: `lon` grows in the driving
direction, `lat` grows to the right of travel; for direction 2 (driving towards +x)
that is (x, y) of highD, for direction 1 (towards -x) it is (-x, -y). Positions are
the box centres in absolute metres.
"""

from __future__ import annotations

import numpy as np

from granp.core.errors import GranpError
from granp.io.highd import Recording


def resample(rec: Recording, rate_hz: int, path: str = "", origin_frame: int = 1) -> dict[str, np.ndarray]:
    """Each vehicle's states on the grid t = k / rate_hz, with t = (frame - origin_frame) / frameRate.

    Frames that fall on the grid are taken as they are; others are interpolated
    linearly between the two frames around them (lane ids: the nearer frame).
    `origin_frame` puts a grid point on any frame (the API predicts at any frame).
    """
    fps = rec.frame_rate
    if fps < rate_hz:
        raise GranpError(f"{path}: frameRate {fps} Hz is below the protocol's {rate_hz} Hz")
    t = rec.tracks
    ids = t["id"].to_numpy()
    frames = t["frame"].to_numpy() - (origin_frame - 1)
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    ends = np.r_[starts[1:], len(ids)] - 1
    # Integer arithmetic keeps grid points that coincide with frames exact.
    k0 = -((-(frames[starts] - 1) * rate_hz) // fps)
    k1 = (frames[ends] - 1) * rate_hz // fps
    count = np.maximum(k1 - k0 + 1, 0)
    veh = np.repeat(np.arange(len(starts)), count)
    first_out = np.r_[0, np.cumsum(count)[:-1]]
    k = k0[veh] + np.arange(len(veh)) - first_out[veh]
    pos = starts[veh] + (k * fps / rate_hz - (frames[starts[veh]] - 1))
    i0 = np.minimum(np.floor(pos + 1e-9).astype(np.int64), ends[veh])
    i1 = np.minimum(i0 + 1, ends[veh])
    w = np.clip(pos - i0, 0.0, 1.0)

    meta = rec.tracks_meta.set_index("id")
    direction = meta.loc[ids[starts], "drivingDirection"].to_numpy()[veh]
    sign = np.where(direction == 2, 1.0, -1.0)

    def interp(col: np.ndarray) -> np.ndarray:
        return col[i0] * (1 - w) + col[i1] * w

    xc = t["x"].to_numpy() + t["width"].to_numpy() / 2
    yc = t["y"].to_numpy() + t["height"].to_numpy() / 2
    vx, vy = interp(t["xVelocity"].to_numpy()), interp(t["yVelocity"].to_numpy())
    lane = np.where(w < 0.5, t["laneId"].to_numpy()[i0], t["laneId"].to_numpy()[i1])
    first_row = first_out[veh]
    return {
        "vehicle": ids[starts][veh].astype(np.int32),
        "k": k.astype(np.int32),
        "lon": (sign * interp(xc)).astype(np.float32),
        "lat": (sign * interp(yc)).astype(np.float32),
        "speed": np.hypot(vx, vy).astype(np.float32),
        "acc": (sign * interp(t["xAcceleration"].to_numpy())).astype(np.float32),
        "lane": lane.astype(np.int8),
        "direction": direction.astype(np.int8),
        "first_row": first_row.astype(np.int32),
        "last_row": (first_row + count[veh] - 1).astype(np.int32),
    }
