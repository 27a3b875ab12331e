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
* :mod:`telemicro_id.equation_error` -- the data-based start;
* :mod:`telemicro_id.starts` -- the starts of the decimated fit, and the fit from them in turn;
* :mod:`telemicro_id.structure` -- what the records decide: held, excited, the F-tests;
* :mod:`telemicro_id.quality` -- the residual against the noise: a poor fit and what to try next.
"""
from __future__ import annotations

import contextlib
import functools
import math
import time
from dataclasses import replace
from typing import Mapping, Sequence

import numpy as np
from threadpoolctl import threadpool_limits

from .equation_error import equation_error_start
from .experiments import Experiment
from .inertia import bound_slid_inertia, inertia_slid, slide_guarded
from .layout import DEFAULT_SPAN, SLAVE_FORCE_SCALE, ParameterLayout, make_layout
from .parameters import ParameterError, ParameterSet
from .quality import fit_quality
from .records import auto_offset, decimate, decimation_factor, default_abs_eps, noise_level, starts_at_rest
from .shooting import (NEAR_NOISE_COST, PARAMETER_DAMPING, STAGE1_MAX_ITER, STAT_TOL, FitError, FitResult,
                       output_error_fit)
from .starts import _sim_cost, _starts
from .structure import _decide_structure, _excited_at, _factor, _record_velocities, _stribeck_excited, held_by_structure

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


def check_priors(priors: Mapping[str, tuple] | None, init: ParameterSet, fix: Mapping[str, float],
                 bounds: Mapping[str, tuple] | None) -> dict:
    """Validate ``name -> (mean, std)`` priors against the model, the fixed values and the bounds.

    Refused before any solve: an unknown name, a non-finite or non-positive mean or std (every
    model parameter is positive in log scale), a parameter both fixed and given a prior, a
    mean or a fixed value outside the parameter's ``--bound``, and Fc's mean above Fs's (eq. (6)).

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
        if n in fix and ((lo is not None and fix[n] < lo) or (hi is not None and fix[n] > hi)):
            raise ParameterError(f"--fix {n}={fix[n]:g} lies outside --bound {n}={lo}:{hi}: a held parameter is "
                                 "not moved into a bound; drop one of them or correct the value")
    return out


def _long_enough(experiments, init: ParameterSet) -> None:
    """Refuse a record with no more samples than a fit of it has unknowns (every parameter of ``init``, the
    initial state, an output offset): least squares would have no residual left to judge it by (and the
    smoothing of the data-based start needs more; a 5-sample record crashed it with a traceback)."""
    from .models import model_of

    unknowns = len(init.names) + model_of(init).nx + 1
    for e in experiments:
        if len(e) <= unknowns:
            raise ParameterError(f"{e.path or e.name}: {len(e)} samples, no more than the {unknowns} unknowns of "
                                 f"a {init.model} fit ({len(init.names)} parameters, the initial state, an offset): "
                                 "record a longer experiment")


def _offsets(experiments, offset, notes) -> list[bool]:
    if offset == "auto":
        offs = [auto_offset(e) for e in experiments]
        for e, o in zip(experiments, offs):
            if o:
                notes.append(f"{e.name}: output offset estimated (the record does not start near zero)")
        return offs
    return [bool(offset)] * len(experiments)


