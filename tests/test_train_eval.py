import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from granp.cli import main
from granp.data.prepared import PreparedData
from granp.io.highd import read_recording
from granp.serving.predictor import Predictor
from granp.training.checkpoints import load_checkpoint


@pytest.fixture(scope="module")
def run(tiny_run):
    return tiny_run


def test_train_writes_config_checkpoints_and_logs(run):
    out = run["out"]
    saved = yaml.safe_load((out / "config.yaml").read_text())
    assert (
        saved["options"]["hidden"] == 16
        and saved["options"]["kl_weight"] == 1.0
        and saved["lr"] == 5e-4
        and saved["max_epochs"] == 1
        and saved["seed"] == 0
    )
    assert (out / "checkpoints" / "best.ckpt").exists() and (out / "checkpoints" / "last.ckpt").exists()
    rows = list(csv.DictReader((out / "logs" / "version_0" / "metrics.csv").open()))
    cols = set(rows[0])
    assert {
        "train_loss",
        "train_nll_nats",
        "train_kl_nats",
        "val_nll_nats_m",
        "val_rmse_m",
        "val_coverage95_5s",
    } <= cols


@pytest.mark.slow
def test_existing_run_needs_resume_and_resume_continues(run, capsys, tmp_path):
    out = run["out"]
    assert (
        main(
            [
                "train",
                "--data",
                str(run["data"]),
                "--out",
                str(out),
                "--config",
                str(run["cfg"]),
                "--max-epochs",
                "1",
                "--quiet",
            ]
        )
        == 2
    )
    assert "use --resume" in capsys.readouterr().err
    # Resume a copy to two epochs: the first epoch is kept, the second one added.
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    assert (
        main(
            [
                "train",
                "--data",
                str(run["data"]),
                "--out",
                str(copy),
                "--config",
                str(run["cfg"]),
                "--max-epochs",
                "2",
                "--resume",
                "--quiet",
            ]
        )
        == 0
    )
    assert torch.load(copy / "checkpoints" / "last.ckpt", weights_only=True)["epoch"] == 1  # 0-based: two epochs done
    rows = [r for v in ("version_0", "version_1") for r in csv.DictReader((copy / "logs" / v / "metrics.csv").open())]
    assert sorted(r["epoch"] for r in rows if r.get("val_nll_nats_m")) == ["0", "1"]


