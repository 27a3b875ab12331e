"""The OpenBLAS that ``shooting._single_threaded_blas`` sets is the one MUMPS calls (one copy mapped)."""
import ctypes
import os
from pathlib import Path

import casadi as ca
import pytest

from telemicro_id import shooting


def _mapped_copies() -> set:
    return {line.split()[-1] for line in Path("/proc/self/maps").read_text().splitlines()
            if "libcasadi-tp-openblas" in line}


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs /proc/self/maps (Linux)")
def test_the_solver_blas_is_the_copy_ipopt_loaded():
    """IPOPT's plugin loaded first (as in a fit: the solver is built, then solved inside
    ``_single_threaded_blas``): the library found is the one already mapped, not a second copy, and
    the copy the solver uses (by its soname) runs on one thread inside and gets its count back after."""
    x = ca.SX.sym("x")
    ca.nlpsol("t", "ipopt", {"x": x, "f": x ** 2}, {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes"}})
    before = _mapped_copies()
    if not before:
        pytest.skip("this CasADi build brings no OpenBLAS of its own")
    shooting._solver_blas.cache_clear()
    blas = shooting._solver_blas()
    assert blas is not None
    assert _mapped_copies() == before and len(before) == 1
    (path,) = before
    used = ctypes.CDLL(Path(path).name, mode=os.RTLD_NOLOAD)   # by soname: the copy MUMPS is linked to
    used.openblas_get_num_threads.restype = ctypes.c_int
    n = used.openblas_get_num_threads()
    with shooting._single_threaded_blas():
        assert used.openblas_get_num_threads() == 1
    assert used.openblas_get_num_threads() == n
