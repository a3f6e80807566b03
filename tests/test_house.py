"""The house: packages import only packages below them, no import cycles between modules, every module
imports on its own, no module over 350 lines unless its docstring says why."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).parents[1] / "src"


def _modules() -> dict[str, Path]:
    mods = {}
    for path in sorted((SRC / "granp").rglob("*.py")):
        name = ".".join(path.relative_to(SRC).with_suffix("").parts)
        mods[name.removesuffix(".__init__")] = path
    return mods


def _imports(path: Path, mods: dict) -> set[str]:
    """granp modules `path` imports anywhere (top level or inside functions)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            targets = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
        elif isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        else:
            continue
        found |= {t for t in targets if t in mods and t != "granp"}
    return found


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of `graph`, or None (depth-first search with a path stack)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(v, path):
        state[v] = 1
        for w in sorted(graph[v]):
            if state.get(w) == 1:
                return path[path.index(w) :] + [w] if w in path else [v, w]
            if w not in state and (found := visit(w, path + [w])):
                return found
        state[v] = 2
        return None

    for v in sorted(graph):
        if v not in state and (found := visit(v, [v])):
            return found
    return None


def test_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycles_between_modules():
    mods = _modules()
    graph = {name: _imports(path, mods) - {name} for name, path in mods.items()}
    assert (
        "granp.plots.common" in graph["granp.plots.cases"]
        and "granp.training.run_folder" in graph["granp.training.train"]
    )
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


# granp's packages from the bottom up: each may import only those before it (and itself). The top-level
# `granp` is the facade (its version and the lazily imported public names) and stands above them all.
LAYERS = (
    "core", "io", "sim", "data", "metrics", "layers", "losses", "models", "analysis", "plots", "training",
    "evaluation", "experiments", "serving", "commands", "cli", "api",
)  # fmt: skip


def _package(module: str) -> str:
    return module.split(".")[1] if module.count(".") >= 1 else ""


def _layer_violations(graph: dict[str, set[str]], layers=LAYERS) -> list[str]:
    rank = {name: i for i, name in enumerate(layers)}
    bad = []
    for module, targets in graph.items():
        if module == "granp":
            continue
        low = rank[_package(module)]
        bad += [f"{module} -> {t}" for t in sorted(targets) if t != "granp" and rank[_package(t)] > low]
    return bad


def test_layer_check_finds_an_upward_import():
    graph = {"granp.core.errors": {"granp.models.cv"}, "granp.models.cv": {"granp.core.errors"}}
    assert _layer_violations(graph) == ["granp.core.errors -> granp.models.cv"]
    assert _layer_violations({"granp.models.cv": {"granp.core.errors"}}) == []


def test_packages_import_only_packages_below_them():
    mods = _modules()
    assert {_package(m) for m in mods if m != "granp"} <= set(LAYERS), "a new package needs its place in LAYERS"
    graph = {name: _imports(path, mods) - {name} for name, path in mods.items()}
    assert _layer_violations(graph) == []


def test_no_module_is_over_350_lines_unless_it_says_why():
    long = []
    for name, path in _modules().items():
        text = path.read_text()
        doc = ast.get_docstring(ast.parse(text)) or ""
        if len(text.splitlines()) > 350 and "over 350 lines" not in doc:
            long.append(f"{name}: {len(text.splitlines())} lines")
    assert long == []


@pytest.mark.slow
def test_every_module_imports_on_its_own():
    # Each module first, with no granp module loaded before it (third-party ones stay loaded, for speed).
    script = (
        "import importlib, sys, traceback\n"
        f"names = {sorted(_modules())!r}\n"
        "bad = []\n"
        "for name in names:\n"
        "    for loaded in [m for m in sys.modules if m == 'granp' or m.startswith('granp.')]:\n"
        "        del sys.modules[loaded]\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "    except Exception as exc:\n"
        "        bad.append(f'{name}: {type(exc).__name__}: {exc}')\n"
        "print('\\n'.join(bad))\n"
        "sys.exit(1 if bad else 0)\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr[-2000:]