def _at_rest(model: str, experiments, offs, x0_rest: bool, notes) -> list[bool]:
    """Per record: hold its initial state at rest -- asked (``x0_rest``), or slave records that all start at
    rest (``records.starts_at_rest``: each lead-in has zero input and a flat output; the note says so).

    Measured on the convergence study: a step alone with its initial state free used it as a nuisance
    (truth 10: an initial velocity 140x the record's peak, the answer simulated from rest 2.7x the truth's
    misfit; truth 5: B2+sigma2 called identifiable 7.5 sigma off); held at rest, the step column converges
    on 11 of 12 truths with no wrong "identifiable".  In a joint fit with a record that does not start at
    rest (loop + step) the step's initial state stays free: held, truth 2's joint fits from the data ended
    in a basin at 6.5x the noise's misfit and the answer called Fc/Fs identifiable 6.4 sigma off (free: it
    meets).  The master's records keep their free initial state (not measured with the rule)."""
    if x0_rest:
        return [True] * len(experiments)
    rest = [model == "slave" and starts_at_rest(e, o) for e, o in zip(experiments, offs)]
    if not all(rest):
        return [False] * len(experiments)
    for e in experiments:
        notes.append(f"{e.name}: starts at rest (zero input, flat output over its lead-in): its initial "
                     "state is held at rest, not estimated")
    return rest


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


def hessian_of(res: FitResult) -> str:
    """The Hessian a stage ran with (its last stage's), to go on with it."""
    return res.stages[-1].get("hessian", "gauss-newton") if res.stages else "gauss-newton"


def _x0s(res: FitResult) -> list:
    return [res.x0(i) for i in range(len(res.experiments))]


@contextlib.contextmanager
def one_blas_thread():
    """NumPy's and SciPy's BLAS on one thread inside, restored after (``threadpoolctl``: their wheels'
    OpenBLAS, or a conda MKL).

    The fit's dense linear algebra is tall and skinny -- the SVD and QR of N x n_theta sensitivities
    (identifiability's screens, score tests and covariance, N = 20 000 on a 2 s loop at 10 kHz), the
    scan's N x k products -- and a second thread only waits on the first.  Measured 2026-12-17 on this
    project's 2-core machine at load 7.7 (20 000 x 8, one SVD and one QR, mean of 20): 32-43 ms CPU,
    64-87 ms wall with OpenBLAS's default 2 threads; 7-8 ms CPU, 17-19 ms wall with one.  The same
    routines, but a threaded reduction sums its parts in another order: convergence-study truths 0, 3,
    6 and 11 (loop) gave bit-identical fits, truth 11's loop + step parameters within 1.9e-11 relative
    with the same iterations and decisions.  On one thread the answer no longer depends on the
    machine's core count.  MUMPS' OpenBLAS (CasADi's own ``libcasadi-tp-openblas``, which threadpoolctl
    does not list) is set to one thread around IPOPT by :func:`telemicro_id.shooting._single_threaded_blas`."""
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def _one_blas_thread(fn):
    """``fn`` run inside :func:`one_blas_thread` (its signature and docstring kept)."""
    @functools.wraps(fn)
    def run(*args, **kwargs):
        with one_blas_thread():
            return fn(*args, **kwargs)
    return run


