"""`granp convert ngsim`: hand-made NGSIM files with known answers, bad input, and a round trip."""

import json

import numpy as np
import pandas as pd
import pytest

from granp.cli import main
from granp.core.errors import GranpError
from granp.io.highd import read_recording
from granp.io.ngsim import FT, RAW_COLUMNS
from granp.io.ngsim_convert import ConvertOptions, convert_ngsim, smooth_positions
from granp.io.ngsim_writer import ngsim_rows, one_way_10hz, write_ngsim

T0 = 1113433135200  # ms


def vehicle(vid, lane, local_x, y0=100.0, speed=50.0, frames=30, first=1, cls=2, length=15.0, width=6.0, t0=T0):
    """NGSIM rows of a vehicle driving straight at `speed` ft/s: Local_Y = y0 + speed * t."""
    f = np.arange(first, first + frames)
    t = (f - first) / 10
    return pd.DataFrame(
        {
            "Vehicle_ID": vid, "Frame_ID": f, "Total_Frames": frames, "Global_Time": t0 + (f - 1) * 100,
            "Local_X": local_x, "Local_Y": y0 + speed * t, "Global_X": 0.0, "Global_Y": 0.0,
            "v_Length": length, "v_Width": width, "v_Class": cls, "v_Vel": speed, "v_Acc": 0.0,
            "Lane_ID": lane, "Preceding": 0, "Following": 0, "Space_Headway": 0.0, "Time_Headway": 0.0,
        },
        columns=RAW_COLUMNS,
    )  # fmt: skip


def write_raw(path, *parts):
    rows = pd.concat(parts, ignore_index=True)
    write_ngsim(rows, path, "raw")
    return path


@pytest.fixture
def road(tmp_path):
    """Four NGSIM lanes whose ids are not in lateral order: 1 (6 ft), 2 (18 ft), 7 (30 ft), 6 (42 ft)."""
    return write_raw(
        tmp_path / "trajectories.txt",
        vehicle(1, 1, 6.0),
        vehicle(2, 2, 18.0, y0=200.0, cls=3, length=40.0, width=8.5),
        vehicle(3, 7, 30.0, y0=150.0, cls=1, length=7.0, width=3.0),
        vehicle(4, 6, 42.0, y0=120.0),
    )


def convert(inputs, out, **kw):
    convert_ngsim([str(p) for p in inputs], out, ConvertOptions(**kw), log=lambda *_: None)
    return read_recording(out, 1)


def test_positions_boxes_lanes_direction(road, tmp_path):
    rec = convert([road], tmp_path / "out")
    t, meta = rec.tracks, rec.tracks_meta.set_index("id")
    v1 = t[t["id"] == 1]
    # Local_Y is the front centre: highD's box starts one length behind it; Local_X the lateral centre.
    assert np.allclose(v1["x"], ((100.0 + 50.0 * (v1["frame"] - 1) / 10) - 15.0) * FT, atol=0.006)
    assert np.allclose(v1["y"], (6.0 - 3.0) * FT, atol=0.006)
    assert np.allclose(v1["width"], 15.0 * FT, atol=0.006) and np.allclose(v1["height"], 6.0 * FT, atol=0.006)
    assert np.allclose(v1["xVelocity"], 50.0 * FT, atol=0.006) and np.allclose(v1["yVelocity"], 0.0)
    assert v1["frame"].tolist() == list(range(1, 31))
    assert set(meta["drivingDirection"]) == {2}
    assert rec.upper_markings == [] and rec.frame_rate == 10
    # Lanes in lateral order, whatever NGSIM calls them; NGSIM's id kept.
    lanes = pd.read_csv(tmp_path / "out" / "01_tracks.csv").groupby("id")[["laneId", "ngsimLaneId"]].first()
    assert lanes.loc[[1, 2, 3, 4], "ngsimLaneId"].tolist() == [1, 2, 7, 6]
    assert lanes.loc[[1, 2, 3, 4], "laneId"].tolist() == [2, 3, 4, 5]
    # Markings halfway between lane centres (12 ft apart), the outer ones half a spacing beyond.
    assert np.allclose(rec.lower_markings, np.array([0.0, 12.0, 24.0, 36.0, 48.0]) * FT, atol=0.006)
    # The motorcycle is a Car that keeps its class; the truck a Truck.
    assert meta.loc[3, "class"] == "Car" and meta.loc[2, "class"] == "Truck"
    raw_meta = pd.read_csv(tmp_path / "out" / "01_tracksMeta.csv").set_index("id")
    assert raw_meta.loc[[1, 2, 3, 4], "ngsimClass"].tolist() == [2, 3, 1, 2]
    # Vehicle 4 (lane 6, right of lane 7) has vehicle 3 to its left, behind it when 150 > 120 ft.
    assert (t[t["id"] == 4]["leftPrecedingId"] == 3).all()
    config = json.loads((tmp_path / "out" / "conversion.json").read_text())
    assert config["recordings"][0]["lanes"] == {"1": 2, "2": 3, "7": 4, "6": 5}


