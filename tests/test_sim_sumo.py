"""Short SUMO runs checking the shape and the invariants of the simulated tracks."""

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("sumo")

from granp.core.errors import GranpError  # noqa: E402
from granp.sim import RawTraffic, SimConfig, simulate  # noqa: E402

pytestmark = [pytest.mark.sim, pytest.mark.slow]  # runs SUMO


DENSE = SimConfig(minutes=2, seed=3, flow_upper=3300, flow_lower=3300)
LANES = {1: {2, 3, 4}, 2: {6, 7, 8}}


@pytest.fixture(scope="module")
def dense_run(tmp_path_factory) -> tuple[RawTraffic, list[float]]:
    reported: list[float] = []
    raw = simulate(DENSE, tmp_path_factory.mktemp("dense"), reported.append)
    return raw, reported


@pytest.fixture(scope="module")
def dense(dense_run) -> RawTraffic:
    return dense_run[0]


@pytest.fixture(scope="module")
def with_direction(dense) -> pd.DataFrame:
    return dense.tracks.merge(dense.vehicles[["id", "drivingDirection"]], on="id")


def test_columns_and_dtypes(dense):
    expected = {
        "id": "int64",
        "frame": "int64",
        "x_center": "float64",
        "y_center": "float64",
        "xVelocity": "float64",
        "yVelocity": "float64",
        "xAcceleration": "float64",
        "yAcceleration": "float64",
        "laneId": "int64",
    }
    assert {c: str(t) for c, t in dense.tracks.dtypes.items()} == expected
    assert list(dense.vehicles.columns) == ["id", "class", "drivingDirection", "length", "width"]
    assert dense.frame_rate == 25
    assert dense.n_frames == 2 * 60 * 25
    assert len(dense.vehicles) > 100


def test_vehicles_are_numbered_by_first_appearance(dense):
    vehicles = dense.vehicles
    assert vehicles["id"].tolist() == list(range(1, len(vehicles) + 1))
    assert set(dense.tracks["id"]) == set(vehicles["id"])
    first_frames = dense.tracks.groupby("id")["frame"].min()
    assert first_frames.is_monotonic_increasing
    assert set(vehicles["class"]) == {"Car", "Truck"}
    assert set(vehicles["drivingDirection"]) == {1, 2}
    trucks = vehicles[vehicles["class"] == "Truck"]
    assert (trucks["length"] > vehicles.loc[vehicles["class"] == "Car", "length"].max()).all()


def test_tracks_are_sorted_and_contiguous(dense):
    tracks = dense.tracks
    assert tracks[["id", "frame"]].equals(tracks[["id", "frame"]].sort_values(["id", "frame"], ignore_index=True))
    frames = tracks.groupby("id")["frame"]
    assert ((frames.max() - frames.min() + 1) == frames.size()).all()
    assert tracks["frame"].min() == 1
    assert tracks["frame"].max() == dense.n_frames


def test_positions_stay_in_window(dense):
    assert dense.tracks["x_center"].between(0, 420).all()
    all_markings = dense.upper_markings + dense.lower_markings
    assert dense.tracks["y_center"].between(min(all_markings), max(all_markings)).all()


def test_markings_follow_highd_layout(dense):
    upper, lower = dense.upper_markings, dense.lower_markings
    assert len(upper) == len(lower) == 4
    assert upper == sorted(upper) and lower == sorted(lower)
    assert upper[-1] < lower[0]  # upper carriageway above the median
    assert np.allclose(np.diff(upper + lower)[[0, 1, 2, 4, 5, 6]], 3.75)


def test_velocity_sign_matches_direction(with_direction):
    leftbound = with_direction["drivingDirection"] == 1
    assert (with_direction.loc[leftbound, "xVelocity"] < 0).all()
    assert (with_direction.loc[~leftbound, "xVelocity"] > 0).all()


def test_lane_ids_per_direction(with_direction):
    for direction, lanes in LANES.items():
        seen = set(with_direction.loc[with_direction["drivingDirection"] == direction, "laneId"])
        assert seen == lanes


def test_trucks_keep_to_the_outer_lanes(dense):
    tracks = dense.tracks.merge(dense.vehicles[["id", "class"]], on="id")
    # SUMO's rightmost lane must become the outer lane of each carriageway.
    truck_lanes = tracks.loc[tracks["class"] == "Truck", "laneId"].value_counts()
    assert truck_lanes.index[:2].tolist() in ([2, 8], [8, 2])


