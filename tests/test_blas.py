"""The suite must not depend on the BLAS kernel: CI runs it on the machine's own OpenBLAS kernel, then its
numerical tests again with OPENBLAS_CORETYPE naming another (.ci/run). These tests keep that second run honest."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from conftest import blas_kernels


def _kernels_under(coretype: str) -> list[str]:
    code = "import sys; sys.path.insert(0, sys.argv[1]); from conftest import blas_kernels; print(*blas_kernels())"
    env = {**os.environ, "OPENBLAS_CORETYPE": coretype}
    out = subprocess.run([sys.executable, "-c", code, os.path.dirname(__file__)], env=env, capture_output=True,
                         text=True, check=True)
    return out.stdout.split()


def test_openblas_is_what_numpy_and_scipy_run():
    assert blas_kernels(), "numpy / scipy do not load OpenBLAS here: OPENBLAS_CORETYPE would choose nothing"


@pytest.mark.parametrize("coretype", ["Sandybridge", "Haswell"])
def test_openblas_coretype_selects_the_kernel(coretype):
    """The variable that CI's second run sets really changes the kernel (Sandybridge: AVX without FMA; Haswell:
    AVX2 with FMA, the kernel that OpenBLAS picks on AMD Zen), for numpy's and scipy's OpenBLAS alike."""
    assert _kernels_under(coretype) == [coretype]
