"""Checks of option dataclasses (training options, each model's options), one line per bad value.

An option dataclass calls them in its __post_init__: `check_types` first (so the range
checks compare numbers), then `at_least`, `positive` and `require` for its own rules.
Each raises GranpError naming the option, the rule and the value."""

from __future__ import annotations

import math
from dataclasses import fields

from granp.core.errors import GranpError


def _matches(value, annotation: str):
    """(ok, value) for one annotation such as "int", "float | None", "str | int"; unknown ones pass."""
    for alt in (a.strip() for a in annotation.split("|")):
        if alt == "None" and value is None:
            return True, value
        if alt == "bool" and isinstance(value, bool):
            return True, value
        if alt == "int" and isinstance(value, int) and not isinstance(value, bool):
            return True, value
        if alt == "float":
            if isinstance(value, str):  # YAML 1.1 reads 5e-4 (no dot) as a string
                try:
                    value = float(value)
                except ValueError:
                    continue
            if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
                return True, float(value)
        if alt == "str" and isinstance(value, str):
            return True, value
        if alt not in ("None", "bool", "int", "float", "str"):
            return True, value
    return False, value


def check_types(obj) -> None:
    """Each field of a dataclass instance has a value of its annotated type (floats finite)."""
    for f in fields(obj):
        ok, value = _matches(getattr(obj, f.name), str(f.type))
        if not ok:
            names = {"float": "finite number", "None": "null"}
            kind = " or ".join(names.get(a.strip(), a.strip()) for a in str(f.type).split("|"))
            raise GranpError(f"option '{f.name}': expected {kind}, got {getattr(obj, f.name)!r}")
        object.__setattr__(obj, f.name, value)


def require(obj, name: str, ok: bool, need: str) -> None:
    """One line naming the option when `ok` is false: option 'NAME': must be NEED, got VALUE."""
    if not ok:
        raise GranpError(f"option '{name}': must be {need}, got {getattr(obj, name)!r}")


def at_least(obj, minimum: int, *names: str) -> None:
    """Each named option of `obj` is at least `minimum` (sizes, counts, epochs)."""
    for name in names:
        require(obj, name, getattr(obj, name) >= minimum, f"at least {minimum}")


def positive(obj, *names: str) -> None:
    """Each named option of `obj` is above 0 (widths, floors, durations)."""
    for name in names:
        require(obj, name, getattr(obj, name) > 0, "positive")
