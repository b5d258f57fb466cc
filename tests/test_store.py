"""The run store: run ids, reuse across method names, manifests, locks between processes."""

import json
import multiprocessing as mp
import time

import pytest

from prbench.errors import PrbenchError
from prbench.store import RunStore, code_version, run_id_of, run_identity

CARD = {"name": "soe", "title": "SOE-Net", "model": {"output_dim": 256}, "loss": {"name": "hphn_quadruplet"},
        "train": {"epochs": 2}}


def ident(card=CARD, seed=0, data="abc"):
    return run_identity(card, protocol="baseline", profile="smoke", data_hash=data, seed=seed, code="0+x")


def test_run_id_depends_on_what_determines_the_result_only():
    base = run_id_of(ident())
    assert run_id_of(ident({**CARD, "name": "pn_vlad_soe", "title": "other"})) == base
    assert run_id_of(ident(seed=1)) != base
    assert run_id_of(ident(data="abd")) != base
    assert run_id_of(ident({**CARD, "loss": {"name": "lazy_quadruplet"}})) != base
    assert len(base) == 12


def test_the_code_in_an_identity_is_the_numerics_version_not_the_bytes():
    """prbench's code enters a run id as its declared numerics version (guarded by
    tests/test_golden_digests.py), so a refactor keeps every stored run; a bump re-keys them."""
    import prbench.store as store

    def current():
        return run_identity(CARD, protocol="baseline", profile="smoke", data_hash="abc", seed=0)

    before = run_id_of(current())
    assert current()["code_version"] == f"numerics {store.NUMERICS_VERSION}" == store.code_identity()
    old = store.NUMERICS_VERSION
    try:
        store.NUMERICS_VERSION = old + 1
        assert run_id_of(current()) != before
    finally:
        store.NUMERICS_VERSION = old
    assert run_id_of(current()) == before


def test_code_version_names_the_release_and_the_numerics_version():
    from prbench.store import NUMERICS_VERSION

    assert code_version() == f"0.1.0+numerics{NUMERICS_VERSION}"


def test_open_reuses_a_run_under_another_method_name(tmp_path):
    store = RunStore(tmp_path)
    run = store.open("soe", "baseline", ident(), profile="smoke")
    assert run.path == tmp_path / "runs" / "soe" / "baseline" / run.run_id
    assert json.loads((run.path / "run.json").read_text())["status"] == "training"
    run.write_manifest(status="trained")
    again = store.open("pn_vlad_soe", "baseline", ident({**CARD, "name": "pn_vlad_soe"}))
    assert again.path == run.path and again.trained
    run.write_metrics("oxford", {"recall_at_1pct": 50.0})
    assert store.runs()[0].evaluated() == ["oxford"]
    store.remove(run)
    assert store.runs() == [] and not (tmp_path / "runs" / "soe").exists()


def _hold(path, seconds, started):
    store = RunStore(path)
    run = store.open("soe", "baseline", ident())
    with store.lock(run):
        started.set()
        time.sleep(seconds)


def test_lock_makes_a_second_process_wait(tmp_path):
    ctx = mp.get_context("spawn")
    started = ctx.Event()
    p = ctx.Process(target=_hold, args=(tmp_path, 1.5, started))
    p.start()
    assert started.wait(30)
    store = RunStore(tmp_path)
    run = store.open("soe", "baseline", ident())
    with pytest.raises(PrbenchError, match="in use by another prbench process"):
        with store.lock(run, wait=False):
            pass
    t0 = time.monotonic()
    with store.lock(run, poll=0.1):
        waited = time.monotonic() - t0
    p.join()
    assert waited > 0.3


def test_unwritable_results_folder_is_a_clear_error(tmp_path):
    # a results path below a regular file cannot be created, even by root
    blocker = tmp_path / "results"
    blocker.write_text("not a folder")
    with pytest.raises(PrbenchError, match="(?s)not writable.*--results DIR"):
        RunStore(blocker / "inner").check_writable()
