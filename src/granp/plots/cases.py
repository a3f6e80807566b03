"""Picking test cases by manoeuvre, and the 2-D figure of a prediction: mean, 95 % ellipses, truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from granp.core.distributions import CHI2_2DOF_95
from granp.core.errors import GranpError
from granp.core.protocol import LAT_KEEP
from granp.plots.common import parse_sample_id, pyplot, sample_label, save_figure

CASES = ("lane-change", "straight")


def pick_case(split, case: str) -> int:
    """A deterministic, typical example of a case in a split, with neighbours to attend to.

    Candidates are restricted to samples with the most neighbours available, up to 3.
    lane-change: among samples labelled left/right whose future moves sideways by more
    than 1.5 m, the one with the median sideways motion; straight: among lane-keeping
    samples near the median speed, the one with the least sideways motion.
    """
    if case not in CASES:
        raise GranpError(f"unknown case '{case}' (expected one of {', '.join(CASES)})")
    lat = split.s["lat"]
    fr = split.frames
    rows = split.s["row"]
    fut_lat = np.abs(fr["lat"][rows + split.proto.fut_steps] - fr["lat"][rows])
    n_nbr = np.diff(split.s["nbr_ptr"])
    cand = np.flatnonzero(lat != LAT_KEEP) if case == "lane-change" else np.flatnonzero(lat == LAT_KEEP)
    if not len(cand):
        raise GranpError(f"the {split.name} split has no {case} sample")
    cand = cand[n_nbr[cand] >= min(3, n_nbr[cand].max())]
    if case == "lane-change":
        wide = cand[fut_lat[cand] > 1.5]
        cand = wide if len(wide) else cand
        order = cand[np.argsort(fut_lat[cand], kind="stable")]
        return int(order[len(order) // 2])
    speed = fr["speed"][rows[cand]]
    dev = np.abs(speed - np.median(speed))
    near = cand[dev <= np.percentile(dev, 20)]
    return int(near[np.argmin(fut_lat[near])])


def select_sample(split, sample: str | None, case: str | None) -> int:
    """The index of `sample` (RECORDING:VEHICLE:FRAME) in `split`, else of a typical `case` (default lane-change)."""
    if sample is not None:
        return split.find(*parse_sample_id(sample))
    return pick_case(split, case or "lane-change")


def ellipse_params(cov: np.ndarray, chi2: float = CHI2_2DOF_95) -> tuple[float, float, float]:
    """Full width, full height and angle (degrees) of the ellipse {d: d^T cov^-1 d <= chi2}."""
    vals, vecs = np.linalg.eigh(cov)
    vals = np.clip(vals, 0, None)
    angle = float(np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1])))
    return 2 * float(np.sqrt(chi2 * vals[1])), 2 * float(np.sqrt(chi2 * vals[0])), angle


def case_figure(model, split, out_stem: Path, title: str) -> list[Path]:
    """Predicted mean, 95 % ellipses at 1-5 s and ground truth of a lane-change and a straight case."""
    from matplotlib.patches import Ellipse

    plt = pyplot()
    idx = np.array([pick_case(split, c) for c in CASES])
    batch = split[idx]
    pred = model.predict(batch)
    mean, cov = pred.mean.numpy(), pred.cov.numpy()
    steps = [h * split.proto.rate_hz - 1 for h in (1, 2, 3, 4, 5)]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for i, (ax, label) in enumerate(zip(axes, ("lane change", "straight driving"))):
        hist, fut, m, c = batch["hist"][i].numpy(), batch["fut"][i].numpy(), mean[i], cov[i]
        ax.plot(hist[:, 1], hist[:, 0], "-", color="0.45", lw=2, label="history (3 s)")
        ax.plot(fut[:, 1], fut[:, 0], "-", color="#e6b400", lw=2.5, label="ground truth (5 s)")
        ax.plot(m[:, 1], m[:, 0], "--", color="#c0392b", lw=2, label="predicted mean")
        for k, s in enumerate(steps):
            # Axes are (lon, lat): swap the covariance's (lat, lon) order.
            w, h, ang = ellipse_params(c[s][::-1, ::-1])
            ax.add_patch(Ellipse((m[s, 1], m[s, 0]), w, h, angle=ang, fc="#c0392b", alpha=0.18, ec="#c0392b",
                                 label="95 % region at 1-5 s" if k == 0 else None))  # fmt: skip
        ax.set_xlabel("longitudinal position relative to t (m)")
        ax.set_ylabel("lateral position (m), right of travel +")
        ax.set_title(f"{title}: {label}\n{sample_label(batch, i)}", fontsize=9)
        lat_all = np.r_[hist[:, 0], fut[:, 0], m[:, 0]]
        pad = max(1.5, float(np.sqrt(c[steps[-1], 0, 0])) * 3)
        ax.set_ylim(lat_all.max() + pad, lat_all.min() - pad)  # right of travel drawn downwards
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    return save_figure(fig, out_stem)
