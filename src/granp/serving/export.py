"""`granp export`: a trained model as one self-contained ONNX file that onnxruntime runs.

The file holds the weights, the normalisation and, for GRANP with paper context, the
encoded context set of the checkpoint (baked in as constants). With scene context the
scene's windows are inputs. Inputs are the tensors of a prepared batch
(granp.data.prepared.SampleSet.batch; scene context: granp.data.scenes.SceneSet),
in the travel frame, metres, m/s, m/s^2, relative to each target's position at t; the
model reads only some of them, and the file takes exactly those (granp.serving.onnx_schema.INPUTS, in that order).
Outputs: the bivariate Gaussian per future step (OUTPUTS), or a mixture's parameters
(MIXTURE_OUTPUTS). granp.serving.onnx_runtime runs a file.
"""

from __future__ import annotations

import json
from pathlib import Path

from granp.core.errors import GranpError
from granp.serving.onnx_schema import (
    CHECK_SIZES,
    INPUTS,
    MIXTURE_OUTPUTS,
    OUTPUTS,
    TRACE_SIZES,
    example_batch,
    output_values,
)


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
            batch = dict(zip(names, xs))
            if "noise" in batch:  # S-GAN: the Gaussian fitted to the futures generated from the given noise
                samples = self.model.sample(batch, len(batch["noise"]), noise=batch["noise"])
                pred = self.model.fit_gaussian(samples)
                return pred.mean, pred.sigma, pred.rho
            return output_values(self.model.predict(batch))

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
    from granp.core.atomic import atomic_path
    from granp.core.protocol import Protocol
    from granp.training.checkpoints import load_checkpoint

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
    trace, check = example_batch(protocol, TRACE_SIZES), example_batch(protocol, CHECK_SIZES, seed=1)
    probe = _ReadKeys(trace)
    try:
        with torch.no_grad():
            pred = model.predict(probe)  # also encodes and caches a stored context set: the export bakes it in
    except KeyError as exc:
        raise GranpError(
            f"{ckpt}: a {kind} model reads '{exc.args[0]}', which granp export does not provide as an input"
        ) from None
    from granp.core.distributions import GaussianMixture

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
        diff, excess = max_difference(tmp, net, check, names, onnxruntime)
        if not excess <= ATOL:
            raise GranpError(
                f"{ckpt}: the ONNX model differs from PyTorch by {diff:.2g} on a check batch (more than "
                f"{ATOL:g} + {RTOL:g} x |value|); nothing written"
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


# How far onnxruntime may be from PyTorch: float32 through other kernels rounds each operation at about
# 1e-7 of its value, and positions of up to 200 m pass through dozens of them, so a mean 60 m ahead may
# differ by 1e-4 m; a fixed bound alone would refuse sound files whose targets travel far.
ATOL, RTOL = 1e-4, 1e-5


def max_difference(path, net, batch: dict, names: list[str], onnxruntime) -> tuple[float, float]:
    """Largest |onnxruntime - PyTorch| over the outputs on `batch`, and the largest of |onnxruntime - PyTorch|
    less RTOL x |PyTorch| (what ATOL bounds)."""
    import torch

    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run(None, {n: batch[n].numpy() for n in names})
    with torch.no_grad():
        want = net(*(batch[n] for n in names))
    return compare(got, [w.numpy() for w in want])


def compare(got: list, want: list) -> tuple[float, float]:
    """Over pairs of arrays: the largest |got - want|, and the largest |got - want| - RTOL x |want|."""
    import numpy as np

    diff = float(max(np.abs(g - w).max() for g, w in zip(got, want, strict=True)))
    return diff, float(max((np.abs(g - w) - RTOL * np.abs(w)).max() for g, w in zip(got, want, strict=True)))
