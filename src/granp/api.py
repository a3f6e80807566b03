"""Deprecated: `from granp.api import Predictor` is now `from granp import Predictor`.

Kept for one version. Every public name of `granp` is still found here, with a DeprecationWarning
naming the new spelling when it is used.
"""

from __future__ import annotations

import importlib
import warnings


def __getattr__(name: str):
    granp = importlib.import_module("granp")
    if name not in granp.__all__ or name == "__version__":
        raise AttributeError(f"module 'granp.api' has no attribute '{name}'")
    warnings.warn(
        f"granp.api is deprecated and goes in the next version: use `from granp import {name}`",
        DeprecationWarning,
        stacklevel=2,
    )
    return getattr(granp, name)


def __dir__() -> list[str]:
    return sorted(n for n in importlib.import_module("granp").__all__ if n != "__version__")
