"""One recording to the protocol's 5 Hz states, samples, neighbours and labels.

Storage grows with the number of input frames: we keep each vehicle's 5 Hz states
once ("frames"), and a sample is only a pointer to its target's row plus pointers to
its neighbours' rows at t; histories and futures are gathered when loading.

Coordinates ("travel frame"): both driving directions become one direction of
travel. `lon` grows in the driving direction, `lat` grows to the right of travel;
for direction 2 (driving towards +x) that is (x, y) of highD, for direction 1
(towards -x) it is (-x, -y). Positions are absolute metres here; the loader makes
them relative to the target at t.
"""

from __future__ import annotations

import numpy as np

from granp.core.protocol import LAT_KEEP, LAT_LEFT, LAT_RIGHT, LON_BRAKE, LON_NORMAL, Protocol
from granp.io.highd import Recording
from granp.io.resample import resample


def extract(rec: Recording, proto: Protocol, path: str = "") -> dict[str, np.ndarray]:
    """5 Hz frames plus every sample of the recording, its neighbours, labels and split."""
    f = resample(rec, proto.rate_hz, path)
    rows = np.arange(len(f["k"]))
    h, fut = proto.hist_steps - 1, proto.fut_steps
    ok = (rows - f["first_row"] >= h) & (f["last_row"] - rows >= fut) & (f["k"] % proto.stride == 0)
    sample_row = rows[ok].astype(np.int32)

    ptr, nbr_row, nbr_cell = neighbours_in_grid(f, sample_row, proto)
    lat_label, lon_label = _labels(f, sample_row, proto)
    split = _split_codes(f["vehicle"][sample_row], proto)
    frame = np.rint(f["k"][sample_row].astype(np.float64) * rec.frame_rate / proto.rate_hz).astype(np.int64) + 1
    return {
        **{f"frames_{name}": v for name, v in f.items()},
        "sample_row": sample_row,
        "sample_frame": frame.astype(np.int32),
        "sample_split": split,
        "sample_lat": lat_label,
        "sample_lon": lon_label,
        "nbr_ptr": ptr,
        "nbr_row": nbr_row,
        "nbr_cell": nbr_cell,
    }


def neighbours_in_grid(f: dict, sample_row: np.ndarray, proto: Protocol):
    """Rows of the vehicles whose centres lie in the grid around each sample's target at t.

    The grid's edges belong to it. Cells: (lon index 0 at the rear ... lat index 0 at
    the far left), so the target sits in the middle cell.
    """
    lon, lat = f["lon"].astype(np.float64), f["lat"].astype(np.float64)
    group = f["direction"].astype(np.int64) * (int(f["k"].max()) + 1) + f["k"]
    lon0 = lon - lon.min()
    span = float(lon0.max()) + 4 * proto.half_length_m + 1.0
    key = group * span + lon0
    order = np.argsort(key, kind="stable")
    skey = key[order]
    eps = 1e-6
    q = key[sample_row]
    lo = np.searchsorted(skey, q - proto.half_length_m - eps, side="left")
    hi = np.searchsorted(skey, q + proto.half_length_m + eps, side="right")
    n_cand = hi - lo
    owner = np.repeat(np.arange(len(sample_row)), n_cand)
    cand = order[np.repeat(lo, n_cand) + np.arange(n_cand.sum()) - np.repeat(np.cumsum(n_cand) - n_cand, n_cand)]
    target = sample_row[owner]
    d_lon = lon[cand] - lon[target]
    d_lat = lat[cand] - lat[target]
    keep = (
        (cand != target)
        & (group[cand] == group[target])
        & (np.abs(d_lon) <= proto.half_length_m + eps)
        & (np.abs(d_lat) <= proto.half_width_m + eps)
    )
    owner, cand, d_lon, d_lat = owner[keep], cand[keep], d_lon[keep], d_lat[keep]
    counts = np.bincount(owner, minlength=len(sample_row))
    ptr = np.r_[0, np.cumsum(counts)].astype(np.int64)
    cell_lon = np.clip(np.floor((d_lon + proto.half_length_m) / proto.cell_length_m), 0, proto.grid_cells_lon - 1)
    cell_lat = np.clip(np.floor((d_lat + proto.half_width_m) / proto.cell_width_m), 0, proto.grid_cells_lat - 1)
    cells = np.stack([cell_lon, cell_lat], axis=1).astype(np.int8)
    return ptr, cand.astype(np.int32), cells


def _labels(f: dict, r: np.ndarray, proto: Protocol):
    """CS-LSTM's manoeuvre labels at 5 Hz.

    Lateral: the lane at t compared with the lane `lat_window_s` later and earlier
    (clipped to the track); lanes are counted left to right in the travel frame.
    Longitudinal: brake when the mean speed over the future is below `brake_ratio`
    times the mean speed over the history.
    """
    lane = f["lane"].astype(np.int64) * np.where(f["direction"] == 2, 1, -1)
    w = int(round(proto.lat_window_s * proto.rate_hz))
    ub = np.minimum(r + w, f["last_row"][r])
    lb = np.maximum(r - w, f["first_row"][r])
    right = (lane[ub] > lane[r]) | (lane[r] > lane[lb])
    left = (lane[ub] < lane[r]) | (lane[r] < lane[lb])
    lat = np.where(right, LAT_RIGHT, np.where(left, LAT_LEFT, LAT_KEEP)).astype(np.int8)

    lon = f["lon"].astype(np.float64)
    h, fut = proto.hist_steps - 1, proto.fut_steps
    v_hist = (lon[r] - lon[r - h]) / h
    v_fut = (lon[r + fut] - lon[r]) / fut
    brake = (v_hist > 0) & (v_fut < proto.brake_ratio * v_hist)
    return lat, np.where(brake, LON_BRAKE, LON_NORMAL).astype(np.int8)


def split_vehicles(vehicle_ids: np.ndarray, proto: Protocol) -> tuple[np.ndarray, np.ndarray]:
    """Split code (0 train, 1 val, 2 test) per vehicle: consecutive blocks of ids.

    highD numbers vehicles in order of appearance, so blocks are periods of time:
    train and test vehicles rarely share a scene, which keeps test futures out of
    training inputs. Returns (sorted unique ids, their codes).
    """
    ids = np.unique(vehicle_ids)
    n_train = int(round(proto.split_train * len(ids)))
    n_val = int(round(proto.split_val * len(ids)))
    codes = np.full(len(ids), 2, dtype=np.int8)
    codes[:n_train] = 0
    codes[n_train : n_train + n_val] = 1
    return ids, codes


def _split_codes(sample_vehicle: np.ndarray, proto: Protocol) -> np.ndarray:
    ids, codes = split_vehicles(sample_vehicle, proto)
    return codes[np.searchsorted(ids, sample_vehicle)]
