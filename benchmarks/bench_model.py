"""GRANP speed on this CPU at the default size: training and inference throughput, latency.

    python benchmarks/bench_model.py --data PREPARED [--context paper|scene] [--hidden 64 --heads 4]
        [--spread-from all|h_z] [--scene-range-m 100] [--prior-nll-weight 1] [--modes 1|3] [--profile] [--sections]

Training: target samples per second through forward, loss (ELBO and prior term) and backward with Adam
(batches as `granp train` serves them: paper context, 128 targets + 32 context
pairs; scene context, about 128 targets in scenes of at most 16 targets, each scene
with its own windows). Inference: test samples per second (batches of 512; paper:
the stored context encoded once; scene: whole scenes, each scene's windows encoded
once per batch, included in the time). Latency, one scene: paper, one target
vehicle with its neighbours; scene, all test targets of one scene with its context
(the median scene, and the largest scene of the timed batches, up to 30 targets), median over 200 calls. Batches are gathered before timing; the
time to gather them is printed apart. Beside each wall-clock figure, the same per CPU second of
this process (with OMP_NUM_THREADS=1 the figure a busy, shared machine still measures fairly). --profile prints where the time of a training
step goes (torch.profiler, top operators); --sections, where the time of the last scene's prediction goes
(median per call of each of GRANP's submodules, timed by forward hooks: the graph embedding and its GAT,
the scene's window encoders, the scene attention and latent, the decoder).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from granp.data.context import CONTEXTS
from granp.data.prepared import PreparedData
from granp.models.decoder import SPREAD_FROM
from granp.models.granp_options import GranpOptions
from granp.models.registry import build_model
from granp.training.config import TrainConfig


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--hidden", type=int, default=GranpOptions.hidden)
    ap.add_argument("--heads", type=int, default=GranpOptions.heads)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--sections", action="store_true")
    ap.add_argument("--context", default=GranpOptions.context, choices=CONTEXTS)
    ap.add_argument("--spread-from", default=GranpOptions.spread_from, choices=SPREAD_FROM)
    ap.add_argument("--scene-range-m", type=float, default=GranpOptions.scene_range_m)
    ap.add_argument("--prior-nll-weight", type=float, default=GranpOptions.prior_nll_weight)
    ap.add_argument("--modes", type=int, default=GranpOptions.modes, help="Gaussians per future step (decoder)")
    args = ap.parse_args()
    cfg = TrainConfig(options={"hidden": args.hidden, "heads": args.heads, "context": args.context,
                               "spread_from": args.spread_from, "scene_range_m": args.scene_range_m,
                               "prior_nll_weight": args.prior_nll_weight, "modes": args.modes})  # fmt: skip
    opts = GranpOptions(**cfg.options)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, hidden {opts.hidden}, heads {opts.heads}, "
        f"context {opts.context}, spread_from {opts.spread_from}, scene_range_m {opts.scene_range_m:g}, "
        f"prior_nll_weight {opts.prior_nll_weight:g}, modes {opts.modes}"
    )

    data = PreparedData(args.data)
    train, test = data.split("train"), data.split("test")
    model = build_model("granp", opts, data.stats, data.protocol)
    model.setup_training(train, seed=0)
    print(f"parameters: {sum(p.numel() for p in model.parameters())}")
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    loader = iter(model.make_loader(train, model.loader_batch_size(cfg.batch_size), training=True, seed=0))
    t0 = time.perf_counter()
    batches = [next(loader) for _ in range(args.steps + 3)]
    n_targets = sum(len(b["fut"]) for b in batches[3:]) if opts.context == "scene" else args.steps * cfg.batch_size
    print(f"gathering training batches: {1000 * (time.perf_counter() - t0) / len(batches):.1f} ms per batch")

    def step(batch):
        loss = model.training_loss(batch, 0)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()

    for b in batches[:3]:
        step(b)
    t0, c0 = time.perf_counter(), time.process_time()
    for b in batches[3:]:
        step(b)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(
        f"training: {n_targets / dt:.0f} target samples/s ({1000 * dt / args.steps:.1f} ms per step); "
        f"{n_targets / cpu:.0f} per CPU second"
    )

    if args.profile:
        from torch.profiler import ProfilerActivity, profile

        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for b in batches[3:8]:
                step(b)
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15))

    model.eval()
    loader = model.make_loader(test, 512, training=False)
    t0 = time.perf_counter()
    test_batches = []
    for b in loader:
        test_batches.append(b)
        if sum(len(t["fut"]) for t in test_batches) >= 4096:
            break
    n = sum(len(b["fut"]) for b in test_batches)
    print(f"gathering test batches: {1000 * (time.perf_counter() - t0) / n * 512:.1f} ms per 512 samples")
    model.predict(test_batches[0])
    t0, c0 = time.perf_counter(), time.process_time()
    for b in test_batches:
        model.predict(b)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    what = (
        "each batch's scene windows encoded once per scene"
        if opts.context == "scene"
        else f"context of {opts.eval_context_size} encoded once"
    )
    print(f"inference: {n / dt:.0f} samples/s (batch 512, {what}); {n / cpu:.0f} per CPU second")

    if opts.context == "scene":
        sets = model.prediction_set(test)
        b = test_batches[len(test_batches) // 2]
        sizes = torch.bincount(b["scene"])
        s = int(torch.argsort(sizes)[len(sizes) // 2])
        scenes = [("the median scene", sets[b["index"][b["scene"] == s].numpy()])]
        # A dense scene: 30 targets of the timed batches' largest scene (all of it if it has fewer).
        b, s = max(((t, int(k)) for t in test_batches for k in torch.unique(t["scene"])),
                   key=lambda ts: int((ts[0]["scene"] == ts[1]).sum()))  # fmt: skip
        scenes.append(("the largest scene (at most 30 targets)", sets[b["index"][b["scene"] == s].numpy()[:30]]))
    else:
        scenes = [("one target with its neighbours", test[np.array([len(test) // 2])])]
    for label, one in scenes:
        what = f"{len(one['fut'])} targets, {int(one['ctx_mask'].sum())} context windows" if "ctx_mask" in one else ""
        times, cpus = [], []
        for _ in range(200):
            t0, c0 = time.perf_counter(), time.process_time()
            model.predict(one)
            times.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
        print(
            f"latency, {label}{f' ({what})' if what else ''}: {1000 * np.median(times):.2f} ms median, "
            f"{1000 * np.percentile(times, 95):.2f} ms p95; {1000 * np.median(cpus):.2f} CPU ms median"
        )
    if args.sections:
        print_sections(model, one)


def print_sections(model, batch, calls: int = 200) -> None:
    """Median milliseconds per prediction spent in each submodule (a module called twice per prediction counts
    both calls), timed by forward hooks."""
    names = ["embedding", "embedding.gat", "embedding.lstm", "window_encoder", "latent_window_encoder",
             "scene_attention", "scene_latent", "decoder"]  # fmt: skip
    modules = {n: m for n, m in model.named_modules() if n in names}
    start, spent = {}, dict.fromkeys(modules, 0.0)  # this prediction's seconds per module
    per_call = {n: [] for n in modules}
    hooks = []
    for n, m in modules.items():
        hooks.append(m.register_forward_pre_hook(lambda _m, _i, n=n: start.__setitem__(n, time.perf_counter())))
        hooks.append(m.register_forward_hook(lambda _m, _i, _o, n=n: spent.__setitem__(
            n, spent[n] + time.perf_counter() - start[n])))  # fmt: skip
    totals = []
    for _ in range(calls):
        spent.update(dict.fromkeys(spent, 0.0))
        t0 = time.perf_counter()
        model.predict(batch)
        totals.append(time.perf_counter() - t0)
        for n, x in spent.items():
            per_call[n].append(x)
    for h in hooks:
        h.remove()
    print(f"where the last scene's prediction goes ({1000 * np.median(totals):.2f} ms median with the hooks):")
    for n, v in per_call.items():
        print(f"  {n:22s} {1000 * np.median(v):6.2f} ms")


if __name__ == "__main__":
    main()
