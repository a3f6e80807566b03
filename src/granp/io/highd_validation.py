"""Checks of a highD recording read from disk: every problem one line naming the file, the row or column and what is wrong."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from granp.core.errors import GranpError
from granp.io.highd_schema import CLASSES, DRIVING_DIRECTIONS, LENGTH_RANGE_M, WIDTH_RANGE_M, parse_markings


def validate_recording(rec, paths: dict[str, Path]) -> None:
    """`rec` (a granp.io.highd.Recording read from `paths`) consistent with itself; else GranpError."""
    tracks, meta, rmeta = rec.tracks, rec.tracks_meta, rec.recording_meta
    p_tracks, p_meta, p_rmeta = paths["tracks"], paths["tracksMeta"], paths["recordingMeta"]

    if len(rmeta) != 1:
        raise GranpError(f"{p_rmeta}: expected exactly one data row, found {len(rmeta)}")
    if rec.frame_rate <= 0:
        raise GranpError(f"{p_rmeta}: line 2, column 'frameRate': must be positive, got {rec.frame_rate}")
    for col in ("upperLaneMarkings", "lowerLaneMarkings"):
        marks = parse_markings(rmeta[col].iloc[0])
        # An empty carriageway (a one-way road such as NGSIM's) has no markings at all.
        if len(marks) == 1 or np.any(np.diff(marks) <= 0):
            raise GranpError(
                f"{p_rmeta}: line 2, column '{col}': need none or at least two ascending values, got '{rmeta[col].iloc[0]}'"
            )

    bad_dir = ~meta["drivingDirection"].isin(DRIVING_DIRECTIONS).to_numpy()
    if bad_dir.any():
        row = int(np.flatnonzero(bad_dir)[0])
        raise GranpError(
            f"{p_meta}: line {row + 2}, column 'drivingDirection': unknown value {meta['drivingDirection'].iloc[row]} (expected 1 or 2)"
        )
    for direction, col in ((1, "upperLaneMarkings"), (2, "lowerLaneMarkings")):
        uses = meta["drivingDirection"].to_numpy() == direction
        if uses.any() and not parse_markings(rmeta[col].iloc[0]):
            row = int(np.flatnonzero(uses)[0])
            raise GranpError(
                f"{p_meta}: line {row + 2}, column 'drivingDirection': vehicle {meta['id'].iloc[row]} drives in direction "
                f"{direction}, but {p_rmeta.name} has no {col}"
            )
    check_plausible(rec, paths)
    dup = meta["id"].duplicated().to_numpy()
    if dup.any():
        row = int(np.flatnonzero(dup)[0])
        raise GranpError(f"{p_meta}: line {row + 2}, column 'id': duplicate vehicle id {meta['id'].iloc[row]}")

    frames = tracks["frame"].to_numpy()
    ids = tracks["id"].to_numpy()
    if frames.min() < 1:
        row = int(np.argmin(frames))
        raise GranpError(f"{p_tracks}: line {row + 2}, column 'frame': frames are 1-based, got {frames[row]}")
    # Rows of one vehicle must be consecutive and advance one frame at a time.
    same = ids[1:] == ids[:-1]
    step_bad = same & (frames[1:] != frames[:-1] + 1)
    if step_bad.any():
        row = int(np.flatnonzero(step_bad)[0]) + 1
        raise GranpError(
            f"{p_tracks}: line {row + 2}, column 'frame': vehicle {ids[row]} jumps from frame {frames[row - 1]} to {frames[row]} (gap or disorder)"
        )
    starts = np.flatnonzero(np.r_[True, ~same])
    if len(np.unique(ids[starts])) != len(starts):
        seen: set[int] = set()
        for s in starts:
            if ids[s] in seen:
                raise GranpError(f"{p_tracks}: line {s + 2}, column 'id': rows of vehicle {ids[s]} are not contiguous")
            seen.add(ids[s])

    ends = np.r_[starts[1:], len(ids)] - 1
    observed = pd.DataFrame(
        {"initialFrame": frames[starts], "finalFrame": frames[ends], "numFrames": ends - starts + 1},
        index=pd.Index(ids[starts], name="id"),
    )
    meta_ids = meta["id"].to_numpy()
    missing = np.setdiff1d(observed.index.to_numpy(), meta_ids)
    if len(missing):
        raise GranpError(f"{p_meta}: vehicle {missing[0]} appears in {p_tracks.name} but has no row here")
    extra = np.setdiff1d(meta_ids, observed.index.to_numpy())
    if len(extra):
        row = int(np.flatnonzero(meta_ids == extra[0])[0])
        raise GranpError(f"{p_meta}: line {row + 2}: vehicle {extra[0]} has no rows in {p_tracks.name}")
    expected = observed.loc[meta_ids]
    for col in ("initialFrame", "finalFrame", "numFrames"):
        wrong = meta[col].to_numpy() != expected[col].to_numpy()
        if wrong.any():
            row = int(np.flatnonzero(wrong)[0])
            raise GranpError(
                f"{p_meta}: line {row + 2}, column '{col}': says {meta[col].iloc[row]} for vehicle {meta_ids[row]}, "
                f"but {p_tracks.name} has {expected[col].iloc[row]}"
            )
    if "numVehicles" in rmeta and int(rmeta["numVehicles"].iloc[0]) != len(meta):
        raise GranpError(
            f"{p_rmeta}: line 2, column 'numVehicles': says {int(rmeta['numVehicles'].iloc[0])}, but {p_meta.name} lists {len(meta)}"
        )


def check_plausible(rec, paths: dict[str, Path]) -> None:
    """Values that parse but cannot be real: a class outside CLASSES, a vehicle length or width outside
    LENGTH_RANGE_M / WIDTH_RANGE_M (in tracks and tracksMeta); one line naming the file, line and column."""
    meta = rec.tracks_meta
    if "class" in meta:
        bad = ~meta["class"].isin(CLASSES).to_numpy()
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise GranpError(f"{paths['tracksMeta']}: line {row + 2}, column 'class': unknown class "
                             f"'{meta['class'].iloc[row]}' (expected {' or '.join(CLASSES)})")  # fmt: skip
    for kind, table in (("tracksMeta", meta), ("tracks", rec.tracks)):
        for col, what, (lo, hi) in (
            ("width", "vehicle length", LENGTH_RANGE_M),
            ("height", "vehicle width", WIDTH_RANGE_M),
        ):
            if col not in table:
                continue
            values = table[col].to_numpy()
            bad = ~((values >= lo) & (values <= hi))
            if bad.any():
                row = int(np.flatnonzero(bad)[0])
                raise GranpError(f"{paths[kind]}: line {row + 2}, column '{col}': {values[row]:g} m is not a plausible "
                                 f"{what} (expected {lo:g}-{hi:g} m)")  # fmt: skip
