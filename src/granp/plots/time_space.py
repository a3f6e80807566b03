"""Time-space diagram of highD-format recordings: the figure traffic engineers read waves from.

One panel per recording and driving direction: every vehicle's position along the
road in its driving direction against time, coloured by speed. Congestion shows as
slow (red) bands; a stop-and-go wave as a slow stripe moving upstream (down the
position axis) as time goes on.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from granp.core.atomic import atomic_path
from granp.core.errors import GranpError
from granp.io.highd import Recording
from granp.plots.common import pyplot

POINTS_PER_SECOND = 5  # per vehicle; 25 Hz would draw each track five times over
SPEED_RANGE_KMH = (0.0, 140.0)


def time_space_points(rec: Recording, direction: int) -> dict[str, np.ndarray]:
    """Time (s), position in the driving direction (m from the upstream end of the observed road), speed (km/h)."""
    t = rec.tracks
    meta = rec.tracks_meta.set_index("id")
    rows = meta.loc[t["id"].to_numpy(), "drivingDirection"].to_numpy() == direction
    step = max(1, rec.frame_rate // POINTS_PER_SECOND)
    rows &= (t["frame"].to_numpy() - 1) % step == 0
    centre = t["x"].to_numpy() + t["width"].to_numpy() / 2
    x = centre[rows]
    # Direction 1 drives towards -x: its upstream edge is the right end of the observed road.
    position = x - centre.min() if direction == 2 else centre.max() - x
    return {
        "time_s": (t["frame"].to_numpy()[rows] - 1) / rec.frame_rate,
        "position_m": position,
        "speed_kmh": np.abs(t["xVelocity"].to_numpy()[rows]) * 3.6,
    }


def time_space_figure(recordings: list[Recording], out: str | Path) -> Path:
    """Write the diagram of ``recordings`` to ``out`` (PNG, written to a temporary name, then renamed)."""
    out = Path(out)
    if out.suffix.lower() != ".png":
        raise GranpError(f"--plot {out}: expected a .png file name")
    if not recordings:
        raise GranpError("--plot: no recordings to draw")
    plt = pyplot()
    fig, axes = plt.subplots(
        len(recordings), 2, figsize=(12, 3.2 * len(recordings)), squeeze=False, sharey=True, layout="constrained"
    )
    image = None
    for row, rec in zip(axes, recordings):
        for ax, direction in zip(row, (1, 2)):
            p = time_space_points(rec, direction)
            image = ax.scatter(p["time_s"], p["position_m"], c=p["speed_kmh"], s=0.3, cmap="RdYlGn",
                               vmin=SPEED_RANGE_KMH[0], vmax=SPEED_RANGE_KMH[1], rasterized=True, linewidths=0)  # fmt: skip
            towards = "-x" if direction == 1 else "+x"
            ax.set_title(f"recording {rec.id:02d}, direction {direction} (towards {towards})", fontsize=9)
            ax.set_xlabel("time (s)")
        row[0].set_ylabel("position in driving direction (m)")
    fig.colorbar(image, ax=axes, label="speed (km/h)", shrink=0.9)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return out
