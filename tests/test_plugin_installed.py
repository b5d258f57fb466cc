"""Issue 28, as a plugin author meets it: broken plugins *installed* (a distribution's metadata
with its entry points on the path, as pip leaves it), run in fresh processes, so that discovery,
the contracts and the messages are what a user's command sees. One ``prbench plugin check`` names
every broken part of the issue's table; a plugin that fails to import is named by the error of a
name it would have registered, its warning printed once; a broken card is one row of ``list``."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from test_plugin_contracts import BLOCKS_SRC, CASES, CLASSES_SRC, HEADER, LOSSES_SRC, POINTNET, SMALL


def _dist(site: Path, name: str, entry_points: str) -> None:
    info = site / f"{name}-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    site = tmp_path_factory.mktemp("site")
    pkg = site / "brokenplug"
    (pkg / "cards").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from pathlib import Path\nCARDS = Path(__file__).parent / 'cards'\n"
                                     + "".join(textwrap.dedent(p) for p in (HEADER, BLOCKS_SRC, CLASSES_SRC, LOSSES_SRC)))
    default_model = POINTNET + "\n  aggregator: {name: netvlad}\n  head: {name: loupe_head}"
    for case, (model, loss, _) in CASES.items():
        (pkg / "cards" / f"{case}.yaml").write_text(SMALL.format(name=case, model=model or default_model,
                                                                 loss=loss or "{name: lazy_quadruplet}"))
    (pkg / "cards" / "fine_net.yaml").write_text(SMALL.format(name="fine_net", model=default_model,
                                                              loss="{name: lazy_quadruplet}"))
    (pkg / "cards" / "typo_net.yaml").write_text("name: typo_net\nbase: prbench:methods/_base.yaml\n"
                                                 "model: {output_dimm: 16}\n")
    _dist(site, "brokenplug", """
        [prbench.plugins]
        broken = brokenplug
        [prbench.methods]
        broken = brokenplug:CARDS
    """)
    # a plugin whose module fails to import, and a card (its own package) that uses its loss
    (site / "failplug").mkdir()
    (site / "failplug" / "__init__.py").write_text("raise ImportError('failplug needs torch_scatter')\n")
    (site / "failplug_cards" / "cards").mkdir(parents=True)
    (site / "failplug_cards" / "__init__.py").write_text("from pathlib import Path\nCARDS = Path(__file__).parent / 'cards'\n")
    (site / "failplug_cards" / "cards" / "fail_net.yaml").write_text(
        SMALL.format(name="fail_net", model=default_model, loss="{name: soft_margin_triplet}"))
    _dist(site, "failplug", """
        [prbench.plugins]
        fail = failplug
        [prbench.methods]
        failcards = failplug_cards:CARDS
    """)
    return site


def _prbench(site: Path, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PRBENCH_DISABLE_PLUGINS"}
    env["PYTHONPATH"] = os.pathsep.join([str(site), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return subprocess.run([sys.executable, "-m", "prbench.cli", *args], env=env, capture_output=True, text=True,
                          timeout=300)


def test_plugin_check_names_every_broken_part_of_an_installed_plugin(site):
    p = _prbench(site, "plugin", "check", "brokenplug")
    assert p.returncode == 1, p.stdout + p.stderr
    lines = p.stdout.splitlines()
    for case, (_, _, says) in CASES.items():
        failed = [ln for ln in lines if f"method {case} " in ln and "FAILED" in ln]
        assert failed, (case, p.stdout)
        assert any(says[-1] in ln for ln in failed), (case, failed)
    assert not [ln for ln in lines if "method fine_net " in ln and "FAILED" in ln]
    assert "Traceback" not in p.stderr


def test_a_name_of_a_plugin_that_failed_to_import_says_so_and_the_warning_is_printed_once(site, synthetic_smoke_root):
    p = _prbench(site, "run", "--methods", "fail_net", "--datasets", "oxford", "--synthetic", "--data-root",
                 str(synthetic_smoke_root), "--profile", "smoke", "--dry-run")
    assert p.returncode == 2, p.stdout + p.stderr
    assert "unknown loss 'soft_margin_triplet'" in p.stderr
    assert "it may come from a plugin that failed to load: plugin 'fail' from failplug" in p.stderr
    assert "failplug needs torch_scatter" in p.stderr
    assert p.stderr.count("failed to load and is skipped") == 1, p.stderr


def test_one_broken_plugin_card_is_one_row_of_list(site):
    p = _prbench(site, "list", "methods")
    assert p.returncode == 0, p.stderr
    assert "typo_net" in p.stdout and "(broken:" in p.stdout and "soe" in p.stdout and "fine_net" in p.stdout
