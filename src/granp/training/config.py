"""Run configuration: training options plus the chosen model's own options.

    model: granp
    lr: 0.0005
    batch_size: 128
    options:        # the model's options (granp: see GranpOptions in granp/models/granp.py)
      hidden: 64

Defaults come from the paper; a YAML file overrides them, the command line overrides both.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import yaml

from granp.core.errors import GranpError
from granp.core.options import check_types, require

# The paper's settings of every model that has a config of its own (NAME.yaml); shipped inside the package.
PACKAGED_CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def read_yaml_mapping(path: Path, what: str = "config file") -> dict:
    """A YAML file's top-level mapping ({} for an empty file), with one-line errors naming the file."""
    if not path.is_file():
        raise GranpError(f"{path}: {what} not found")
    try:
        loaded = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise GranpError(f"{path}: not valid YAML ({' '.join(str(exc).split())})") from None
    except UnicodeDecodeError:
        raise GranpError(f"{path}: not a text file") from None
    if not isinstance(loaded, dict):
        raise GranpError(f"{path}: expected a mapping of {'option: value' if what == 'config file' else 'name: value'}")
    return loaded


def packaged_config(model: str) -> Path | None:
    """The packaged configuration of `model` (granp/configs/NAME.yaml), or None: the model has none and
    trains with TrainConfig's defaults."""
    path = PACKAGED_CONFIGS / f"{model}.yaml"
    return path if path.is_file() else None


@dataclass
class TrainConfig:
    model: str = "granp"
    # optimisation (paper: Adam, learning rate 5e-4)
    lr: float = 5e-4
    batch_size: int = 128  # target samples per batch
    max_epochs: int | None = 100  # None: no limit in epochs (the benchmark's budgets are steps and samples)
    max_steps: int | None = None  # optimiser steps; with max_epochs, whichever comes first
    max_samples: int | None = None  # training target samples seen; stops at the step that reaches it
    max_minutes: float | None = None
    # Early stopping: stop after `patience` validation checks without a better monitored value (None: off);
    # validation each time another `val_every_n_samples` training samples were seen (None: at each epoch's end).
    patience: int | None = None
    val_every_n_samples: int | None = None
    seed: int = 0
    checkpoint_every_n_steps: int = 200  # resume point (checkpoints/last.ckpt), besides every epoch's end
    grad_clip: float = 5.0
    # Exponential moving average of the weights (Lightning's EMAWeightAveraging), updated after every optimiser
    # step: validation, best.ckpt and evaluation use the average; None: off (the paper trains without one).
    ema_decay: float | None = None
    # Share of each recording's training vehicles (the last to appear) held out of training; after training,
    # the spread is stretched per future step to cover 0.95 of their samples (granp.training.spread_scale). 0: off.
    spread_holdout: float = 0.0
    init: str | None = None  # checkpoint whose weights start the run (granp train --init; see training/init.py)
    # hardware: Lightning's Trainer options (also from a `trainer:` section; see TRAINER_KEYS)
    accelerator: str = "auto"
    devices: str | int = "auto"
    strategy: str = "auto"
    precision: str | int = "32-true"
    deterministic: bool = True
    num_workers: int = 0
    logger: str = "csv"  # training curves in RUN_DIR/logs: csv, or tensorboard (the optional extra granp[tensorboard])
    options: dict = field(default_factory=dict)

    def __post_init__(self):
        from granp.models.registry import model_class, model_options

        check_types(self)
        for name, ok, need in (
            ("lr", self.lr > 0, "positive"),
            ("batch_size", self.batch_size >= 1, "at least 1"),
            ("max_epochs", self.max_epochs is None or self.max_epochs >= 1, "at least 1"),
            ("max_steps", self.max_steps is None or self.max_steps >= 1, "at least 1"),
            ("max_samples", self.max_samples is None or self.max_samples >= 1, "at least 1"),
            ("max_minutes", self.max_minutes is None or self.max_minutes > 0, "positive"),
            ("patience", self.patience is None or self.patience >= 1, "at least 1"),
            ("val_every_n_samples", self.val_every_n_samples is None or self.val_every_n_samples >= 1, "at least 1"),
            ("seed", 0 <= self.seed < 2**32, "in 0 .. 2^32 - 1"),
            ("checkpoint_every_n_steps", self.checkpoint_every_n_steps >= 1, "at least 1"),
            ("grad_clip", self.grad_clip >= 0, "0 (off) or positive"),
            ("ema_decay", self.ema_decay is None or 0 < self.ema_decay < 1, "in (0, 1), or null (off)"),
            ("spread_holdout", 0 <= self.spread_holdout <= 0.5, "in 0 (off) .. 0.5"),
            ("num_workers", self.num_workers >= 0, "0 or positive"),
        ):
            require(self, name, ok, need)
        check_trainer_options(self)
        if not isinstance(self.options, dict):
            raise GranpError(f"option 'options': expected a mapping of the model's options, got {self.options!r}")
        if not model_class(self.model).needs_training:
            raise GranpError(f"option 'model': '{self.model}' is not trained (granp evaluate --model {self.model} fits it "
                             "on the evaluated data's training split)")  # fmt: skip
        if self.spread_holdout and not model_class(self.model).has_likelihood:
            raise GranpError(
                f"option 'spread_holdout': {self.model} predicts no likelihood whose spread could be scaled"
            )
        # Resolve the model's options now, so the saved config lists every value used.
        self.options = asdict(model_options(self.model, self.options))

    @classmethod
    def load(cls, path: str | Path | None = None, options: dict | None = None, **overrides) -> TrainConfig:
        values: dict = {}
        if path is not None:
            path = Path(path)
            values.update(_flatten_trainer(read_yaml_mapping(path), path))
        values.update({k: v for k, v in overrides.items() if v is not None})
        if options:
            values["options"] = {**values.get("options", {}), **options}
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise GranpError(f"{path or 'config'}: unknown option '{unknown[0]}' (known: {', '.join(sorted(known))})")
        try:
            return cls(**values)
        except GranpError as exc:
            raise GranpError(f"{path or 'config'}: {exc}") from None

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def budget(self) -> dict:
        return {k: getattr(self, k) for k in BUDGET_KEYS}

    def save(self, path: Path) -> None:
        from granp.core.atomic import atomic_path

        with atomic_path(path) as tmp:
            tmp.write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))


