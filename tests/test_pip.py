"""PiP: the ego rule, shapes, the plan as an input, and no target future among its inputs.
(Finite loss, no read of `fut` or labels and the checkpoint round trip: test_registered_models.)"""

import numpy as np
import pytest
import torch

from conftest import TINY_MODEL_OPTIONS
from granp.data.ego import EgoSet
from granp.data.prepared import PreparedData, SampleSet
from granp.models.pip import PiP, PiPOptions

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def data(tiny_prepared):
    return PreparedData(tiny_prepared)


@pytest.fixture(scope="module")
def model(data):
    torch.manual_seed(0)
    # Positions only: with random weights, kinematics' larger neighbour features win the max-pool
    # that merges the neighbour and plan grids for some samples, hiding the plan there.
    m = PiP(PiPOptions(**TINY_MODEL_OPTIONS["pip"], inputs="positions"), data.stats, data.protocol)
    m.setup_training(data.split("train"), seed=0)
    # Random last layers: an untrained decoder starts at zero and would hide what reaches the output.
    for p in m.parameters():
        torch.nn.init.normal_(p, std=0.3)
    return m.eval()


def test_ego_is_the_nearest_neighbour_with_a_full_future(data):
    split = data.split("test")
    egos = EgoSet(split)
    fr, s, t_fut = split.frames, split.s, split.proto.fut_steps
    assert 0.5 < (egos.ego_row >= 0).mean() <= 1  # most targets of the dense tiny traffic have one
    for i in range(0, len(split), max(len(split) // 40, 1)):
        row = int(s["row"][i])
        nbrs = s["nbr_row"][s["nbr_ptr"][i] : s["nbr_ptr"][i + 1]].astype(int)
        full = [r for r in nbrs if fr["last_row"][r] >= r + t_fut]
        if not full:
            assert egos.ego_row[i] == -1
            continue
        dist = [np.hypot(fr["lat"][r] - fr["lat"][row], fr["lon"][r] - fr["lon"][row]) for r in full]
        ego = full[int(np.argmin(dist))]
        assert egos.ego_row[i] == ego and fr["vehicle"][ego] != fr["vehicle"][row]
        b = egos[[i]]
        want = np.stack(
            [
                fr["lat"][ego + 1 : ego + 1 + t_fut] - fr["lat"][row],
                fr["lon"][ego + 1 : ego + 1 + t_fut] - fr["lon"][row],
            ],
            -1,
        )
        np.testing.assert_allclose(b["ego_fut"][0].numpy(), want, rtol=0, atol=1e-4)
        assert b["ego_mask"][0] and tuple(b["ego_cell"][0].tolist()) == tuple(
            s["nbr_cell"][s["nbr_ptr"][i] + list(nbrs).index(ego)]
        )


def test_shapes(model, data):
    batch = model.prediction_set(data.split("test"))[np.arange(10)]
    assert (
        batch["ego_fut"].shape == (10, 25, 2)
        and batch["ego_mask"].shape == (10,)
        and batch["ego_cell"].shape == (10, 2)
    )
    pred = model.predict(batch)
    assert pred.mean.shape == (10, 25, 2) and pred.weights.shape == (10, 6)
    assert torch.isfinite(pred.nll(batch["fut"])).all()


def test_the_plan_changes_the_prediction_where_there_is_an_ego(model, data):
    batch = model.prediction_set(data.split("test"))[np.arange(40)]
    has = batch["ego_mask"]
    assert has.any()
    pred = model.predict(batch)
    other = model.predict({**batch, "ego_fut": batch["ego_fut"] + torch.tensor([1.0, 10.0])})
    moved = (other.mean - pred.mean).abs().amax((1, 2))
    assert (moved[has] > 1e-4).all()
    assert (moved[~has] == 0).all()  # no ego: the plan grid is empty whatever ego_fut holds


def test_no_target_future_reaches_the_inputs(model, data):
    """The target's own recorded future, poisoned in the frames, changes nothing (one sample at a time:
    a later sample of the same vehicle has those rows in its history by right)."""
    split = data.split("test")
    egos = EgoSet(split)
    t_fut = split.proto.fut_steps
    for i in np.flatnonzero(egos.ego_row >= 0)[:: max(len(split) // 15, 1)]:
        row = int(split.s["row"][i])
        frames = {k: v.copy() for k, v in split.frames.items()}
        for key in ("lat", "lon", "speed", "acc"):
            frames[key][row + 1 : row + 1 + t_fut] = np.nan
        poisoned = EgoSet(SampleSet(frames, split.s, split.proto, "test"))
        clean, dirty = egos[[i]], poisoned[[i]]
        assert torch.isnan(dirty["fut"]).all()
        a, b = model.predict(clean), model.predict(dirty)
        torch.testing.assert_close(b.mean, a.mean)
        torch.testing.assert_close(b.weights, a.weights)


def test_ego_subset_holds_the_samples_with_an_ego(data, tiny_prepared):
    from granp.data.ego import ego_subset
    from granp.evaluation.evaluate import evaluate

    split = data.split("test")
    keep = np.flatnonzero(EgoSet(split).ego_row >= 0)
    sub = ego_subset(split)
    assert len(sub) == len(keep) > 0
    a, b = split[keep[:7]], sub[np.arange(7)]
    for key in ("hist", "fut", "nbr_hist", "nbr_mask", "nbr_cell", "adj", "vehicle", "frame"):
        torch.testing.assert_close(b[key], a[key], msg=key)
    r = evaluate("cv", tiny_prepared, "test", ego_only=True)
    assert r["n_samples"] == len(keep) and "ego" in r["subset"]


def test_fusion_grid_is_centred_on_the_ego_without_it(model, data):
    batch = model.prediction_set(data.split("test"))[np.arange(60)]
    cell, valid = model.fusion_cells(batch)
    has, slot = batch["ego_mask"], batch["ego_slot"]
    assert has.any() and (~has).any() or has.all()
    assert valid[:, 0].all()  # the target is always in its ego's grid
    rows = torch.arange(len(cell))
    assert not valid[rows[has], slot[has] + 1].any()  # the ego is the plan, not a fused vehicle
    # Without an ego the grid is the target's own: the target in the centre cell, its neighbours in their cells.
    no = ~has
    assert (cell[no, 0] == torch.tensor([12, 2])).all()
    torch.testing.assert_close(cell[no, 1:][batch["nbr_mask"][no]], batch["nbr_cell"][no][batch["nbr_mask"][no]])
    # With one, the target sits where the ego's cell is mirrored (the grid is symmetric about its centre).
    torch.testing.assert_close(cell[has, 0], torch.tensor([24, 4]) - batch["ego_cell"][has])


def test_fusion_reads_the_other_vehicles_and_can_be_switched_off(model, data):
    batch = model.prediction_set(data.split("test"))[np.arange(40)]
    _, valid = model.fusion_cells(batch)
    moved_nbr = valid[:, 1:] & batch["nbr_mask"]
    take = moved_nbr.any(1)
    assert take.any()
    # Moving only the neighbours' histories that are fused, but not their positions at t (so neither grid cell
    # changes), changes the fused encoding of exactly those samples.
    shifted = batch["nbr_hist"].clone()
    shifted[..., :-1, 1] += 5.0 * moved_nbr[..., None]

    def enc(b):
        return model.context(b)[:, -model.options.fuse_enc_size :]

    diff = (enc({**batch, "nbr_hist": shifted}) - enc(batch)).abs().amax(1)
    assert (diff[take] > 0).all() and (diff[~take] == 0).all()  # eval mode: samples do not mix
    off = PiP(PiPOptions(**{**TINY_MODEL_OPTIONS["pip"], "fusion": False}), data.stats, data.protocol)
    assert not hasattr(off, "fusion") and off.social_dim == model.social_dim - model.options.fuse_enc_size
    assert off.predict(batch).mean.shape == (40, 25, 2)
