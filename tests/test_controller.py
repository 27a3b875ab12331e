"""The discrete-time controller (21), (29), (32)-(34), (49): structure, NSD algebra, flywheel energy."""
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from telemicro_design import controller as C
from telemicro_design.decomposition import decompose
from telemicro_design.design import load_design
from telemicro_design.filters import FilterError, lowpass_coefficient
from telemicro_design.flywheels import flywheel_energy, flywheel_update, switch_factor

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def design():
    return load_design(ROOT / "data/designs/paper_table_iv.toml")


@pytest.fixture(scope="module")
def f():
    return C.controller_function()


def _call(f, meas, state, par):
    cmd, xn, diag = f(meas, state, par)
    return (np.asarray(cmd).ravel(), C.named(np.asarray(xn).ravel(), C.STATE_NAMES),
            C.named(np.asarray(diag).ravel(), C.DIAG_NAMES))


def _primed_state(design, **over):
    x = C.named(C.controller_initial_state(design), C.STATE_NAMES)
    x.update(primed=1.0, **over)
    return np.array([x[n] for n in C.STATE_NAMES])


def test_interface_is_the_runtime_contract(f, design, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert f.name() == "controller_step"
    assert [f.name_in(i) for i in range(3)] == ["meas", "state", "par"]
    assert [f.name_out(i) for i in range(3)] == ["cmd", "state_next", "diag"]
    assert f.size1_in(0) == 4 and f.size1_in(1) == len(C.STATE_NAMES) == 12
    assert f.size1_in(2) == len(C.PARAMETER_NAMES) == C.controller_parameters(design).size
    assert f.size1_out(0) == 5 and f.size1_out(2) == len(C.DIAG_NAMES)
    assert f.is_a("SXFunction")
    f.generate("controller_step.c", {"with_header": True})
    text = (tmp_path / "controller_step.c").read_text()
    assert "casadi_real" in text and "int controller_step(" in text


def test_parameters_use_believed_values(design):
    p = C.named(C.controller_parameters(design), C.PARAMETER_NAMES)
    assert p["M1_hat"] == 14.13 and p["B2_hat"] == 3000.0 and p["sigma0_hat"] == 1.0e5
    assert p["L_eff_hat"] == 0.1
    assert p["position_scale"] == pytest.approx(1e-4 / np.pi, rel=1e-12)  # 180 deg -> 100 um
    assert p["K_torque"] == pytest.approx(648.1 * 0.35e-4)
    assert p["velocity_alpha"] == pytest.approx(np.exp(-2 * np.pi * 20 * 1e-4), rel=1e-12)


def test_all_flywheels_on_reproduce_29_and_21(f, design):
    """With every flywheel ON the NSD output equals the intended control (29) and (21)."""
    par = C.controller_parameters(design)
    P = C.named(par, C.PARAMETER_NAMES)
    par_nolugre = par.copy()
    par_nolugre[C.PARAMETER_NAMES.index("use_lugre_compensation")] = 0.0
    # velocity filter state chosen so that the filtered velocities are known
    state = _primed_state(design, Q1_prev=9e-6, q2_prev=8.5e-6, Q1dot_f=2e-5, q2dot_f=1.5e-5,
                          F1_f=0.3, F2_f=-0.2)
    meas = [3e-1, 8.6e-6, 0.31, -0.22]
    _, xn, dg = _call(f, meas, state, par_nolugre)
    d = decompose(P["M1_hat"], P["B1_hat"], P["M2_hat"], P["B2_hat"], P["k_f"])
    Q1 = P["position_scale"] * meas[0]
    a = P["velocity_alpha"]
    Q1dot = a * 2e-5 + (1 - a) * (Q1 - 9e-6) / 1e-4
    q2dot = a * 1.5e-5 + (1 - a) * (8.6e-6 - 8.5e-6) / 1e-4
    F1 = a * 0.3 + (1 - a) * 0.31
    F2 = a * -0.2 + (1 - a) * -0.22
    VL, qEd = d.x * Q1dot + d.y * q2dot, Q1dot - q2dot
    qL, qE = d.x * Q1 + d.y * 8.6e-6, Q1 - 8.6e-6
    KL = P["K2_hat"] * qL
    ratio = d.M_L / P["M_L_des"]
    TL = (ratio - 1) * (F1 + F2) + (d.B_L - P["B_L_des"] * ratio) * VL + KL + d.B_LE * qEd  # (29)
    FE = (F1 * P["M2_hat"] - P["M1_hat"] * F2) / (P["M1_hat"] + P["M2_hat"])
    TE = -P["Kv"] * qEd - P["Kp"] * qE - FE + d.B_LE * VL + d.B_E * qEd - d.K_E_factor * KL  # (21)
    assert dg["h_L1"] == dg["h_L2"] == dg["h_E1"] == dg["P1"] == dg["P2"] == 1.0
    assert dg["T_L"] == pytest.approx(TL, rel=1e-12)
    assert dg["T_E"] == pytest.approx(TE, rel=1e-12)
    # S^T back-transformation: T_L = T1/k_f + T2, T_E = (T1*M2 - M1*T2)/(M1 + k_f*M2)
    T1, T2 = dg["T1_nsd"], dg["T2_nsd"]
    assert T1 + T2 == pytest.approx(TL, rel=1e-12)
    assert (T1 * P["M2_hat"] - P["M1_hat"] * T2) / (P["M1_hat"] + P["M2_hat"]) == pytest.approx(TE, rel=1e-10)


def test_flywheels_off_leave_only_passive_terms(f, design):
    """Thresholds far above the speeds: T_L = -B'_L M_L/M'_L V_L and T_E = -Kv qE' - Kp qE (32)."""
    off = design.replace(flywheels={n: {"f_o": 1e6} for n in C.FLYWHEEL_NAMES})
    par = C.controller_parameters(off)
    P = C.named(par, C.PARAMETER_NAMES)
    state = _primed_state(off, Q1_prev=9e-6, q2_prev=8.5e-6, Q1dot_f=2e-5, q2dot_f=1.5e-5)
    _, _, dg = _call(f, [3e-1, 8.6e-6, 0.31, -0.22], state, par)
    d = decompose(P["M1_hat"], P["B1_hat"], P["M2_hat"], P["B2_hat"], 1.0)
    assert dg["P1"] == dg["P2"] == 0.0
    h = dg["h_L1"]
    assert h == pytest.approx(9.0 / 1e6)
    # the L1 damping is always applied in full: directly (1-h) plus recaptured h
    assert dg["T_L"] == pytest.approx(-P["B_L_des"] * d.M_L / P["M_L_des"] * dg["V_L"]
                                      + dg["h_L1"] * (d.M_L / P["M_L_des"] - 1) * dg["F_L"]
                                      + dg["h_L2"] * (dg["K_L_hat"] + d.B_L * dg["V_L"] + d.B_LE * dg["qdot_E"]),
                                      rel=1e-10)
    assert dg["T_E"] == pytest.approx(-P["Kv"] * dg["qdot_E"] - P["Kp"] * dg["q_E"], rel=1e-12)


def test_switch_factor_is_g_times_x():
    xs = np.array([-5.0, -2.0, -0.5, 0.0, 0.5, 2.0, 5.0])
    h = np.array([float(switch_factor(x, 2.0)) for x in xs])
    np.testing.assert_allclose(h, [1.0, 1.0, 0.25, 0.0, 0.25, 1.0, 1.0])


@pytest.mark.parametrize("demand", [-3.7, 0.0, 1e-3, 2.5e4, 1e9])
def test_flywheel_update_conserves_energy_per_sample(demand):
    """E(x+) = E(x) - Ts*lam*demand to 1e-12 relative; a flywheel never goes below empty."""
    Ts, M = 1e-4, 1.3
    rng = np.random.default_rng(4)
    for x in np.concatenate([rng.uniform(-20, 20, 50), [0.0, 1e-9]]):
        xn, lam, drawn = (float(v) for v in flywheel_update(x, M, demand, Ts))
        E, En = flywheel_energy(x, M), flywheel_energy(xn, M)
        assert En == pytest.approx(E - drawn, rel=1e-12, abs=1e-12 * max(E, 1e-300))
        assert 0.0 <= lam <= 1.0 and En >= 0.0
        if Ts * demand <= E:
            assert lam == 1.0 and drawn == pytest.approx(Ts * demand, rel=1e-15)
        else:
            assert En == pytest.approx(0.0, abs=1e-12 * E + 1e-300)
        if x != 0.0 and En > 0:
            assert np.sign(xn) == np.sign(x)


def test_controller_step_flywheel_ledger_is_exact(f, design):
    """Through the full controller: each flywheel's energy change equals -Ts*draw (1e-12)."""
    par = C.controller_parameters(design)
    rng = np.random.default_rng(5)
    state = C.controller_initial_state(design)
    E0 = None
    total_drawn = 0.0
    for k in range(300):
        meas = [0.35 + 1e-3 * rng.standard_normal(), 11e-6 + 2e-7 * rng.standard_normal(),
                rng.normal(0, 1), rng.normal(0, 0.5)]
        cmd, xn, dg = f(meas, state, par)
        dg = C.named(np.asarray(dg).ravel(), C.DIAG_NAMES)
        xs = C.named(np.asarray(state).ravel(), C.STATE_NAMES)
        xnn = C.named(np.asarray(xn).ravel(), C.STATE_NAMES)
        for n in C.FLYWHEEL_NAMES:
            M = design.flywheels[n]["M_f"]
            dE = flywheel_energy(xnn[f"xf_{n}"], M) - flywheel_energy(xs[f"xf_{n}"], M)
            assert dE == pytest.approx(-1e-4 * dg[f"draw_{n}"], abs=1e-12 * 100)
        total_drawn += 1e-4 * sum(dg[f"draw_{n}"] for n in C.FLYWHEEL_NAMES)
        state = np.asarray(xn).ravel()
    c2 = C.flywheel_energy_bound(design)
    assert c2 == pytest.approx(0.5 * (81 + 13.4 ** 2 + 2.4 ** 2 + 4))
    assert c2 - dg["E_flywheels"] == pytest.approx(total_drawn, abs=1e-12 * c2)


def test_saturation_and_voltages(f, design):
    par = C.controller_parameters(design)
    P = C.named(par, C.PARAMETER_NAMES)
    state = _primed_state(design)
    cmd, _, dg = _call(f, [1.0, 0.0, 5.0, 0.0], state, par)  # 57 deg of position error
    assert cmd[4] == 1.0
    assert abs(cmd[2]) <= 24.0 and abs(cmd[3]) <= 150.0
    assert max(abs(dg["T1_unsat"] * P["L_eff_hat"] / P["K_torque"]), abs(dg["T2_unsat"] / 0.2194)) > 24.0
    assert cmd[0] == pytest.approx(cmd[2] * P["K_torque"] / P["L_eff_hat"], rel=1e-12)
    assert cmd[1] == pytest.approx(cmd[3] * 0.2194, rel=1e-12)
    nosat = design.replace(options={"saturation": False})
    cmd2, _, dg2 = _call(f, [1.0, 0.0, 5.0, 0.0], state, C.controller_parameters(nosat))
    assert cmd2[4] == 0.0
    assert cmd2[2] == pytest.approx(dg2["T1_unsat"] * P["L_eff_hat"] / P["K_torque"], rel=1e-12)


def test_modification_49_removes_the_qE_terms_from_T1(f, design):
    on = C.controller_parameters(design)
    off = C.controller_parameters(design.replace(options={"modification_49": False}))
    P = C.named(on, C.PARAMETER_NAMES)
    state = _primed_state(design, Q1_prev=9e-6, q2_prev=8e-6, Q1dot_f=1e-5, q2dot_f=2e-5)
    meas = [0.3, 8.1e-6, 0.0, 0.0]
    _, _, d_on = _call(f, meas, state, on)
    _, _, d_off = _call(f, meas, state, off)
    d = decompose(P["M1_hat"], P["B1_hat"], P["M2_hat"], P["B2_hat"], 1.0)
    removed = -P["Kv"] * d_on["qdot_E"] - P["Kp"] * d_on["q_E"] + d.B_E * d_on["qdot_E"]  # (49)
    assert d_off["T1_unsat"] == pytest.approx(d_off["T1_nsd"], rel=1e-14)
    assert d_on["T1_unsat"] == pytest.approx(d_on["T1_nsd"] - removed, rel=1e-12)
    assert d_on["T2_unsat"] == d_off["T2_unsat"]


def test_first_sample_has_zero_velocity(f, design):
    par = C.controller_parameters(design)
    _, xn, dg = _call(f, [0.5, 3e-6, 1.0, 0.0], C.controller_initial_state(design), par)
    assert dg["Q1dot"] == 0.0 and dg["q2dot"] == 0.0 and dg["F1_f"] == 1.0
    assert xn["primed"] == 1.0 and xn["Q1_prev"] == pytest.approx(0.5e-4 / np.pi)


def test_lowpass_rejects_cutoff_above_nyquist():
    with pytest.raises(FilterError, match="option 'lowpass_hz' = 6000.0 Hz is not below the Nyquist"):
        lowpass_coefficient(6000.0, 1e-4, "lowpass_hz")
    assert lowpass_coefficient(0.0, 1e-4) == 0.0


def test_switching_regions_41_and_47():
    """P = 1 iff M_f x^2/2 > M_f f_o^2/2 + 2*bound*sqrt(V)/(gamma*delta_v)."""
    from telemicro_design.flywheels import in_region

    # 0.5*2.4^2 = 2.88 against 0.5*2^2 + 2*4*sqrt(V)/(0.1*5) = 2 + 16*sqrt(V)
    assert float(in_region(2.4, 1.0, 2.0, 4.0, 0.0, 0.1, 5.0)) == 1.0
    assert float(in_region(2.4, 1.0, 2.0, 4.0, (0.88 / 16) ** 2 * 0.99, 0.1, 5.0)) == 1.0
    assert float(in_region(2.4, 1.0, 2.0, 4.0, (0.88 / 16) ** 2 * 1.01, 0.1, 5.0)) == 0.0
    assert float(in_region(-2.4, 1.0, 2.0, 4.0, 0.0, 0.1, 5.0)) == 1.0
    assert float(in_region(2.0, 1.0, 2.0, 4.0, 0.0, 0.1, 5.0)) == 0.0   # strict inequality


def test_controller_options_are_checked_when_the_design_loads(design):
    """An inverted voltage range never reaches the controller: the design refuses it."""
    from telemicro_design.design import DesignError
    with pytest.raises(DesignError, match=r"\[options\] key 'slave_voltage_min' = 10.0 must be below slave_voltage_max"):
        design.replace(options={"slave_voltage_min": 10.0, "slave_voltage_max": -10.0})
    with pytest.raises(DesignError, match=r"\[options\] key 'master_voltage_max' must be > 0"):
        design.replace(options={"master_voltage_max": 0.0})
