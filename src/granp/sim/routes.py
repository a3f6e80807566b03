"""The demand as SUMO's route file: every sampled vehicle type as a vType, the on-ramp drivers' merge
types, the routes, and every vehicle with its departure (granp.sim.demand samples them)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from granp.sim.network import LANE_WIDTH

CAR_FOLLOW_MODEL = "IDM"
VCLASS = {"Car": "passenger", "Truck": "truck"}
MAX_SPEED = {"Car": 60.0, "Truck": 30.0}  # physical limits above any desired speed
EMERGENCY_DECEL = {"Car": 9.0, "Truck": 7.0}
# Vehicles enter at the speed of the one ahead in their lane: entering at the
# highest safe speed ("max") let slow entries pile up into a jam that fed
# itself at high flows, and the desired speed needs gaps so long behind lorries
# that the demand backs up.
DEPART_SPEED = "last"
# Drivers from the on-ramp (route "on") merge with a vType of their own (the drawn type's copy,
# id + RAMP_TYPE_SUFFIX), every other driver unchanged. LC2013 divides the gaps a lane change needs
# by lcAssertive: at the drawn 0.8-2.0 a driver finding no gap stops at the acceleration lane's end
# and the outer lane breaks down behind it; accepting a tenth of those gaps, as drivers running out
# of lane do, none stops up to 3000 veh/h (30: a collision at 3300). Entering the ramp at their
# desired speed they reach the acceleration lane at 70-90 km/h, as from a ramp's curve, and find
# gaps sooner (docs/experiments/2026-12-22-ramps-and-four-lanes.md, "Follow-up: an on-ramp merge model").
RAMP_TYPE_SUFFIX = "_on"
RAMP_MERGE = {"lcAssertive": 10.0}
RAMP_DEPART_SPEED = "desired"


def _vtype_xml(t: dict) -> str:
    cls = t["class"]
    sampled = " ".join(
        f'{name}="{value:.3f}"' for name, value in t.items() if name not in ("type_id", "class", "lc_duration")
    )
    return (
        f'  <vType id="{t["type_id"]}" vClass="{VCLASS[cls]}" '
        f'carFollowModel="{CAR_FOLLOW_MODEL}" laneChangeModel="LC2013" {sampled} '
        f'maxSpeedLat="{LANE_WIDTH / t["lc_duration"]:.4f}" '
        f'maxSpeed="{MAX_SPEED[cls]}" speedFactor="1" speedDev="0" '
        f'emergencyDecel="{EMERGENCY_DECEL[cls]}"/>'
    )


def _vehicle_xml(v: dict) -> str:
    on_ramp = v["route"] == "on"
    type_id = v["type_id"] + (RAMP_TYPE_SUFFIX if on_ramp else "")
    return (
        f'  <vehicle id="{v["sumo_id"]}" type="{type_id}" route="r{v["direction"]}{v["route"]}" '
        f'depart="{v["depart"]:.2f}" departLane="{v["lane"]}" '
        f'departSpeed="{RAMP_DEPART_SPEED if on_ramp else DEPART_SPEED}" speedFactor="{v["speed_factor"]:.4f}"/>'
    )


def write_routes(path: Path, types: pd.DataFrame, vehicles: pd.DataFrame, routes: dict[str, str]) -> None:
    """``routes`` maps route id (r1, r2, r1on, ...: network.RoadLayout.routes) to the space-separated edges."""
    lines = ["<routes>"]
    lines += [_vtype_xml(t) for t in types.to_dict("records")]
    # The on-ramp drivers' own types (RAMP_MERGE), only for the types that they drew.
    ramp_types = set(vehicles.loc[vehicles["route"] == "on", "type_id"])
    lines += [
        _vtype_xml({**t, **RAMP_MERGE, "type_id": t["type_id"] + RAMP_TYPE_SUFFIX})
        for t in types.to_dict("records")
        if t["type_id"] in ramp_types
    ]
    lines += [f'  <route id="{route}" edges="{edges}"/>' for route, edges in routes.items()]
    lines += [_vehicle_xml(v) for v in vehicles.to_dict("records")]
    lines.append("</routes>\n")
    path.write_text("\n".join(lines))