def test_lane_changes_happen_and_are_smooth(dense):
    tracks = dense.tracks
    changes = tracks.groupby("id")["laneId"].agg(lambda lane: lane.diff().fillna(0).ne(0).sum())
    assert (changes > 0).sum() >= 3
    assert tracks["yAcceleration"].abs().max() < 4.0
    assert tracks["yVelocity"].abs().max() < 2.0


def test_no_collisions(dense):
    assert dense.collisions == 0


def test_progress_rises_to_one(dense_run):
    _, reported = dense_run
    assert len(reported) > 10
    assert all(0 < value <= 1 for value in reported)
    assert reported == sorted(reported)
    assert reported[-1] == 1.0


def test_same_config_gives_identical_output(dense, tmp_path):
    again = simulate(DENSE, tmp_path)
    pd.testing.assert_frame_equal(dense.tracks, again.tracks)
    pd.testing.assert_frame_equal(dense.vehicles, again.vehicles)


def test_other_seed_gives_other_output(dense, tmp_path):
    other = simulate(SimConfig(minutes=2, seed=4, flow_upper=3300, flow_lower=3300), tmp_path)
    assert not other.tracks.equals(dense.tracks)


def test_wave_zone_slows_its_direction_at_the_window_end(tmp_path):
    # The upper carriageway's zone falls to 10 m/s at 70 s and stays there; the lower one has none.
    slowed = ((0.0, 40.0), (60.0, 40.0), (70.0, 10.0))
    config = SimConfig(minutes=1, seed=2, flow_upper=1800, flow_lower=1800, warmup_s=60, zone_speed_knots_upper=slowed)
    raw = simulate(config, tmp_path)
    assert raw.collisions == 0
    tracks = raw.tracks.merge(raw.vehicles[["id", "drivingDirection"]], on="id")
    late = tracks[tracks["frame"] > 30 * 25]  # 30 s after the zone slowed
    speed = late["xVelocity"].abs()
    upper, lower = late["drivingDirection"] == 1, late["drivingDirection"] == 2
    # direction 1 drives towards x = 0: its window ends at x = 0, direction 2's at x = 420
    end_upper, end_lower = upper & (late["x_center"] < 40), lower & (late["x_center"] > 380)
    start_upper = upper & (late["x_center"] > 380)
    assert speed[end_upper].mean() < 15.0  # braked towards 10 m/s times the speed factors
    assert speed[end_lower].mean() > 25.0 and speed[start_upper].mean() > 25.0


def test_two_lanes_per_direction(tmp_path):
    raw = simulate(SimConfig(minutes=1, seed=1, lanes_per_direction=2), tmp_path)
    assert set(raw.tracks["laneId"]) == {2, 3, 5, 6}
    assert len(raw.upper_markings) == len(raw.lower_markings) == 3


@pytest.mark.parametrize(
    "changes",
    [
        {"minutes": 0},
        {"lanes_per_direction": 5},
        {"ramp_share": 1.0},
        {"flow_upper": -1},
        {"truck_share": 1.5},
        {"seed": -1},
        {"demand_knots_upper": ((100.0, 1.0), (50.0, 1.0))},
        {"demand_knots_lower": ((0.0, -0.5),)},
        {"zone_speed_knots_upper": ((10.0, 40.0), (5.0, 20.0))},
        {"zone_speed_knots_lower": ((0.0, 0.0),)},
    ],
)
def test_invalid_configs_are_rejected(changes):
    with pytest.raises(GranpError, match=f"option '{next(iter(changes))}': must be"):
        SimConfig(**{"minutes": 1, "seed": 0, **changes})


def test_recorded_area_covers_every_kept_row(tmp_path):
    # SUMO writes FCD only inside this polygon: it must hold every position the tracks keep.
    import xml.etree.ElementTree as ET

    from granp.sim.network import RoadLayout
    from granp.sim.sumo import _write_recorded_area
    from granp.sim.tracks import recorded_x_range as _recorded_x_range

    layout = RoadLayout(3)
    _write_recorded_area(tmp_path / "area.xml", layout)
    (poly,) = ET.parse(tmp_path / "area.xml").getroot()
    xs, ys = zip(*(map(float, p.split(",")) for p in poly.get("shape").split()))
    x_low, x_high = _recorded_x_range(layout)
    assert min(xs) < x_low and max(xs) > x_high
    sumo_y = [-m for m in layout.upper_markings + layout.lower_markings]  # SUMO y is the negated image y
    assert min(ys) < min(sumo_y) and max(ys) > max(sumo_y)
    assert x_low < layout.window_start and x_high > layout.window_start + 420


