"""Hostile and broken inputs: checkpoints that carry code, damaged prepared folders, bad options."""

import json
import shutil
import subprocess
import sys

import pytest

from conftest import one_line_error
from granp.cli import main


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
        one_line_error(capsys, str(evil), "refused")
    from granp.core.errors import GranpError
    from granp.serving.predictor import Predictor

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
    one_line_error(capsys, str(other), "slstm checkpoint", "attention")
    assert main(["evaluate", "--model", "granp", "--ckpt", str(other), "--data", data]) == 2
    one_line_error(capsys, str(other), "a slstm checkpoint, not granp")


def test_shipped_and_fresh_checkpoints_load_weights_only(tiny_run):
    from pathlib import Path

    from granp.training.checkpoints import load_checkpoint, read_checkpoint

    shipped = Path(__file__).parents[1] / "checkpoints" / "granp_sim.ckpt"
    for path in (shipped, tiny_run["out"] / "checkpoints" / "best.ckpt", tiny_run["out"] / "checkpoints" / "last.ckpt"):
        assert read_checkpoint(path)["hyper_parameters"]["config"]["model"] == "granp"
        model = load_checkpoint(path, "granp").model
        # Paper context stores its context set; scene context (the shipped one) builds it per scene.
        assert model.options.context == "scene" or model.eval_context["hist"].shape[1:] == (16, 4)


# -- prepared folders ---------------------------------------------------------------------------
def _truncate(path, keep=0.5):
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


@pytest.fixture(scope="module")
def other_prepared(tiny_prepared, tmp_path_factory):
    """Another prepared folder from the same recordings (recording 1 only): its summary belongs to another run."""
    from granp.data.preparation import prepare

    out = tmp_path_factory.mktemp("other") / "prep"
    prepare(tiny_prepared.parent / "highd", out, [1], log=lambda *_: None)
    return out


