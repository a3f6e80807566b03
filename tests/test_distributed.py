"""Several processes: each takes its share of the (seed, epoch) batch order and of the evaluation batches,
resume stays exact, and DDP on two CPU processes logs the validation metrics of the whole split."""

import csv
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml

from granp.core.errors import GranpError
from granp.data.loaders import EpochShuffle, ResumableLoader, make_loader, shard_loader
from granp.data.prepared import PreparedData
from granp.training.checkpoints import load_checkpoint

pytestmark = [pytest.mark.distributed, pytest.mark.slow]  # two training processes


def _batches(loader) -> list[list[int]]:
    return [np.asarray(b).tolist() for b in loader]


def test_training_shares_partition_the_epoch_order_and_resume_exactly():
    samples = np.arange(100)  # a dataset whose sample i is i: a batch is its own indices
    order = EpochShuffle(100, 8, seed=3, drop_last=True)  # 12 batches
    whole = [b.tolist() for b in order.batches(1)]
    for world in (2, 5):
        shares = []
        for rank in range(world):
            loader = ResumableLoader(samples, order).shard(rank, world)
            loader.order_sampler.set_epoch(1)
            shares.append(_batches(loader))
        assert [len(s) for s in shares] == [12 // world] * world  # the processes step together
        served = [b for s in shares for b in s]
        assert sorted(map(tuple, served)) == sorted(map(tuple, whole[: 12 // world * world]))  # each batch once
        assert shares[1][0] == whole[1]  # rank r starts at batch r of the one order
    # Resume: a process stopped after 2 of its batches continues with the very batches it would have seen.
    loader = ResumableLoader(samples, order).shard(1, 2)
    loader.order_sampler.set_epoch(1)
    it = iter(loader)
    first = [next(it).tolist() for _ in range(2)]
    resumed = ResumableLoader(samples, order).shard(1, 2)
    resumed.load_state_dict(loader.state_dict())
    assert first + _batches(resumed) == whole[1::2][:6]
    with pytest.raises(GranpError, match="12 training batches per epoch for 13 processes"):
        ResumableLoader(samples, order).shard(0, 13)


def test_evaluation_shares_hold_every_sample_once(tiny_prepared):
    val = PreparedData(tiny_prepared).split("val")
    loader = make_loader(val, 64, shuffle=False)
    for world in (1, 3):
        index = [b["index"] for rank in range(world) for b in shard_loader(loader, rank, world)]
        assert sorted(torch.cat(index).tolist()) == list(range(len(val)))  # no padding, no repeat
    n = len(loader)
    with pytest.raises(GranpError, match=f"{n} evaluation batches of the val split for {n + 1} processes"):
        shard_loader(loader, 0, n + 1)


def _read_metrics(path) -> dict:
    with open(path) as f:
        rows = [r for r in csv.DictReader(f) if r.get("val_nll_nats_m")]
    assert len(rows) == 1, rows
    return {k: float(v) for k, v in rows[0].items() if v}


def _ddp_cmd(data, cfg, out, *extra) -> list[str]:
    return [sys.executable, "-m", "granp.cli", "train", "--data", str(data), "--out", str(out), "--config", str(cfg),
            "--max-epochs", "1", "--accelerator", "cpu", "--devices", "2", "--strategy", "ddp", "--quiet", *extra]  # fmt: skip


ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}  # bit-identical floats: one thread everywhere


@pytest.fixture(scope="module")
def ddp_run(tiny_prepared, tmp_path_factory):
    """One uninterrupted epoch of DDP on two CPU processes."""
    root = tmp_path_factory.mktemp("ddp")
    cfg = root / "tiny.yaml"
    cfg.write_text(yaml.safe_dump({"batch_size": 48, "options": {"hidden": 16, "heads": 2, "context": "paper", "context_size": 16,
                                                                  "eval_context_size": 32, "z_samples": 3}}))  # fmt: skip
    out = root / "run"
    proc = subprocess.run(_ddp_cmd(tiny_prepared, cfg, out), capture_output=True, text=True, env=ENV, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return {"cfg": cfg, "out": out, "proc": proc}


def test_ddp_on_two_cpu_processes_logs_the_metrics_of_the_whole_validation_split(tiny_prepared, ddp_run):
    from granp.evaluation.evaluate import evaluate

    out, proc = ddp_run["out"], ddp_run["proc"]
    assert "GLOBAL_RANK: 1, MEMBER: 2/2" in proc.stderr  # two processes really ran
    logged = _read_metrics(next(out.glob("logs/version_*/metrics.csv")))
    best = out / "checkpoints" / "best.ckpt"
    single = evaluate("granp", tiny_prepared, split="val", ckpt=best, batch_size=512, calibrate="none")
    assert logged["val_n_samples"] == single["n_samples"] == len(PreparedData(tiny_prepared).split("val"))
    for h in range(1, 6):
        assert logged[f"val_rmse_m_{h}s"] == pytest.approx(single["rmse_m"][h - 1], abs=1e-4)
        assert logged[f"val_nll_nats_m_{h}s"] == pytest.approx(single["nll_nats_m"][h - 1], abs=1e-4)
        # The mixture's 95 % region is estimated from seeded draws per batch, and two processes batch the
        # split otherwise than one: equal within that Monte Carlo error on this small split, not to the digit.
        assert logged[f"val_coverage95_{h}s"] == pytest.approx(single["coverage95"][h - 1], abs=0.02)
    # One optimiser step per pair of batches: each process served half of the epoch's batches.
    model = load_checkpoint(best).model
    epoch = model.make_loader(PreparedData(tiny_prepared).split("train"), model.loader_batch_size(48), training=True,
                              drop_last=True)  # fmt: skip
    assert torch.load(best, weights_only=True)["global_step"] == len(epoch) // 2
    assert proc.stdout.count("best checkpoint") == 1


# Opt-in: two more DDP runs (to a checkpoint, then resumed) take about 1 min on the quiet 2-core machine but 5 min
# under load (the test passed there), too much for the suite's time budget. GRANP_SLOW_TESTS=1 runs it.
@pytest.mark.skipif(not os.environ.get("GRANP_SLOW_TESTS"), reason="slow (two DDP runs); GRANP_SLOW_TESTS=1")
def test_ddp_interrupted_by_ctrl_c_resumes_to_the_uninterrupted_weights(tiny_prepared, ddp_run, tmp_path):
    import signal
    import time

    out = tmp_path / "run"
    cmd = _ddp_cmd(tiny_prepared, ddp_run["cfg"], out, "--checkpoint-every", "2")
    # Its own process group: Ctrl-C in a terminal signals the launcher and the second process alike.
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
                            start_new_session=True)  # fmt: skip
    deadline = time.monotonic() + 300
    while not (out / "checkpoints" / "last.ckpt").exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-3000:]
    last = ddp_run["out"] / "checkpoints" / "last.ckpt"
    assert (
        0
        < torch.load(out / "checkpoints" / "last.ckpt", weights_only=True)["global_step"]
        < torch.load(last, weights_only=True)["global_step"]
    )  # stopped mid-epoch
    resumed = subprocess.run(_ddp_cmd(tiny_prepared, ddp_run["cfg"], out, "--resume"), capture_output=True, text=True,
                             env=ENV, timeout=300)  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    want, got = (torch.load(p, weights_only=True)["state_dict"] for p in (last, out / "checkpoints" / "last.ckpt"))
    assert want.keys() == got.keys()
    for k, v in want.items():
        if torch.is_tensor(v):
            assert torch.equal(v, got[k]), k