@_one_blas_thread
def fit(experiments: Sequence[Experiment], model: str | None = None, init: ParameterSet | None = None,
        fix: Mapping[str, float] | None = None, bounds: Mapping[str, tuple] | None = None,
        free: Sequence[str] | None = None, offset: bool | str = "auto", passive: bool = False,
        stribeck: str = "auto", hessian: str = "auto", stage_Ts: float | None = 1e-3,
        x0_rest: bool = False, max_iter: int = 300, stream=None, start: str = "auto",
        priors: Mapping[str, tuple] | None = None, structure: str = "auto", bias: bool = False,
        single_first: bool = True, init_name: str = "the start value") -> FitResult:
    """Fit ``model`` to ``experiments`` (one command; the records decide the structure).

    Slave: (1) what no record can see is held (:func:`telemicro_id.structure.held_by_structure`);
    (2) the starts are the equation-error candidates (:mod:`telemicro_id.equation_error`, which
    find the Stribeck curve from the records' own velocities), each with the state trajectory
    along the measured path, then ``init``; (3) columns the records do not excite at the best
    start are held (:func:`telemicro_id.structure.unexcited`); (4) on the records decimated to
    ``stage_Ts``, the Stribeck curve (Fc/Fs, v_st) and the inertia M2 are fitted only when an
    F-test says the records need them (a curve-free fit that ends flat over the records starts
    again from a profile over v_st, :func:`telemicro_id.structure._vst_profile`); (5) the chosen
    structure is refined at full rate; a free M2 that slides there at an unchanged misfit goes on bounded
    below at the floor of what the sampling can see (:func:`telemicro_id.inertia.bound_slid_inertia`).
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
        (:func:`exciting_order`) and start the joint fit from it too; the joint answer is kept only
        when it fits all records at least as well as that single-record answer does.
    bias : bool
        Estimate a constant actuator bias [V] per record (the actuator saw the logged voltage plus
        it: an amplifier or DAQ offset, or a constant force K'*b on the slave), like the output
        offset (:func:`telemicro_id.models.biased_model`).  Free also with ``x0_rest``.
    init_name : str
        What ``init`` is, for the notes of a parameter held at it (the joint fit started from a
        single record's answer names that fit).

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
    _long_enough(experiments, init)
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
    rest = _at_rest(model, experiments, offs, x0_rest, notes)
    common = dict(offset=offs, abs_eps=abs_eps, passive=passive, x0_rest=rest, stream=stream, priors=priors,
                  bias=bool(bias), damping=PARAMETER_DAMPING if all(rest) else 0.0)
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
            ("Fc/Fs", "v_st", "Fs") if (structure == "auto" and stribeck == "auto") else ())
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
                                      f"held at {val:.6g}", basis="unexcited"))
        try:
            current, starts = _stribeck_excited(current, starts, coarse, offs, abs_eps, stribeck, structure,
                                                decisions)
        except FloatingPointError as err:
            notes.append(f"the Stribeck curve not screened before solving: {err} (a data-based candidate)")
        held = {n: current.reference[n] for n in current.fixed}
        starts = [replace(s, params=s.params.replace(**held)) for s in starts]
        # (4) structure, on the decimated records
        curve = current
        res, current = _decide_structure(current, starts, coarse, common, h_first, max_iter, stribeck,
                                         structure, priors, init, decisions, stages, notes, init_name)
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
        kw = dict(x0s=x0s, states=states, max_iter=max_iter, hessian=h,
                  label="full rate" if decimated else ("fit" if not stages else "final"),
                  biases=(res.biases or None) if res is not None else None,
                  warm=res is not None and res.success and decimated, **common)
        guard = slide_guarded(current, bounds)
        m_start = current.reference["M2"] if model == "slave" else math.nan
        res = output_error_fit(experiments, current, stall=guard, **kw)
        stages += res.stages
        if guard and inertia_slid(res, m_start):
            res, current = bound_slid_inertia(res, m_start, experiments, current, common, h, max_iter, decisions,
                                              stages)
        elif guard and res.status == "Stopped_Stalled":
            # a stall that is not M2's slide: the same solve again, unwatched -- the path it had without the
            # guard (measured on the convergence study's truth 10, loop + step: going on from the stall
            # instead diverged, M2 0.0128 -> 9e4 kg)
            res = output_error_fit(experiments, current, **kw)
            stages += res.stages
    # the decimated F-tests' held groups, tested again on the full records; on records not decimated, an
    # M2 no fit freed (no structure fit converged) is tested at the answer all the same
    unsolved = any(d.what == "M2" and not d.fitted and d.basis == "unsolved" for d in decisions)
    if model == "slave" and (decimated or unsolved):
        from .inertia import retest_held_inertia
        from .stribeck_curve import retest_flat_curve
        if data and decimated:
            res, current = retest_flat_curve(res, experiments, current, curve, common, h_final, max_iter,
                                             decisions, stages)
        spread = res.extra.get("curve_spread")
        res, current = retest_held_inertia(res, experiments, current, common, h_final, max_iter, decisions,
                                           stages, decimated)
        if spread:  # as log-distances: they move with a held M2 the re-test moved
            res.extra["curve_spread"] = spread
    if model == "slave" and data:  # a fitted curve's intervals against its full-rate profile over v_st
        from .stribeck_curve import probe_flat_level, profile_fitted_curve
        res = profile_fitted_curve(res, experiments, common, h_final, decisions, stages)
        res = probe_flat_level(res, experiments, common, h_final, decisions, stages)  # a flat curve's level
    res.extra["held_given"] = list(layout.fixed)  # before the records decided (identifiability.held_by_decision)
    return _finish(res, current, stages, notes, decisions, offs, hessian, passive, t_all, experiments, max_iter,
                   common, stream)


def exciting_order(experiments: Sequence[Experiment]) -> list[int]:
    """Indices of the records, the one that slides the stage farthest first: by the path length
    integral |q2dot| dt of its smoothed measured velocity (a loop traverses the hysteresis loop
    back and forth, a step record moves once), longest first."""
    from .records import velocity

    path = [float(np.sum(np.abs(velocity(e.measurement, e.sample_time))) * e.sample_time) for e in experiments]
    return sorted(range(len(experiments)), key=lambda i: -path[i])


def _joint_from_single(experiments: Sequence[Experiment], init: ParameterSet, kw: dict) -> FitResult:
    """Several slave records: the most exciting record alone first, then the joint fit with that
    answer as its given start (next to the data-based candidates, :func:`telemicro_id.starts._starts`).
    When that joint fit fails or ends worse on all the records than the single-record answer (both
    simulated from rest, :func:`telemicro_id.starts._sim_cost`), the joint fit from the data and
    ``init`` alone runs too, and the better converged one is kept; when neither converges to a better answer, the
    single-record structure is refined on all records.  Measured on the convergence study: the
    loop + step cases of truths 4, 5, 7, 8, 9 meet from the loop's answer (the data-based joint
    fit did not); truth 10's joint fit from the loop's answer ran out of iterations, the
    data-based one converges.

    The path length ranks a loop against a step only roughly: when the joint fit from the first record's
    answer fails or ends worse, the other records are fitted alone in turn and the joint fit started from
    each answer (:func:`_joint_from_next`) before the data-based one.  Measured on the wider set's truth 1
    (``bench_convergence.py --truths 10 --seed 7 --ratio 0.9 --duration 1``): its 0.2 s, 52 V step has the
    longer path than its 1 s loop; the joint fit from the step's answer diverged, the data-based one ended a
    poor fit (3 Hz 31x the floor, K' 182 sigma off) where the loop alone validates at 1.00x."""
    order = exciting_order(experiments)
    k = order[0]
    t0 = time.perf_counter()
    single = _try_fit([experiments[k]], init, kw)
    t_single = time.perf_counter() - t0
    head = (f"{experiments[k].name} (the record that slides the stage farthest) fitted alone first "
            f"({single.status if single is not None else 'no result'}, {t_single:.1f} s)")
    if single is None or not single.success:
        res = _try_fit(experiments, init, kw)
        res.notes.insert(0, head + "; it did not converge: the joint fit starts from the data and the given values")
        return _raise_unless_success(res)
    warm = _joint_from(experiments, single, experiments[k].name, kw)
    offs = warm.extra["offset"]
    # a poor fit (quality.fit_quality: a residual far above the noise) is no answer, whatever it beats
    raw = lambda r: _sim_cost(r.params, experiments, offs) if r.success else math.inf  # noqa: E731
    cost = lambda r: math.inf if _poor(r) else raw(r)  # noqa: E731
    c_single, c_warm = _sim_cost(single.params, experiments, offs), cost(warm)
    if c_warm <= c_single:
        warm.notes.insert(0, head + f"; the joint fit started from its answer too and ends better on all records "
                          f"(simulated from rest: misfit {c_warm:.4g} against {c_single:.4g})")
        return warm
    verdict = "did not converge" if not warm.success else "is a poor fit" if _poor(warm) else "ended worse"
    why = (f"the joint fit from its answer {verdict} ({warm.status}, misfit {raw(warm):.4g} against {c_single:.4g} "
           "simulated from rest on all records)")
    nxt, told = _joint_from_next(experiments, order[1:], init, kw, raw, c_single)
    if nxt is not None:
        nxt.notes.insert(0, f"{head}; {why}; {told}; kept")
        return nxt
    why += f"; {told}" if told else ""
    cold = _try_fit(experiments, init, kw)
    c_cold = cost(cold)
    if min(c_cold, c_warm) <= c_single:
        best = warm if c_warm <= c_cold else cold
        best.notes.insert(0, head + f"; {why}; the joint fit from the data alone: {cold.status}, misfit "
                          f"{c_cold:.4g}; the {'first' if best is warm else 'second'} is kept")
        return best
    refined = _refine_single(experiments, single, kw)
    c_ref = cost(refined)
    # none is a good answer: the best converged one, a poor fit after those that are not (its exit says so)
    best = min((warm, cold, refined), key=lambda r: (cost(r), raw(r), r is refined))
    best.notes.insert(0, head + f"; {why}; the joint fit from the data alone: {cold.status}, misfit {c_cold:.4g}; "
                      f"the single-record structure refined on all records: {refined.status}, misfit {c_ref:.4g}; "
                      "the best of them is kept")
    return _raise_unless_success(best)


def _joint_from_next(experiments, others: Sequence[int], init: ParameterSet, kw: dict, misfit, bar: float):
    """:func:`_joint_from_single`'s next records: each of ``others`` fitted alone, then the joint fit from its
    answer; the first joint fit that is not a poor fit (:func:`_poor`) and whose misfit on all records
    (``misfit``, simulated from rest) is at most ``bar`` (the first record's answer's) is returned.
    ``(fit or None, what was tried, for the note)``."""
    told = []
    for j in others:
        name = experiments[j].name
        single = _try_fit([experiments[j]], init, kw)
        if single is None or not single.success:
            told.append(f"{name} fitted alone next: {single.status if single is not None else 'no result'}")
            continue
        joint = _joint_from(experiments, single, name, kw)
        c = misfit(joint)
        told.append(f"{name} fitted alone next ({single.status}), the joint fit from its answer: {joint.status}"
                    f"{', a poor fit' if _poor(joint) else ''}, misfit {c:.4g}")
        if c <= bar and not _poor(joint):
            return joint, "; ".join(told)
    return None, "; ".join(told)


def _joint_from(experiments, single: FitResult, name: str, kw: dict) -> FitResult:
    """The joint fit of all ``experiments`` with the single-record fit ``single`` (of record ``name``) as its
    given start, the user's fixed values kept (:func:`_try_fit`)."""
    return _try_fit(experiments, single.params.replace(**dict(kw.get("fix") or {})),
                    dict(kw, init_name=f"the {name} fit's estimate"))


def _poor(res: FitResult) -> bool:
    """Whether a fit's residual is far above its noise (:func:`telemicro_id.quality.fit_quality`, item 3)."""
    return bool(res.extra.get("quality", {}).get("poor", False))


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
                  x0_rest=_at_rest(single.layout.model, experiments, offs, kw["x0_rest"], []), stream=kw["stream"],
                  priors=single.extra.get("priors"),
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


def _finish(res, current, stages, notes, decisions, offs, hessian, passive, t_all, experiments, max_iter,
            common, stream):
    """Bookkeeping of :func:`fit`: layout, notes and decisions, passive split, conditions, quality."""
    from dataclasses import asdict

    from telemicro_contract.conditions import slave_conditions

    res.layout = current
    res.stages = stages
    res.notes = notes + [d.note() for d in decisions]
    # F stays out: inf/nan are no JSON, and it served the decimated elimination only
    res.extra["decisions"] = [{"what": d.what, "fitted": d.fitted, "detail": d.detail, "basis": d.basis}
                              for d in decisions]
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
