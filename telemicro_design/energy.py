"""Energy audit of a closed-loop run (Definitions 2-3, eqs. (12) and (33)) and of the assumed bounds.

Three ledgers, from the most physical to the most internal:

``controller_energy`` -- the energy the actuators actually put into the plant, in the scaled
    coordinates of (12)/(33): the forces are the ones the *true* actuators produce from the
    commanded voltages (T1 = K*v1/L_eff, T2 = K'*v2 with the identified K, L_eff, K'; for a slave
    with the asymmetric term T2 = K'*v2 + K_quad*v2^2, docs/model_family.md), held over
    each sample, so the work of sample k is exactly T1_k*(Q1_{k+1} - Q1_k)/k_f + T2_k*(q2_{k+1} - q2_k).
    Definition 3 asks for its running integral to stay <= c^2 at every sample.
``controller_energy_internal`` -- sum Ts*(T_L*V_L + T_E*qE') with the controller's own velocity
    estimates, before (49) and saturation: what the NSD structure (32) bounds.
``flywheel ledger`` -- c^2 - E_flywheels(k) - sum Ts*draws: zero to rounding when the discrete
    flywheel update conserves the energy it exchanges (:mod:`telemicro_design.flywheels`).

The bounds behind the passivity checks are audited along the run: G_L(t) <= G_L_bar (36),
|F_E^| <= F_E_hat_max (41)-(42), A(t) <= A_max (47)-(48), V(0) <= V0 and V >= delta_v^2*qE'^2 (43);
a run that breaks one says so in ``assumption_violations``.
"""
from __future__ import annotations

import numpy as np

from telemicro_contract.conditions import actuator_force

from .controller import flywheel_energy_bound, FLYWHEEL_NAMES

__all__ = ["energy_audit", "summarize", "contact_mask"]


def _scaled_positions(result):
    d = result.design
    Q1 = d.k_p * d.master["L_eff"] * result.plant["theta"]
    Q1n = d.k_p * d.master["L_eff"] * result.plant_next[:, 0]
    return Q1, result.plant["q2"], Q1n, result.plant_next[:, 2]


def energy_audit(result) -> dict:
    """Energy ledgers and assumption checks of a :class:`~telemicro_design.closed_loop.SimulationResult`.

    Parameters
    ----------
    result : SimulationResult
        A closed-loop run.

    Returns
    -------
    dict
        ``controller_energy`` (N,) running generated energy [J] (eq. (12) with the true actuators),
        ``controller_energy_internal`` (N,), ``flywheel_ledger_residual`` (N,) [J],
        ``energy_bound`` c^2 [J], ``controller_energy_max``, ``controller_energy_internal_max``,
        ``flywheel_ledger_max_abs`` and ``assumption_violations`` (list of dicts).
    """
    d = result.design
    Ts = float(d.sample_time)
    m = d.master
    K = m["k"] * m["J"]
    T1 = K * result.cmd["v_master"] / m["L_eff"]
    v2 = result.cmd["v_slave"]
    T2 = actuator_force(d.slave, v2) if "K_quad" in d.slave else d.slave["K_prime"] * v2
    Q1, q2, Q1n, q2n = _scaled_positions(result)
    work = T1 * (Q1n - Q1) / d.k_f + T2 * (q2n - q2)
    W = np.cumsum(work)
    W_int = np.cumsum(Ts * result.diag["s_c_internal"])
    c2 = flywheel_energy_bound(d)
    drawn = Ts * sum(result.diag[f"draw_{n}"] for n in FLYWHEEL_NAMES)
    ledger = c2 - result.diag["E_flywheels"] - np.cumsum(drawn)

    viol = []

    def check(name, eq, values, bound, larger_is_bad=True):
        worst = float(np.max(values)) if larger_is_bad else float(np.min(values))
        bad = values > bound if larger_is_bad else values < bound
        if np.any(bad):
            k = int(np.argmax(bad))
            viol.append({"assumption": name, "equation": eq, "worst": worst, "bound": float(bound),
                         "first_time": float(result.time[k]),
                         "fraction_of_samples": float(np.mean(bad))})
        return worst

    b = d.bounds
    G_L_max = check("G_L(t) <= G_L_bar", "(36)", result.diag["G_L"], b["G_L_bar"])
    F_E_max = check("|F_E_hat| <= F_E_hat_max", "(41)-(42)", np.abs(result.diag["F_E_hat"]),
                    b["F_E_hat_max"])
    A_max = check("A(t) <= A_max", "(47)-(48)", result.diag["A"], b["A_max"])
    check("V(0) <= V0", "(42), (48)", result.diag["V"][:1], b["V0"])
    dv = d.controller["delta_v"]
    margin43 = result.diag["V"] - dv ** 2 * result.diag["qdot_E"] ** 2
    check("V >= delta_v^2 qE'^2", "(43)", margin43, 0.0, larger_is_bad=False)
    check("generated energy <= c^2 (actuator work)", "(12), (33)", W, c2)
    check("generated energy <= c^2 (NSD ports)", "(33)", W_int, c2)
    return {
        "controller_energy": W,
        "controller_energy_internal": W_int,
        "flywheel_ledger_residual": ledger,
        "energy_bound": c2,
        "controller_energy_max": float(np.max(W)),
        "controller_energy_internal_max": float(np.max(W_int)),
        "flywheel_ledger_max_abs": float(np.max(np.abs(ledger))),
        "G_L_max": G_L_max,
        "F_E_hat_abs_max": F_E_max,
        "A_abs_max": A_max,
        "assumption_violations": viol,
    }


