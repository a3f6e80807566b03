"""highD-format recordings written in NGSIM's layouts (the inverse of `granp convert ngsim`).

Tests and benchmarks use it to write simulated traffic as NGSIM files with known
answers. Only one-way 10 Hz recordings (drivingDirection 2, as the converter writes)
have an NGSIM form; `one_way_10hz` makes one from any highD recording's direction.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from granp.core.atomic import atomic_path
from granp.core.errors import GranpError
from granp.io.derive import build_recording
from granp.io.highd import Recording
from granp.io.ngsim import CSV_EXTRA, FRAME_RATE, FT, RAW_COLUMNS, STEP_MS
from granp.io.ngsim_convert import track_gradient
from granp.io.resample import resample

# 2005-04-13 15:58:55.200 PDT, near the start of NGSIM's I-80 recording.
DEFAULT_START_MS = 1113433135200


def one_way_10hz(rec: Recording, direction: int, recording_id: int = 1) -> Recording:
    """One direction of a recording at 10 Hz as a one-way road: direction 2, upper carriageway empty.

    Positions are taken in the travel frame (so direction 1 is turned around), lanes
    renumbered 2, 3, ... from the left of travel and markings carried over.
    """
    f = resample(rec, FRAME_RATE)
    keep = f["direction"] == direction
    if not keep.any():
        raise GranpError(f"recording {rec.id}: no vehicle drives in direction {direction}")
    sign = 1 if direction == 2 else -1
    lane_travel = sign * f["lane"][keep].astype(np.int64)
    marks = np.array(rec.lower_markings if direction == 2 else rec.upper_markings)
    marks = np.sort(sign * marks)
    lat_origin = marks[0] - 1.0  # a 1 m verge to the left of the road
    vid = f["vehicle"][keep]
    k = f["k"][keep].astype(np.int64)
    order = pd.DataFrame({"v": vid, "k": k}).groupby("v")["k"].min().sort_values(kind="stable")
    new_id = pd.Series(np.arange(1, len(order) + 1), index=order.index)
    meta = rec.tracks_meta.set_index("id").loc[order.index]
    tracks = pd.DataFrame(
        {
            "id": new_id.loc[vid].to_numpy(),
            "frame": k - k.min() + 1,
            "x_center": f["lon"][keep].astype(np.float64),
            "y_center": f["lat"][keep].astype(np.float64) - lat_origin,
            "xVelocity": f["speed"][keep].astype(np.float64),
            "xAcceleration": f["acc"][keep].astype(np.float64),
            "laneId": lane_travel - lane_travel.min() + 2,
        }
    ).sort_values(["id", "frame"], kind="stable", ignore_index=True)
    # Lateral velocity and acceleration as the converter derives them from NGSIM positions.
    tracks["yVelocity"] = track_gradient(tracks["y_center"].to_numpy(), tracks["id"].to_numpy(), 1 / FRAME_RATE)
    tracks["yAcceleration"] = track_gradient(tracks["yVelocity"].to_numpy(), tracks["id"].to_numpy(), 1 / FRAME_RATE)
    vehicles = pd.DataFrame(
        {
            "id": new_id.to_numpy(),
            "class": meta["class"].to_numpy(),
            "drivingDirection": 2,
            "length": meta["width"].to_numpy(),
            "width": meta["height"].to_numpy(),
        }
    )
    window = float(tracks["x_center"].max())
    return build_recording(
        tracks, vehicles, [], list(marks - lat_origin), FRAME_RATE, recording_id, window_length=window
    )


def ngsim_rows(rec: Recording, start_ms: int = DEFAULT_START_MS) -> pd.DataFrame:
    """NGSIM's 18 columns for a one-way 10 Hz recording, in NGSIM's units and box convention."""
    if rec.frame_rate != FRAME_RATE:
        raise GranpError(f"recording {rec.id}: NGSIM is {FRAME_RATE} Hz, this recording {rec.frame_rate} Hz")
    if (rec.tracks_meta["drivingDirection"] != 2).any() or rec.upper_markings:
        raise GranpError(
            f"recording {rec.id}: only a one-way road (direction 2, no upper carriageway) has an NGSIM form"
        )
    t = rec.tracks
    meta = rec.tracks_meta.set_index("id").loc[t["id"].to_numpy()]
    cls = np.where(meta["class"].to_numpy() == "Truck", 3, 2)
    if "ngsimClass" in meta:
        cls = meta["ngsimClass"].to_numpy()
    lane = t["laneId"].to_numpy() - 1  # highD's lane 2 is the leftmost lane, NGSIM's 1
    return pd.DataFrame(
        {
            "Vehicle_ID": t["id"].to_numpy(),
            "Frame_ID": t["frame"].to_numpy(),
            "Total_Frames": meta["numFrames"].to_numpy(),
            "Global_Time": start_ms + (t["frame"].to_numpy() - 1) * STEP_MS,
            "Local_X": (t["y"] + t["height"] / 2).to_numpy() / FT,
            "Local_Y": (t["x"] + t["width"]).to_numpy() / FT,
            "Global_X": (t["x"] + t["width"]).to_numpy() / FT + 6_042_000.0,
            "Global_Y": (t["y"] + t["height"] / 2).to_numpy() / FT + 2_133_000.0,
            "v_Length": t["width"].to_numpy() / FT,
            "v_Width": t["height"].to_numpy() / FT,
            "v_Class": cls,
            "v_Vel": t["xVelocity"].to_numpy() / FT,
            "v_Acc": t["xAcceleration"].to_numpy() / FT,
            "Lane_ID": lane,
            "Preceding": t["precedingId"].to_numpy() if "precedingId" in t else 0,
            "Following": t["followingId"].to_numpy() if "followingId" in t else 0,
            "Space_Headway": t["dhw"].to_numpy() / FT if "dhw" in t else 0.0,
            "Time_Headway": t["thw"].to_numpy() if "thw" in t else 0.0,
        },
        columns=RAW_COLUMNS,
    )


def write_ngsim(rows: pd.DataFrame, path: str | Path, layout: str = "raw", location: str = "i-80") -> Path:
    """Write NGSIM rows as the original whitespace file ('raw') or the CSV export ('csv').

    The CSV's Location is `rows["Location"]` where present, else `location`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        if layout == "raw":
            rows[RAW_COLUMNS].to_csv(tmp, sep=" ", header=False, index=False, float_format="%.3f", lineterminator="\n")
        elif layout == "csv":
            out = rows.copy()
            for col in CSV_EXTRA[:-1]:
                out[col] = 0
            out["Location"] = rows["Location"] if "Location" in rows else location
            # The export's order: the zones and section columns sit between Lane_ID and Preceding.
            order = RAW_COLUMNS[:14] + CSV_EXTRA[:-1] + RAW_COLUMNS[14:] + ["Location"]
            out.rename(columns={"v_Length": "v_length"})[[c if c != "v_Length" else "v_length" for c in order]].to_csv(
                tmp, index=False, float_format="%.3f", lineterminator="\n"
            )
        else:
            raise GranpError(f"unknown NGSIM layout '{layout}' (expected raw or csv)")
    return path
