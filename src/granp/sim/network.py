"""Geometry of the simulated motorway and its SUMO network.

The road is laid out directly in highD image coordinates (metres, y grows
downward). SUMO's y axis grows upward, so SUMO y is simply the negated image y;
x is shared, shifted so that the observed window starts at image x = 0.

Positions along a carriageway are written as ``s``: metres in its driving direction
from the observed window's entry (the window covers 0 <= s <= WINDOW_LENGTH).
"""

from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path

LANE_WIDTH = 3.75
# highD's upper carriageway starts about 8.5 m below the image top; the median
# between the two carriageways is a few metres wide.
TOP_MARGIN = 8.5
MEDIAN_WIDTH = 4.5
ROAD_LENGTH = 2000.0
WINDOW_LENGTH = 420.0
SPEED_LIMIT = 40.0  # m/s; desired speeds come from per-vehicle speed factors
LANES_PER_DIRECTION = (2, 3, 4)

UPPER_EDGE = "upper"
LOWER_EDGE = "lower"
# Each carriageway is two edges joined this far downstream of the window; with a lane
# drop, the second one has its median lane closed (as at roadworks) and the closed
# lane's traffic merges into its right neighbour at a zipper node, taking turns with
# it: the bottleneck where queues form and spill back into the window. (A plain lane
# end, where vehicles must find a gap by themselves, jams to a standstill.) At 250 m
# the lane changes out of the closed lane, which start a few hundred metres ahead
# of it, showed in the window: 9 % of samples changed lanes instead of 6 %.
LANE_DROP_AFTER_WINDOW = 500.0
OUT_SUFFIX = "_out"
# A section of the whole carriageway right after the window whose speed limit the run
# lowers for a while (sumo._run, from the profile's schedule): the slow traffic of a
# wave arriving from further downstream. Drivers brake towards it inside the window and
# speed up again once it runs free; every lane slows alike. The window's own speeds are
# never capped.
ZONE_AFTER_WINDOW = 0.0
ZONE_LENGTH = 100.0
ZONE_SUFFIX = "_zone"
AFTER_ZONE_SUFFIX = "_mid"
# With ramps, each carriageway has an on-ramp whose acceleration lane, an extra lane on
# the outer side, runs from ACCELERATION_LANE[0] to ACCELERATION_LANE[1] (s, metres): it
# starts just upstream of the window, so merging vehicles enter the window on it like
# everyone else and change into the outer lane inside it; 250 m is the length of a
# German motorway's acceleration lane (RAA's guidelines: 250 m plus a taper). An
# off-ramp's deceleration lane, the same extra lane, runs from DECELERATION_LANE[0] to the
# window's end, where the exit leaves: exiting vehicles change into it inside the window.
# Both ramps are RAMP_LENGTH long, parallel to the road for their last (first) RAMP_PARALLEL
# metres and RAMP_OFFSET metres out at their far end. The acceleration lane ends (no
# connection on): drivers must leave it, so LC2013's strategic lane change moves most of
# them over in its first tens of metres, as on highD's ramps. (Joined to the outer lane at
# a zipper node instead, it is a lane that goes on: drivers keep right to its end and
# nearly all merge there.) The ramps' limit is the road's: a driver's desired speed is
# their speed factor times the limit, so a ramp at 80 km/h holds lorries at 46 km/h.
# With the drivers' own gap acceptance, those finding no gap stop at the lane's end and the
# outer lane breaks down behind them at high flows whatever the ramps' limit; the on-ramp's
# drivers therefore accept shorter gaps (routes.RAMP_MERGE,
# docs/experiments/2026-12-22-ramps-and-four-lanes.md).
ACCELERATION_LANE = (-30.0, 220.0)
DECELERATION_LANE = (280.0, WINDOW_LENGTH)
ACCELERATION_SUFFIX = "_acc"
WEAVE_SUFFIX = "_weave"
DECELERATION_SUFFIX = "_dec"
ON_RAMP_SUFFIX = "_on"
OFF_RAMP_SUFFIX = "_off"
RAMP_LENGTH = 300.0
RAMP_PARALLEL = 60.0
RAMP_OFFSET = 30.0
RAMP_SPEED = SPEED_LIMIT


