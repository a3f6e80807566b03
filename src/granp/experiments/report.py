"""`granp report`: one Markdown page and one self-contained HTML page for a run.

The page is built as a list of blocks (heading, paragraph, table, figure) rendered
twice, so the two files always say the same; the HTML embeds its images.
"""

from __future__ import annotations

import base64
import html
import json
import os
import re
from pathlib import Path

from granp.core.atomic import atomic_path
from granp.core.errors import GranpError
from granp.evaluation.table import inference_row, markdown, table_one
from granp.experiments.benchmark.results import describe, maneuver_tables, read_benchmark
from granp.training.run_folder import RUN_INFO


def _inline(text: str) -> str:
    """Markdown's inline marks as HTML: `code` and **bold** (the cells' best values)."""
    t = re.sub(r"`([^`]*)`", r"<code>\1</code>", html.escape(text))
    return re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", t)


def render_markdown(blocks, root: Path) -> str:
    out = []
    for b in blocks:
        if b[0] == "h1":
            out.append(f"# {b[1]}")
        elif b[0] == "h2":
            out.append(f"## {b[1]}")
        elif b[0] == "p":
            out.append(b[1])
        elif b[0] == "table":
            out.append(markdown(b[1], b[2]))
        elif b[0] == "img":
            out.append(f"![{b[2]}]({os.path.relpath(Path(b[1]).resolve(), root.resolve())})\n\n*{b[2]}*")
    return "\n\n".join(out) + "\n"


def render_html(blocks, title: str) -> str:
    body = []
    for b in blocks:
        if b[0] in ("h1", "h2"):
            body.append(f"<{b[0]}>{html.escape(b[1])}</{b[0]}>")
        elif b[0] == "p":
            body.append(f"<p>{_inline(b[1])}</p>")
        elif b[0] == "table":
            head = "".join(f"<th>{html.escape(c)}</th>" for c in b[1])
            rows = "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in b[2])
            body.append(f"<table><tr>{head}</tr>{rows}</table>")
        elif b[0] == "img":
            data = base64.b64encode(Path(b[1]).read_bytes()).decode()
            body.append(f'<figure><img src="data:image/png;base64,{data}" alt="{html.escape(b[2])}">'
                        f"<figcaption>{html.escape(b[2])}</figcaption></figure>")  # fmt: skip
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}"
             "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}"
             # as the Markdown tables (granp.evaluation.table.markdown): the two label columns left, the figures right
             "td:nth-child(-n+2),th:nth-child(-n+2){text-align:left}code{font-size:90%}"
             "img{max-width:100%}figcaption{font-size:90%;color:#555}")  # fmt: skip
    return f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title><style>{style}</style></head><body>{''.join(body)}</body></html>\n"


def _read_json(path: Path, made_by: str | None = None) -> dict:
    if not path.is_file():
        raise GranpError(
            f"{path}: not found" + (f"; is {path.parent} a folder made by `{made_by}`?" if made_by else "")
        )
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise GranpError(f"{path}: not valid JSON ({exc})") from None


