"""Reliability diagram (coverage against nominal level per horizon) and the error breakdown by manoeuvre."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from granp.core.protocol import LAT_KEEP, LAT_LEFT, LAT_RIGHT, LON_BRAKE
from granp.data.loaders import make_loader
from granp.metrics.calibration import CoverageCurve
from granp.metrics.trajectory import HORIZONS_S, horizon_steps, squared_error
from granp.plots.common import pyplot, save_figure

MANOEUVRES = ("lane keep", "left", "right", "brake")
COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728")


def calibration_data(model, split, batch_size: int = 1024) -> dict:
    curve = CoverageCurve(split.proto.rate_hz)
    steps = horizon_steps(split.proto.rate_hz)
    sq, lat, lon = [], [], []
    for batch in make_loader(split, batch_size, shuffle=False):
        pred = model.predict(batch)
        curve.update(pred, batch["fut"])
        sq.append(squared_error(pred, batch["fut"], steps).numpy())
        lat.append(batch["lat_label"].numpy())
        lon.append(batch["lon_label"].numpy())
    sq, lat, lon = np.concatenate(sq), np.concatenate(lat), np.concatenate(lon)
    groups = {"lane keep": (lat == LAT_KEEP) & (lon != LON_BRAKE), "left": lat == LAT_LEFT, "right": lat == LAT_RIGHT,
              "brake": lon == LON_BRAKE}  # fmt: skip
    breakdown = {
        name: {"n_samples": int(sel.sum()), "rmse_m": np.sqrt(sq[sel].mean(0)).tolist() if sel.any() else None}
        for name, sel in groups.items()
    }
    return {"levels": curve.levels.tolist(), "coverage": curve.compute().tolist(), "by_manoeuvre": breakdown}


def calibration_figure(data: dict, out_stem: Path, title: str) -> list[Path]:
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.8))
    levels = np.asarray(data["levels"])
    cov = np.asarray(data["coverage"])
    ax1.plot([0.5, 1.0], [0.5, 1.0], "k--", lw=1, label="perfect calibration")
    for h, horizon in enumerate(HORIZONS_S):
        ax1.plot(levels, cov[:, h], lw=1.8, label=f"{horizon} s")
    ax1.set_xlabel("nominal level of the ellipse")
    ax1.set_ylabel("observed share of ground truth inside")
    ax1.set_xlim(0.5, 1.0)
    ax1.set_ylim(0.3, 1.0)
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=8, title="horizon")
    ax1.set_title("reliability diagram", fontsize=10)

    width = 0.8 / len(MANOEUVRES)
    x = np.arange(len(HORIZONS_S))
    for k, (name, colour) in enumerate(zip(MANOEUVRES, COLOURS)):
        entry = data["by_manoeuvre"][name]
        if entry["rmse_m"] is None:
            ax2.bar(
                x[:1], [0.0], 0.0, color=colour, label=f"{name} (no samples)"
            )  # no bar, the legend keeps its colour
            continue
        ax2.bar(x + (k - 1.5) * width, entry["rmse_m"], width, color=colour, label=f"{name} (n={entry['n_samples']})")
    ax2.set_xticks(x)
    ax2.set_xticklabels([f"{h} s" for h in HORIZONS_S])
    ax2.set_xlabel("prediction horizon")
    ax2.set_ylabel("RMSE (m)")
    ax2.grid(alpha=0.3, axis="y")
    ax2.legend(fontsize=8)
    ax2.set_title("error by manoeuvre", fontsize=10)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, out_stem)
