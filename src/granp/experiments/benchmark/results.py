"""benchmark.json and benchmark.md: the schema, reading a benchmark back, Table I as Markdown.

Loads no model or training code: `granp report` reads a benchmark through it.
"""

from __future__ import annotations

import json
from pathlib import Path

from granp.core.atomic import atomic_path
from granp.core.errors import GranpError
from granp.evaluation.table import fmt, inference_row, markdown, table_one, training_rows
from granp.metrics.trajectory import GROUPS, HORIZONS_S

SCHEMA = "granp.benchmark/2"


def write_results(summary: dict, out: Path) -> None:
    """OUT/benchmark.json and OUT/benchmark.md, each written atomically."""
    with atomic_path(out / "benchmark.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
    with atomic_path(out / "benchmark.md") as tmp:
        tmp.write_text(format_markdown(summary))


def read_benchmark(folder: str | Path) -> dict:
    """OUT/benchmark.json of `granp benchmark`, checked against the schema version it was written with."""
    path = Path(folder) / "benchmark.json"
    if not path.is_file():
        raise GranpError(f"{path}: not found; is {path.parent} a folder made by `granp benchmark`?")
    try:
        summary = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise GranpError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(summary, dict) or summary.get("schema") != SCHEMA:
        found = summary.get("schema") if isinstance(summary, dict) else None
        raise GranpError(
            f"{path}: schema {found!r}, expected {SCHEMA!r} (docs/benchmark_schema.md); rerun `granp benchmark`"
        )
    for key in ("models", "ego_subset", "seeds"):
        if key not in summary:
            raise GranpError(f"{path}: no '{key}' (docs/benchmark_schema.md)")
    return summary


def describe(summary: dict) -> str:
    """One paragraph: data, seeds, budget and how inference was timed."""
    if summary.get("ckpt_dir"):
        how = f"loaded from `{summary['ckpt_dir']}`"
    else:
        limits = ", ".join(f"{k} {v}" for k, v in (summary.get("budget") or {}).items() if v is not None)
        how = f"trained with the same budget ({limits})"
    inf = summary.get("inference", {})
    return (f"Data `{summary.get('data', '')}` (SHA-256 {str(summary.get('data_sha256', ''))[:16]}); models {how}; "
            f"seeds {', '.join(map(str, summary.get('seeds', [])))}: mean ± standard deviation over seeds. "
            f"Inference timed on {inf.get('threads')} thread(s), batches of {inf.get('batch_size')}, after "
            f"{inf.get('warmup_batches')} warm-up batch.")  # fmt: skip


GROUP_TITLES = {
    "lane_keep": "lane keeping (the future stays in its lane)",
    "lane_change": "lane changes (the future changes lane)",
    "braking": "braking (the future brakes, CS-LSTM's longitudinal class)",
}


def maneuver_tables(results: list[dict]) -> list[tuple[str, list[str], list[list[str]]]]:
    """(title, header, rows) of Table I on each manoeuvre group's test samples, for the models that have it."""
    out = []
    for group in GROUPS:
        entries = [r["by_maneuver"][group] for r in results if group in (r.get("by_maneuver") or {})]
        if entries:
            out.append((f"{GROUP_TITLES[group]}, {entries[0]['n_samples']} samples", *table_one(entries)))
    return out


def format_markdown(summary: dict) -> str:
    """Table I on the test split (primary) and on the samples with an ego, what training used, each model's extras."""
    results = summary["models"]
    n = results[0]["n_samples"] if results else 0
    lines = ["# Benchmark", "", describe(summary), "",
             f"## Test split ({n} samples)", "",
             "Per-sample averages. Bold: lowest RMSE and NLL, 95 % coverage closest to 0.95 (on the means). "
             "—: the model has no such figure (S-GAN has no likelihood).", ""]  # fmt: skip
    header, rows = table_one(results)
    lines.append(markdown(header, rows + [inference_row(results)]))
    for title, header_g, rows_g in maneuver_tables(results):
        lines += ["", f"### By manoeuvre: {title}", "", markdown(header_g, rows_g)]
    if not summary.get("ckpt_dir"):
        lines += [
            "",
            "## Training used (per seed; one value: the same for every seed)",
            "",
            markdown(["Training", "", *header[2:]], training_rows(results)),
        ]
    ego = (summary.get("ego_subset") or {}).get("models")
    if ego:
        lines += [
            "",
            f"## Test samples with an ego ({ego[0]['n_samples']} samples, the subset PiP is comparable on)",
            "",
        ]
        header, rows = table_one(ego)
        lines.append(markdown(header, rows))
    horizons = results[0].get("horizons_s", HORIZONS_S) if results else HORIZONS_S
    for r in results:
        per_h = {
            k: v
            for k, v in r.get("extras", {}).items()
            if isinstance(v["mean"], list) and len(v["mean"]) == len(horizons)
        }
        scalars = {k: v for k, v in r.get("extras", {}).items() if not isinstance(v["mean"], list)}
        if not per_h and not scalars:
            continue
        lines += ["", f"## {r['model']}: extra figures", ""]

        def cell(mean, std):
            return fmt(mean, 3) + (f" ± {fmt(std, 3)}" if std else "")  # no spread over seeds: the value alone

        if per_h:
            lines += ["| Figure | " + " | ".join(f"{h} s" for h in horizons) + " |", "|---|" + "---:|" * len(horizons)]
            for k, v in per_h.items():
                stds = v["std"] or [None] * len(v["mean"])
                lines.append(
                    f"| {v.get('label', k)} (`{k}`) | " + " | ".join(cell(m, s) for m, s in zip(v["mean"], stds)) + " |"
                )
            lines.append("")
        if scalars:
            lines += ["| Figure | Value |", "|---|---:|"]
            for k, v in scalars.items():
                lines.append(f"| {v.get('label', k)} (`{k}`) | {cell(v['mean'], v['std'])} |")
    notes = [(r["model"], t) for r in results for t in r.get("notes", [])]
    if notes:
        lines += ["", "## Notes", ""] + [f"- **{m}**: {t}" for m, t in notes]
    runs = [
        (r["model"], x["seed"], x["run"] or x["checkpoint"])
        for r in results
        for x in r.get("runs", [])
        if x.get("run") or x.get("checkpoint")
    ]
    if runs:
        lines += ["", "## Runs", ""] + [f"- **{m}**, seed {s}: `{p}`" for m, s, p in runs]
    return "\n".join(lines) + "\n"