@dataclass(frozen=True)
class RoadLayout:
    lanes_per_direction: int
    lane_drop: bool = False
    wave_zone: bool = False  # a section of variable speed limit downstream of the window (ZONE_LENGTH)
    ramps: bool = False  # an on-ramp and an off-ramp per carriageway, with their extra lane in the window

    @property
    def lanes_in_window(self) -> int:
        """Lanes per carriageway between its markings: the through lanes and, with ramps, the extra lane."""
        return self.lanes_per_direction + int(self.ramps)

    @property
    def upper_markings(self) -> list[float]:
        return [TOP_MARGIN + i * LANE_WIDTH for i in range(self.lanes_in_window + 1)]

    @property
    def lower_markings(self) -> list[float]:
        top = self.upper_markings[-1] + MEDIAN_WIDTH
        return [top + i * LANE_WIDTH for i in range(self.lanes_in_window + 1)]

    @property
    def window_start(self) -> float:
        """SUMO x of the left edge of the observed window (centred on the road)."""
        return (ROAD_LENGTH - WINDOW_LENGTH) / 2

    @property
    def edges(self) -> dict[int, str]:
        """First edge of each driving direction (1: upper, 2: lower)."""
        return {1: UPPER_EDGE, 2: LOWER_EDGE}

    @property
    def joints(self) -> list[tuple[str, float]]:
        """(suffix of the edge that starts there, s) of each joint between a carriageway's edges, in driving order."""
        out = []
        if self.ramps:
            out += [(ACCELERATION_SUFFIX, ACCELERATION_LANE[0]), (WEAVE_SUFFIX, ACCELERATION_LANE[1]),
                    (DECELERATION_SUFFIX, DECELERATION_LANE[0])]  # fmt: skip
        if self.wave_zone:
            end = WINDOW_LENGTH + ZONE_AFTER_WINDOW
            out += [(ZONE_SUFFIX, end), (AFTER_ZONE_SUFFIX, end + ZONE_LENGTH)]
        elif self.ramps:
            out.append((AFTER_ZONE_SUFFIX, DECELERATION_LANE[1]))  # the off-ramp leaves at a joint
        return [*out, (OUT_SUFFIX, WINDOW_LENGTH + LANE_DROP_AFTER_WINDOW)]

    @property
    def suffixes(self) -> list[str]:
        """Edge name suffixes of each carriageway's edges in driving order."""
        return ["", *(suffix for suffix, _ in self.joints)]

    def lane_count(self, suffix: str) -> int:
        """SUMO lanes of a carriageway edge: the extra lane (SUMO's lane 0, the outer one) is on the ramps' edges."""
        extra = suffix in (ACCELERATION_SUFFIX, DECELERATION_SUFFIX)
        return self.lanes_per_direction + int(extra)

    @property
    def routes(self) -> dict[str, str]:
        """Edges of each route by its id: r1 and r2 through; with ramps r1on/r2on from and r1off/r2off to a ramp."""
        out = {}
        for d, edge in self.edges.items():
            main = [edge + s for s in self.suffixes]
            out[f"r{d}"] = " ".join(main)
            if self.ramps:
                acc, dec = self.suffixes.index(ACCELERATION_SUFFIX), self.suffixes.index(DECELERATION_SUFFIX)
                out[f"r{d}on"] = " ".join([edge + ON_RAMP_SUFFIX, *main[acc:]])
                out[f"r{d}off"] = " ".join([*main[: dec + 1], edge + OFF_RAMP_SUFFIX])
        return out

    def zone_lanes(self, direction: int) -> list[str]:
        """SUMO lane ids of a driving direction's wave zone (empty without a zone)."""
        if not self.wave_zone:
            return []
        return [f"{self.edges[direction]}{ZONE_SUFFIX}_{i}" for i in range(self.lanes_per_direction)]


