"""`granp models`: every registered model, one row each."""

from __future__ import annotations

import argparse

from granp.commands.args import add_json, show


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "List every model granp.models.registry knows: its name (for train --model, evaluate --model cv, benchmark "
        "--models), one line, its packaged configuration (granp/configs/NAME.yaml, or TrainConfig's defaults), "
        "whether it needs training and whether it has a likelihood (S-GAN's NLL is of a Gaussian fitted to its "
        "samples, shown as a dash in tables). Reads nothing; writes only what --json PATH names."
    )
    add_json(p, "the list")


def rows() -> list[dict]:
    """One dict per registered model, in the registry's order."""
    from granp.models.registry import MODELS, description, model_class
    from granp.training.config import packaged_config

    out = []
    for name in MODELS:
        cls, path = model_class(name), packaged_config(name)
        out.append({"name": name, "description": description(name),
                    "config": f"granp/configs/{path.name}" if path is not None else "defaults",
                    "needs_training": bool(cls.needs_training), "has_likelihood": bool(cls.has_likelihood)})  # fmt: skip
    return out


def format_rows(models: list[dict]) -> str:
    head = ("name", "packaged config", "needs training", "has likelihood", "description")
    table = [head] + [(m["name"], m["config"], "yes" if m["needs_training"] else "no",
                       "yes" if m["has_likelihood"] else "no", m["description"]) for m in models]  # fmt: skip
    widths = [max(len(row[i]) for row in table) for i in range(len(head) - 1)]
    return "\n".join("  ".join([*(c.ljust(w) for c, w in zip(row, widths)), row[-1]]) for row in table)


def run(args: argparse.Namespace) -> None:
    models = rows()
    show({"models": models}, args.json, lambda: format_rows(models))
