"""Argument types and argument groups that several `granp` commands share."""

from __future__ import annotations

import argparse
import math


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def positive_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def seed(text: str) -> int:
    value = int(text)
    if not 0 <= value < 2**32:
        raise argparse.ArgumentTypeError(f"must be in 0 .. 2^32 - 1, got {value}")
    return value


def add_trainer_arguments(p: argparse.ArgumentParser) -> None:
    """Lightning's hardware options; each overrides the config's (a YAML `trainer:` section or top-level key)."""
    g = p.add_argument_group("hardware and logging (Lightning's Trainer options; default: the config's, else as named)")
    g.add_argument("--accelerator", default=None, help="cpu, gpu, cuda, mps, tpu or auto (default auto)")
    g.add_argument("--devices", default=None, help="number of devices, -1 (all) or indices such as 0,1 (default auto)")
    g.add_argument("--strategy", default=None, help="auto, ddp, ddp_spawn, fsdp, ... (default auto)")
    g.add_argument("--precision", default=None, help="32-true, 16-mixed, bf16-mixed, 64-true, ... (default 32-true)")
    g.add_argument("--num-workers", type=int, default=None, help="data-loader worker processes (default 0)")
    g.add_argument("--deterministic", action=argparse.BooleanOptionalAction, default=None,
                   help="deterministic algorithms (default on; --no-deterministic may be faster on a GPU)")  # fmt: skip
    g.add_argument("--logger", default=None,
                   help="training curves in RUN_DIR/logs: CSV (default) or TensorBoard (pip install 'granp[tensorboard]')")  # fmt: skip


def trainer_options(args: argparse.Namespace) -> dict:
    """The hardware options given on the command line, as TrainConfig overrides."""
    from granp.config import TRAINER_KEYS

    return {k: getattr(args, k) for k in TRAINER_KEYS if getattr(args, k) is not None}
