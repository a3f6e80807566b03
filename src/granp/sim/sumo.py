"""Run Eclipse SUMO on a straight two-way motorway and return highD-like tracks."""

from __future__ import annotations

import contextlib
import io
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from granp.core.options import positive, require
from granp.sim.demand import DRIFT, sample_types, sample_vehicles
from granp.sim.drift import SpeedFactorDrift
from granp.sim.network import LANES_PER_DIRECTION, RoadLayout, build_network
from granp.sim.routes import write_routes
from granp.sim.tracks import (
    FRAME_RATE,
    SMOOTHING_REACH_S,
    number_vehicles,
    recorded_x_range,
    tracks_from_fcd,
)

# SUMO needs a nonzero global duration to enable its continuous lane-change
# model; the per-type maxSpeedLat then sets each vehicle's actual duration.
LANE_CHANGE_DURATION_S = 4.0
RECORDED_AREA = "recorded"
# How often the drivers' speed factors move (simulated seconds) and the progress is reported.
DRIFT_PERIOD_S = 1.0


@dataclass(frozen=True)
class SimConfig:
    minutes: float  # length of the recorded period (after warm-up)
    seed: int
    lanes_per_direction: int = 3  # 2, 3 or 4 (network.LANES_PER_DIRECTION)
    flow_upper: float = 3000.0  # veh/h, direction 1 (upper carriageway, towards -x)
    flow_lower: float = 3000.0  # veh/h, direction 2 (lower carriageway, towards +x)
    truck_share: float = 0.18
    warmup_s: float = 120.0  # simulated before recording so that the road is filled
    lane_drop: bool = False  # close the median lane downstream of the window (a bottleneck)
    # Demand over time per direction: (time s from the start of the warm-up, factor on
    # the flow), interpolated linearly and held beyond the ends; empty is constant demand.
    demand_knots_upper: tuple[tuple[float, float], ...] = ()
    demand_knots_lower: tuple[tuple[float, float], ...] = ()
    # Speed limit over time of the wave zone right after the window per direction
    # (network.ZONE_LENGTH): (time s from the start of the warm-up, m/s) knots, interpolated
    # linearly and held beyond the ends, set every DRIFT_PERIOD_S; empty on both is no zone.
    # Each driver's desired speed there is their speed factor times the limit.
    zone_speed_knots_upper: tuple[tuple[float, float], ...] = ()
    zone_speed_knots_lower: tuple[tuple[float, float], ...] = ()
    # An on-ramp and an off-ramp per direction (network.ACCELERATION_LANE, DECELERATION_LANE):
    # the on-ramp brings ramp_share times the direction's demand and as many through
    # vehicles leave by the off-ramp (demand._add_ramp_traffic).
    ramps: bool = False
    ramp_share: float = 0.1

    def __post_init__(self) -> None:
        positive(self, "minutes")
        require(self, "lanes_per_direction", self.lanes_per_direction in LANES_PER_DIRECTION, "2, 3 or 4")
        require(self, "ramp_share", 0.0 <= self.ramp_share < 1.0, "in [0, 1)")
        for name in ("flow_upper", "flow_lower", "warmup_s"):
            require(self, name, getattr(self, name) >= 0, "non-negative")
        require(self, "truck_share", 0.0 <= self.truck_share <= 1.0, "in [0, 1]")
        for kind, valid, what in (("demand", lambda f: f >= 0, "non-negative factors"),
                                  ("zone_speed", lambda v: v > 0, "positive speeds")):  # fmt: skip
            for name in (f"{kind}_knots_upper", f"{kind}_knots_lower"):
                knots = getattr(self, name)
                times = [t for t, _ in knots]
                ok = times == sorted(times) and all(valid(v) for _, v in knots)
                require(self, name, ok, f"knots with increasing times and {what}")
        require(self, "seed", 0 <= self.seed < 2**31, "in [0, 2**31) (SUMO's --seed is a 32-bit int)")

    @property
    def n_frames(self) -> int:
        return round(self.minutes * 60 * FRAME_RATE)


