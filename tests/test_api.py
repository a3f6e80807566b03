"""The public Python API: `import granp` is lazy, the old `granp.api` warns, Predictor's recording and frame
checks, predict_frames (one read, the same numbers as predict_recording), the DataFrames, and the Python
examples of README.md and docs/python-api.md run on the tiny data."""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from granp.core.errors import GranpError

ROOT = Path(__file__).parents[1]
SHIPPED = ROOT / "checkpoints" / "granp_sim.ckpt"
COLUMNS = ["frame", "vehicle", "step", "future_frame", "x", "y", "cov_xx", "cov_xy", "cov_yy"]
PUBLIC = ["Predictor", "read_recording", "simulate", "SimulationConfig", "prepare", "PreparedData",
          "OnlineCalibration", "causal_recording", "load_checkpoint"]  # fmt: skip


@pytest.fixture(scope="module")
def predictor(tiny_prepared, one_thread):
    """The shipped checkpoint, whose protocol (the paper's) is the tiny data's, so the docs' examples run with
    it as written; nothing is trained here. One thread: these batches are small (on two cores, 15 times faster)."""
    import granp

    p = granp.Predictor.load(SHIPPED, device="cpu")
    granp.PreparedData(tiny_prepared, expect_protocol=p.protocol)  # refuses another protocol
    return p


@pytest.fixture(scope="module")
def recordings(tiny_prepared):
    """The tiny recordings folder: recordings 1 and 2, 20 s at 25 Hz each (frames 1-501)."""
    return tiny_prepared.parent / "highd"


