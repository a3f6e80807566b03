"""How predictable a prepared split's traffic is, in figures comparable with real highD.

`granp realism` computes these for any prepared split (simulated or a user's own) so
that a dataset can be held against the reference measured on real highD recordings
(mixed traffic, about 4 hours, 13 000 vehicles, test split; see issue 9). Definitions:

- constant-velocity RMSE (m) at 1-5 s, lateral and longitudinal separately, over all
  samples and by the target's speed at t (>= / < 80 km/h); the extrapolation is the
  one `granp evaluate --model cv` uses (last history step's displacement);
- RMS acceleration (m/s^2) over every point of the 3 s histories;
- RMS speed change (m/s) over a history, v(t) - v(t - 3 s);
- share of samples below 80 km/h at t; brake share (CS-LSTM's longitudinal label:
  mean future speed below 0.8 x mean history speed); lane-change share (lateral
  label not "keep").
"""

from __future__ import annotations

import numpy as np
import torch

from granp.core.protocol import LAT_KEEP, LON_BRAKE
from granp.data.prepared import PreparedSplit, gather_target
from granp.metrics.trajectory import HORIZONS_S, horizon_steps
from granp.models.cv import cv_extrapolation

SPEED_BAND_KMH = 80.0
CHUNK = 16384

# Measured on real highD (issue 9); ranges are (low, high) over the splits.
REAL_HIGHD = {
    "cv_rmse_lat_m": {"all": [0.05, 0.18, 0.34, 0.52, 0.70]},
    "cv_rmse_lon_m": {
        "all": [0.34, 1.22, 2.59, 4.39, 6.60],
        "fast": [0.28, 1.02, 2.21, 3.85, 5.89],
        "slow": [0.45, 1.57, 3.24, 5.37, 7.89],
    },
    "rms_acc_ms2": 0.58,
    "rms_speed_change_3s_ms": 1.5,
    "share_below_80kmh": 0.30,
    "brake_share": (0.01, 0.06),
    "lane_change_share": (0.05, 0.07),
}
BANDS = {
    "all": "all samples",
    "fast": f"speed >= {SPEED_BAND_KMH:.0f} km/h",
    "slow": f"speed < {SPEED_BAND_KMH:.0f} km/h",
}


def realism(split: PreparedSplit) -> dict:
    """Every figure of the module docstring for one split."""
    proto, frames, s = split.proto, split.frames, split.s
    steps = horizon_steps(proto.rate_hz)
    dt = 1.0 / proto.rate_hz
    sq, speed, acc_sq, dv = [], [], [], []
    for start in range(0, len(s["row"]), CHUNK):
        hist, fut = gather_target(frames, s["row"][start : start + CHUNK], proto)
        pred = cv_extrapolation(torch.from_numpy(hist).double(), proto.fut_steps, dt).numpy()
        sq.append((pred[:, steps] - fut[:, steps]) ** 2)  # [B, H, (lat, lon)]
        speed.append(hist[:, -1, 2].astype(np.float64))
        acc_sq.append((hist[:, :, 3].astype(np.float64) ** 2).sum(1))
        dv.append(hist[:, -1, 2].astype(np.float64) - hist[:, 0, 2])
    n = len(s["row"])
    if n == 0:
        return {"split": split.name, "n_samples": 0}
    sq, speed, acc_sq, dv = (np.concatenate(x) for x in (sq, speed, acc_sq, dv))
    fast = speed * 3.6 >= SPEED_BAND_KMH
    bands = {"all": np.ones(n, bool), "fast": fast, "slow": ~fast}

    def rmse(axis: int) -> dict:
        return {b: (np.sqrt(sq[m, :, axis].mean(0)).round(4).tolist() if m.any() else None) for b, m in bands.items()}

    return {
        "split": split.name,
        "n_samples": int(n),
        "n_samples_by_band": {b: int(m.sum()) for b, m in bands.items()},
        "horizons_s": HORIZONS_S,
        "cv_rmse_lat_m": rmse(0),
        "cv_rmse_lon_m": rmse(1),
        "rms_acc_ms2": round(float(np.sqrt(acc_sq.sum() / (n * proto.hist_steps))), 4),
        "rms_speed_change_3s_ms": round(float(np.sqrt((dv**2).mean())), 4),
        "share_below_80kmh": round(float((~fast).mean()), 4),
        "brake_share": round(float((s["lon"] == LON_BRAKE).mean()), 4),
        "lane_change_share": round(float((s["lat"] != LAT_KEEP).mean()), 4),
        "mean_speed_kmh": round(float(speed.mean() * 3.6), 2),
    }


def _fmt(v) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, list):
        return " / ".join(f"{x:.2f}" for x in v)
    return f"{v:.2f}"


def _percent(v) -> str:
    """A share (0.3, or a range (0.01, 0.06)) as a percentage: 30.0 %, 1.0-6.0 %."""
    if isinstance(v, tuple):
        return f"{100 * v[0]:.1f}-{100 * v[1]:.1f} %"
    return f"{100 * v:.1f} %"


def format_realism(r: dict) -> str:
    """A Markdown table: this split next to the real highD reference."""
    if r["n_samples"] == 0:
        return f"{r['split']} split: no samples"
    lines = [
        f"{r['split']} split: {r['n_samples']} samples ({r['n_samples_by_band']['slow']} below "
        f"{SPEED_BAND_KMH:.0f} km/h), mean speed {r['mean_speed_kmh']:.1f} km/h",
        "",
        "| figure | real highD | this data |",
        "| --- | --- | --- |",
    ]
    for key, name in (("cv_rmse_lat_m", "lateral"), ("cv_rmse_lon_m", "longitudinal")):
        for band in BANDS:
            real = REAL_HIGHD[key].get(band)
            lines.append(f"| CV RMSE {name} 1-5 s (m), {BANDS[band]} | {_fmt(real)} | {_fmt(r[key][band])} |")
    for key, name in (
        ("rms_acc_ms2", "RMS acceleration over the 3 s histories (m/s^2)"),
        ("rms_speed_change_3s_ms", "RMS speed change over a 3 s history (m/s)"),
    ):
        lines.append(f"| {name} | {_fmt(REAL_HIGHD[key])} | {_fmt(r[key])} |")
    for key, name in (
        ("share_below_80kmh", f"share below {SPEED_BAND_KMH:.0f} km/h"),
        ("brake_share", "brake share"),
        ("lane_change_share", "lane-change share"),
    ):
        lines.append(f"| {name} | {_percent(REAL_HIGHD[key])} | {_percent(r[key])} |")
    return "\n".join(lines)
