"""Hostile and broken inputs: checkpoints that carry code, damaged prepared folders, bad options."""

import json
import shutil
import subprocess
import sys

import pytest

from granp.cli import main


def _one_line_error(capsys, *parts) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for part in parts:
        assert part in lines[0], lines[0]
    return lines[0]


# -- checkpoints ------------------------------------------------------------------------------
class _MakesAFile:
    """Unpickling this creates a file: the stand-in for arbitrary code in a checkpoint."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (str(self.path), "w"))


def test_checkpoint_with_pickle_code_is_refused_and_its_code_does_not_run(tiny_run, tmp_path, capsys):
    import torch

    good = torch.load(tiny_run["out"] / "checkpoints" / "best.ckpt", weights_only=True)
    marker = tmp_path / "payload_ran"
    evil = tmp_path / "evil.ckpt"
    torch.save({**good, "extra": _MakesAFile(marker)}, evil)
    data = str(tiny_run["data"])
    commands = [
        ["evaluate", "--model", "granp", "--ckpt", str(evil), "--data", data],
        ["plot", "calibration", "--ckpt", str(evil), "--data", data, "--out", str(tmp_path / "fig")],
    ]
    for argv in commands:
        assert main(argv) == 2
        _one_line_error(capsys, str(evil), "refused")
    from granp.api import Predictor
    from granp.errors import GranpError

    with pytest.raises(GranpError, match="refused"):
        Predictor.load(evil)
    assert not marker.exists()
    assert not (tmp_path / "fig").exists()


def test_command_refuses_a_model_it_cannot_serve(tiny_run, tmp_path, capsys):
    import torch

    ckpt = torch.load(tiny_run["out"] / "checkpoints" / "best.ckpt", weights_only=True)
    ckpt["hyper_parameters"]["config"]["model"] = "slstm"  # a checkpoint that says it holds an S-LSTM
    other = tmp_path / "slstm.ckpt"
    torch.save(ckpt, other)
    data = str(tiny_run["data"])
    assert main(["plot", "attention", "--ckpt", str(other), "--data", data, "--out", str(tmp_path / "f")]) == 2
    _one_line_error(capsys, str(other), "slstm checkpoint", "attention")
    assert main(["evaluate", "--model", "granp", "--ckpt", str(other), "--data", data]) == 2
    _one_line_error(capsys, str(other), "a slstm checkpoint, not granp")


def test_shipped_and_fresh_checkpoints_load_weights_only(tiny_run):
    from pathlib import Path

    from granp.runs import load_checkpoint, read_checkpoint

    shipped = Path(__file__).parents[1] / "checkpoints" / "granp_sim.ckpt"
    for path in (shipped, tiny_run["out"] / "checkpoints" / "best.ckpt", tiny_run["out"] / "checkpoints" / "last.ckpt"):
        assert read_checkpoint(path)["hyper_parameters"]["config"]["model"] == "granp"
        assert load_checkpoint(path, "granp").model.eval_context["hist"].shape[1:] == (16, 4)


# -- prepared folders ---------------------------------------------------------------------------
def _truncate(path, keep=0.5):
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


@pytest.fixture(scope="module")
def other_prepared(tiny_prepared, tmp_path_factory):
    """Another prepared folder from the same recordings (recording 1 only): its summary belongs to another run."""
    from granp.datasets.prepare import prepare

    out = tmp_path_factory.mktemp("other") / "prep"
    prepare(tiny_prepared.parent / "highd", out, [1], log=lambda *_: None)
    return out


CORRUPTIONS = [
    ("missing frames.npz", lambda d, o: (d / "frames.npz").unlink(), "frames.npz: missing"),
    ("missing stats.json", lambda d, o: (d / "stats.json").unlink(), "stats.json: missing"),
    ("truncated test.npz", lambda d, o: _truncate(d / "test.npz"), "test.npz: 34016 bytes, summary.json records 68032"),
    ("truncated summary.json", lambda d, o: _truncate(d / "summary.json"), "summary.json: truncated or not JSON"),
    ("summary of another run", lambda d, o: shutil.copy(o / "summary.json", d / "summary.json"), "summary.json records"),
    ("stats of another run", lambda d, o: shutil.copy(o / "stats.json", d / "stats.json"), "stats.json: "),
    ("no summary (interrupted)", lambda d, o: (d / "summary.json").unlink(), "incomplete (an interrupted `granp prepare`?)"),
]


@pytest.mark.parametrize("name,damage,message", CORRUPTIONS, ids=[c[0] for c in CORRUPTIONS])
def test_each_corruption_of_a_prepared_folder_is_one_line_and_exit_2(tiny_prepared, other_prepared, tmp_path, capsys,
                                                                     name, damage, message):  # fmt: skip
    data = tmp_path / "prep"
    shutil.copytree(tiny_prepared, data)
    if "test.npz" in message:  # the sizes in the message are those of the fixture's file
        size = (data / "test.npz").stat().st_size
        message = f"test.npz: {size // 2} bytes, summary.json records {size}"
    damage(data, other_prepared)
    assert main(["evaluate", "--model", "cv", "--data", str(data)]) == 2
    _one_line_error(capsys, message)


def test_same_size_damage_is_found_by_verify(tiny_prepared, tmp_path, capsys):
    data = tmp_path / "prep"
    shutil.copytree(tiny_prepared, data)
    assert main(["verify", str(data)]) == 0
    assert "5 files match summary.json" in capsys.readouterr().out
    raw = bytearray((data / "val.npz").read_bytes())
    raw[-200] ^= 0xFF  # inside the stored arrays; the size stays the same
    (data / "val.npz").write_bytes(bytes(raw))
    assert main(["verify", str(data)]) == 2
    _one_line_error(capsys, "val.npz: SHA-256 differs from summary.json")


def test_samples_pointing_outside_the_frames_are_refused(tiny_prepared, other_prepared, tmp_path, capsys):
    """A split of another run beside these frames, with a summary edited to match its size: the structure check."""
    data = tmp_path / "prep"
    shutil.copytree(tiny_prepared, data)
    summary = json.loads((data / "summary.json").read_text())
    other = json.loads((other_prepared / "summary.json").read_text())
    shutil.copy(other_prepared / "frames.npz", data / "frames.npz")
    summary["files"]["frames.npz"] = other["files"]["frames.npz"]
    (data / "summary.json").write_text(json.dumps(summary))
    assert main(["evaluate", "--model", "cv", "--data", str(data)]) == 2
    _one_line_error(capsys, "test.npz: ", "frames.npz (from another run?)")


def test_interrupted_prepare_leaves_no_summary(tiny_prepared, tmp_path, monkeypatch):
    from granp.datasets import prepare as prep_mod
    from granp.datasets.prepared import PreparedData
    from granp.errors import GranpError

    data = tmp_path / "prep"
    shutil.copytree(tiny_prepared, data)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(prep_mod, "training_stats", interrupted)
    with pytest.raises(KeyboardInterrupt):
        prep_mod.prepare(tiny_prepared.parent / "highd", data, [1], log=lambda *_: None)
    with pytest.raises(GranpError, match="incomplete"):
        PreparedData(data)


# -- non-finite input ---------------------------------------------------------------------------
@pytest.mark.parametrize("value", ["inf", "nan"])
def test_prepare_refuses_non_finite_tracks_and_leaves_nothing(tiny_prepared, tmp_path, value):
    highd = tmp_path / "highd"
    highd.mkdir()
    for f in (tiny_prepared.parent / "highd").glob("01_*"):
        shutil.copy(f, highd / f.name)
    tracks = highd / "01_tracks.csv"
    lines = tracks.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[10].split(",")
    cells[header.index("xVelocity")] = value
    lines[10] = ",".join(cells)
    tracks.write_text("\n".join(lines) + "\n")
    out = tmp_path / "prep"
    proc = subprocess.run([sys.executable, "-m", "granp.cli", "prepare", "--highd", str(highd), "--out", str(out)],
                          capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"01_tracks.csv: line 11, column 'xVelocity': non-finite value '{value}'" in lines[0]
    assert not out.exists()