def test_import_granp_is_lazy_and_every_public_name_resolves():
    script = (
        "import sys, granp\n"
        "assert 'torch' not in sys.modules and 'pandas' not in sys.modules, sorted(sys.modules)\n"
        "assert not [m for m in sys.modules if m.startswith('granp.')], [m for m in sys.modules if 'granp' in m]\n"
        "assert dir(granp) == sorted(granp.__all__)\n"
        "from granp import Predictor\n"
        "assert 'torch' in sys.modules and Predictor.__module__ == 'granp.serving.predictor'\n"
        f"for name in {PUBLIC!r}:\n"
        "    assert getattr(granp, name) is not None, name\n"
        "print(granp.__version__)\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    import granp

    assert done.stdout.strip() == granp.__version__
    assert granp.__all__ == ["__version__", *PUBLIC] and sorted(granp._PUBLIC) == sorted(PUBLIC)
    from granp.sim.recordings import DatasetConfig, simulate_dataset

    assert granp.simulate is simulate_dataset and granp.SimulationConfig is DatasetConfig
    with pytest.raises(AttributeError, match="no attribute 'Nothing'"):
        granp.Nothing  # noqa: B018


def test_old_granp_api_path_warns_and_still_works():
    import granp
    import granp.api

    with pytest.warns(DeprecationWarning, match=r"use `from granp import Predictor`"):
        from granp.api import Predictor
    assert Predictor is granp.Predictor
    with pytest.warns(DeprecationWarning, match=r"from granp import read_recording"):
        assert granp.api.read_recording is granp.read_recording
    with pytest.raises(AttributeError):
        granp.api.__version__  # noqa: B018


def test_a_folder_of_several_recordings_needs_recording_id(predictor, recordings, tmp_path):
    with pytest.raises(GranpError, match=r"highd: holds recordings 1, 2; give recording_id$"):
        predictor.predict_recording(recordings, frame=200)
    one = tmp_path / "one"
    one.mkdir()
    for path in recordings.glob("02_*"):
        shutil.copy(path, one / path.name)
    got = predictor.predict_recording(one, frame=200)
    want = predictor.predict_recording(recordings, frame=200, recording_id=2)
    assert sorted(got) == sorted(want) and len(got) == 40
    np.testing.assert_array_equal(got[1]["mean_xy"], want[1]["mean_xy"])


def test_causal_recording_predictions_read_no_position_after_the_frame(predictor, recordings):
    """granp.causal_recording: states from past positions only, so moving every position after the
    frame changes no prediction at it; the recording's own (smoothed) states give other predictions."""
    import granp
    from granp.io.highd import Recording

    rec, frame = granp.read_recording(recordings, 1), 300
    tracks = rec.tracks.copy()
    later = tracks["frame"] > frame
    tracks.loc[later, "x"] += 1.0
    tracks.loc[later, "y"] += 0.5
    moved = Recording(tracks, rec.tracks_meta, rec.recording_meta)
    got = predictor.predict_recording(granp.causal_recording(rec), frame)
    again = predictor.predict_recording(granp.causal_recording(moved), frame)
    recorded = predictor.predict_recording(rec, frame)
    assert sorted(got) == sorted(again) == sorted(recorded) and len(got) > 10
    for v in got:
        np.testing.assert_allclose(again[v]["mean_xy"], got[v]["mean_xy"], atol=1e-6)
        np.testing.assert_allclose(again[v]["cov_xy"], got[v]["cov_xy"], atol=1e-8)
    assert max(np.abs(got[v]["mean_xy"] - recorded[v]["mean_xy"]).max() for v in got) > 1e-3


def test_frames_outside_the_recording_or_its_histories_are_named(predictor, recordings):
    for frame in (99999, 0, 502):
        with pytest.raises(GranpError, match=rf"^frame {frame} is outside recording 1's frames 1-501$"):
            predictor.predict_recording(recordings, frame=frame, recording_id=1)
    with pytest.raises(GranpError, match=r"outside recording 2's frames 1-501"):
        predictor.predict_frames(recordings, [200, 600], recording_id=2)
    with pytest.raises(GranpError, match=r"not a frame number"):
        predictor.predict_recording(recordings, frame=200.5, recording_id=1)
    # Every tiny track starts at frame 1: a full 3 s history (15 steps of 5 frames) from frame 76.
    with pytest.raises(GranpError, match=r"frame 10: no vehicle with a full 3 s history \(the next frame where one has it: 76\)"):  # fmt: skip
        predictor.predict_recording(recordings, frame=10, recording_id=1)
    assert len(predictor.predict_recording(recordings, frame=76, recording_id=1)) == 40
    with pytest.raises(
        GranpError, match=r"frame 75: no listed vehicle with a full 3 s history \(the next frame where one has it: 76"
    ):
        predictor.predict_recording(recordings, frame=75, recording_id=1, vehicles=[3])


def test_predict_frames_reads_once_and_equals_predict_recording(predictor, recordings, monkeypatch):
    import granp.io.highd
    from granp.io.highd import read_recording
    from granp.serving.predictor import FramePrediction, Predictions, Predictor

    reads = []
    real = granp.io.highd._read_table
    monkeypatch.setattr(granp.io.highd, "_read_table", lambda path, schema: reads.append(path) or real(path, schema))
    fresh = Predictor(predictor.module)  # nothing read yet
    frames = [300, 100, 200]
    many = fresh.predict_frames(recordings, frames, recording_id=1)
    assert len(reads) == 3  # the three CSV files, once
    assert isinstance(many, Predictions) and list(many) == frames
    rec = read_recording(recordings, 1)
    reads.clear()
    for t in frames:
        one = predictor.predict_recording(rec, frame=t)
        assert isinstance(many[t], FramePrediction) and many[t].frame == t
        assert list(many[t]) == list(one) and len(one) == 40
        for v in one:
            assert np.allclose(many[t][v]["mean_xy"], one[v]["mean_xy"], atol=1e-6)
            assert np.allclose(many[t][v]["cov_xy"], one[v]["cov_xy"], atol=1e-9)
            np.testing.assert_array_equal(many[t][v]["frames"], t + 5 * np.arange(1, 26))
    assert reads == []
    # A folder is kept for the next call, until one of its files changes.
    fresh.predict_recording(recordings, frame=200, recording_id=1)
    assert reads == []
    meta = recordings / "01_tracksMeta.csv"
    stat = meta.stat()
    os.utime(meta, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000))
    fresh.predict_recording(recordings, frame=200, recording_id=1)
    assert len(reads) == 3
    # A frame without any full history is an empty prediction there, not an error for the others.
    mixed = fresh.predict_frames(rec, [10, 200], vehicles=[1, 2])
    assert len(mixed[10]) == 0 and sorted(mixed[200]) == [1, 2]
    assert list(fresh.predict_frames(rec, [200, 200.0], vehicles=[1])) == [200]
    assert len(mixed.to_dataframe()) == 2 * 25 and list(mixed[10].to_dataframe().columns) == COLUMNS


