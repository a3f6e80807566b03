"""Known answers of `granp realism` on a hand-made recording with analytic motions."""

import json

import numpy as np
import pytest

from conftest import lane_centre, synthetic_recording
from granp.analysis.realism import realism
from granp.cli import main
from granp.data.preparation import prepare
from granp.data.prepared import PreparedData
from granp.io.highd import write_recording

SECONDS = 12.0
V_SLOW, DECEL = 20.0, 1.0  # vehicle 10 brakes from 72 km/h at 1 m/s^2
V_FAST = 30.0
T_LANE = 10.0  # vehicle 9's lane id switches here (its position stays)


def _vehicles():
    last = int(SECONDS * 25) + 1
    # Vehicles 1-8 (train and val by the 70/10/20 id blocks) only fill the other splits.
    out = [{"id": i, "direction": 2, "frames": (1, last), "x": lambda t, i=i: 10.0 * i + V_FAST * t,
            "y": lambda t: lane_centre(6), "lane": lambda t: 6} for i in range(1, 9)]  # fmt: skip
    out.append({"id": 9, "direction": 2, "frames": (1, last), "x": lambda t: 5.0 + V_FAST * t,
                "y": lambda t: lane_centre(7), "lane": lambda t: 8 if t >= T_LANE else 7})  # fmt: skip
    out.append({"id": 10, "direction": 2, "frames": (1, last), "x": lambda t: 5.0 + V_SLOW * t - DECEL * t**2 / 2,
                "y": lambda t: lane_centre(8), "lane": lambda t: 8})  # fmt: skip
    return out


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    root = tmp_path_factory.mktemp("realism")
    rec = synthetic_recording(_vehicles())
    # Analytic speeds and accelerations (np.gradient is one-sided at the track ends).
    t = (rec.tracks["frame"].to_numpy() - 1) / 25
    braking = rec.tracks["id"].to_numpy() == 10
    rec.tracks["xVelocity"] = np.where(braking, V_SLOW - DECEL * t, V_FAST)
    rec.tracks["xAcceleration"] = np.where(braking, -DECEL, 0.0)
    write_recording(rec, root / "highd")
    prepare(root / "highd", root / "prep", log=lambda *_: None)
    return root / "prep"


def test_known_answers(prepared):
    r = realism(PreparedData(prepared).split("test"))
    # 12 s tracks at 5 Hz: rows 0..60, samples at rows 15..35, 21 per vehicle (vehicles 9 and 10).
    assert r["n_samples"] == 42
    assert r["n_samples_by_band"] == {"all": 42, "fast": 21, "slow": 21}
    h = np.arange(1, 6, dtype=float)
    # Constant velocity from the last 0.2 s step misses 0.5 a h^2 + 0.1 a h on a constant deceleration.
    miss = DECEL * (h**2 / 2 + 0.1 * h)
    assert r["cv_rmse_lon_m"]["slow"] == pytest.approx(miss, abs=2e-3)
    assert r["cv_rmse_lon_m"]["fast"] == pytest.approx([0.0] * 5, abs=2e-3)
    assert r["cv_rmse_lon_m"]["all"] == pytest.approx(miss / np.sqrt(2), abs=2e-3)
    assert r["cv_rmse_lat_m"]["all"] == pytest.approx([0.0] * 5, abs=1e-4)
    assert r["rms_acc_ms2"] == pytest.approx(DECEL / np.sqrt(2), abs=1e-3)
    assert r["rms_speed_change_3s_ms"] == pytest.approx(3 * DECEL / np.sqrt(2), abs=1e-3)
    assert r["share_below_80kmh"] == 0.5
    # Vehicle 10: mean future speed v - 2.5 is below 0.8 (v + 1.5) for every v <= 17 m/s.
    assert r["brake_share"] == 0.5
    # Vehicle 9's lane id changes at row 50: samples at rows 30-35 see it within 4 s ahead.
    assert r["lane_change_share"] == pytest.approx(6 / 42, abs=1e-4)


def test_cli_json_and_table(prepared, capsys):
    assert main(["realism", "--data", str(prepared), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["brake_share"] == 0.5
    assert main(["realism", "--data", str(prepared), "--split", "train"]) == 0
    out = capsys.readouterr().out
    assert "| brake share | 1.0-6.0 % | 0.0 % |" in out
    assert "train split: 147 samples (0 below 80 km/h), mean speed 108.0 km/h" in out


def test_missing_folder_is_a_clear_error(tmp_path, capsys):
    assert main(["realism", "--data", str(tmp_path / "nope")]) == 2
    assert "summary.json: not found" in capsys.readouterr().err
