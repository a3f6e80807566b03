"""Fig. 2 of the paper: history, prediction, truth and the 95 % tube in (lateral, longitudinal, time)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from granp.core.distributions import CHI2_2DOF_95
from granp.plots.common import ids_of, pyplot, sample_label, save_figure


def ellipse_ring(mean: np.ndarray, cov: np.ndarray, n: int = 48, chi2: float = CHI2_2DOF_95) -> np.ndarray:
    """Points [n, 2] on the boundary {y: (y - mean)^T cov^-1 (y - mean) = chi2}."""
    theta = np.linspace(0, 2 * np.pi, n)
    unit = np.stack([np.cos(theta), np.sin(theta)], -1)
    return mean + np.sqrt(chi2) * unit @ np.linalg.cholesky(cov).T


def uncertainty_figure(model, split, index: int, out_stem: Path, title: str) -> list[Path]:
    plt = pyplot()
    batch = split[np.array([index])]
    pred = model.predict(batch)
    mean, cov = pred.mean[0].numpy(), pred.cov[0].numpy()
    hist, fut = batch["hist"][0].numpy(), batch["fut"][0].numpy()
    dt = 1.0 / split.proto.rate_hz
    t_hist = np.arange(-(len(hist) - 1), 1) * dt
    t_fut = np.arange(1, len(fut) + 1) * dt

    fig = plt.figure(figsize=(9, 6.5))
    ax = fig.add_subplot(projection="3d")
    rings = np.stack([ellipse_ring(m, c) for m, c in zip(mean, cov)])  # [T, n, 2] (lat, lon)
    z = np.repeat(t_fut[:, None], rings.shape[1], axis=1)
    ax.plot_surface(rings[..., 0], rings[..., 1], z, color="#ff8fab", alpha=0.25, linewidth=0, shade=False)
    ax.plot(hist[:, 0], hist[:, 1], t_hist, color="0.45", lw=2.5, label="history (3 s)")
    ax.plot(fut[:, 0], fut[:, 1], t_fut, color="#e6b400", lw=2.5, label="ground truth (5 s)")
    ax.plot(mean[:, 0], mean[:, 1], t_fut, color="#d62728", lw=2.5, label="prediction (mean)")
    ax.plot([], [], color="#ff8fab", lw=8, alpha=0.5, label="95 % confidence region")
    ax.set_xlabel("lateral (m), right +")
    ax.set_ylabel("longitudinal (m)")
    ax.set_zlabel("time (s)")
    ax.set_box_aspect((1, 2.5, 1.2))
    ax.view_init(elev=22, azim=-62)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"{title}\n{sample_label(batch)}", fontsize=10)
    return save_figure(fig, out_stem.with_name(f"{out_stem.name}_{ids_of(batch).replace(':', '-')}"))
