"""A benchmark's plan: the request checked, and each model's training configuration per seed."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

from granp.core.errors import GranpError
from granp.training.budget import BUDGET_ARGS, full_budget
from granp.training.config import PACKAGED_CONFIGS, TrainConfig, read_yaml_mapping

# The command line's way to point every model at another folder of configurations.
CONFIG_ENV = "GRANP_BENCHMARK_CONFIGS"


def check_request(models: list[str], seeds: list[int], ckpt_dir) -> dict:
    """The model classes of `models`, once the request is consistent: each model and seed once, at least one
    of each, one seed with a --ckpt-dir that has no seed folders; an unknown model name fails here, before any
    training."""
    from granp.models.registry import model_class

    if not models:
        raise GranpError("no models to benchmark")
    for what, items in (("model", models), ("seed", seeds)):
        if len(set(items)) != len(items):
            raise GranpError(f"a {what} is listed twice: {', '.join(map(str, items))}")
    if not seeds:
        raise GranpError("no seeds")
    if ckpt_dir is not None and len(seeds) > 1 and not _seed_folders(Path(ckpt_dir)):
        raise GranpError(f"{ckpt_dir}: no seedS folders, so one checkpoint per model (NAME.ckpt): give one seed")
    return {name: model_class(name) for name in models}


def _seed_folders(ckpt_dir: Path) -> bool:
    return any(p.is_dir() and p.name[4:].isdigit() for p in ckpt_dir.glob("seed*"))


def shipped_checkpoint(ckpt_dir: str | Path, name: str, seed: int) -> Path:
    """The checkpoint of `name` and `seed` in a --ckpt-dir: DIR/seedS/NAME.ckpt (one folder per seed, as
    checkpoints/table1 ships them), or DIR/NAME.ckpt in a folder without seed folders (one seed)."""
    ckpt_dir = Path(ckpt_dir)
    ckpt = ckpt_dir / f"seed{seed}" / f"{name}.ckpt" if _seed_folders(ckpt_dir) else ckpt_dir / f"{name}.ckpt"
    if not ckpt.exists():
        raise GranpError(f"{ckpt}: checkpoint not found (--ckpt-dir needs NAME.ckpt for every trained model and seed)")
    return ckpt


def read_overrides(path: str | Path | None) -> dict:
    """model name -> {training option: value, options: {...}} from a YAML file; budget keys are refused
    (the budget is the same for every model)."""
    if path is None:
        return {}
    from granp.models.registry import model_class

    path = Path(path)
    loaded = read_yaml_mapping(path, "overrides file")
    if not all(isinstance(v, dict) for v in loaded.values()):
        raise GranpError(f"{path}: expected a mapping of model name -> mapping of options")
    for name, values in loaded.items():
        bad = sorted(set(values) & {*BUDGET_ARGS, "seed", "model"})
        if bad:
            raise GranpError(
                f"{path}: {name}: option '{bad[0]}' cannot be overridden (the benchmark sets it for every model)"
            )
        try:
            model_class(name)
        except GranpError as exc:
            raise GranpError(f"{path}: {exc}") from None
    return loaded


def model_config(name: str, seed: int, budget: dict | None = None, configs: str | Path | None = None,
                 trainer: dict | None = None, overrides: dict | None = None) -> tuple[TrainConfig, Path | None]:  # fmt: skip
    """The training configuration of `name` and the YAML file it came from (None: defaults), with the
    benchmark's budget and seed; `trainer` (hardware options, see granp.training.config.TRAINER_KEYS) and
    `overrides` (this model's entry of read_overrides) change the file's."""
    folders = [Path(f) for f in (configs, os.environ.get(CONFIG_ENV)) if f] + [PACKAGED_CONFIGS]
    path = next((f / f"{name}.yaml" for f in folders if (f / f"{name}.yaml").exists()), None)
    over = dict(overrides or {})
    options = over.pop("options", None)
    cfg = TrainConfig.load(path, options=options, seed=seed, model=None if path else name, **over, **(trainer or {}))
    if cfg.model != name:
        raise GranpError(f"{path}: a configuration of model '{cfg.model}', not '{name}'")
    return replace(cfg, **full_budget(budget)), path