def build_network(layout: RoadLayout, netconvert: Path, workdir: Path) -> Path:
    """Write each carriageway's straight one-way edges (and ramps) and convert them into a SUMO network.

    SUMO's lane 0 is the rightmost lane in driving direction, which puts it at the
    outer side of each carriageway: the top lane of the upper (leftbound) one and the
    bottom lane of the lower (rightbound) one, as in highD where the fast lanes border
    the median. Without ramps the edges are drawn along their carriageway's centre line
    (spreadType "center"); with ramps, whose edges have one lane more, along its median
    side (spreadType "right": lanes to the right of the line), so that the through lanes
    stay in place and the extra lane lies outside them.
    """
    up, low = layout.upper_markings, layout.lower_markings
    if layout.ramps:
        # SUMO y of each carriageway's median side and the outward sign of SUMO y.
        lines = {UPPER_EDGE: (-up[-1], 1.0), LOWER_EDGE: (-low[0], -1.0)}
    else:
        lines = {UPPER_EDGE: (-(up[0] + up[-1]) / 2, 1.0), LOWER_EDGE: (-(low[0] + low[-1]) / 2, -1.0)}
    start = layout.window_start
    # SUMO x of a position s along each carriageway: the upper one drives towards -x.
    to_x = {UPPER_EDGE: lambda s: start + WINDOW_LENGTH - s, LOWER_EDGE: lambda s: start + s}
    prefixes = {UPPER_EDGE: "u", LOWER_EDGE: "l"}
    join_type = "zipper" if layout.lane_drop else "priority"
    spread = "right" if layout.ramps else "center"
    node_lines, edge_lines, connection_lines = [], [], []
    for edge in (UPPER_EDGE, LOWER_EDGE):
        y, _ = lines[edge]
        xs = [float(ROAD_LENGTH) if edge == UPPER_EDGE else 0, *(to_x[edge](s) for _, s in layout.joints)]
        xs.append(0 if edge == UPPER_EDGE else ROAD_LENGTH)
        names = _node_names(prefixes[edge], len(xs))
        for k, (name, x) in enumerate(zip(names, xs)):
            kind = f' type="{join_type}"' if k == len(xs) - 2 else ""  # the lane drop's node
            node_lines.append(f'  <node id="{name}" x="{x}" y="{y}"{kind}/>')
        ids = [edge + s for s in layout.suffixes]
        for k, (suffix, edge_id) in enumerate(zip(layout.suffixes, ids)):
            count = layout.lane_count(suffix)
            attrs = f'numLanes="{count}" speed="{SPEED_LIMIT}" width="{LANE_WIDTH}" spreadType="{spread}"'
            edge_lines.append(
                f'  <edge id="{edge_id}" from="{names[k]}" to="{names[k + 1]}" {attrs}>{_lane_rules(layout, suffix)}</edge>'
            )
        for a, b in zip(layout.suffixes, layout.suffixes[1:]):
            connection_lines += [
                f'  <connection from="{edge + a}" to="{edge + b}" fromLane="{i}" toLane="{j}"/>'
                for i, j in _lane_pairs(layout, a, b)
            ]
        if layout.ramps:
            nodes, edges, connections = _ramps(layout, edge, names, lines[edge], to_x[edge])
            node_lines += nodes
            edge_lines += edges
            connection_lines += connections
    paths = {kind: workdir / f"road.{kind}.xml" for kind in ("nod", "edg", "con")}
    paths["nod"].write_text("<nodes>\n" + "\n".join(node_lines) + "\n</nodes>\n")
    paths["edg"].write_text("<edges>\n" + "\n".join(edge_lines) + "\n</edges>\n")
    paths["con"].write_text("<connections>\n" + "\n".join(connection_lines) + "\n</connections>\n")
    net = workdir / "road.net.xml"
    subprocess.run(
        [
            str(netconvert),
            "--node-files",
            str(paths["nod"]),
            "--edge-files",
            str(paths["edg"]),
            "--connection-files",
            str(paths["con"]),
            "--output-file",
            str(net),
            # Keep our coordinates: netconvert would otherwise shift the
            # network so that its bounding box starts at the origin.
            "--offset.disable-normalization",
            "--no-turnarounds",
            "--no-warnings",
        ],
        check=True,
        capture_output=True,
    )
    return net


