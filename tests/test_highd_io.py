import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from conftest import handmade_recording
from granp.cli import main
from granp.core.errors import GranpError
from granp.io.highd import read_recording, read_recordings, recording_paths, write_recording
from granp.io.highd_schema import TRACKS_COLUMNS


def _tables_equal(a, b):
    for name in ("tracks", "tracks_meta", "recording_meta"):
        pd.testing.assert_frame_equal(getattr(a, name), getattr(b, name), check_exact=True)


def test_written_files_use_highd_layout(tmp_path, recording):
    paths = write_recording(recording, tmp_path)
    header = paths["tracks"].read_text().splitlines()[0].split(",")
    assert header == [name for name, _, _ in TRACKS_COLUMNS]
    meta_header = paths["tracksMeta"].read_text().splitlines()[0]
    assert meta_header.startswith("id,width,height,initialFrame,finalFrame,numFrames,class,drivingDirection")
    rmeta = pd.read_csv(paths["recordingMeta"])
    assert rmeta["upperLaneMarkings"].iloc[0] == "8.50;12.25;16.00;19.75"
    assert rmeta["frameRate"].iloc[0] == 25
    first = pd.read_csv(paths["tracks"]).iloc[0]
    # Top-left corner of a 4.5 m x 1.8 m box centred at (100, 27.625).
    assert first["frame"] == 1 and first["x"] == pytest.approx(97.75) and first["y"] == pytest.approx(26.72, abs=0.01)
    assert first["width"] == 4.5 and first["height"] == 1.8
    image = paths["image"].read_bytes()
    assert image[:8] == b"\x89PNG\r\n\x1a\n"


def test_round_trip_is_exact(tmp_path, recording):
    write_recording(recording, tmp_path / "a")
    first = read_recording(tmp_path / "a", 1)
    _tables_equal(first, recording)
    write_recording(first, tmp_path / "b")
    second = read_recording(tmp_path / "b", 1)
    _tables_equal(first, second)
    assert (tmp_path / "a" / "01_tracks.csv").read_bytes() == (tmp_path / "b" / "01_tracks.csv").read_bytes()


def test_optional_columns_may_be_absent(tmp_path, recording):
    paths = write_recording(recording, tmp_path)
    t = pd.read_csv(paths["tracks"]).drop(columns=["dhw", "thw", "ttc", "precedingId", "leftAlongsideId"])
    t.to_csv(paths["tracks"], index=False)
    rec = read_recording(tmp_path, 1)
    assert "dhw" not in rec.tracks and "laneId" in rec.tracks
    assert rec.tracks["id"].dtype == np.int64 and rec.tracks["x"].dtype == np.float64


def test_reads_a_folder(tmp_path):
    write_recording(handmade_recording(recording_id=1), tmp_path)
    write_recording(handmade_recording(recording_id=2), tmp_path)
    assert [r.id for r in read_recordings(tmp_path)] == [1, 2]


def _corrupt(tmp_path, recording, kind, edit):
    paths = write_recording(recording, tmp_path)
    path = paths[kind]
    if edit is None:
        path.unlink()
    else:
        edit(pd.read_csv(path, dtype=str, keep_default_na=False)).to_csv(path, index=False)
    return path


def _set(col, row, value):
    def edit(t):
        t.loc[row, col] = value
        return t

    return edit