def test_evaluate_json(run, tmp_path, capsys):
    ckpt = run["out"] / "checkpoints" / "best.ckpt"
    out = tmp_path / "eval.json"
    assert (
        main(
            [
                "evaluate",
                "--model",
                "granp",
                "--ckpt",
                str(ckpt),
                "--data",
                str(run["data"]),
                "--split",
                "test",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "RMSE (m)" in text and "NLL (nats, m)" in text and "5 s" in text
    r = json.loads(out.read_text())
    assert r["model"] == "granp" and r["split"] == "test" and r["horizons_s"] == [1, 2, 3, 4, 5]
    assert r["context"] == "paper" and r["ablation"] is None
    for key in ("rmse_m", "nll_nats_m", "nll_nats_ft", "coverage95", "nll_zsamples_nats_m"):
        assert len(r[key]) == 5
    assert r["n_samples"] == len(PreparedData(run["data"]).split("test"))
    assert set(r["agent"]) >= {"rmse_m", "nll_nats_m", "nll_nats_ft", "coverage95"}
    assert set(r["by_maneuver"]) == {"lane_keep", "lane_change", "braking"}
    np.testing.assert_allclose(
        np.array(r["nll_nats_ft"]) - np.array(r["nll_nats_m"]), 2 * np.log(1 / 0.3048), atol=2e-4
    )
    assert all(0 <= c <= 1 for c in r["coverage95"])
    # Same seed, same numbers.
    out2 = tmp_path / "eval2.json"
    assert (
        main(["evaluate", "--model", "granp", "--ckpt", str(ckpt), "--data", str(run["data"]), "--json", str(out2)])
        == 0
    )
    r2 = json.loads(out2.read_text())
    assert r2["rmse_m"] == r["rmse_m"] and r2["nll_zsamples_nats_m"] == r["nll_zsamples_nats_m"]


def test_evaluate_cv(run, tmp_path):
    out = tmp_path / "cv.json"
    assert main(["evaluate", "--model", "cv", "--data", str(run["data"]), "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["model"] == "cv" and r["rmse_m"][0] < r["rmse_m"][-1]


def test_evaluate_errors(run, capsys):
    assert main(["evaluate", "--model", "granp", "--data", str(run["data"])]) == 2
    assert "--ckpt is required" in capsys.readouterr().err
    assert (
        main(["evaluate", "--model", "granp", "--ckpt", str(run["data"] / "summary.json"), "--data", str(run["data"])])
        == 2
    )
    assert "not a granp checkpoint" in capsys.readouterr().err


def test_no_validation_or_test_future_reaches_a_context_set(run):
    data = PreparedData(run["data"])
    context = load_checkpoint(run["out"] / "checkpoints" / "best.ckpt").model.eval_context
    ctx_agents = set(zip(context["recording"].tolist(), context["vehicle"].tolist()))
    agents = {}
    for name in ("train", "val", "test"):
        split = data.split(name)
        fr = data.frames
        agents[name] = set(zip(fr["recording"][split.s["row"]].tolist(), fr["vehicle"][split.s["row"]].tolist()))
    assert ctx_agents and ctx_agents <= agents["train"]
    assert not ctx_agents & (agents["val"] | agents["test"])
    # The stored context futures are exactly the training samples' futures.
    train = data.split("train")
    idx = context["index"].numpy()
    torch.testing.assert_close(context["fut"], train[idx]["fut"])
    # Training contexts: the training loader only ever serves the training split, and a batch's context
    # pairs never hold a target's own vehicle (so never its future). Scene context: tests/test_scene_context.py.
    from granp.data.datamodule import PreparedDataModule

    model = load_checkpoint(run["out"] / "checkpoints" / "best.ckpt").model
    dm = PreparedDataModule(run["data"], batch_size=64)
    dm.setup()
    dm.model = model
    loader = dm.train_dataloader()
    assert loader.dataset.name == "train"
    for batch in loader:
        context, target = model.split_training_batch(batch)
        ctx = set(zip(context["recording"].tolist(), context["vehicle"].tolist()))
        assert ctx <= agents["train"] and not ctx & set(zip(target["recording"].tolist(), target["vehicle"].tolist()))


def test_api_recording_matches_prepared_samples(run, tiny_prepared):
    p = Predictor.load(run["out"] / "checkpoints" / "best.ckpt")
    data = PreparedData(tiny_prepared)
    test = data.split("test")
    i = len(test) // 2
    s = test[i]
    rec_id, vid, frame = int(s["recording"]), int(s["vehicle"]), int(s["frame"])
    prepared = p.predict_prepared(tiny_prepared, "test", [i])
    rec = read_recording(tiny_prepared.parent / "highd", rec_id)
    out = p.predict_recording(rec, frame)
    assert vid in out
    got = out[vid]
    assert got["mean_xy"].shape == (25, 2) and got["cov_xy"].shape == (25, 2, 2)
    # Direction 2: x = lon, y = lat; positions absolute in the recording.
    row = rec.tracks[(rec.tracks["id"] == vid) & (rec.tracks["frame"] == frame)].iloc[0]
    x0, y0 = row["x"] + row["width"] / 2, row["y"] + row["height"] / 2
    np.testing.assert_allclose(got["mean_xy"][:, 0] - x0, prepared["mean"][0, :, 1].numpy(), atol=2e-3)
    np.testing.assert_allclose(got["mean_xy"][:, 1] - y0, prepared["mean"][0, :, 0].numpy(), atol=2e-3)
    np.testing.assert_allclose(got["cov_xy"][:, 0, 0], prepared["cov"][0, :, 1, 1].numpy(), rtol=1e-4)
    assert got["frames"][0] == frame + 5 and got["frames"][-1] == frame + 125


@pytest.mark.slow
def test_report_has_table_and_figure(run, tmp_path):
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(run["out"], copy)
    assert main(["evaluate", "--model", "cv", "--data", str(run["data"]), "--json", str(copy / "eval_cv.json")]) == 0
    ckpt = copy / "checkpoints" / "best.ckpt"
    assert (
        main(
            [
                "evaluate",
                "--model",
                "granp",
                "--ckpt",
                str(ckpt),
                "--data",
                str(run["data"]),
                "--json",
                str(copy / "eval_granp.json"),
            ]
        )
        == 0
    )
    assert main(["report", "--run", str(copy)]) == 0
    text = (copy / "report.md").read_text()
    assert "| Metric | Time | cv | granp |" in text and "| RMSE (m) | 1 s |" in text
    png = copy / "figures" / "cases.png"
    assert png.stat().st_size > 10_000 and (copy / "figures" / "cases.svg").exists()
    cv = json.loads((copy / "eval_cv.json").read_text())
    assert f"{cv['rmse_m'][0]:.2f}" in text
    # evaluate's default calibrates both Gaussian models online, and the report says so
    assert "Spread calibration: cv: online (granp.evaluation.online_calibration), granp: online" in text
    assert "## Evaluation (spreads: cv: online" in text  # the heading says which spread the table shows
    # A folder of evaluations alone (your own data, the shipped checkpoint): the figures come from the
    # checkpoint and data the trained model's evaluation records.
    alone = tmp_path / "evaluations"
    alone.mkdir()
    for name in ("eval_cv.json", "eval_granp.json"):
        shutil.copy(copy / name, alone / name)
    assert main(["report", "--run", str(alone)]) == 0
    text = (alone / "report.md").read_text()
    assert f"checkpoint: `{ckpt.resolve()}`" in text and f"Data: `{Path(run['data']).resolve()}`" in text
    assert (alone / "figures" / "cases.png").exists() and (alone / "report.html").exists()
    (alone / "eval_granp.json").unlink()
    assert main(["report", "--run", str(alone)]) == 2  # constant velocity records no checkpoint to draw with


def test_case_picking(tiny_prepared):
    from granp.core.protocol import LAT_KEEP
    from granp.plots.cases import ellipse_params, pick_case

    test = PreparedData(tiny_prepared).split("test")
    assert test.s["lat"][pick_case(test, "lane-change")] != LAT_KEEP
    assert test.s["lat"][pick_case(test, "straight")] == LAT_KEEP
    w, h, ang = ellipse_params(np.array([[4.0, 0.0], [0.0, 1.0]]), chi2=1.0)
    assert (w, h) == pytest.approx((4.0, 2.0)) and abs(ang) % 180 == pytest.approx(0.0, abs=1e-6)


def test_shipped_checkpoint_loads_and_predicts(tiny_prepared):
    from pathlib import Path

    ckpt = Path(__file__).parents[1] / "checkpoints" / "granp_sim.ckpt"
    assert ckpt.stat().st_size < 10e6
    p = Predictor.load(ckpt)
    out = p.predict_prepared(tiny_prepared, "test", indices=[0, 1])
    assert out["mean"].shape == (2, 25, 2) and out["cov"].shape == (2, 25, 2, 2)
    assert torch.isfinite(out["cov"]).all()
