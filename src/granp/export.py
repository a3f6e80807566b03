"""`granp export`: a trained model as one self-contained ONNX file that onnxruntime runs.

The file holds the weights, the normalisation and, for GRANP with paper context, the
encoded context set of the checkpoint (baked in as constants). With scene context the
scene's windows are inputs. Inputs are the tensors of a prepared batch
(granp.datasets.prepared.SampleSet.batch; scene context: granp.datasets.scenes.SceneSet),
in the travel frame, metres, m/s, m/s^2, relative to each target's position at t; the
model reads only some of them, and the file takes exactly those (INPUTS, in that order).
Outputs: the bivariate Gaussian per future step (OUTPUTS), or a mixture's parameters
(MIXTURE_OUTPUTS). Every size named below (B, N, S, M) is free in the file. OnnxPredictor runs
a file on a prepared batch grouped by neighbour count, as eager PyTorch runs its GAT.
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
    "ego_fut": (
        ("B", "F", 2),
        "float32",
        "PiP: the ego vehicle's planned future (lat, lon, m, relative to the target at t); zero where no ego",
    ),
    "ego_mask": (("B",), "bool", "PiP: the sample has an ego vehicle"),
    "ego_cell": (("B", 2), "int64", "PiP: the ego's grid cell: longitudinal index, lateral index"),
    "ego_slot": (("B",), "int64", "PiP: the ego's index among the target's neighbour slots (0 where none)"),
    "noise": (
        ("K", "B", "Z"),
        "float32",
        "S-GAN: the generator's standard normal noise, K = eval_samples draws of Z = noise_dim per target "
        "(granp's predict: torch.randn((K, B, Z), generator=torch.Generator().manual_seed(sample_seed)))",
    ),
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
# A model that predicts a mixture (CS-LSTM, PiP: K = 6 manoeuvres, 3 lateral x 2 longitudinal) exports its
# parameters instead; its point prediction is the mean of the most probable component.
MIXTURE_OUTPUTS = {
    "weights": (
        ("B", "K"),
        "float32",
        "mixture: each component's probability (the manoeuvre probabilities), summing to one over K",
    ),
    "mean_m": (("B", "K", "F", 2), "float32", "mixture: each component's mean position (lat, lon), metres"),
    "sigma_m": (("B", "K", "F", 2), "float32", "mixture: each component's standard deviation of lat and lon"),
    "rho": (("B", "K", "F"), "float32", "mixture: each component's correlation of lat and lon"),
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
        if None in dims:  # sized by the model (S-GAN's noise): the export adds it
            continue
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
    batch["ego_cell"] = batch["ego_cell"] % cells
    batch["ego_slot"] = batch["ego_slot"] % sizes["N"]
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

    from granp.distributions import GaussianMixture

    class Predict(torch.nn.Module):  # not put in eval mode again: that would drop GRANP's encoded context
        def __init__(self):
            super().__init__()
            self.model = model

        def forward(self, *xs):
            batch = dict(zip(names, xs))
            if "noise" in batch:  # S-GAN: the Gaussian fitted to the futures generated from the given noise
                samples = self.model.sample(batch, len(batch["noise"]), noise=batch["noise"])
                pred = self.model.fit_gaussian(samples)
                return pred.mean, pred.sigma, pred.rho
            pred = self.model.predict(batch)
            if isinstance(pred, GaussianMixture):
                return pred.weights, pred.components.mean, pred.components.sigma, pred.components.rho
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
    trace, check = example_batch(protocol, _TRACE_SIZES), example_batch(protocol, _CHECK_SIZES, seed=1)
    probe = _ReadKeys(trace)
    try:
        with torch.no_grad():
            pred = model.predict(probe)  # also encodes and caches a stored context set: the export bakes it in
    except KeyError as exc:
        raise GranpError(
            f"{ckpt}: a {kind} model reads '{exc.args[0]}', which granp export does not provide as an input"
        ) from None
    from granp.distributions import GaussianMixture

    if isinstance(pred, GaussianMixture) and pred.weights.dim() == 2:
        outputs = MIXTURE_OUTPUTS
    elif all(hasattr(pred, a) for a in ("mean", "sigma", "rho")) and not isinstance(pred, GaussianMixture):
        outputs = OUTPUTS
    else:
        raise GranpError(f"{ckpt}: a {kind} model predicts a {type(pred).__name__}; granp export writes models "
                         "whose prediction is one bivariate Gaussian per step or a mixture with weights per sample")  # fmt: skip
    unknown = [k for k in probe.read if k not in INPUTS]
    if unknown:
        raise GranpError(
            f"{ckpt}: a {kind} model reads '{unknown[0]}', which granp export does not provide as an input"
        )
    if getattr(model, "adversarial", False):  # a generator: its noise, drawn inside predict, becomes an input
        probe.read.append("noise")
        for batch in (trace, check):
            batch["noise"] = torch.randn(model.options.eval_samples, len(batch["hist"]), model.options.noise_dim)
    names = [n for n in INPUTS if n in probe.read]
    net = _predictor(model, names)
    args = tuple(trace[n] for n in names)
    validate = torch.distributions.Distribution._validate_args
    torch.distributions.Distribution.set_default_validate_args(False)  # its checks cannot be traced
    try:
        with torch.no_grad():
            program = torch.export.export(net, args, dynamic_shapes=(_dynamic_shapes(names),), strict=True)
            onnx_program = torch.onnx.export(
                program, input_names=names, output_names=list(outputs), dynamo=True, verbose=False,
                custom_translation_table=_translations(),
            )  # fmt: skip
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
            "outputs": json.dumps(outputs), "checkpoint": Path(ckpt).name}  # fmt: skip
    for key, value in meta.items():
        proto.metadata_props.add(key=key, value=value)
    with atomic_path(out) as tmp:
        onnx.save(proto, tmp)
        diff = max_difference(tmp, net, check, names, onnxruntime)
        if not diff <= 1e-4:
            raise GranpError(
                f"{ckpt}: the ONNX model differs from PyTorch by {diff:.2g} on a check batch; nothing written"
            )
    return {"out": str(out), "model": kind, "inputs": names, "outputs": list(outputs), "max_abs_diff": diff}


def _translations() -> dict:
    """How some aten operators are written in ONNX, where the default translation runs slowly in onnxruntime."""
    import torch
    from onnxscript import opset18 as op

    def softmax(self, dim: int, half_to_float: bool = False):
        # onnxruntime's Softmax over an axis other than the last transposes it to the end and back (measured
        # 3.5x the time of PyTorch for the GAT's [G, V, heads, V'] over V); its reductions over an inner axis do not.
        if dim % len(self.shape) == len(self.shape) - 1:
            return op.Softmax(self, axis=-1)
        axes = op.Constant(value_ints=[dim])
        e = op.Exp(op.Sub(self, op.ReduceMax(self, axes, keepdims=1)))
        return op.Div(e, op.ReduceSum(e, axes, keepdims=1))

    def softmax_int(self, dim: int, dtype: int = -1):
        return softmax(self, dim)

    return {torch.ops.aten._softmax.default: softmax, torch.ops.aten.softmax.int: softmax_int}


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
    the neighbour slots cut to the group's own largest count and, with scene context, only the group's scenes
    and their used window slots (or, where a cost estimate says it is cheaper, whole scenes in SCENE_GROUPS
    groups: a scene split over groups has its windows encoded in each); the outputs are put back in the batch's order (each target's prediction does
    not depend on the other targets of the call, so the grouping changes only the time). Why: the traced graph
    cannot group (the counts are data), and one call pads every target's graph to the batch's slots (GAT cost
    V^2). `predictor(batch)` -> {"mean_m", "sigma_m", "rho"} as numpy arrays over the batch's targets."""

    def __init__(self, path, threads: int = 1):
        # Threads go to running groups side by side (one intra-op thread each, onnxruntime releases the GIL):
        # measured faster than splitting each group's small operators over the threads.
        self.session = session(path, 1)
        self.names = [i.name for i in self.session.get_inputs()]
        # The calls run on the predictor's own threads (one pool for its life), which flush denormals: the
        # GAT's tiny edge weights and masked logits underflow exp, and onnxruntime's CPU kernels take several
        # times longer on denormal numbers (measured: the GAT softmax 3.2x; its own set_denormal_as_zero option
        # changed nothing in the released CPU build). The caller's thread is left as it is.
        self.pool = ThreadPoolExecutor(threads, initializer=_flush_denormals)

    def __call__(self, batch: dict) -> dict:
        import numpy as np

        from granp.models.embedding import GAT_GROUP_MIN, GAT_GROUPS

        feed = {n: np.asarray(batch[n]) for n in self.names}
        counts = feed["nbr_mask"].sum(1)
        groups = max(1, min(GAT_GROUPS, len(counts) // GAT_GROUP_MIN))
        split = np.array_split(np.argsort(counts, kind="stable"), groups)
        if "scene" in feed and groups > 1:  # a scene split over groups has its windows encoded in each
            by_scene = self._scene_groups(counts, feed["scene"], len(feed["ctx_mask"]), self.SCENE_GROUPS)
            windows = feed["ctx_mask"].sum(1)
            split = min(split, by_scene, key=lambda s: self._cost(s, counts, feed["scene"], windows))
        # Widest (dearest) group first, for balance when groups run side by side.
        parts = list(self.pool.map(lambda group: self._run(feed, group), split[::-1]))[::-1]
        out = {}
        for k, name in enumerate(OUTPUTS):
            out[name] = np.empty((len(counts), *parts[0][k].shape[1:]), parts[0][k].dtype)
            for group, part in zip(split, parts):
                out[name][group] = part[k]
        return out

    # Relative cost of a group (fitted to OnnxPredictor's times over both ways of grouping, 128 and 512
    # targets of the test set of tests/conftest.py, shipped checkpoint, this 2-core CPU): per target and
    # squared node count of the group, per window encoded, per target and window slot of the group.
    COST = {"node2": 0.68, "window": 1.94, "slot": 1.23}
    SCENE_GROUPS = 6

    @staticmethod
    def _scene_groups(counts, scene, scenes: int, k: int) -> list:
        """Whole scenes sorted by their largest neighbour count, in about k groups of equal targets."""
        import numpy as np

        top = np.zeros(scenes, counts.dtype)
        np.maximum.at(top, scene, counts)
        order = np.lexsort((scene, top[scene]))
        ends = np.flatnonzero(np.diff(np.r_[scene[order], -1]) != 0) + 1  # where each scene's targets end
        at = np.minimum(np.searchsorted(ends, np.arange(1, k) * len(counts) / k), len(ends) - 1)
        cuts = np.unique(ends[at])
        return np.split(order, cuts[cuts < len(counts)])

    def _cost(self, split: list, counts, scene, windows) -> float:
        import numpy as np

        cost = 0.0
        for group in split:
            used = windows[np.unique(scene[group])]
            v = int(counts[group].max()) + 1
            cost += self.COST["node2"] * len(group) * v * v + self.COST["window"] * used.sum()
            cost += self.COST["slot"] * len(group) * used.max()
        return cost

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
        if "scene" in cut:  # only the group's scenes and their used slots: the file encodes every scene it is given
            used, inverse = np.unique(cut["scene"], return_inverse=True)
            cut["scene"] = inverse.astype(np.int64)
            m = max(1, int(feed["ctx_mask"][used].sum(1).max()))
            for name in cut:
                if INPUTS[name][0][0] == "S":
                    cut[name] = feed[name][used, :m]
        return self.session.run(None, cut)


def _flush_denormals() -> None:
    import torch

    torch.set_flush_denormal(True)  # sets this thread's SSE/NEON control register: tiny values become 0


def max_difference(path, net, batch: dict, names: list[str], onnxruntime) -> float:
    """Largest |onnxruntime - PyTorch| over the outputs on `batch`."""
    import numpy as np
    import torch

    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run(None, {n: batch[n].numpy() for n in names})
    with torch.no_grad():
        want = net(*(batch[n] for n in names))
    return float(max(np.abs(g - w.numpy()).max() for g, w in zip(got, want)))
