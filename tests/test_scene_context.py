"""Scene context: the window builder's known answers, leakage rules in every mode and split, ablations."""

import json

import numpy as np
import pytest
import torch

from granp.cli import main
from granp.core.protocol import Protocol
from granp.data.prepared import PreparedData
from granp.data.scenes import SceneBatches, SceneIndex, SceneOptions, split_vehicle_rows
from granp.models.granp_options import GranpOptions
from granp.models.registry import build_model


def _frames(tracks):
    """5 Hz frames from [(vehicle, direction, k0, k1, speed m/step, lat)], lon = speed * k."""
    cols = {
        n: []
        for n in (
            "vehicle",
            "k",
            "lon",
            "lat",
            "speed",
            "acc",
            "lane",
            "direction",
            "first_row",
            "last_row",
            "recording",
        )
    }
    row = 0
    for vid, direction, k0, k1, step, lat in tracks:
        k = np.arange(k0, k1 + 1)
        n = len(k)
        cols["vehicle"].append(np.full(n, vid))
        cols["k"].append(k)
        cols["lon"].append(step * k.astype(np.float32))
        cols["lat"].append(np.full(n, lat, np.float32))
        cols["speed"].append(np.full(n, step * 5.0, np.float32))
        cols["acc"].append(np.zeros(n, np.float32))
        cols["lane"].append(np.full(n, 2))
        cols["direction"].append(np.full(n, direction))
        cols["first_row"].append(np.full(n, row))
        cols["last_row"].append(np.full(n, row + n - 1))
        cols["recording"].append(np.ones(n, np.int16))
        row += n
    out = {k: np.concatenate(v) for k, v in cols.items()}
    for k in ("vehicle", "k", "first_row", "last_row"):
        out[k] = out[k].astype(np.int32)
    out["direction"] = out["direction"].astype(np.int8)
    return out


def test_scene_windows_known_answers():
    # A: direction 2, k 0..100, 2 m per step; B: direction 2, leaves at k 55, 1 m per step, 3.5 m to the right;
    # C: direction 1 (another scene); D: direction 2, enters at k 40 (no 3 s history before k 55).
    fr = _frames(
        [(1, 2, 0, 100, 2.0, 0.0), (2, 2, 0, 55, 1.0, 3.5), (3, 1, 0, 100, 2.0, 0.0), (4, 2, 40, 100, 2.0, 0.0)]
    )
    proto = Protocol()
    index = SceneIndex(fr, proto, SceneOptions(window_s=10.0, ref_every_s=2.0))
    w = index.windows(np.array([[1, 2, 60]]))
    # Reference steps 50, 40, 30, 20 (10 and 0 have no 3 s history); D has one from 55 on: none of them.
    rows = w["ctx_row"][0][w["ctx_mask"][0]].numpy()
    got = sorted(zip(fr["vehicle"][rows].tolist(), fr["k"][rows].tolist()))
    assert got == [(1, 20), (1, 30), (1, 40), (1, 50), (2, 20), (2, 30), (2, 40), (2, 50)]
    i = int(np.flatnonzero((fr["vehicle"][rows] == 1) & (fr["k"][rows] == 50))[0])
    hist, fut, seen = w["ctx_hist"][0, i], w["ctx_fut"][0, i], w["ctx_fut_mask"][0, i]
    torch.testing.assert_close(hist[:, 1], 2.0 * torch.arange(-15, 1, dtype=torch.float32))  # own frame: 0 at k 50
    assert seen.tolist() == [True] * 10 + [False] * 15  # steps 51..60 observed by t = 60, none later
    torch.testing.assert_close(fut[:10, 1], 2.0 * torch.arange(1, 11, dtype=torch.float32))
    assert (fut[10:] == 0).all()
    torch.testing.assert_close(w["ctx_point"][0, i], torch.tensor([100.0, 0.0, 50.0]))
    # B at k 50 leaves at 55: only 5 steps observed; at k 20 its whole future (21..45) was observed by 60.
    j = int(np.flatnonzero((fr["vehicle"][rows] == 2) & (fr["k"][rows] == 50))[0])
    assert w["ctx_fut_mask"][0, j].sum() == 5 and w["ctx_point"][0, j, 1] == 3.5
    j = int(np.flatnonzero((fr["vehicle"][rows] == 2) & (fr["k"][rows] == 20))[0])
    assert w["ctx_fut_mask"][0, j].all()
    # The allowed rows (training vehicles) and the cap on windows per scene.
    w = SceneIndex(fr, proto, SceneOptions(10.0, 2.0), allowed=fr["vehicle"] != 2).windows(np.array([[1, 2, 60]]))
    assert set(w["ctx_vehicle"][0][w["ctx_mask"][0]].tolist()) == {1}
    w = SceneIndex(fr, proto, SceneOptions(10.0, 2.0, max_pairs=3)).windows(
        np.array([[1, 2, 60], [1, 1, 60], [1, 2, 12]])
    )
    assert w["ctx_mask"].sum(1).tolist() == [3, 3, 0]  # thinned to 3 (direction 1 has 4); too early: none
    # Windows in order of reference step (50, 40, ...), then vehicle; evenly spaced ranks 0, 2, 5 of 8 kept.
    kept = w["ctx_row"][0, :3].numpy()
    assert list(zip(fr["vehicle"][kept].tolist(), fr["k"][kept].tolist())) == [(1, 50), (1, 40), (2, 30)]


