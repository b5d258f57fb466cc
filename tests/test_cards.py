"""Cards: base: inheritance relative to the card file, cycles, profiles, --set overrides."""

import pytest
import yaml

from prbench.cards import apply_overrides, load_card_file, parse_override
from prbench.errors import CardError, UnknownNameError


def write(path, data):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return path


def test_base_is_relative_to_the_card_and_merges_deeply(tmp_path):
    write(tmp_path / "common" / "_base.yaml", {"name": "base", "aliases": ["b"],
                                                "model": {"k": 64, "d": 256}, "epochs": 20})
    card = write(tmp_path / "cards" / "m.yaml", {"base": "../common/_base.yaml", "model": {"d": 128}})
    data = load_card_file(card)
    assert data == {"model": {"k": 64, "d": 128}, "epochs": 20}  # name/aliases not inherited


def test_base_list_applies_in_order(tmp_path):
    write(tmp_path / "a.yaml", {"x": 1, "y": 1})
    write(tmp_path / "b.yaml", {"y": 2})
    card = write(tmp_path / "c.yaml", {"base": ["a.yaml", "b"], "z": 3})
    assert load_card_file(card) == {"x": 1, "y": 2, "z": 3}


def test_base_cycle_is_an_error_naming_the_chain(tmp_path):
    write(tmp_path / "a.yaml", {"base": "b.yaml"})
    write(tmp_path / "b.yaml", {"base": "a.yaml"})
    with pytest.raises(CardError, match=r"cycle.*a\.yaml -> b\.yaml -> a\.yaml"):
        load_card_file(tmp_path / "a.yaml")


def test_missing_base_and_bad_yaml(tmp_path):
    write(tmp_path / "a.yaml", {"base": "nope.yaml"})
    with pytest.raises(CardError, match="base card 'nope.yaml' not found"):
        load_card_file(tmp_path / "a.yaml")
    write(tmp_path / "bad.yaml", "model: [1, 2\n")
    with pytest.raises(CardError, match=r"bad\.yaml.*not valid YAML"):
        load_card_file(tmp_path / "bad.yaml")


@pytest.mark.parametrize("text,parts,value", [
    ("train.lr=1e-4", ["train", "lr"], "1e-4"),  # YAML 1.1: a string until coerced against a float
    ("train.epochs=3", ["train", "epochs"], 3),
    ("model.attention=null", ["model", "attention"], None),
    ("loss.positive=closest", ["loss", "positive"], "closest"),
    ("model.radii=[0.1, 0.2]", ["model", "radii"], [0.1, 0.2]),
])
def test_parse_override(text, parts, value):
    assert parse_override(text) == (parts, value)


def test_overrides_coerce_and_refuse():
    card = {"train": {"lr": 5e-5, "epochs": 20, "rotation": True, "name": "x"}, "model": {"radii": [0.1]}}
    out = apply_overrides(card, ["train.lr=1e-4", "train.epochs=3.0", "model.radii=[0.2, 0.3]"])
    assert out["train"]["lr"] == pytest.approx(1e-4) and isinstance(out["train"]["lr"], float)
    assert out["train"]["epochs"] == 3 and isinstance(out["train"]["epochs"], int)
    assert card["train"]["lr"] == 5e-5  # the input is not modified
    with pytest.raises(UnknownNameError, match=r"'train\.epoch'.*did you mean 'train\.epochs'"):
        apply_overrides(card, ["train.epoch=3"])
    with pytest.raises(CardError, match="train.epochs must be an integer"):
        apply_overrides(card, ["train.epochs=2.5"])
    with pytest.raises(CardError, match="train.rotation must be a boolean"):
        apply_overrides(card, ["train.rotation=3"])
    with pytest.raises(CardError, match="train.lr must be a number"):
        apply_overrides(card, ["train.lr=fast"])
    with pytest.raises(CardError, match="not of the form"):
        apply_overrides(card, ["train.lr"])
    with pytest.raises(CardError, match="not a mapping"):
        apply_overrides(card, ["train.lr.x=1"])