def test_csv_layout_gives_the_same_recording(road, tmp_path):
    rows = pd.read_csv(road, sep=r"\s+", header=None, names=RAW_COLUMNS)
    write_ngsim(rows, tmp_path / "export.csv", "csv", location="us-101")
    a = convert([road], tmp_path / "a")
    b = convert([tmp_path / "export.csv"], tmp_path / "b")
    pd.testing.assert_frame_equal(a.tracks, b.tracks)
    assert pd.read_csv(tmp_path / "b" / "01_recordingMeta.csv")["ngsimLocation"].iloc[0] == "us-101"


def test_reused_ids_become_new_tracks_in_order_of_appearance(tmp_path):
    path = write_raw(
        tmp_path / "t.txt", vehicle(5, 1, 6.0, frames=20), vehicle(5, 2, 18.0, first=40), vehicle(3, 1, 6.0, first=10)
    )
    rec = convert([path], tmp_path / "out")
    meta = pd.read_csv(tmp_path / "out" / "01_tracksMeta.csv")
    # 5 (frames 1-20), then 3 (from 10), then 5 again (from 40): 2.0 s unseen is a new track.
    assert meta["ngsimVehicleId"].tolist() == [5, 3, 5]
    assert meta[["initialFrame", "finalFrame"]].values.tolist() == [[1, 20], [10, 39], [40, 69]]
    assert len(rec.tracks) == 80


def test_exact_duplicates_are_dropped(road, tmp_path):
    rows = pd.read_csv(road, sep=r"\s+", header=None, names=RAW_COLUMNS)
    dup = write_raw(tmp_path / "dup.txt", rows, rows.iloc[[3, 40]])
    a = convert([road], tmp_path / "a")
    b = convert([dup], tmp_path / "b")
    pd.testing.assert_frame_equal(a.tracks, b.tracks)


def test_periods_of_a_location_become_recordings(tmp_path):
    late = T0 + 3_600_000
    rows = pd.concat([vehicle(1, 1, 6.0), vehicle(1, 1, 6.0, t0=late), vehicle(2, 2, 18.0, t0=late)], ignore_index=True)
    arterial = vehicle(9, 1, 6.0)
    write_ngsim(rows, tmp_path / "i80.csv", "csv", location="i-80")
    write_ngsim(arterial, tmp_path / "lank.csv", "csv", location="lankershim")
    convert_ngsim([tmp_path / "i80.csv", tmp_path / "lank.csv"], tmp_path / "out", log=lambda *_: None)
    config = json.loads((tmp_path / "out" / "conversion.json").read_text())
    assert [(r["location"], r["vehicles"]) for r in config["recordings"]] == [("i-80", 1), ("i-80", 2)]
    assert config["recordings"][1]["start_global_time_ms"] == late
    convert_ngsim(
        [tmp_path / "lank.csv"], tmp_path / "art", ConvertOptions(locations=("lankershim",)), log=lambda *_: None
    )
    assert pd.read_csv(tmp_path / "art" / "01_recordingMeta.csv")["ngsimLocation"].iloc[0] == "lankershim"


