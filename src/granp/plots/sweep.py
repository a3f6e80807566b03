"""Fig. 4 of the paper: GRANP's RMSE and NLL against attention heads and against hidden size (granp sweep)."""

from __future__ import annotations

from pathlib import Path

from granp.plots.common import pyplot, save_figure

# The panels hold one of the two at the paper's value (GranpOptions' defaults) while the other varies.
DEFAULT_HIDDEN, DEFAULT_HEADS = 64, 4


def sweep_figure(sweep: dict, out_stem: Path) -> list[Path]:
    """Fig. 4: RMSE and NLL against heads (at the default hidden size) and against hidden size (at the default heads)."""
    plt = pyplot()
    runs = sweep["runs"]
    hiddens = sorted({r["hidden"] for r in runs})
    headss = sorted({r["heads"] for r in runs})
    h_fix = DEFAULT_HIDDEN if DEFAULT_HIDDEN in hiddens else hiddens[len(hiddens) // 2]
    k_fix = DEFAULT_HEADS if DEFAULT_HEADS in headss else headss[len(headss) // 2]
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    panels = [
        (axes[0, 0], "heads", "rmse_m", "RMSE (m)", [r for r in runs if r["hidden"] == h_fix], f"hidden {h_fix}"),
        (
            axes[0, 1],
            "heads",
            "nll_nats_m",
            "NLL (nats, m)",
            [r for r in runs if r["hidden"] == h_fix],
            f"hidden {h_fix}",
        ),
        (axes[1, 0], "hidden", "rmse_m", "RMSE (m)", [r for r in runs if r["heads"] == k_fix], f"{k_fix} heads"),
        (
            axes[1, 1],
            "hidden",
            "nll_nats_m",
            "NLL (nats, m)",
            [r for r in runs if r["heads"] == k_fix],
            f"{k_fix} heads",
        ),
    ]
    for (ax, xkey, ykey, ylabel, sel, fixed), letter in zip(panels, "abcd"):
        sel = sorted(sel, key=lambda r: r[xkey])
        xs = [r[xkey] for r in sel]
        for i, h in enumerate(sweep["horizons_s"]):
            ax.plot(xs, [r[ykey][i] for r in sel], "o-", label=f"{h} s")
        ax.set_xscale("log", base=2)
        ax.set_xticks(xs)
        ax.set_xticklabels([str(x) for x in xs])
        ax.set_xlabel("attention heads" if xkey == "heads" else "hidden size")
        ax.set_ylabel(ylabel)
        ax.set_title(f"({letter}) {ylabel} against {xkey} ({fixed})", fontsize=10)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, title="horizon")
    limits = ", ".join(f"{k} {v}" for k, v in sweep["budget"].items() if v is not None)
    fig.suptitle(f"GRANP sensitivity, the same budget per run ({limits}), seed {sweep['seed']}", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, out_stem)