def _check_causal(ds, batch, train_only: np.ndarray | None):
    """Every stored context state is observed by its scene's t, comes from allowed vehicles, and matches the frames."""
    fr = ds.frames
    t = batch["scene_key"][:, 2].numpy()
    valid = batch["ctx_mask"].numpy()
    rows = batch["ctx_row"].numpy()
    assert (rows[valid] >= 0).all() and (rows[~valid] == -1).all()
    k = fr["k"][np.where(valid, rows, 0)]
    assert (k[valid] < np.broadcast_to(t[:, None], k.shape)[valid]).all()
    seen = batch["ctx_fut_mask"].numpy()
    steps = k[..., None] + np.arange(1, 26)
    assert (steps[seen] <= np.broadcast_to(t[:, None, None], steps.shape)[seen]).all()
    assert (batch["ctx_fut"].numpy()[~seen] == 0).all()
    # Observed futures are the frames' own states (no value from later rows slipped in).
    s, m = np.nonzero(valid)
    r = rows[s, m]
    j = np.arange(1, 26)
    lon = np.where(
        seen[s, m], fr["lon"][np.minimum(r[:, None] + j, fr["last_row"][r][:, None])] - fr["lon"][r][:, None], 0
    )
    np.testing.assert_allclose(batch["ctx_fut"].numpy()[s, m, :, 1], lon, atol=1e-4)
    if train_only is not None:
        assert train_only[r].all()
    # A target's own earlier windows are observed only up to t as well, so its own future never enters.


def _tiny_model(data, **kw):
    model = build_model(
        "granp", GranpOptions(hidden=16, heads=2, eval_context_size=20, z_samples=2, **kw), data.stats, data.protocol
    )
    model.setup_training(data.split("train"), seed=0)
    return model


def test_scene_context_leakage_every_split(tiny_prepared):
    data = PreparedData(tiny_prepared)
    model = _tiny_model(data, context="scene")
    train_rows = split_vehicle_rows(data.split("train"))
    for name in ("train", "val", "test"):
        split = data.split(name)
        loader = model.make_loader(split, 64, training=name == "train", seed=0)
        n = 0
        for batch in loader:
            _check_causal(split, batch, train_rows if name == "train" else None)
            n += len(batch["hist"])
        assert n == len(split)  # every target served once per epoch
    # Evaluation takes windows of any vehicle: the test split's scenes see non-training vehicles too.
    batch = next(iter(model.make_loader(data.split("test"), 4096, training=False)))
    rows = batch["ctx_row"][batch["ctx_mask"]].numpy()
    assert (~train_rows[rows]).any()


