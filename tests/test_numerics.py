"""The numeric platform (prbench/numerics.py): the portable mode pins the kernels whatever the
environment says, the kernel probe sees a change of kernels, and both reach a run's identity.

Each platform is a fresh Python process: MKL and ATen choose their kernels once per process."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from prbench.numerics import describe, differing_parts
from prbench.provenance import describe_execution

FINGERPRINT = ("import json, prbench; from prbench.numerics import fingerprint; from prbench.provenance import execution;"
               "fp = fingerprint(); print(json.dumps({'fp': fp, 'ex': execution('cpu')}))")


def _fingerprint(**env: str) -> dict:
    clean = {k: v for k, v in os.environ.items()
             if k not in ("PRBENCH_NUMERICS", "MKL_CBWR", "ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA")}
    out = subprocess.run([sys.executable, "-c", FINGERPRINT], env={**clean, **env}, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def platforms() -> dict[str, dict]:
    # "default" ATen kernels exist on every x86-64 CPU, so this simulates another machine anywhere
    return {"native": _fingerprint(), "native_default_isa": _fingerprint(ATEN_CPU_CAPABILITY="default"),
            "portable": _fingerprint(PRBENCH_NUMERICS="portable"),
            "portable_simulated": _fingerprint(PRBENCH_NUMERICS="portable", ATEN_CPU_CAPABILITY="default",
                                               MKL_CBWR="AVX2", ONEDNN_MAX_CPU_ISA="SSE41")}


def test_the_probe_sees_other_kernels_and_the_identity_carries_it(platforms):
    native, other = platforms["native"], platforms["native_default_isa"]
    assert native["fp"]["mode"] == "native" and other["fp"]["aten"] == "DEFAULT"
    assert native["fp"]["probe"] != other["fp"]["probe"]
    # ATen's DEFAULT kernels draw other random numbers (the weights a seed initialises) and other
    # activations; the located parts say which
    assert "randn" in differing_parts(native["fp"], other["fp"])
    assert native["ex"]["numerics"]["probe"] == native["fp"]["probe"]
    assert native["ex"]["numerics"] != other["ex"]["numerics"]      # so another run id


@pytest.mark.skipif(sys.platform != "linux" or os.uname().machine != "x86_64", reason="the pin is for x86-64 Linux")
def test_portable_mode_computes_the_same_bits_under_another_platforms_environment(platforms):
    portable, simulated = platforms["portable"], platforms["portable_simulated"]
    assert portable["fp"]["mode"] == "portable" and portable["fp"]["env"]["MKL_CBWR"] == "COMPATIBLE"
    assert portable["fp"]["probe"] == simulated["fp"]["probe"]
    assert portable["ex"] == simulated["ex"]
    # and it is another platform than the native one: MKL's reproducible sgemm gives other bits
    assert portable["fp"]["probe"] != platforms["native"]["fp"]["probe"]
    assert "linear" in differing_parts(portable["fp"], platforms["native"]["fp"])


def test_a_bad_mode_is_a_clear_error():
    env = {**os.environ, "PRBENCH_NUMERICS": "fast"}
    out = subprocess.run([sys.executable, "-m", "prbench.cli", "list", "profiles"], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 2 and "PRBENCH_NUMERICS='fast' is not a numeric mode" in out.stderr
    assert "portable, native" in out.stderr and "Traceback" not in out.stderr


def test_the_platform_in_words():
    ex = {"device": "cpu", "torch": "2.13.0", "threads": 1,
          "numerics": {"mode": "portable", "aten": "AVX2", "probe": "289e59b5d6"}}
    assert describe_execution(ex) == ("cpu x1 thread, torch 2.13.0, numerics portable (ATen AVX2, "
                                      "kernel probe 289e59b5d6)")
    assert "numerics not recorded (older run)" in describe_execution({"device": "cpu", "torch": "2.13.0", "threads": 1})
    assert describe({"mode": "native", "aten": "AVX2", "env": {"MKL_CBWR": "AVX2"}, "probe": "ab"}) == \
        "native, ATen AVX2, MKL_CBWR=AVX2, kernel probe ab"
    assert describe(None).startswith("not recorded")
