"""Multi-start output-error fits and the best linear comparison model.

* :func:`multistart_fit` -- :func:`telemicro_id.estimation.fit` (which decides the structure
  and starts from the data), then a global phase: starts spread around its answer
  (:func:`spread_starts`), each bounded in iterations and time, run on an executor; the lowest
  cost **on the fitted data** wins (the validation part is never looked at);
* :func:`lugre_starts` -- start values spread log-uniformly over a given box (blind starts);
* :func:`linear_fit` -- the slave without hysteresis (sigma0 -> 0, sigma1 = sigma2 = 0:
  M2 q'' + B2 q' + K2 q = K' v), fitted the same way (same records, offset, K2);
* :func:`harmonic_floor`, :func:`input_frequency`, :func:`periodic_share` -- the harmonic floors
  that bound what the slave model (5)-(6) can reach on a sine record, from
  :mod:`telemicro_id.quality` (importable from here as before).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from .estimation import SLAVE_FORCE_SCALE, FitResult, fit
from .experiments import Experiment
from .parameters import ParameterError, ParameterSet
from .quality import harmonic_floor, input_frequency, periodic_share  # noqa: F401 (re-exported)
from .simulate import nrmse, simulate_experiment

__all__ = ["SPREAD", "START_MAX_ITER", "spread_starts", "lugre_starts", "multistart_fit", "linear_fit",
           "LINEAR_FIX", "harmonic_floor", "input_frequency", "periodic_share", "StartRow", "rescale"]

#: Starts of the global phase spread log-uniformly within this factor of the first fit's answer.
SPREAD = 3.0
#: IPOPT iterations allowed to one start of the global phase (on the decimated records): a start that
#: does not converge within them fails in seconds instead of minutes.
START_MAX_ITER = 40

#: The linear slave (no hysteresis): sigma0 -> 0 (log scale needs > 0), sigma1 = sigma2 = 0.
LINEAR_FIX = {"sigma0": 1e-12, "sigma1": 0.0, "sigma2": 0.0}


def _halton(n: int, dim: int) -> np.ndarray:
    """First ``n`` points of the (unscrambled, deterministic) Halton sequence in [0, 1)^dim."""
    primes = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37][:dim]
    out = np.zeros((n, dim))
    for j, b in enumerate(primes):
        for i in range(n):
            f, r, k = 1.0, 0.0, i + 1
            while k > 0:
                f /= b
                r += f * (k % b)
                k //= b
            out[i, j] = r
    return out


def spread_starts(layout, n: int, spread: float = SPREAD) -> list[ParameterSet]:
    """``n`` starts around ``layout.reference``: every free column multiplied by a factor drawn
    log-uniformly in [1/spread, spread] (Halton points, deterministic), clipped to its bounds
    (so Fc/Fs <= 1 holds, eq. (6)).

    Parameters
    ----------
    layout : ParameterLayout
        The decided structure, its reference the first fit's answer.
    n : int
        Number of starts (>= 0).
    spread : float
        Largest factor either way (> 1).
    """
    if n < 0 or not spread > 1:
        raise ParameterError(f"spread_starts: need n >= 0 and spread > 1, got n = {n}, spread = {spread}")
    pts = _halton(n, layout.nf)
    out = []
    for row in pts:
        s = np.clip((2.0 * row - 1.0) * math.log(spread), layout.lower, layout.upper)
        out.append(layout.values(s))
    return out


def lugre_starts(init: ParameterSet, n: int, vary: Sequence[str],
                 box: Mapping[str, tuple[float, float]] | None = None) -> list[ParameterSet]:
    """``n`` start values over a given box: ``init`` first, then Halton points log-uniform in ``box``
    [unit of each parameter] (kept for studies that want blind starts; the fit's global phase uses
    :func:`spread_starts` around its data-based answer).

    Parameters
    ----------
    init : ParameterSet
        Slave start; parameters not in ``vary`` keep their value.  ``B2`` in ``vary`` sets
        B2+sigma2 (the split of ``init`` kept, eqs. (5)-(6)).
    n : int
        Number of starts (>= 1).
    vary : sequence of str
        Names of ``box`` to spread.
    box : mapping
        ``name -> (low, high)``.
    """
    if n < 1:
        raise ParameterError(f"--starts {n}: need at least 1 start")
    box = dict(box or {})
    bad = [v for v in vary if v not in box]
    if bad:
        raise ParameterError(f"cannot spread start values of {bad}: give their range in box (have {sorted(box)})")
    pts = _halton(max(n - 1, 0), len(vary))
    starts = [init]
    for row in pts:
        ch = {}
        for name, u in zip(vary, row):
            lo, hi = box[name]
            ch[name] = float(math.exp(math.log(lo) + u * (math.log(hi) - math.log(lo))))
        if "B2" in ch:
            tot = init["B2"] + init["sigma2"]
            share = init["sigma2"] / tot if tot > 0 else 0.0
            ch["B2"], ch["sigma2"] = ch["B2"] * (1 - share), ch["B2"] * share
        starts.append(init.replace(**ch))
    return starts


@dataclass
class StartRow:
    """One start of a multi-start fit and its outcome.

    Parameters
    ----------
    index : int
        0 for the data-based fit, then the spread starts.
    start : dict
        The start's column values [units of the columns].
    status : str
        IPOPT's status (or why the start was stopped).
    cost : float
        Misfit on the fitted records.
    nrmse : list
        NRMSE per fitted record (the data-based fit only).
    seconds : float
        Wall time [s].
    params : dict
        The answer (empty when the start did not converge).
    """

    index: int
    start: dict
    status: str
    cost: float
    nrmse: list
    seconds: float
    params: dict = field(default_factory=dict)


def _fitted_nrmse(res: FitResult) -> list[float]:
    """NRMSE of the fitted records (simulated from the estimated initial states, offsets)."""
    out = []
    for i, e in enumerate(res.experiments):
        y_hat = simulate_experiment(res.params, e, x0=res.x0(i), offset=res.offsets[i], bias=res.bias(i))
        out.append(nrmse(e.measurement, y_hat))
    return out


def _start_task(args) -> dict:
    """One start of the global phase (module level: it runs in a worker process)."""
    from .shooting import output_error_fit

    coarse, layout, kw = args
    try:
        r = output_error_fit(coarse, layout, **kw)
    except (RuntimeError, ValueError) as exc:  # a start the solver cannot even begin from
        return {"status": f"error: {exc}", "usable": False, "cost": math.inf, "params": {}}
    usable = bool(r.success or (r.status == "Maximum_Iterations_Exceeded" and r.extra["max_defect"] <= 1e-6))
    return {"status": r.status, "usable": usable, "cost": float(r.extra["data_cost"]),
            "params": dict(r.params), "x0": [list(map(float, r.x0(i))) for i in range(len(coarse))]}


def multistart_fit(experiments: Sequence[Experiment], init: ParameterSet, starts: int = 8,
                   fix: Mapping[str, float] | None = None, stream=None, timeout: float | None = 60.0,
                   spread: float = SPREAD, scheduler: str | None = None, workers: int | None = None,
                   **fit_kw) -> tuple[FitResult, list[StartRow]]:
    """:func:`telemicro_id.estimation.fit`, then a global phase around its answer.

    The first fit decides the structure from the records and starts from their data
    (start 1).  Starts 2..N spread every free column of that structure log-uniformly within a
    factor ``spread`` of its answer (:func:`spread_starts`, deterministic Halton points); each is
    solved on the decimated records with at most :data:`START_MAX_ITER` iterations, as a task of
    an executor (:mod:`telemicro_contract.executors`: a local pool over the cores, or Dask with
    ``scheduler``) with a ``timeout`` [s] -- a stalled solve is stopped.  The lowest misfit on the
    fitted records wins (nothing else is looked at); when a spread start beats the first fit it is
    refined at full rate, and kept only if it still does.

    Parameters
    ----------
    experiments : sequence of Experiment
        The records fitted.
    init : ParameterSet
        The first fit's start and the values held.
    starts : int
        Number of starts, the first fit included (>= 1).
    fix : mapping, optional
        Held parameters, as for ``fit`` [units of the parameters].
    stream : file, optional
        One line per start.
    timeout : float or None
        Time allowed to one spread start [s].
    spread : float
        Largest factor of a spread start from the first fit's answer.
    scheduler, workers
        The executor (:func:`telemicro_contract.executors.get_executor`).
    **fit_kw
        Passed to ``fit`` (``offset``, ``priors``, ``bounds``, ...).

    Returns
    -------
    (FitResult, list of StartRow)
        The best fit and the table of all starts.
    """
    from telemicro_contract.executors import get_executor

    from .records import decimate, decimation_factor
    from .shooting import output_error_fit

    if starts < 1:
        raise ParameterError(f"--starts {starts}: need at least 1 start")
    fit_kw.pop("stream", None)
    t0 = time.perf_counter()
    first = fit(experiments, "slave", init, fix=fix, **fit_kw)
    rows = [StartRow(0, {}, first.status, float(first.extra["data_cost"]), _fitted_nrmse(first),
                     time.perf_counter() - t0, dict(first.params))]
    if stream is not None:
        print(f"start 1/{starts}: the data-based fit -> misfit {rows[0].cost:.6g}, {first.status}, "
              f"{rows[0].seconds:.1f} s", file=stream, flush=True)
    if starts == 1:
        first.extra["multistart"] = [dict(r.__dict__) for r in rows]
        return first, rows
    stage_Ts = fit_kw.get("stage_Ts", 1e-3)
    coarse = [decimate(e, decimation_factor(e, stage_Ts) if stage_Ts else 1) for e in experiments]
    lay = first.layout.rebase(first.params)
    kw = dict(offset=first.extra["offset"], abs_eps=first.abs_eps, passive=fit_kw.get("passive", False),
              x0_rest=first.extra.get("x0_rest", fit_kw.get("x0_rest", False)), priors=first.extra.get("priors"),
              max_iter=START_MAX_ITER, hessian="exact" if all(c.sample_time >= 0.5e-3 for c in coarse)
              else "gauss-newton")
    ref_cost = _start_task((coarse, lay, dict(kw, max_iter=1)))["cost"]  # the first fit's misfit, decimated
    points = spread_starts(lay, starts - 1, spread)
    with get_executor(scheduler, workers) as ex:
        results = ex.map(_start_task, [(coarse, lay.rebase(p), kw) for p in points], timeout=timeout)
    for i, (p, r) in enumerate(zip(points, results), start=1):
        out = r.value if r.ok else {"status": "stopped after {:g} s (solver stalled)".format(timeout)
                                    if r.status == "timeout" else f"error: {r.error}", "usable": False,
                                    "cost": math.inf, "params": {}}
        rows.append(StartRow(i, {c.name: c.value(p) for c in lay.columns}, out["status"], out["cost"], [],
                             r.seconds, out["params"] if out["usable"] else {}))
        if stream is not None:
            print(f"start {i + 1}/{starts}: " + ", ".join(f"{k}={v:.3g}" for k, v in rows[-1].start.items()) +
                  f" -> misfit {out['cost']:.6g} (decimated; the first fit: {ref_cost:.6g}), {out['status']}, "
                  f"{r.seconds:.1f} s", file=stream, flush=True)
    good = [r for r in rows[1:] if r.params]
    best = first
    if good:
        win = min(good, key=lambda r: r.cost)
        # a spread start that beats the first fit by more than noise (2 N dcost > 1) is refined at full rate
        N = sum(len(c) for c in coarse)
        if 2 * N * (ref_cost - win.cost) > 1.0:
            cand = output_error_fit(experiments, first.layout.rebase(ParameterSet("slave", win.params)),
                                    offset=kw["offset"], abs_eps=kw["abs_eps"], passive=kw["passive"],
                                    x0_rest=kw["x0_rest"], priors=kw["priors"],
                                    max_iter=fit_kw.get("max_iter", 300), label="global phase, full rate",
                                    hessian="gauss-newton")
            if cand.success and cand.extra["data_cost"] < first.extra["data_cost"]:
                from .quality import fit_quality

                cand.notes = list(first.notes)
                cand.extra.update({k: v for k, v in first.extra.items() if k not in cand.extra})
                cand.extra["quality"] = fit_quality(cand)
                cand.stages = first.stages + cand.stages
                best = cand
    best.notes.append(f"multi-start: {len(good)} of {starts - 1} spread starts converged (within a factor "
                      f"{spread:g} of the data-based fit, each bounded to {START_MAX_ITER} iterations and "
                      f"{timeout:g} s); " + ("a spread start was better and is kept" if best is not first else
                                             "the data-based fit is kept (no spread start was better)"))
    best.extra["multistart"] = [dict(r.__dict__) for r in rows]
    return best, rows


def linear_fit(experiments: Sequence[Experiment], init: ParameterSet, starts: int = 1,
               fix: Mapping[str, float] | None = None, stream=None,
               **fit_kw) -> tuple[FitResult, list[StartRow]]:
    """The best slave **without hysteresis**, M2 q'' + B2 q' + K2 q = K' v ((5) with F = 0),
    fitted like the LuGre slave (:func:`multistart_fit` with :data:`LINEAR_FIX`).

    Parameters
    ----------
    experiments : sequence of Experiment
        The records.
    init : ParameterSet
        Start values (its Fs, Fc, v_st held: they act through sigma0 z ~ 0).
    starts : int, optional
        Starts of the global phase (1: the data-based fit only).
    fix : mapping, optional
        Further held parameters [their units].
    stream : file, optional
        One line per start.
    **fit_kw
        Passed to :func:`multistart_fit`.
    """
    # Fs and the Stribeck curve act only through sigma0*z, which is ~0: hold them (measured: left
    # free, the flat direction made IPOPT stall from the paper's start)
    fx = {**LINEAR_FIX, "Fs": init["Fs"], "Fc": init["Fc"], "v_st": init["v_st"], **dict(fix or {})}
    base = init.replace(**fx)
    if base["B2"] <= 0:
        base = base.replace(B2=1e3)
    return multistart_fit(experiments, base, starts, fix=fx, stream=stream, **fit_kw)


def rescale(res: FitResult, rep: dict, name: str, value: float) -> float:
    """Multiply every force-scale parameter of a slave fit by one factor c so that ``name``
    becomes ``value``; the output is unchanged ((5)-(6) are homogeneous in M2, B2, K2, K',
    sigma0, sigma1, sigma2, Fc, Fs: p and c*p give the same v -> q).

    Used when a fit held M2 and let K2 float (a sine record does not fix the force scale): the
    answer is brought back to the datasheet stiffness, e.g. ``--rescale K2=3e5``.  Standard
    deviations and intervals scale along (their relative size is unchanged).  ``res.params``
    and ``rep`` (from :func:`telemicro_id.identifiability.analyse`) are changed in place;
    returns c.

    Parameters
    ----------
    res : FitResult
        A slave fit.
    rep : dict
        Its identifiability report.
    name : str
        A force-scale parameter.
    value : float
        Its value after the rescaling [its unit].
    """
    if res.model != "slave":
        raise ParameterError("--rescale applies to slave fits (the force scale of (5)-(6))")
    if name not in SLAVE_FORCE_SCALE:
        raise ParameterError(f"--rescale {name}: expected one of {list(SLAVE_FORCE_SCALE)}")
    if not (value > 0) or res.params[name] <= 0:
        raise ParameterError(f"--rescale {name}={value:g}: both the value and the fitted {name} must be > 0")
    c = float(value) / res.params[name]
    res.params = res.params.replace(**{n: res.params[n] * c for n in SLAVE_FORCE_SCALE})
    for n in SLAVE_FORCE_SCALE:
        a = rep["parameters"][n]
        if a.get("std") is not None:
            a["std"] *= c
        if a.get("ci95") is not None:
            a["ci95"] = [x * c for x in a["ci95"]]
        if a.get("fixed"):
            a["status"] += f" (held in the fit, then scaled by {c:.6g})"
    for col in rep["columns"]:
        if set(col["name"].split("+")) <= set(SLAVE_FORCE_SCALE):
            col["value"] *= c
            col["std"] *= c
            if col.get("ci95") is not None:
                col["ci95"] = [x * c for x in col["ci95"]]
            for n in col["name"].split("+"):
                if rep["parameters"][n]["status"].startswith("only"):
                    rep["parameters"][n]["status"] = (f"only {col['name']} is identifiable "
                                                      f"({col['value']:.6g} ± {col['std']:.2g})")
    res.notes.append(f"rescaled: every force-scale parameter ({', '.join(SLAVE_FORCE_SCALE)}) multiplied by "
                     f"{c:.6g} so that {name} = {value:g} (the output is unchanged; only their ratios are "
                     "identifiable from a v -> q record)")
    return c
