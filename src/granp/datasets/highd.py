"""Read, validate and write recordings in the highD dataset's own CSV layout.

A recording `NN` is three tables (`NN_tracks.csv`, `NN_tracksMeta.csv`,
`NN_recordingMeta.csv`) plus the background image `NN_highway.png`. Columns keep
highD's names, order and conventions: 1-based frames, (x, y) the top-left corner of
the bounding box in metres with y growing downward, `width` the vehicle's length and
`height` its width, signed velocities, neighbour ids with 0 for none.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pacsv

from granp.atomic import atomic_path
from granp.errors import GranpError

# (name, kind, required). kind: "int", "float", "str" or "list" (';'-separated floats).
TRACKS_COLUMNS = [
    ("frame", "int", True),
    ("id", "int", True),
    ("x", "float", True),
    ("y", "float", True),
    ("width", "float", True),
    ("height", "float", True),
    ("xVelocity", "float", True),
    ("yVelocity", "float", True),
    ("xAcceleration", "float", True),
    ("yAcceleration", "float", True),
    ("frontSightDistance", "float", False),
    ("backSightDistance", "float", False),
    ("dhw", "float", False),
    ("thw", "float", False),
    ("ttc", "float", False),
    ("precedingXVelocity", "float", False),
    ("precedingId", "int", False),
    ("followingId", "int", False),
    ("leftPrecedingId", "int", False),
    ("leftAlongsideId", "int", False),
    ("leftFollowingId", "int", False),
    ("rightPrecedingId", "int", False),
    ("rightAlongsideId", "int", False),
    ("rightFollowingId", "int", False),
    ("laneId", "int", True),
]
TRACKS_META_COLUMNS = [
    ("id", "int", True),
    ("width", "float", True),
    ("height", "float", True),
    ("initialFrame", "int", True),
    ("finalFrame", "int", True),
    ("numFrames", "int", True),
    ("class", "str", True),
    ("drivingDirection", "int", True),
    ("traveledDistance", "float", False),
    ("minXVelocity", "float", False),
    ("maxXVelocity", "float", False),
    ("meanXVelocity", "float", False),
    ("minDHW", "float", False),
    ("minTHW", "float", False),
    ("minTTC", "float", False),
    ("numLaneChanges", "int", False),
]
RECORDING_META_COLUMNS = [
    ("id", "int", True),
    ("frameRate", "int", True),
    ("locationId", "int", False),
    ("speedLimit", "float", False),
    ("month", "str", False),
    ("weekDay", "str", False),
    ("startTime", "str", False),
    ("duration", "float", False),
    ("totalDrivenDistance", "float", False),
    ("totalDrivenTime", "float", False),
    ("numVehicles", "int", False),
    ("numCars", "int", False),
    ("numTrucks", "int", False),
    ("upperLaneMarkings", "list", True),
    ("lowerLaneMarkings", "list", True),
]
SCHEMAS = {"tracks": TRACKS_COLUMNS, "tracksMeta": TRACKS_META_COLUMNS, "recordingMeta": RECORDING_META_COLUMNS}

DRIVING_DIRECTIONS = (1, 2)
_FILE_RE = re.compile(r"^(\d+)_tracks\.csv$")


@dataclass
class Recording:
    """One highD recording as typed tables (recording_meta has exactly one row)."""

    tracks: pd.DataFrame
    tracks_meta: pd.DataFrame
    recording_meta: pd.DataFrame

    @property
    def id(self) -> int:
        return int(self.recording_meta["id"].iloc[0])

    @property
    def frame_rate(self) -> int:
        return int(self.recording_meta["frameRate"].iloc[0])

    @property
    def upper_markings(self) -> list[float]:
        return parse_markings(self.recording_meta["upperLaneMarkings"].iloc[0])

    @property
    def lower_markings(self) -> list[float]:
        return parse_markings(self.recording_meta["lowerLaneMarkings"].iloc[0])


def parse_markings(text: str) -> list[float]:
    return [float(v) for v in str(text).split(";") if v.strip()]


def format_markings(values) -> str:
    return ";".join(f"{v:.2f}" for v in values)


def recording_paths(directory: str | Path, recording_id: int) -> dict[str, Path]:
    directory = Path(directory)
    stem = f"{recording_id:02d}"
    return {
        "tracks": directory / f"{stem}_tracks.csv",
        "tracksMeta": directory / f"{stem}_tracksMeta.csv",
        "recordingMeta": directory / f"{stem}_recordingMeta.csv",
        "image": directory / f"{stem}_highway.png",
    }


def list_recordings(directory: str | Path) -> list[int]:
    """Recording ids found in a folder (those with a tracks file), ascending."""
    directory = Path(directory)
    if not directory.is_dir():
        raise GranpError(f"{directory}: not a folder")
    ids = sorted(int(m.group(1)) for p in directory.iterdir() if (m := _FILE_RE.match(p.name)))
    if not ids:
        raise GranpError(f"{directory}: no highD recording (NN_tracks.csv) found")
    return ids


def read_recording(directory: str | Path, recording_id: int) -> Recording:
    """Read and validate one recording; any problem raises GranpError with one line."""
    paths = recording_paths(directory, recording_id)
    tables = {kind: _read_table(paths[kind], SCHEMAS[kind]) for kind in SCHEMAS}
    rec = Recording(tables["tracks"], tables["tracksMeta"], tables["recordingMeta"])
    _validate(rec, paths)
    return rec


def read_recordings(directory: str | Path, ids: list[int] | None = None) -> list[Recording]:
    return [read_recording(directory, i) for i in (ids if ids is not None else list_recordings(directory))]


def write_recording(rec: Recording, directory: str | Path, image: bool = True) -> dict[str, Path]:
    """Write the recording in highD's layout; each file appears complete or not at all.

    The recording meta is written last, so its presence marks a finished recording.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = recording_paths(directory, rec.id)
    for kind, table in (("tracks", rec.tracks), ("tracksMeta", rec.tracks_meta)):
        _write_table(table, SCHEMAS[kind], paths[kind])
    if image:
        from granp.datasets.highway_image import write_highway_image

        write_highway_image(paths["image"], rec.upper_markings, rec.lower_markings, rec.tracks)
    _write_table(rec.recording_meta, SCHEMAS["recordingMeta"], paths["recordingMeta"])
    return paths


