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


def add_budget_arguments(p: argparse.ArgumentParser, defaults: dict | None = None) -> None:
    """How long to train (granp.training.budget): steps, samples seen, early stopping; whichever comes first.
    `defaults`: granp.training.config.BENCHMARK_BUDGET for benchmark and sweep; None: the config's values (train)."""
    d = defaults or {}

    def said(key: str, otherwise: str) -> str:
        if d.get(key) is not None:
            return f"default {d[key]}"
        return (
            otherwise if defaults is not None else f"default: the config's, else {otherwise.removeprefix('default: ')}"
        )

    g = p.add_argument_group("budget (training stops at whichever limit comes first)")
    g.add_argument("--max-steps", type=positive_int, default=d.get("max_steps"),
                   help=f"stop after this many optimiser steps ({said('max_steps', 'default: no limit')})")  # fmt: skip
    g.add_argument("--max-samples", type=positive_int, default=d.get("max_samples"),
                   help=f"stop once this many training samples were seen ({said('max_samples', 'default: no limit')})")  # fmt: skip
    g.add_argument("--patience", type=positive_int, default=d.get("patience"),
                   help="early stopping: stop after this many validation checks without a better validation figure "
                   f"(the one that selects best.ckpt; {said('patience', 'default: off')})")  # fmt: skip
    g.add_argument("--val-every", dest="val_every_n_samples", type=positive_int, default=d.get("val_every_n_samples"),
                   metavar="SAMPLES", help="validate each time another SAMPLES training samples were seen "
                   f"({said('val_every_n_samples', 'default: at the end of each epoch')})")  # fmt: skip


def budget_options(args: argparse.Namespace) -> dict:
    """The budget options of add_budget_arguments, as TrainConfig keys."""
    return {k: getattr(args, k) for k in ("max_steps", "max_samples", "patience", "val_every_n_samples")}


def seed_list(text: str) -> list[int]:
    """Comma-separated seeds, e.g. 0,1,2."""
    try:
        values = [seed(v) for v in text.split(",") if v.strip()]
    except (ValueError, argparse.ArgumentTypeError):
        raise argparse.ArgumentTypeError(
            f"expected comma-separated seeds in 0 .. 2^32 - 1, e.g. 0,1,2, got '{text}'"
        ) from None
    if not values:
        raise argparse.ArgumentTypeError(f"expected at least one seed, got '{text}'")
    return values


def trainer_options(args: argparse.Namespace) -> dict:
    """The hardware options given on the command line, as TrainConfig overrides."""
    from granp.training.config import TRAINER_KEYS

    return {k: getattr(args, k) for k in TRAINER_KEYS if getattr(args, k) is not None}
