"""Traffic profiles of `granp simulate --profile`: demand over time and the road's bottleneck.

Congestion comes from a real mechanism, never from capped speeds: the median lane is
closed downstream of the observed window (a lane drop, network.LANE_DROP_AFTER_WINDOW),
and demand above what the merge discharges builds a queue that spills back through
the window as stop-and-go waves; demand below it lets the queue dissolve.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Profile:
    name: str
    lane_drop: bool
    # Base demand per direction (veh/h) for three lanes, spread over the recordings of a
    # call; with a lane drop it scales with the lanes left at the bottleneck.
    flow_range: tuple[float, float]
    warmup_s: float
    # Demand factor on the base flow: (time s from the start of the recorded period, factor),
    # interpolated linearly; a negative time lies in the warm-up. With `period_s`, the knots
    # at times >= 0 repeat every `period_s` seconds.
    knots: tuple[tuple[float, float], ...] = ()
    period_s: float | None = None

    def demand_knots(self, recorded_s: float) -> tuple[tuple[float, float], ...]:
        """Knots in SUMO time (seconds from the start of the warm-up) for a recording of ``recorded_s``."""
        if not self.knots:
            return ()
        before = [(t, f) for t, f in self.knots if t < 0]
        cycle = [(t, f) for t, f in self.knots if t >= 0]
        out = list(before)
        start = 0.0
        while True:
            out += [(start + t, f) for t, f in cycle]
            if self.period_s is None or start + self.period_s > recorded_s:
                break
            start += self.period_s
        return tuple((round(self.warmup_s + t, 3), f) for t, f in out)


PROFILES = {
    # Today's traffic, with the longitudinal realism: no bottleneck, constant demand.
    "freeflow": Profile("freeflow", lane_drop=False, flow_range=(1500.0, 3600.0), warmup_s=120.0),
    # Free flow, then a demand surge every 10 minutes: the merge breaks down, the queue
    # grows upstream through the window and dissolves once demand falls.
    "mixed": Profile(
        "mixed",
        lane_drop=True,
        flow_range=(2000.0, 2400.0),
        warmup_s=120.0,
        knots=((0.0, 1.0), (60.0, 1.0), (120.0, 1.35), (360.0, 1.35), (420.0, 0.8), (600.0, 0.8)),
        period_s=600.0,
    ),
    # A queue built during the warm-up, then demand near the merge's discharge rate.
    "congested": Profile(
        "congested",
        lane_drop=True,
        flow_range=(2800.0, 3200.0),
        warmup_s=300.0,
        knots=((-300.0, 1.3), (-100.0, 1.3), (-40.0, 1.0)),
    ),
}
DEFAULT_PROFILE = "mixed"