def is_complete(directory: str | Path, recording_id: int) -> bool:
    return all(p.exists() for p in recording_paths(directory, recording_id).values())


# --- reading -----------------------------------------------------------------------------


def _read_table(path: Path, schema) -> pd.DataFrame:
    if not path.exists():
        raise GranpError(f"{path}: file not found")
    text_cols = {name: pa.string() for name, kind, _ in schema if kind in ("str", "list")}
    try:
        # Type inference is the fast path; a column that fails it is re-checked cell by cell.
        table = pacsv.read_csv(path, convert_options=pacsv.ConvertOptions(column_types=text_cols))
    except Exception as exc:  # pyarrow's message names the line; keep it on one line
        raise GranpError(f"{path}: not a readable CSV file ({' '.join(str(exc).split())})") from None
    present = set(table.column_names)
    for name, _, required in schema:
        if required and name not in present:
            raise GranpError(f"{path}: missing column '{name}'")
    if table.num_rows == 0:
        raise GranpError(f"{path}: no data rows")
    raw = {name: table.column(name).to_pandas() for name, _, _ in schema if name in present}
    out = {}
    for name, kind, _ in schema:
        if name not in present:
            continue
        col = raw[name]
        if kind in ("int", "float"):
            out[name] = _numeric_column(col, kind, path, name)
        else:
            col = col.fillna("").astype(str).str.strip()
            if kind == "list":
                for row, text in enumerate(col):
                    try:
                        marks = parse_markings(text)
                    except ValueError:
                        raise GranpError(
                            f"{path}: line {row + 2}, column '{name}': expected ';'-separated numbers, got '{text}'"
                        ) from None
                    if not np.all(np.isfinite(marks)):
                        bad = next(v.strip() for v in text.split(";") if v.strip() and not np.isfinite(float(v)))
                        raise GranpError(f"{path}: line {row + 2}, column '{name}': non-finite value '{bad}'")
            out[name] = col
    return pd.DataFrame(out, columns=[name for name, _, _ in schema if name in present])


def _numeric_column(col: pd.Series, kind: str, path: Path, name: str) -> pd.Series:
    values = col if pd.api.types.is_numeric_dtype(col) else pd.to_numeric(col.astype(str).str.strip(), errors="coerce")
    bad = ~np.isfinite(values.to_numpy(np.float64, na_value=np.nan))
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        shown = _raw_cell(path, row, name)  # pyarrow reads 'nan' and '' alike as missing: show what the file says
        try:
            float(shown)
            problem = "non-finite value"
        except ValueError:
            problem = "non-numeric value"
        raise GranpError(f"{path}: line {row + 2}, column '{name}': {problem} '{shown or '(empty)'}'")
    if kind == "float":
        return values.astype(np.float64)
    frac = values.to_numpy() != np.round(values.to_numpy())
    if frac.any():
        row = int(np.flatnonzero(frac)[0])
        raise GranpError(f"{path}: line {row + 2}, column '{name}': expected an integer, got '{col.iloc[row]}'")
    return values.astype(np.int64)


def _raw_cell(path: Path, row: int, name: str) -> str:
    """The text of data row `row` (0-based, empty lines skipped as pyarrow skips them) in column `name`."""
    with open(path, newline="") as f:
        lines = (r for r in csv.reader(f) if r)
        header = next(lines)
        col = header.index(name)
        for i, cells in enumerate(lines):
            if i == row:
                return cells[col].strip() if col < len(cells) else ""
    return ""


def _validate(rec: Recording, paths: dict[str, Path]) -> None:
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


# --- writing -----------------------------------------------------------------------------


def _write_table(table: pd.DataFrame, schema, path: Path) -> None:
    known = [name for name, _, _ in schema]
    # Columns beyond highD's (e.g. a converter's source ids) follow them; readers ignore them.
    cols = [name for name in known if name in table.columns] + [c for c in table.columns if c not in known]
    out = table[cols]
    with atomic_path(path) as tmp:
        out.to_csv(tmp, index=False, lineterminator="\n")
