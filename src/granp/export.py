"""`granp export`: a trained model as one self-contained ONNX file that onnxruntime runs.

The file holds the weights, the normalisation and, for GRANP with paper context, the
encoded context set of the checkpoint (baked in as constants). With scene context the
scene's windows are inputs. Inputs are the tensors of a prepared batch
(granp.datasets.prepared.SampleSet.batch; scene context: granp.datasets.scenes.SceneSet),
in the travel frame, metres, m/s, m/s^2, relative to each target's position at t; the
model reads only some of them, and the file takes exactly those (INPUTS, in that order).
Outputs: the bivariate Gaussian per future step (OUTPUTS). Every size named below
(B, N, S, M) is free in the file. OnnxPredictor runs a file on a prepared batch grouped by
neighbour count, as eager PyTorch runs its GAT.
"""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from granp.errors import GranpError

# name: (shape, dtype, meaning); H = history steps (16), F = future steps (25).
INPUTS = {
    "hist": (
        ("B", "H", 4),
        "float32",
        "target history: lat, lon (m, relative to the target at t), speed (m/s), acc (m/s^2)",
    ),
    "nbr_hist": (
        ("B", "N", "H", 4),
        "float32",
        "neighbour histories, same features and frame; zero where nbr_mask is false",
    ),
    "nbr_step_mask": (("B", "N", "H"), "bool", "a neighbour has a recorded state at that history step"),
    "nbr_mask": (("B", "N"), "bool", "the neighbour slot is used (the used slots come first)"),
    "nbr_cell": (("B", "N", 2), "int64", "the neighbour's grid cell: longitudinal index, lateral index"),
    "adj": (("B", "H", "N+1", "N+1"), "float32", "RBF edge weights per history step, node 0 the target"),
    "scene": (("B",), "int64", "scene context: the target's scene, an index into the S scenes"),
    "point": (
        ("B", 3),
        "float32",
        "scene context: the target's lon, lat (m, absolute in the travel frame) and 5 Hz step k at t",
    ),
    "vehicle": (("B",), "int64", "scene context: the target's vehicle id"),
    "ctx_hist": (
        ("S", "M", "H", 4),
        "float32",
        "scene context: a window (a vehicle at a reference step before t): its history, relative to its position there",
    ),
    "ctx_fut": (
        ("S", "M", "F", 2),
        "float32",
        "scene context: the window's future after its reference step, same frame, zero where not observed by t",
    ),
    "ctx_fut_mask": (("S", "M", "F"), "bool", "scene context: the window's future step is observed (not after t)"),
    "ctx_mask": (("S", "M"), "bool", "scene context: the window slot is used (the used slots come first)"),
    "ctx_point": (
        ("S", "M", 3),
        "float32",
        "scene context: the window's lon, lat (m, absolute) and step k at its reference step",
    ),
    "ctx_vehicle": (("S", "M"), "int64", "scene context: the window's vehicle id"),
}
OUTPUTS = {
    "mean_m": (
        ("B", "F", 2),
        "float32",
        "predicted position (lat, lon) per future step, metres, relative to the target at t",
    ),
    "sigma_m": (("B", "F", 2), "float32", "standard deviation of lat and lon per future step, metres"),
    "rho": (("B", "F"), "float32", "correlation of lat and lon per future step"),
}
# Example sizes for tracing: all different from each other and from the fixed sizes, so no size is
# mistaken for another (torch.export would tie equal sizes together).
_TRACE_SIZES = {"B": 7, "N": 5, "S": 3, "M": 9}
_CHECK_SIZES = {"B": 11, "N": 8, "S": 4, "M": 13}


def example_batch(protocol, sizes: dict, seed: int = 0) -> dict:
    """Random tensors with every input's shape and type (a check of the file, not real traffic)."""
    import torch

    g = torch.Generator().manual_seed(seed)
    fixed = {"H": protocol.hist_steps, "F": protocol.fut_steps, "N+1": sizes["N"] + 1}
    batch = {}
    for name, (shape, dtype, _) in INPUTS.items():
        dims = [d if isinstance(d, int) else fixed.get(d, sizes.get(d)) for d in shape]
        if dtype == "bool":
            batch[name] = torch.rand(dims, generator=g) > 0.2
        elif dtype == "int64":
            batch[name] = torch.randint(0, 1000, dims, generator=g)
        else:
            batch[name] = torch.randn(dims, generator=g)
    # As a prepared batch lays them out: the used slots first, nothing where a slot is empty.
    batch["nbr_mask"] = _prefix(sizes["B"], sizes["N"], g)
    batch["ctx_mask"] = _prefix(sizes["S"], sizes["M"], g)
    batch["nbr_hist"] *= batch["nbr_mask"][..., None, None]
    node = torch.cat([torch.ones(sizes["B"], 1, dtype=torch.bool), batch["nbr_mask"]], 1)
    batch["adj"] = batch["adj"].abs().clamp(max=1.0) * (node[:, None, :, None] & node[:, None, None, :])
    cells = torch.tensor([protocol.grid_cells_lon, protocol.grid_cells_lat])
    batch["nbr_cell"] = batch["nbr_cell"] % cells
    batch["scene"] = torch.arange(sizes["B"]) % sizes["S"]  # every scene has a target
    return batch