CASES = [
    ("tracks", None, "01_tracks.csv: file not found"),
    ("tracks", lambda t: t.drop(columns=["xVelocity"]), "01_tracks.csv: missing column 'xVelocity'"),
    ("tracks", _set("x", 7, "abc"), "01_tracks.csv: line 9, column 'x': non-numeric value 'abc'"),
    ("tracks", _set("laneId", 3, ""), "01_tracks.csv: line 5, column 'laneId': non-numeric value '(empty)'"),
    ("tracks", _set("x", 7, "inf"), "01_tracks.csv: line 9, column 'x': non-finite value 'inf'"),
    ("tracks", _set("xVelocity", 4, "-inf"), "01_tracks.csv: line 6, column 'xVelocity': non-finite value '-inf'"),
    ("tracks", _set("y", 7, "nan"), "01_tracks.csv: line 9, column 'y': non-finite value 'nan'"),
    ("tracksMeta", _set("width", 1, "NaN"), "01_tracksMeta.csv: line 3, column 'width': non-finite value 'NaN'"),
    (
        "recordingMeta",
        _set("upperLaneMarkings", 0, "8.5;12.25;inf"),
        "01_recordingMeta.csv: line 2, column 'upperLaneMarkings': non-finite value 'inf'",
    ),
    (
        "tracks",
        lambda t: t.drop(index=[50]).reset_index(drop=True),
        "01_tracks.csv: line 52, column 'frame': vehicle 1 jumps from frame 50 to 52",
    ),
    (
        "tracksMeta",
        _set("drivingDirection", 2, "3"),
        "01_tracksMeta.csv: line 4, column 'drivingDirection': unknown value 3",
    ),
    (
        "tracksMeta",
        _set("numFrames", 0, "99"),
        "01_tracksMeta.csv: line 2, column 'numFrames': says 99 for vehicle 1, but 01_tracks.csv has 100",
    ),
    (
        "tracksMeta",
        lambda t: t.drop(index=[4]),
        "01_tracksMeta.csv: vehicle 5 appears in 01_tracks.csv but has no row here",
    ),
    (
        "recordingMeta",
        _set("numVehicles", 0, "7"),
        "01_recordingMeta.csv: line 2, column 'numVehicles': says 7, but 01_tracksMeta.csv lists 5",
    ),
    ("recordingMeta", _set("frameRate", 0, "0"), "01_recordingMeta.csv: line 2, column 'frameRate': must be positive"),
    (
        "recordingMeta",
        _set("lowerLaneMarkings", 0, "1;x"),
        "01_recordingMeta.csv: line 2, column 'lowerLaneMarkings': expected ';'-separated numbers",
    ),
    # Plausible-looking garbage: a new user's broken export.
    ("tracksMeta", _set("class", 1, "-inf"), "01_tracksMeta.csv: line 3, column 'class': unknown class '-inf'"),
    (
        "tracks",
        lambda t: t.rename(columns={"height": "precedingXVelocity", "precedingXVelocity": "height"}),
        "01_tracks.csv: line 2, column 'height': ",
    ),
    ("tracks", _set("height", 5, "0"), "01_tracks.csv: line 7, column 'height': 0 m is not a plausible vehicle width"),
    ("tracksMeta", _set("width", 2, "-4.5"), "01_tracksMeta.csv: line 4, column 'width': -4.5 m is not a plausible"),
    (
        "recordingMeta",
        _set("lowerLaneMarkings", 0, "30;25;21"),
        "01_recordingMeta.csv: line 2, column 'lowerLaneMarkings': need none or at least two ascending values",
    ),
]


@pytest.mark.parametrize("kind,edit,message", CASES)
def test_validation_errors_name_file_row_and_problem(tmp_path, recording, kind, edit, message):
    _corrupt(tmp_path, recording, kind, edit)
    with pytest.raises(GranpError) as err:
        read_recording(tmp_path, 1)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_implausible_values_are_refused_before_anything_is_written(tmp_path, recording):
    recording.tracks_meta.loc[1, "class"] = "Spaceship"
    with pytest.raises(GranpError, match="line 3, column 'class': unknown class 'Spaceship' .expected Car or Truck."):
        write_recording(recording, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_cli_reports_bad_input_on_one_line_with_status_2(tmp_path, recording):
    _corrupt(tmp_path, recording, "tracks", _set("y", 3, "1.2.3"))
    proc = subprocess.run(
        [sys.executable, "-m", "granp.cli", "inspect", "--recordings", str(tmp_path)], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "line 5, column 'y': non-numeric value '1.2.3'" in lines[0]
    assert "Traceback" not in proc.stderr


def test_failed_write_leaves_no_partial_file(tmp_path, recording, monkeypatch):
    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr("granp.io.highd._write_table", boom)
    with pytest.raises(OSError):
        write_recording(recording, tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_keeps_old_file_on_failure(tmp_path, recording, monkeypatch):
    paths = write_recording(recording, tmp_path)
    before = paths["tracks"].read_bytes()
    original = pd.DataFrame.to_csv

    def half_then_fail(self, path, *a, **k):
        original(self.head(3), path, *a, **k)
        raise OSError("interrupted")

    monkeypatch.setattr(pd.DataFrame, "to_csv", half_then_fail)
    with pytest.raises(OSError):
        write_recording(recording, tmp_path)
    assert paths["tracks"].read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in recording_paths(tmp_path, 1).values())


def test_inspect_missing_folder_exit_2(tmp_path, capsys):
    assert main(["inspect", "--recordings", str(tmp_path / "nope")]) == 2
    assert "not a folder" in capsys.readouterr().err
