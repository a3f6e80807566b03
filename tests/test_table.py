"""Table I is built once (granp.evaluation.table) and evaluate, report and benchmark show the same cells and the same best."""

from granp.evaluation import table
from granp.evaluation.evaluate import format_table
from granp.experiments.benchmark.results import format_markdown
from granp.experiments.report import render_html, render_markdown


def _result(model, rmse, nll, cov):
    return {"model": model, "n_samples": 10, "horizons_s": [1, 2, 3, 4, 5], "rmse_m": rmse, "nll_nats_m": nll,
            "coverage95": cov, "inference_ms_per_1000": 1.0}  # fmt: skip


RESULTS = [
    _result("cv", [1.004, 2.0, 3.0, 4.0, 5.0], [3.0] * 5, [0.90, 0.96, 0.99, 0.5, 0.951]),
    _result("granp", [1.001, 1.5, 3.5, 4.0, 6.0], [2.0, 4.0, 3.0, float("nan"), 1.0], [0.97, 0.94, 0.98, 0.6, 0.949]),
]


def _md_cells(md: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip("|").split("|")] for line in md.splitlines()
            if line.startswith("|") and "---" not in line]  # fmt: skip


def test_best_values_by_one_rule():
    header, rows = table.table_one(RESULTS)
    assert header == ["Metric", "Time", "cv", "granp"] and len(rows) == 15
    assert rows[0] == ["RMSE (m)", "1 s", "**1.00**", "**1.00**"]  # equal as shown: both bold
    assert rows[1][2:] == ["2.00", "**1.50**"] and rows[4][2:] == ["**5.00**", "6.00"]
    assert rows[5][2:] == ["3.00", "**2.00**"] and rows[8][2:] == ["3.00", "nan"]  # nan is never best, one left
    assert rows[10] == ["95 % coverage", "1 s", "0.900", "**0.970**"]  # closest to 0.95, not the highest
    assert rows[11][2:] == ["**0.960**", "**0.940**"]  # as far above as below
    assert rows[14][2:] == ["**0.951**", "**0.949**"]  # both 0.001 from 0.95
    assert all("**" not in c for r in table.table_one(RESULTS[:1])[1] for c in r)  # one model: nothing to compare


def test_evaluate_report_and_benchmark_show_the_same_table():
    header, rows = table.table_one(RESULTS)
    expected = [header] + rows
    bench = _md_cells(format_markdown({"models": RESULTS, "seeds": [0], "data": "d"}))
    assert bench[: len(expected)] == expected and bench[len(expected)][0] == "Inference (ms per 1000 samples)"
    from pathlib import Path

    md = render_markdown([("table", header, rows)], Path("."))
    assert _md_cells(md) == expected
    page = render_html([("table", header, rows)], "t")
    assert page.count("<b>") == sum(c.startswith("**") for r in rows for c in r)
    text = format_table(RESULTS).splitlines()
    assert text[0].split() == ["Metric", "Time", "cv", "granp"] and set(text[1]) == {"-"}
    assert text[2].split() == ["RMSE", "(m)", "1", "s", "1.00*", "1.00*"]
    assert text[3].split() == ["2", "s", "2.00", "1.50*"]
    assert len(text) == 17