RAMPS = SimConfig(minutes=1, seed=2, lanes_per_direction=4, ramps=True, flow_upper=2400, flow_lower=2400, warmup_s=60)


@pytest.fixture(scope="module")
def ramps(tmp_path_factory) -> pd.DataFrame:
    raw = simulate(RAMPS, tmp_path_factory.mktemp("ramps"))
    assert raw.collisions == 0
    # Four through lanes and the ramps' extra lane on each carriageway's outer side.
    assert raw.upper_markings == [8.5 + 3.75 * i for i in range(6)]
    assert raw.lower_markings == [31.75 + 3.75 * i for i in range(6)]
    return raw.tracks.merge(raw.vehicles[["id", "drivingDirection"]], on="id")


def test_ramps_and_four_lanes_are_numbered_in_lateral_order(ramps):
    # highD numbers the regions between all markings top down: the upper carriageway's extra
    # lane is 2 (the top, its outer side), the lower one's 12 (the bottom).
    for direction, lanes in ((1, set(range(2, 7))), (2, set(range(8, 13)))):
        assert set(ramps.loc[ramps["drivingDirection"] == direction, "laneId"]) == lanes
    assert ramps["y_center"].between(8.5, 50.5).all()
    lane, vid = ramps["laneId"].to_numpy(), ramps["id"].to_numpy()
    same = vid[1:] == vid[:-1]
    assert np.abs(np.diff(lane))[same].max() == 1  # one lane at a time, never a jump


def test_vehicles_merge_from_and_exit_into_the_extra_lane_in_the_window(ramps):
    s = np.where(ramps["drivingDirection"] == 1, 420 - ramps["x_center"], ramps["x_center"])
    extra = np.where(ramps["drivingDirection"] == 1, 2, 12)
    outer = np.where(ramps["drivingDirection"] == 1, 3, 11)
    lane, vid = ramps["laneId"].to_numpy(), ramps["id"].to_numpy()
    step = np.flatnonzero((vid[1:] == vid[:-1]) & (lane[1:] != lane[:-1])) + 1
    merges = step[(lane[step - 1] == extra[step]) & (lane[step] == outer[step])]
    exits = step[(lane[step - 1] == outer[step]) & (lane[step] == extra[step])]
    # About 8 vehicles per minute come from the on-ramps; some merge in the 30 m before the window.
    assert len(merges) >= 3 and len(exits) >= 5
    # merges on the acceleration lane (it ends 220 m in), exits on the deceleration lane (the last 140 m)
    assert (s[merges] < 225).all() and (s[exits] > 275).all()
    on_extra = lane == extra
    assert not (on_extra & (s > 225) & (s < 275)).any()  # no extra lane between them


@pytest.mark.parametrize("lanes, ramps", [(2, False), (4, False), (3, True), (4, True)])
def test_network_lanes_lie_between_the_markings(lanes, ramps, tmp_path):
    # Every lane's centre line is midway between two markings, SUMO's lane 0 on the outer side.
    import xml.etree.ElementTree as ET

    from granp.sim.network import RoadLayout, build_network
    from granp.sim.sumo import _sumo_binary

    layout = RoadLayout(lanes, lane_drop=True, wave_zone=True, ramps=ramps)
    net = ET.parse(build_network(layout, _sumo_binary("netconvert"), tmp_path)).getroot()
    centres = {}
    for edge in net.findall("edge"):
        if edge.get("function") != "internal" and not edge.get("id").endswith(("_on", "_off")):
            for lane in edge.findall("lane"):
                ys = {round(-float(p.split(",")[1]), 3) for p in lane.get("shape").split()}
                assert len(ys) == 1  # straight along the road
                centres[lane.get("id")] = ys.pop()
    for name, marks in (("upper", layout.upper_markings), ("lower", layout.lower_markings)):
        mids = [(a + b) / 2 for a, b in zip(marks, marks[1:])]
        outer = mids if name == "upper" else mids[::-1]  # outer lane first, as SUMO counts
        assert centres[f"{name}_0"] == pytest.approx(outer[int(ramps)], abs=0.01)
        assert centres[f"{name}_{lanes - 1}"] == pytest.approx(outer[-1], abs=0.01)  # the median lane
        if ramps:
            for suffix in ("_acc", "_dec"):
                assert centres[f"{name}{suffix}_0"] == pytest.approx(outer[0], abs=0.01)
                assert centres[f"{name}{suffix}_{lanes}"] == pytest.approx(outer[-1], abs=0.01)
