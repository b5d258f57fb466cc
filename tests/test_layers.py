"""The package imports in layers (docs/code-layout.md): no module imports one of a higher layer,
in-function imports included, and every module has a layer (a new one must be placed)."""

from __future__ import annotations

import ast
from pathlib import Path

import prbench

ROOT = Path(prbench.__file__).parent

#: docs/code-layout.md, top to bottom: a module may import its own layer and the ones before it
LAYERS = [
    ("foundations", {"errors", "atomic", "paths", "progress", "_filelock", "_streams", "numerics"}),
    ("registries", {"registry", "cards", "plugins", "catalog", "specs"}),
    ("data", {"data"}),
    ("networks and losses", {"nn", "models", "losses", "mining", "weights", "tfbundle", "tfimport"}),
    ("training and evaluation", {"train", "embed", "evaluate"}),
    ("experiments", {"store", "provenance", "experiment", "estimates", "runner", "tables", "regress", "launch", "_slurm", "_jobs"}),
    ("command line", {"cli", "commands"}),
]


def layer_of(module: str) -> int | None:
    parts = module.split(".")
    if parts[0] != "prbench" or len(parts) == 1:
        return None
    return next((i for i, (_, tops) in enumerate(LAYERS) if parts[1] in tops), None)   # None: unplaced


def imports(path: Path) -> list[tuple[str, int]]:
    """Every prbench module ``path`` imports (module level and in functions), with the line."""
    package = list(path.relative_to(ROOT.parent).parts[:-1])   # what a relative import starts from
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - (node.level - 1)]
                if node.module:
                    out.append((".".join(base + [node.module]), node.lineno))
                else:
                    out += [(".".join(base + [a.name]), node.lineno) for a in node.names]
            elif node.module and node.module.startswith("prbench"):
                out.append((node.module, node.lineno))
        elif isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names if a.name.startswith("prbench")]
    return out


def test_every_module_has_a_layer():
    tops = {p.relative_to(ROOT).parts[0].removesuffix(".py") for p in ROOT.rglob("*.py")} - {"__init__"}
    placed = set().union(*(t for _, t in LAYERS))
    assert sorted(tops - placed) == [], "place these in a layer (docs/code-layout.md and LAYERS here)"


def test_no_module_imports_a_higher_layer():
    upward = []
    for path in sorted(ROOT.rglob("*.py")):
        if path == ROOT / "__init__.py":
            continue   # the package's top level re-exports the public API of every layer
        module = ".".join(path.relative_to(ROOT.parent).with_suffix("").parts).removesuffix(".__init__")
        mine = layer_of(module)
        for target, line in imports(path):
            theirs = layer_of(target)
            if theirs is not None and mine is not None and theirs > mine:
                upward.append(f"{module} ({LAYERS[mine][0]}) imports {target} ({LAYERS[theirs][0]}), line {line}")
    assert upward == []
