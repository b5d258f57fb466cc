"""Table specs and their rendering: the six paper tables as data, bold, footnotes, CSV."""

import pytest

from prbench.catalog import TABLES
from prbench.tables import Measured, collect, load_spec, render


def test_the_six_paper_tables_are_registered_with_their_reported_numbers():
    assert TABLES.names() == ["ablation", "baseline", "dimension", "loss", "margin", "refinement"]
    t1 = load_spec("table1")
    assert t1.protocol == "baseline" and t1.metrics == ["recall_at_1pct"]
    soe = next(v for v in t1.variants if v.label == "SOE")
    assert t1.reported_value(soe, "recall_at_1pct", "oxford") == pytest.approx(96.40)
    pnv = next(v for v in t1.variants if v.label == "PN_VLAD")
    assert t1.reported_value(pnv, "recall_at_1pct", "residential") == pytest.approx(69.75)
    dh3d = next(v for v in t1.variants if v.label == "DH3D")
    assert dh3d.reported_only and t1.reported_value(dh3d, "recall_at_1pct", "university") is None
    t5 = load_spec("dimension")
    d512 = next(v for v in t5.variants if v.key == "SOE-Net D=512")
    assert d512.overrides == ("model.output_dim=512",)
    assert t5.reported_value(d512, "recall_at_1pct", "oxford") == pytest.approx(96.70)
    t6 = load_spec("margin")
    assert [v.overrides for v in t6.variants] == [(f"loss.margin={m}",) for m in ("0.4", "0.5", "0.6", "0.7")]
    t3 = load_spec("ablation")
    assert all(v.overrides == ("loss.name=lazy_quadruplet",) for v in t3.variants)
    t2 = load_spec("refine")
    assert t2.protocol == "refine"
    assert t2.reported_value(t2.variants[0], "recall_at_1", "business") == pytest.approx(88.96)


def test_render_bold_best_missing_cells_and_csv():
    spec = load_spec("baseline")
    measured = {
        ("SOE", "oxford"): {"recall_at_1pct": Measured([50.0, 52.0], ["a", "b"])},
        ("PCAN", "oxford"): {"recall_at_1pct": Measured([40.0], ["c"])},
        ("PN_VLAD", "oxford"): {"recall_at_1pct": Measured([45.0], ["d"])},
    }

    def lookup(variant, dataset):
        return measured.get((variant.key, dataset), "no stored run: run `prbench tables --tables baseline`")

    cells = collect(spec, lookup)
    md, rows = render(spec, cells, caption="*caption*")
    oxford = next(line for line in md.splitlines() if line.startswith("| Oxford"))
    assert "**51.00 ± 1.41**" in oxford          # the best measured value, mean ± sample std
    assert "| 40.00 " in oxford and "| 45.00 " in oxford
    assert "**96.40**" in oxford                  # the best paper value of the row
    assert "–[1]" in oxford                       # DAGC: reported only, with its footnote
    assert "[1] reported only" in md and "no stored run" in md
    soe_ox = next(r for r in rows if r["variant"] == "SOE" and r["dataset"] == "oxford")
    assert soe_ox["measured"] == 51.0 and soe_ox["seeds"] == 2 and soe_ox["reported"] == 96.40
    assert soe_ox["run_ids"] == "a;b"
    missing = next(r for r in rows if r["variant"] == "SOE" and r["dataset"] == "business")
    assert missing["measured"] is None and "no stored run" in missing["missing"]


def test_the_training_curves_show_every_point_in_a_figure_the_size_of_its_panels(tmp_path):
    """Issue 24, item 9: a 36-step smoke run has one point per series; it is drawn (a marker), and
    one run's figure is not a long strip of white around a small panel (1361x253 px before, its
    unwrapped title setting the width)."""
    from PIL import Image

    from prbench.figures import training_curves_figure, training_curves_grid

    history = {"curve": [{"step": 32, "loss": 0.51}], "validation": [{"step": 36, "loss": 0.42}]}
    title = ("pn_vlad, baseline/smoke, seed 0, the synthetic stand-in (smoke size), not the real benchmark; "
             "a caption as long as the tables' captions are")
    g = training_curves_grid([("pn_vlad [abc123]", history)], title)
    drawn = [line for ax in g.axes.flat for line in ax.lines if len(line.get_xdata())]
    assert len(drawn) == 2 and all(line.get_marker() == "o" for line in drawn)
    out = tmp_path / "curves.png"
    training_curves_figure([("pn_vlad [abc123]", history)], out, title)
    w, h = Image.open(out).size
    assert w / h < 2.2, (w, h)


def test_the_smoke_profile_shrinks_the_t_nets_with_the_rest():
    """Issue 24, item 9: smoke checkpoints were 62 MB (PN_VLAD) and 72 MB (PCAN), the T-Nets at
    the paper's widths; the cpu profile keeps them (its committed runs)."""
    from prbench.catalog import load_card
    from prbench.models import count_parameters

    for m in ("pn_vlad", "pn_vlad_s", "pcan"):
        assert count_parameters(m, profile="smoke") < 1_000_000, m   # 2.7 M (PCAN 3.1 M) before
        backbone = load_card("methods", m, profile="cpu").data["model"]["backbone"]
        assert backbone["tnet_conv_widths"] == [64, 128, 1024] and backbone["tnet_fc_widths"] == [512, 256]
