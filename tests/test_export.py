"""`granp export`: the ONNX file onnxruntime runs gives PyTorch's prediction on real batches (GRANP with paper
context baked in, GRANP with scene context as inputs, a mixture baseline, a Gaussian one with its noise as an
input); bad paths are one line and write nothing."""

from pathlib import Path

import numpy as np
import onnxruntime
import pytest
import torch

from conftest import TINY_MODEL_OPTIONS
from granp.cli import main
from granp.core.distributions import GaussianMixture
from granp.data.prepared import PreparedData
from granp.serving.onnx_runtime import OnnxPredictor
from granp.serving.onnx_schema import MIXTURE_OUTPUTS, OUTPUTS, output_values
from granp.training.checkpoints import load_checkpoint
from granp.training.config import TrainConfig

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "granp_sim.ckpt"  # scene context
TOLERANCE = 1e-4

pytestmark = [pytest.mark.usefixtures("one_thread"), pytest.mark.slow]  # torch.export and onnxruntime per model


def _export(ckpt, out, capsys) -> str:
    assert main(["export", "--ckpt", str(ckpt), "--out", str(out)]) == 0
    return capsys.readouterr().out


def _onnx_vs_torch(ckpt, path, data, n=300) -> tuple[float, list[str]]:
    """Largest |onnxruntime - PyTorch| over mean, sigma and rho on the first test batch of `n` targets."""
    model = load_checkpoint(ckpt).model
    batch = next(iter(model.make_loader(model.prediction_set(PreparedData(data).split("test")), n, training=False)))
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    names = [i.name for i in session.get_inputs()]
    got = session.run(None, {k: batch[k].numpy() for k in names})
    with torch.no_grad():
        pred = model.predict(batch)
    want = output_values(pred)
    if isinstance(pred, GaussianMixture):  # its parameters: weights, then each component's mean, sigma, rho
        k = pred.weights.shape[1]
        assert got[0].shape == (len(batch["hist"]), k) and got[1].shape == (len(batch["hist"]), k, 25, 2)
        assert np.allclose(got[0].sum(1), 1, atol=1e-5)
    else:
        assert got[0].shape == (len(batch["hist"]), 25, 2)
    assert [o.name for o in session.get_outputs()] == list(MIXTURE_OUTPUTS if len(want) == 4 else OUTPUTS)
    return max(float(np.abs(g - w.numpy()).max()) for g, w in zip(got, want, strict=True)), names


def _record_calls(predictor, what) -> list:
    """Replace `predictor`'s session by one that also appends what(feed) of every call to the returned list."""
    calls, run = [], predictor.session.run
    predictor.session = type(
        "Recorder", (), {"run": lambda self, out, feed: calls.append(what(feed)) or run(out, feed)}
    )()
    return calls


def _grouped_vs_torch(ckpt, path, data, n=300) -> tuple[float, list[int]]:
    """OnnxPredictor on the first test batch of `n` targets: the largest |difference| from PyTorch and the
    neighbour slots of each onnxruntime call it made."""
    model = load_checkpoint(ckpt).model
    batch = next(iter(model.make_loader(model.prediction_set(PreparedData(data).split("test")), n, training=False)))
    predictor = OnnxPredictor(path)
    slots = _record_calls(predictor, lambda feed: feed["nbr_mask"].shape[1])
    got = predictor({k: v.numpy() for k, v in batch.items() if torch.is_tensor(v)})
    with torch.no_grad():
        pred = model.predict(batch)
    want = output_values(pred)
    assert list(got) == list(MIXTURE_OUTPUTS if isinstance(pred, GaussianMixture) else OUTPUTS)
    assert got["mean_m"].shape[0] == len(batch["hist"]) and got["mean_m"].shape[-2:] == (25, 2)
    assert max(slots) == int(batch["nbr_mask"].sum(1).max())  # the widest group holds the largest count
    return max(float(np.abs(got[k] - w.numpy()).max()) for k, w in zip(got, want, strict=True)), slots


def test_paper_context_is_baked_in(tiny_run, tmp_path, capsys):
    """The tiny run is GRANP's default mixture (three modes); the shipped checkpoint below is one Gaussian."""
    ckpt, out = tiny_run["out"] / "checkpoints" / "best.ckpt", tmp_path / "paper.onnx"
    printed = _export(ckpt, out, capsys)
    assert "max |difference|" in printed and str(out) in printed
    diff, names = _onnx_vs_torch(ckpt, out, tiny_run["data"])
    assert names == ["hist", "nbr_hist", "nbr_mask", "adj"]  # the context set is inside the file, not an input
    assert diff <= TOLERANCE
    diff, slots = _grouped_vs_torch(ckpt, out, tiny_run["data"])
    assert diff <= TOLERANCE and len(slots) == 4, slots
    import onnx

    meta = {p.key: p.value for p in onnx.load(out).metadata_props}
    assert (meta["model"], meta["context"]) == ("granp", "paper")


