"""Residual tests and the layout rules that encode what (5)-(6) cannot identify."""
import numpy as np
import pytest

from telemicro_id.estimation import make_layout
from telemicro_id.identifiability import ci95_log, residual_tests
from telemicro_id.parameters import ParameterError, paper_parameters


def test_white_residual_passes_and_a_coloured_one_fails():
    rng = np.random.default_rng(1)
    u = np.sin(np.linspace(0, 20, 5000))
    white = residual_tests(rng.standard_normal(5000), u)
    assert white["white"] and white["uncorrelated_with_input"]
    assert white["band95"] == pytest.approx(1.96 / np.sqrt(5000), rel=1e-3)
    coloured = np.convolve(rng.standard_normal(5000), np.ones(10) / 10, mode="same")
    t = residual_tests(coloured, u)
    assert not t["white"] and t["autocorrelation_lag1"] > 0.8
    leaked = residual_tests(rng.standard_normal(5000) + 3 * u, u)
    assert not leaked["uncorrelated_with_input"]


def test_tied_column_moves_both_and_keeps_the_split():
    p = paper_parameters("slave")
    lay = make_layout(p, fix={"K2": 3e5}, tie=[("B2", "sigma2")])
    assert "B2+sigma2" in lay.column_names and "K2" in lay.fixed
    j = lay.column_names.index("B2+sigma2")
    s = np.zeros(lay.nf)
    s[j] = np.log(2.0)
    v = lay.values(s)
    assert v["B2"] == pytest.approx(2 * p["B2"]) and v["sigma2"] == pytest.approx(2 * p["sigma2"])
    assert lay.s_of(v)[j] == pytest.approx(np.log(2.0))


def test_stribeck_ratio_column_bounds_fc_below_fs():
    """With Fc and Fs free the columns are Fs (moving Fs and Fc) and Fc/Fs <= 1: eq. (6) is a bound."""
    p = paper_parameters("slave")  # Fc/Fs = 0.7
    lay = make_layout(p, fix={"K2": 3e5})
    fs, r = lay.column_names.index("Fs"), lay.column_names.index("Fc/Fs")
    assert lay.columns[fs].moves == ("Fs", "Fc") and lay.columns[r].moves == ("Fc",)
    assert lay.upper[r] == pytest.approx(np.log(1 / 0.7))            # Fc/Fs <= 1
    s = np.zeros(lay.nf)
    s[fs], s[r] = np.log(3.0), lay.upper[r]
    v = lay.values(s)
    assert v["Fs"] == pytest.approx(30.0) and v["Fc"] == pytest.approx(30.0)   # at the bound: Fc = Fs
    assert lay.s_of(v) == pytest.approx(s)
    held = make_layout(p, fix={"K2": 3e5}, hold_ratio=True)
    assert "Fc/Fs" not in held.column_names and "Fc" in held.free
    assert held.restrict(["M2"]).column("Fc/Fs") is None            # the held ratio survives a restrict
    with pytest.raises(ParameterError, match=r"Fc > Fs breaks eq. \(6\)"):
        make_layout(p.replace(Fc=12.0), fix={"K2": 3e5})
    only_fs = make_layout(p, fix={"K2": 3e5, "Fc": 7.0})            # Fc held: Fs may not go below it
    j = only_fs.column_names.index("Fs")
    assert only_fs.lower[j] == pytest.approx(np.log(0.7))


def test_layout_errors_name_the_parameter_and_the_fix():
    p = paper_parameters("slave")
    with pytest.raises(ParameterError, match="unknown slave parameter 'K3'"):
        make_layout(p, fix={"K3": 1.0})
    with pytest.raises(ParameterError, match=r"sigma1 starts at 0.*--fix sigma1=0"):
        make_layout(p.replace(sigma1=0.0))
    with pytest.raises(ParameterError, match="outside its bounds"):
        make_layout(p, bounds={"M2": (3.0, 4.0)})


def test_ci95_of_an_unseen_direction_is_none_not_an_overflow():
    # a closed-loop segment once gave rel_std ~ 1e3: math.exp(1.96e3) raised OverflowError
    lo, hi = ci95_log(2.0, 0.01)
    assert lo == pytest.approx(2.0 * np.exp(-0.0196)) and hi == pytest.approx(2.0 * np.exp(0.0196))
    assert ci95_log(2.0, 1e3) is None and ci95_log(2.0, float("inf")) is None
    assert ci95_log(2.0, float("nan")) is None


