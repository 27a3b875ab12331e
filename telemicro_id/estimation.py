"""Output-error identification of the master (eqs. (2)-(4)) and the LuGre slave (eqs. (5)-(6)): the staged fit.

:func:`fit` is the one call behind ``telemicro-id fit``: it decides what the records can
determine (:func:`default_layout`), starts from the data (:mod:`telemicro_id.equation_error`)
when that simulates better than the given start, and solves the multiple-shooting NLP
(:mod:`telemicro_id.shooting`) in stages, a decimated first stage and a full-rate one.

The modules behind it, one concept each:

* :mod:`telemicro_id.layout` -- which parameters move, in log scale, and the identifiable
  combinations (``B2 + sigma2``);
* :mod:`telemicro_id.records` -- a logged experiment prepared for the NLP, its noise level;
* :mod:`telemicro_id.shooting` -- the NLP, IPOPT, one solve;
* :mod:`telemicro_id.equation_error` -- the data-based start.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Mapping, Sequence

import numpy as np

from .equation_error import equation_error_start
from .experiments import Experiment
from .structure import STRIBECK_GROUP, held_by_structure
from .layout import DEFAULT_SPAN, SLAVE_FORCE_SCALE, ParameterLayout, make_layout
from .models import master_model, slave_model
from .parameters import ParameterError, ParameterSet
from .records import auto_offset, decimate, decimation_factor, default_abs_eps, inputs, noise_level
from .shooting import NEAR_NOISE_COST, STAGE1_MAX_ITER, STAT_TOL, FitError, FitResult, output_error_fit

__all__ = [
    "FitError",
    "FitResult",
    "ParameterLayout",
    "SLAVE_FORCE_SCALE",
    "DEFAULT_SPAN",
    "STAT_TOL",
    "noise_level",
    "decimate",
    "default_abs_eps",
    "make_layout",
    "default_layout",
    "equation_error_start",
    "output_error_fit",
    "fit",
    "fit_quality",
    "check_priors",
]


#: Stages of a structure test stop after this many iterations (a test compares costs; the
#: chosen structure is refined at full rate afterwards).
TEST_MAX_ITER = 40
#: Ratio Fc/Fs held when the records show no Stribeck effect: the curve flat at Fs, eq. (6).
FLAT_RATIO = 1.0
#: Data-based starts tried in turn by a decimated fit until one ends near the noise.
START_TRIES = 3
#: The label of a start at a fit of another structure (see _decide_structure).
WARM_LABEL = "a fit of another structure"
#: The v_st profile of the curve-free fit's start (:func:`_vst_profile`): v_st held at these factors of
#: the records' peak |q2dot| in turn (the Stribeck drop inside, at and beyond the recorded velocities).
VST_PROFILE = tuple(float(f) for f in np.logspace(-1.0, 1.0, 5))
#: Iterations of one point of the v_st profile (a start is searched, the free fit refines it).
VST_PROFILE_ITER = 30
#: The label of the v_st profile's start.
PROFILE_LABEL = "the v_st profile's best point"


def default_layout(model: str, init: ParameterSet, experiments: Sequence[Experiment],
                   fix: Mapping[str, float] | None = None, bounds=None, free=None,
                   stribeck: str = "auto", notes: list | None = None,
                   priors: Mapping[str, tuple] | None = None) -> ParameterLayout:
    """The parameters a fit of ``experiments`` can move before any data-based decision
    (:func:`telemicro_id.structure.held_by_structure`), with the reasons in ``notes``.

    ``stribeck="flat"`` holds the Stribeck curve flat (Fc = Fs, v_st as given); the default
    leaves Fc/Fs and v_st to the records (:func:`fit`).

    Parameters
    ----------
    model : {"master", "slave"}
    init : ParameterSet
        Start values.
    experiments : sequence of Experiment
        The records.
    fix : mapping, optional
        Parameters held [their units].
    bounds : mapping, optional
        ``name -> (low, high)`` [units of the parameters].
    free : sequence of str, optional
        Parameters to fit (default: all not held).
    stribeck : {"auto", "free", "flat"}
        See :func:`fit`.
    notes : list, optional
        Gets the reasons.
    priors : mapping, optional
        ``name -> (mean, std)`` [units of the parameters].
    """
    notes = notes if notes is not None else []
    fx, tie = held_by_structure(model, init, dict(fix or {}), free, dict(priors or {}), notes)
    hold_ratio = False
    if model == "slave" and stribeck == "flat":
        fx.setdefault("v_st", init["v_st"])
        hold_ratio = "Fc" not in fx
        notes.append("Stribeck curve held flat (--stribeck flat): Fc = Fs, v_st as given")
    ref = init.replace(Fc=init["Fs"]) if hold_ratio else init
    return make_layout(ref, fx, tie, bounds, free, hold_ratio=hold_ratio)


def _sim_cost(params: ParameterSet, experiments: Sequence[Experiment], offsets) -> float:
    """Cost of the NLP on the simulation from rest (single shooting): sum of the records' mean
    squared noise-normalised residuals / 2, the offset (if any) at its least-squares value."""
    model = slave_model(0.0, params.structure) if params.model == "slave" else master_model()
    total = 0.0
    for e, o in zip(experiments, offsets):
        q = model.simulate(params, inputs(e, model.nu).T, Ts=e.sample_time)[:, 0]
        r = e.measurement - q
        if o:
            r = r - np.mean(r)
        c = float(np.mean((r / noise_level(e.measurement)) ** 2)) / 2.0
        total += c if np.isfinite(c) else np.inf
    return total


def check_priors(priors: Mapping[str, tuple] | None, init: ParameterSet, fix: Mapping[str, float],
                 bounds: Mapping[str, tuple] | None) -> dict:
    """Validate ``name -> (mean, std)`` priors against the model, the fixed values and the bounds.

    Refused before any solve: an unknown name, a non-finite or non-positive mean or std (every
    model parameter is positive in log scale), a parameter both fixed and given a prior, a
    mean outside the parameter's ``--bound``, and Fc's mean above Fs's (eq. (6)).

    Parameters
    ----------
    priors : mapping or None
        ``name -> (mean, std)`` [units of the parameters].
    init : ParameterSet
        The model's start values (for the names).
    fix : mapping
        Held parameters [their units].
    bounds : mapping or None
        ``name -> (low, high)`` [units of the parameters].

    Returns
    -------
    dict
        The validated priors.
    """
    out = {}
    spec = init.spec
    for n, v in (priors or {}).items():
        if n not in spec:
            raise ParameterError(f"--prior {n}: unknown {init.model} parameter, expected one of {list(spec)}")
        try:
            mean, std = (float(x) for x in v)
        except (TypeError, ValueError):
            raise ParameterError(f"--prior {n}: expected MEAN:STD, two numbers") from None
        if not (math.isfinite(mean) and mean > 0):
            raise ParameterError(f"--prior {n}={mean}:{std}: the mean must be finite and > 0 [{spec[n].unit}]")
        if not (math.isfinite(std) and std > 0):
            raise ParameterError(f"--prior {n}={mean}:{std}: the std must be finite and > 0 [{spec[n].unit}]")
        if n in fix:
            raise ParameterError(f"--prior {n} and --fix {n} contradict each other: a held parameter "
                                 "takes no prior; drop one of them")
        lo, hi = (bounds or {}).get(n, (None, None))
        if (lo is not None and mean < lo) or (hi is not None and mean > hi):
            raise ParameterError(f"--prior {n}={mean:g}:{std:g} lies outside --bound {n}={lo}:{hi}: "
                                 "widen the bound or correct the prior")
        out[n] = (mean, std)
    if "Fc" in out and "Fs" in out and out["Fc"][0] > out["Fs"][0]:
        raise ParameterError(f"--prior Fc={out['Fc'][0]:g} > --prior Fs={out['Fs'][0]:g} breaks eq. (6) "
                             "(Fc <= Fs)")
    for n, (lo, hi) in (bounds or {}).items():
        if lo is not None and hi is not None and lo > hi:
            raise ParameterError(f"--bound {n}={lo}:{hi}: the lower bound is above the upper one")
        if (lo is not None and not lo > 0 and n in spec and spec[n].bound == "positive") or \
                (hi is not None and not hi > 0):
            raise ParameterError(f"--bound {n}={lo}:{hi}: {n} must be > 0 (eq. (6) and the log-scale fit)")
    return out


def _offsets(experiments, offset, notes) -> list[bool]:
    if offset == "auto":
        offs = [auto_offset(e) for e in experiments]
        for e, o in zip(experiments, offs):
            if o:
                notes.append(f"{e.name}: output offset estimated (the record does not start near zero)")
        return offs
    return [bool(offset)] * len(experiments)


def _hessians(hessian: str, coarse, passive: bool, c_start: float) -> tuple[str, str]:
    """IPOPT's Lagrangian Hessian for the first stages and for the full-rate stage.

    "auto": the exact Hessian on small decimated stages far from the optimum (there the residual
    is large and Gauss-Newton crawls: measured 80+ iterations against 38), Gauss-Newton at full
    rate (near the optimum both converge alike, and the exact one stalled MUMPS for minutes on
    10 kHz records), on passive (constrained) fits, and from a start whose residuals are near the
    noise already (cost below NEAR_NOISE_COST)."""
    if hessian != "auto":
        return hessian, hessian
    coarse_only = all(c.sample_time >= 0.5e-3 for c in coarse) and not passive
    return ("exact" if coarse_only and c_start > NEAR_NOISE_COST else "gauss-newton"), "gauss-newton"


#: Every decimated fit of the current structure search that reached a sane point (finite misfit,
#: defects below the state ranges), converged or not: the fallback when none converged.
_TRIED: list = []


def hessian_of(res: FitResult) -> str:
    """The Hessian a stage ran with (its last stage's), to go on with it."""
    return res.stages[-1].get("hessian", "gauss-newton") if res.stages else "gauss-newton"


def _x0s(res: FitResult) -> list:
    return [res.x0(i) for i in range(len(res.experiments))]


def _residuals(res: FitResult) -> list[np.ndarray]:
    return [e.measurement - X[0] - o for e, X, o in zip(res.experiments, res.states, res.offsets)]


@dataclass(frozen=True)
class _Start:
    """A start of the decimated fit: its parameters and, for a data-based one, the state
    trajectories along the measured path (None: the NLP starts on the simulation)."""

    label: str
    params: ParameterSet
    states: list | None
    flat: bool
    hessian: str | None = None
    residual: float = math.nan   # the equation error of a data-based candidate [N, weighted rms]
    biases: list | None = None   # actuator bias guesses [V] (a start at a fit that estimated them)


def _warm(res: FitResult, label: str, **changes) -> _Start:
    """A start at a converged fit's answer (some values changed) on its state trajectories."""
    p = res.params.replace(**changes) if changes else res.params
    return _Start(label, p, [np.asarray(X) for X in res.states], p["Fc"] >= p["Fs"],
                  "exact" if res.extra["data_cost"] > NEAR_NOISE_COST * len(res.experiments) else "gauss-newton",
                  biases=list(res.biases) or None)


def _starts(layout: ParameterLayout, coarse, offs, start: str) -> list[_Start]:
    """The data-based candidates (best first), then the given start ("auto"); or one of them."""
    from .equation_error import equation_error_candidates

    ref = layout.reference
    given = _Start("the given start", ref, None, layout.model != "slave" or ref["Fc"] >= ref["Fs"])
    if layout.model != "slave" or start == "init":
        return [given]
    ee = []
    for c in equation_error_candidates(layout, coarse, offs):
        states = c.path_states(coarse)
        ee.append(_Start(f"the equation-error estimate Fc/Fs = {c.rho:.2g}, v_st = {c.v_st:.3g} m/s, "
                         f"sigma0/Fs = {c.alpha:.3g} 1/m", c.params, states or None, c.rho >= 1.0,
                         residual=c.residual))
    if not ee:
        return [given]
    if start == "auto" and _sim_cost(ref, coarse, offs) <= min(_sim_cost(c.params, coarse, offs) for c in ee):
        return [given] + ee  # a given start that simulates best (a previous fit, a datasheet) goes first;
    # a far one comes last, with the Gauss-Newton Hessian: from the paper's values with the exact one a
    # light stage's fit stalled MUMPS for minutes inside one iteration
    return ee + [replace(given, hessian="gauss-newton")]


def _vst_profile(start: _Start, layout_of, coarse, common, vmax: float, stages: list):
    """The start of the curve-free fit: a profile of the misfit over v_st (eq. (6)).

    The decimated fit with v_st HELD at each of :data:`VST_PROFILE` x ``vmax`` (the records' peak
    |q2dot|) in turn, Fc/Fs and the rest free, each warm from the one before (from ``start``, the
    data-based candidate with a drop, when the one before went flat: Fc/Fs on 1, where v_st has
    no effect); ``(the best point as a start, (lo, hi) the v_st bracket of its grid neighbours
    [m/s], its note, its fit when usable else None)``, or None when no point reached a feasible answer.  Without it the
    curve-free fit of a loop whose drop lies near its peak velocity slid into the flat valley (v_st
    far above or below the recorded velocities, F = 0 against the held curve) or stalled there,
    measured on convergence-study truths 1, 2, 9; the bracket keeps the free fit out of it."""
    grid = [f * vmax for f in VST_PROFILE]
    prev, pts = None, []
    for v in grid:
        src = prev if prev is not None and not _curve_flat(prev.params) else None
        p = (src.params if src is not None else start.params).replace(v_st=v)
        states = [np.asarray(X) for X in src.states] if src is not None else (
            [np.asarray(X) for X in prev.states] if prev is not None else start.states)
        lay = _held(layout_of(p), "v_st")
        r = output_error_fit(coarse, lay, states=states, max_iter=VST_PROFILE_ITER, label=f"v_st profile, "
                             f"v_st = {v:.3g} m/s held", hessian="gauss-newton", watch=("Fc/Fs",), stall=True,
                             biases=(src or start).biases, **common)
        stages += r.stages
        ok = math.isfinite(r.extra["data_cost"]) and r.extra.get("max_defect", math.inf) <= FALLBACK_DEFECT
        pts.append((r.extra["data_cost"] if ok else math.inf, v, r))
        if ok:
            prev = r
    k = int(np.argmin([c for c, _, _ in pts]))
    if not math.isfinite(pts[k][0]):
        return None
    step = grid[1] / grid[0]
    lo = grid[k - 1] if k > 0 else grid[0] / step
    hi = grid[k + 1] if k + 1 < len(grid) else grid[-1] * step
    best = pts[k][2]
    p = best.params
    note = (f"v_st profile of the curve-free fit's start (v_st held at {', '.join(f'{v:.3g}' for v in grid)} m/s, "
            f"{VST_PROFILE[0]:g}-{VST_PROFILE[-1]:g}x the peak |q2dot|; misfit "
            f"{', '.join(f'{c:.5g}' for c, _, _ in pts)}): best v_st = {pts[k][1]:.3g} m/s, Fc/Fs = "
            f"{p['Fc'] / p['Fs']:.3g}; the curve-free fits keep v_st in {lo:.3g} ... {hi:.3g} m/s (its grid "
            "neighbours: beyond them the curve is flat over the records, a valley the F-test cannot see past)")
    st = _Start(PROFILE_LABEL, p, [np.asarray(X) for X in best.states], False, "gauss-newton",
                biases=list(best.biases) or None)
    return st, (lo, hi), note, (best if _usable(best) else None)


def _flat_over(res: FitResult | None, vmax: float) -> bool:
    """No usable curve-free fit, or one whose Stribeck curve is flat over the records (Fc/Fs on 1,
    or v_st outside the :data:`VST_PROFILE` range of the peak |q2dot| ``vmax``): the flat valley,
    where the F-test against the held curve sees F = 0 whatever the records show."""
    if res is None:
        return True
    p = res.params
    return bool(_curve_flat(p) or not VST_PROFILE[0] * vmax <= p["v_st"] <= VST_PROFILE[-1] * vmax)


def _curve_flat(p: ParameterSet) -> bool:
    """Fc/Fs on 1 (within 1 %): v_st has no effect, eq. (6)."""
    return bool(p["Fc"] >= 0.99 * p["Fs"])


def _profiled(res, start: _Start, layout_of, coarse, common, hessian, max_iter, label, stages, vmax, box, notes):
    """The curve-free fit ``res`` that ended flat (:func:`_flat_over`) redone from the v_st profile's
    best point (:func:`_vst_profile`), v_st kept in its bracket (set in ``box`` for the other
    curve-free fits; the profile runs once per fit).  When that free fit does not converge, the
    profile's best point stands for it (a converged fit with v_st held at a grid point: its misfit
    is an upper bound of the curve-free one's, so its F-test against the held curve is
    conservative).  The better of that and ``res`` is kept (``box`` cleared when it is ``res``)."""
    box["profiled"] = True
    prof = _vst_profile(start, layout_of, coarse, common, vmax, stages)
    if prof is None:
        notes.append("the curve-free fit ended flat over the records; a v_st profile found no feasible point")
        return res
    box["v_st"] = prof[1]
    r = _fit_from([prof[0]], layout_of, coarse, common, hessian, max_iter, label, stages, tries=1)
    got = "did not converge" if r is None else f"misfit {r.extra['data_cost']:.5g}"
    if r is None and prof[3] is not None:
        r = prof[3]
        r.extra["layout_of"] = layout_of
        got += "; the profile's best point (converged, v_st held) stands for it"
    keep = r is not None and (res is None or r.extra["data_cost"] <= res.extra["data_cost"])
    why = ("the curve-free fit " + ("did not converge" if res is None else
           f"ended flat (Fc/Fs = {res.params['Fc'] / res.params['Fs']:.3g}, v_st = {res.params['v_st']:.3g} m/s, "
           f"misfit {res.extra['data_cost']:.5g})"))
    notes.append(f"{why}; {prof[2]}; the curve-free fit from there: {got}; "
                 + ("kept" if keep else "the first one kept, v_st unbounded"))
    if not keep:
        del box["v_st"]
    return r if keep else res


def _held(lay: ParameterLayout, name: str) -> ParameterLayout:
    """``lay`` with the single-parameter column ``name`` held at its reference value (the other
    columns and their bounds as they are: a start on a bound stays a valid start)."""
    keep = [j for j, c in enumerate(lay.columns) if c.name != name]
    return ParameterLayout(lay.model, lay.reference, tuple(lay.columns[j] for j in keep), lay.lower[keep],
                           lay.upper[keep])


def _bounded(lay: ParameterLayout, name: str, box: tuple | None) -> ParameterLayout:
    """``lay`` with column ``name`` kept inside ``box`` = (lo, hi) [its unit] as well (its reference
    moved inside first); unchanged when ``box`` is None or the column is not free."""
    c = lay.column(name)
    if box is None or c is None:
        return lay
    v = c.value(lay.reference)
    if not box[0] <= v <= box[1]:
        lay = lay.rebase(lay.reference.replace(**{name: float(np.clip(v, *box))}))
        v = c.value(lay.reference)
    j = lay.column_names.index(name)
    lower, upper = lay.lower.copy(), lay.upper.copy()
    lower[j] = max(lower[j], math.log(box[0] / v))
    upper[j] = min(upper[j], math.log(box[1] / v))
    return ParameterLayout(lay.model, lay.reference, lay.columns, lower, upper)


def _stribeck_flat(layout: ParameterLayout, params: ParameterSet) -> ParameterLayout:
    """The layout with the Stribeck curve flat: Fc = Fs (the ratio held at 1), v_st held, eq. (6)."""
    p = params.replace(Fc=FLAT_RATIO * params["Fs"])
    fix = {n: p[n] for n in layout.fixed}
    fix["v_st"] = p["v_st"]
    free = [n for n in layout.free if n != "v_st"]
    tie = [c.parameters for c in layout.columns if c.is_sum]
    s = layout.s_of(p)
    bounds = {c.name: (p[c.name] * math.exp(lo), p[c.name] * math.exp(hi))
              for c, lo, hi in zip(layout.columns, layout.lower - s, layout.upper - s)
              if not c.is_sum and not c.is_ratio and c.name != "Fs"}
    return make_layout(p, fix, tie, bounds, free, hold_ratio="Fc" in free)


def _record_velocities(coarse) -> tuple[float, float]:
    """Smallest and largest of the records' peak smoothed |q2dot| [m/s]."""
    from .records import velocity

    v = [float(np.max(np.abs(velocity(e.measurement, e.sample_time)))) for e in coarse]
    return min(v), max(v)


#: Largest defect (scaled states) of a stage that ran out of iterations for its answer to be used
#: as a feasible point (a structure test's cost, the next stage's start).
USABLE_DEFECT = 1e-6


#: A fallback start is "nearly feasible" below this max|defect| (scaled states): such points come first,
#: by misfit, then the others by misfit.  An infeasible point's misfit is not comparable with a feasible
#: one's: measured on the piezo-dbo test record, the lowest-misfit point (7.048, max|defect| 3.5e-3) sent
#: the final stage cycling for 300 iterations, the nearly feasible one (7.1505, 1.3e-6) is the optimum.
#: Among infeasible points only, the misfit still decides (measured on convergence-study truth 10, loop +
#: step: the most feasible point, 2.5e-3, diverged; the lowest misfit converged).
FALLBACK_DEFECT = 1e-4


def _fallback_key(res: FitResult) -> tuple:
    d = res.extra.get("max_defect", math.inf)
    return (0 if d <= FALLBACK_DEFECT else 1, res.extra["data_cost"])


def _usable(res: FitResult) -> bool:
    """Converged, or out of iterations or stopped on a watched bound on a feasible trajectory (defects
    closed): the misfit of a misspecified record can keep creeping down for many iterations after the
    answer is settled."""
    return bool(res.success or (res.status in ("Maximum_Iterations_Exceeded", "Stopped_At_Bound", "Stopped_Stalled")
                                and math.isfinite(res.extra["data_cost"])
                                and res.extra.get("max_defect", math.inf) <= USABLE_DEFECT))


def _near_noise(res: FitResult) -> bool:
    """The fit's misfit is within POOR_COST_RATIO of what the noise predicts (0.5 per record)."""
    return bool(res.success and res.extra["data_cost"] <= 0.5 * POOR_COST_RATIO * len(res.experiments))


def _fit_from(starts: Sequence[_Start], layout_of, coarse, common, hessian, max_iter, label, stages,
              tries: int = START_TRIES, enough=None) -> FitResult | None:
    """The decimated fit from each start in turn until one is ``enough`` (default: ends near the
    noise; at most ``tries``); the best usable one (None when none is).

    A start on the measured path (``states`` given) is solved with the Gauss-Newton Hessian (its
    residual starts at the noise); a start on a simulation with ``hessian`` (exact, on decimated
    records far from the optimum)."""
    best = None
    for st in list(starts)[:tries]:
        h = st.hessian or ("gauss-newton" if st.states is not None else hessian)
        lay = layout_of(st.params)
        # a Stribeck curve that stays flat (Fc/Fs on 1, or v_st on a bound: the drop beyond or below the
        # records' velocities) is the smaller model: stop there (the flat valley, where the rest of the
        # curve has no effect, took 80 iterations per start, measured on a flat-curve loop)
        r = output_error_fit(coarse, lay, states=st.states, max_iter=max_iter,
                             label=f"{label} (from {st.label.split(' Fc/Fs')[0]})", hessian=h,
                             watch=("Fc/Fs", "v_st") if lay.column("Fc/Fs") is not None else (), stall=True,
                             biases=st.biases, **common)
        r.extra["start"] = st.label
        r.extra["layout_of"] = layout_of
        stages += r.stages
        if math.isfinite(r.extra["data_cost"]) and r.extra.get("max_defect", math.inf) <= 1.0:
            _TRIED.append(r)  # an unconverged but sane point: the fallback start (see _decide_structure)
        if _usable(r) and (best is None or r.extra["data_cost"] < best.extra["data_cost"]):
            best = r
        if _near_noise(r) or (enough is not None and enough(r, st)):
            break
    return best


def _test(name: str, null: FitResult | None, alt: FitResult | None, k: int, extra: str = ""):
    """F-test of two decimated fits: (the alternative wins, Decision)."""
    from .structure import F_TEST_LEVEL, Decision, effective_samples, f_test

    if alt is None:
        return False, Decision(name, False, "no fit with it free converged")
    if null is None:
        return True, Decision(name, True, "no fit with it held converged")
    c0, c1 = null.extra["data_cost"], alt.extra["data_cost"]
    n_eff = effective_samples(_residuals(alt))
    F, thr, sig = f_test(c0, c1, k, n_eff)
    detail = (f"F = {F:.3g} against {thr:.3g} at level {F_TEST_LEVEL:g} (misfit {c0:.4g} held, {c1:.4g} free; "
              f"{n_eff:.0f} effective samples){extra}")
    edge = _at_bound(alt, GROUP_COLUMNS.get(name, ()))
    if sig and edge:
        # an estimate on a bound is no interior optimum: the test's distribution does not apply, and a
        # model that needs it there is misspecified, not identified (measured on a measured loop:
        # Fc/Fs ran to 1e-3 and M2 to 583 kg for a 13 % lower misfit, and broke eq. (10) by 9e6 N s/m)
        return False, Decision(name, False, detail + f"; but {', '.join(edge)} ended on its bound: not kept")
    return sig, Decision(name, sig, detail)


#: The columns of each tested group (their estimates must be interior for the group to be kept).
GROUP_COLUMNS = {STRIBECK_GROUP: ("Fc/Fs", "v_st"), "M2": ("M2",)}


def _at_bound(res: FitResult, columns: Sequence[str]) -> list[str]:
    """The ``columns`` of a fit whose answer lies on a bound of its layout (within 1 % in log: the
    statistical stop ends near an active bound, not on it)."""
    lay = res.layout
    out = []
    for j, c in enumerate(lay.columns):
        if c.name in columns and (res.s[j] <= lay.lower[j] + 1e-2 or res.s[j] >= lay.upper[j] - 1e-2):
            v = c.value(res.params)
            out.append(f"{c.name} = {v:.3g}")
    return out


def fit(experiments: Sequence[Experiment], model: str | None = None, init: ParameterSet | None = None,
        fix: Mapping[str, float] | None = None, bounds: Mapping[str, tuple] | None = None,
        free: Sequence[str] | None = None, offset: bool | str = "auto", passive: bool = False,
        stribeck: str = "auto", hessian: str = "auto", stage_Ts: float | None = 1e-3,
        x0_rest: bool = False, max_iter: int = 300, stream=None, start: str = "auto",
        priors: Mapping[str, tuple] | None = None, structure: str = "auto", bias: bool = False,
        single_first: bool = True) -> FitResult:
    """Fit ``model`` to ``experiments`` (one command; the records decide the structure).

    Slave: (1) what no record can see is held (:func:`telemicro_id.structure.held_by_structure`);
    (2) the starts are the equation-error candidates (:mod:`telemicro_id.equation_error`, which
    find the Stribeck curve from the records' own velocities), each with the state trajectory
    along the measured path, then ``init``; (3) columns the records do not excite at the best
    start are held (:func:`telemicro_id.structure.unexcited`); (4) on the records decimated to
    ``stage_Ts``, the Stribeck curve (Fc/Fs, v_st) and the inertia M2 are fitted only when an
    F-test says the records need them (a curve-free fit that ends flat over the records starts
    again from a profile over v_st, :func:`_vst_profile`); (5) the chosen structure is refined at
    full rate.
    Every decision is a note with its numbers.  Fc <= Fs (eq. (6)) is a bound of the NLP,
    v_st is bounded to 1e-3 ... 1e3 x the records' largest velocity.  Several slave records
    (``single_first``): the record that slides the stage farthest is fitted alone first and the
    joint fit starts from its answer as well as from the data (:func:`_joint_from_single`).

    Parameters
    ----------
    experiments : sequence of Experiment
        One model's experiments (fitted jointly).
    model : {"master", "slave"}, optional
        Default: the experiments' model.
    init : ParameterSet, optional
        Start values and the values held (default: the paper's Tables I-III).
    fix, bounds, free
        See :func:`telemicro_id.layout.make_layout` [units of the parameters].
    offset : bool or "auto"
        Estimate an output offset per record; "auto": when a record does not start near zero.
    passive : bool
        Constrain to passive LuGre parameters, eq. (10).
    stribeck : {"auto", "free", "flat"}
        "auto": the F-test decides; "free": always fit Fc/Fs and v_st; "flat": hold Fc = Fs.
    hessian : {"auto", "gauss-newton", "exact"}
        Lagrangian Hessian for IPOPT (see ``_hessians``).
    stage_Ts : float or None
        Sample time [s] of the decimated first stages (None: single stage).
    x0_rest : bool
        Hold the initial states at rest instead of estimating them.
    max_iter : int
        IPOPT iterations per stage.
    stream : file, optional
        Progress output (e.g. ``sys.stderr``).
    start : {"auto", "init", "equation-error"}
        Slave: "auto" the data-based candidates then ``init``; "init" only ``init`` (the NLP
        starts on its simulation); "equation-error" only the data-based candidates.
    priors : mapping, optional
        ``name -> (mean, std)``: datasheet values with their uncertainty [unit of the parameter].
    structure : {"auto", "full"}
        "auto": the F-tests decide what is fitted; "full": every parameter not held by
        structure or excitation is fitted.
    single_first : bool
        Several slave records with ``start="auto"``: fit the most exciting one alone first
        (:func:`most_exciting`) and start the joint fit from it too; the joint answer is kept only
        when it fits all records at least as well as that single-record answer does.
    bias : bool
        Estimate a constant actuator bias [V] per record (the actuator saw the logged voltage plus
        it: an amplifier or DAQ offset, or a constant force K'*b on the slave), like the output
        offset (:func:`telemicro_id.models.biased_model`).  Free also with ``x0_rest``.

    Raises
    ------
    FitError
        When IPOPT does not converge; ``err.result`` holds the best point found.
    ParameterError
        On contradictory options (priors, bounds, fixes) or records of the wrong model.
    """
    from .parameters import paper_parameters
    from .records import make_record
    from .structure import Decision, unexcited

    experiments = list(experiments)
    if not experiments:
        raise ParameterError("fit: no experiment given")
    model = model or experiments[0].model
    bad = [e for e in experiments if e.model != model]
    if bad:
        raise ParameterError(f"{bad[0].path or bad[0].name}: a {bad[0].kind} experiment cannot be fitted by the "
                             f"{model} model; pass only {model} experiments")
    for opt, val, allowed in (("start", start, ("auto", "init", "equation-error")),
                              ("stribeck", stribeck, ("auto", "free", "flat")),
                              ("structure", structure, ("auto", "full")),
                              ("hessian", hessian, ("auto", "gauss-newton", "exact"))):
        if val not in allowed:
            raise ParameterError(f"{opt}={val!r}: expected one of {list(allowed)}")
    init = init or paper_parameters(model)
    if init.model != model:
        raise ParameterError(f"--init holds {init.model} parameters, the experiments need {model}")
    fix = dict(fix or {})
    if model == "slave" and fix.get("Fc", 0.0) > fix.get("Fs", math.inf):
        raise ParameterError(f"--fix Fc={fix['Fc']:g} > --fix Fs={fix['Fs']:g} breaks eq. (6) (Fc <= Fs)")
    priors = check_priors(priors, init, fix, bounds)
    init = init.replace(**{n: m for n, (m, _) in priors.items()}) if priors else init
    if model == "slave" and single_first and len(experiments) > 1 and start == "auto":
        kw = dict(model=model, fix=fix, bounds=bounds, free=free, offset=offset, passive=passive, stribeck=stribeck,
                  hessian=hessian, stage_Ts=stage_Ts, x0_rest=x0_rest, max_iter=max_iter, stream=stream,
                  priors=priors, structure=structure, bias=bias, single_first=False)
        return _joint_from_single(experiments, init, kw)
    notes: list[str] = []
    decisions: list = []
    t_all = time.perf_counter()
    offs = _offsets(experiments, offset, notes)
    abs_eps = min(default_abs_eps(e) for e in experiments) if model == "slave" else 0.0
    factors = [decimation_factor(e, stage_Ts) if stage_Ts else 1 for e in experiments]
    coarse = [decimate(e, f) for e, f in zip(experiments, factors)]
    bounds = dict(bounds or {})
    if model == "slave":
        notes.append(f"|q2dot| smoothed as sqrt(q2dot^2 + eps^2), eps = {abs_eps:.1e} m/s")
        init = _physical_start(init, fix, coarse, bounds, notes)
    common = dict(offset=offs, abs_eps=abs_eps, passive=passive, x0_rest=x0_rest, stream=stream, priors=priors,
                  bias=bool(bias))
    layout = default_layout(model, init, experiments, fix, bounds, free, stribeck, notes, priors)
    stages: list = []
    starts = _starts(layout, coarse, offs, start)
    ee = [st for st in starts if st.states is not None]
    if ee:
        notes.append(f"started from {len(ee)} equation-error estimates along the measured path (best: "
                     f"{ee[0].label.split('estimate ')[1]})" + ("; the given start first (it simulates better "
                     "than they do)" if len(ee) < len(starts) else ""))
    else:
        notes.append("started from the given start, on its simulation" + (" (--start init)" if start == "init" else
                     " (no data-based estimate: the records are too short or no force-scale parameter is held)"
                     if model == "slave" else ""))
    c_start = _sim_cost(starts[0].params, coarse, offs)
    h_first, h_final = _hessians(hessian, coarse, passive, c_start)
    current = layout.rebase(starts[0].params)
    res = None
    data = [st for st in starts if st.states is not None]
    if data:
        # (3) excitation, along the best data-based start
        recs = [make_record("slave", e, data[0].params, o, abs_eps, states=X)
                for e, o, X in zip(coarse, offs, data[0].states)]
        current = current.rebase(data[0].params)
        # the Stribeck group is decided by its test; damping terms may be small without being unseen
        # (their log-scale sensitivity scales with their value)
        protect = ("sigma1", "B2+sigma2", "B2", "sigma2") + (
            ("Fc/Fs", "v_st") if (structure == "auto" and stribeck == "auto") else ())
        seen_at_given = _excited_at(current, starts, coarse, offs, abs_eps, protect)
        try:
            dull = unexcited(current, recs, offs, protect)
        except FloatingPointError as err:  # measured: study truth 9's step alone raised LinAlgError here
            dull = []
            notes.append(f"no column held as not excited: {err} (the best data-based start)")
        for name, sd in dull:
            if name in seen_at_given:  # a bad data-based start can hide what the records do show
                continue
            val = current.column(name).value(current.reference)
            current = current.restrict(current.column(name).moves)
            decisions.append(Decision(name, False, f"not excited by these records: at the start its 95 % "
                                      f"interval would span a factor {_factor(sd)} either way; "
                                      f"held at {val:.6g}"))
        try:
            current, starts = _stribeck_excited(current, starts, coarse, offs, abs_eps, stribeck, structure,
                                                decisions)
        except FloatingPointError as err:
            notes.append(f"the Stribeck curve not screened before solving: {err} (a data-based candidate)")
        held = {n: current.reference[n] for n in current.fixed}
        starts = [replace(s, params=s.params.replace(**held)) for s in starts]
        # (4) structure, on the decimated records
        res, current = _decide_structure(current, starts, coarse, common, h_first, max_iter, stribeck,
                                         structure, priors, init, decisions, stages, notes)
    else:
        res, current = _staged_from_given(current, coarse, common, h_first, max_iter, factors, start,
                                          stages, notes)
    # (5) full rate
    decimated = any(f > 1 for f in factors)
    if res is None or decimated or not res.success:
        # on from the decimated answer: its initial states (records decimated), or its whole trajectories
        # (the same records: an unconverged stage goes on where it stopped)
        x0s = _x0s(res) if res is not None and decimated else None
        states = [np.asarray(X) for X in res.states] if res is not None and not decimated else None
        h = h_final if res is None or res.success or decimated else hessian_of(res)
        res = output_error_fit(experiments, current, x0s=x0s, states=states, max_iter=max_iter,
                               label="full rate" if decimated else ("fit" if not stages else "final"),
                               hessian=h, biases=(res.biases or None) if res is not None else None, **common)
        stages += res.stages
    res.extra["held_given"] = list(layout.fixed)  # before the records decided (identifiability.held_by_decision)
    return _finish(res, current, stages, notes, decisions, offs, hessian, passive, t_all, experiments, max_iter,
                   common, stream)


def most_exciting(experiments: Sequence[Experiment]) -> int:
    """Index of the record that slides the stage farthest: the largest path length
    integral |q2dot| dt of its smoothed measured velocity (a loop traverses the hysteresis loop
    back and forth, a step record moves once)."""
    from .records import velocity

    path = [float(np.sum(np.abs(velocity(e.measurement, e.sample_time))) * e.sample_time) for e in experiments]
    return int(np.argmax(path))


def _joint_from_single(experiments: Sequence[Experiment], init: ParameterSet, kw: dict) -> FitResult:
    """Several slave records: the most exciting record alone first, then the joint fit with that
    answer as its given start (next to the data-based candidates, :func:`_starts`).  When that
    joint fit fails or ends worse on all the records than the single-record answer (both
    simulated from rest, :func:`_sim_cost`), the joint fit from the data and ``init`` alone runs
    too, and the better converged one is kept; when neither converges to a better answer, the
    single-record structure is refined on all records.  Measured on the convergence study: the
    loop + step cases of truths 4, 5, 7, 8, 9 meet from the loop's answer (the data-based joint
    fit did not); truth 10's joint fit from the loop's answer ran out of iterations, the
    data-based one converges."""
    k = most_exciting(experiments)
    t0 = time.perf_counter()
    try:
        single = fit([experiments[k]], init=init, **kw)
    except FitError as err:
        single = err.result
    t_single = time.perf_counter() - t0
    head = (f"{experiments[k].name} (the record that slides the stage farthest) fitted alone first "
            f"({single.status if single is not None else 'no result'}, {t_single:.1f} s)")
    if single is None or not single.success:
        res = _try_fit(experiments, init, kw)
        res.notes.insert(0, head + "; it did not converge: the joint fit starts from the data and the given values")
        return _raise_unless_success(res)
    warm = _try_fit(experiments, single.params.replace(**dict(kw.get("fix") or {})), kw)
    offs = warm.extra["offset"]
    cost = lambda r: _sim_cost(r.params, experiments, offs) if r.success else math.inf  # noqa: E731
    c_single, c_warm = _sim_cost(single.params, experiments, offs), cost(warm)
    if c_warm <= c_single:
        warm.notes.insert(0, head + f"; the joint fit started from its answer too and ends better on all records "
                          f"(simulated from rest: misfit {c_warm:.4g} against {c_single:.4g})")
        return warm
    cold = _try_fit(experiments, init, kw)
    c_cold = cost(cold)
    why = (f"the joint fit from its answer {'ended worse' if warm.success else 'did not converge'} ({warm.status}, "
           f"misfit {c_warm:.4g} against {c_single:.4g} simulated from rest on all records)")
    if min(c_cold, c_warm) <= c_single:
        best = warm if c_warm <= c_cold else cold
        best.notes.insert(0, head + f"; {why}; the joint fit from the data alone: {cold.status}, misfit "
                          f"{c_cold:.4g}; the {'first' if best is warm else 'second'} is kept")
        return best
    refined = _refine_single(experiments, single, kw)
    c_ref = cost(refined)
    best = min((warm, cold, refined), key=lambda r: (cost(r), r is refined))
    best.notes.insert(0, head + f"; {why}; the joint fit from the data alone: {cold.status}, misfit {c_cold:.4g}; "
                      f"the single-record structure refined on all records: {refined.status}, misfit {c_ref:.4g}; "
                      "the best of them is kept")
    return _raise_unless_success(best)


def _try_fit(experiments, init: ParameterSet, kw: dict) -> FitResult:
    """:func:`fit` that returns an unconverged result instead of raising (``err.result``)."""
    try:
        return fit(experiments, init=init, **kw)
    except FitError as err:
        return err.result


def _raise_unless_success(res: FitResult) -> FitResult:
    if not res.success:
        raise FitError(f"IPOPT did not converge: {res.status} after {res.iterations} iterations "
                       "(best point kept in the error's result)", res)
    return res


def _refine_single(experiments, single: FitResult, kw: dict) -> FitResult:
    """The single-record fit's structure and answer, solved on all records at full rate."""
    from .structure import Decision

    offs = _offsets(experiments, kw["offset"], [])
    common = dict(offset=offs, abs_eps=min(default_abs_eps(e) for e in experiments), passive=kw["passive"],
                  x0_rest=kw["x0_rest"], stream=kw["stream"], priors=single.extra.get("priors"),
                  bias=bool(kw["bias"]))
    lay = single.layout.rebase(single.params)
    res = output_error_fit(experiments, lay, max_iter=kw["max_iter"], label="single-record structure, all records",
                           hessian="gauss-newton", **common)
    if not res.success:
        return res
    decisions = [Decision(**d) for d in single.extra.get("decisions", [])]
    said = {d.note() for d in decisions}
    notes = [n for n in single.notes if n not in said]
    res.extra["held_given"] = single.extra.get("held_given")
    return _finish(res, lay, single.stages + res.stages, notes, decisions, offs, kw["hessian"], kw["passive"],
                   time.perf_counter(), experiments, kw["max_iter"], common, kw["stream"])


def _excited_at(current: ParameterLayout, starts, coarse, offs, abs_eps, protect) -> set:
    """The columns the records would excite at the given start (on its simulation), if any."""
    from .records import make_record
    from .structure import UNSEEN_STD

    given = next((st for st in starts if st.states is None), None)
    if given is None:
        return set()
    lay = current.rebase(given.params.replace(**{n: current.reference[n] for n in current.fixed}))
    try:
        recs = [make_record("slave", e, lay.reference, o, abs_eps) for e, o in zip(coarse, offs)]
        from .identifiability import predicted_std

        std = predicted_std(lay, recs, offs)
    except (RuntimeError, ValueError, FloatingPointError):
        return set()
    return {c.name for c, sd in zip(lay.columns, std) if sd <= UNSEEN_STD and c.name not in protect}


def _factor(std: float) -> str:
    """The factor exp(1.96 std) of a log-scale 95 % interval, as text ("> 1e300" when it overflows)."""
    return f"{math.exp(1.96 * std):.3g}" if 1.96 * std < 690 else "> 1e300"


def _stribeck_excited(current: ParameterLayout, starts, coarse, offs, abs_eps, stribeck, structure, decisions):
    """Whether the records can see a Stribeck drop at all: the predicted intervals of Fc/Fs and v_st
    at the best data-based candidate with a drop, along its measured path.  When either would span
    more than a factor exp(1.96 UNSEEN_STD) the curve is held flat (Fc = Fs) before any solve --
    measured on the paper's 1 Hz loop (v_st = 45 m/s, the curve flat over |q2dot| < 4e-5 m/s): the
    fits with the curve free ended out of iterations or diverging, 6 s of a 14 s fit."""
    from .identifiability import predicted_std
    from .records import make_record
    from .structure import UNSEEN_STD, Decision

    if not (stribeck == "auto" and structure == "auto" and current.column("Fc/Fs") is not None
            and "v_st" in current.free):
        return current, starts
    drops = [st for st in starts if st.states is not None and not st.flat][:3]
    if not drops:
        return current, starts
    seen = []
    for st in drops:  # the candidate whose drop the records would see best
        lay = current.rebase(st.params)
        recs = [make_record("slave", e, st.params, o, abs_eps, states=X) for e, o, X in zip(coarse, offs, st.states)]
        std = dict(zip(lay.column_names, predicted_std(lay, recs, offs)))
        seen.append((max(std["Fc/Fs"], std["v_st"]), st, std))
    sd, drop, std = min(seen, key=lambda t: t[0])
    if not sd > UNSEEN_STD:
        return current, starts
    vmax = _record_velocities(coarse)[1]
    decisions.append(Decision(STRIBECK_GROUP, False,
                              f"not excited by these records: at the data-based candidate with a drop the records see best "
                              f"(Fc/Fs = {drop.params['Fc'] / drop.params['Fs']:.2g}, v_st = {drop.params['v_st']:.3g} "
                              f"m/s) the 95 % interval of Fc/Fs would span a factor {_factor(std['Fc/Fs'])} "
                              f"and of v_st {_factor(std['v_st'])} either way; held flat at Fc = Fs "
                              f"(|q2dot| <= {vmax:.3g} m/s; faster motion would show a drop)"))
    return _flat_starts(current, starts)


def _flat_starts(current: ParameterLayout, starts) -> tuple:
    """The layout and starts with the Stribeck curve held flat: the data-based candidates of a flat
    curve stay, the given start is made flat; the candidates with a drop go (their measured-path
    states carry that drop)."""
    flat = [replace(st, params=st.params.replace(Fc=st.params["Fs"]), flat=True) for st in starts
            if st.flat or st.states is None] or [replace(starts[0], flat=True)]
    return _stribeck_flat(current, current.reference), flat


def _physical_start(init: ParameterSet, fix, coarse, bounds: dict, notes: list) -> ParameterSet:
    """Bring the slave start inside what eq. (6) and the records allow: Fc <= Fs, and v_st
    within 1e-3 ... 1e3 x the records' largest |q2dot| (beyond, the Stribeck curve is flat or a
    step over the records; the bound is added to ``bounds``)."""
    p = init
    if p["Fc"] > p["Fs"] and "Fc" not in fix:
        notes.append(f"start Fc = {p['Fc']:.4g} N > Fs = {p['Fs']:.4g} N breaks eq. (6): started at Fc = Fs")
        p = p.replace(Fc=p["Fs"])
    _, vmax = _record_velocities(coarse)
    if vmax > 0 and "v_st" not in fix and "v_st" not in bounds:
        lo, hi = 1e-3 * vmax, 1e3 * vmax
        bounds["v_st"] = (lo, hi)
        if not lo <= p["v_st"] <= hi:
            p = p.replace(v_st=float(np.clip(p["v_st"], lo, hi)))
    return p


def _staged_from_given(current, coarse, common, hessian, max_iter, factors, start, stages, notes):
    """The decimated stages from the given start, on its simulation: stage 0 with Fs held (slave,
    start="init"), then everything (measured: from the paper's thin loop straight to a wide one
    IPOPT can slide into Fs -> 0, a linear model, and stay; with Fs held first the rest settles)."""
    res = None
    if current.model == "slave" and start == "init" and "Fs" in current.free and current.nf > 1:
        r0 = output_error_fit(coarse, current.restrict(["Fs", "Fc"]), max_iter=min(max_iter, STAGE1_MAX_ITER),
                              label="stage 0, Fs held", hessian=hessian, **common)
        stages += r0.stages
        if r0.success:
            current = current.rebase(r0.params)
    if any(f > 1 for f in factors) or stages:
        r1 = output_error_fit(coarse, current, max_iter=min(max_iter, STAGE1_MAX_ITER),
                              label="stage 1, decimated" if any(f > 1 for f in factors) else "stage 1",
                              hessian=hessian, **common)
        stages += r1.stages
        if r1.success:
            res, current = r1, current.rebase(r1.params)
        else:
            notes.append(f"stage 1 ended with {r1.status}; the full-rate stage starts from its start")
    return res, current


def _decide_structure(current: ParameterLayout, starts, coarse, common, hessian, max_iter, stribeck,
                      structure, priors, init, decisions, stages, notes):
    """Step (4) of :func:`fit`: the decimated fit, its structure chosen among every subset of the
    tested groups (the Stribeck curve Fc/Fs, v_st; the inertia M2) by backward elimination.

    Every subset is fitted -- the full one first, from the data-based candidates on the measured
    path; each smaller one from its own candidates and warm from the fits before it (a feasible,
    converged start) -- and then, from the full model, the group whose F-test against the model
    without it is least significant is dropped while it is not significant.  Measured: a light
    stage needs both groups and neither alone fits (a flat curve or the wrong M2 leaves 1e4 x
    the noise, and extending such a fit one group at a time failed); a misspecified measured
    record fitted in full slid into wrong basins (M2 in tonnes, v_st -> 1e-7 m/s) where its
    smaller models converged.  Returns ``(result, layout)`` (result None when nothing converged)."""
    from itertools import combinations

    from .structure import Decision

    # records not decimated (slow sampling, short records) are cheap per iteration: more of them
    it = min(max_iter, TEST_MAX_ITER if any(c.sample_time < 0.5e-3 for c in coarse) else 2 * TEST_MAX_ITER)
    vmax = _record_velocities(coarse)[1]
    S, M = STRIBECK_GROUP, "M2"
    _TRIED.clear()
    K = {S: 2, M: 1}
    groups = []
    if structure == "auto" and stribeck == "auto" and current.column("Fc/Fs") is not None and "v_st" in current.free:
        groups.append(S)
    if structure == "auto" and "M2" in current.free and "M2" not in priors:
        groups.append(M)
    flat_always = stribeck == "flat" and current.column("Fc/Fs") is not None

    box: dict = {}  # the v_st bracket of the curve-free fits, from the v_st profile

    def layout(on: frozenset):
        def of(p):
            flat = (S in groups and S not in on) or flat_always
            lay = _stribeck_flat(current, p) if flat else _bounded(current.rebase(p), "v_st", box.get("v_st"))
            return lay.restrict(["M2"]) if M in groups and M not in on else lay
        return of

    def data_starts(on: frozenset):
        """The data-based candidates that suit the structure ``on`` (M2 at its start value when held)."""
        out = []
        flat = (S in groups and S not in on) or flat_always
        for st in starts:
            if st.states is None or (flat and not st.flat) or (not flat and S in groups and st.flat):
                continue
            out.append(replace(st, params=st.params.replace(M2=init["M2"])) if (M in groups and M not in on) else st)
        return out

    def drop(p: ParameterSet) -> dict:
        """A flat start's Stribeck curve given a drop where the data-based candidates see one: from the
        flat valley the curve-free fit stays there (measured on convergence-study truth 11, loop + step
        from the loop's flat answer: Fc/Fs 0.997, v_st 4e-7 m/s)."""
        return dict(Fc=0.9 * p["Fs"], v_st=next((c.params["v_st"] for c in starts if not c.flat), vmax))

    def warm(r: FitResult, on: frozenset) -> _Start:
        ch = {}
        if M in groups and M not in on:
            ch["M2"] = init["M2"]
        if S in groups and S not in on:
            ch["Fc"] = r.params["Fs"]
        elif S in groups and r.params["Fc"] >= r.params["Fs"]:
            ch.update(drop(r.params))
        return _warm(r, WARM_LABEL, **ch)

    def given(on: frozenset):
        """The given start adapted to ``on`` (M2 at its start value when held, the curve flat when held)."""
        out = []
        for st in starts:
            if st.states is None:
                p = st.params
                if M in groups and M not in on:
                    p = p.replace(M2=init["M2"])
                if (S in groups and S not in on) or flat_always:
                    p = p.replace(Fc=p["Fs"])
                elif S in groups and p["Fc"] >= p["Fs"]:  # a fit that held the curve
                    p = p.replace(**drop(p))
                out.append(replace(st, params=p, flat=p["Fc"] >= p["Fs"]))
        return out

    given_first = starts[0].states is None  # it simulates better than the data-based candidates
    subsets = sorted((frozenset(c) for n in range(len(groups), -1, -1) for c in combinations(groups, n)),
                     key=lambda c: -len(c))
    fits: dict = {}
    warmed_from: dict = {}  # the fit each structure was first warm-started from
    for on in subsets:
        best_so_far = sorted((r for r in fits.values() if r is not None), key=lambda r: r.extra["data_cost"])[:1]
        warmed = [warm(r, on) for r in best_so_far]
        if best_so_far:
            warmed_from[on] = best_so_far[0]
        # a nested model starts first from the best fit so far (adapted: a feasible point near its answer)
        ds = data_starts(on)
        cands = warmed + (given(on) if given_first else []) + ds[:2]
        tries = START_TRIES
        if not on or len(subsets) == 1:  # the smallest model: also on the simulation (a misspecified record)
            cands += [replace(st, states=None) for st in ds][:1]
            if not given_first:  # and, last, the given start
                cands += given(on)
                tries += 1
        label = "fit" if len(subsets) == 1 else ("base" if not on else " and ".join(g.split(" (")[0] for g in sorted(on))
                                                 + " fitted")
        # a start is tried after another until one ends near the noise; a nested model is only needed
        # for its misfit, so converging from a fit of another structure (next to its answer) is enough
        # -- a misspecified subset never ends near the noise
        enough = None if on == subsets[0] else (lambda r, st: r.success and st.label == WARM_LABEL)
        fits[on] = _fit_from(cands, layout(on), coarse, common, hessian, it, label, stages, tries=tries,
                             enough=enough)
        # one record only: a joint fit starts from the most exciting record's answer, whose own fit ran the
        # profile (measured on convergence-study truths 0 and 2, loop + step: the joint profile found no
        # feasible point and cost 5 solves on the longer records, 102 s against 32 s for truth 0); and a
        # record the model fits near its noise (some sane point within NEAR_NOISE_COST): on a misspecified
        # one the misfit the model cannot remove decides, not the drop (measured on the demo's piezo-dbo
        # records: the profile found no feasible point, 20-31 s each at load 8)
        near = min((r.extra["data_cost"] for r in _TRIED), default=math.inf) <= NEAR_NOISE_COST * len(coarse)
        if S in on and "profiled" not in box and len(coarse) == 1 and near and _flat_over(fits[on], vmax) and ds:
            fits[on] = _profiled(fits[on], ds[0], layout(on), coarse, common, hessian, it, label,
                                 stages, vmax, box, notes)
    # a larger model none of whose starts converged gets one more, from the best smaller fit (feasible;
    # freeing a group can only lower its misfit) -- so that its F-test has two converged fits to compare
    done = [r for r in fits.values() if r is not None]
    for on in subsets:
        if fits[on] is None and done:
            base = min(done, key=lambda r: r.extra["data_cost"])
            if warmed_from.get(on) is base:  # tried from it already (measured: 47 of 190 iterations repeated)
                continue
            fits[on] = _fit_from([warm(base, on)], layout(on), coarse, common, hessian, it,
                                 ("fit" if len(subsets) == 1 else " and ".join(g.split(" (")[0] for g in sorted(on))
                                  + " fitted") if on else "base", stages)
    if not any(fits.values()):
        if not _TRIED:
            notes.append("no decimated fit converged from the data-based starts; the full-rate fit starts from "
                         "the best of them")
            return None, current
        r = min(_TRIED, key=_fallback_key)
        notes.append(f"no structure fit converged within {it} iterations; the final stage goes on from the best "
                     f"point reached ({r.stages[0]['label']}, misfit {r.extra['data_cost']:.4g}, max|defect| "
                     f"{r.extra['max_defect']:.2g})")
        return r, r.extra["layout_of"](r.params)
    # backward elimination from the best-fitting largest model
    on = max((o for o in subsets if fits[o] is not None), key=lambda o: (len(o), -fits[o].extra["data_cost"]))
    last: dict = {}
    while on:
        tests = {}
        for g in on:
            smaller = on - {g}
            win, dec = _test(g, fits.get(smaller), fits[on], K[g], _extra(g, fits[on]))
            F = _f_of(dec)
            tests[g] = (win, dec, F)
            last[g] = dec
        weakest = min(on, key=lambda g: tests[g][2])
        if tests[weakest][0] or fits.get(on - {weakest}) is None:
            break
        on = on - {weakest}
    for g in groups:
        dec = last.get(g) or _test(g, fits.get(on), fits.get(on | {g}), K[g],
                                   _extra(g, fits.get(on | {g})))[1]
        if g not in on:
            tail = (f"; held flat at Fc = Fs (no Stribeck drop seen at |q2dot| <= {vmax:.3g} m/s, where eq. (10) "
                    "then holds for any sigma1; faster motion would show one)" if g == S else
                    f"; held at {init['M2']:.6g} kg (the start value: freeing it does not lower the misfit beyond "
                    "noise -- the records show no other inertia; a step shows it best, or give --prior M2=MEAN:STD)")
            dec = Decision(dec.what, False, dec.detail + tail)
        else:
            dec = Decision(dec.what, True, dec.detail)
        decisions.append(dec)
    res = fits[on]
    return res, layout(on)(res.params)


def _extra(group: str, r: FitResult | None) -> str:
    """The fitted values of a tested group, for its decision's note."""
    if r is None:
        return ""
    if group == "M2":
        return f"; fitted M2 = {r.params['M2']:.4g} kg"
    return f"; fitted Fc/Fs = {r.params['Fc'] / r.params['Fs']:.3g}, v_st = {r.params['v_st']:.3g} m/s"


def _f_of(dec) -> float:
    """The F statistic of a decision (inf when the smaller model did not converge, 0 when the larger did not)."""
    if "F = " in dec.detail:
        return float(dec.detail.split("F = ")[1].split()[0])
    return math.inf if dec.fitted else 0.0


#: A fit is poor when its residual's mean square exceeds this many times the noise estimate.
POOR_COST_RATIO = 10.0
#: ... or when its lag-1 autocorrelation exceeds this with a mean square above twice the noise.
POOR_AUTOCORRELATION = 0.9


def fit_quality(res: FitResult) -> dict:
    """Residual against noise, per record: ``{"poor", "records": [...], "reason", "next"}``.

    A record is poorly fitted when its residual's mean square is above :data:`POOR_COST_RATIO`
    times the noise estimate (second differences), or strongly coloured (lag-1 autocorrelation
    above :data:`POOR_AUTOCORRELATION`) at more than twice the noise.

    Parameters
    ----------
    res : FitResult
        A fit.
    """
    rows = []
    for e, r in zip(res.experiments, _residuals(res)):
        s = noise_level(e.measurement)
        ratio = float(np.mean((r - np.mean(r)) ** 2) / s ** 2)
        rc = r - np.mean(r)
        den = float(rc @ rc) or 1.0
        lag1 = float(rc[:-1] @ rc[1:]) / den
        poor = ratio > POOR_COST_RATIO or (lag1 > POOR_AUTOCORRELATION and ratio > 2.0)
        rows.append({"record": e.name, "cost_ratio": ratio, "autocorrelation_lag1": lag1, "poor": bool(poor)})
    bad = [r for r in rows if r["poor"]]
    out = {"poor": bool(bad), "records": rows, "reason": "", "next": ""}
    if bad:
        out["reason"] = "; ".join(f"{r['record']}: residual {math.sqrt(r['cost_ratio']):.3g}x the noise rms "
                                  f"(lag-1 autocorrelation {r['autocorrelation_lag1']:.3f})" for r in bad)
        out["next"] = _next_step(res, bad)
    return out


def _next_step(res: FitResult, bad: list) -> str:
    """What to try after a poor fit, from what the residual looks like."""
    from .multistart import periodic_share

    share = [periodic_share(e, r) for e, r in zip(res.experiments, _residuals(res))
             if e.name in {b["record"] for b in bad}]
    share = [s for s in share if s is not None]
    if share and max(s[0] for s in share) > 0.5:
        tot, even = max(share)
        return (f"the residual repeats with the input ({100 * tot:.0f} % of it at harmonics of the input "
                f"frequency, {100 * even:.0f} % at even ones, which eqs. (5)-(6) cannot produce): the model "
                "structure misses it, not the solver -- a richer hysteresis model is the next step; "
                "--accept-poor keeps this fit")
    if not any(s.get("label", "").startswith("start") for s in res.stages):
        return ("try a global phase around the data-based start (--starts 8), check the records' units and "
                "sign (telemicro-id show), or add a record that excites what the notes call held")
    return "check the records' units and sign (telemicro-id show) and the noise level; --accept-poor keeps this fit"


def _finish(res, current, stages, notes, decisions, offs, hessian, passive, t_all, experiments, max_iter,
            common, stream):
    """Bookkeeping of :func:`fit`: layout, notes and decisions, passive split, conditions, quality."""
    from dataclasses import asdict

    from telemicro_contract.conditions import slave_conditions

    res.layout = current
    res.stages = stages
    res.notes = notes + [d.note() for d in decisions]
    res.extra["decisions"] = [{"what": d.what, "fitted": d.fitted, "detail": d.detail} for d in decisions]
    res.iterations = sum(s["iterations"] for s in stages)
    res.seconds = time.perf_counter() - t_all
    res.extra["offset"] = offs
    res.extra["hessian"] = hessian
    if common.get("bias"):
        for e, b in zip(experiments, res.biases):
            res.notes.append(f"{e.name}: actuator bias estimated: {b:+.5g} V (the actuator saw the logged voltage "
                             f"plus it)")
    if res.success and res.model == "slave":
        res = _split_passive(res, announce=passive)
    if passive and res.success:
        kw = {k: v for k, v in common.items() if k != "passive"}
        free_fit = output_error_fit(experiments, current.rebase(res.params), x0s=_x0s(res), max_iter=max_iter,
                                    label="unconstrained, for comparison", hessian=hessian if hessian != "auto"
                                    else "gauss-newton", biases=res.biases or None, **kw)
        p = res.params
        res.extra["passive"] = {
            "constraint": "sigma2 >= sigma1*(Fs - Fc)/Fc (eq. (10))",
            "margin_rho": p["sigma2"] - p["sigma1"] * (p["Fs"] - p["Fc"]) / p["Fc"],
            "cost_passive": res.cost, "cost_unconstrained": free_fit.cost,
            "cost_increase_relative": (res.cost - free_fit.cost) / max(free_fit.cost, 1e-300),
            "unconstrained_status": free_fit.status,
        }
    if res.model == "slave":
        conds = slave_conditions(res.params)
        res.extra["conditions"] = [{k: (v if not isinstance(v, float) or math.isfinite(v) else None)
                                    for k, v in asdict(c).items()} for c in conds]
        for c in conds:
            if not c.passed:
                res.notes.append(f"the fitted parameters break the gate's {c.id} {c.equation}: {c.message}"
                                 + ("" if passive else "; refit with --passive to constrain the fit to it"))
    res.extra["quality"] = fit_quality(res)
    if not res.success:
        raise FitError(f"IPOPT did not converge: {res.status} after {res.iterations} iterations "
                       "(best point kept in the error's result)", res)
    return res


def _split_passive(res: FitResult, announce: bool = True) -> FitResult:
    """With B2+sigma2 tied, put at least sigma1*(Fs-Fc)/Fc into sigma2 (same output, eq. (10))."""
    p = res.params
    if res.layout.column("B2+sigma2") is None:
        return res
    need = p["sigma1"] * (p["Fs"] - p["Fc"]) / p["Fc"]
    total = p["B2"] + p["sigma2"]
    if p["sigma2"] < need:
        s2 = min(need, total)  # the constraint holds on the sum to IPOPT's tolerance
        res.params = p.replace(sigma2=s2, B2=total - s2)
        res.notes.append(f"passive split: sigma2 raised to sigma1*(Fs-Fc)/Fc = {s2:.6g}, B2 = {total - s2:.6g} "
                         "(the output depends on B2+sigma2 only; eq. (10))")
    return res
