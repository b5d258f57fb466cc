"""The process group on GPUs, observed on the CPU: each rank bound to ``cuda:LOCAL_RANK`` before
the group exists, an explicit ``cuda:N`` refused under torchrun, per-rank batch norm kept (a
model converted to SyncBatchNorm refused). torch's CUDA and distributed calls are replaced by
recorders, so the order of the calls is what is checked; the two-rank gloo run itself is the GPU
check's DDP section, run in its dry mode by ``tests/test_gpucheck.py``."""

from __future__ import annotations

import pytest
import torch
import torch.distributed as dist

from prbench.errors import PrbenchError
from prbench.train.distributed import _Dist, refuse_sync_batchnorm


@pytest.fixture()
def calls(monkeypatch):
    """A machine with 2 GPUs under torchrun, rank 1 of 2: every CUDA and process-group call recorded."""
    seen: list = []
    state = {"initialised": False, "current": 0}

    def init_process_group(backend, **kw):
        seen.append(("init_process_group", backend, kw.get("device_id")))
        state["initialised"] = True

    def set_device(dev):
        seen.append(("set_device", torch.device(dev)))
        state["current"] = torch.device(dev).index

    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("LOCAL_RANK", "1")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    monkeypatch.setattr(torch.cuda, "set_device", set_device)
    monkeypatch.setattr(torch.cuda, "current_device", lambda: state["current"])
    monkeypatch.setattr(dist, "is_available", lambda: True)
    monkeypatch.setattr(dist, "is_initialized", lambda: state["initialised"])
    monkeypatch.setattr(dist, "init_process_group", init_process_group)
    monkeypatch.setattr(dist, "get_world_size", lambda: 2)
    monkeypatch.setattr(dist, "get_rank", lambda: 1)
    return seen, state


def test_a_rank_is_bound_to_its_gpu_before_the_process_group_exists(calls):
    seen, _ = calls
    d = _Dist("auto")
    assert seen == [("set_device", torch.device("cuda", 1)),
                    ("init_process_group", "nccl", torch.device("cuda", 1))]
    assert d.device("cuda") == torch.device("cuda", 1) and d.device("auto") == torch.device("cuda", 1)
    assert len(seen) == 2                       # already current: not set again


@pytest.mark.parametrize("device", ["cuda:0", "cuda:1"])
def test_an_explicit_gpu_under_torchrun_is_refused_before_any_group(calls, device):
    seen, _ = calls
    with pytest.raises(PrbenchError, match=rf"--device {device} with 2 ranks would put every rank on GPU") as e:
        _Dist(device)
    assert "CUDA_VISIBLE_DEVICES" in e.value.hint and seen == []


def test_a_cpu_run_under_torchrun_takes_gloo_and_no_gpu(calls):
    seen, _ = calls
    _Dist("cpu")
    assert seen == [("init_process_group", "gloo", None)]


def test_a_group_the_caller_made_gets_its_rank_bound_when_the_device_is_resolved(calls, monkeypatch):
    seen, state = calls
    state["initialised"] = True                 # the caller's group, its ranks never bound
    monkeypatch.delenv("WORLD_SIZE")
    d = _Dist("cuda")
    assert seen == [] and not d.owns
    assert d.device("cuda") == torch.device("cuda", 1)
    assert seen == [("set_device", torch.device("cuda", 1))]
    assert d.device("cuda:0") == torch.device("cuda", 0)      # the caller's own choice, made current
    assert seen[-1] == ("set_device", torch.device("cuda", 0))


def test_ddp_refuses_a_model_converted_to_sync_batchnorm():
    from prbench.models import build_model

    model = build_model("pn_vlad", "smoke")
    refuse_sync_batchnorm(model)                # prbench's own batch norm: accepted
    synced = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)   # replaces prbench's BatchNorm
    with pytest.raises(PrbenchError, match="SyncBatchNorm layers") as e:
        refuse_sync_batchnorm(synced)
    assert "convert_sync_batchnorm" in e.value.hint


def test_two_ranks_can_share_a_gpu_over_gloo(calls, monkeypatch):
    seen, state = calls
    monkeypatch.setenv("PRBENCH_DIST_BACKEND", "gloo")
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    _Dist("cuda")
    assert seen == [("set_device", torch.device("cuda", 0)), ("init_process_group", "gloo", None)]
    monkeypatch.setenv("PRBENCH_DIST_BACKEND", "mpi")
    state["initialised"] = False
    with pytest.raises(PrbenchError, match="PRBENCH_DIST_BACKEND='mpi' is not a backend"):
        _Dist("cuda")