def test_the_screens_covariance_is_stable_where_the_gram_is_rounding():
    """identifiability._free_covariance(stable=True), the screens' covariance, on a Jacobian with singular
    values down to 1e-10 of the largest (a Gram eigenvalue of 1e-20, below its rounding of ~1e-16): the
    predicted stds match the exact ones within 1e-4 relative, with the Jacobian changed by 1e-14 relative
    too (the Gram's: inf for every column, measured; truth 11's step in tests/test_convergence_study.py)."""
    from telemicro_id.identifiability import _free_covariance

    rng = np.random.default_rng(4)
    N, n = 3000, 6
    U = np.linalg.qr(rng.standard_normal((N, n)))[0]
    V = np.linalg.qr(rng.standard_normal((n, n)))[0]
    s = np.logspace(0, -10, n)
    J = (U * s) @ V.T
    exact = np.sqrt(np.diag((V / s**2) @ V.T))
    for rel in (0.0, 1e-14):
        Jp = J * (1.0 + rel * rng.standard_normal(J.shape))
        got = np.sqrt(np.diag(_free_covariance([(Jp, np.zeros((N, 0)))], n, stable=True)))
        np.testing.assert_allclose(got, exact, rtol=1e-4)


def test_the_screens_take_columns_beyond_meaning_in_the_layouts_order():
    """structure._worst: stds beyond BEYOND_STD (interval > 1e300: their digits are rounding) go in the
    layout's order, not by size; near-ties (within TIE) go to the first in the layout's order; else the
    largest goes first."""
    from telemicro_id.structure import BEYOND_STD, TIE, _worst

    names = ["M2", "sigma0", "Fs"]
    assert _worst({"M2": 14.0, "sigma0": 1.0e13, "Fs": 1.2e13}, names) == "sigma0"
    assert _worst({"M2": 14.0, "sigma0": 2.0, "Fs": 2.0 * BEYOND_STD}, names) == "Fs"
    assert _worst({"M2": 4.0, "sigma0": 4.0 * (1.0 + 0.1 * TIE), "Fs": 1.0}, names) == "M2"
    assert _worst({"M2": 4.0, "sigma0": 4.1, "Fs": 1.0}, names) == "sigma0"
    assert _worst({"M2": 4.0, "sigma0": float("nan"), "Fs": 1.0}, names) == "sigma0"  # nan: not judged, beyond


def test_the_sensitivity_scan_is_the_sequential_recursion():
    """identifiability._affine_scan (the output sensitivities' propagation, every sample at once) equals
    the loop s_{n+1} = A_n s_n + B_n it replaced, on a 5 000-step record of contracting and expanding
    steps; and a single step, and none."""
    from telemicro_id.identifiability import _affine_scan

    rng = np.random.default_rng(3)
    n, nx, m = 5000, 3, 4
    A = np.eye(nx) + 1e-3 * rng.standard_normal((n, nx, nx))
    B = rng.standard_normal((n, nx, m))
    P, C = _affine_scan(A, B)
    p, c = np.eye(nx), np.zeros((nx, m))
    worst_p = worst_c = 0.0
    for k in range(n):
        p, c = A[k] @ p, A[k] @ c + B[k]
        worst_p = max(worst_p, float(np.max(np.abs(P[k] - p)) / np.max(np.abs(p))))
        worst_c = max(worst_c, float(np.max(np.abs(C[k] - c)) / np.max(np.abs(c))))
    assert worst_p < 1e-12 and worst_c < 1e-12
    P1, C1 = _affine_scan(A[:1], B[:1])
    np.testing.assert_array_equal(P1[0], A[0])
    np.testing.assert_array_equal(C1[0], B[0])
    assert _affine_scan(A[:0], B[:0])[1].shape == (0, nx, m)


@pytest.mark.parametrize("model", ["master", "slave"])
def test_step_jacobians_written_into_numpy_equal_the_kernels_own_evaluation(model):
    """identifiability._step_jacobians (CasADi's buffer straight into numpy) against the kernel evaluated on DM:
    the same dense blocks, also where the Jacobian has structural zeros (the master's: its buffer holds only
    the nonzeros)."""
    from telemicro_id import identifiability as idf
    from telemicro_id.records import make_record
    from telemicro_id.synth import synth_master_step, synth_slave_sine

    p = paper_parameters(model)
    exp = synth_master_step(p, voltage=2.0) if model == "master" else synth_slave_sine(p, duration=0.05, seed=2)
    r = make_record(model, exp, p, False, 1e-9)
    theta = np.log(np.abs(np.asarray(p.vector())))
    k, n = r.kernels, r.N - 1
    _, Jx, Jt = k.J.map("mJ", "serial", n, [2, 3], [])(r.X0[:, :-1] / r.D[:, None], r.U[:, :-1], theta, r.D)
    Jx = np.asarray(Jx).reshape(k.nx, n, k.nx).transpose(1, 0, 2)
    Jt = np.asarray(Jt).reshape(k.ntheta, n, k.nx).transpose(1, 2, 0)  # the kernel's (dG/dtheta)'
    got_x, got_t = idf._step_jacobians(r, [theta, theta])
    assert np.array_equal(got_x[0], Jx) and np.array_equal(got_t[1], Jt)
    if model == "master":
        assert k.J.sparsity_out(1).nnz() < k.nx ** 2  # the case the buffer's nonzeros must be scattered
