"""Inference throughput of an exported model: onnxruntime against PyTorch on this CPU.

    python benchmarks/bench_export.py [--ckpt CKPT] [--data PREPARED] [--batches 1,64,512] [--threads 1] [--scene]

Exports CKPT (default the shipped scene-context checkpoint) with `granp export` into a
temporary folder, then times the same batches through PyTorch (`model.predict`, no
gradients) and through onnxruntime (CPU provider), both with --threads intra-op threads.
Batches: the first test batch of each size from PREPARED (whole scenes with scene
context, so a batch may hold a few targets fewer), or without --data random batches of
the file's input shapes (scene context: scenes of 5 targets with 32 windows each).
Prints per batch size the median time of --repeats calls (PyTorch and onnxruntime timed in turn
within each repeat) and target samples per second. GRANP's eager forward runs its GAT on groups
of targets by neighbour count, each padded to its own largest (a data-dependent saving a traced
graph cannot make). So "onnx" is what a deployment runs, granp.serving.onnx_runtime.OnnxPredictor: groups on
the caller's side (by neighbour count, or whole scenes where its cost estimate says cheaper), one
onnxruntime call per group on its own denormal-flushing threads (with --threads above 1 the groups
run side by side, one thread each); "onnx 1-call" is one plain session call on the whole padded
batch and "torch padded" PyTorch on that same padded computation. --scene (scene context) adds the latency of
one dense scene: the test split's largest, at most 30 of its targets, through
`model.predict` and through OnnxPredictor (which with --threads 2 splits a scene of 12 or more targets over
both threads).
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
from pathlib import Path
from unittest import mock

import numpy as np
import torch

from granp.core.protocol import Protocol
from granp.data.prepared import PreparedData
from granp.serving.export import export_onnx
from granp.serving.onnx_runtime import OnnxPredictor, session
from granp.serving.onnx_schema import example_batch, output_values
from granp.training.checkpoints import load_checkpoint

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "granp_sim.ckpt"


def median_s(fns: list, repeats: int) -> list[float]:
    """Median seconds of each of `fns`, timed in turn within each repeat, so that a load changing during
    the run (a shared machine) weighs on all of them alike."""
    for _ in range(3):  # warm-up: allocator, onnxruntime's first-run planning
        for fn in fns:
            fn()
    times = [[] for _ in fns]
    for _ in range(repeats):
        for fn, spent in zip(fns, times):
            t0 = time.perf_counter()
            fn()
            spent.append(time.perf_counter() - t0)
    return [statistics.median(spent) for spent in times]


def blocks_median_s(fns: list, blocks: int = 4, calls: int = 50) -> list[float]:
    """Median seconds of each of `fns`, timed in blocks of `calls` in turn with a pause between blocks. Not call by
    call: after a PyTorch call its OpenMP threads spin on the other core for a while, and onnxruntime's groups,
    run side by side, would be timed against them."""
    times = [[] for _ in fns]
    for _ in range(blocks):
        for fn, spent in zip(fns, times):
            time.sleep(0.5)
            fn()
            for _ in range(calls):
                t0 = time.perf_counter()
                fn()
                spent.append(time.perf_counter() - t0)
    return [statistics.median(spent) for spent in times]


def batches(model, protocol, sizes: list[int], data: str | None) -> dict[int, dict]:
    if data is None:
        return {b: example_batch(protocol, {"B": b, "N": 8, "S": math.ceil(b / 5), "M": 32}, seed=b) for b in sizes}
    test = model.prediction_set(PreparedData(data).split("test"))
    return {b: next(iter(model.make_loader(test, b, training=False))) for b in sizes}


def dense_scene(model, data: str, limit: int = 30) -> dict:
    """The test split's largest scene, at most `limit` of its targets, with its context, as one batch."""
    split = PreparedData(data).split("test")
    sets, best = model.prediction_set(split), None
    for b in model.make_loader(split, 512, training=False):
        for s in torch.unique(b["scene"]):
            idx = b["index"][b["scene"] == s].numpy()
            best = idx if best is None or len(idx) > len(best) else best
    return sets[best[:limit]]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ckpt", default=str(SHIPPED))
    ap.add_argument("--data", default=None, help="prepared dataset folder (its test split); default random batches")
    ap.add_argument("--batches", default="1,64,512")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--scene", action="store_true", help="also one dense scene's latency (scene context, needs --data)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    module = load_checkpoint(args.ckpt)
    model, protocol = module.model, Protocol(**module.hparams.protocol)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "model.onnx"
        t0 = time.perf_counter()
        info = export_onnx(args.ckpt, path)
        print(f"export: {time.perf_counter() - t0:.1f} s, {path.stat().st_size / 1e6:.2f} MB, "
              f"max |onnx - torch| on the check batch {info['max_abs_diff']:.1e}")  # fmt: skip
        predictor = OnnxPredictor(path, args.threads)
        one_call = session(path, args.threads)  # the predictor's own session has one thread per group
    names = info["inputs"]
    print(f"{args.ckpt}: {info['model']}, context {getattr(model.options, 'context', '-')}; {args.threads} thread(s); "
          f"batches from {args.data or 'random inputs'}")  # fmt: skip
    print(f"{'batch':>6} {'torch ms':>9} {'padded ms':>10} {'onnx ms':>8} {'1-call ms':>10} {'torch /s':>9} {'onnx /s':>8} "
          f"{'onnx/torch':>10} {'1-call/padded':>13} {'max diff':>9}")  # fmt: skip
    for batch in batches(model, protocol, [int(b) for b in args.batches.split(",")], args.data).values():
        feed = {k: batch[k].numpy() for k in names}
        n = len(batch["hist"])
        with torch.no_grad():
            want = model.predict(batch)
            got = predictor(feed)
            diff = max(float(np.abs(got[k] - w.numpy()).max()) for k, w in zip(got, output_values(want), strict=True))
            t_torch, t_onnx = median_s([lambda b=batch: model.predict(b), lambda f=feed: predictor(f)], args.repeats)
            with mock.patch("torch.compiler.is_compiling", return_value=True):
                t_padded, t_call = median_s(
                    [lambda b=batch: model.predict(b), lambda f=feed: one_call.run(None, f)], args.repeats
                )
        print(f"{n:>6} {t_torch * 1e3:>9.2f} {t_padded * 1e3:>10.2f} {t_onnx * 1e3:>8.2f} {t_call * 1e3:>10.2f} "
              f"{n / t_torch:>9.0f} {n / t_onnx:>8.0f} {t_torch / t_onnx:>9.2f}x {t_padded / t_call:>12.2f}x {diff:>9.1e}")  # fmt: skip
    if args.scene and args.data and getattr(model, "scene", False):
        one = dense_scene(model, args.data)
        feed = {k: one[k].numpy() for k in names}
        with torch.no_grad():
            t_torch, t_onnx = blocks_median_s([lambda: model.predict(one), lambda: predictor(feed)])
        print(f"one scene, {len(one['fut'])} targets and {int(one['ctx_mask'].sum())} context windows: torch "
              f"{t_torch * 1e3:.2f} ms, onnx {t_onnx * 1e3:.2f} ms (median of 200 each)")  # fmt: skip


if __name__ == "__main__":
    main()
