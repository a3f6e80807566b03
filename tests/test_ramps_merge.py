"""The on-ramp drivers' own merge types in the generated SUMO routes (granp.sim.routes.RAMP_MERGE)."""

import xml.etree.ElementTree as ET

import numpy as np

from granp.sim.demand import sample_types, sample_vehicles
from granp.sim.network import RoadLayout
from granp.sim.routes import RAMP_DEPART_SPEED, RAMP_MERGE, RAMP_TYPE_SUFFIX, write_routes


def _routes(tmp_path, ramps: bool) -> ET.Element:
    rng = np.random.default_rng(0)
    types = sample_types(rng)
    vehicles = sample_vehicles(rng, types, {1: 2400.0, 2: 2400.0}, 0.18, 300.0, 3, ramp_share=0.1 if ramps else 0.0)
    write_routes(tmp_path / "demand.rou.xml", types, vehicles, RoadLayout(3, ramps=ramps).routes)
    return ET.parse(tmp_path / "demand.rou.xml").getroot()


def test_on_ramp_vehicles_merge_with_their_own_types(tmp_path):
    root = _routes(tmp_path, ramps=True)
    vtypes = {t.get("id"): t for t in root.iter("vType")}
    on = [v for v in root.iter("vehicle") if v.get("route").endswith("on")]
    others = [v for v in root.iter("vehicle") if not v.get("route").endswith("on")]
    assert on and others
    for v in on:
        ramp_type = vtypes[v.get("type")]
        assert v.get("type").endswith(RAMP_TYPE_SUFFIX) and v.get("departSpeed") == RAMP_DEPART_SPEED
        for name, value in RAMP_MERGE.items():
            assert float(ramp_type.get(name)) == value
        # the rest of the drawn type is unchanged
        base = vtypes[v.get("type").removesuffix(RAMP_TYPE_SUFFIX)]
        for name in ("length", "accel", "tau", "lcSpeedGain", "maxSpeedLat"):
            assert ramp_type.get(name) == base.get(name)
    assert not any(v.get("type").endswith(RAMP_TYPE_SUFFIX) for v in others)
    assert {v.get("departSpeed") for v in others} == {"last"}


def test_without_ramps_no_merge_types_are_written(tmp_path):
    root = _routes(tmp_path, ramps=False)
    assert not any(t.get("id").endswith(RAMP_TYPE_SUFFIX) for t in root.iter("vType"))