def write_report(run: str | Path, benchmark: str | Path | None = None, sweep: str | Path | None = None) -> list[Path]:
    run = Path(run)
    if not run.is_dir():
        raise GranpError(
            f"{run}: no such folder (a run of `granp train`, or a folder of `granp evaluate --json` files)"
        )
    evals = sorted(run.glob("eval_*.json"))
    if not evals:
        raise GranpError(f"{run}: no eval_*.json; run `granp evaluate ... --json {run}/eval_MODEL.json` first")
    results = [_read_json(p) for p in evals]
    results.sort(key=lambda r: (r["model"] != "cv", r["model"]))
    data, ckpt = _data_and_checkpoint(run, results)
    if benchmark is not None:
        bench = read_benchmark(benchmark)
    else:
        bench = None
    sweep_data = _read_json(Path(sweep) / "sweep.json", "granp sweep") if sweep is not None else None

    from granp.data.prepared import PreparedData
    from granp.plots.attention import attention_figure
    from granp.plots.calibration import calibration_data, calibration_figure
    from granp.plots.cases import CASES, case_figure, pick_case
    from granp.plots.uncertainty import uncertainty_figure
    from granp.training.checkpoints import load_checkpoint

    model = load_checkpoint(ckpt).model
    split = model.prediction_set(PreparedData(data).split("test"))  # scene context: batches carry it
    figs = run / "figures"
    name = f"{model.__class__.__name__} ({ckpt.name})"
    title = f"granp report: {run.name}"
    blocks: list = [
        ("h1", title),
        ("p", f"Data: `{data}`; checkpoint: `{ckpt}`; test split, {results[0]['n_samples']} samples."),
        ("h2", f"Evaluation (spreads: {_calibrations(results)})"),
        (
            "p",
            "GRANP's figures use the decoder's Gaussian with z at the mean of q(z | C), C its context set (the "
            "mode is each evaluation's `context`); constant velocity (cv) has a Gaussian spread per horizon fitted "
            f"on the training split. Spread calibration: {_calibrations(results)}. Per-sample averaging:",
        ),  # fmt: skip
        ("table", *table_one(results)),
        ("p", "Per-agent averaging (PiP's default):"),
        ("table", *table_one([{**r["agent"], "model": r["model"]} for r in results])),
    ]
    if bench is not None:
        ego = bench["ego_subset"]["models"]
        header, rows = table_one(bench["models"])
        blocks += [("h2", "Benchmark (the paper's Table I, same harness for every model)"), ("p", describe(bench)),
                   ("p", f"Test split, {bench['models'][0]['n_samples']} samples:"),
                   ("table", header, rows + [inference_row(bench["models"])]),
                   *(block for title, h, r in maneuver_tables(bench["models"])
                     for block in (("p", f"By manoeuvre: {title}:"), ("table", h, r))),
                   ("p", f"Test samples with an ego ({ego[0]['n_samples']}, the subset PiP is comparable on):"),
                   ("table", *table_one(ego))]  # fmt: skip
        figure = Path(benchmark) / "benchmark.png"
        if figure.is_file():
            blocks.append(
                ("img", figure, "RMSE and NLL against horizon, mean over seeds, band: ± one standard deviation")
            )
    blocks.append(("h2", "Predictions on two test cases"))
    png = case_figure(model, split, figs / "cases", name)[0]
    blocks.append(
        ("img", png, "history (grey), ground truth (yellow), predicted mean (red dashed), 95 % ellipses at 1-5 s")
    )
    blocks.append(("h2", "Uncertainty of two test cases (Fig. 2)"))
    for case in CASES:
        idx = pick_case(split, case)
        png = uncertainty_figure(model, split, idx, figs / f"uncertainty_{case}", f"{name}: {case}")[0]
        blocks.append(
            ("img", png, f"{case}: history (grey), prediction (red), ground truth (yellow), 95 % region (pink)")
        )
    blocks.append(("h2", "GAT attention (Fig. 3)"))
    if not model.has_graph_attention:
        blocks.append(("p", f"{model.__class__.__name__} has no graph attention to draw."))
    else:
        for case in CASES:
            idx = pick_case(split, case)
            png = attention_figure(model, split, idx, figs / f"attention_{case}", f"{name}: {case}")[0]
            blocks.append(("img", png, f"{case}: the three largest attention weights of the target"))
    blocks.append(("h2", "Calibration and errors by manoeuvre"))
    png = calibration_figure(calibration_data(model, split), figs / "calibration", f"{name}, test split")[0]
    blocks.append(("img", png, "reliability diagram per horizon (the model's own spread) and RMSE by manoeuvre"))
    if sweep_data is not None:
        from granp.plots.sweep import sweep_figure

        png = sweep_figure(sweep_data, Path(sweep) / "sweep")[0]
        blocks += [("h2", "Sensitivity analysis (Fig. 4)"), ("img", png, "RMSE and NLL against heads and hidden size")]

    md, page = run / "report.md", run / "report.html"
    with atomic_path(md) as tmp:
        tmp.write_text(render_markdown(blocks, run))
    with atomic_path(page) as tmp:
        tmp.write_text(render_html(blocks, title))
    return [md, page]


def _data_and_checkpoint(run: Path, results: list[dict]) -> tuple[str, Path]:
    """The prepared data and the checkpoint the figures are drawn from: a training run's (run.json and
    checkpoints/best.ckpt), else those the first evaluation of a trained model records."""
    info_path = run / RUN_INFO
    if info_path.exists():
        return _read_json(info_path)["data"], run / "checkpoints" / "best.ckpt"
    for r in results:
        if r.get("checkpoint") and r.get("data"):
            return r["data"], Path(r["checkpoint"])
    raise GranpError(f"{run}: neither a run of `granp train` (no {RUN_INFO}) nor an eval_*.json of a trained model "
                     "that records its checkpoint and data (evaluate one with `granp evaluate --ckpt ... --json`)")  # fmt: skip


def _calibrations(results: list[dict]) -> str:
    """Which spread each evaluation's figures are of (granp evaluate --calibrate)."""
    said = {"online": "online (granp.evaluation.online_calibration)", "none": "the model's own"}
    return ", ".join(f"{r['model']}: {said[r.get('calibration', {}).get('method', 'none')]}" for r in results)
