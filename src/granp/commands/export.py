"""`granp export`: a trained model as one self-contained ONNX file (onnxruntime runs it)."""

from __future__ import annotations

import argparse

from granp.commands.args import add_ckpt, add_out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Write a trained model to one ONNX file: weights, normalisation and (GRANP with paper context) the "
        "checkpoint's encoded context set inside; with scene context the scene's windows are inputs. Inputs, "
        "outputs, shapes and units: docs/export.md. The model is traced on the CPU (the file runs anywhere "
        "onnxruntime does), so this command takes no --accelerator; the file is checked with onnxruntime against "
        "PyTorch before it is written (needs the extra granp[export]). Reads --ckpt FILE; writes --out FILE."
    )
    add_ckpt(p, "checkpoint of a trained model: any model exports; the checkpoint records which")
    add_out(p, "the ONNX file to write, e.g. model.onnx", metavar="FILE")


def run(args: argparse.Namespace) -> None:
    from granp.serving.export import export_onnx

    result = export_onnx(args.ckpt, args.out)
    print(f"wrote {result['out']}: {result['model']}, inputs {', '.join(result['inputs'])}; outputs "
          f"{', '.join(result['outputs'])}; onnxruntime vs PyTorch on a check batch: max |difference| "
          f"{result['max_abs_diff']:.1e}")  # fmt: skip