def _prefix(rows: int, slots: int, g):
    """[rows, slots] masks whose first 1..slots entries are set."""
    import torch

    used = torch.randint(1, slots + 1, (rows, 1), generator=g)
    return torch.arange(slots)[None] < used


class _ReadKeys(dict):
    """A batch that records which keys the model reads."""

    def __init__(self, *args):
        super().__init__(*args)
        self.read: list[str] = []

    def __getitem__(self, key):
        if key not in self.read:
            self.read.append(key)
        return super().__getitem__(key)


def _predictor(model, names: list[str]):
    import torch

    class Predict(torch.nn.Module):  # not put in eval mode again: that would drop GRANP's encoded context
        def __init__(self):
            super().__init__()
            self.model = model

        def forward(self, *xs):
            pred = self.model.predict(dict(zip(names, xs)))
            return pred.mean, pred.sigma, pred.rho

    return Predict()


def _dynamic_shapes(names: list[str]):
    from torch.export import Dim

    dims = {"B": Dim("batch"), "N": Dim("neighbours", min=1), "S": Dim("scenes"), "M": Dim("windows")}
    dims["N+1"] = dims["N"] + 1
    return tuple({i: dims[d] for i, d in enumerate(INPUTS[n][0]) if d in dims} for n in names)


def _check_writable(out: Path) -> None:
    if out.is_dir():
        raise GranpError(f"{out}: is a folder; give the ONNX file's path")
    if not out.parent.is_dir():
        raise GranpError(f"{out.parent}: no such folder for the ONNX file")
    probe = out.with_name(f".{out.name}.probe")
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise GranpError(f"{out}: cannot be written ({exc.strerror or exc})") from None


def export_onnx(ckpt: str | Path, out: str | Path) -> dict:
    """Write `ckpt`'s model to `out` (ONNX, atomically) and check it with onnxruntime against PyTorch on
    a random batch of other sizes than the traced one; returns what was written and the largest difference."""
    import torch

    from granp import __version__
    from granp.atomic import atomic_path
    from granp.datasets.protocol import Protocol
    from granp.runs import load_checkpoint

    out = Path(out)
    _check_writable(out)
    try:
        import onnx
        import onnxruntime
    except ImportError:
        raise GranpError("granp export needs onnx, onnxruntime and onnxscript: pip install 'granp[export]'") from None
    module = load_checkpoint(ckpt)  # in eval mode
    model, kind = module.model, module.hparams.config["model"]
    protocol = Protocol(**module.hparams.protocol)
    trace = example_batch(protocol, _TRACE_SIZES)
    probe = _ReadKeys(trace)
    with torch.no_grad():
        pred = model.predict(probe)  # also encodes and caches a stored context set: the export bakes it in
    if not all(hasattr(pred, a) for a in ("mean", "sigma", "rho")):
        raise GranpError(f"{ckpt}: a {kind} model predicts a {type(pred).__name__}; granp export writes models "
                         "whose prediction is one bivariate Gaussian per step")  # fmt: skip
    unknown = [k for k in probe.read if k not in INPUTS]
    if unknown:
        raise GranpError(
            f"{ckpt}: a {kind} model reads '{unknown[0]}', which granp export does not provide as an input"
        )
    names = [n for n in INPUTS if n in probe.read]
    net = _predictor(model, names)
    args = tuple(trace[n] for n in names)
    validate = torch.distributions.Distribution._validate_args
    torch.distributions.Distribution.set_default_validate_args(False)  # its checks cannot be traced
    try:
        with torch.no_grad():
            program = torch.export.export(net, args, dynamic_shapes=(_dynamic_shapes(names),), strict=True)
            onnx_program = torch.onnx.export(
                program, input_names=names, output_names=list(OUTPUTS), dynamo=True, verbose=False
            )
    except Exception as exc:  # torch.export and the ONNX translation raise many kinds; the first line says what
        first = next((line for line in str(exc).splitlines() if line.strip()), "")
        raise GranpError(
            f"{ckpt}: a {kind} model cannot be exported to ONNX ({type(exc).__name__}: {first[:200]})"
        ) from None
    finally:
        torch.distributions.Distribution.set_default_validate_args(validate)
    proto = onnx_program.model_proto
    meta = {"granp_version": __version__, "model": kind, "context": str(getattr(model.options, "context", "")),
            "protocol": json.dumps(protocol.to_dict()), "inputs": json.dumps({n: INPUTS[n] for n in names}),
            "outputs": json.dumps(OUTPUTS), "checkpoint": Path(ckpt).name}  # fmt: skip
    for key, value in meta.items():
        proto.metadata_props.add(key=key, value=value)
    with atomic_path(out) as tmp:
        onnx.save(proto, tmp)
        diff = max_difference(tmp, net, example_batch(protocol, _CHECK_SIZES, seed=1), names, onnxruntime)
        if not diff <= 1e-4:
            raise GranpError(
                f"{ckpt}: the ONNX model differs from PyTorch by {diff:.2g} on a check batch; nothing written"
            )
    return {"out": str(out), "model": kind, "inputs": names, "outputs": list(OUTPUTS), "max_abs_diff": diff}


