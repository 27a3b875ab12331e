import os
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")

ROOT = Path(__file__).resolve().parents[1]

#: The test files that take longest, longest first (`pytest --durations=60` of a fresh-clone
#: `make test`, 2026-12-16).  `make test` hands whole files to its two workers in collection order
#: (--dist loadfile --no-loadscope-reorder): a long file started last would leave one core idle
#: while the other finishes it.  Only the order changes; every file not listed keeps its place after.
LONGEST_FIRST = ("test_demo.py", "test_notebooks.py", "test_estimation.py", "test_cli_fit.py",
                 "test_lugre_passivity.py", "test_family_loop.py", "test_own_data.py", "test_family.py",
                 "test_convergence_study.py", "test_runtime_design.py", "test_studies.py")


def pytest_collection_modifyitems(config, items):
    """The files of LONGEST_FIRST first (a stable sort: each file's tests stay together, in order)."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return ROOT / "data"


@pytest.fixture(scope="session")
def dask_client():
    """A ``dask.distributed.LocalCluster`` of 2 single-threaded worker processes on this machine."""
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    client = Client(cluster)
    yield client
    client.close()
    cluster.close()


@pytest.fixture(scope="session")
def standin(tmp_path_factory) -> Path:
    """The stand-in controller and plant (test doubles, tests/test_codegen.py) generated, built
    with the udp and comedi rigs and the rig simulator, and a link key (chmod 600): one build
    shared by the runtime tests that only run it (tests that edit a generated directory build
    their own)."""
    from telemicro_runtime.build import build
    from telemicro_runtime.rigsim import build_rigs

    from test_codegen import generate_standin

    out = tmp_path_factory.mktemp("standin")
    generate_standin(out)
    build(out)
    build_rigs(out)
    key = out / "link.key"
    key.write_text("5a" * 32 + "\n")
    key.chmod(0o600)
    return out
