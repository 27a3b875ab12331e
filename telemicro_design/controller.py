"""The passive bilateral controller of sections 6-7 as one discrete-time CasADi function.

One call of :func:`controller_function` is one sample period Ts of the rig's controller, exactly as
it runs in the C runtime (which generates C from this very function) and in the closed-loop
simulation (:mod:`telemicro_design.closed_loop`).  Per sample it

1. scales the master angle into the slave's space, Q1 = k_p*L_eff*theta (eq. (7));
2. differentiates Q1 and q2 (backward difference) and low-passes the velocities and the two force
   signals (first-order, 20 Hz by default, section 10; :mod:`telemicro_design.filters`);
3. runs a LuGre observer (6) on the *believed* parameters, z+ from the linearly implicit Euler rule
   (exact for (6), which is linear in z; keeps |sigma0*z| <= g), giving F_H^ and
   K_L^ = F_H^ + K2^*q_L (16) (+ K_pos^*q_L^2 for a slave with the position-quadratic spring) and
   K_E^ = -M1/(M1 + k_f*M2)*K_L^ (19); for a slave of the model
   family (docs/model_family.md) one z_i per bristle element (F_H^ summed) and one creep state w_j
   per creep element, driven by the measured q2, whose force joins F_H^;
4. decomposes velocities and forces with the believed S of (17)-(18)
   (:mod:`telemicro_design.decomposition`);
5. forms the locked controller (29) and the shape controller (21) in the NSD arrangement (32) with
   the flywheel terms (34): g(x)*x = min(1, |x|/f_o), switching regions C1 (41), C2 (47);
6. updates the four flywheels so that their energy changes by exactly the energy they deliver
   (:mod:`telemicro_design.flywheels`);
7. maps (T_L, T_E) back to (T1, T2) through S^T (the inverse of S^-T), applies the experiment's
   modification (49) and the voltage saturation when the design switches them on, and converts to
   voltages: v1 = T1*L_eff^/K (eq. (4), K = k*J), v2 = T2/K'^ (eq. (5)), or v2 = phi^-1(T2) of
   phi(v) = K' v + K_quad v^2 for a slave with the asymmetric term (:func:`actuator_inverse`).

Sign of Gamma_d.  (34)(i) prints Gamma_d = -[1 - g(x)x]*B'_L*M_L/M'_L, which makes the (1,1)
entry -Gamma_d of Omega in (32) non-negative, i.e. Omega not negative semi-definite, and makes the
locked damping vanish when the flywheel is full.  The NSD form and the target (29) both need
Gamma_d = +[1 - g(x)x]*B'_L*M_L/M'_L: the damping -B'_L*(M_L/M'_L)*V_L is then always applied, by
the flywheel term ("energy recapture") when L1 is on and directly when it is off.  We use that.

Interface (kept stable for the C runtime):
``controller_step(meas[4], state[NX], par[NP]) -> (cmd[5], state_next[NX], diag[ND])`` with
``meas = [theta (rad), q2 (m), F1 (N), F2 (N)]`` and
``cmd = [T1 (N), T2 (N), master voltage (V), slave voltage (V), saturated (0/1)]`` (T1, T2 after
(49) and saturation, i.e. consistent with the voltages).  Names of the state, parameter and
diagnostic entries: :data:`STATE_NAMES`, :data:`PARAMETER_NAMES`, :data:`DIAG_NAMES` (for a family
member :func:`state_names` and :func:`parameter_names` of its structure, the paper's with the
member's entries appended).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from telemicro_contract.parameters import SlaveStructure
from telemicro_contract.signals import (CMD_NAMES, DIAG_NAMES, FLYWHEEL_NAMES, MEAS_NAMES, PARAMETER_NAMES,
                                        STATE_NAMES, believed_parameter, family_believed_names, parameter_names,
                                        state_names)
from telemicro_id.models import creep_force, element_parameters, hysteresis_force, lugre_force, lugre_z_dot

from .decomposition import decompose, to_locked_shape, to_master_slave
from .filters import lowpass_coefficient, lowpass_update
from .flywheels import flywheel_energy, flywheel_update, in_region, switch_factor

__all__ = [
    "MEAS_NAMES",
    "CMD_NAMES",
    "STATE_NAMES",
    "PARAMETER_NAMES",
    "DIAG_NAMES",
    "FLYWHEEL_NAMES",
    "controller_function",
    "controller_storage_function",
    "STORAGE_NAMES",
    "controller_parameters",
    "controller_initial_state",
    "flywheel_energy_bound",
    "named",
    "state_names",
    "parameter_names",
    "actuator_inverse",
]


def controller_parameters(design) -> np.ndarray:
    """Numeric parameter vector ``par`` of :func:`controller_function` (order: :data:`PARAMETER_NAMES`).

    Parameters
    ----------
    design : telemicro_design.design.Design
        Uses ``design.believed`` for every model value the controller needs (Table IV's hats), the
        identified master ``k*J`` and ``k_p*L_eff`` for the torque constant and the position map,
        and ``design.options`` (validated when the design was loaded).

    Returns
    -------
    numpy.ndarray
        len(PARAMETER_NAMES) values; for a family member (docs/model_family.md)
        len(parameter_names(design.structure)), the member's believed values appended.
    """
    b = design.believed
    c = design.controller
    fw = design.flywheels
    bo = design.bounds
    opts = design.options
    Ts = float(design.sample_time)
    m = design.master
    family = family_believed_names(design.structure)
    values = {
        "Ts": Ts,
        "k_f": design.k_f,
        "position_scale": design.k_p * m["L_eff"],
        "K_torque": m["k"] * m["J"],
        **{believed_parameter(k): b[k] for k in b if k not in family},
        **{f"{k}_hat": b[k] for k in family},
        **{k: c[k] for k in ("Kp", "Kv", "M_L_des", "B_L_des", "K_L_des", "epsilon", "gamma",
                             "delta_v")},
        "F_E_hat_max": bo["F_E_hat_max"],
        "A_max": bo["A_max"],
        **{f"{key}_{n}": fw[n][key] for n in FLYWHEEL_NAMES for key in ("M_f", "f_o")},
        "velocity_alpha": lowpass_coefficient(opts["velocity_lowpass_hz"], Ts, "velocity_lowpass_hz"),
        "force_alpha": lowpass_coefficient(opts["lowpass_hz"], Ts, "lowpass_hz"),
        "use_modification_49": float(bool(opts["modification_49"])),
        "use_saturation": float(bool(opts["saturation"])),
        "use_lugre_compensation": float(bool(opts["lugre_compensation"])),
        "v_master_max": opts["master_voltage_max"],
        "v_slave_min": opts["slave_voltage_min"],
        "v_slave_max": opts["slave_voltage_max"],
    }
    return np.array([float(values[n]) for n in parameter_names(design.structure)])


def controller_initial_state(design, theta0: float = 0.0, q20: float = 0.0) -> np.ndarray:
    """Initial controller state: flywheels at their ``x0``, filters and observer at rest.

    ``theta0``, ``q20`` seed the position memory (and a family member's creep observer states,
    at rest there); the first sample (``primed`` = 0) uses zero velocity and the raw forces
    whatever they are.

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design.
    theta0 : float, optional
        Master angle at t = 0 [rad].
    q20 : float, optional
        Slave position at t = 0 [m].
    """
    x = dict.fromkeys(state_names(design.structure), 0.0)
    x["Q1_prev"] = design.k_p * design.master["L_eff"] * theta0
    x["q2_prev"] = q20
    for n in x:  # creep elements at rest at the start position (as the plant's, plant_initial_state)
        if n.startswith("w_cr_"):
            x[n] = q20
    for n in FLYWHEEL_NAMES:
        x[f"xf_{n}"] = design.flywheels[n]["x0"]
    return np.array([x[n] for n in state_names(design.structure)])


def flywheel_energy_bound(design) -> float:
    """c^2 of (33): the flywheels' initial energy sum(M_f*x0^2/2) [J].

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design.
    """
    return float(sum(0.5 * f["M_f"] * f["x0"] ** 2 for f in design.flywheels.values()))


def actuator_inverse(u, K_prime, K_quad):
    """v = phi^-1(u) of phi(v) = K' v + K_quad v^2 on its increasing branch, and whether u is out of reach.

    The root of K_quad v^2 + K' v - u = 0 with phi'(v) = K' + 2 K_quad v > 0, written
    v = 2 u/(K' + sqrt(K'^2 + 4 K_quad u)) (no cancellation, K_quad = 0 gives u/K').  A force beyond
    the extremum of phi (K'^2 + 4 K_quad u < 0) has no root: the turning voltage -K'/(2 K_quad) is
    applied and flagged (docs/model_family.md; ``actuator_invertible`` of the gate keeps the turning
    voltage outside the design's voltage range).

    Parameters
    ----------
    u : casadi.SX or float
        The force the controller commands [N].
    K_prime : casadi.SX or float
        K' > 0 [N/V].
    K_quad : casadi.SX or float
        [N/V^2], signed.

    Returns
    -------
    (v, out_of_reach)
    """
    disc = K_prime * K_prime + 4.0 * K_quad * u
    out = disc < 0.0
    turning = -K_prime / (2.0 * K_quad + (K_quad == 0))  # used only when disc < 0, i.e. K_quad != 0
    v = ca.if_else(out, turning, 2.0 * u / (K_prime + ca.sqrt(ca.fmax(disc, 0.0))))
    return v, out


def _observer(q2, q2dot, S, P, Ts, structure):
    """The slave observer (6) per element and the creep states: (compensated force, next states).

    Element i: z_i+ by the linearly implicit Euler rule (exact for (6), linear in z_i), F_H summed
    over the elements (eq. (6') of docs/model_family.md).  Creep element j: w_j' = (q2 - w_j)/tau_j
    driven by the measured q2, implicit Euler; its force k_cr_j (q2 - w_j+) is compensated with F_H.
    The paper's slave is the single-element expression of before, unchanged.
    """
    if structure.is_paper:
        lugre = {k: P[believed_parameter(k)] for k in ("sigma0", "sigma1", "sigma2", "Fc", "Fs", "v_st")}
        z = S["z_hat"]
        zdot = lugre_z_dot(q2dot, z, lugre)
        a_z = -ca.jacobian(zdot, z)  # sigma0*|q2dot|/g(q2dot) >= 0
        z_next = z + Ts * zdot / (1.0 + Ts * a_z)
        return lugre_force(q2dot, z_next, lugre), [z_next], []
    B = {n: P[f"{n}_hat"] for n in structure.spec}
    zs = [S["z_hat"]] + [S[f"{n}_hat"] for n in structure.states[3:3 + structure.elements - 1]]
    z_next = []
    for z, e in zip(zs, element_parameters(B, structure)):
        zdot = lugre_z_dot(q2dot, z, e)
        z_next.append(z + Ts * zdot / (1.0 + Ts * -ca.jacobian(zdot, z)))
    ws = [S[f"{n}_hat"] for n in structure.states[2 + structure.elements:]]
    w_next = [(w + Ts / B[tau] * q2) / (1.0 + Ts / B[tau]) for w, (_k, tau) in zip(ws, structure.creep_names)]
    F_cr, _ = creep_force(q2, w_next, B, structure)
    return hysteresis_force(q2dot, z_next, B, structure) + F_cr, z_next, w_next


def _controller_expressions(meas, state, par, structure: SlaveStructure = SlaveStructure()):
    """The controller's SX expressions (cmd, state_next, diag) for one sample."""
    P = {n: par[i] for i, n in enumerate(parameter_names(structure))}
    S = {n: state[i] for i, n in enumerate(state_names(structure))}
    Ts, k_f = P["Ts"], P["k_f"]
    theta, q2, F1, F2 = meas[0], meas[1], meas[2], meas[3]
    primed = S["primed"]

    # 1-2. scaled position (7), differentiated and filtered velocities and forces (section 10)
    Q1 = P["position_scale"] * theta
    Q1dot_raw = primed * (Q1 - S["Q1_prev"]) / Ts
    q2dot_raw = primed * (q2 - S["q2_prev"]) / Ts
    Q1dot = lowpass_update(S["Q1dot_f"], Q1dot_raw, P["velocity_alpha"])
    q2dot = lowpass_update(S["q2dot_f"], q2dot_raw, P["velocity_alpha"])
    F1_prev = ca.if_else(primed > 0.5, S["F1_f"], F1)
    F2_prev = ca.if_else(primed > 0.5, S["F2_f"], F2)
    F1f = lowpass_update(F1_prev, F1, P["force_alpha"])
    F2f = lowpass_update(F2_prev, F2, P["force_alpha"])

    # 3. LuGre observer (6) on the believed parameters, per element; creep states (family member)
    F_obs, z_next, w_next = _observer(q2, q2dot, S, P, Ts, structure)
    F_H = P["use_lugre_compensation"] * F_obs

    # 4. decomposition (15)-(19) with the believed M1, B1, M2, B2
    d = decompose(P["M1_hat"], P["B1_hat"], P["M2_hat"], P["B2_hat"], k_f)
    V_L, qdot_E = to_locked_shape(d, Q1dot, q2dot)
    q_L = d.x * Q1 + d.y * q2
    q_E = Q1 - q2
    F_L = F1f / k_f + F2f                                          # (16)
    F_E = (F1f * P["M2_hat"] - P["M1_hat"] * F2f) / (P["M1_hat"] + k_f * P["M2_hat"])  # (19)
    K_L = F_H + P["K2_hat"] * q_L                                  # (16)
    if structure.spring == "quadratic":  # the spring K2 q + K_pos q^2 of a family member, in (16)
        K_L = K_L + P["K_pos_hat"] * q_L * q_L
    K_E = -d.K_E_factor * K_L                                      # (19)
    ratio = d.M_L / P["M_L_des"]
    mu = ratio - 1.0
    D_L = P["B_L_des"] * ratio                                     # B'_L M_L/M'_L
    Kp, Kv = P["Kp"], P["Kv"]
    V = 0.5 * d.M_E * qdot_E ** 2 + 0.5 * Kp * q_E ** 2 + P["epsilon"] * q_E * d.M_E * qdot_E  # (23)
    G_L = 0.5 * d.M_L * V_L ** 2 + 0.5 * P["K_L_des"] * ratio * q_L ** 2                   # (36)
    A = ca.fabs(d.B_LE * V_L + d.B_E * qdot_E + K_E)                                         # (47)

    # 5. flywheel terms (34); h = g(x)*x
    xf = {n: S[f"xf_{n}"] for n in FLYWHEEL_NAMES}
    Mf = {n: P[f"M_f_{n}"] for n in FLYWHEEL_NAMES}
    h = {n: switch_factor(xf[n], P[f"f_o_{n}"]) for n in FLYWHEEL_NAMES}
    P1 = in_region(xf["E1"], Mf["E1"], P["f_o_E1"], P["F_E_hat_max"], V, P["gamma"], P["delta_v"])
    P2 = in_region(xf["E2"], Mf["E2"], P["f_o_E2"], P["A_max"], V, P["gamma"], P["delta_v"])
    term = {
        "L1": h["L1"] * (mu * F_L - D_L * V_L),                    # Pi^1 * xdot_L1, (34 ii)
        "L2": h["L2"] * (K_L + d.B_L * V_L + d.B_LE * qdot_E),     # Pi^2 * xdot_L2, (34 iii)
        "E1": -h["E1"] * Kv * qdot_E - P1 * F_E,                   # Sigma^1 * xdot_E1, (34 v)
        "E2": P2 * (d.B_LE * V_L + d.B_E * qdot_E + K_E),          # Sigma^2 * xdot_E2, (34 vi)
    }
    port = {"L1": V_L, "L2": V_L, "E1": qdot_E, "E2": qdot_E}

    # 6. energy-exact flywheel updates
    xf_next, lam, draw = {}, {}, {}
    for n in FLYWHEEL_NAMES:
        xf_next[n], lam[n], drawn = flywheel_update(xf[n], Mf[n], term[n] * port[n], Ts)
        draw[n] = drawn / Ts

    # NSD structure (32): direct (dissipative) parts plus the granted flywheel terms
    T_L = (-(1.0 - h["L1"]) * D_L * V_L + lam["L1"] * term["L1"] + lam["L2"] * term["L2"]
           - P["K_L_des"] * ratio * q_L)
    kv_direct = -(1.0 - h["E1"]) * Kv * qdot_E
    T_E = kv_direct + lam["E1"] * term["E1"] + lam["E2"] * term["E2"] - Kp * q_E
    s_c_internal = T_L * V_L + T_E * qdot_E

    # 7. back to master/slave (S^T), modification (49), saturation, voltages
    T1_nsd, T2_nsd = to_master_slave(d, T_L, T_E)
    # q_E, q_E' terms of T_E as actually applied (Kv direct + recaptured, Kp, B_E^ through E2)
    T_E_q = kv_direct - lam["E1"] * h["E1"] * Kv * qdot_E - Kp * q_E + lam["E2"] * P2 * d.B_E * qdot_E
    T1_unsat = T1_nsd - P["use_modification_49"] * k_f * T_E_q
    T2_unsat = T2_nsd
    v1 = T1_unsat * P["L_eff_hat"] / P["K_torque"]
    quadratic = structure.asymmetry == "quadratic"
    if quadratic:  # v2 = phi^-1(T2) on the increasing branch of K' v + K_quad v^2
        v2, out_of_reach = actuator_inverse(T2_unsat, P["K_prime_hat"], P["K_quad_hat"])
    else:
        v2 = T2_unsat / P["K_prime_hat"]
    v1_sat = ca.fmin(ca.fmax(v1, -P["v_master_max"]), P["v_master_max"])
    v2_sat = ca.fmin(ca.fmax(v2, P["v_slave_min"]), P["v_slave_max"])
    sat_on = P["use_saturation"] > 0.5
    v1_out = ca.if_else(sat_on, v1_sat, v1)
    v2_out = ca.if_else(sat_on, v2_sat, v2)
    limited = ca.logic_or(v1_out != v1, v2_out != v2)
    saturated = ca.if_else(ca.logic_or(limited, out_of_reach) if quadratic else limited, 1.0, 0.0)
    T1_out = v1_out * P["K_torque"] / P["L_eff_hat"]
    if quadratic:
        T2_out = P["K_prime_hat"] * v2_out + P["K_quad_hat"] * v2_out * v2_out
    else:
        T2_out = v2_out * P["K_prime_hat"]

    E_fly = sum(flywheel_energy(xf_next[n], Mf[n]) for n in FLYWHEEL_NAMES)
    cmd = ca.vertcat(T1_out, T2_out, v1_out, v2_out, saturated)
    state_next = ca.vertcat(Q1, q2, Q1dot, q2dot, F1f, F2f, z_next[0],
                            xf_next["L1"], xf_next["L2"], xf_next["E1"], xf_next["E2"], 1.0,
                            *z_next[1:], *w_next)
    diag_values = {
        "Q1": Q1, "Q1dot": Q1dot, "q2dot": q2dot, "F1_f": F1f, "F2_f": F2f, "q_E": q_E,
        "qdot_E": qdot_E, "q_L": q_L, "V_L": V_L, "V": V, "G_L": G_L, "F_L": F_L,
        "F_E_hat": F_E, "F_H_hat": F_H, "K_L_hat": K_L, "K_E_hat": K_E, "A": A,
        **{f"h_{n}": h[n] for n in FLYWHEEL_NAMES}, "P1": P1, "P2": P2,
        **{f"draw_{n}": draw[n] for n in FLYWHEEL_NAMES},
        **{f"lam_{n}": lam[n] for n in FLYWHEEL_NAMES},
        "T_L": T_L, "T_E": T_E, "T1_nsd": T1_nsd, "T2_nsd": T2_nsd,
        "T1_unsat": T1_unsat, "T2_unsat": T2_unsat, "s_c_internal": s_c_internal,
        "E_flywheels": E_fly,
    }
    diag = ca.vertcat(*[diag_values[n] for n in DIAG_NAMES])
    return cmd, state_next, diag


_FUNCTION_CACHE: dict = {}


def controller_function(structure: SlaveStructure | None = None) -> ca.Function:
    """The controller for one sample, ``controller_step(meas, state, par) -> (cmd, state_next, diag)``.

    Built on SX, so :meth:`casadi.Function.generate` writes plain C with no allocation.  The
    design's numbers enter only through ``par`` (:func:`controller_parameters`), so one function
    (and one generated C file) serves every design of one slave family member.

    Parameters
    ----------
    structure : SlaveStructure, optional
        The slave's family member (``design.structure``; default the paper's): N observer
        elements, phi^-1 of the asymmetric term, the creep states (docs/model_family.md).

    Returns
    -------
    casadi.Function
        Inputs ``meas`` (4), ``state`` (len(state_names(structure))), ``par``
        (len(parameter_names(structure))); outputs ``cmd`` (5), ``state_next``, ``diag``
        (len(DIAG_NAMES)).  The paper's member: :data:`STATE_NAMES`, :data:`PARAMETER_NAMES`.
    """
    structure = structure or SlaveStructure()
    key = ("f", structure)
    if key not in _FUNCTION_CACHE:
        meas = ca.SX.sym("meas", len(MEAS_NAMES))
        state = ca.SX.sym("state", len(state_names(structure)))
        par = ca.SX.sym("par", len(parameter_names(structure)))
        cmd, state_next, diag = _controller_expressions(meas, state, par, structure)
        _FUNCTION_CACHE[key] = ca.Function(
            "controller_step", [meas, state, par], [cmd, state_next, diag],
            ["meas", "state", "par"], ["cmd", "state_next", "diag"])
    return _FUNCTION_CACHE[key]


#: The controller's stored energy an online change of ``par`` acts on (:func:`controller_storage_function`).
STORAGE_NAMES = ("E_flywheels", "E_shape_spring", "E_locked_spring")


def controller_storage_function(structure: SlaveStructure | None = None) -> ca.Function:
    """``controller_storage(state, par) -> storage[3]`` [J], the energy the controller holds at a state.

    The flywheels' kinetic energy sum(M_f x_f^2/2) (eq. (33)), the shape spring Kp q_E^2/2 of V
    (eq. (23)) and the locked spring K'_L (M_L/M'_L) q_L^2/2 of G_L (eq. (36)), at the positions the
    state holds (the previous sample, q_E = Q1 - q2, q_L = x Q1 + y q2 with the believed S of
    eq. (18)).  A parameter change applied at that state changes these at once; the runtime refuses
    one that would add energy (``telemicro_runtime`` online tuning: a flywheel mass 1 -> 2 kg at
    9 rad/s adds 40.5 J).  Same expressions as :func:`controller_function`.

    Parameters
    ----------
    structure : SlaveStructure, optional
        The slave's family member (the layout of ``state`` and ``par``; default the paper's).

    Returns
    -------
    casadi.Function
        Inputs ``state`` (len(state_names(structure))), ``par`` (len(parameter_names(structure)));
        output ``storage`` (len(STORAGE_NAMES)) [J].
    """
    structure = structure or SlaveStructure()
    key = ("storage", structure)
    if key not in _FUNCTION_CACHE:
        state = ca.SX.sym("state", len(state_names(structure)))
        par = ca.SX.sym("par", len(parameter_names(structure)))
        P = {n: par[i] for i, n in enumerate(parameter_names(structure))}
        S = {n: state[i] for i, n in enumerate(state_names(structure))}
        d = decompose(P["M1_hat"], P["B1_hat"], P["M2_hat"], P["B2_hat"], P["k_f"])
        Q1, q2 = S["Q1_prev"], S["q2_prev"]
        q_E, q_L = Q1 - q2, d.x * Q1 + d.y * q2
        flywheels = sum(flywheel_energy(S[f"xf_{n}"], P[f"M_f_{n}"]) for n in FLYWHEEL_NAMES)
        shape = 0.5 * P["Kp"] * q_E ** 2
        locked = 0.5 * P["K_L_des"] * (d.M_L / P["M_L_des"]) * q_L ** 2
        _FUNCTION_CACHE[key] = ca.Function("controller_storage", [state, par],
                                                 [ca.vertcat(flywheels, shape, locked)],
                                                 ["state", "par"], ["storage"])
    return _FUNCTION_CACHE[key]


def named(values, names) -> dict:
    """``{name: row}`` of a vector or of a (len(names) x N) array, for reading diagnostics.

    Parameters
    ----------
    values : array_like
        A vector, or one row per name.
    names : sequence of str
        E.g. :data:`DIAG_NAMES`.

    Returns
    -------
    dict
    """
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 1:
        return {n: float(arr[i]) for i, n in enumerate(names)}
    return {n: arr[i] for i, n in enumerate(names)}
