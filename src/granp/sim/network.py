"""Geometry of the simulated motorway and its SUMO network.

The road is laid out directly in highD image coordinates (metres, y grows
downward). SUMO's y axis grows upward, so SUMO y is simply the negated image y;
x is shared, shifted so that the observed window starts at image x = 0.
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


@dataclass(frozen=True)
class RoadLayout:
    lanes_per_direction: int
    lane_drop: bool = False
    wave_zone: bool = False  # a section of variable speed limit downstream of the window (ZONE_LENGTH)

    @property
    def upper_markings(self) -> list[float]:
        return [TOP_MARGIN + i * LANE_WIDTH for i in range(self.lanes_per_direction + 1)]

    @property
    def lower_markings(self) -> list[float]:
        top = self.upper_markings[-1] + MEDIAN_WIDTH
        return [top + i * LANE_WIDTH for i in range(self.lanes_per_direction + 1)]

    @property
    def window_start(self) -> float:
        """SUMO x of the left edge of the observed window (centred on the road)."""
        return (ROAD_LENGTH - WINDOW_LENGTH) / 2

    @property
    def edges(self) -> dict[int, str]:
        """First edge of each driving direction (1: upper, 2: lower)."""
        return {1: UPPER_EDGE, 2: LOWER_EDGE}

    @property
    def suffixes(self) -> list[str]:
        """Edge name suffixes of each carriageway's edges in driving order."""
        return ["", *([ZONE_SUFFIX, AFTER_ZONE_SUFFIX] if self.wave_zone else []), OUT_SUFFIX]

    @property
    def routes(self) -> dict[int, str]:
        """Edges of each driving direction's route (1: upper, 2: lower)."""
        return {d: " ".join(edge + s for s in self.suffixes) for d, edge in self.edges.items()}

    def zone_lanes(self, direction: int) -> list[str]:
        """SUMO lane ids of a driving direction's wave zone (empty without a zone)."""
        if not self.wave_zone:
            return []
        return [f"{self.edges[direction]}{ZONE_SUFFIX}_{i}" for i in range(self.lanes_per_direction)]


def build_network(layout: RoadLayout, netconvert: Path, workdir: Path) -> Path:
    """Write two straight one-way edges and convert them into a SUMO network.

    Both edges are drawn along their carriageway's centre line (spreadType
    "center"). SUMO's lane 0 is the rightmost lane in driving direction, which
    puts it at the outer side of each carriageway: the top lane of the upper
    (leftbound) one and the bottom lane of the lower (rightbound) one, as in
    highD where the fast lanes border the median.
    """
    up = layout.upper_markings
    low = layout.lower_markings
    upper_y = -(up[0] + up[-1]) / 2
    lower_y = -(low[0] + low[-1]) / 2
    # Distance downstream of the window's end of each joint between edges, in driving order.
    joints = ([ZONE_AFTER_WINDOW, ZONE_AFTER_WINDOW + ZONE_LENGTH] if layout.wave_zone else []) + [
        LANE_DROP_AFTER_WINDOW
    ]
    nodes = workdir / "road.nod.xml"
    edges = workdir / "road.edg.xml"
    connections = workdir / "road.con.xml"
    net = workdir / "road.net.xml"
    join_type = "zipper" if layout.lane_drop else "priority"
    upper_x = [layout.window_start - d for d in joints]
    lower_x = [layout.window_start + WINDOW_LENGTH + d for d in joints]
    carriageways = (
        (UPPER_EDGE, "u", upper_y, [ROAD_LENGTH, *upper_x, 0]),
        (LOWER_EDGE, "l", lower_y, [0, *lower_x, ROAD_LENGTH]),
    )
    node_lines = []
    for _, prefix, y, xs in carriageways:
        names = _node_names(prefix, len(xs))
        for k, (name, x) in enumerate(zip(names, xs)):
            kind = f' type="{join_type}"' if k == len(xs) - 2 else ""  # the lane drop's node
            node_lines.append(f'  <node id="{name}" x="{x}" y="{y}"{kind}/>')
    nodes.write_text("<nodes>\n" + "\n".join(node_lines) + "\n</nodes>\n")
    n = layout.lanes_per_direction
    edge_attrs = f'numLanes="{n}" speed="{SPEED_LIMIT}" width="{LANE_WIDTH}" spreadType="center"'
    lanes = out_lanes = ""
    if n >= 3:
        # Lorries rarely use the fast lane of a three-lane German motorway.
        lanes = out_lanes = f'<lane index="{n - 1}" disallow="truck"/>'
    if layout.lane_drop:
        out_lanes = f'<lane index="{n - 1}" disallow="all"/>'
    kept = n - 1 if layout.lane_drop else n
    edge_lines, connection_lines = [], []
    for edge, prefix, _, xs in carriageways:
        names = _node_names(prefix, len(xs))
        ids = [edge + s for s in layout.suffixes]
        for k, edge_id in enumerate(ids):
            inner = out_lanes if edge_id.endswith(OUT_SUFFIX) else lanes
            edge_lines.append(
                f'  <edge id="{edge_id}" from="{names[k]}" to="{names[k + 1]}" {edge_attrs}>{inner}</edge>'
            )
        # Lane i continues on lane i (netconvert would otherwise shift lanes at a drop).
        for a_edge, b_edge in zip(ids, ids[1:]):
            drop = b_edge.endswith(OUT_SUFFIX) and layout.lane_drop
            pairs = [(i, i) for i in range(kept if drop else n)] + ([(n - 1, n - 2)] if drop else [])
            connection_lines += [
                f'  <connection from="{a_edge}" to="{b_edge}" fromLane="{a}" toLane="{b}"/>' for a, b in pairs
            ]
    edges.write_text("<edges>\n" + "\n".join(edge_lines) + "\n</edges>\n")
    connections.write_text("<connections>\n" + "\n".join(connection_lines) + "\n</connections>\n")
    subprocess.run(
        [
            str(netconvert),
            "--node-files",
            str(nodes),
            "--edge-files",
            str(edges),
            "--connection-files",
            str(connections),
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


def _node_names(prefix: str, count: int) -> list[str]:
    """Node ids along a carriageway: its start, the joints (the last one the lane drop's "join"), its end."""
    inner = [f"{prefix}_joint{k}" for k in range(1, count - 2)] + [f"{prefix}_join"]
    return [f"{prefix}_start", *inner, f"{prefix}_end"]