def test_scene_context_as_inputs(tiny_prepared, tmp_path, capsys):
    out = tmp_path / "scene.onnx"
    _export(SHIPPED, out, capsys)
    diff, names = _onnx_vs_torch(SHIPPED, out, tiny_prepared)
    assert {"ctx_hist", "ctx_fut", "ctx_fut_mask", "ctx_mask", "scene", "point"} <= set(names)
    assert diff <= TOLERANCE
    # The caller's grouping (by neighbour count as the eager GAT groups, or whole scenes), each cut to its own largest.
    diff, slots = _grouped_vs_torch(SHIPPED, out, tiny_prepared)
    assert diff <= TOLERANCE
    assert len(slots) in (4, OnnxPredictor.SCENE_GROUPS) and min(slots) < max(slots), slots
    # One dense scene with two threads: split in two calls run side by side, where each gets SIDE_BY_SIDE_MIN
    # targets (the tiny set's scenes hold 8: the rule at 4 per call).
    model = load_checkpoint(SHIPPED).model
    test = model.prediction_set(PreparedData(tiny_prepared).split("test"))
    batch = next(iter(model.make_loader(test, 300, training=False)))
    scene = int(torch.bincount(batch["scene"]).argmax())
    rows = batch["index"][batch["scene"] == scene].numpy()
    assert len(rows) >= 8
    for n, calls in ((8, 2), (7, 1)):
        one = test[rows[:n]]
        predictor = OnnxPredictor(out, threads=2)
        predictor.SIDE_BY_SIDE_MIN = 4
        made = _record_calls(predictor, lambda feed: len(feed["hist"]))
        got = predictor({k: one[k].numpy() for k in predictor.names})
        with torch.no_grad():
            want = output_values(model.predict(one))
        assert len(made) == calls and sum(made) == n, made
        assert max(float(np.abs(got[k] - w.numpy()).max()) for k, w in zip(got, want, strict=True)) <= TOLERANCE


# PiP stands for CS-LSTM's family here: it is a GridLSTM with CS-LSTM's encoder, social pooling and
# manoeuvre mixture, plus the ego's inputs (one export of the family keeps `make test` under 10 minutes).
@pytest.mark.parametrize("kind", ["pip"])
def test_a_mixture_model_exports_its_parameters(kind, tiny_prepared, tmp_path, capsys):
    from granp.training.train import train

    # With a held-out spread scale (training option spread_holdout): the file must carry it too.
    cfg = TrainConfig(model=kind, options=TINY_MODEL_OPTIONS[kind], max_steps=1, batch_size=32, spread_holdout=0.2)
    ckpt = train(tiny_prepared, tmp_path / "run", cfg, progress=False)
    assert (load_checkpoint(ckpt).model.spread_scale - 1).abs().min() > 100 * TOLERANCE
    out = tmp_path / f"{kind}.onnx"
    _export(ckpt, out, capsys)
    diff, names = _onnx_vs_torch(ckpt, out, tiny_prepared)
    assert diff <= TOLERANCE
    if kind == "pip":  # the ego's planned future is an input
        assert {"ego_fut", "ego_mask", "ego_cell", "ego_slot"} <= set(names)


# S-GAN stands for the baselines that predict one Gaussian per step (the Gaussian fitted to its generator's
# draws) and adds a noise input; one export of each kind of output keeps `make test` under 10 minutes.
def test_sgan_takes_its_noise_as_an_input(tiny_prepared, tmp_path, capsys):
    from granp.training.train import train

    cfg = TrainConfig(model="sgan", options=TINY_MODEL_OPTIONS["sgan"], max_steps=2, batch_size=32)
    ckpt = train(tiny_prepared, tmp_path / "run", cfg, progress=False)
    out = tmp_path / "sgan.onnx"
    _export(ckpt, out, capsys)
    model = load_checkpoint(ckpt).model
    batch = next(iter(model.make_loader(PreparedData(tiny_prepared).split("test"), 200, training=False)))
    session = onnxruntime.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["hist", "nbr_hist", "nbr_mask", "noise"]
    assert [o.name for o in session.get_outputs()] == list(OUTPUTS)  # one Gaussian per step, as every such model
    k, z = model.options.eval_samples, model.options.noise_dim
    feed = {k: batch[k].numpy() for k in ("hist", "nbr_hist", "nbr_mask")}
    # predict's own draws, as documented: the same noise gives PyTorch's fitted Gaussian
    feed["noise"] = torch.randn((k, len(batch["hist"]), z), generator=model.generator()).numpy()
    got = session.run(None, feed)
    with torch.no_grad():
        pred = model.predict(batch)
    assert max(float(np.abs(g - w.numpy()).max()) for g, w in zip(got, (pred.mean, pred.sigma, pred.rho))) <= TOLERANCE
    other = session.run(None, {**feed, "noise": -feed["noise"]})[0]
    assert np.abs(other - got[0]).max() > 1e-3  # the noise is used, not ignored


def test_bad_paths_are_one_line_and_write_nothing(tiny_run, tmp_path, capsys):
    ckpt = tiny_run["out"] / "checkpoints" / "best.ckpt"
    for argv, message in (
        (["--ckpt", str(tmp_path / "none.ckpt"), "--out", str(tmp_path / "m.onnx")], "checkpoint not found"),
        (["--ckpt", str(ckpt), "--out", str(tmp_path / "no" / "m.onnx")], "no such folder"),
        (["--ckpt", str(ckpt), "--out", str(tmp_path)], "is a folder"),
    ):
        assert main(["export", *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_the_export_check_allows_float32_rounding_that_grows_with_the_value():
    from granp.serving.export import ATOL, compare

    far, near = np.array([58.1], dtype=np.float32), np.array([1.0], dtype=np.float32)
    diff, excess = compare([far + 1.2e-4], [far])  # a mean 58 m ahead, 2e-6 of it apart: accepted
    assert diff == pytest.approx(1.2e-4, rel=0.05) and excess <= ATOL
    diff, excess = compare([near + 1.2e-4], [near])  # the same difference 1 m ahead: refused
    assert excess > ATOL
    with pytest.raises(ValueError):  # every output is compared, none silently dropped
        compare([far], [far, near])
