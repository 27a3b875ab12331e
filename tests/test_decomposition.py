"""The locked/shape decomposition (15)-(19) against a direct matrix computation."""
import casadi as ca
import numpy as np
import pytest

from telemicro_design.decomposition import (decompose, shape_damping_as_printed, to_locked_shape,
                                            to_master_slave)

M1, B1, M2, B2 = 7.3304, 491.13, 2.17, 1078.6


@pytest.mark.parametrize("k_f", [1.0, 2.5])
def test_s_diagonalises_inertia_and_gives_the_damping_blocks(k_f):
    d = decompose(M1, B1, M2, B2, k_f)
    Si = np.linalg.inv(np.array(d.S, float))
    Mbar = Si.T @ np.diag([M1 / k_f, M2]) @ Si
    Bbar = Si.T @ np.diag([B1 / k_f, B2]) @ Si
    np.testing.assert_allclose(Mbar, np.diag([d.M_L, d.M_E]), atol=1e-12)
    np.testing.assert_allclose(Bbar, [[d.B_L, d.B_LE], [d.B_LE, d.B_E]], rtol=1e-12)
    assert d.M_L == pytest.approx(M1 / k_f + M2)
    assert d.M_E == pytest.approx(M1 * M2 / (M1 + k_f * M2))


def test_table_iv_values_and_the_printed_b_e():
    d = decompose(M1, B1, M2, B2)
    assert d.M_E == pytest.approx(1.67435, rel=1e-5)
    assert np.sqrt(d.M_E / 2) == pytest.approx(0.915, abs=1e-3)  # delta_v bound of (43) at eps -> 0
    assert d.B_E == pytest.approx(667.77, abs=0.01)
    assert shape_damping_as_printed(M1, B1, M2, B2) == pytest.approx(337.47, abs=0.01)


def test_force_transform_round_trip_and_power():
    d = decompose(M1, B1, M2, B2, 1.7)
    T1, T2, Q1d, q2d = 0.3, -1.2, 2e-5, -5e-6
    T_L = T1 / d.k_f + T2
    T_E = (T1 * M2 - M1 * T2) / (M1 + d.k_f * M2)
    assert to_master_slave(d, T_L, T_E) == pytest.approx((T1, T2), rel=1e-12)
    V_L, qEd = to_locked_shape(d, Q1d, q2d)
    # power is invariant: T_L*V_L + T_E*qE' = (T1/k_f)*Q1' + T2*q2'
    assert T_L * V_L + T_E * qEd == pytest.approx(T1 / d.k_f * Q1d + T2 * q2d, rel=1e-12)


def test_works_on_casadi_symbols():
    m1 = ca.SX.sym("M1")
    d = decompose(m1, B1, M2, B2)
    f = ca.Function("f", [m1], [d.M_E, d.B_E])
    assert float(f(M1)[0]) == pytest.approx(decompose(M1, B1, M2, B2).M_E)
