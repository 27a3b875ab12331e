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

from telemicro_contract.parameters import SlaveStructure
from telemicro_id.models import lugre_force, lugre_g, lugre_z_dot

__all__ = ["Extraction", "max_energy_extraction", "cross_check", "lugre_values", "lugre_elements", "least_dissipation",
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


def lugre_elements(p: Mapping[str, float]) -> list:
    """Per bristle element, its LuGre entries ``sigma0 sigma1 sigma2 Fc Fs v_st`` as floats.

    Element 1 is the paper's names (with sigma2), element i >= 2 ``sigma0_i, sigma1_i, Fc_i, Fs_i``
    (the contract's :class:`~telemicro_contract.parameters.SlaveStructure` names) with no viscous
    term of its own: the generalized Maxwell-slip slave of docs/model_family.md.

    Parameters
    ----------
    p : mapping
        At least the LuGre parameters (SI units), and every further element's.
    """
    first = lugre_values(p)
    n = 1
    while f"sigma0_{n + 1}" in p:
        n += 1
    out = [first]
    for names in SlaveStructure(n).element_names[1:]:
        missing = [k for k in names if k not in p]
        if missing:
            raise ValueError(f"LuGre element parameters {missing} missing: give {list(names)}")
        out.append({"sigma0": float(p[names[0]]), "sigma1": float(p[names[1]]), "sigma2": 0.0,
                    "Fc": float(p[names[2]]), "Fs": float(p[names[3]]), "v_st": first["v_st"]})
    return out


def _functions(els: list):
    """zdot (vector), F_H (sum over the elements), the implicit-Euler step (vector) and the total level g."""
    n = len(els)
    v, dq = ca.SX.sym("v"), ca.SX.sym("dq")
    z, zn = ca.SX.sym("z", n), ca.SX.sym("zn", n)
    zdot = ca.vertcat(*[lugre_z_dot(v, z[i], e) for i, e in enumerate(els)])
    force = sum(lugre_force(v, z[i], e) for i, e in enumerate(els))
    # implicit Euler in position: each element's residual is linear in its z_{k+1}, one Newton step is exact
    res = zn - z - dq * ca.substitute(zdot, z, zn) / v
    jac = ca.diag(ca.jacobian(res, zn))
    z_next = z - ca.substitute(res, zn, z) / ca.substitute(jac, zn, z)
    return (ca.Function("zdot", [v, z], [zdot]),
            ca.Function("force", [v, z], [force]),
            ca.Function("z_next", [z, v, dq], [z_next]),
            ca.Function("g", [v], [sum(lugre_g(v, e) for e in els)]))


def dissipation_rate(p: Mapping[str, float], v, z):
    """F_H q' - d/dt(sigma0 z^2/2) at velocity ``v`` and bristle state ``z`` (arrays broadcast).

    Non-negative for every state with |sigma0 z| <= Fs when rho >= 0 (the storage argument of
    the module docstring); it takes negative values at high speed when rho < 0.  One element
    (element 1 of ``p``); :func:`least_dissipation` covers N.

    Parameters
    ----------
    p : mapping
        LuGre parameters (SI units).
    v : array_like
        Velocity q2' [m/s].
    z : array_like
        Bristle state [m].
    """
    return _element_rate(lugre_values(p), v, z)


def _element_rate(q: dict, v, z):
    zdot, force, _, _ = _functions([q])
    v, z = np.broadcast_arrays(np.asarray(v, float), np.asarray(z, float))
    vf, zf = v.ravel(), z.ravel()
    Fv = np.asarray(force.map(vf.size)(vf, zf)).ravel() * vf
    Sd = q["sigma0"] * zf * np.asarray(zdot.map(vf.size)(vf, zf)).ravel()
    return (Fv - Sd).reshape(v.shape)


def least_dissipation(p: Mapping[str, float], v, n_z: int = 401) -> np.ndarray:
    """min over the bristle states of F_H q' - d/dt(sum_i sigma0_i z_i^2/2), per velocity in ``v``.

    The rate is a sum over the elements, each depending on its own z_i only, so the minimum over
    |sigma0_i z_i| <= Fs_i (the invariant set) is the sum of the elements' minima, sampled on
    ``n_z`` states each.  Negative at some velocity: some state there releases stored energy
    faster than it dissipates (extraction may be possible); >= 0 at every velocity: the storage
    sum_i sigma0_i z_i^2/2 proves int F_H q' dt >= 0 for every input that stays in the sampled range.

    Parameters
    ----------
    p : mapping
        LuGre parameters of every element (SI units).
    v : array_like
        Velocities [m/s].
    n_z : int, optional
        States sampled per element.
    """
    v = np.asarray(v, float).ravel()
    total = np.zeros_like(v)
    for q in lugre_elements(p):
        z = np.linspace(-1.0, 1.0, n_z) * q["Fs"] / q["sigma0"]
        V, Z = np.meshgrid(v, z, indexing="ij")
        total += _element_rate(q, V, Z).min(axis=1)
    return total


#: Position steps of one release at least (r_hi to r_lo; the loading steps are the grid's).
RELEASE_STEPS = 5


def _release_level(els) -> float:
    """r_b = Fc (1 + sigma2/sigma1) of the elements' totals: above it a fast release extracts."""
    s1 = sum(e["sigma1"] for e in els)
    return sum(e["Fc"] for e in els) * (1.0 + els[0]["sigma2"] / s1) if s1 > 0 else np.inf


def _load_speed(els) -> float:
    """Loading velocity of the pump: v_st/3, or slower so that the level g reaches r_b + 3/4 (Fs - r_b).

    Near the boundary (r_b just below Fs) only a slow loading (g close to Fs) lifts the bristles above
    r_b; g - Fc = (Fs - Fc) exp(-(v/v_st)^2) of the totals gives the speed."""
    Fc, Fs, v_st = sum(e["Fc"] for e in els), sum(e["Fs"] for e in els), els[0]["v_st"]
    r_b = _release_level(els)
    if not (Fc < r_b < Fs):
        return v_st / 3.0
    frac = (r_b + 0.75 * (Fs - r_b) - Fc) / (Fs - Fc)
    return min(v_st / 3.0, v_st * float(np.sqrt(-np.log(frac))))


def _pump_start(els, fns, v_max, horizon, dq, n_max):
    """The pumping cycle of the module docstring, simulated on the position grid.

    Loading steps are ``dq``, release steps resolve the release from r_hi to r_lo in >= 5 steps
    (near the boundary that is a small fraction of a bristle length).  With N elements the
    thresholds are those of the elements' totals (r = sum sigma0_i z_i against sum Fc_i, sum Fs_i,
    sum sigma1_i): N elements of one presliding length are one element.

    Returns
    -------
    (v, z, h)
        Velocity per interval, states (elements x points), position step per interval.
    """
    _, _, z_next, g = fns
    s0 = np.array([e["sigma0"] for e in els])
    Fc, Fs = sum(e["Fc"] for e in els), sum(e["Fs"] for e in els)
    v_load = min(_load_speed(els), 0.1 * v_max)
    r_b = _release_level(els)
    g_load = float(g(v_load))
    r_hi = min(0.5 * (r_b + Fs), r_b + 0.9 * (g_load - r_b)) if g_load > r_b else 0.98 * g_load
    # release down to r_b, but stop short of Fc, which the release only approaches asymptotically
    r_lo = max(r_b, Fc + 0.2 * (r_hi - Fc)) if r_b < r_hi else 0.95 * r_hi
    dq_rel = min(dq, (r_hi - r_lo) / (RELEASE_STEPS * float(s0.sum())))
    v, z, h, t = [], [np.zeros(len(els))], [], 0.0
    load = True
    while len(v) < n_max:
        vk, hk = (v_load, dq) if load else (v_max, dq_rel)
        if t + hk / vk > horizon:
            break
        zk = np.asarray(z_next(z[-1], vk, hk)).ravel()
        v.append(vk)
        z.append(zk)
        h.append(hk)
        t += hk / vk
        r = float(s0 @ zk)
        if load and r >= r_hi:
            load = False
        elif not load and r <= r_lo:
            load = True
    return np.asarray(v), np.asarray(z).T, np.asarray(h)


def _evaluate(fns, v, h):
    """Energy extracted by velocities ``v`` over position steps ``h`` from z = 0, states, forces."""
    _, force, z_next, _ = fns
    z = [np.zeros(int(z_next.size1_in(0)))]
    for vk, hk in zip(v, h):
        z.append(np.asarray(z_next(z[-1], vk, hk)).ravel())
    z = np.asarray(z).T
    F = np.asarray(force.map(len(v))(v, z[:, 1:])).ravel()
    return -float(np.sum(F * h)), z, F


def max_energy_extraction(p: Mapping[str, float], v_max: float, horizon: float,
                          n_max: int = 400, resolution: int = 40, max_iter: int = 200) -> Extraction:
    """Maximise the energy extracted from the LuGre model (6) with 0 < q' <= v_max on [0, T].

    With N bristle elements (``sigma0_2 ...`` in ``p``) F_H is their sum and every element's
    state follows the same velocity input.

    Parameters
    ----------
    p : mapping
        ``sigma0 sigma1 sigma2 Fc Fs v_st`` (and every further element's; e.g. a slave ParameterSet).
    v_max : float
        Velocity bound [m/s].
    horizon : float
        T [s].
    n_max : int
        Largest number of grid intervals.
    resolution : int
        Points per bristle length [-]: initial position step dq = (Fs/sigma0)/resolution (the
        shortest element's).
    max_iter : int
        IPOPT iteration limit.

    Returns
    -------
    Extraction
        ``z`` has one row per element for N > 1 (a vector for N = 1).
    """
    if not (v_max > 0 and horizon > 0):
        raise ValueError(f"need v_max > 0 and horizon > 0, got v_max={v_max}, horizon={horizon}")
    els = lugre_elements(p)
    ne = len(els)
    fns = _functions(els)
    zdot, force, _, _ = fns
    z_s = np.array([e["Fs"] / e["sigma0"] for e in els])
    E_s = float(sum(e["Fs"] * zs for e, zs in zip(els, z_s)))
    dq0 = float(z_s.min()) / resolution
    v0, zst, h0 = _pump_start(els, fns, v_max, horizon, dq0, n_max)
    while len(v0) >= n_max and dq0 < z_s.min() / 5:  # the horizon needs more steps: coarser grid
        dq0 *= 2.0
        v0, zst, h0 = _pump_start(els, fns, v_max, horizon, dq0, n_max)
    N = len(v0)
    rho = els[0]["sigma2"] - sum(e["sigma1"] * (e["Fs"] - e["Fc"]) / e["Fc"] for e in els)
    if N < 2:
        raise ValueError(f"horizon {horizon} s is too short for two steps of {dq0:g} m at "
                         f"v_max = {v_max} m/s: increase horizon or v_max")
    e_start = -float(np.sum(np.asarray(force.map(N)(v0, zst[:, 1:])).ravel() * h0))

    u = ca.SX.sym("u", N)         # v / v_max
    w = ca.SX.sym("w", ne, N)     # z_{k+1} / z_s per element
    d = ca.SX.sym("d")            # common factor of the start's position steps h0
    v = u * v_max
    zn = w * ca.repmat(ca.DM(z_s), 1, N)
    zp = ca.horzcat(ca.DM.zeros(ne, 1), zn[:, :-1])
    dq = d * ca.DM(h0)
    zd = zdot.map(N)(v.T, zn)
    F = force.map(N)(v.T, zn).T
    defect = (zn - zp - ca.repmat((dq / v).T, ne, 1) * zd) / ca.repmat(ca.DM(z_s), 1, N)
    g = ca.vertcat(ca.vec(defect), ca.sum1(dq / v) / horizon)
    energy = -ca.sum1(F * dq) / E_s
    solver = ca.nlpsol("lugre_extraction", "ipopt", {"x": ca.vertcat(u, ca.vec(w), d), "f": -energy, "g": g},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                        "ipopt.max_iter": max_iter, "ipopt.tol": 1e-9})
    u_min = min(1e-3, 0.1 * float(v0.min()) / v_max)
    lbx = np.r_[np.full(N, u_min), np.full(ne * N, -np.inf), 0.05]
    ubx = np.r_[np.ones(N), np.full(ne * N, np.inf), 20.0]
    lbg = np.r_[np.zeros(ne * N), 0.0]
    ubg = np.r_[np.zeros(ne * N), 1.0]
    w0 = (zst[:, 1:] / z_s[:, None]).ravel(order="F")
    sol = solver(x0=np.r_[v0 / v_max, w0, 1.0], lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    status = solver.stats()["return_status"]
    x = np.asarray(sol["x"]).ravel()
    v_opt, dq_opt = np.clip(x[:N], u_min, 1.0) * v_max, float(x[-1]) * h0
    # enforce the time budget exactly (IPOPT meets it to its tolerance), re-simulate the input and
    # keep the better of it and the start: any input is a valid certificate once re-simulated
    dq_opt *= min(1.0, horizon / float(np.sum(dq_opt / v_opt)))
    e_opt, z_opt, F_opt = _evaluate(fns, v_opt, dq_opt)
    if not e_opt >= e_start:
        v_opt, dq_opt = v0, h0
        e_opt, z_opt, F_opt = _evaluate(fns, v_opt, dq_opt)
        status = f"{status} (start kept)"
    e_fine, _, _ = _evaluate(fns, np.repeat(v_opt, 10), np.repeat(dq_opt / 10, 10))
    t = np.r_[0.0, np.cumsum(dq_opt / v_opt)]
    return Extraction(e_opt, e_start, e_fine, t, np.r_[0.0, np.cumsum(dq_opt)], v_opt, z_opt[0] if ne == 1 else z_opt,
                      F_opt, rho, float(horizon), float(v_max), status)


#: Velocities at which :func:`cross_check` looks for negative dissipation, as multiples of v_st.
RATE_GRID = np.logspace(-2.0, 12.0, 113)
#: Amplitudes of the search, as multiples of the smallest velocity with negative dissipation.
AMPLITUDES = tuple(4.0 ** k for k in range(1, 9))


def cross_check(p: Mapping[str, float], v_max: float | None = None,
                horizon: float | None = None, amplitudes: tuple = AMPLITUDES) -> dict:
    """Item 6 for one parameter set: search for extraction, with a verdict that is never a false "none".

    1. The least dissipation rate (:func:`least_dissipation`) on :data:`RATE_GRID` x v_st: the
       smallest velocity v_neg at which some state dissipates less than nothing.
    2. None such velocity: the storage argument holds on every sampled state up to 1e12 v_st; one
       search at ``v_max`` (default 20 v_st) reports the best energy found; verdict ``"none"``.
    3. Otherwise the search (:func:`max_energy_extraction`) at amplitudes ``amplitudes`` x v_neg
       (or only ``v_max`` when given), in this order, until one extracts (verdict ``"extracts"``);
       when none does within this budget the verdict is ``"inconclusive"`` (extraction is not
       excluded: some state loses energy at v_neg), never ``"none"``.

    Parameters
    ----------
    p : mapping
        LuGre parameters (every element's).
    v_max : float, optional
        Velocity bound [m/s]: search only there.  Default: the ladder of step 3.
    horizon : float, optional
        Time bound [s]; default 20 max_i(Fs_i/sigma0_i)/v_st (twenty bristle-loading times at v_st),
        longer by v_st/(3 v_load) when the pump must load slower than v_st/3 (:func:`_load_speed`).
    amplitudes : tuple of float, optional
        The ladder of step 3, multiples of v_neg.

    Returns
    -------
    dict
        ``{"rho", "v_max", "horizon", "energy", "energy_fine", "extracts", "verdict", "v_negative",
        "tried", "status"}``; ``extracts`` is True when the search found net extraction
        (> 1e-9 sum Fs_i^2/sigma0_i); ``tried`` lists ``[v_max, energy]`` per search.
    """
    els = lugre_elements(p)
    v_st = els[0]["v_st"]
    length = max(e["Fs"] / e["sigma0"] for e in els)
    horizon = 20.0 * length / (3.0 * _load_speed(els)) if horizon is None else float(horizon)
    rates = least_dissipation(p, RATE_GRID * v_st)
    neg = np.flatnonzero(rates < 0)
    v_neg = float(RATE_GRID[neg[0]] * v_st) if neg.size else None
    if v_max is not None:
        ladder = [float(v_max)]
    elif v_neg is None:
        ladder = [20.0 * v_st]
    else:
        ladder = [a * v_neg for a in amplitudes]
    tol = 1e-9 * sum(e["Fs"] ** 2 / e["sigma0"] for e in els)
    tried, best = [], None
    for vm in ladder:
        r = max_energy_extraction(p, vm, horizon)
        tried.append([vm, r.energy])
        if best is None or r.energy > best.energy:
            best = r
        if r.energy > tol and r.energy_fine > tol:
            best = r
            break
    extracts = bool(best.energy > tol and best.energy_fine > tol)
    verdict = "extracts" if extracts else ("none" if v_neg is None else "inconclusive")
    return {"rho": best.rho, "v_max": best.v_max, "horizon": horizon, "energy": best.energy,
            "energy_fine": best.energy_fine, "extracts": extracts, "verdict": verdict,
            "v_negative": v_neg, "tried": tried, "status": best.status}