def test_similar_context_nearest_allowed_training_pairs(tiny_prepared):
    data = PreparedData(tiny_prepared)
    model = _tiny_model(data, context="similar", similar_k=8, similar_bank=200)
    train, source = data.split("train"), model.context_source
    bank = source.bank
    train_vehicles = set(
        zip(train.frames["recording"][train.s["row"]].tolist(), train.frames["vehicle"][train.s["row"]].tolist())
    )
    assert set(zip(bank["recording"].tolist(), bank["vehicle"].tolist())) <= train_vehicles
    for name in ("train", "test"):
        split = data.split(name)
        batch = next(iter(model.make_loader(split, 64, training=name == "train", seed=0)))
        t = torch.from_numpy(split.frames["k"][split.s["row"][batch["index"].numpy()]].astype(np.int64))
        pos, valid = batch["ctx_bank"], batch["ctx_mask"]
        assert valid.sum() > 0 and ((pos >= 0) == valid).all()
        p = pos.clamp_min(0)
        same_rec = bank["recording"][p] == batch["recording"][:, None]
        # Never the target's own vehicle; from its own recording only pairs whose future ended by t.
        assert not (valid & same_rec & (bank["vehicle"][p] == batch["vehicle"][:, None])).any()
        assert not (valid & same_rec & (bank["k"][p] + 25 > t[:, None])).any()
        torch.testing.assert_close(batch["ctx_fut"][valid], bank["fut"][p][valid])
        # The k nearest of the allowed pairs (brute force for one target).
        i = 5
        f, mean, scale = source.index()
        d = (((source.features(batch["hist"][i : i + 1]) - mean) / scale - f) ** 2).sum(-1)
        allowed = ~(
            (bank["recording"] == batch["recording"][i])
            & ((bank["vehicle"] == batch["vehicle"][i]) | (bank["k"] + 25 > t[i]))
        )
        want = torch.argsort(torch.where(allowed, d, torch.inf))[: int(valid[i].sum())]
        assert set(pos[i][valid[i]].tolist()) == set(want.tolist())
    # The bank travels in the checkpoint's extra state.
    again = build_model("granp", model.options, data.stats, data.protocol)
    again.load_state_dict(model.state_dict())
    torch.testing.assert_close(again.context_source.bank["hist"], bank["hist"])


def test_paper_context_training_drops_targets_own_vehicles(tiny_prepared):
    data = PreparedData(tiny_prepared)
    model = _tiny_model(data, context="paper", context_size=16)
    train = data.split("train")
    # Consecutive samples of the same vehicles: context and targets share vehicles.
    batch = train[np.arange(64)]
    context, target = model.split_training_batch(batch)
    ctx = set(zip(context["recording"].tolist(), context["vehicle"].tolist()))
    tgt = set(zip(target["recording"].tolist(), target["vehicle"].tolist()))
    assert len(target["hist"]) == 48 and not ctx & tgt
    assert len(context["hist"]) < 16


def test_scene_batches_group_scenes():
    keys = np.array([[1, 2, 5]] * 5 + [[1, 2, 6]] * 3 + [[1, 1, 5]] * 2)
    ev = list(SceneBatches(keys, batch_size=6))
    # Whole scenes in (recording, direction, k) order, packed while they fit in a batch.
    assert [sorted(b.tolist()) for b in ev] == [[8, 9], [0, 1, 2, 3, 4], [5, 6, 7]]
    tr = list(SceneBatches(keys, batch_size=4, per_scene=2, seed=0))
    assert sorted(np.concatenate(tr).tolist()) == list(range(10))
    assert all(len(b) <= 4 for b in tr)


def _train_steps(model, data, steps=40):
    torch.manual_seed(0)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    loader = model.make_loader(data.split("train"), 48, training=True, seed=0)
    done = 0
    while done < steps:
        for batch in loader:
            loss = model.training_loss(batch, 0)["loss"]
            opt.zero_grad()
            loss.backward()
            opt.step()
            done += 1
            if done == steps:
                break
    model.eval()


