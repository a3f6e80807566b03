"""NGSIM vehicle trajectory files read into one table (granp.io.ngsim_convert makes recordings of it).

Two input layouts are read: the original whitespace-separated files without header
(18 columns) and the later CSV export with a header (25 columns, adding O_Zone,
D_Zone, Int_ID, Section_ID, Direction, Movement and Location). NGSIM records feet,
ft/s, ft/s^2 at 10 Hz, Global_Time in ms; Local_Y is the front centre along the
direction of travel and Local_X the lateral position from the le
rter gap is an error.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pacsv

from granp.core.errors import GranpError

FT = 0.3048  # metres per foot
FRAME_RATE = 10
STEP_MS = 1000 // FRAME_RATE
RAW_COLUMNS = [
    "Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X", "Local_Y", "Global_X", "Global_Y",
    "v_Length", "v_Width", "v_Class", "v_Vel", "v_Acc", "Lane_ID", "Preceding", "Following",
    "Space_Headway", "Time_Headway",
]  # fmt: skip
CSV_EXTRA = ["O_Zone", "D_Zone", "Int_ID", "Section_ID", "Direction", "Movement", "Location"]
USED = [
    "Vehicle_ID",
    "Frame_ID",
    "Global_Time",
    "Local_X",
    "Local_Y",
    "v_Length",
    "v_Width",
    "v_Class",
    "v_Vel",
    "v_Acc",
    "Lane_ID",
]
# --- reading -----------------------------------------------------------------------------


def _is_csv(path: Path) -> bool:
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            if line.strip():
                return "vehicle_id" in line.lower()
    raise GranpError(f"{path}: empty file")


def read_ngsim(path: str | Path) -> pd.DataFrame:
    """The used columns of one NGSIM file and `Location`, `line` (1-based), `csv` (the layout).

    A file without header has no Location column: its file name stands for it.
    """
    path = Path(path)
    if not path.is_file():
        raise GranpError(f"{path}: file not found")
    is_csv = _is_csv(path)
    df = _read_csv(path) if is_csv else _read_raw(path)
    df.attrs["csv"] = is_csv
    return df


def _read_raw(path: Path) -> pd.DataFrame:
    try:
        df = pd.read_csv(path, sep=r"\s+", header=None, names=RAW_COLUMNS, dtype=np.float64, engine="c")
    except (ValueError, pd.errors.ParserError) as exc:
        _diagnose_raw(path)
        raise GranpError(f"{path}: not readable as NGSIM data ({' '.join(str(exc).split())})") from None
    if not _all_finite(df):
        _diagnose_raw(path)
    if df.empty:
        raise GranpError(f"{path}: no data rows")
    # Blank lines are skipped by the parser; line numbers in messages count them.
    out = df[USED].copy()
    out["Location"] = pd.Categorical.from_codes(np.zeros(len(out), np.int8), [path.name])
    out["line"] = _data_line_numbers(path, len(df))
    return out


def _all_finite(df: pd.DataFrame) -> bool:
    return all(np.isfinite(df[c].to_numpy()).all() for c in USED)


def _data_line_numbers(path: Path, n: int) -> np.ndarray:
    with open(path, "rb") as f:
        blank = np.array([not line.strip() for line in f], dtype=bool)
    lines = np.flatnonzero(~blank) + 1
    return lines[:n]


def _diagnose_raw(path: Path) -> None:
    """The first bad line of a whitespace file, as one GranpError (called only on failure)."""
    with open(path, encoding="utf-8", errors="replace") as f:
        for no, line in enumerate(f, 1):
            fields = line.split()
            if not fields:
                continue
            if len(fields) != len(RAW_COLUMNS):
                raise GranpError(
                    f"{path}: line {no}: expected {len(RAW_COLUMNS)} whitespace-separated columns "
                    f"(the NGSIM layout without header), found {len(fields)}"
                )
            _check_cells(path, no, RAW_COLUMNS, fields)


def _check_cells(path: Path, no: int, names: list[str], fields: list[str]) -> None:
    for name, text in zip(names, fields):
        if name not in USED:
            continue
        try:
            ok = math.isfinite(float(text))
        except ValueError:
            ok = False
        if not ok:
            raise GranpError(f"{path}: line {no}, column '{name}': non-numeric value '{text.strip() or '(empty)'}'")


def _header_map(path: Path) -> tuple[list[str], dict[str, str]]:
    with open(path, newline="", encoding="utf-8", errors="replace") as f:
        header = next(csv.reader(f))
    lower = {h.strip().lower(): h for h in header}
    wanted = RAW_COLUMNS + CSV_EXTRA
    mapping = {}
    for name in wanted:
        if name.lower() not in lower:
            raise GranpError(
                f"{path}: missing column '{name}' in the header (the NGSIM CSV layout has {len(wanted)} columns)"
            )
        mapping[name] = lower[name.lower()]
    return header, mapping


def _read_csv(path: Path) -> pd.DataFrame:
    header, mapping = _header_map(path)
    cols = USED + ["Location"]
    types = {mapping[c]: pa.float64() for c in USED}
    # Dictionary-encoded: 11 M copies of a handful of names would cost more than the numbers.
    types[mapping["Location"]] = pa.dictionary(pa.int32(), pa.string())
    try:
        table = pacsv.read_csv(
            path,
            convert_options=pacsv.ConvertOptions(column_types=types, include_columns=[mapping[c] for c in cols]),
        )
    except Exception as exc:  # pyarrow's messages do not name the line; find it ourselves
        _diagnose_csv(path, header, mapping)
        raise GranpError(f"{path}: not readable as NGSIM data ({' '.join(str(exc).split())})") from None
    df = pd.DataFrame({c: table.column(mapping[c]).to_pandas() for c in cols})
    if not _all_finite(df) or df["Location"].isna().any():
        _diagnose_csv(path, header, mapping)
    if df.empty:
        raise GranpError(f"{path}: no data rows")
    names, codes = np.unique(df["Location"].cat.categories.str.strip().str.lower(), return_inverse=True)
    df["Location"] = pd.Categorical.from_codes(codes.reshape(-1)[df["Location"].cat.codes.to_numpy()], names)
    # Quoted fields may hold newlines in principle; NGSIM's do not, so row i is line i + 2.
    df["line"] = np.arange(2, len(df) + 2)
    return df


def _diagnose_csv(path: Path, header: list[str], mapping: dict[str, str]) -> None:
    index = {name: header.index(col) for name, col in mapping.items()}
    with open(path, newline="", encoding="utf-8", errors="replace") as f:
        reader = csv.reader(f)
        next(reader)
        for no, fields in enumerate(reader, 2):
            if len(fields) != len(header):
                raise GranpError(
                    f"{path}: line {no}: expected {len(header)} columns as in the header, found {len(fields)}"
                )
            _check_cells(path, no, USED, [fields[index[c]] for c in USED])
            if not fields[index["Location"]].strip():
                raise GranpError(f"{path}: line {no}, column 'Location': empty")
