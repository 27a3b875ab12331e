"""The fit's NumPy/SciPy linear algebra on one OpenBLAS thread (estimation.one_blas_thread): its tall,
skinny SVDs, QRs and products gain nothing from a second thread on a 2-core machine but the CPU it
spins (measured in the context manager's docstring)."""
import pytest

from telemicro_id import estimation
from telemicro_id.parameters import paper_parameters
from telemicro_id.synth import synth_slave_sine

LIBS = estimation._array_blas()
pytestmark = pytest.mark.skipif(not LIBS, reason="NumPy/SciPy without their wheels' OpenBLAS")


def _threads() -> list[int]:
    return [get() for get, _ in LIBS]


def test_one_blas_thread_inside_and_the_count_restored_after():
    for _, put in LIBS:
        put(2)
    try:
        with estimation.one_blas_thread():
            assert _threads() == [1] * len(LIBS)
        assert _threads() == [2] * len(LIBS)
        with pytest.raises(ZeroDivisionError):  # restored on an error too
            with estimation.one_blas_thread():
                1 / 0
        assert _threads() == [2] * len(LIBS)
    finally:
        for _, put in LIBS:
            put(2)


class _Seen(Exception):
    pass


def test_fit_runs_its_linear_algebra_on_one_thread(monkeypatch):
    """Inside fit (here at its first data-based step, the starts) both libraries run one thread; after it,
    the caller's count again."""
    seen = []

    def starts(*args, **kwargs):
        seen.append(_threads())
        raise _Seen

    monkeypatch.setattr(estimation, "_starts", starts)
    for _, put in LIBS:
        put(2)
    exp = synth_slave_sine(paper_parameters("slave"), frequency=1.0, duration=0.2, seed=1)
    with pytest.raises(_Seen):
        estimation.fit([exp], "slave", fix={"K2": paper_parameters("slave")["K2"]})
    assert seen == [[1] * len(LIBS)]
    assert _threads() == [2] * len(LIBS)
