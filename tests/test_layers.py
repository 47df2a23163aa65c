"""The package's layering (docs/architecture.md), read from the source with ``ast``: no import goes up a
layer, none takes a private name from another module, no two modules import each other, and nothing in
the product imports the lab (``lightgluestick_lab`` sits on top of it).

Every import counts, also the lazy ones inside functions."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "lightgluestick"

#: top-level module or sub-package -> layer (a module may import its own layer and the ones below)
LAYERS = {
    "types": 1, "geometry": 1, "weights": 1, "paths": 1, "licences": 1, "argtypes": 1,
    "options": 1,  # the command-line options several commands take, each declared once
    "durable": 1,  # crash-safe writes, the one-writer lock, disk-full errors: shared by collection and train
    "rotation": 1,  # exact quarter turns of images and of their coordinates, the turn-choice rule
    "utils": 1, "install": 1,  # the official demo's helpers; which distribution owns the import name
    "features": 2, "matching": 2, "io": 2, "viz2d": 2, "viz": 2,
    "lightgluestick": 2,  # the official import path of the matcher (lightgluestick.lightgluestick)
    "lines": 3, "frontend": 3,
    "pipeline": 4, "two_view_pipeline": 4,  # the official TwoViewPipeline conf on the front-end and matcher
    "collection": 5,  # collections compose the front-end and the matcher
    "integrations": 5,  # LIMAP / hloc adapters: the front-end and the matcher in other projects' shapes
    "web": 6,  # the matching page: the pipeline behind a local Gradio page (cli names it, never imports it)
    "cli": 7, "run": 7, "__main__": 8,  # run: the official demo command line
}

def _modules():
    for f in sorted(PKG.rglob("*.py")):
        rel = f.relative_to(PKG.parent).with_suffix("")
        parts = rel.parts
        is_pkg = parts[-1] == "__init__"
        name = ".".join(parts[:-1] if is_pkg else parts)
        yield name, f, is_pkg


MODULES = {name: (f, is_pkg) for name, f, is_pkg in _modules()}


def _imports(name: str):
    """``(target module, imported names, line)`` of every lightgluestick import in module ``name``."""
    f, is_pkg = MODULES[name]
    package = name if is_pkg else name.rsplit(".", 1)[0]
    for node in ast.walk(ast.parse(f.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target != "lightgluestick" and not target.startswith("lightgluestick."):
                continue
            for alias in node.names:  # `from . import viz` imports the module lightgluestick.viz
                sub = f"{target}.{alias.name}"
                if sub in MODULES:
                    yield sub, [], node.lineno
                else:
                    yield target, [alias.name], node.lineno
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name == "lightgluestick" or alias.name.startswith("lightgluestick."):
                    yield alias.name, [], node.lineno


def _stage(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_every_stage_has_a_layer():
    stages = {_stage(m) for m in MODULES} - {""}
    assert stages <= set(LAYERS), sorted(stages - set(LAYERS))


@pytest.mark.parametrize("name", sorted(m for m in MODULES if _stage(m)))
def test_imports_go_down_and_take_no_private_names(name):
    src = _stage(name)
    problems = []
    for target, names, line in _imports(name):
        dst = _stage(target)
        if dst == "" and names == ["__version__"]:  # the version lives in the package root
            continue
        if dst == "":
            problems.append(f"line {line}: imports the package root ({names})")
        elif dst != src and LAYERS[dst] > LAYERS[src]:
            problems.append(f"line {line}: {target} is layer {LAYERS[dst]}, above {src} (layer {LAYERS[src]})")
        for n in names:
            if n.startswith("_") and not n.startswith("__") and target != name:
                problems.append(f"line {line}: private name {n} from {target}")
    assert not problems, "\n".join(problems)


def test_no_import_circles():
    graph = defaultdict(set)
    for name, (_, is_pkg) in MODULES.items():
        if is_pkg:  # package __init__ files only re-export their submodules
            continue
        for target, _, _ in _imports(name):
            if target in MODULES and not MODULES[target][1] and target != name:
                graph[name].add(target)
    cycles = {frozenset({a, b}) for a in graph for b in graph[a] if a in graph.get(b, ())}
    assert not cycles, sorted(map(sorted, cycles))  # no pair, not even lazily
    # longer circles: a depth-first search for a back edge
    state = {}

    def visit(n, stack):
        state[n] = 1
        for m in graph.get(n, ()):
            if state.get(m) == 1:
                raise AssertionError("import circle: " + " -> ".join(stack[stack.index(m):] + [m]))
            if m not in state:
                visit(m, stack + [m])
        state[n] = 2

    for n in list(graph):
        if n not in state:
            visit(n, [n])


LAB_NAME = "lightgluestick_lab"


def _lab_mentions(f: Path):
    """Lines of ``f`` that import the lab or name it in a string (``importlib.import_module("lightgluestick_lab...")``)."""
    tree = ast.parse(f.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == LAB_NAME:
            yield node.lineno
        elif isinstance(node, ast.Import) and any(a.name.split(".")[0] == LAB_NAME for a in node.names):
            yield node.lineno
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value.startswith(LAB_NAME + "."):
            yield node.lineno


def test_the_product_never_imports_the_lab():
    found = [f"{f.relative_to(PKG.parent)}:{line}" for f, _ in MODULES.values() for line in _lab_mentions(f)]
    assert not found, found


def test_the_product_holds_no_research_stage():
    for stage in ("train", "eval", "bench", "gt"):
        assert not (PKG / stage).exists(), f"lightgluestick/{stage} belongs to lightgluestick_lab"
