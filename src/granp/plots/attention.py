"""Fig. 3 of the paper: the grid around the target with its three largest GAT attention weights."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from granp.plots.common import ids_of, pyplot, sample_label, save_figure


def top_attention(model, batch: dict, k: int = 3) -> list[tuple[int, float]]:
    """(neighbour slot, weight) of the k largest attention weights paid by the target at t.

    Weights of the second GAT layer (the one that produces the target's features), at
    the last history step, averaged over heads; the target's attention to itself is
    left out.
    """
    alpha = model.graph_attention(batch)[0, -1].mean(0)  # [V]: node 0 is the target
    weights = alpha[1:].numpy()
    present = batch["nbr_mask"][0].numpy()
    order = [j for j in np.argsort(-weights) if present[j]]
    return [(int(j), float(weights[j])) for j in order[:k]]


def attention_figure(model, split, index: int, out_stem: Path, title: str) -> list[Path]:
    plt = pyplot()
    proto = split.proto
    batch = split[np.array([index])]
    top = top_attention(model, batch)
    n_lon, n_lat = proto.grid_cells_lon, proto.grid_cells_lat
    fig, ax = plt.subplots(figsize=(11, 3.6))
    # Longitudinal on x (travel to the right), lateral on y (right of travel drawn down).
    for i in range(n_lon):
        for j in range(n_lat):
            ax.add_patch(plt.Rectangle((i, j), 1, 1, fc="white", ec="0.75", lw=0.6))
    tc = (n_lon // 2, n_lat // 2)
    ax.add_patch(plt.Rectangle(tc, 1, 1, fc="#d62728", ec="k", label="target"))
    cells = batch["nbr_cell"][0].numpy()
    present = batch["nbr_mask"][0].numpy()
    for slot in np.flatnonzero(present):
        ax.add_patch(
            plt.Rectangle(
                tuple(cells[slot]),
                1,
                1,
                fc="#f4d03f",
                ec="k",
                label="neighbours" if slot == np.flatnonzero(present)[0] else None,
            )
        )
    placed: list[tuple[float, float]] = []  # label centres so far: neighbours side by side get stacked labels
    for rank, (slot, w) in enumerate(top, start=1):
        x0, y0 = cells[slot] + 0.5
        ax.annotate("", xy=(tc[0] + 0.5, tc[1] + 0.5), xytext=(x0, y0),
                    arrowprops=dict(arrowstyle="-|>", color="#1f4e9c", lw=1.2 + 2.5 * w, shrinkA=6, shrinkB=8))  # fmt: skip
        step = -0.45 if y0 > tc[1] else 0.45
        y = y0 - 0.35 if y0 > tc[1] else y0 + 0.55
        while any(abs(x0 - px) < 2.0 and abs(y - py) < 0.4 for px, py in placed):  # a label is about 2 cells wide
            y += step
        placed.append((x0, y))
        ax.text(x0, y, f"#{rank}: {w:.2f}", ha="center", fontsize=9, color="#1f4e9c", zorder=5,  # above every arrow
                bbox=dict(fc="white", ec="none", alpha=0.8, pad=0.5))  # fmt: skip
    ax.set_xlim(0, n_lon)
    ax.set_ylim(n_lat, 0)
    ax.set_xticks(np.arange(0, n_lon + 1, 5))
    ax.set_xticklabels([f"{(i - n_lon / 2) * proto.cell_length_m:.0f}" for i in range(0, n_lon + 1, 5)])
    ax.set_yticks(np.arange(0, n_lat + 1))
    ax.set_yticklabels([f"{(j - n_lat / 2) * proto.cell_width_m:.1f}" for j in range(n_lat + 1)])
    ax.set_xlabel("longitudinal offset from the target (m), driving direction to the right")
    ax.set_ylabel("lateral offset (m)")
    ax.set_aspect(proto.cell_width_m / proto.cell_length_m * 2.2)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1), fontsize=8)
    shown = ", ".join(f"{w:.2f}" for _, w in top) or "no neighbour"
    ax.set_title(f"{title}\n{sample_label(batch)}; top GAT attention (layer 2, t, head mean): {shown}", fontsize=9)
    return save_figure(fig, out_stem.with_name(f"{out_stem.name}_{ids_of(batch).replace(':', '-')}"))
