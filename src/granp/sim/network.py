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


@dataclass(frozen=True)
class RoadLayout:
    lanes_per_direction: int
    lane_drop: bool = False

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
    def routes(self) -> dict[int, str]:
        """Edges of each driving direction's route (1: upper, 2: lower)."""
        return {1: f"{UPPER_EDGE} {UPPER_EDGE}{OUT_SUFFIX}", 2: f"{LOWER_EDGE} {LOWER_EDGE}{OUT_SUFFIX}"}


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
    upper_join = layout.window_start - LANE_DROP_AFTER_WINDOW
    lower_join = layout.window_start + WINDOW_LENGTH + LANE_DROP_AFTER_WINDOW
    nodes = workdir / "road.nod.xml"
    edges = workdir / "road.edg.xml"
    connections = workdir / "road.con.xml"
    net = workdir / "road.net.xml"
    join_type = "zipper" if layout.lane_drop else "priority"
    nodes.write_text(
        "<nodes>\n"
        f'  <node id="u_start" x="{ROAD_LENGTH}" y="{upper_y}"/>\n'
        f'  <node id="u_join" x="{upper_join}" y="{upper_y}" type="{join_type}"/>\n'
        f'  <node id="u_end" x="0" y="{upper_y}"/>\n'
        f'  <node id="l_start" x="0" y="{lower_y}"/>\n'
        f'  <node id="l_join" x="{lower_join}" y="{lower_y}" type="{join_type}"/>\n'
        f'  <node id="l_end" x="{ROAD_LENGTH}" y="{lower_y}"/>\n'
        "</nodes>\n"
    )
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
    for edge, start, join, end in (
        (UPPER_EDGE, "u_start", "u_join", "u_end"),
        (LOWER_EDGE, "l_start", "l_join", "l_end"),
    ):
        edge_lines.append(f'  <edge id="{edge}" from="{start}" to="{join}" {edge_attrs}>{lanes}</edge>')
        edge_lines.append(f'  <edge id="{edge}{OUT_SUFFIX}" from="{join}" to="{end}" {edge_attrs}>{out_lanes}</edge>')
        # Lane i continues on lane i (netconvert would otherwise shift lanes at a drop).
        pairs = [(i, i) for i in range(kept)] + ([(n - 1, n - 2)] if layout.lane_drop else [])
        connection_lines += [
            f'  <connection from="{edge}" to="{edge}{OUT_SUFFIX}" fromLane="{a}" toLane="{b}"/>' for a, b in pairs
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
