"""Fixtures shared by the test modules: the arm model with the default tool and a work area, and the
small test FMUs of ``tests/fmus/`` built for FMI 2.0 and 3.0."""

from pathlib import Path

import pytest

from rcm_cosim.model import robot as R
from rcm_cosim.plants.build import build_fmu, default_out_dir

#: The test models in tests/fmus/ (C, with the plants' plumbing; see tests/fmus/README.md).
TEST_FMU_NAMES = ("BouncingBall", "Stair", "Feedthrough")
TEST_FMU_DIR = Path(__file__).resolve().parent / "fmus"


@pytest.fixture(scope="module")
def rb():
    return R.load()


@pytest.fixture(scope="module")
def data(rb):
    return rb.new_data()


@pytest.fixture(scope="session")
def test_fmus():
    """Paths of the up-to-date test FMUs, ``{(name, fmi_version): Path}``.

    Each is one archive with Co-Simulation and Model Exchange, built (or reused when its content hash
    matches) into ``<default_out_dir>/test-fmus/fmi2`` and ``.../fmi3``.
    """
    out = default_out_dir() / "test-fmus"
    return {(name, version): build_fmu(TEST_FMU_DIR / name, out / f"fmi{version[0]}", version)
            for name in TEST_FMU_NAMES for version in ("2.0", "3.0")}


@pytest.fixture(scope="module")
def dask_cluster():
    """A Dask LocalCluster of 2 single-threaded worker processes for a test module (the sweep tests)."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                  silence_logs=50) as cluster:
        yield cluster
