"""Traffic statistics of a highD recording, from its core columns only.

Everything is derived from positions (neighbour columns may be absent or wrong in
third-party files), so the figures mean the same for real and simulated data.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from granp.io.derive import neighbours
from granp.io.highd import Recording

MS_TO_KMH = 3.6


def recording_stats(rec: Recording) -> dict:
    t = rec.tracks
    meta = rec.tracks_meta.set_index("id")
    direction = meta.loc[t["id"].to_numpy(), "drivingDirection"].to_numpy()
    cls = meta.loc[t["id"].to_numpy(), "class"].to_numpy()
    frames = t["frame"].to_numpy()
    duration_s = (frames.max() - frames.min() + 1) / rec.frame_rate
    speed = np.abs(t["xVelocity"].to_numpy())
    return {
        "recording": rec.id,
        "vehicles": int(len(meta)),
        "cars": int((meta["class"] == "Car").sum()),
        "trucks": int((meta["class"] == "Truck").sum()),
        "duration_s": round(float(duration_s), 2),
        "flow_veh_per_h": _flow(t, meta, duration_s),
        "speed_kmh": {
            c: _summary(speed[cls == c] * MS_TO_KMH) for c in sorted(meta["class"].unique()) if (cls == c).any()
        },
        "lane_changes_per_vehicle": round(float(_lane_changes(t) / max(len(meta), 1)), 4),
        "median_thw_s": _median_thw(t, direction),
        "collisions": collisions(t),
        "lat_acc_p999_ms2": round(float(np.percentile(np.abs(t["yAcceleration"].to_numpy()), 99.9)), 3),
    }


def _summary(v: np.ndarray) -> dict:
    return {
        "mean": round(float(v.mean()), 2),
        "std": round(float(v.std()), 2),
        "p05": round(float(np.percentile(v, 5)), 2),
        "p50": round(float(np.percentile(v, 50)), 2),
        "p95": round(float(np.percentile(v, 95)), 2),
    }


def _flow(t: pd.DataFrame, meta: pd.DataFrame, duration_s: float) -> dict:
    """Vehicles per hour crossing the middle of the observed window, per direction."""
    xc = t["x"] + t["width"] / 2
    mid = (xc.min() + xc.max()) / 2
    span = xc.groupby(t["id"]).agg(["min", "max"])
    crossed = span.index[(span["min"] <= mid) & (span["max"] >= mid)]
    dirs = meta.loc[crossed, "drivingDirection"]
    return {str(d): round(float((dirs == d).sum() / duration_s * 3600), 1) for d in (1, 2)}


def _lane_changes(t: pd.DataFrame) -> int:
    lane, ids = t["laneId"].to_numpy(), t["id"].to_numpy()
    return int(((lane[1:] != lane[:-1]) & (ids[1:] == ids[:-1])).sum())


def _median_thw(t: pd.DataFrame, direction: np.ndarray) -> float | None:
    """Median gap time to the vehicle ahead in the same lane, over rows that have one."""
    x, length = t["x"].to_numpy(), t["width"].to_numpy()
    x_front = np.where(direction == 2, x + length, x)
    x_rear = np.where(direction == 2, x, x + length)
    prec = neighbours(t["frame"].to_numpy(), t["laneId"].to_numpy(), x_rear, x_front, direction)["precedingId"]
    speed = np.abs(t["xVelocity"].to_numpy())
    ok = (prec >= 0) & (speed > 0.1)
    if not ok.any():
        return None
    gap = np.abs(x_rear[prec[ok]] - x_front[ok])
    return round(float(np.median(gap / speed[ok])), 3)


def collisions(t: pd.DataFrame) -> int:
    """Distinct vehicle pairs whose bounding boxes overlap in at least one frame."""
    order = np.lexsort((t["x"].to_numpy(), t["frame"].to_numpy()))
    f = t["frame"].to_numpy()[order]
    x0 = t["x"].to_numpy()[order]
    x1 = x0 + t["width"].to_numpy()[order]
    y0 = t["y"].to_numpy()[order]
    y1 = y0 + t["height"].to_numpy()[order]
    ids = t["id"].to_numpy()[order]
    pairs = set()
    # Boxes sorted by left edge: partners of row i are the next rows whose left edge
    # starts before row i ends; widen the shift until no row has such a partner.
    for s in range(1, len(f)):
        same = f[s:] == f[:-s]
        x_overlap = same & (x0[s:] < x1[:-s])
        if not x_overlap.any():
            break
        hit = x_overlap & (y0[s:] < y1[:-s]) & (y0[:-s] < y1[s:])
        for a, b in zip(ids[:-s][hit], ids[s:][hit]):
            pairs.add((min(a, b), max(a, b)))
    return len(pairs)


def format_stats(s: dict) -> str:
    lines = [
        f"recording {s['recording']:02d}: {s['vehicles']} vehicles ({s['cars']} cars, {s['trucks']} trucks), "
        f"{s['duration_s'] / 60:.1f} min",
        "  flow: " + ", ".join(f"direction {d} {v:.0f} veh/h" for d, v in s["flow_veh_per_h"].items()),
    ]
    for c, v in s["speed_kmh"].items():
        lines.append(
            f"  {c.lower()} speed: mean {v['mean']:.1f} km/h, std {v['std']:.1f}, p05 {v['p05']:.1f}, "
            f"p50 {v['p50']:.1f}, p95 {v['p95']:.1f}"
        )
    thw = "n/a" if s["median_thw_s"] is None else f"{s['median_thw_s']:.2f} s"
    lines += [
        f"  lane changes per vehicle: {s['lane_changes_per_vehicle']:.3f}",
        f"  median time headway: {thw}",
        f"  collisions: {s['collisions']}",
        f"  lateral acceleration p99.9: {s['lat_acc_p999_ms2']:.2f} m/s^2",
    ]
    return "\n".join(lines)
