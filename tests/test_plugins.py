"""Plugin discovery without installing anything: entry points built by hand (the xarray way)."""

import sys
import textwrap
import warnings
from importlib import metadata

import pytest

import prbench.plugins as plugins
from prbench.catalog import Catalog, card_folders
from prbench.errors import PrbenchError


@pytest.fixture
def fresh(monkeypatch, tmp_path):
    """A catalog of its own (the real method cards, one built-in loss, no blocks) with a fake
    entry-point table; a plugin package importable from tmp_path that registers into it."""
    table: dict[str, list] = {}
    monkeypatch.delenv("PRBENCH_DISABLE_PLUGINS", raising=False)
    catalog = Catalog({"methods": card_folders("methods"),
                       "losses": lambda reg: reg.register("triplet", object(), aliases=["trip"])},
                      entry_points=lambda group: tuple(table.get(group, ())))
    monkeypatch.syspath_prepend(str(tmp_path))
    pkg = tmp_path / "toy_plugin"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(textwrap.dedent("""
        from pathlib import Path
        CARDS = Path(__file__).parent / "cards"
        CATALOG = None          # the catalog to register into: the test's, set by the fixture
        def batch_hard(q, p, n, o):
            '''Batch-hard triplet (toy).'''
            return 0.0
    """))
    (pkg / "register.py").write_text(textwrap.dedent("""
        from toy_plugin import CATALOG
        @CATALOG.losses.register("toy_loss", aliases=["toy"])
        def toy_loss(q, p, n, o):
            return 1.0
        CATALOG.losses.register("triplet", toy_loss)   # a duplicate of a built-in
    """))
    (pkg / "broken.py").write_text("raise RuntimeError('boom at import')\n")
    (pkg / "cards").mkdir()
    (pkg / "cards" / "pn_gem.yaml").write_text("name: pn_gem\naliases: [pn-gem]\ntitle: PointNet GeM\n")
    import toy_plugin

    toy_plugin.CATALOG = catalog
    yield table, catalog.registries
    for m in [m for m in sys.modules if m.startswith("toy_plugin")]:
        del sys.modules[m]


def ep(name, value, group):
    return metadata.EntryPoint(name=name, value=value, group=group)


def test_kind_groups_register_objects_and_cards(fresh):
    table, regs = fresh
    table["prbench.losses"] = [ep("batch_hard", "toy_plugin:batch_hard", "prbench.losses")]
    table["prbench.methods"] = [ep("gem", "toy_plugin:CARDS", "prbench.methods")]
    assert "batch_hard" in regs["losses"]
    assert regs["losses"].entry("batch_hard").source.startswith("plugin 'batch_hard'")
    assert regs["methods"].canonical("pn-gem") == "pn_gem"
    assert "plugin 'gem'" in regs["methods"].entry("pn_gem").source


def test_modules_group_registers_with_decorators_and_duplicates_keep_the_builtin(fresh):
    table, regs = fresh
    table["prbench.plugins"] = [ep("toy", "toy_plugin.register", "prbench.plugins")]
    with pytest.warns(plugins.PluginWarning, match="'triplet' is already registered"):
        names = regs["losses"].names()
    assert "toy_loss" in names
    assert regs["losses"].entry("toy").source.startswith("plugin 'toy'")
    assert regs["losses"].entry("triplet").source == "built-in"


def test_broken_plugin_warns_and_is_skipped(fresh):
    table, regs = fresh
    table["prbench.plugins"] = [ep("broken", "toy_plugin.broken", "prbench.plugins")]
    table["prbench.losses"] = [ep("missing", "toy_plugin:nope", "prbench.losses")]
    with pytest.warns(plugins.PluginWarning) as record:
        assert regs["losses"].names() == ["triplet"]
    text = " ".join(str(w.message) for w in record)
    assert "plugin 'broken'" in text and "boom at import" in text
    assert "plugin 'missing'" in text and "skipped" in text


def test_disable_plugins(fresh, monkeypatch):
    table, regs = fresh
    table["prbench.losses"] = [ep("batch_hard", "toy_plugin:batch_hard", "prbench.losses")]
    monkeypatch.setenv("PRBENCH_DISABLE_PLUGINS", "1")
    assert regs["losses"].names() == ["triplet"]


