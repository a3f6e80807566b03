"""Progress bars: on stderr only when it is a terminal and not --quiet; one line per finished benchmark run (model and seed)."""

import io
import sys

import pytest

from conftest import synthetic_recording, traffic_vehicles
from granp.cli import main


class _Terminal(io.StringIO):
    def isatty(self):
        return True


@pytest.fixture(scope="module")
def highd(tmp_path_factory):
    from granp.io.highd import write_recording

    root = tmp_path_factory.mktemp("progress")
    for rid in (1, 2):
        write_recording(synthetic_recording(traffic_vehicles(n=12, seed=rid, seconds=12.0), recording_id=rid), root)
    return root


def test_prepare_bar_on_a_terminal_off_with_quiet_or_a_pipe(highd, tmp_path, capsys, monkeypatch):
    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    assert main(["prepare", "--recordings", str(highd), "--out", str(tmp_path / "a")]) == 0
    assert "recordings:" in term.getvalue() and "/2 [" in term.getvalue()
    out = capsys.readouterr().out
    assert out.count("recording 0") == 2 and "wrote" in out  # the per-recording lines stay on stdout

    quiet = _Terminal()
    monkeypatch.setattr(sys, "stderr", quiet)
    assert main(["prepare", "--recordings", str(highd), "--out", str(tmp_path / "b"), "--quiet"]) == 0
    assert quiet.getvalue() == ""
    monkeypatch.undo()
    assert main(["prepare", "--recordings", str(highd), "--out", str(tmp_path / "c")]) == 0
    assert capsys.readouterr().err == ""  # not a terminal: no bar


@pytest.mark.slow
def test_evaluate_bar_over_batches_and_benchmark_line_per_run(tiny_prepared, tmp_path, capsys, monkeypatch):
    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    assert main(["evaluate", "--model", "cv", "--data", str(tiny_prepared)]) == 0
    assert "cv, test" in term.getvalue() and "batch" in term.getvalue()
    capsys.readouterr()
    assert main(["benchmark", "--data", str(tiny_prepared), "--models", "cv", "--out", str(tmp_path / "b")]) == 0
    assert "benchmark:" in term.getvalue() and "/1 [" in term.getvalue()
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("cv, seed 0: RMSE")]
    import json

    r = json.loads((tmp_path / "b" / "benchmark.json").read_text())["models"][0]
    assert lines == [f"cv, seed 0: RMSE {r['rmse_m'][-1]:.2f} m, NLL {r['nll_nats_m'][-1]:.2f} nats, 95 % coverage "
                     f"{r['coverage95'][-1]:.3f} at 5 s ({r['n_samples']} test samples)"]  # fmt: skip
