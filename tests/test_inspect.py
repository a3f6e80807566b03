import json

import pytest

from conftest import handmade_recording
from granp.analysis.inspect import recording_stats
from granp.cli import main
from granp.io.highd import write_recording


def test_inspect_json_known_answers(tmp_path, capsys):
    write_recording(handmade_recording(), tmp_path)
    assert main(["inspect", "--recordings", str(tmp_path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)["recordings"][0]
    assert (s["vehicles"], s["cars"], s["trucks"]) == (5, 4, 1)
    assert s["duration_s"] == 4.0
    # Vehicles crossing the window's middle in 4 s: two in direction 1, three in direction 2.
    assert s["flow_veh_per_h"] == {"1": 1800.0, "2": 2700.0}
    # Cars: three at 108 km/h, one at 99 km/h, row-weighted.
    assert s["speed_kmh"]["Car"]["mean"] == pytest.approx((3 * 108 + 99) / 4, abs=0.01)
    assert s["speed_kmh"]["Truck"]["mean"] == pytest.approx(99.0)
    assert s["lane_changes_per_vehicle"] == pytest.approx(1 / 5)
    # Vehicle 1 follows 2 at 25.5 m and 30 m/s (0.85 s) in 100 rows; the truck follows 5 at 1.1 s in 50.
    assert s["median_thw_s"] == pytest.approx(0.85)
    assert s["collisions"] == 0
    assert s["lat_acc_p999_ms2"] == pytest.approx(0.5)


def test_inspect_text(tmp_path, capsys):
    write_recording(handmade_recording(), tmp_path)
    assert main(["inspect", "--recordings", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "5 vehicles (4 cars, 1 trucks)" in out and "collisions: 0" in out


def test_collision_is_detected():
    assert recording_stats(handmade_recording(collide=True))["collisions"] == 1


def test_time_space_points_known_answers():
    from granp.plots.time_space import time_space_points

    rec = handmade_recording()
    p2 = time_space_points(rec, 2)
    # Vehicles 1, 2, 4 (direction 2) for 4 s at 25 Hz, drawn at 5 Hz: 20 points each.
    assert len(p2["time_s"]) == 3 * 20
    assert sorted(set(p2["time_s"].round(2)))[:3] == [0.0, 0.2, 0.4]
    # Positions from the upstream end of the observed road: vehicles 1 and 4 start at its lowest x (100 m).
    assert p2["position_m"].min() == pytest.approx(0.0, abs=0.01)
    assert p2["speed_kmh"] == pytest.approx(108.0, abs=0.05)
    p1 = time_space_points(rec, 1)
    # Direction 1 drives towards -x: the truck starts at the largest x, so at position 0, then advances 27.5 m/s.
    first = p1["time_s"] == 0
    assert sorted(p1["position_m"][first].round(1)) == [0.0, 40.0]
    # The last point drawn is frame 96 (t = 3.8 s).
    assert p1["position_m"].max() == pytest.approx(40 + 27.5 * 3.8, abs=0.05)


def test_inspect_plot_writes_a_png(tmp_path, capsys):
    write_recording(handmade_recording(), tmp_path / "highd")
    out = tmp_path / "figs" / "ts.png"
    assert main(["inspect", "--recordings", str(tmp_path / "highd"), "--plot", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.parent.glob(".*tmp*"))


def test_inspect_plot_needs_png(tmp_path, capsys):
    write_recording(handmade_recording(), tmp_path)
    assert main(["inspect", "--recordings", str(tmp_path), "--plot", str(tmp_path / "ts.jpg")]) == 2
    assert "expected a .png file name" in capsys.readouterr().err
    assert not (tmp_path / "ts.jpg").exists()