def test_plugin_option_imports_a_module_strictly(fresh):
    table, regs = fresh
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", plugins.PluginWarning)
        plugins.import_plugin_modules(["toy_plugin.register"])
    assert "--plugin toy_plugin.register" in regs["losses"].entry("toy_loss").source
    with pytest.raises(PrbenchError, match="cannot import toy_plugin.broken.*boom"):
        plugins.import_plugin_modules(["toy_plugin.broken"])


def test_discovery_is_cached():
    plugins.reset_cache()
    a = plugins.entry_points("prbench.methods")
    assert plugins.entry_points("prbench.methods") is a


def test_the_plugin_modules_are_imported_once_per_catalog(fresh):
    table, regs = fresh
    table["prbench.plugins"] = [ep("toy", "toy_plugin.register", "prbench.plugins")]
    with pytest.warns(plugins.PluginWarning, match="'triplet' is already registered"):
        assert "toy_loss" in regs["losses"]
    with warnings.catch_warnings():
        warnings.simplefilter("error", plugins.PluginWarning)    # a second import would warn again
        assert "pn_vlad" in regs["methods"] and "toy_loss" in regs["losses"]


def test_a_name_unknown_because_its_plugin_failed_to_load_says_so(fresh, monkeypatch):
    """Issue 28: the loss of a plugin whose import failed was 'unknown loss ... add your own loss
    with a plugin', nothing pointing back at the failed import."""
    from prbench import registry
    from prbench.errors import UnknownNameError

    monkeypatch.setattr(registry, "FAILED_PLUGINS", {})
    monkeypatch.setattr(plugins, "FAILED_PLUGINS", registry.FAILED_PLUGINS)
    table, regs = fresh
    table["prbench.plugins"] = [ep("broken", "toy_plugin.broken", "prbench.plugins")]
    with pytest.warns(plugins.PluginWarning):
        with pytest.raises(UnknownNameError) as e:
            regs["losses"].canonical("soft_margin_triplet")
    assert "failed to load" in e.value.hint and "plugin 'broken'" in e.value.hint and "boom at import" in e.value.hint


def test_a_broken_plugin_card_is_one_row_of_list_and_the_others_still_list(tmp_path, capsys, monkeypatch):
    """Issue 28: one plugin card with a bad key made ``prbench list methods`` exit 2 for everything."""
    from prbench.cli import main

    cards = tmp_path / "cards" / "methods"
    cards.mkdir(parents=True)
    (cards / "bad_net.yaml").write_text("name: bad_net\nbase: prbench:methods/_base.yaml\nmodel: {output_dimm: 16}\n")
    assert main(["--cards", str(tmp_path / "cards"), "list", "methods"]) == 0
    out, err = capsys.readouterr()
    assert "bad_net" in out and "(broken:" in out and "bad_net" in err and "cannot be loaded" in err
    assert "soe" in out and "pn_vlad" in out                  # the built-ins are listed as ever
    assert main(["--cards", str(tmp_path / "cards"), "run", "--methods", "soe", "--synthetic", "--profile", "smoke",
                 "--dry-run", "--datasets", "oxford"]) == 0   # another method's run is not stopped by it
    assert "bad_net" not in capsys.readouterr().err


def test_one_object_registered_by_a_decorator_and_an_entry_point_is_one_name_without_a_warning(fresh, tmp_path):
    """Issue 28: a module whose loss registers itself with the decorator and is also named by a
    ``prbench.losses`` entry point warned "already registered"; the same object by two routes is
    one registration (another object under a taken name still warns: the test above)."""
    table, regs = fresh
    (tmp_path / "toy_plugin" / "both.py").write_text(textwrap.dedent("""
        from toy_plugin import CATALOG
        @CATALOG.losses.register("both_loss")
        def both_loss(q, p, n, o):
            return 1.0
    """))
    table["prbench.losses"] = [ep("both_loss", "toy_plugin.both:both_loss", "prbench.losses")]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        names = regs["losses"].names()
    assert "both_loss" in names
    assert [str(w.message) for w in caught] == []