def prbench_cards_catalog():
    """A catalog of prbench's method cards and profiles (as the card roots are now), no plugins."""
    from prbench.catalog import PRBENCH_BUILTINS, Catalog

    return Catalog({k: PRBENCH_BUILTINS[k] for k in ("methods", "profiles")}, entry_points=lambda group: ())


def test_profiles_and_overrides_on_a_registered_card(tmp_path, monkeypatch):
    root = tmp_path / "cards"
    write(root / "methods" / "_profiles.yaml", {"paper": {}, "cpu": {"train": {"epochs": 2}}})
    write(root / "methods" / "toy.yaml", {"name": "toy", "aliases": ["toy-net"],
                                          "train": {"epochs": 20, "lr": 5e-5},
                                          "profiles": {"cpu": {"train": {"lr": 1e-3}}}})
    monkeypatch.setenv("PRBENCH_CARDS", str(root))
    catalog = prbench_cards_catalog()
    assert catalog.load_card("methods", "toy-net").data["train"] == {"epochs": 20, "lr": 5e-5}
    c = catalog.load_card("methods", "toy", profile="cpu", overrides=["train.epochs=1"])
    assert c.data["train"] == {"epochs": 1, "lr": 1e-3}
    assert "profiles" not in c.data
    assert sorted(catalog.profile_names()) == ["cpu", "paper"]      # the first card root's _profiles.yaml
    with pytest.raises(UnknownNameError, match="unknown profile 'cpuu'"):
        catalog.load_card("methods", "toy", profile="cpuu")


def test_prbench_base_and_kind_profiles_for_cards_outside_the_card_folders(tmp_path):
    """A plugin's card inherits prbench's own base card and follows prbench's profiles."""
    from prbench.cards import register_cards

    catalog = prbench_cards_catalog()
    card = write(tmp_path / "plugin_cards" / "pn_gem.yaml",
                 {"name": "pn_gem", "base": "prbench:methods/_base.yaml",
                  "model": {"aggregator": {"name": "gem"}}})
    register_cards(catalog.methods, card.parent, source="plugin test")
    c = catalog.load_card("methods", "pn_gem", profile="smoke")
    assert c.data["model"]["aggregator"] == {"name": "gem"}
    assert "train" in c.data and "epochs" in c.data["train"]  # inherited from methods/_base.yaml
    smoke = load_yaml_profiles("smoke")
    assert c.data["train"]["epochs"] == smoke["train"]["epochs"]


def load_yaml_profiles(name):
    from prbench.cards import load_yaml
    from prbench.paths import card_dirs

    return load_yaml(card_dirs("methods")[0] / "_profiles.yaml")[name]


def test_profiles_are_one_registry_read_from_the_profiles_file():
    """The profiles, their synthetic tree and their CPU threads come from methods/_profiles.yaml;
    what describes a profile never enters a card."""
    from prbench.catalog import PROFILES, load_card, profile, profile_names
    from prbench.data.sources import SIZES
    from prbench.data.synthetic.knobs import SIZES as KNOB_SIZES

    assert profile_names() == ["paper", "cpu", "smoke", "regress"]          # the file's order
    assert set(PROFILES.names()) == set(profile_names())
    assert {n: profile(n).synthetic_size for n in profile_names()} == {
        "paper": "full", "cpu": "cpu", "smoke": "smoke", "regress": "smoke"}
    assert {n: profile(n).cpu_threads for n in profile_names()} == {"paper": None, "cpu": 1, "smoke": 1, "regress": 1}
    assert SIZES is KNOB_SIZES and {profile(n).synthetic_size for n in profile_names()} <= set(SIZES)
    for name in profile_names():
        data = load_card("methods", "pn_vlad", profile=name).data
        assert not {"synthetic_size", "cpu_threads"} & set(data)
    with pytest.raises(UnknownNameError, match="did you mean 'smoke'"):
        profile("smok")
    with pytest.raises(UnknownNameError):
        profile("Smoke")                   # exact: the profile's name is part of the run identity
