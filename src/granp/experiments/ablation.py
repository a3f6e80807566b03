"""`granp ablate`: what each part of GRANP's neural process is worth, one evaluation per knocked-out part.

Rows: the full model, then r* replaced by its average over the split's scenes
(`deterministic`), z replaced by its average over scenes (`latent`), and each scene's
context taken from another scene (`context`; see GRANP.set_ablation). A part that
carries scene-specific information costs NLL when ablated.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from granp.core.atomic import atomic_path
from granp.core.errors import GranpError
from granp.data.prepared import PreparedData
from granp.evaluation.evaluate import evaluate
from granp.metrics.trajectory import HORIZONS_S, MANEUVERS, TrajectoryMetrics
from granp.models.cv import cv_extrapolation
from granp.models.granp_options import ABLATIONS
from granp.training.checkpoints import load_checkpoint


def ablatable_model(ckpt: str | Path) -> str:
    """The checkpoint's model name, once it is a model with parts to knock out (GRANP, granp-paper)."""
    from granp.models.registry import model_class
    from granp.training.checkpoints import checkpoint_model

    name = checkpoint_model(ckpt)
    if not model_class(name).ablations:
        raise GranpError(f"{ckpt}: a {name} checkpoint has no parts to ablate (GRANP's r*, z and context)")
    return name


def run_ablation(
    ckpt: str | Path,
    data: str | Path,
    out: str | Path,
    split: str = "test",
    seed: int = 0,
    log=print,
    device=None,
) -> dict:
    out = Path(out)
    name = ablatable_model(ckpt)
    rows, nll_5s = [], []
    rate_hz = PreparedData(data).protocol.rate_hz
    for kind in (None, *ABLATIONS):
        metrics = TrajectoryMetrics(rate_hz)
        r = evaluate(name, data, split, ckpt, seed=seed, ablate=kind, device=device, calibrate="none", metrics=metrics)
        log(f"{kind or 'none'}: NLL at 5 s {r['nll_nats_m'][-1]:.3f} nats, RMSE at 5 s {r['rmse_m'][-1]:.3f} m")
        nll_5s.append(metrics.arrays()["nll"][:, -1])  # the same samples in the same order in every row
        if kind is not None:
            cost = nll_5s[-1] - nll_5s[0]
            r["cost_per_sample_5s"] = {"median_nats": float(np.median(cost)), "share_worse": float((cost > 0).mean())}
        rows.append(r)
    result = {"checkpoint": str(ckpt), "data": str(data), "split": split, "context": rows[0]["context"], "evaluations": rows,
              "context_adaptation": context_adaptation(ckpt, data, split)}  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "ablation.json") as tmp:
        tmp.write_text(json.dumps(result, indent=2) + "\n")
    with atomic_path(out / "ablation.md") as tmp:
        tmp.write_text(format_ablation(result) + "\n")
    return result


