"""Fit and choose a member of the slave model family (docs/model_family.md).

The family (:class:`telemicro_contract.parameters.SlaveStructure`): N parallel LuGre bristle
elements (generalized Maxwell-slip), an optional quadratic actuator term K_quad v^2 and m creep
(Maxwell) elements.  A member is fitted on the lead's machinery, in three steps:

1. **the paper's slave first**: :func:`telemicro_id.estimation.fit` (its structure decisions --
   what the records hold, the Stribeck and M2 F-tests -- carry over to every member);
2. **a data-based start along the measured path** (:func:`family_start`): with the Stribeck curve
   of step 1, each bristle element's memory w_i = sigma0_i z_i/Fs_i along the smoothed measured
   path depends on its presliding length L_i = Fs_i/sigma0_i only (the recursion of
   :mod:`telemicro_id.equation_error`), and a creep element's state is the measured position
   low-passed with tau_j.  Eq. (5) is then linear in K', K_quad, B2 + sigma2, (M2), Fs_i,
   sigma1_i/alpha_i and k_cr_j: a non-negative least squares over a dictionary of lengths and
   time constants, the N lengths and m time constants chosen greedily (forward selection);
3. **the output-error NLP** (:func:`telemicro_id.shooting.output_error_fit`) from that start
   with the state trajectories along the measured path, the columns of step 1 plus the member's
   new parameters.

:func:`select` chooses the member (``--elements auto`` ...): forward steps (one more element, the
asymmetric term, one more creep element), each candidate fitted on the first part of every record
and scored on the held-back rest (simulated on from its fitted state); a step is taken when it
lowers both the held-back NRMSE (by more than :data:`MIN_GAIN`) and the BIC of the fit window.
The table it chose from is printed.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy.optimize import nnls

from telemicro_contract.parameters import MAX_CREEP, MAX_ELEMENTS, ParameterError, SlaveStructure

from .equation_error import _bristle_memory, _signals, _stribeck_ratio
from .experiments import Experiment
from .layout import make_layout
from .parameters import ParameterSet
from .shooting import FitResult, output_error_fit
from .simulate import nrmse, simulate_experiment
from .structure import effective_samples

__all__ = ["MIN_GAIN", "HELD_BACK", "Candidate", "parse_choice", "family_start", "fit_member", "select",
           "information_criteria", "table"]

#: A step of the selection must lower the held-back NRMSE by this fraction (and lower the BIC).
MIN_GAIN = 0.02
#: Fraction of each record held back from the selection fits (its end).
HELD_BACK = 0.25
#: Presliding lengths of the dictionary, as fractions of the record's stroke (4 per decade).
LENGTH_FRACTIONS = np.logspace(-3.0, 0.0, 13)
#: Start time constants of creep elements 1, 2, 3 ... [s] (the issue's 0.1 ... 10 s range).
CREEP_TAUS = (2.0, 0.5, 10.0, 0.2)
#: Bounds of a creep time constant [s].
CREEP_TAU_BOUNDS = (0.05, 50.0)
#: Presliding length of new bristle elements 2, 3, 4 ... relative to element 1's.
LENGTH_STEPS = (0.25, 4.0, 1.0 / 16.0, 16.0)
#: Size of a new element (levels, damping, creep stiffness) relative to element 1 / K2.
#: New parameters move within start / NEW_SPAN ... start * NEW_SPAN.
NEW_SPAN = 1e3
NEW_SHARE = float(__import__("os").environ.get("FAM_SHARE", "0.01"))
#: Largest number of elements ``auto`` tries.
AUTO_MAX_ELEMENTS = 4
#: Largest number of creep elements ``auto`` tries.
AUTO_MAX_CREEP = 3


def parse_choice(what: str, value, limit: int, allowed=()) -> object:
    """``--elements`` / ``--creep`` / ``--asymmetry`` as given: "auto", or its value, checked.

    Parameters
    ----------
    what : str
        The option's name, for the message.
    value : str or int
        As given.
    limit : int
        Largest count (0 for a non-count option).
    allowed : sequence of str, optional
        The words of a non-count option.
    """
    v = str(value).strip()
    if v == "auto":
        return "auto"
    if allowed:
        if v not in allowed:
            raise ParameterError(f"--{what} {value!r}: expected auto or one of {list(allowed)}")
        return v
    if v == "none":
        v = "0"
    try:
        n = int(v)
    except ValueError:
        raise ParameterError(f"--{what} {value!r}: expected auto or an integer") from None
    lo = 1 if what == "elements" else 0
    if not lo <= n <= limit:
        raise ParameterError(f"--{what} {n}: must be {lo} ... {limit}"
                             + (" (1 is the paper's LuGre slave)" if what == "elements" else ""))
    return n


def _check_size(structure: SlaveStructure, experiments: Sequence[Experiment], base: FitResult) -> None:
    """Refuse a member with more parameters than the records can carry (a tenth of the samples)."""
    n = sum(len(e) for e in experiments)
    k = base.layout.nf + 3 * (structure.elements - 1) + (structure.asymmetry != "none") + 2 * structure.creep
    if k > n / 10:
        raise ParameterError(f"{structure.label}: {k} free parameters for {n} samples -- too many for these "
                             f"records (at most one per 10 samples): give fewer --elements / --creep or "
                             "longer records")


@dataclass
class _Dictionary:
    """The regressors of eq. (5) along the measured path of one record."""

    sig: dict
    stroke: float
    W: np.ndarray      # N x nL bristle memories per length
    Wd: np.ndarray
    C: np.ndarray      # N x nT creep deflections q - w_j per tau
    alphas: np.ndarray
    taus: np.ndarray


def _dictionary(exp: Experiment, params: ParameterSet, offset: bool) -> _Dictionary | None:
    s = _signals(exp, offset)
    if s is None:
        return None
    stroke = float(np.ptp(s["q"])) or 1e-12
    alphas = 1.0 / (LENGTH_FRACTIONS * stroke)
    ratio = np.repeat(_stribeck_ratio(s["qd"], params["Fc"] / params["Fs"], params["v_st"])[:, None],
                      len(alphas), axis=1)
    W = _bristle_memory(s["dq"], alphas, ratio)
    Wd = np.gradient(W, s["Ts"], axis=0)
    taus = np.array([t for t in CREEP_TAUS if t <= exp.duration / 2] or [CREEP_TAUS[0]])
    C = np.empty((len(s["q"]), len(taus)))
    for j, tau in enumerate(taus):
        a = 1.0 - math.exp(-s["Ts"] / tau)
        w, q = s["q"][0], s["q"]
        for k in range(len(q)):
            C[k, j] = q[k] - w
            w += a * (q[k] - w)
    return _Dictionary(s, stroke, W, Wd, C, alphas, taus)


def _base_columns(d: _Dictionary, params: ParameterSet, free: set, asym: bool):
    """Columns of eq. (5) that do not depend on the dictionary choice; b: the held terms."""
    s = d.sig
    cols, names = [], []
    if "K_prime" in free:
        cols.append(s["v"]); names.append("K_prime")
    if asym:
        cols += [s["v"] ** 2, -s["v"] ** 2]; names += ["K_quad+", "K_quad-"]
    if "B2" in free or "sigma2" in free:
        cols.append(-s["qd"]); names.append("B2+sigma2")
    if "M2" in free:
        cols.append(-s["qdd"]); names.append("M2")
    if s["offset"]:  # K2 (q - o): the offset enters as a constant of either sign
        cols += [np.ones_like(s["q"]), -np.ones_like(s["q"])]; names += ["off+", "off-"]
    b = -s["F2"] + params["K2"] * s["q"]
    for n, c in (("K_prime", s["v"]), ("M2", -s["qdd"])):
        if n not in free:
            b = b - params[n] * c
    if not ("B2" in free or "sigma2" in free):
        b = b + (params["B2"] + params["sigma2"]) * s["qd"]
    return cols, names, b


def _solve(A: np.ndarray, b: np.ndarray) -> tuple[float, np.ndarray]:
    d = np.maximum(np.linalg.norm(A, axis=0), 1e-300)
    x, r = nnls(A / d, b, maxiter=50 * A.shape[1])
    return float(r), x / d


def family_start(base: FitResult, structure: SlaveStructure, experiments: Sequence[Experiment],
                 offsets: Sequence[bool]):
    """A start for ``structure`` from the equation error of eq. (5) along the measured path.

    The dictionary holds :data:`LENGTH_FRACTIONS` x the stroke as presliding lengths and
    :data:`CREEP_TAUS` as creep time constants; the ``N`` lengths and ``m`` time constants are
    chosen by forward selection (each step the one that lowers the non-negative least-squares
    residual most), with the Stribeck curve and the held parameters of ``base``.

    Parameters
    ----------
    base : FitResult
        The paper's slave fitted to the same records.
    structure : SlaveStructure
        The member wanted.
    experiments : sequence of Experiment
        Its records (the first is used for the dictionary's stroke).
    offsets : sequence of bool
        Output offset per record.

    Returns
    -------
    (ParameterSet, list of numpy.ndarray or None)
        The start, and the state trajectories along the measured path (None when a record is too
        short for the smoothing).
    """
    p = base.params
    free = set(base.layout.free)
    asym = structure.asymmetry == "quadratic"
    dicts = [_dictionary(e, p, o) for e, o in zip(experiments, offsets)]
    if any(d is None for d in dicts):
        return _plain_extension(p, structure), None
    parts = [_base_columns(d, p, free, asym) for d in dicts]
    names = parts[0][1]
    n_rec = len(dicts)
    b = np.concatenate([pt[2] for pt in parts])
    norm = [1.0 / max(np.linalg.norm(pt[2]), 1e-300) * math.sqrt(len(pt[2])) for pt in parts]
    b = np.concatenate([pt[2] * w for pt, w in zip(parts, norm)])

    def stack(rows_of):
        return np.concatenate([rows_of(i) * norm[i] for i in range(n_rec)])

    fixed, fixed_names = [], []
    for j, n in enumerate(names):  # per-record offsets get their own columns
        if n.startswith("off"):
            for e in range(n_rec):
                fixed.append(stack(lambda i, j=j, e=e: parts[i][0][j] * (i == e)))
                fixed_names.append((n, e))
        else:
            fixed.append(stack(lambda i, j=j: parts[i][0][j]))
            fixed_names.append((n, None))
    n_len, n_tau = len(dicts[0].alphas), len(dicts[0].taus)
    Wc = [stack(lambda i, k=k: -dicts[i].W[:, k]) for k in range(n_len)]
    Wdc = [stack(lambda i, k=k: -dicts[i].Wd[:, k] / dicts[i].alphas[k]) for k in range(n_len)]
    Cc = [stack(lambda i, k=k: -dicts[i].C[:, k]) for k in range(n_tau)]
    lengths: list[int] = []
    taus: list[int] = []

    def design(ls, ts):
        cols = list(fixed)
        for k in ls:
            cols += [Wc[k], Wdc[k]]
        cols += [Cc[k] for k in ts]
        return np.column_stack(cols)

    for _ in range(structure.elements):
        best = min((k for k in range(n_len) if k not in lengths),
                   key=lambda k: _solve(design(lengths + [k], taus), b)[0])
        lengths.append(best)
    for _ in range(structure.creep):
        best = min((k for k in range(n_tau) if k not in taus),
                   key=lambda k: _solve(design(lengths, taus + [k]), b)[0])
        taus.append(best)
    lengths.sort(key=lambda k: -dicts[0].alphas[k])  # element 1 the shortest presliding length
    _, x = _solve(design(lengths, taus), b)
    coef = dict(zip(fixed_names, x))
    coef.update({n: c for (n, e), c in zip(fixed_names, x) if e is None})
    n_fixed = len(fixed)
    vals = dict(p)
    if "K_prime" in coef:
        vals["K_prime"] = max(coef["K_prime"], 1e-3 * p["K_prime"])
    if "B2+sigma2" in coef:
        r0 = p["B2"] + p["sigma2"]
        c = max(coef["B2+sigma2"], 1e-2 * r0)
        vals["B2"], vals["sigma2"] = p["B2"] * c / r0, p["sigma2"] * c / r0
    if "M2" in coef:
        vals["M2"] = max(coef["M2"], 1e-2 * p["M2"])
    if asym:
        kq = coef["K_quad+"] - coef["K_quad-"]
        vals["K_quad"] = kq if abs(kq) > 0 else 1e-3 * p["K_prime"] / max(np.max(np.abs(dicts[0].sig["v"])), 1e-12)
    rho = p["Fc"] / p["Fs"]
    Fs_total = p["Fs"]
    for i, (k, names_i) in enumerate(zip(lengths, structure.element_names)):
        a = dicts[0].alphas[k]
        Fs_i = x[n_fixed + 2 * i]
        s1a = x[n_fixed + 2 * i + 1]
        Fs_i = Fs_i if Fs_i > 0 else 1e-2 * Fs_total
        s0n, s1n, fcn, fsn = names_i
        vals[fsn], vals[fcn], vals[s0n] = Fs_i, rho * Fs_i, a * Fs_i
        vals[s1n] = s1a * a if s1a > 0 else 1e-2 * p["sigma1"]
    for j, (k, (kn, tn)) in enumerate(zip(taus, structure.creep_names)):
        kc = x[n_fixed + 2 * len(lengths) + j]
        vals[kn] = kc if kc > 0 else 1e-3 * p["K2"]
        vals[tn] = float(dicts[0].taus[k])
    start = ParameterSet("slave", {n: vals[n] for n in structure.spec}, "family start")
    K2 = start["K2"]
    offs = [(coef.get(("off+", e), 0.0) - coef.get(("off-", e), 0.0)) / K2 if K2 > 0 else 0.0
            for e in range(n_rec)]
    states = []
    for d, o in zip(dicts, offs):
        s = d.sig
        rows = [s["q"] - o, s["qd"]]
        for k, names_i in zip(lengths, structure.element_names):
            rows.append(d.W[:, k] * start[names_i[3]] / start[names_i[0]])
        for k in taus:
            rows.append(s["q"] - d.C[:, k] - o)
        states.append(np.vstack(rows))
    return start, states


def nested_start(p: ParameterSet, structure: SlaveStructure, share: float = NEW_SHARE) -> ParameterSet:
    """A start for ``structure`` next to the fit ``p`` of a smaller member: ``p`` kept, each new
    bristle element with ``share`` of element 1's levels and damping at a presliding length
    :data:`LENGTH_STEPS` times element 1's (shorter and longer in turn), K_quad = 0+ and creep
    elements of ``share`` K2 at :data:`CREEP_TAUS`.

    The start simulates close to ``p`` (measured on piezo-dbo: N = 2 from the paper's fit, 2.05 %
    vs 2.02 % on the unseen 20-40 s), so the NLP starts at the smaller model's misfit with a
    gradient along every new parameter; an equal split over spread lengths started at 6.6 % and
    diverged.

    Parameters
    ----------
    p : ParameterSet
        The smaller member's fit (its names are kept).
    structure : SlaveStructure
        The member wanted (a superset of ``p``'s structure).
    share : float, optional
        Size of a new element relative to element 1.
    """
    vals = dict(p)
    L1 = p["Fs"] / p["sigma0"]
    for i, (s0, s1, fc, fs) in enumerate(structure.element_names):
        if s0 in vals:
            continue
        f = LENGTH_STEPS[(i - 1) % len(LENGTH_STEPS)]
        vals[fs], vals[fc], vals[s1] = share * p["Fs"], share * p["Fc"], 0.0
        vals[s0] = vals[fs] / (f * L1)
    if structure.asymmetry == "quadratic" and "K_quad" not in vals:
        vals["K_quad"] = 1e-4 * p["K_prime"]
    for j, (k, t) in enumerate(structure.creep_names):
        if k not in vals:
            vals[k], vals[t] = share * p["K2"], CREEP_TAUS[j % len(CREEP_TAUS)]
    return ParameterSet("slave", {n: vals[n] for n in structure.spec}, "family start")


def _layout_for(prev: FitResult, start: ParameterSet):
    """The columns of ``prev`` plus the member's new parameters (same held values, same Stribeck).

    A flat Stribeck curve of ``prev`` (Fc = Fs moving together, no Fc/Fs column) stays flat for
    every element: each Fs_i column moves Fc_i along."""
    bl = prev.layout
    fix = {n: bl.reference[n] for n in bl.fixed}
    damping = [e[1] for e in start.structure.element_names[1:]]
    new = [n for n in start.names if n not in bl.reference.names and n not in damping]
    fix.update({n: start[n] for n in damping if n not in bl.free})
    flat = bl.column("Fc/Fs") is None and "Fc" not in bl.fixed and "Fs" in bl.free
    free = list(bl.free) + new
    tie = [c.parameters for c in bl.columns if c.is_sum]
    bounds = {n: (start[n] / NEW_SPAN, start[n] * NEW_SPAN) for n in new if start[n] > 0}
    bounds.update({t: CREEP_TAU_BOUNDS for _, t in start.structure.creep_names})
    return make_layout(start, fix, tie=tie, bounds=bounds, free=free, hold_ratio=flat)


def _initial_states(prev: FitResult, structure: SlaveStructure) -> list:
    """``prev``'s fitted initial states with the new elements at rest (z_i = 0, creep w_j = q2)."""
    old = prev.params.structure
    out = []
    for i in range(len(prev.experiments)):
        x = list(np.asarray(prev.x0(i), float).ravel())
        q, zs, ws = x[0], x[2:2 + old.elements], x[2 + old.elements:2 + old.elements + old.creep]
        zs = zs + [0.0] * (structure.elements - old.elements)
        ws = ws + [q] * (structure.creep - old.creep)
        out.append(np.array(x[:2] + zs + ws))
    return out


def path_states(p: ParameterSet, experiments: Sequence[Experiment], offsets) -> list | None:
    """State trajectories along the smoothed measured path (the lead's initial guess of the NLP,
    :meth:`telemicro_id.equation_error.EECandidate.path_states`), one bristle memory per element
    (eq. (6) along the path with the element's sigma0_i/Fs_i) and creep states low-passed."""
    st = p.structure
    out = []
    for e, o in zip(experiments, offsets):
        sig = _signals(e, False)
        if sig is None:
            return None
        q = sig["q"] - float(o)
        rows = [q, sig["qd"]]
        for s0, _s1, fc, fs in st.element_names:
            ratio = _stribeck_ratio(sig["qd"], p[fc] / p[fs], p["v_st"])[:, None]
            W = _bristle_memory(sig["dq"], np.array([p[s0] / p[fs]]), ratio)[:, 0]
            rows.append(W * p[fs] / p[s0])
        for _k, tau in st.creep_names:
            a = 1.0 - math.exp(-sig["Ts"] / p[tau])
            w = np.empty_like(q)
            w[0] = q[0]
            for k in range(1, len(q)):
                w[k] = w[k - 1] + a * (q[k] - w[k - 1])
            rows.append(w)
        out.append(np.vstack(rows))
    return out


def _grows(prev: SlaveStructure, structure: SlaveStructure) -> bool:
    return (structure.elements >= prev.elements and structure.creep >= prev.creep
            and (prev.asymmetry == "none" or structure.asymmetry == prev.asymmetry))


def fit_member(prev: FitResult, structure: SlaveStructure, experiments: Sequence[Experiment], *,
               offsets: Sequence[bool], max_iter: int = 300, stream=None) -> FitResult:
    """Fit one family member, on from the fit ``prev`` of a smaller member on the same records.

    The start is :func:`nested_start` (``prev`` kept, small new elements), the columns those of
    ``prev`` plus the new parameters (:func:`_layout_for`), the initial guess the simulation of
    the start from ``prev``'s fitted initial state.

    Parameters
    ----------
    prev : FitResult
        A fit of a member contained in ``structure`` (e.g. :func:`telemicro_id.estimation.fit` of
        the paper's slave) on ``experiments``.
    structure : SlaveStructure
        The member.
    experiments : sequence of Experiment
        The records.
    offsets : sequence of bool
        Output offset per record (as ``prev``'s).
    max_iter : int, optional
        IPOPT iterations.
    stream : file, optional
        Progress lines.
    """
    old = prev.params.structure
    if structure == old:
        return prev
    if not _grows(old, structure):
        raise ParameterError(f"{structure.label} does not contain {old.label}: fit it from a smaller member")
    _check_size(structure, experiments, prev)
    start = nested_start(prev.params, structure)
    layout = _layout_for(prev, start)
    paths = path_states(start, experiments, prev.offsets)
    res = output_error_fit(experiments, layout, offset=list(offsets), abs_eps=prev.abs_eps,
                           states=paths, x0s=None if paths else _initial_states(prev, structure),
                           max_iter=max_iter, stream=stream,
                           label=structure.label, hessian=__import__("os").environ.get("FAM_HESS", "exact"))
    res.extra["structure"] = structure
    return _ordered(res)


def _ordered(res: FitResult) -> FitResult:
    """Elements in order of their presliding length Fs_i/sigma0_i (the family's canonical order;
    any permutation is the same model)."""
    p, st = res.params, res.params.structure
    els = sorted(st.element_names, key=lambda e: p[e[3]] / p[e[0]])
    if list(els) == list(st.element_names):
        return res
    vals = dict(p)
    for to, frm in zip(st.element_names, els):
        for a, b in zip(to, frm):
            vals[a] = p[b]
    res.extra["ordered_params"] = ParameterSet("slave", vals, p.source, combinations=p.combinations)
    return res


def information_criteria(res: FitResult) -> dict:
    """AIC and BIC of a fit with the effective number of samples of its residuals.

    ``n_eff log(RSS/n) + 2 k`` and ``... + k log(n_eff)``, k the free columns (with initial states
    and offsets they add the same to every member fitted on the same records).

    Parameters
    ----------
    res : FitResult
        A fit.
    """
    resid = []
    for e, X, o in zip(res.experiments, res.states, res.offsets):
        resid.append(e.measurement - (np.asarray(X)[0] + o))
    n = sum(len(r) for r in resid)
    rss = float(sum(np.sum(r * r) for r in resid))
    n_eff = max(effective_samples(resid), 1.0)
    k = res.layout.nf
    ll = n_eff * math.log(max(rss / n, 1e-300))
    return {"k": k, "n_eff": n_eff, "aic": ll + 2 * k, "bic": ll + k * math.log(n_eff), "rss": rss}


@dataclass
class Candidate:
    """One row of the selection table."""

    structure: SlaveStructure
    result: FitResult
    fit_nrmse: float
    held_nrmse: float
    aic: float
    bic: float
    k: int
    seconds: float
    chosen: bool = False
    note: str = ""
    extra: dict = field(default_factory=dict)


def _split(experiments: Sequence[Experiment], held_back: float):
    fits, held = [], []
    for e in experiments:
        t0, t1 = float(e.time[0]), float(e.time[-1])
        cut = t0 + (1.0 - held_back) * (t1 - t0)
        fits.append(e.segment(t0, cut, f"{e.name}[fit]"))
        held.append((e, cut))
    return fits, held


def _held_nrmse(res: FitResult, held) -> float:
    """NRMSE on the held-back ends, the model simulated on from its fitted initial state."""
    errs = []
    for i, (e, cut) in enumerate(held):
        y = simulate_experiment(res.params, e, x0=res.x0(i), offset=float(res.offsets[i]))
        m = e.time >= cut
        errs.append(nrmse(e.measurement[m], y[m]))
    return float(np.sqrt(np.mean(np.square(errs))))


def _fit_nrmse(res: FitResult) -> float:
    errs = [nrmse(e.measurement, np.asarray(X)[0] + o) for e, X, o in zip(res.experiments, res.states, res.offsets)]
    return float(np.sqrt(np.mean(np.square(errs))))


def _evaluate(base_fit: FitResult, structure, fits, held, offsets, max_iter, stream) -> Candidate:
    t = time.perf_counter()
    try:
        res = fit_member(base_fit, structure, fits, offsets=offsets, max_iter=max_iter, stream=stream)
    except ParameterError as exc:
        return Candidate(structure, None, math.inf, math.inf, math.inf, math.inf, 0, 0.0, note=str(exc))
    ic = information_criteria(res)
    held_n = _held_nrmse(res, held)
    note = "" if res.success else f"not converged ({res.status})"
    return Candidate(structure, res, _fit_nrmse(res), held_n, ic["aic"], ic["bic"], ic["k"],
                     time.perf_counter() - t, note=note)


def select(base_fit_of, experiments: Sequence[Experiment], offsets: Sequence[bool], elements="auto",
           asymmetry="auto", creep="auto", held_back: float = HELD_BACK, max_iter: int = 300,
           stream=None) -> tuple[SlaveStructure, list[Candidate]]:
    """Choose the family member by a held-back window and the BIC (module docstring).

    Parameters
    ----------
    base_fit_of : callable
        ``records -> FitResult`` of the paper's slave (the lead's :func:`telemicro_id.estimation.fit`
        with the user's options).
    experiments : sequence of Experiment
        The records.
    offsets : sequence of bool
        Output offset per record.
    elements : "auto" or int
    asymmetry : "auto" or str
    creep : "auto" or int
        What is chosen ("auto") and what is given.
    held_back : float, optional
        Fraction of each record's end held back.
    max_iter : int, optional
        IPOPT iterations per candidate.
    stream : file, optional
        Progress lines.

    Returns
    -------
    (SlaveStructure, list of Candidate)
        The choice and the table (in the order fitted).
    """
    fits, held = _split(experiments, held_back)
    base = base_fit_of(fits)
    n_fixed = 1 if elements == "auto" else int(elements)
    a_fixed = "none" if asymmetry == "auto" else asymmetry
    c_fixed = 0 if creep == "auto" else int(creep)
    first = SlaveStructure(n_fixed, a_fixed, c_fixed)
    rows = []
    cur = _evaluate(base, first, fits, held, offsets, max_iter, stream)
    rows.append(cur)
    while True:
        s = cur.structure
        steps = []
        if elements == "auto" and s.elements < min(AUTO_MAX_ELEMENTS, MAX_ELEMENTS):
            steps.append(SlaveStructure(s.elements + 1, s.asymmetry, s.creep))
        if asymmetry == "auto" and s.asymmetry == "none":
            steps.append(SlaveStructure(s.elements, "quadratic", s.creep))
        if creep == "auto" and s.creep < min(AUTO_MAX_CREEP, MAX_CREEP):
            steps.append(SlaveStructure(s.elements, s.asymmetry, s.creep + 1))
        if not steps:
            break
        tried = [_evaluate(base, st, fits, held, offsets, max_iter, stream) for st in steps]
        rows += tried
        ok = [c for c in tried if c.held_nrmse < (1.0 - MIN_GAIN) * cur.held_nrmse and c.bic < cur.bic]
        if not ok:
            break
        cur = min(ok, key=lambda c: c.held_nrmse)
    cur.chosen = True
    return cur.structure, rows


def table(rows: Sequence[Candidate]) -> str:
    """The selection table: structure, parameters, fit and held-back NRMSE, AIC, BIC, time."""
    lines = [f"{'model':<24} {'k':>3} {'fit NRMSE':>10} {'held-back':>10} {'AIC':>11} {'BIC':>11} {'time':>7}  note"]
    for c in rows:
        mark = " <- chosen" if c.chosen else ""
        lines.append(f"{c.structure.label:<24} {c.k:>3} {100 * c.fit_nrmse:>9.3f}% {100 * c.held_nrmse:>9.3f}% "
                     f"{c.aic:>11.1f} {c.bic:>11.1f} {c.seconds:>6.1f}s  {c.note}{mark}")
    return "\n".join(lines)
