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

from granp.core.atomic import atomic_path
from granp.core.errors import GranpError
from granp.io.highd_schema import (
    SCHEMAS,
    parse_markings,
)
from granp.io.highd_validation import check_plausible, validate_recording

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
    validate_recording(rec, paths)
    return rec


def read_recordings(directory: str | Path, ids: list[int] | None = None) -> list[Recording]:
    return [read_recording(directory, i) for i in (ids if ids is not None else list_recordings(directory))]


def write_recording(rec: Recording, directory: str | Path, image: bool = True) -> dict[str, Path]:
    """Write the recording in highD's layout; each file appears complete or not at all.

    The recording meta is written last, so its presence marks a finished recording. Implausible
    values (granp.io.highd_validation.check_plausible) are refused before anything is written.
    """
    directory = Path(directory)
    paths = recording_paths(directory, rec.id)
    check_plausible(rec, paths)  # a converter's output is checked as a reader would check it, before any file
    directory.mkdir(parents=True, exist_ok=True)
    for kind, table in (("tracks", rec.tracks), ("tracksMeta", rec.tracks_meta)):
        _write_table(table, SCHEMAS[kind], paths[kind])
    if image:
        from granp.io.highway_image import write_highway_image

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


# --- writing -----------------------------------------------------------------------------


def _write_table(table: pd.DataFrame, schema, path: Path) -> None:
    known = [name for name, _, _ in schema]
    # Columns beyond highD's (e.g. a converter's source ids) follow them; readers ignore them.
    cols = [name for name in known if name in table.columns] + [c for c in table.columns if c not in known]
    out = table[cols]
    with atomic_path(path) as tmp:
        out.to_csv(tmp, index=False, lineterminator="\n")