def format_ablation(result: dict) -> str:
    """Markdown: NLL per horizon, the NLL cost of each ablation at 5 s (on all samples and by manoeuvre),
    RMSE and coverage at 5 s, and how the spread follows the context's error."""
    rows = result["evaluations"]
    full = rows[0]
    head = (
        "| ablation | "
        + " | ".join(f"NLL {h} s" for h in HORIZONS_S)
        + " | NLL cost at 5 s | median per-sample cost at 5 s | samples worse | RMSE 5 s (m) | coverage95 5 s |"
    )
    lines = [
        f"GRANP (`context: {result['context']}`), {result['split']} split of `{result['data']}` "
        f"({full['n_samples']} samples); NLL in nats (m)",
        "",
        head,
        "|" + "---|" * (len(HORIZONS_S) + 6),
    ]
    for r in rows:
        cost = r["nll_nats_m"][-1] - full["nll_nats_m"][-1]
        nll = " | ".join(f"{v:.3f}" for v in r["nll_nats_m"])
        c = r.get("cost_per_sample_5s")
        per = f"{c['median_nats']:+.3f} | {c['share_worse']:.3f}" if c else " | "
        lines.append(
            f"| {r['ablation'] or 'none'} | {nll} | {cost:+.3f} | {per} | {r['rmse_m'][-1]:.3f} | "
            f"{r['coverage95'][-1]:.3f} |"
        )
    # The mean NLL at 5 s is dominated by the few samples a Gaussian per step fits worst (lane changes,
    # ~10 nats against ~1.5): the cost per manoeuvre (grouped by the ground truth, never an input) says
    # whether a part earns its place on most samples and loses it on those, or the other way round.
    lines += ["", "NLL cost at 5 s by the future's manoeuvre:", "",
              "| ablation | lane keep | lane change |", "|---|---|---|"]  # fmt: skip
    by = [r["by_maneuver"] for r in rows]
    size = " | ".join(f"{by[0][m]['n_samples']} samples, NLL {by[0][m]['nll_nats_m'][-1]:.3f}" if by[0][m]["n_samples"]
                      else "no samples" for m in MANEUVERS)  # fmt: skip
    lines.append(f"| none | {size} |")
    for r, b in zip(rows[1:], by[1:]):
        cost = " | ".join(f"{b[m]['nll_nats_m'][-1] - by[0][m]['nll_nats_m'][-1]:+.3f}" if b[m]["n_samples"] else ""
                          for m in MANEUVERS)  # fmt: skip
        lines.append(f"| {r['ablation']} | {cost} |")
    a = result["context_adaptation"]
    lines += ["", "Targets by how badly constant velocity did in their scene's context (RMS of the observed 5 s errors of the "
              "scene's windows); predicted spread sqrt(trace cov) and actual RMSE at 5 s, in metres:", "",
              "| context error quartile | targets | context CV error 5 s | predicted spread 5 s | RMSE 5 s | coverage95 5 s |",
              "|---|---|---|---|---|---|"]  # fmt: skip
    for q in a["quartiles"]:
        lines.append(f"| {q['quartile']} | {q['n_samples']} | {q['context_cv_error_m']:.3f} | {q['spread_m']:.3f} | "
                     f"{q['rmse_m']:.3f} | {q['coverage95']:.3f} |")  # fmt: skip
    lines.append(f"| no 5 s-observed window | {a['without_context']} | | | | |")
    return "\n".join(lines)


@torch.no_grad()
def context_adaptation(ckpt: str | Path, data: str | Path, split: str = "test", batch_size: int = 512) -> dict:
    """Predicted spread and actual error at 5 s in quartiles of the scene context's constant-velocity error."""
    from granp.data.context import SceneContext
    from granp.data.scenes import SceneBatches

    model = load_checkpoint(ckpt, ablatable_model(ckpt)).model
    ds = PreparedData(data).split(split)
    # The scene's windows measure how traffic behaved around each target, whatever the model's own context.
    scenes = SceneContext(model.options, ds.proto)
    sets = scenes.prediction_set(ds)
    own = sets if model.options.context == "scene" else model.prediction_set(ds)
    dt, steps = 1.0 / ds.proto.rate_hz, ds.proto.fut_steps
    err, spread, sq, inside = [], [], [], []
    for idx in SceneBatches(sets.keys, batch_size):
        b = sets[idx]
        full = b["ctx_mask"] & b["ctx_fut_mask"][..., -1]  # windows whose 5 s step is observed by t
        hist = b["ctx_hist"].reshape(-1, *b["ctx_hist"].shape[2:])
        res = b["ctx_fut"][..., -1, :] - cv_extrapolation(hist, steps, dt)[:, -1].view(*full.shape, 2)
        e2 = (res.pow(2).sum(-1) * full).sum(1) / full.sum(1).clamp_min(1)
        e = torch.where(full.any(1), e2.sqrt(), torch.nan)
        g = model.predict(b if own is sets else own[idx])
        err.append(e[b["scene"]].numpy())
        spread.append(g.cov[:, -1].diagonal(dim1=-2, dim2=-1).sum(-1).sqrt().numpy())
        sq.append((g.mean[:, -1] - b["fut"][:, -1]).pow(2).sum(-1).numpy())
        inside.append(g.inside(b["fut"])[:, -1].numpy())
    err, spread, sq, inside = (np.concatenate(v) for v in (err, spread, sq, inside))
    ok = ~np.isnan(err)
    edges = np.quantile(err[ok], [0.25, 0.5, 0.75])
    q = np.digitize(err, edges)
    out = []
    for i in range(4):
        sel = ok & (q == i)
        out.append({"quartile": i + 1, "n_samples": int(sel.sum()), "context_cv_error_m": float(err[sel].mean()),
                    "spread_m": float(spread[sel].mean()), "rmse_m": float(np.sqrt(sq[sel].mean())),
                    "coverage95": float(inside[sel].mean())})  # fmt: skip
    return {"quartiles": out, "without_context": int((~ok).sum()), "scene_options": scenes.options.__dict__}
