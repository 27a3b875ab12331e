"""Robustness: many closed-loop runs with different believed parameters, in parallel with CasADi
``map``; only per-run metrics are accumulated (no time series), so hundreds of runs fit in memory.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from ..controller import (MEAS_NAMES, STATE_NAMES, controller_initial_state, state_names,
                          controller_parameters, flywheel_energy_bound)
from .plant import plant_initial_state, plant_measure, plant_state_names
from .simulation import _JIT_OPTIONS, _SIM_CACHE, CHUNK, ScenarioError, _plant_key, closed_loop_step

__all__ = ["METRIC_NAMES", "metrics_step", "believed_samples", "batch_metrics", "robustness_study"]


#: Per-run metrics accumulated inside the loop by :func:`robustness_study` (no time series kept).
METRIC_NAMES = ("sum_qE2", "max_abs_qE", "sum_force_error2_contact", "contact_samples",
                "work", "work_max", "min_xf_L1", "min_xf_L2", "min_xf_E1", "min_xf_E2",
                "saturated_samples")


def metrics_step(design) -> ca.Function:
    """``metrics_step(Xm, t, par) -> Xm_next``: one sample that only updates :data:`METRIC_NAMES`.

    Xm = [X of :func:`closed_loop_step`; metrics].  The generated energy uses the true actuators
    and the exact work of the held forces, as :func:`telemicro_design.energy.energy_audit`.

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design.
    """
    step = closed_loop_step(design, parameter_input=True)
    nX = step.size1_in(0)
    Xm = ca.SX.sym("Xm", nX + len(METRIC_NAMES))
    t = ca.SX.sym("t")
    par = ca.SX.sym("par", step.size1_in(2))
    X, M = Xm[:nX], {n: Xm[nX + i] for i, n in enumerate(METRIC_NAMES)}
    nx = len(plant_state_names(design.structure))
    X_next, Y = step(X, t, par)
    m, sl = design.master, design.slave
    scale = design.k_p * m["L_eff"]
    i_cmd = nx + len(MEAS_NAMES)
    v1, v2, sat = Y[i_cmd + 2], Y[i_cmd + 3], Y[i_cmd + 4]
    qE = scale * X[0] - X[2]
    F1, F2 = X[nX - 2], X[nX - 1]
    contact = ca.if_else(F2 < 0, 1.0, 0.0)
    T1 = m["k"] * m["J"] * v1 / m["L_eff"]
    T2 = sl["K_prime"] * v2 + (sl["K_quad"] * v2 * v2 if "K_quad" in sl else 0.0)  # the true actuator
    work = M["work"] + T1 * scale * (X_next[0] - X[0]) / design.k_f + T2 * (X_next[2] - X[2])
    nc0 = nx + STATE_NAMES.index("xf_L1")
    new = {
        "sum_qE2": M["sum_qE2"] + qE ** 2,
        "max_abs_qE": ca.fmax(M["max_abs_qE"], ca.fabs(qE)),
        "sum_force_error2_contact": M["sum_force_error2_contact"] + contact * (F1 / design.k_f + F2) ** 2,
        "contact_samples": M["contact_samples"] + contact,
        "work": work,
        "work_max": ca.fmax(M["work_max"], work),
        **{f"min_xf_{n}": ca.fmin(M[f"min_xf_{n}"], ca.fabs(X_next[nc0 + j]))
           for j, n in enumerate(("L1", "L2", "E1", "E2"))},
        "saturated_samples": M["saturated_samples"] + sat,
    }
    return ca.Function("metrics_step", [Xm, t, par],
                       [ca.vertcat(X_next, *[new[n] for n in METRIC_NAMES])], ["Xm", "t", "par"], ["Xm_next"])




def believed_samples(design, n: int, spread: float = 0.3, seed: int = 0,
                     names: tuple = ("M1", "B1", "M2", "B2", "K2", "K_prime", "sigma0", "sigma1",
                                     "sigma2", "Fc", "Fs", "v_st", "L_eff")) -> list:
    """``n`` believed-parameter dicts drawn log-normally around the identified values.

    Each believed value is identified * exp(spread * N(0, 1)) (``spread`` = 0.3: about +-30 %),
    independently per parameter; Fs is kept >= Fc.

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design.
    n : int
        Number of draws.
    spread : float, optional
        Standard deviation of the log-normal factor (0.3: about +-30 %).
    seed : int, optional
        Seed of the draws.
    names : tuple of str, optional
        Which believed values to draw.
    """
    rng = np.random.default_rng(seed)
    truth = design.identified()
    out = []
    for _ in range(int(n)):
        b = {k: truth[k] * float(np.exp(spread * rng.standard_normal())) for k in names}
        b["Fs"] = max(b.get("Fs", truth["Fs"]), b.get("Fc", truth["Fc"]))
        out.append(b)
    return out


def batch_metrics(designs: list, duration: float | None = None, jit: bool = True,
                  threads: int = 2) -> list:
    """Simulate several controller designs on one plant, all runs in one CasADi ``map``.

    The designs must share the plant (identified ``master``/``slave``), the scaling, the sample
    time and the scenario; they may differ in everything the controller holds (gains, flywheels,
    bounds, believed parameters, options).  Only per-run metrics are accumulated (no time
    series), so hundreds of runs fit in memory.

    Parameters
    ----------
    designs : list of Design
    duration : float, optional
        Seconds per run [s] (default: the scenario's).
    jit : bool
        Compile the loop to C (recommended).
    threads : int
        Parallel evaluation of the map (``"thread"`` mode with this many threads).

    Returns
    -------
    list of dict
        Per run: ``position_error_rms``, ``position_error_max``, ``force_error_rms`` (contact),
        ``contact_seconds``, ``controller_energy_max``, ``energy_bound``, ``flywheel_min_speed``,
        ``saturated_fraction``, ``finite`` (False when the run diverged).
    """
    if not designs:
        raise ScenarioError("batch_metrics: give at least one design")
    design = designs[0]
    keys = {_plant_key(d, "metrics", jit) for d in designs}
    if len(keys) != 1:
        raise ScenarioError("batch_metrics: the designs differ in the plant, scaling, sample time "
                            "or [scenario]; run those separately (only controller settings may differ)")
    sc = design.scenario
    Ts = float(design.sample_time)
    T = float(sc["duration"] if duration is None else duration)
    N = int(round(T / Ts))
    n_chunks = -(-N // CHUNK)
    runs = len(designs)
    key1, key = _plant_key(design, "metrics", jit), _plant_key(design, "metrics", jit, runs)
    if key1 not in _SIM_CACHE:
        ms = metrics_step(design)
        acc = ms.mapaccum("metrics", CHUNK)
        Xm0 = ca.MX.sym("Xm0", ms.size1_in(0))
        t = ca.MX.sym("t", 1, CHUNK)
        par = ca.MX.sym("par", ms.size1_in(2))
        Xall = acc(Xm0, t, ca.repmat(par, 1, CHUNK))
        _SIM_CACHE[key1] = ca.Function("metrics_chunk", [Xm0, t, par], [Xall[:, CHUNK - 1]],
                                       _JIT_OPTIONS if jit else {})
    if key not in _SIM_CACHE:
        _SIM_CACHE[key] = _SIM_CACHE[key1].map(runs, "thread", int(threads))
    F = _SIM_CACHE[key]
    pars = np.column_stack([controller_parameters(d) for d in designs])
    x0 = plant_initial_state(design)
    meas0 = np.asarray(plant_measure(design)(x0, 0.0)).ravel()
    nX = len(plant_state_names(design.structure)) + len(state_names(design.structure)) + 4
    Xm = np.zeros((nX + len(METRIC_NAMES), runs))
    for j, d in enumerate(designs):
        M0 = {n: 0.0 for n in METRIC_NAMES}
        M0.update({f"min_xf_{n}": abs(d.flywheels[n]["x0"]) for n in ("L1", "L2", "E1", "E2")})
        Xm[:, j] = np.concatenate([x0, controller_initial_state(d, x0[0], x0[2]), meas0,
                                   [M0[n] for n in METRIC_NAMES]])
    tk = np.arange(n_chunks * CHUNK) * Ts
    for c in range(n_chunks):
        Xm = np.asarray(F(Xm, tk[c * CHUNK:(c + 1) * CHUNK].reshape(1, -1), pars))
    out = []
    Ntot = n_chunks * CHUNK
    for j, d in enumerate(designs):
        M = {n: float(Xm[nX + i, j]) for i, n in enumerate(METRIC_NAMES)}
        nc = M["contact_samples"]
        out.append({
            "position_error_rms": float(np.sqrt(M["sum_qE2"] / Ntot)),
            "position_error_max": M["max_abs_qE"],
            "force_error_rms": float(np.sqrt(M["sum_force_error2_contact"] / nc)) if nc > 0 else None,
            "contact_seconds": nc * Ts,
            "controller_energy_max": M["work_max"],
            "energy_bound": flywheel_energy_bound(d),
            "flywheel_min_speed": {n: M[f"min_xf_{n}"] for n in ("L1", "L2", "E1", "E2")},
            "saturated_fraction": M["saturated_samples"] / Ntot,
            "finite": bool(np.all(np.isfinite(Xm[:, j]))),
        })
    return out


def robustness_study(design, believed: list, duration: float | None = None, jit: bool = True,
                     threads: int = 2) -> list:
    """:func:`batch_metrics` of ``design`` with each believed-parameter dict of ``believed``.

    The runs share the plant (the design's identified parameters, the truth) and the scenario;
    only the controller's believed values (``[uncertainty]``) change, e.g. drawn by
    :func:`believed_samples`.

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design.
    believed : list of dict
        Believed-parameter sets, e.g. from :func:`believed_samples`.
    duration : float, optional
        Seconds per run [s] (default: the scenario's).
    jit : bool, optional
        Compile the loop to C.
    threads : int, optional
        Parallel evaluation threads.
    """
    return batch_metrics([design.replace(believed=b) for b in believed], duration, jit, threads)
