"""Shared fixtures: the data directory (``SLAM_GYM_DATA`` or ``../shared/data`` beside the repository)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


def find_data_dir() -> Path | None:
    env = os.environ.get("SLAM_GYM_DATA")
    if env:
        return Path(env)
    return SHARED_DATA if SHARED_DATA.is_dir() else None


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The data directory; skips without one, except under CI (CI=true), where a missing data set fails the run."""
    d = find_data_dir()
    if d is None or not d.is_dir():
        msg = "no data directory: set SLAM_GYM_DATA or place the data sets at ../shared/data"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    return d


def pytest_configure(config):
    """Tests see the shared data directory through SLAM_GYM_DATA unless the caller set one (before any fixture,
    module-scoped ones included)."""
    d = find_data_dir()
    if d is not None:
        os.environ.setdefault("SLAM_GYM_DATA", str(d))


def blas_kernels() -> list[str]:
    """The kernels (core types) of the OpenBLAS libraries loaded by numpy and scipy, e.g. ['SkylakeX']."""
    import numpy  # noqa: F401  (loads numpy's OpenBLAS)
    import scipy.linalg  # noqa: F401  (and scipy's)
    from threadpoolctl import threadpool_info

    return sorted({str(i.get("architecture")) for i in threadpool_info() if i.get("internal_api") == "openblas"})


def pytest_report_header(config):
    """Say which BLAS kernel the run uses: the suite must pass on every one (CI runs its numerical tests on two)."""
    return [f"blas kernels: {', '.join(blas_kernels()) or 'no OpenBLAS found'} "
            f"(OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', '<unset>')})"]