@pytest.mark.slow
@pytest.mark.parametrize("context", ["scene", "similar", "paper"])
def test_each_ablation_changes_a_trained_toy_model(tiny_prepared, one_thread, context):
    data = PreparedData(tiny_prepared)
    model = _tiny_model(data, context=context)
    _train_steps(model, data)
    test, train = data.split("test"), data.split("train")

    def predicted():
        batch = next(iter(model.make_loader(test, 256, training=False)))
        g = model.predict(batch)
        return batch["index"], g.mean, g.cov.diagonal(dim1=-2, dim2=-1).sqrt()  # the (mixture's) sigmas

    idx0, mean0, sigma0 = predicted()
    for kind in ("deterministic", "latent", "context"):
        model.set_ablation(kind, test, train, batch_size=256)
        idx, mean, sigma = predicted()
        if kind == "context":
            torch.testing.assert_close(idx, idx0)
        change = max((mean - mean0).abs().max().item(), (sigma / sigma0 - 1).abs().max().item())
        # Far above float noise (1e-7); paper context's r* and z barely depend on which random training
        # pairs they see (the finding), so there any change will do.
        assert change > (1e-4 if context != "paper" else 0.0), kind
        model.set_ablation(None, test, train)
        _, mean, _ = predicted()
        torch.testing.assert_close(mean, mean0)  # undone