@dataclass
class RawTraffic:
    tracks: pd.DataFrame  # one row per vehicle per frame, sorted by (id, frame)
    vehicles: pd.DataFrame  # id, class, drivingDirection, length, width
    upper_markings: list[float]  # y of the upper carriageway's markings, ascending
    lower_markings: list[float]
    frame_rate: int
    n_frames: int  # frames run 1..n_frames
    collisions: int = 0  # collisions SUMO reported during the whole run
    requested: int = 0  # vehicles whose departure time falls within the run
    inserted: int = 0  # of those, vehicles SUMO could put on the road (a queue at the entry blocks it)
    sumo_seconds: float = 0.0  # SUMO's own wall time for the run (its statistics), for benchmarks only


def simulate(
    config: SimConfig,
    workdir: Path,
    progress: Callable[[float], None] | None = None,
) -> RawTraffic:
    """Simulate ``config`` in ``workdir`` (inputs and SUMO outputs stay there)."""
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    zone_knots = {1: config.zone_speed_knots_upper, 2: config.zone_speed_knots_lower}
    layout = RoadLayout(config.lanes_per_direction, config.lane_drop, any(zone_knots.values()), config.ramps)
    net = build_network(layout, _sumo_binary("netconvert"), workdir)

    rng = np.random.default_rng(config.seed)
    end_time = config.warmup_s + config.n_frames / FRAME_RATE
    types = sample_types(rng)
    flows = {1: config.flow_upper, 2: config.flow_lower}
    knots = {1: config.demand_knots_upper, 2: config.demand_knots_lower}
    ramp_share = config.ramp_share if config.ramps else 0.0
    demand = sample_vehicles(
        rng, types, flows, config.truck_share, end_time, config.lanes_per_direction, knots, ramp_share
    )
    routes = workdir / "demand.rou.xml"
    write_routes(routes, types, demand, layout.routes)

    fcd = workdir / "fcd.parquet"
    collisions = workdir / "collisions.xml"
    statistics = workdir / "statistics.xml"
    area = workdir / "recorded_area.add.xml"
    _write_recorded_area(area, layout)
    command = _sumo_command(config, net, routes, area, fcd, collisions, statistics, end_time, workdir / "sumo.log")
    drift = SpeedFactorDrift(
        dict(zip(demand["sumo_id"], demand["speed_factor"])),
        dict(zip(demand["sumo_id"], demand["class"].map(DRIFT))),
        np.random.default_rng([config.seed, 2]),
        DRIFT_PERIOD_S,
    )
    _run(command, end_time, drift, _zone_schedule(layout, zone_knots), workdir / "sumo.log", progress)
    stats = ET.parse(statistics).getroot()
    inserted = int(stats.find("vehicles").attrib["inserted"])

    tracks = tracks_from_fcd(fcd, demand, layout, config.seed, config.warmup_s, config.n_frames)
    tracks, vehicles = number_vehicles(tracks, demand)
    return RawTraffic(
        tracks=tracks,
        vehicles=vehicles,
        upper_markings=layout.upper_markings,
        lower_markings=layout.lower_markings,
        frame_rate=FRAME_RATE,
        n_frames=config.n_frames,
        collisions=len(ET.parse(collisions).getroot()),
        requested=len(demand),
        inserted=inserted,
        sumo_seconds=float(stats.find("performance").attrib["clockDuration"]),
    )


def _sumo_binary(name: str) -> Path:
    # Imported here because eclipse-sumo is an optional dependency (extra "sim");
    # the import also sets SUMO_HOME and PROJ_LIB, which the binaries read.
    import sumo

    return Path(sumo.SUMO_HOME) / "bin" / name


def _write_recorded_area(path: Path, layout: RoadLayout) -> None:
    """A rectangle over both carriageways around the window: SUMO writes FCD rows only inside it.

    Most simulated vehicle-steps lie outside the window (the road is 2 km long so that
    vehicles enter it settled and queues have room); writing and reading them took
    most of a congested run's time outside SUMO's own step.
    """
    x_low, x_high = recorded_x_range(layout)
    x_low, x_high = x_low - 1.0, x_high + 1.0  # a superset of the rows kept in _tracks_from_fcd
    y_low, y_high = -layout.lower_markings[-1] - 10.0, 10.0
    corners = [(x_low, y_low), (x_high, y_low), (x_high, y_high), (x_low, y_high), (x_low, y_low)]
    shape = " ".join(f"{x:.2f},{y:.2f}" for x, y in corners)
    path.write_text(f'<additional>\n  <poly id="{RECORDED_AREA}" shape="{shape}" color="0,0,0"/>\n</additional>\n')


