"""Numerical cross-check of LuGre passivity (10) that does not use the inequality.

The Barabanov-Ortega condition (10), rho = sigma2 - sigma1 (Fs - Fc)/Fc >= 0, says the map
q' -> F_H of the LuGre model (6) is passive: from z(0) = 0 no velocity input extracts energy,
int_0^T F_H q' dt >= 0.  Here the opposite is *searched for*: CasADi + IPOPT maximise the
extracted energy

    E(T, v_max) = max  - int_0^T F_H(q', z) q' dt   s.t.  z' = zdot(q', z), z(0) = 0,
                  0 < q' <= v_max, total time <= T,

with F_H and zdot from :func:`telemicro_id.models.lugre_force` and
:func:`telemicro_id.models.lugre_z_dot` (the single source of truth).

Formulation.  The search is over monotone inputs 0 < q' <= v_max, discretised on a uniform grid
in the *position* q (step dq, a decision variable, N intervals, q' piecewise constant):
implicit Euler z_{k+1} = z_k + dq zdot(v_k, z_{k+1})/v_k, energy sum_k F_H(v_k, z_{k+1}) dq,
time sum_k dq/v_k <= T.  A position grid resolves the fast bristle release (a few Fc/sigma0 of
travel at v_max) and the slow loading (near v_st) with the same number of points, which a time
grid cannot.  Implicit Euler keeps the dissipation of the continuous model, so a discrete
extraction is a real one (it is re-checked on a 10x finer grid, see :attr:`Extraction.energy_fine`).

Why extraction exists exactly when rho < 0.  With the storage S = sigma0 z^2/2 and r = sigma0 z
(|r| <= Fs is invariant), F_H q' - S' = |q'| [r^2/g + |q'| (sigma1 + sigma2 - sigma1 r/g)] for
q' > 0.  The bracket is negative at high speed (g -> Fc) only for r > r_b = Fc (1 + sigma2/sigma1),
and r_b < Fs  <=>  rho < 0.  A pumping cycle -- load the bristles slowly (g ~ Fs) to r > r_b, then
release them at v_max down to r_b -- extracts about (v_max/sigma0) int_{r_b}^{r_hi}
(sigma1 - sigma2 Fc/(r - Fc)) dr per cycle: growing with the amplitude v_max and, cycle after
cycle, with the horizon T.  When rho >= 0 the bracket is >= 0 for every state, so
int F_H q' dt >= S(T) - S(0) >= 0: the optimiser can find nothing, and it does not.

The optimisation is non-convex; it is started from that pumping cycle (built by simulation with
the model functions, thresholds r_b and r_hi = (r_b + Fs)/2) and the result is never worse
than the start.  A found extraction is a certificate of non-passivity; "none found" is
evidence, backed by the storage argument above.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import casadi as ca
import numpy as np

from telemicro_id.models import lugre_force, lugre_g, lugre_z_dot

__all__ = ["Extraction", "max_energy_extraction", "cross_check", "lugre_values",
           "dissipation_rate"]

_LUGRE_KEYS = ("sigma0", "sigma1", "sigma2", "Fc", "Fs", "v_st")


@dataclass(frozen=True)
class Extraction:
    """Result of :func:`max_energy_extraction`.

    Attributes
    ----------
    energy : float
        Largest extracted energy found, -int F_H q' dt [J] (> 0: the map is not passive).
    energy_start : float
        Extracted energy of the pumping cycle the optimiser started from [J].
    energy_fine : float
        ``energy`` re-evaluated with the optimal input on a 10x finer position grid [J].
    t, q : numpy.ndarray
        Time [s] and position [m] on the grid (N + 1 points).
    v : numpy.ndarray
        Optimal velocity on each interval (N values) [m/s].
    z : numpy.ndarray
        Bristle state on the grid (N + 1 values) [m].
    F : numpy.ndarray
        F_H on each interval (N values) [N].
    rho : float
        sigma2 - sigma1 (Fs - Fc)/Fc [N s/m].
    horizon, v_max : float
        The search's time bound [s] and velocity bound [m/s].
    status : str
        IPOPT's return status.
    """

    energy: float
    energy_start: float
    energy_fine: float
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    z: np.ndarray
    F: np.ndarray
    rho: float
    horizon: float
    v_max: float
    status: str


def lugre_values(p: Mapping[str, float]) -> dict:
    """The LuGre entries ``sigma0 sigma1 sigma2 Fc Fs v_st`` of ``p`` as floats.

    Parameters
    ----------
    p : mapping
        At least the LuGre parameters (SI units).
    """
    missing = [k for k in _LUGRE_KEYS if k not in p]
    if missing:
        raise ValueError(f"LuGre parameters {missing} missing: give {list(_LUGRE_KEYS)}")
    return {k: float(p[k]) for k in _LUGRE_KEYS}


def _functions(q: dict):
    v, z, dq = ca.SX.sym("v"), ca.SX.sym("z"), ca.SX.sym("dq")
    zdot = lugre_z_dot(v, z, q)
    zn = ca.SX.sym("zn")
    # implicit Euler in position: the residual is linear in z_{k+1}, one Newton step is exact
    res = zn - z - dq * ca.substitute(zdot, z, zn) / v
    z_next = z - ca.substitute(res, zn, z) / ca.substitute(ca.jacobian(res, zn), zn, z)
    return (ca.Function("zdot", [v, z], [zdot]),
            ca.Function("force", [v, z], [lugre_force(v, z, q)]),
            ca.Function("z_next", [z, v, dq], [z_next]),
            ca.Function("g", [v], [lugre_g(v, q)]))


def dissipation_rate(p: Mapping[str, float], v, z):
    """F_H q' - d/dt(sigma0 z^2/2) at velocity ``v`` and bristle state ``z`` (arrays broadcast).

    Non-negative for every state with |sigma0 z| <= Fs when rho >= 0 (the storage argument of
    the module docstring); it takes negative values at high speed when rho < 0.

    Parameters
    ----------
    p : mapping
        LuGre parameters (SI units).
    v : array_like
        Velocity q2' [m/s].
    z : array_like
        Bristle state [m].
    """
    q = lugre_values(p)
    zdot, force, _, _ = _functions(q)
    v, z = np.broadcast_arrays(np.asarray(v, float), np.asarray(z, float))
    vf, zf = v.ravel(), z.ravel()
    Fv = np.asarray(force.map(vf.size)(vf, zf)).ravel() * vf
    Sd = q["sigma0"] * zf * np.asarray(zdot.map(vf.size)(vf, zf)).ravel()
    return (Fv - Sd).reshape(v.shape)


def _pump_start(q, fns, v_max, horizon, dq, n_max):
    """The pumping cycle of the module docstring, simulated on the position grid."""
    _, _, z_next, g = fns
    v_load = min(q["v_st"] / 3.0, 0.1 * v_max)
    r_b = q["Fc"] * (1.0 + q["sigma2"] / q["sigma1"]) if q["sigma1"] > 0 else np.inf
    g_load = float(g(v_load))
    r_hi = min(0.5 * (r_b + q["Fs"]), 0.98 * g_load)
    # release down to r_b, but stop short of Fc, which the release only approaches asymptotically
    r_lo = min(max(r_b, q["Fc"] + 0.2 * (r_hi - q["Fc"])), 0.95 * r_hi)
    v, z, t = [], [0.0], 0.0
    load = True
    while len(v) < n_max:
        vk = v_load if load else v_max
        if t + dq / vk > horizon:
            break
        zk = float(z_next(z[-1], vk, dq))
        v.append(vk)
        z.append(zk)
        t += dq / vk
        r = q["sigma0"] * zk
        if load and r >= r_hi:
            load = False
        elif not load and r <= r_lo:
            load = True
    return np.asarray(v), np.asarray(z)


def _evaluate(fns, v, dq, z0=0.0):
    _, force, z_next, _ = fns
    z = [z0]
    for vk in v:
        z.append(float(z_next(z[-1], vk, dq)))
    z = np.asarray(z)
    F = np.asarray(force.map(len(v))(v, z[1:])).ravel()
    return -float(np.sum(F) * dq), z, F


def max_energy_extraction(p: Mapping[str, float], v_max: float, horizon: float,
                          n_max: int = 400, resolution: int = 40, max_iter: int = 200) -> Extraction:
    """Maximise the energy extracted from the LuGre model (6) with 0 < q' <= v_max on [0, T].

    Parameters
    ----------
    p : mapping
        ``sigma0 sigma1 sigma2 Fc Fs v_st`` (e.g. a slave ParameterSet).
    v_max : float
        Velocity bound [m/s].
    horizon : float
        T [s].
    n_max : int
        Largest number of grid intervals.
    resolution : int
        Points per bristle length [-]: initial position step dq = (Fs/sigma0)/resolution.
    max_iter : int
        IPOPT iteration limit.

    Returns
    -------
    Extraction
    """
    if not (v_max > 0 and horizon > 0):
        raise ValueError(f"need v_max > 0 and horizon > 0, got v_max={v_max}, horizon={horizon}")
    q = lugre_values(p)
    fns = _functions(q)
    zdot, force, _, _ = fns
    z_s = q["Fs"] / q["sigma0"]
    E_s = q["Fs"] * z_s
    dq0 = z_s / resolution
    v0, zst = _pump_start(q, fns, v_max, horizon, dq0, n_max)
    while len(v0) >= n_max and dq0 < z_s / 5:  # the horizon needs more steps: coarser grid
        dq0 *= 2.0
        v0, zst = _pump_start(q, fns, v_max, horizon, dq0, n_max)
    N = len(v0)
    rho = q["sigma2"] - q["sigma1"] * (q["Fs"] - q["Fc"]) / q["Fc"]
    if N < 2:
        raise ValueError(f"horizon {horizon} s is too short for two steps of {dq0:g} m at "
                         f"v_max = {v_max} m/s: increase horizon or v_max")
    e_start = -float(np.sum(np.asarray(force.map(N)(v0, zst[1:])).ravel()) * dq0)

    u = ca.SX.sym("u", N)     # v / v_max
    w = ca.SX.sym("w", N)     # z_{k+1} / z_s
    d = ca.SX.sym("d")        # dq / dq0
    v = u * v_max
    zn = w * z_s
    zp = ca.vertcat(0.0, zn[:-1])
    dq = d * dq0
    zd = zdot.map(N)(v.T, zn.T).T
    F = force.map(N)(v.T, zn.T).T
    g = ca.vertcat((zn - zp - dq * zd / v) / z_s, ca.sum1(dq / v) / horizon)
    energy = -ca.sum1(F) * dq / E_s
    solver = ca.nlpsol("lugre_extraction", "ipopt", {"x": ca.vertcat(u, w, d), "f": -energy, "g": g},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                        "ipopt.max_iter": max_iter, "ipopt.tol": 1e-9})
    u_min = min(1e-3, 0.1 * float(v0.min()) / v_max)
    lbx = np.r_[np.full(N, u_min), np.full(N, -np.inf), 0.05]
    ubx = np.r_[np.ones(N), np.full(N, np.inf), 20.0]
    lbg = np.r_[np.zeros(N), 0.0]
    ubg = np.r_[np.zeros(N), 1.0]
    sol = solver(x0=np.r_[v0 / v_max, zst[1:] / z_s, 1.0], lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    status = solver.stats()["return_status"]
    x = np.asarray(sol["x"]).ravel()
    v_opt, dq_opt = np.clip(x[:N], u_min, 1.0) * v_max, float(x[-1]) * dq0
    # enforce the time budget exactly (IPOPT meets it to its tolerance), re-simulate the input and
    # keep the better of it and the start: any input is a valid certificate once re-simulated
    dq_opt *= min(1.0, horizon / float(np.sum(dq_opt / v_opt)))
    e_opt, z_opt, F_opt = _evaluate(fns, v_opt, dq_opt)
    if not e_opt >= e_start:
        v_opt, dq_opt = v0, dq0
        e_opt, z_opt, F_opt = _evaluate(fns, v_opt, dq_opt)
        status = f"{status} (start kept)"
    e_fine, _, _ = _evaluate(fns, np.repeat(v_opt, 10), dq_opt / 10)
    t = np.r_[0.0, np.cumsum(dq_opt / v_opt)]
    return Extraction(e_opt, e_start, e_fine, t, dq_opt * np.arange(N + 1), v_opt, z_opt, F_opt,
                      rho, float(horizon), float(v_max), status)


def cross_check(p: Mapping[str, float], v_max: float | None = None,
                horizon: float | None = None) -> dict:
    """Item 6 for one parameter set, with natural defaults; the JSON entry of the report.

    Parameters
    ----------
    p : mapping
        LuGre parameters.
    v_max : float, optional
        Velocity bound [m/s]; default 20 v_st (well into the Coulomb regime g -> Fc).
    horizon : float, optional
        Time bound [s]; default 20 Fs/(sigma0 v_st) (twenty bristle-loading times at v_st).

    Returns
    -------
    dict
        ``{"rho", "v_max", "horizon", "energy", "energy_fine", "extracts", "status"}``;
        ``extracts`` is True when the search found net extraction (> 1e-9 Fs^2/sigma0).
    """
    q = lugre_values(p)
    v_max = 20.0 * q["v_st"] if v_max is None else float(v_max)
    horizon = 20.0 * q["Fs"] / (q["sigma0"] * q["v_st"]) if horizon is None else float(horizon)
    r = max_energy_extraction(q, v_max, horizon)
    tol = 1e-9 * q["Fs"] ** 2 / q["sigma0"]
    return {"rho": r.rho, "v_max": v_max, "horizon": horizon, "energy": r.energy,
            "energy_fine": r.energy_fine, "extracts": bool(r.energy > tol and r.energy_fine > tol),
            "status": r.status}