def _lane_rules(layout: RoadLayout, suffix: str) -> str:
    """The <lane> elements of a carriageway edge: who may not use which lane."""
    n = layout.lanes_per_direction
    if suffix == OUT_SUFFIX and layout.lane_drop:
        return f'<lane index="{n - 1}" disallow="all"/>'
    if n >= 3:
        # Lorries may not use the median lane of a German motorway of three lanes or more.
        return f'<lane index="{layout.lane_count(suffix) - 1}" disallow="truck"/>'
    return ""


def _lane_pairs(layout: RoadLayout, a: str, b: str) -> list[tuple[int, int]]:
    """(from, to) SUMO lanes joining edge suffix ``a`` to ``b``: each lane continues at its place from the median.

    netconvert would otherwise shift lanes at a drop. At the lane drop the closed median
    lane's traffic merges into its right neighbour; the extra lane of the ramps' edges
    continues on the off-ramp only (_ramps), and the acceleration lane ends.
    """
    n = layout.lanes_per_direction
    count_a, count_b = layout.lane_count(a), layout.lane_count(b)
    pairs = [(count_a - 1 - m, count_b - 1 - m) for m in range(n)]
    if b == OUT_SUFFIX and layout.lane_drop:
        pairs = pairs[1:] + [(count_a - 1, n - 2)]
    return sorted(pairs)


def _ramps(layout: RoadLayout, edge: str, names: list[str], line: tuple[float, float], to_x) -> tuple[list, list, list]:
    """Nodes, edges and connections of a carriageway's on- and off-ramp."""
    y_line, outward = line
    y_extra = y_line + outward * (layout.lanes_per_direction + 0.5) * LANE_WIDTH
    y_far = y_extra + outward * RAMP_OFFSET
    acc = layout.suffixes.index(ACCELERATION_SUFFIX)
    dec = layout.suffixes.index(DECELERATION_SUFFIX)
    s_on, s_off = ACCELERATION_LANE[0], DECELERATION_LANE[1]
    on_shape = [(to_x(s_on - RAMP_LENGTH), y_far), (to_x(s_on - RAMP_PARALLEL), y_extra), (to_x(s_on), y_extra)]
    off_shape = [(to_x(s_off), y_extra), (to_x(s_off + RAMP_PARALLEL), y_extra), (to_x(s_off + RAMP_LENGTH), y_far)]
    prefix = names[0].split("_")[0]
    on_start, off_end = f"{prefix}_on_start", f"{prefix}_off_end"
    nodes = [
        f'  <node id="{on_start}" x="{on_shape[0][0]}" y="{y_far}"/>',
        f'  <node id="{off_end}" x="{off_shape[-1][0]}" y="{y_far}"/>',
    ]
    attrs = f'numLanes="1" speed="{RAMP_SPEED:.4f}" width="{LANE_WIDTH}" spreadType="center"'
    edges = [
        f'  <edge id="{edge}{ON_RAMP_SUFFIX}" from="{on_start}" to="{names[acc]}" {attrs} shape="{_shape(on_shape)}"/>',
        f'  <edge id="{edge}{OFF_RAMP_SUFFIX}" from="{names[dec + 1]}" to="{off_end}" {attrs} shape="{_shape(off_shape)}"/>',
    ]
    connections = [
        f'  <connection from="{edge}{ON_RAMP_SUFFIX}" to="{edge}{ACCELERATION_SUFFIX}" fromLane="0" toLane="0"/>',
        f'  <connection from="{edge}{DECELERATION_SUFFIX}" to="{edge}{OFF_RAMP_SUFFIX}" fromLane="0" toLane="0"/>',
    ]
    return nodes, edges, connections


def _shape(points: list[tuple[float, float]]) -> str:
    return " ".join(f"{x},{y}" for x, y in points)


def _node_names(prefix: str, count: int) -> list[str]:
    """Node ids along a carriageway: its start, the joints (the last one the lane drop's "join"), its end."""
    inner = [f"{prefix}_joint{k}" for k in range(1, count - 2)] + [f"{prefix}_join"]
    return [f"{prefix}_start", *inner, f"{prefix}_end"]