def contact_mask(result) -> np.ndarray:
    """Samples in which the slave presses on the wall (F2 != 0).

    Parameters
    ----------
    result : SimulationResult
        A closed-loop run.
    """
    return result.meas["F2"] < 0.0


def summarize(result, audit: dict | None = None) -> dict:
    """``summary.json`` of a run: tracking errors, contact force, energy audit, flywheels, wall time.

    ``position_error_*`` use q_E = Q1 - q2 with the true Q1 = k_p*L_eff*theta [m];
    ``force_error_rms`` is the rms of F1/k_f + F2 (true forces) over the contact samples (null when
    the slave never touches the wall), ``force_error_rms_free`` the same outside contact.

    Parameters
    ----------
    result : SimulationResult
        A closed-loop run.
    audit : dict, optional
        Its :func:`energy_audit` (computed when omitted).
    """
    audit = energy_audit(result) if audit is None else audit
    d = result.design
    Q1, q2, _, _ = _scaled_positions(result)
    e = Q1 - q2
    F1, F2 = result.meas["F1"], result.meas["F2"]
    fe = F1 / d.k_f + F2
    c = contact_mask(result)
    rms = lambda v: float(np.sqrt(np.mean(v ** 2))) if v.size else None  # noqa: E731
    fly = {n: float(np.min(np.abs(result.controller_state[f"xf_{n}"]))) for n in FLYWHEEL_NAMES}
    return {
        "design": getattr(d, "name", "<design>"),
        "duration": float(result.time[-1] + d.sample_time),
        "samples": int(result.time.size),
        "position_error_rms": rms(e),
        "position_error_max": float(np.max(np.abs(e))),
        "position_error_rms_contact": rms(e[c]),
        "force_error_rms": rms(fe[c]),
        "force_error_rms_free": rms(fe[~c]),
        "contact_force_max": float(np.max(np.abs(F2))),
        "contact_seconds": float(np.sum(c) * d.sample_time),
        "operator_force_max": float(np.max(np.abs(F1))),
        "controller_energy_max": audit["controller_energy_max"],
        "controller_energy_internal_max": audit["controller_energy_internal_max"],
        "energy_bound": audit["energy_bound"],
        "flywheel_ledger_max_abs": audit["flywheel_ledger_max_abs"],
        "flywheel_min_speed": fly,
        "flywheel_on_fraction": {n: float(np.mean(result.diag[f"h_{n}"] >= 1.0)) for n in FLYWHEEL_NAMES},
        "P1_on_fraction": float(np.mean(result.diag["P1"])),
        "P2_on_fraction": float(np.mean(result.diag["P2"])),
        "saturated_fraction": float(np.mean(result.cmd["saturated"])),
        "G_L_max": audit["G_L_max"],
        "F_E_hat_abs_max": audit["F_E_hat_abs_max"],
        "A_abs_max": audit["A_abs_max"],
        "assumption_violations": audit["assumption_violations"],
        "wall_seconds": float(result.wall_seconds),
    }

