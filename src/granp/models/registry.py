"""Model names to classes and their option dataclasses; the one place a new model is added."""

from __future__ import annotations

from dataclasses import fields

from granp.core.errors import GranpError


def _models() -> dict:
    from granp.models.cslstm import CSLSTM
    from granp.models.cv import ConstantVelocity
    from granp.models.granp import GRANP
    from granp.models.granp_paper import GRANPPaper
    from granp.models.nlslstm import NLSLSTM
    from granp.models.pip import PiP
    from granp.models.sgan import SGAN
    from granp.models.slstm import SLSTM
    from granp.models.slstm_ar import SLSTMAR

    return {
        "cv": ConstantVelocity,
        "granp": GRANP,
        "granp-paper": GRANPPaper,
        "slstm": SLSTM,
        "slstm_ar": SLSTMAR,
        "cslstm": CSLSTM,
        "nlslstm": NLSLSTM,
        "pip": PiP,
        "sgan": SGAN,
    }


def model_class(name: str):
    models = _models()
    if name not in models:
        raise GranpError(f"unknown model '{name}' (expected one of {', '.join(sorted(models))})")
    return models[name]


def saved_options(name: str, values: dict) -> dict:
    """A checkpoint's (or a saved config's) options: those it lists, and every option added since at the
    value it then had (the Options class's SAVED_BEFORE), not today's default. A training config lists
    every option (TrainConfig resolves them), so this leaves it as it is."""
    return {**getattr(model_class(name).Options, "SAVED_BEFORE", {}), **values}


def model_options(name: str, values: dict):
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