def test_to_dataframe_has_one_row_per_frame_vehicle_and_step(predictor, recordings):
    many = predictor.predict_frames(recordings, [150, 250, 450], recording_id=2)
    df = many.to_dataframe()
    assert list(df.columns) == COLUMNS
    assert len(df) == sum(len(p) * 25 for p in many.values()) == 3 * 40 * 25
    assert all(df[c].dtype == np.int64 for c in ("frame", "vehicle", "step", "future_frame"))
    for t, p in many.items():
        part = df[df["frame"] == t]
        assert part.equals(p.to_dataframe().set_axis(part.index))
        vehicles = np.array(list(p))
        mean = np.stack([p[v]["mean_xy"] for v in vehicles])
        cov = np.stack([p[v]["cov_xy"] for v in vehicles])
        np.testing.assert_array_equal(part["vehicle"].to_numpy(), np.repeat(vehicles, 25))
        np.testing.assert_array_equal(part["step"].to_numpy(), np.tile(np.arange(1, 26), len(vehicles)))
        np.testing.assert_array_equal(
            part["future_frame"].to_numpy(), np.concatenate([p[v]["frames"] for v in vehicles])
        )
        np.testing.assert_array_equal(part[["x", "y"]].to_numpy(), mean.reshape(-1, 2))
        np.testing.assert_array_equal(part["cov_xx"].to_numpy(), cov[..., 0, 0].reshape(-1))
        np.testing.assert_array_equal(part["cov_xy"].to_numpy(), cov[..., 0, 1].reshape(-1))
        np.testing.assert_array_equal(part["cov_yy"].to_numpy(), cov[..., 1, 1].reshape(-1))
        np.testing.assert_array_equal(cov[..., 0, 1], cov[..., 1, 0])
    assert (df["cov_xx"] > 0).all() and (df["cov_yy"] > 0).all()
    assert (df["cov_xx"] * df["cov_yy"] >= df["cov_xy"] ** 2).all()
    # Means in the recording's metres: the first step lies near where the vehicle's track is 0.2 s later.
    from granp.io.highd import read_recording

    tracks = read_recording(recordings, 2).tracks.set_index(["id", "frame"])
    first = df[df["step"] == 1].set_index(["vehicle", "future_frame"])
    truth = tracks.loc[first.index]
    centre = np.stack([truth["x"] + truth["width"] / 2, truth["y"] + truth["height"] / 2], -1)
    assert np.abs(first[["x", "y"]].to_numpy() - centre).max() < 1.0


# --- the documentation's Python examples, on the tiny data -------------------------------------------------

DOC_PAGES = ("README.md", "docs/python-api.md")
# The examples' frames are inside a 15-minute recording; the tiny one has frames 1-501 (full histories from 76).
DOC_FRAMES = {2000: 200, 2500: 300, 3000: 400}


def _python_blocks() -> list:
    blocks = []
    for page in DOC_PAGES:
        text = (ROOT / page).read_text()
        for m in re.finditer(r"^```python\n(.*?)^```", text, re.S | re.M):
            line = text[: m.start()].count("\n") + 1
            blocks.append(pytest.param(page, line, m.group(1), id=f"{page}:{line}"))
    return blocks


def _on_tiny_data(code: str, recordings: Path, prepared: Path) -> str:
    def tiny(n: str) -> str:
        assert int(n) in DOC_FRAMES, f"frame {n} of a doc example has no tiny-data counterpart in DOC_FRAMES"
        return str(DOC_FRAMES[int(n)])

    code = code.replace('"checkpoints/granp_sim.ckpt"', repr(str(SHIPPED)))
    code = code.replace('"data/sim"', repr(str(recordings))).replace('"data/prepared"', repr(str(prepared)))
    code = re.sub(r"\bframe=(\d+)", lambda m: f"frame={tiny(m.group(1))}", code)
    numbers = re.compile(r"\d+")
    in_list = lambda m: "frames=[" + numbers.sub(lambda n: tiny(n.group()), m.group(1)) + "]"  # noqa: E731
    return re.sub(r"\bframes=\[([^\]]*)\]", in_list, code)


def test_doc_substitutions():
    got = _on_tiny_data(
        'P.load("checkpoints/granp_sim.ckpt"); r("data/sim", 1); f(x, frame=2000); g(x, frames=[2000, 2500, 3000])',
        Path("/r"),
        Path("/p"),
    )
    assert got == f"P.load({str(SHIPPED)!r}); r('/r', 1); f(x, frame=200); g(x, frames=[200, 300, 400])"


@pytest.mark.parametrize(("page", "line", "code"), _python_blocks())
def test_doc_python_examples_run(page, line, code, tiny_prepared, predictor, capsys):
    assert "granp" in code
    code = _on_tiny_data(code, tiny_prepared.parent / "highd", tiny_prepared)
    assert "data/" not in code and "checkpoints/" not in code.replace(str(SHIPPED), ""), code
    exec(compile(code, f"{page}:{line}", "exec"), {"__name__": "__doc_example__"})


def test_the_doc_pages_have_python_examples():
    pages = [p.values[0] for p in _python_blocks()]
    assert pages.count("README.md") >= 1 and pages.count("docs/python-api.md") >= 3
