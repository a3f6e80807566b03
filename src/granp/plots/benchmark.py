"""The benchmark's figure: RMSE and NLL against horizon, one line per model (mean over seeds) with its seed band."""

from __future__ import annotations

from pathlib import Path

from granp.plots.common import pyplot, save_figure


def benchmark_figure(summary: dict, out_stem: str | Path) -> list[Path]:
    """Two panels (RMSE, NLL) of benchmark.json's test-split entries; the band is mean ± one standard
    deviation over seeds (none with one seed). A model without a likelihood has no NLL line (listed under the panel)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    left_out = []
    for r in summary["models"]:
        h = r["horizons_s"]
        for ax, key in zip(axes, ("rmse_m", "nll_nats_m")):
            if key == "nll_nats_m" and r.get("likelihood") is False:
                left_out.append(r["model"])
                continue
            mean, std = r.get(key), r.get(f"{key}_std")
            if mean is None:
                continue
            (line,) = ax.plot(h, mean, "o-", label=r["model"], ms=4)
            if std is not None:
                ax.fill_between(h, [m - s for m, s in zip(mean, std)], [m + s for m, s in zip(mean, std)],
                                color=line.get_color(), alpha=0.2, lw=0)  # fmt: skip
    for ax, label in zip(axes, ("RMSE (m)", "NLL (nats, m)")):
        ax.set_xticks(summary["models"][0]["horizons_s"] if summary["models"] else [])
        ax.set_xlabel("prediction horizon (s)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    if left_out:
        axes[1].set_title(f"no likelihood: {', '.join(left_out)}", fontsize=9)
    seeds = summary.get("seeds", [])
    fig.suptitle(
        f"Test split, {len(seeds)} seed(s) ({', '.join(map(str, seeds))}); band: ± one standard deviation", fontsize=10
    )
    fig.tight_layout()
    return save_figure(fig, out_stem)
