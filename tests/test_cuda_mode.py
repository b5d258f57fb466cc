"""How a CUDA run computes, in its execution record (prbench/cuda_mode.py), checked on the CPU:
torch's CUDA queries are replaced by stand-ins, the settings themselves are torch's own flags.
The deterministic mode and TF32 are set before a run's identity is made, the workspace variable
is checked, and a float32 matmul precision other than the default enters a CPU run's record."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch

from prbench import cuda_mode
from prbench.errors import PrbenchError
from prbench.provenance import describe_execution, execution


@pytest.fixture()
def torch_flags():
    """torch's global flags as they were, put back after the test."""
    b = torch.backends
    saved = (torch.are_deterministic_algorithms_enabled(), b.cudnn.deterministic, b.cudnn.benchmark,
             torch.get_float32_matmul_precision(), b.cuda.matmul.fp32_precision, b.cudnn.conv.fp32_precision,
             b.mkldnn.matmul.fp32_precision)
    yield
    torch.use_deterministic_algorithms(saved[0])
    b.cudnn.deterministic, b.cudnn.benchmark = saved[1:3]
    torch.set_float32_matmul_precision(saved[3])
    b.cuda.matmul.fp32_precision, b.cudnn.conv.fp32_precision, b.mkldnn.matmul.fp32_precision = saved[4:]
    assert torch.get_float32_matmul_precision() == saved[3]


@pytest.fixture()
def two_gpus(monkeypatch, torch_flags):
    """A machine with two GPUs, as far as prbench asks (names by index; a +cu128 build)."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda d=None: f"GPU {torch.device(d).index}")
    monkeypatch.setattr(torch.version, "cuda", "12.8")
    monkeypatch.setattr(torch, "__version__", "2.13.0+cu128")
    monkeypatch.setenv(cuda_mode.WORKSPACE_ENV, cuda_mode.WORKSPACE)
    monkeypatch.delenv(cuda_mode.ENV, raising=False)


def test_a_cuda_run_records_its_gpu_build_precision_and_determinism(two_gpus):
    rec = cuda_mode.configure("cuda:1")
    assert torch.are_deterministic_algorithms_enabled() and torch.backends.cudnn.deterministic
    assert torch.backends.cudnn.conv.fp32_precision == "ieee" and torch.get_float32_matmul_precision() == "highest"
    ex = execution("cuda:1")
    assert ex == {"device": "cuda", "torch": "2.13.0", "gpu": "GPU 1", "cuda": "12.8", "torch_build": "2.13.0+cu128",
                  "matmul_precision": "highest", "cudnn_tf32": False, "deterministic": True} and rec == {
                      k: ex[k] for k in rec}
    assert "CUDA 12.8, deterministic kernels, float32 matmul highest (no TF32)" in describe_execution(ex)


def test_what_changes_a_cuda_run_changes_its_record(two_gpus, monkeypatch):
    base = (cuda_mode.configure("cuda"), execution("cuda:0"))[1]
    torch.set_float32_matmul_precision("high")            # a plugin's TF32, after the settings
    assert execution("cuda:0")["matmul_precision"] == "high" != base["matmul_precision"]
    monkeypatch.setenv(cuda_mode.ENV, "0")
    cuda_mode.configure("cuda")
    fast = execution("cuda:0")
    assert fast["deterministic"] is False and not torch.are_deterministic_algorithms_enabled()
    assert "nondeterministic kernels" in describe_execution(fast)
    monkeypatch.setattr(torch, "__version__", "2.13.0+cu126")
    monkeypatch.setattr(torch.version, "cuda", "12.6")
    assert execution("cuda:0")["torch_build"] == "2.13.0+cu126" and execution("cuda:0")["torch"] == "2.13.0"
    assert execution("cuda:1")["gpu"] == "GPU 1"


def test_a_deterministic_run_needs_the_workspace_and_a_bad_switch_is_named(two_gpus, monkeypatch):
    monkeypatch.delenv(cuda_mode.WORKSPACE_ENV)
    with pytest.raises(PrbenchError, match="CUBLAS_WORKSPACE_CONFIG=:4096:8 before cuBLAS starts") as e:
        cuda_mode.configure("cuda")
    assert f"{cuda_mode.ENV}=0" in e.value.hint
    monkeypatch.setenv(cuda_mode.ENV, "0")
    assert cuda_mode.configure("cuda")["deterministic"] is False        # no workspace needed then
    monkeypatch.setenv(cuda_mode.ENV, "maybe")
    with pytest.raises(PrbenchError, match="PRBENCH_CUDA_DETERMINISTIC='maybe' is not a switch"):
        cuda_mode.configure("cuda")


def test_a_bad_switch_is_named_on_the_cpu_too(monkeypatch):
    monkeypatch.setenv(cuda_mode.ENV, "maybe")
    with pytest.raises(PrbenchError, match="is not a switch"):
        cuda_mode.configure("cpu")


def test_a_cpu_run_records_a_matmul_precision_only_off_the_default(torch_flags):
    assert cuda_mode.configure("cpu") == {} and not torch.are_deterministic_algorithms_enabled()
    plain = execution("cpu", threads=1)
    assert "matmul_precision" not in plain and "deterministic" not in plain     # earlier runs keep their ids
    torch.set_float32_matmul_precision("medium")
    medium = execution("cpu", threads=1)
    assert medium == {**plain, "matmul_precision": "medium"}
    assert describe_execution(medium).endswith(", float32 matmul medium")


def test_import_prbench_sets_the_workspace_before_torch():
    env = {k: v for k, v in os.environ.items() if k not in (cuda_mode.WORKSPACE_ENV, cuda_mode.ENV)}
    code = "import os, prbench; print(os.environ.get('CUBLAS_WORKSPACE_CONFIG'))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.strip() == ":4096:8"
    kept = subprocess.run([sys.executable, "-c", code], env={**env, cuda_mode.WORKSPACE_ENV: ":16:8"},
                          capture_output=True, text=True, check=True).stdout
    assert kept.strip() == ":16:8"                         # the user's own value is kept
