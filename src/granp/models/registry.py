"""Model names to classes and their option dataclasses; the one place a new model is added.

Names are hyphenated (`slstm-ar`). A name a model had before is an alias: it still resolves, with
one deprecation line on stderr per process, so that old checkpoints and configs (whose `model:`
says `slstm_ar`) load. This module imports no model code until a class is asked for, so the
command line can list the names in its help without loading torch.
"""

from __future__ import annotations

import importlib
import sys
from dataclasses import fields

from granp.core.errors import GranpError

# name -> (module, class, one line), in the order `granp models` lists them.
MODELS = {
    "granp": ("granp.models.granp", "GRANP",
              "GRANP with this project's defaults (see docs/model.md)"),
    "granp-paper": ("granp.models.granp_paper", "GRANPPaper",
                    "GRANP as the paper reads: paper context, absolute per-step decoding, the ELBO alone"),
    "slstm": ("granp.models.slstm", "SLSTM",
              "S-LSTM: CS-LSTM's encoder-decoder with fully connected social pooling, one Gaussian per step"),
    "slstm-ar": ("granp.models.slstm_ar", "SLSTMAR",
                 "Social LSTM as Alahi et al. built it: autoregressive, fed its own predictions"),
    "cslstm": ("granp.models.cslstm", "CSLSTM",
               "CS-LSTM: convolutional social pooling, a manoeuvre-based mixture of 6 Gaussians"),
    "nlslstm": ("granp.models.nlslstm", "NLSLSTM",
                "NLS-LSTM: non-local social pooling, attention over the occupied cells of the grid"),
    "pip": ("granp.models.pip", "PiP",
            "PiP: planning-informed prediction, conditioned on an ego vehicle's planned future"),
    "sgan": ("granp.models.sgan", "SGAN",
             "S-GAN: Social GAN, adversarial training with a variety loss; samples, no likelihood"),
    "cv": ("granp.models.cv", "ConstantVelocity",
           "constant velocity: the last history step extrapolated, a spread per horizon fitted on the training split"),
}  # fmt: skip

# Names models had before; each still resolves to its model (with a deprecation line).
ALIASES = {"slstm_ar": "slstm-ar"}

_warned: set[str] = set()


def names() -> tuple[str, ...]:
    """Every registered model name, in the order `granp models` lists them."""
    return tuple(MODELS)


def canonical_name(name: str) -> str:
    """`name` itself, or the model an old alias names (one deprecation line on stderr per process and alias)."""
    if name in ALIASES:
        new = ALIASES[name]
        if name not in _warned:
            _warned.add(name)
            print(f"granp: model name '{name}' is deprecated, use '{new}'", file=sys.stderr)
        return new
    return name


def description(name: str) -> str:
    """The model's one line."""
    return MODELS[canonical_name(name)][2]


def _load(name: str):
    module, cls, _ = MODELS[name]
    return getattr(importlib.import_module(module), cls)


def _models() -> dict:
    """Every registered name -> its class (imports every model)."""
    return {name: _load(name) for name in MODELS}


def model_class(name: str):
    name = canonical_name(name)
    if name not in MODELS:
        raise GranpError(f"unknown model '{name}' (expected one of {', '.join(sorted(MODELS))})")
    return _load(name)


def saved_options(name: str, values: dict) -> dict:
    """A checkpoint's (or a saved config's) options: those it lists, and every option added since at the
    value it then had (the Options class's SAVED_BEFORE), not today's default. A training config lists
    every option (TrainConfig resolves them), so this leaves it as it is."""
    return {**getattr(model_class(name).Options, "SAVED_BEFORE", {}), **values}


def model_options(name: str, values: dict):
    name = canonical_name(name)
    cls = model_class(name).Options
    try:
        values = getattr(cls, "upgrade", dict)(values)  # options renamed since older configs and checkpoints
    except GranpError as exc:
        raise GranpError(f"model '{name}': {exc}") from None
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise GranpError(f"model '{name}' has no option '{unknown[0]}' (known: {', '.join(sorted(known))})")
    try:
        return cls(**values)  # an option dataclass checks its own values (granp.core.options)
    except GranpError as exc:
        raise GranpError(f"model '{name}': {exc}") from None


def build_model(name: str, options, stats: dict, protocol):
    """A model as the harness builds it: with what it is given from outside (GRANP: its context source)."""
    cls = model_class(name)
    if cls.takes_context_source:
        from granp.data.context import context_source

        return cls(options, stats, protocol, context_source(options, protocol))
    return cls(options, stats, protocol)