CORRUPTIONS = [
    ("missing frames.npz", lambda d, o: (d / "frames.npz").unlink(), "frames.npz: missing"),
    ("missing stats.json", lambda d, o: (d / "stats.json").unlink(), "stats.json: missing"),
    ("truncated test.npz", lambda d, o: _truncate(d / "test.npz"), "test.npz: 34016 bytes, summary.json records 68032"),
    ("truncated summary.json", lambda d, o: _truncate(d / "summary.json"), "summary.json: truncated or not JSON"),
    (
        "summary of another run",
        lambda d, o: shutil.copy(o / "summary.json", d / "summary.json"),
        "summary.json records",
    ),
    ("stats of another run", lambda d, o: shutil.copy(o / "stats.json", d / "stats.json"), "stats.json: "),
    (
        "no summary (interrupted)",
        lambda d, o: (d / "summary.json").unlink(),
        "incomplete (an interrupted `granp prepare`?)",
    ),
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
    one_line_error(capsys, message)


def test_same_size_damage_is_found_by_verify(tiny_prepared, tmp_path, capsys):
    data = tmp_path / "prep"
    shutil.copytree(tiny_prepared, data)
    assert main(["verify", "--data", str(data)]) == 0
    assert "5 files match summary.json" in capsys.readouterr().out
    raw = bytearray((data / "val.npz").read_bytes())
    raw[-200] ^= 0xFF  # inside the stored arrays; the size stays the same
    (data / "val.npz").write_bytes(bytes(raw))
    assert main(["verify", "--data", str(data)]) == 2
    one_line_error(capsys, "val.npz: SHA-256 differs from summary.json")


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
    one_line_error(capsys, "test.npz: ", "frames.npz (from another run?)")


def test_interrupted_prepare_leaves_no_summary(tiny_prepared, tmp_path, monkeypatch):
    from granp.core.errors import GranpError
    from granp.data import preparation as prep_mod
    from granp.data.prepared import PreparedData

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
    proc = subprocess.run([sys.executable, "-m", "granp.cli", "prepare", "--recordings", str(highd), "--out", str(out)],
                          capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"01_tracks.csv: line 11, column 'xVelocity': non-finite value '{value}'" in lines[0]
    assert not out.exists()


# -- options ------------------------------------------------------------------------------------
BAD_OPTIONS = [
    (["--max-minutes", "nan"], None, "argument --max-minutes: must be a positive number, got nan"),
    (["--seed", "-1"], None, "argument --seed: must be in 0 .. 2^32 - 1, got -1"),
    ([], "lr: fast\n", "option 'lr': expected finite number, got 'fast'"),
    ([], "max_minutes: .nan\n", "option 'max_minutes': expected finite number or null, got nan"),
    ([], "seed: -1\n", "option 'seed': must be in 0 .. 2^32 - 1, got -1"),
    ([], "options: {heads: 3}\n", "model 'granp': option 'heads': must be a divisor of hidden (64), got 3"),
    ([], "options: {hidden: 0}\n", "model 'granp': option 'hidden': must be at least 1, got 0"),
    ([], "options: {decoding: maybe}\n", "model 'granp': option decoding: 'maybe' is not one of"),
    ([], "options: {cv_prior: maybe}\n", "model 'granp': option 'cv_prior': expected bool, got 'maybe'"),
    ([], "lr: [1\n", "not valid YAML"),
]


@pytest.mark.parametrize("argv,config,message", BAD_OPTIONS, ids=[m.split(":")[0] for *_, m in BAD_OPTIONS])
def test_bad_options_exit_2_on_one_line_and_leave_the_run_folder_as_it_was(tiny_prepared, tmp_path, capsys,
                                                                           argv, config, message):  # fmt: skip
    out = tmp_path / "run"
    extra = []
    if config is not None:
        (tmp_path / "c.yaml").write_text(config)
        extra = ["--config", str(tmp_path / "c.yaml")]
    cmd = ["train", "--data", str(tiny_prepared), "--out", str(out), "--max-epochs", "1", "--quiet", *extra, *argv]
    with pytest.raises(SystemExit) if config is None else _no_raise():
        assert main(cmd) == 2
    one_line_error(capsys, message)
    assert not out.exists()


class _no_raise:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


@pytest.mark.slow
def test_a_failed_start_does_not_stick(tiny_run, tmp_path, capsys):
    """A folder where a start failed (here: one holding only another file) takes a good start afterwards."""
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    bad = tmp_path / "bad.yaml"
    bad.write_text("options: {heads: 3}\n")
    argv = ["train", "--data", str(tiny_run["data"]), "--out", str(out), "--max-steps", "2", "--quiet"]
    assert main(argv + ["--config", str(bad)]) == 2
    one_line_error(capsys, "option 'heads': must be a divisor of hidden (64), got 3")
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    assert main(argv + ["--resume", "--config", str(tiny_run["cfg"])]) == 2
    one_line_error(capsys, "no checkpoint to resume from; start the run without --resume")
    assert main(argv + ["--config", str(tiny_run["cfg"])]) == 0


def test_resume_and_reuse_refuse_other_data(tiny_run, other_prepared, tmp_path, capsys):
    copy = tmp_path / "run"
    shutil.copytree(tiny_run["out"], copy)
    argv = ["train", "--out", str(copy), "--config", str(tiny_run["cfg"]), "--max-epochs", "2", "--resume", "--quiet"]
    assert main(argv + ["--data", str(other_prepared)]) == 2
    one_line_error(capsys, "was trained on other data")
    from granp.core.errors import GranpError
    from granp.data.prepared import PreparedData
    from granp.training.config import TrainConfig
    from granp.training.run_folder import finished_checkpoint

    cfg = TrainConfig.load(tiny_run["cfg"], max_epochs=1)
    assert finished_checkpoint(copy, cfg, PreparedData(tiny_run["data"]).sha256) == copy / "checkpoints" / "best.ckpt"
    with pytest.raises(GranpError, match="trained on other data"):
        finished_checkpoint(copy, cfg, PreparedData(other_prepared).sha256)
    with pytest.raises(GranpError, match=r"other options \(max_epochs\)"):
        finished_checkpoint(
            copy, TrainConfig.load(tiny_run["cfg"], max_epochs=3), PreparedData(tiny_run["data"]).sha256
        )


def test_report_without_its_benchmark_json_is_one_line(tiny_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(tiny_run["out"], run)
    assert (
        main(["evaluate", "--model", "cv", "--data", str(tiny_run["data"]), "--json", str(run / "eval_cv.json")]) == 0
    )
    capsys.readouterr()
    assert main(["report", "--run", str(run), "--benchmark", str(tmp_path / "nothing")]) == 2
    one_line_error(capsys, "benchmark.json: not found")
    assert not (run / "figures").exists() and not (run / "report.md").exists()


# -- exact resume -------------------------------------------------------------------------------
def _state(path):
    import torch

    return torch.load(path, weights_only=True)["state_dict"]


def _assert_same_weights(a, b):
    import torch

    sa, sb = _state(a), _state(b)
    assert sa.keys() == sb.keys()
    for k, v in sa.items():
        if torch.is_tensor(v):
            assert torch.equal(v, sb[k]), k


# Bit-identical floats need the same thread count in every run compared, so each runs as
# a subprocess with one thread.
def _env():
    import os

    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _train_cmd(tiny_run, out, epochs, *extra):
    return [sys.executable, "-m", "granp.cli", "train", "--data", str(tiny_run["data"]), "--out", str(out),
            "--config", str(tiny_run["cfg"]), "--max-epochs", str(epochs), "--quiet", *extra]  # fmt: skip


def _run(cmd):
    proc = subprocess.run(cmd, capture_output=True, text=True, env=_env())
    assert proc.returncode == 0, proc.stderr
    return proc


def _start_and_wait_for_a_checkpoint(cmd, out):
    import time

    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
    deadline = time.monotonic() + 300
    while not (out / "checkpoints" / "last.ckpt").exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.02)
    return proc


@pytest.fixture(scope="module")
def two_epochs(tiny_run, tmp_path_factory):
    """The uninterrupted reference: two epochs straight."""
    out = tmp_path_factory.mktemp("straight") / "run"
    _run(_train_cmd(tiny_run, out, 2))
    return out


def _step(path) -> int:
    import torch

    return torch.load(path, weights_only=True)["global_step"]


@pytest.mark.slow
def test_kill_9_then_resume_and_extend_gives_the_uninterrupted_weights(tiny_run, two_epochs, tmp_path):
    out = tmp_path / "run"
    proc = _start_and_wait_for_a_checkpoint(_train_cmd(tiny_run, out, 1, "--checkpoint-every", "7"), out)
    proc.kill()  # SIGKILL: no handler, no cleanup
    proc.wait()
    per_epoch = _step(two_epochs / "checkpoints" / "last.ckpt") // 2
    assert 0 < _step(out / "checkpoints" / "last.ckpt") < per_epoch  # stopped mid-epoch
    _run(_train_cmd(tiny_run, out, 1, "--resume"))  # finishes the first epoch
    assert _step(out / "checkpoints" / "last.ckpt") == per_epoch
    _run(_train_cmd(tiny_run, out, 2, "--resume"))  # 1 epoch + --resume to 2 epochs
    _assert_same_weights(out / "checkpoints" / "last.ckpt", two_epochs / "checkpoints" / "last.ckpt")
    _assert_same_weights(out / "checkpoints" / "best.ckpt", two_epochs / "checkpoints" / "best.ckpt")


@pytest.mark.slow
def test_ctrl_c_exits_130_and_resume_continues_exactly(tiny_run, two_epochs, tmp_path):
    import signal

    out = tmp_path / "run"
    proc = _start_and_wait_for_a_checkpoint(_train_cmd(tiny_run, out, 2, "--checkpoint-every", "3"), out)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "granp train: interrupted; rerun with --resume"
    assert "Traceback" not in err
    assert json.loads((out / "run.json").read_text())["finished"] is False
    _run(_train_cmd(tiny_run, out, 2, "--resume"))
    assert json.loads((out / "run.json").read_text())["finished"] is True
    _assert_same_weights(out / "checkpoints" / "last.ckpt", two_epochs / "checkpoints" / "last.ckpt")


@pytest.mark.slow
def test_keyboard_interrupt_that_lightning_catches_is_exit_130(tiny_run, tmp_path, monkeypatch, capsys):
    """A KeyboardInterrupt raised inside the loop (a second Ctrl-C): Lightning turns it into exit(1); we say 130."""
    import signal

    from granp.training.callbacks import StepSeeds

    def interrupt(self, trainer, *args):
        if trainer.global_step == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(StepSeeds, "on_train_batch_start", interrupt)
    out = tmp_path / "run"
    argv = ["train", "--data", str(tiny_run["data"]), "--out", str(out), "--config", str(tiny_run["cfg"]),
            "--max-steps", "4", "--checkpoint-every", "1", "--quiet"]  # fmt: skip
    assert main(argv) == 130
    assert capsys.readouterr().err.strip().splitlines()[-1] == "granp train: interrupted; rerun with --resume"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert _step(out / "checkpoints" / "last.ckpt") == 2
