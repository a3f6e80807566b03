"""Copy a training checkpoint without its optimiser and loop state, for shipping.

    python benchmarks/strip_checkpoint.py SRC.ckpt DST.ckpt

What remains loads with `granp evaluate` and `granp.api.Predictor`: weights, buffers,
the stored context set and the hyperparameters.
"""

import sys
from pathlib import Path

import torch

KEEP = ("state_dict", "hyper_parameters", "hparams_name", "pytorch-lightning_version", "epoch", "global_step")


def main() -> None:
    src, dst = Path(sys.argv[1]), Path(sys.argv[2])
    ckpt = torch.load(src, map_location="cpu", weights_only=True)
    dst.parent.mkdir(parents=True, exist_ok=True)
    torch.save({k: ckpt[k] for k in KEEP if k in ckpt}, dst)
    print(f"{dst}: {dst.stat().st_size / 1e6:.2f} MB (from {src.stat().st_size / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