# How long to train; a resumed run may change them (a finished run is reused only with the same).
BUDGET_KEYS = ("max_epochs", "max_steps", "max_samples", "max_minutes", "patience")
# `granp benchmark` and `granp sweep`: the budget every run gets unless told otherwise (granp.training.budget).
BENCHMARK_BUDGET = {"max_steps": None, "max_samples": 200_000, "patience": 5, "val_every_n_samples": 20_000}
# Options that go to Lightning's Trainer (and the data loaders); a YAML file may group them under `trainer:`.
TRAINER_KEYS = ("accelerator", "devices", "strategy", "precision", "deterministic", "num_workers", "logger")
LOGGERS = ("csv", "tensorboard")


def _flatten_trainer(loaded: dict, path: Path) -> dict:
    """A config file's mapping with its `trainer:` section merged into the top level."""
    if "trainer" not in loaded:
        return loaded
    values, section = dict(loaded), loaded["trainer"]
    del values["trainer"]
    if not isinstance(section, dict):
        raise GranpError(f"{path}: option 'trainer': expected a mapping of {', '.join(TRAINER_KEYS)}, got {section!r}")
    for key in section:
        if key not in TRAINER_KEYS:
            raise GranpError(f"{path}: unknown option 'trainer.{key}' (known: {', '.join(TRAINER_KEYS)})")
        if key in values:
            raise GranpError(f"{path}: option '{key}' is given both at the top level and under 'trainer:'")
    return {**values, **section}


def check_trainer_options(cfg) -> None:
    """Names Lightning knows, checked here so a bad value fails before anything is written.

    Whether the machine has the accelerator, or the strategy fits it, is Lightning's to
    say when the Trainer is built (granp.training.train.make_trainer), also before writing.
    """
    import typing

    from lightning.fabric.connector import _PRECISION_INPUT_STR, _PRECISION_INPUT_STR_ALIAS
    from lightning.pytorch.accelerators import AcceleratorRegistry
    from lightning.pytorch.strategies import StrategyRegistry

    def one_of(name: str, value, allowed) -> None:
        if value not in allowed:
            raise GranpError(f"option '{name}': unknown value {value!r} (expected one of {', '.join(allowed)})")

    one_of("logger", cfg.logger, LOGGERS)
    one_of("accelerator", cfg.accelerator, ["auto", "gpu", *sorted(AcceleratorRegistry.available_accelerators())])
    one_of("strategy", cfg.strategy, ["auto", *StrategyRegistry.available_strategies()])
    cfg.precision = str(cfg.precision)  # YAML and Lightning's docs write 32, 16 as numbers
    one_of(
        "precision",
        cfg.precision,
        [*typing.get_args(_PRECISION_INPUT_STR_ALIAS), *typing.get_args(_PRECISION_INPUT_STR)],
    )
    devices = cfg.devices
    if isinstance(devices, str) and devices != "auto":
        try:  # "2" (a count), "0,1" (device indices) or "-1" (all)
            parts = [int(v) for v in devices.split(",") if v.strip()]
        except ValueError:
            parts = []
        if not parts or (len(parts) == 1 and parts[0] < -1) or (len(parts) > 1 and min(parts) < 0):
            raise GranpError(
                f"option 'devices': expected auto, a number of devices, -1 (all) or indices such as 0,1, got {devices!r}"
            )
        if "," not in devices:
            cfg.devices = parts[0]
    if isinstance(cfg.devices, int) and (cfg.devices == 0 or cfg.devices < -1):
        raise GranpError(f"option 'devices': must be at least 1 or -1 (all), got {cfg.devices}")