def _sumo_command(
    config: SimConfig,
    net: Path,
    routes: Path,
    area: Path,
    fcd: Path,
    collisions: Path,
    statistics: Path,
    end_time: float,
    log: Path,
) -> list[str]:
    return [
        str(_sumo_binary("sumo")),
        "--net-file",
        str(net),
        "--route-files",
        str(routes),
        "--additional-files",
        str(area),
        "--begin",
        "0",
        "--end",
        f"{end_time:.2f}",
        "--step-length",
        f"{1 / FRAME_RATE}",
        "--seed",
        str(config.seed),
        "--lanechange.duration",
        f"{LANE_CHANGE_DURATION_S}",
        # A teleport would make a vehicle jump; on an open motorway none is needed.
        "--time-to-teleport",
        "-1",
        "--collision.action",
        "warn",
        "--collision-output",
        str(collisions),
        "--statistic-output",
        str(statistics),
        "--fcd-output",
        str(fcd),
        "--fcd-output.attributes",
        "x,y,speed,acceleration",
        "--fcd-output.filter-shapes",
        RECORDED_AREA,
        # Of the warm-up only the smoothing's history is needed.
        "--device.fcd.begin",
        f"{max(0.0, config.warmup_s - SMOOTHING_REACH_S - 1):.2f}",
        "--log",
        str(log),
        "--no-step-log",
        "--no-warnings",
        "--xml-validation",
        "never",
    ]


def _zone_schedule(
    layout: RoadLayout, knots: dict[int, tuple[tuple[float, float], ...]]
) -> Callable[[float], list[tuple[str, float]]]:
    """The wave zone's lanes with their speed limit (m/s) at a time (s), for the run's updates."""

    def at(t: float) -> list[tuple[str, float]]:
        out = []
        for direction, k in knots.items():
            if k:
                times, speeds = zip(*k)
                out += [(lane, float(np.interp(t, times, speeds))) for lane in layout.zone_lanes(direction)]
        return out

    return at


def _run(
    command: list[str],
    end_time: float,
    drift: SpeedFactorDrift,
    zone_speeds: Callable[[float], list[tuple[str, float]]],
    log_path: Path,
    progress: Callable[[float], None] | None,
) -> None:
    """Run SUMO in this process (libsumo), moving the drivers' speed factors and the zone's limit every DRIFT_PERIOD_S."""
    # libsumo prints a warning on import when pyarrow's version differs from the one its
    # bundled (renamed) libarrow is built with; that copy only writes the parquet FCD.
    with contextlib.redirect_stdout(io.StringIO()):
        import libsumo

    period = round(DRIFT_PERIOD_S * FRAME_RATE)
    total = round(end_time * FRAME_RATE)  # SUMO's own run (--end) steps while time < end_time
    try:
        libsumo.start(command)
        try:
            limits: dict[str, float] = {}
            for done in range(0, total, period):
                for vid, factor in drift.update(list(libsumo.vehicle.getIDList())):
                    libsumo.vehicle.setSpeedFactor(vid, factor)
                for lane, limit in zone_speeds(done / FRAME_RATE):
                    if limits.get(lane) != limit:
                        libsumo.lane.setMaxSpeed(lane, limit)
                        limits[lane] = limit
                libsumo.simulationStep(min(done + period, total) / FRAME_RATE)
                if progress is not None:
                    progress(min(done + period, total) / total)
        finally:
            libsumo.close()
    except libsumo.TraCIException as error:
        tail = log_path.read_text(errors="replace")[-2000:] if log_path.exists() else ""
        raise RuntimeError(f"sumo failed: {error}\n{tail}") from error
