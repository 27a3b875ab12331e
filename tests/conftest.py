import os
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")

ROOT = Path(__file__).resolve().parents[1]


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