def test_smoothing_reduces_noise_and_keeps_length(tmp_path):
    rng = np.random.default_rng(0)
    truth = 100.0 + 50.0 * np.arange(200) / 10
    noisy = truth + rng.normal(0, 1.0, 200)
    track = np.zeros(200, dtype=np.int64)
    smooth = smooth_positions(noisy, track)
    assert smooth.shape == noisy.shape
    # Linear motion is kept (the kernel is symmetric), noise falls to a fraction.
    inner = slice(20, 180)
    assert np.sqrt(np.mean((smooth[inner] - truth[inner]) ** 2)) < 0.4 * np.sqrt(
        np.mean((noisy[inner] - truth[inner]) ** 2)
    )
    assert smooth[0] == noisy[0] and smooth[-1] == noisy[-1]  # the window shrinks to nothing at the ends
    v = vehicle(1, 1, 6.0, frames=60)
    v["Local_Y"] += rng.normal(0, 1.0, 60)
    rec = convert([write_raw(tmp_path / "n.txt", v)], tmp_path / "out", smooth=True)
    vx = rec.tracks["xVelocity"].to_numpy()[10:-10]
    assert abs(np.mean(vx) - 50.0 * FT) < 0.3 and np.std(vx) < 1.5


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda lines: lines.__setitem__(2, lines[2] + " 7"), "line 3: expected 18 whitespace-separated columns"),
        (
            lambda lines: lines.__setitem__(4, lines[4].replace("15.000", "abc", 1)),
            "line 5, column 'v_Length': non-numeric value 'abc'",
        ),
        (
            lambda lines: lines.__setitem__(4, lines[4].replace("15.000", "nan", 1)),
            "line 5, column 'v_Length': non-numeric value 'nan'",
        ),
        (lambda lines: lines.pop(6), "vehicle 1 jumps from frame 6 to 8 (200 ms"),
        (
            lambda lines: lines.insert(3, lines[3].replace("6.000", "7.000", 1)),
            "vehicle 1 has two different rows for Global_Time",
        ),
    ],
)
def test_bad_input_is_one_line_exit_2_and_nothing_written(road, tmp_path, capsys, edit, message):
    lines = road.read_text().splitlines()
    edit(lines)
    bad = tmp_path / "bad.txt"
    bad.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    assert main(["convert", "ngsim", str(road), str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and str(bad) in err and "\n" not in err and "Traceback" not in err
    assert not out.exists() and not any(p.name.startswith(".out") for p in tmp_path.iterdir())


def test_other_errors(road, tmp_path):
    with pytest.raises(GranpError, match="missing column 'Total_Frames' in the header"):
        (tmp_path / "h.csv").write_text("Vehicle_ID,Frame_ID\n1,2\n")
        convert([tmp_path / "h.csv"], tmp_path / "a")
    with pytest.raises(GranpError, match="unknown v_Class 4"):
        convert([write_raw(tmp_path / "c.txt", vehicle(1, 1, 6.0, cls=4))], tmp_path / "b")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    with pytest.raises(GranpError, match="exists and is not empty"):
        convert([road], tmp_path / "full")


def _samples(root):
    from granp.data.prepared import PreparedData

    data = PreparedData(root)
    out = {}
    for name in ("train", "val", "test"):
        split = data.split(name)
        b = split[np.arange(len(split))]
        out[name] = {k: b[k].numpy() for k in ("recording", "vehicle", "frame", "hist", "fut", "lat_label", "nbr_mask")}
    return out


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """One minute of SUMO traffic, both directions, as one-way 10 Hz recordings."""
    pytest.importorskip("sumo")
    from granp.io.derive import build_recording
    from granp.sim import SimConfig, simulate

    raw = simulate(SimConfig(minutes=1.5, seed=2, flow_upper=3000, flow_lower=3000), tmp_path_factory.mktemp("sim"))
    rec = build_recording(raw.tracks, raw.vehicles, raw.upper_markings, raw.lower_markings, raw.frame_rate, 1, 420.0)
    return [one_way_10hz(rec, d, recording_id=i) for i, d in ((1, 2), (2, 1))]


@pytest.mark.slow
def test_round_trip_highd_and_ngsim_prepare_to_the_same_samples(simulated, tmp_path):
    from granp.data.preparation import prepare
    from granp.io.highd import write_recording

    for rec in simulated:
        write_recording(rec, tmp_path / "highd")
        write_ngsim(ngsim_rows(rec), tmp_path / "ngsim" / f"part{rec.id}.txt", "raw")
    convert_ngsim(
        [tmp_path / "ngsim" / "part1.txt", tmp_path / "ngsim" / "part2.txt"], tmp_path / "conv", log=lambda *_: None
    )
    for src in ("highd", "conv"):
        prepare(tmp_path / src, tmp_path / f"{src}_prep", log=lambda *_: None)
    a, b = _samples(tmp_path / "highd_prep"), _samples(tmp_path / "conv_prep")
    assert sum(len(a[s]["frame"]) for s in a) > 200
    for name in a:
        for key in ("recording", "vehicle", "frame", "lat_label", "nbr_mask"):
            assert np.array_equal(a[name][key], b[name][key]), (name, key)
        # Positions agree to NGSIM's 0.001 ft and highD's centimetres; speeds include the rounding of both.
        assert np.abs(a[name]["fut"] - b[name]["fut"]).max() < 0.02
        assert np.abs(a[name]["hist"][..., :2] - b[name]["hist"][..., :2]).max() < 0.02
        assert np.abs(a[name]["hist"][..., 2] - b[name]["hist"][..., 2]).max() < 0.05
    # Some samples change lanes: the lateral order of the renumbered lanes is what the labels see.
    assert any((a[s]["lat_label"] != 0).any() for s in a)


def test_highd_reader_accepts_an_empty_carriageway_only_without_its_traffic(road, tmp_path):
    rec = convert([road], tmp_path / "out")
    assert rec.upper_markings == [] and len(rec.tracks_meta) == 4
    meta = tmp_path / "out" / "01_tracksMeta.csv"
    table = pd.read_csv(meta)
    table.loc[1, "drivingDirection"] = 1
    table.to_csv(meta, index=False)
    with pytest.raises(
        GranpError,
        match="line 3, column 'drivingDirection': vehicle 2 drives in direction 1, but 01_recordingMeta.csv has no upperLaneMarkings",
    ):
        read_recording(tmp_path / "out", 1)


def test_api_predicts_on_a_converted_recording(tiny_run, tmp_path, one_thread):
    from granp.serving.predictor import Predictor

    # Two lone vehicles (no neighbour in the grid): 4 s at 50 ft/s, 30 ft apart laterally.
    path = write_raw(tmp_path / "t.txt", vehicle(1, 1, 6.0, frames=40), vehicle(2, 2, 36.0, y0=600.0, frames=40))
    convert([path], tmp_path / "out")
    out = Predictor.load(tiny_run["out"] / "checkpoints" / "best.ckpt").predict_recording(
        tmp_path / "out", recording_id=1, frame=35
    )
    assert sorted(out) == [1, 2]
    mean, frames = out[1]["mean_xy"], out[1]["frames"]
    assert mean.shape == (25, 2) and list(frames[[0, -1]]) == [37, 85]
    # Centre at frame 35: front 100 + 50 * 3.4 ft minus half the 15 ft length; 0.2 s later about 10 ft further.
    centre_35 = (100.0 + 50.0 * 3.4 - 7.5) * FT
    assert abs(mean[0, 0] - (centre_35 + 10.0 * FT)) < 0.5 and abs(mean[0, 1] - 6.0 * FT) < 0.3


def test_command_line(road, tmp_path, capsys):
    rows = pd.read_csv(road, sep=r"\s+", header=None, names=RAW_COLUMNS)
    write_ngsim(rows, tmp_path / "export.csv", "csv", location="us-101")
    assert main(["convert", "ngsim", str(tmp_path / "export.csv"), "--out", str(tmp_path / "a"), "--smooth"]) == 0
    assert "wrote 1 recording(s)" in capsys.readouterr().out
    config = json.loads((tmp_path / "a" / "conversion.json").read_text())
    assert config["smooth"] is True and config["locations"] == ["us-101", "i-80"]
    argv = [
        "convert",
        "ngsim",
        str(tmp_path / "export.csv"),
        "--out",
        str(tmp_path / "b"),
        "--locations",
        "us-101,peachtree",
    ]
    assert main(argv) == 2
    assert "--locations: no rows for peachtree (found us-101)" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()
