"""The fit's NumPy/SciPy linear algebra on one OpenBLAS thread (estimation.one_blas_thread): its tall,
skinny SVDs, QRs and products gain nothing from a second thread on a 2-core machine but the CPU it
spins (measured in the context manager's docstring)."""
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

from telemicro_id import estimation
from telemicro_id.parameters import paper_parameters
from telemicro_id.synth import synth_slave_sine


def _threads() -> list[int]:
    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


pytestmark = pytest.mark.skipif(not _threads(), reason="no BLAS threadpoolctl can see")


def test_one_blas_thread_inside_and_the_count_restored_after():
    with threadpool_limits(limits=2, user_api="blas"):
        with estimation.one_blas_thread():
            assert set(_threads()) == {1}
        assert set(_threads()) == {2}
        with pytest.raises(ZeroDivisionError):  # restored on an error too
            with estimation.one_blas_thread():
                1 / 0
        assert set(_threads()) == {2}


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
    exp = synth_slave_sine(paper_parameters("slave"), frequency=1.0, duration=0.2, seed=1)
    with threadpool_limits(limits=2, user_api="blas"):
        with pytest.raises(_Seen):
            estimation.fit([exp], "slave", fix={"K2": paper_parameters("slave")["K2"]})
        assert len(seen) == 1 and set(seen[0]) == {1}
        assert set(_threads()) == {2}
