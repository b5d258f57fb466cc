"""The package imports in layers (docs/code-layout.md): no module imports one of a higher layer,
in-function imports included, no two modules import each other however far round (the import
graph is a DAG, so every module has a place below all it uses), and every module has a layer (a
new one must be placed)."""

from __future__ import annotations

import ast
from pathlib import Path

import prbench

ROOT = Path(prbench.__file__).parent

#: docs/code-layout.md, top to bottom: a module may import its own layer and the ones before it
LAYERS = [
    ("foundations", {"_moved", "errors", "atomic", "paths", "progress", "_filelock", "_streams", "numerics", "cuda_mode"}),
    ("registries", {"registry", "cards", "plugins", "catalog", "specs"}),
    ("data", {"data"}),
    ("networks and losses", {"nn", "models", "contracts", "losses", "mining", "weights", "tfbundle", "tfimport"}),
    ("training and evaluation", {"train", "embed", "outcomes", "evaluate", "intervals"}),
    ("experiments", {"store", "provenance", "experiment", "estimates", "baselines", "runner", "robust", "tables", "comparisons", "figures", "regress", "launch", "_slurm", "_jobs", "gpucheck"}),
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


def import_graph() -> dict[str, set[str]]:
    """module -> the prbench modules it imports (module level, in functions and under
    TYPE_CHECKING: a static drawing of the package), ``from x import name`` read as module ``x``."""
    modules = {".".join(p.relative_to(ROOT.parent).with_suffix("").parts).removesuffix(".__init__"): p
               for p in sorted(ROOT.rglob("*.py"))}
    graph: dict[str, set[str]] = {}
    for module, path in modules.items():
        if module == "prbench":
            continue   # the top level re-exports the public API of every layer, lazily by name
        graph[module] = set()
        for target, _ in imports(path):
            while target and target not in modules:   # prbench.data.sets.TrainingSet -> prbench.data.sets
                target = target.rpartition(".")[0]
            if target and target not in (module, "prbench"):
                graph[module].add(target)
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_two_modules_import_each_other():
    graph = import_graph()
    found = circles(graph)
    arrows = [f"{a} -> {b}" for c in found for a in c for b in sorted(graph[a]) if b in c]
    assert found == [], "import circles (break them: move the shared part down, or pass it in): " + "; ".join(arrows)


def test_the_circle_check_finds_a_circle():
    """The check above on a drawing with a circle planted (a -> b -> c -> a) and one without."""
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": {"c"}, "c": set()}) == []
