"""`granp ablate`: what each part of GRANP's neural process is worth, one evaluation per knocked-out part.

Rows: the full model, then r* replaced by its average over the split's scenes
(`deterministic`), z replaced by its average over scenes (`latent`), and each scene's
context taken from another scene (`context`; see GRANP.set_ablation). A part that
carries scene-specific information costs NLL when ablated.
"""

from __future__ import annotations

import json
from pathlib import Path

from granp.atomic import atomic_path
from granp.evaluate import evaluate
from granp.metrics.trajectory import HORIZONS_S
from granp.models.granp import ABLATIONS


def run_ablation(ckpt: str | Path, data: str | Path, out: str | Path, split: str = "test", seed: int = 0, log=print) -> dict:
    out = Path(out)
    rows = []
    for kind in (None, *ABLATIONS):
        r = evaluate("granp", data, split, ckpt, seed=seed, ablate=kind)
        log(f"{kind or 'none'}: NLL at 5 s {r['nll_nats_m'][-1]:.3f} nats, RMSE at 5 s {r['rmse_m'][-1]:.3f} m")
        rows.append(r)
    result = {"checkpoint": str(ckpt), "data": str(data), "split": split, "context": rows[0]["context"], "evaluations": rows}
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "ablation.json") as tmp:
        tmp.write_text(json.dumps(result, indent=2) + "\n")
    with atomic_path(out / "ablation.md") as tmp:
        tmp.write_text(format_ablation(result) + "\n")
    return result


def format_ablation(result: dict) -> str:
    """Markdown: NLL per horizon, the NLL cost of each ablation at 5 s, RMSE and coverage at 5 s."""
    rows = result["evaluations"]
    full = rows[0]
    head = "| ablation | " + " | ".join(f"NLL {h} s" for h in HORIZONS_S) + " | NLL cost at 5 s | RMSE 5 s (m) | coverage95 5 s |"
    lines = [
        f"GRANP (`context: {result['context']}`), {result['split']} split of `{result['data']}` "
        f"({full['n_samples']} samples); NLL in nats (m)",
        "",
        head,
        "|" + "---|" * (len(HORIZONS_S) + 4),
    ]
    for r in rows:
        cost = r["nll_nats_m"][-1] - full["nll_nats_m"][-1]
        nll = " | ".join(f"{v:.3f}" for v in r["nll_nats_m"])
        lines.append(f"| {r['ablation'] or 'none'} | {nll} | {cost:+.3f} | {r['rmse_m'][-1]:.3f} | {r['coverage95'][-1]:.3f} |")
    return "\n".join(lines)
