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

from granp.errors import GranpError


@dataclass
class TrainConfig:
    model: str = "granp"
    # optimisation (paper: Adam, learning rate 5e-4)
    lr: float = 5e-4
    batch_size: int = 128  # target samples per batch
    max_epochs: int = 100
    max_minutes: float | None = None
    seed: int = 0
    grad_clip: float = 5.0
    init: str | None = None  # checkpoint whose weights start the run (granp train --init; see training/init.py)
    # hardware (Lightning's options)
    accelerator: str = "auto"
    devices: str | int = "auto"
    num_workers: int = 0
    options: dict = field(default_factory=dict)

    def __post_init__(self):
        from granp.models.registry import model_options

        # Resolve the model's options now, so the saved config lists every value used.
        self.options = asdict(model_options(self.model, self.options))

    @classmethod
    def load(cls, path: str | Path | None = None, options: dict | None = None, **overrides) -> "TrainConfig":
        values: dict = {}
        if path is not None:
            path = Path(path)
            if not path.exists():
                raise GranpError(f"{path}: config file not found")
            loaded = yaml.safe_load(path.read_text()) or {}
            if not isinstance(loaded, dict):
                raise GranpError(f"{path}: expected a mapping of option: value")
            values.update(loaded)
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

    def save(self, path: Path) -> None:
        from granp.atomic import atomic_path

        with atomic_path(path) as tmp:
            tmp.write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))