@pytest.mark.slow
def test_scene_model_through_the_commands(tiny_prepared, tmp_path):
    import yaml

    cfg = tmp_path / "scene.yaml"
    cfg.write_text(
        yaml.safe_dump({"batch_size": 48, "options": {"hidden": 16, "heads": 2, "z_samples": 2, "context": "scene"}})
    )
    out = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "--data",
                str(tiny_prepared),
                "--out",
                str(out),
                "--config",
                str(cfg),
                "--max-epochs",
                "1",
                "--quiet",
            ]
        )
        == 0
    )
    ckpt = out / "checkpoints" / "best.ckpt"
    assert main(["evaluate", "--model", "granp", "--ckpt", str(ckpt), "--data", str(tiny_prepared), "--ablate", "latent",
                 "--json", str(tmp_path / "e.json")]) == 0  # fmt: skip
    r = json.loads((tmp_path / "e.json").read_text())
    assert r["context"] == "scene" and r["ablation"] == "latent" and len(r["nll_zsamples_nats_m"]) == 5
    assert main(["ablate", "--ckpt", str(ckpt), "--data", str(tiny_prepared), "--out", str(tmp_path / "abl")]) == 0
    table = json.loads((tmp_path / "abl" / "ablation.json").read_text())
    assert [e["ablation"] for e in table["evaluations"]] == [None, "deterministic", "latent", "context"]
    md = (tmp_path / "abl" / "ablation.md").read_text()
    assert "| context |" in md and "| ablation | lane keep | lane change |" in md
    keep = [e["by_maneuver"]["lane_keep"]["nll_nats_m"][-1] for e in table["evaluations"]]
    assert f"| latent | {keep[2] - keep[0]:+.3f} |" in md  # the cost on the lane-keeping samples
    c = table["evaluations"][2]["cost_per_sample_5s"]
    assert 0 <= c["share_worse"] <= 1 and f"{c['median_nats']:+.3f} | {c['share_worse']:.3f}" in md
    assert "cost_per_sample_5s" not in table["evaluations"][0]
    # The API builds the scene context from the recording's own past.
    from granp.io.highd import read_recording
    from granp.serving.predictor import Predictor

    p = Predictor.load(ckpt)
    test = PreparedData(tiny_prepared).split("test")
    s = test[len(test) // 2]
    rec = read_recording(tiny_prepared.parent / "highd", int(s["recording"]))
    got = p.predict_recording(rec, int(s["frame"]))[int(s["vehicle"])]
    prepared = p.predict_prepared(tiny_prepared, "test", [len(test) // 2])
    # Direction 2: x = lon; the same scene context from the recording as from the prepared frames.
    row = rec.tracks[(rec.tracks["id"] == int(s["vehicle"])) & (rec.tracks["frame"] == int(s["frame"]))].iloc[0]
    x0 = row["x"] + row["width"] / 2
    np.testing.assert_allclose(got["mean_xy"][:, 0] - x0, prepared["mean"][0, :, 1].numpy(), atol=2e-3)
    np.testing.assert_allclose(got["cov_xy"][:, 0, 0], prepared["cov"][0, :, 1, 1].numpy(), rtol=1e-3, atol=1e-5)


def test_residuals_to_latent_keeps_window_errors_out_of_the_deterministic_path(tiny_prepared):
    data = PreparedData(tiny_prepared)
    model = _tiny_model(data, context="scene", residuals_to="latent").eval()
    batch = next(iter(model.make_loader(data.split("test"), 256, training=False)))
    assert batch["ctx_fut_mask"].any()
    moved = {**batch, "ctx_fut": batch["ctx_fut"] + 3.0 * batch["ctx_fut_mask"][..., None]}
    with torch.no_grad():
        h = model.embed(batch)
        rep, rep_moved = model.encode_scene(batch), model.encode_scene(moved)
        torch.testing.assert_close(model.scene_r(batch, h, rep), model.scene_r(moved, h, rep_moved))
        assert (rep.prior.mean - rep_moved.prior.mean).abs().max() > 1e-4
    with pytest.raises(Exception, match="residuals_to"):
        _tiny_model(data, context="scene", residuals_to="deterministic")


def test_deterministic_window_keeps_older_windows_out_of_r_only(tiny_prepared):
    """deterministic_window_s 4: windows referenced more than 4 s before t reach z, not r*."""
    from granp.core.errors import GranpError

    data = PreparedData(tiny_prepared)
    model = _tiny_model(data, context="scene", deterministic_window_s=4.0).eval()
    batch = next(iter(model.make_loader(data.split("test"), 256, training=False)))
    t = torch.zeros(len(batch["ctx_mask"])).index_put_((batch["scene"],), batch["point"][:, 2])
    lag_s = (batch["ctx_point"][..., 2] - t[:, None]) * model.dt  # [S, M], the same for every target of a scene
    old = batch["ctx_mask"] & (lag_s < -4.0 - 1e-3)
    assert old.any() and (batch["ctx_mask"] & ~old).any()
    moved = {
        **batch,
        "ctx_fut": batch["ctx_fut"] + 3.0 * old[..., None, None],
        "ctx_hist": batch["ctx_hist"] + old[..., None, None],
    }
    with torch.no_grad():
        h = model.embed(batch)
        rep, rep_moved = model.encode_scene(batch), model.encode_scene(moved)
        torch.testing.assert_close(model.scene_r(batch, h, rep), model.scene_r(moved, h, rep_moved))
        assert (rep.prior.mean - rep_moved.prior.mean).abs().max() > 1e-4
        recent = {**batch, "ctx_fut": batch["ctx_fut"] + 3.0 * (batch["ctx_mask"] & ~old)[..., None, None]}
        assert (model.scene_r(batch, h, rep) - model.scene_r(recent, h, model.encode_scene(recent))).abs().max() > 1e-4
    with pytest.raises(GranpError, match="deterministic_window_s"):
        GranpOptions(deterministic_window_s=0.0)


@pytest.mark.parametrize("context", ["scene", "similar"])
def test_attention_by_scene_equals_attention_per_target(tiny_prepared, context):
    """With scene_slot the attention's products run once per scene; without (a traced batch) per target."""
    data = PreparedData(tiny_prepared)
    model = _tiny_model(data, context=context).eval()
    torch.nn.init.normal_(model.decoder.net[-1].weight, std=0.3)  # an untrained decoder ignores r*
    batch = next(iter(model.make_loader(data.split("test"), 256, training=False)))
    assert int(torch.bincount(batch["scene"]).max()) > (1 if context == "scene" else 0)
    per_target = {k: v for k, v in batch.items() if k != "scene_slot"}
    with torch.no_grad():
        h, rep = model.embed(batch), model.encode_scene(batch)
        r, r_gathered = model.scene_r(batch, h, rep), model.scene_r(per_target, h, rep)
        assert r.abs().max() > 1e-3
        torch.testing.assert_close(r, r_gathered, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(model.predict(batch).mean, model.predict(per_target).mean, atol=1e-4, rtol=1e-5)


@pytest.mark.parametrize("context", ["scene", "paper"])
def test_prior_nll_term_is_the_nll_of_the_prediction_evaluation_makes(tiny_prepared, context):
    """With prior_nll_weight w the loss is the ELBO plus w times the NLL of the prediction with z at the
    mean of q(z | C), which for a scene batch is exactly what model.predict gives."""
    from granp.core.errors import GranpError

    data = PreparedData(tiny_prepared)
    losses = {}
    for w in (0.0, 2.0):
        torch.manual_seed(0)
        model = _tiny_model(data, context=context, prior_nll_weight=w)
        batch = next(iter(model.make_loader(data.split("train"), 48, training=True, seed=0)))
        torch.manual_seed(1)  # the same z ~ q(z | C u T) draw for both weights
        losses[w] = model.training_loss(batch, 0)
    assert "nll_prior_nats" not in losses[0.0]
    nll = losses[2.0]["nll_prior_nats"]
    torch.testing.assert_close(losses[2.0]["loss"], losses[0.0]["loss"] + 2.0 * nll)
    torch.testing.assert_close(losses[2.0]["nll_nats"], losses[0.0]["nll_nats"])
    if context == "scene":
        expected = model.predict(batch).nll(batch["fut"]).sum(-1).mean()
        torch.testing.assert_close(nll.detach(), expected)
    with pytest.raises(GranpError, match="prior_nll_weight"):
        GranpOptions(prior_nll_weight=-1.0)


def test_spread_from_h_z_keeps_r_out_of_the_spread(tiny_prepared):
    from granp.core.errors import GranpError
    from granp.models.decoder import GaussianDecoder

    data = PreparedData(tiny_prepared)
    model = _tiny_model(data, context="scene", spread_from="h_z").eval()
    for net in (model.decoder.net, model.decoder.spread_net):
        torch.nn.init.normal_(net[-1].weight, std=0.3)
    batch = next(iter(model.make_loader(data.split("test"), 256, training=False)))
    with torch.no_grad():
        h, rep = model.embed(batch), model.encode_scene(batch)
        r, z = model.scene_r(batch, h, rep), rep.prior.mean[batch["scene"]]
        g, moved_r, moved_z = (model.decode_r(batch, h, r + dr, z + dz) for dr, dz in ((0, 0), (1.0, 0), (0, 1.0)))
    g, moved_r, moved_z = g.components, moved_r.components, moved_z.components  # the default mixture's
    assert (moved_r.mean - g.mean).abs().max() > 1e-3  # r* moves the means ...
    torch.testing.assert_close(moved_r.sigma, g.sigma)  # ... but not the spreads
    torch.testing.assert_close(moved_r.rho, g.rho)
    assert (moved_z.sigma / g.sigma - 1).abs().max() > 1e-3  # z does
    # The default reads [r*, H, z] for both, with the old parameters (old checkpoints load as they were).
    assert set(GaussianDecoder(16).state_dict()) == {f"net.{i}.{p}" for i in (0, 2, 4) for p in ("weight", "bias")}
    with pytest.raises(GranpError, match="spread_from"):
        GranpOptions(spread_from="r")


def test_a_checkpoint_saved_before_a_default_changed_loads_with_the_value_it_used(tiny_prepared):
    """spread_from, scene_range_m and prior_nll_weight changed default (h_z, 100, 1); options saved without
    them meant all, 300, 0 (the ELBO alone)."""
    from granp.training.config import TrainConfig
    from granp.training.lit_model import LitModel

    data = PreparedData(tiny_prepared)
    cfg = TrainConfig(options={"hidden": 16, "heads": 2, "context": "scene"}).to_dict()
    changed = ("spread_from", "scene_range_m", "prior_nll_weight")
    old = {**cfg, "options": {k: v for k, v in cfg["options"].items() if k not in changed}}
    new_model, old_model = (LitModel(c, data.stats, data.protocol.to_dict()).model for c in (cfg, old))
    assert [getattr(new_model.options, k) for k in changed] == ["h_z", 100.0, 1.0]
    assert [getattr(old_model.options, k) for k in changed] == ["all", 300.0, 0.0]
    assert old_model.decoder.spread_net is None and new_model.decoder.spread_net is not None