def session(path, threads: int = 1):
    """An onnxruntime CPU session for an exported file: every graph optimisation, `threads` intra-op threads
    (match PyTorch's), operators run one after another (the graph has little to run side by side)."""
    import onnxruntime

    options = onnxruntime.SessionOptions()
    options.graph_optimization_level = onnxruntime.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.execution_mode = onnxruntime.ExecutionMode.ORT_SEQUENTIAL
    options.intra_op_num_threads, options.inter_op_num_threads = threads, 1
    return onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


class OnnxPredictor:
    """Runs an exported file on a prepared batch grouped as eager GRANP groups its GAT: targets sorted by
    neighbour count in groups (as many as RecurrentGraphEmbedding makes), one onnxruntime call per group with
    the neighbour slots cut to the group's own largest count and, with scene context, the scenes to the
    group's own; the outputs are put back in the batch's order (each target's prediction does not depend
    on the other targets of the call, so the grouping changes only the time). Why: the traced graph cannot
    group (the counts are data), and one call pads every target's graph to the batch's slots (GAT cost V^2).
    `predictor(batch)` -> {"mean_m", "sigma_m", "rho"} as numpy arrays over the batch's targets."""

    def __init__(self, path, threads: int = 1):
        # Threads go to running groups side by side (one intra-op thread each, onnxruntime releases the GIL):
        # measured faster than splitting each group's small operators over the threads.
        self.session = session(path, 1)
        self.names = [i.name for i in self.session.get_inputs()]
        # One pool for the predictor's life: a pool per call would start threads on every batch.
        self.pool = ThreadPoolExecutor(threads) if threads > 1 else None

    def __call__(self, batch: dict) -> dict:
        import numpy as np

        from granp.models.embedding import GAT_GROUP_MIN, GAT_GROUPS

        feed = {n: np.asarray(batch[n]) for n in self.names}
        counts = feed["nbr_mask"].sum(1)
        groups = max(1, min(GAT_GROUPS, len(counts) // GAT_GROUP_MIN))
        # By target, not by scene: a scene split across groups has its windows encoded in each, but measured
        # (bench_export.py, 64-512 targets) whole-scene groups pad so much more that they were not faster.
        split = np.array_split(np.argsort(counts, kind="stable"), groups)
        if self.pool is not None and groups > 1:  # widest (dearest) group first, for balance
            parts = list(self.pool.map(lambda group: self._run(feed, group), split[::-1]))[::-1]
        else:
            parts = [self._run(feed, group) for group in split]
        out = {}
        for k, name in enumerate(OUTPUTS):
            out[name] = np.empty((len(counts), *parts[0][k].shape[1:]), parts[0][k].dtype)
            for group, part in zip(split, parts):
                out[name][group] = part[k]
        return out

    def _run(self, feed: dict, group):
        import numpy as np

        n = max(1, int(feed["nbr_mask"][group].sum(1).max()))  # the file's neighbour dimension is at least 1
        cut = {}
        for name, value in feed.items():
            shape = INPUTS[name][0]
            if shape[0] == "B":
                value = value[group]
            if "N" in shape:
                value = value[(slice(None),) * shape.index("N") + (slice(0, n),)]
            if "N+1" in shape:
                value = value[..., : n + 1, : n + 1]
            cut[name] = value
        if "scene" in cut:  # only the group's scenes: the file encodes every scene it is given
            used, inverse = np.unique(cut["scene"], return_inverse=True)
            cut["scene"] = inverse.astype(np.int64)
            for name in cut:
                if INPUTS[name][0][0] == "S":
                    cut[name] = feed[name][used]
        return self.session.run(None, cut)


def max_difference(path, net, batch: dict, names: list[str], onnxruntime) -> float:
    """Largest |onnxruntime - PyTorch| over the outputs on `batch`."""
    import numpy as np
    import torch

    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run(None, {n: batch[n].numpy() for n in names})
    with torch.no_grad():
        want = net(*(batch[n] for n in names))
    return float(max(np.abs(g - w.numpy()).max() for g, w in zip(got, want)))
