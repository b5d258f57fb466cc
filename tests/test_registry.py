"""Registries: decorator and call registration, aliases, duplicates, globbing, errors."""

import subprocess
import sys

import pytest

from prbench.errors import UnknownNameError
from prbench.catalog import DATASETS
from prbench.registry import Registry, RegistryError


def make():
    return Registry("widget", builtins=())


def test_register_as_decorator_and_call_with_aliases():
    reg = make()

    @reg.register("hphn_quadruplet", aliases=["hphn", "HPHN-Quadruplet-Loss"])
    def hphn():
        return "h"

    reg.register("triplet", lambda: "t")

    @reg.register
    def lazy_triplet():
        return "lt"

    assert reg.get("HPHN") is hphn
    assert reg.get("hphn-quadruplet") is hphn  # '-' and '_' are one
    assert reg.canonical("hphn_quadruplet_loss") == "hphn_quadruplet"
    assert reg.get("triplet")() == "t"
    assert reg.get("lazy-triplet")() == "lt"
    assert "Triplet" in reg and "quadruplet" not in reg


def test_duplicate_refused_naming_the_first():
    reg = make()
    reg.register("soe", object(), aliases=["soe-net"])
    with pytest.raises(RegistryError, match="already registered as 'soe'"):
        reg.register("soe_net", object())
    with pytest.raises(RegistryError, match="already registered"):
        reg.register("other", object(), aliases=["SOE"])


def test_glob_listing_is_natural_sorted():
    reg = make()
    for n in ["run10", "run2", "pn_vlad_soe", "pn_vlad", "pn_vlad_s", "soe"]:
        reg.register(n, object())
    assert reg.names() == ["pn_vlad", "pn_vlad_s", "pn_vlad_soe", "run2", "run10", "soe"]
    assert reg.names("pn_vlad*") == ["pn_vlad", "pn_vlad_s", "pn_vlad_soe"]
    assert reg.names(["run*", "soe"]) == ["run2", "run10", "soe"]


def test_unknown_name_lists_choices_and_close_match():
    reg = make()
    for n in ["pcan", "soe", "pn_vlad"]:
        reg.register(n, object())
    with pytest.raises(UnknownNameError) as e:
        reg.get("pacn")
    msg = str(e.value)
    assert "unknown widget 'pacn'" in msg and "did you mean 'pcan'" in msg
    assert "valid choices: pcan, pn_vlad, soe" in msg
    with pytest.raises(KeyError):  # also a KeyError for Python callers
        reg.get("nope")


def test_resolve_list_checks_every_name_first():
    reg = make()
    for n in ["pcan", "soe"]:
        reg.register(n, object())
    assert reg.resolve_list("soe, pcan,soe") == ["soe", "pcan"]
    with pytest.raises(UnknownNameError, match="'soee'"):
        reg.resolve_list("pcan,soee")


def test_build_from_name_mapping_or_callable_drops_none():
    reg = make()
    reg.register("pair", lambda a=1, b=2: (a, b))
    assert reg.build("pair", a=5) == (5, 2)
    assert reg.build({"name": "pair", "b": 7, "a": None}) == (1, 7)
    assert reg.build(lambda a=0: a * 2, a=4) == 8


def test_builtins_load_lazily_once():
    calls = []

    def loader(reg):
        calls.append(1)
        reg.register("x", object())

    reg = Registry("thing", builtins=loader)
    assert calls == []
    assert reg.names() == ["x"] and "x" in reg
    assert calls == [1]


def test_real_dataset_cards_and_aliases():
    assert set(DATASETS.names()) >= {"oxford", "university", "residential", "business"}
    assert DATASETS.canonical("us") == "university"
    assert DATASETS.canonical("RA") == "residential"
    assert DATASETS.canonical("bd") == "business"


def test_import_prbench_does_not_import_torch():
    code = "import prbench, prbench.cli, prbench.registry, prbench.cards; import sys; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_old_import_paths_warn_and_name_the_catalog():
    """``from prbench.registry import BLOCKS`` and ``from prbench.cards import load_card`` (plugins
    and scripts written for earlier versions), ``prbench.data.queries``, ``prbench.data.layout`` and
    ``prbench.data.tuples.progress_enabled`` keep working for one release, each with a
    DeprecationWarning that names the new path; nothing in prbench imports them."""
    import importlib

    import prbench
    import prbench.cards
    import prbench.catalog as catalog
    import prbench.registry

    for name in ("METHODS", "BLOCKS", "LOSSES", "MINERS", "DATASETS", "TABLES"):
        with pytest.warns(DeprecationWarning, match=f"prbench.catalog.{name}"):
            assert getattr(prbench.registry, name) is getattr(catalog, name) is getattr(prbench, name)
    with pytest.warns(DeprecationWarning, match="prbench.catalog.load_card"):
        assert prbench.cards.load_card == catalog.load_card == prbench.load_card
    with pytest.warns(DeprecationWarning, match="prbench.catalog.profile_names"):
        assert prbench.cards.profile_names() == catalog.profile_names()
    with pytest.raises(AttributeError):
        prbench.registry.get_registry
    for old, new in (("prbench.data.queries", "prbench.data.neighbours"), ("prbench.data.layout", "prbench.data.files")):
        sys.modules.pop(old, None)
        with pytest.warns(DeprecationWarning, match=new):
            importlib.import_module(old)
    from prbench.progress import progress_enabled
    import prbench.data.tuples as tuples

    with pytest.warns(DeprecationWarning, match="prbench.progress.progress_enabled"):
        assert tuples.progress_enabled is progress_enabled


def test_nothing_in_prbench_imports_a_deprecated_path():
    """Every import of the package, module level and in functions (the layering test's reader)."""
    from test_layers import ROOT, imports

    from prbench._moved import MOVED

    moved: dict[str, set[str]] = {}
    for old, name in MOVED:
        moved.setdefault(old, set()).add(name)
    bad = []
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel in ("data/queries.py", "data/layout.py"):
            continue
        for target, line in imports(path):
            if target in ("prbench.data.queries", "prbench.data.layout"):
                bad.append(f"{rel}:{line} imports {target}")
        import ast

        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                mod = node.module if not node.level else None
                tail = node.module.split(".")[-1]
                for old, names in moved.items():
                    if (mod == old or (node.level and old.endswith("." + tail))) and {a.name for a in node.names} & names:
                        bad.append(f"{rel}:{node.lineno} imports {sorted({a.name for a in node.names} & names)} from {old}")
    assert bad == []


def test_registry_cards_plugins_catalog_import_in_layers():
    """registry -> cards -> plugins -> catalog: each imports only the ones before it (and the
    registry nothing of prbench but its errors), apart from the re-exports of moved names."""
    import ast
    from pathlib import Path

    import prbench

    layers = ["errors", "paths", "registry", "cards", "plugins", "catalog"]
    pkg = Path(prbench.__file__).resolve().parent
    for i, mod in enumerate(layers):
        tree = ast.parse((pkg / f"{mod}.py").read_text())
        reexport = {id(n) for f in tree.body if isinstance(f, ast.FunctionDef) and f.name == "__getattr__"
                    for n in ast.walk(f)}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level == 1 and id(node) not in reexport:
                targets = [node.module.split(".")[0]] if node.module else [a.name for a in node.names]
                for t in targets:
                    assert t not in layers[i:], f"prbench/{mod}.py imports {t} (line {node.lineno})"
