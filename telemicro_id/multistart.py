"""Multi-start output-error fits, the best linear comparison model, and the harmonic floors
that bound what the slave model (5)-(6) can reach on a sine record.

* :func:`lugre_starts` -- start values spread log-uniformly (Halton points) over a box of the
  LuGre (and damping) parameters; start 0 is the given start itself;
* :func:`multistart_fit` -- :func:`telemicro_id.estimation.fit` from each start, the lowest
  cost **on the fitted data** wins (the validation part is never looked at);
* :func:`linear_fit` -- the slave without hysteresis (sigma0 -> 0, sigma1 = sigma2 = 0:
  M2 q'' + B2 q' + K2 q = K' v), fitted the same way (same records, offset, K2), from several
  B2 starts;
* :func:`harmonic_floor` -- the least-squares NRMSE of the best periodic output made of chosen
  harmonics of the input's frequency.  On a pure sine input (offset + sine) any linear model
  reaches at best the floor of harmonic 1, and the LuGre slave (5)-(6) at best that of the odd
  harmonics (the symmetry argument is in its docstring).
"""
from __future__ import annotations

import math
import multiprocessing as mp
import time
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from .estimation import SLAVE_FORCE_SCALE, FitError, FitResult, fit
from .experiments import Experiment
from .parameters import ParameterError, ParameterSet
from .simulate import nrmse, simulate_experiment

__all__ = ["START_BOX", "lugre_starts", "multistart_fit", "linear_fit", "LINEAR_FIX",
           "harmonic_floor", "input_frequency", "periodic_share", "StartRow", "scale_gain", "rescale"]

#: Log-uniform box of the starts [unit of each parameter]; ``v_st`` spans the 1 Hz loop's
#: velocities (peak |q2dot| ~ 1.4e-4 m/s on the piezo-dbo record), ``B2`` stands for B2+sigma2.
START_BOX: dict[str, tuple[float, float]] = {
    "sigma0": (1e3, 1e7), "Fs": (0.3, 100.0), "sigma1": (10.0, 1e5), "B2": (1.0, 1e5),
    "v_st": (1e-5, 1e-3), "Fc": (0.1, 100.0),
}

#: The linear slave (no hysteresis): sigma0 -> 0 (log scale needs > 0), sigma1 = sigma2 = 0.
LINEAR_FIX = {"sigma0": 1e-12, "sigma1": 0.0, "sigma2": 0.0}


def _halton(n: int, dim: int) -> np.ndarray:
    """First ``n`` points of the (unscrambled, deterministic) Halton sequence in [0, 1)^dim."""
    primes = [2, 3, 5, 7, 11, 13, 17, 19][:dim]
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


def lugre_starts(init: ParameterSet, n: int, vary: Sequence[str],
                 box: Mapping[str, tuple[float, float]] | None = None) -> list[ParameterSet]:
    """``n`` start values: ``init`` first, then Halton points log-uniform in ``box``.

    Parameters
    ----------
    init : ParameterSet
        Slave start (paper Tables II-III or a previous fit); parameters not in ``vary`` keep
        their value.  ``B2`` in ``vary`` sets B2+sigma2 (the split of ``init`` kept, (5)-(6)).
    n : int
        Number of starts (>= 1).
    vary : sequence of str
        Names from :data:`START_BOX` to spread.
    """
    if n < 1:
        raise ParameterError(f"--starts {n}: need at least 1 start")
    box = dict(START_BOX, **(box or {}))
    bad = [v for v in vary if v not in box]
    if bad:
        raise ParameterError(f"cannot spread start values of {bad}: choose from {sorted(box)}")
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


def scale_gain(params: ParameterSet, experiments: Sequence[Experiment]) -> ParameterSet:
    """K' scaled so that the simulated stroke (peak to peak) matches the measured one.

    A start whose LuGre forces (Fs, sigma0) differ by decades from the paper's would otherwise
    begin far from the record's amplitude; (5) is linear in K' v, so one factor is a good start."""
    ratio = []
    for e in experiments:
        y_hat = simulate_experiment(params, e)
        if np.ptp(y_hat) > 0:
            ratio.append(np.ptp(e.measurement) / np.ptp(y_hat))
    if not ratio:
        return params
    return params.replace(K_prime=params["K_prime"] * float(np.median(ratio)))


@dataclass
class StartRow:
    """One start of a multi-start fit and its outcome."""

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
        y_hat = simulate_experiment(res.params, e, x0=res.x0(i), offset=res.offsets[i])
        out.append(nrmse(e.measurement, y_hat))
    return out


def _fit_summary(experiments, init, fix, fit_kw) -> dict:
    """One fit, reduced to what a parent process needs (picklable)."""
    try:
        res = fit(experiments, "slave", init, fix=fix, **fit_kw)
        status = res.status
    except FitError as exc:
        res = exc.result
        status = f"failed: {res.status if res is not None else exc}"
    except (RuntimeError, ValueError) as exc:  # a start the solver cannot even begin from
        return {"status": f"error: {exc}", "success": False, "cost": math.inf, "params": {}, "nrmse": [math.nan]}
    if res is None:
        return {"status": status, "success": False, "cost": math.inf, "params": {}, "nrmse": [math.nan]}
    return {"status": status, "success": bool(res.success), "cost": float(res.cost),
            "params": dict(res.params), "nrmse": _fitted_nrmse(res)}


def _child(conn, experiments, init, fix, fit_kw):  # pragma: no cover - runs in a forked process
    try:
        conn.send(_fit_summary(experiments, init, fix, fit_kw))
    finally:
        conn.close()


def _fit_with_timeout(experiments, init, fix, fit_kw, timeout: float | None) -> dict:
    """``_fit_summary`` in a forked child that is ended after ``timeout`` seconds.

    Measured on the piezo-dbo record: from some starts IPOPT's inertia correction with the
    exact Hessian stalls MUMPS inside one iteration (no callback returns, so the stage's own
    time limit cannot act); the Gauss-Newton Hessian does not stall but fails from most starts
    (large residuals).  A child process bounds the stall."""
    if timeout is None:
        return _fit_summary(experiments, init, fix, fit_kw)
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, experiments, init, fix, fit_kw), daemon=True)
    proc.start()
    child.close()
    out = None
    if parent.poll(timeout):
        try:
            out = parent.recv()
        except EOFError:
            out = None
    proc.join(1.0)
    if proc.is_alive():
        proc.kill()
        proc.join()
    if out is None:
        out = {"status": f"stopped after {timeout:g} s (solver stalled)" if proc.exitcode in (None, -9)
               else f"error: worker exited with {proc.exitcode}",
               "success": False, "cost": math.inf, "params": {}, "nrmse": [math.nan]}
    return out


def multistart_fit(experiments: Sequence[Experiment], init: ParameterSet, starts: int = 16,
                   vary: Sequence[str] | None = None, fix: Mapping[str, float] | None = None,
                   stream=None, box: Mapping[str, tuple[float, float]] | None = None,
                   timeout: float | None = 60.0, **fit_kw) -> tuple[FitResult, list[StartRow]]:
    """:func:`telemicro_id.estimation.fit` of the slave (5)-(6) from ``starts`` start values;
    the lowest final cost on ``experiments`` wins, and is refitted from its answer in this
    process to give the full :class:`FitResult` (report, intervals).

    Parameters
    ----------
    experiments : sequence of Experiment
        The records fitted (e.g. the fit segment only; nothing else is looked at).
    init : ParameterSet
        Start 0, and the values of every parameter not spread.
    starts : int
        Number of starts.
    vary : sequence of str, optional
        Parameters to spread (default: sigma0, Fs, sigma1, B2 (+sigma2) when not in ``fix``;
        also ``v_st`` and ``Fc`` with ``stribeck="free"``).
    fix : mapping, optional
        Held parameters (as for ``fit``); never spread.
    stream : file, optional
        One line per start (IPOPT's own lines are not printed).
    timeout : float or None
        Seconds allowed to one start (run in a forked child); None: in process, unbounded.
    **fit_kw
        Passed to ``fit`` (``offset``, ``stribeck``, ``bounds``, ``hessian``, ``max_iter``...).

    Returns
    -------
    (FitResult, list of StartRow)
        The best fit and the table of all starts.

    Raises
    ------
    FitError
        When no start converges (``err.result``: None).
    """
    fix = dict(fix or {})
    fit_kw.pop("stream", None)
    if vary is None:
        vary = ["sigma0", "Fs", "sigma1", "B2"]
        if fit_kw.get("stribeck") == "free":
            vary += ["v_st", "Fc"]
    vary = [v for v in vary if v not in fix]
    rows: list[StartRow] = []
    points = lugre_starts(init, starts, vary, box)
    for i, p0 in enumerate(points):
        p0 = scale_gain(p0.replace(**fix) if fix else p0, experiments)
        t0 = time.perf_counter()
        # start 0 may take fit's equation-error start; the spread starts are taken as given
        # (otherwise each would be replaced by the same data-based start)
        kw = dict(fit_kw, start=fit_kw.get("start", "auto") if i == 0 else "init")
        out = _fit_with_timeout(experiments, p0, fix, kw, timeout)
        row = StartRow(i, {n: p0[n] for n in vary + ["K_prime"]}, out["status"], out["cost"],
                       out["nrmse"], time.perf_counter() - t0, out["params"] if out["success"] else {})
        rows.append(row)
        if stream is not None:
            ok = [r for r in rows if r.params]
            mark = " *" if row.params and min(ok, key=lambda r: r.cost) is row else ""
            err = "n/a" if not row.params else f"{100 * float(np.mean(row.nrmse)):.4f} %"
            print(f"start {i + 1}/{len(points)}: " + ", ".join(f"{n}={p0[n]:.3g}" for n in vary) +
                  f" -> NRMSE {err}, cost {row.cost:.6g}, {row.status}, {row.seconds:.1f} s{mark}",
                  file=stream, flush=True)
    good = [r for r in rows if r.params]
    if not good:
        raise FitError(f"none of the {len(points)} starts converged", None)
    win = min(good, key=lambda r: r.cost)
    best = fit(experiments, "slave", ParameterSet("slave", win.params, "multi-start"), fix=fix,
               **dict(fit_kw, start="init"))
    best.notes.append(f"multi-start: best of {len(points)} starts (start {win.index + 1}; "
                      f"{', '.join(vary)} spread log-uniformly; {len(good)} converged), chosen by the "
                      "cost on the fitted data, refitted from its answer")
    best.extra["multistart"] = [{k: v for k, v in r.__dict__.items()} for r in rows]
    return best, rows


def linear_fit(experiments: Sequence[Experiment], init: ParameterSet, starts: int = 4,
               fix: Mapping[str, float] | None = None, stream=None,
               **fit_kw) -> tuple[FitResult, list[StartRow]]:
    """The best slave **without hysteresis**, M2 q'' + B2 q' + K2 q = K' v ((5) with F = 0),
    fitted like the LuGre slave: ``multistart_fit`` with :data:`LINEAR_FIX` and B2 spread."""
    # Fs and the Stribeck curve act only through sigma0*z, which is ~0: hold them (measured: left
    # free, the flat direction made IPOPT stall from the paper's start)
    fx = {**LINEAR_FIX, "Fs": init["Fs"], "Fc": init["Fc"], "v_st": init["v_st"], **dict(fix or {})}
    base = init.replace(**fx)
    if base["B2"] <= 0:
        base = base.replace(B2=1e3)
    return multistart_fit(experiments, base, starts, vary=["B2"], fix=fx, stream=stream, **fit_kw)


def input_frequency(exp: Experiment) -> float:
    """Frequency [Hz] of a sine input: the peak of the voltage's spectrum, refined by a
    bounded scalar least-squares sine fit around it (to 1e-9 Hz)."""
    from scipy.optimize import minimize_scalar

    v = exp.voltage - exp.voltage.mean()
    if np.ptp(v) == 0:
        raise ParameterError(f"{exp.path or exp.name}: constant voltage, no input frequency")
    f = np.fft.rfftfreq(len(v), exp.sample_time)
    k = int(np.argmax(np.abs(np.fft.rfft(v))[1:])) + 1
    t = exp.time

    def misfit(fr):
        A = np.column_stack([np.ones_like(t), np.sin(2 * np.pi * fr * t), np.cos(2 * np.pi * fr * t)])
        c, *_ = np.linalg.lstsq(A, exp.voltage, rcond=None)
        return float(np.sum((A @ c - exp.voltage) ** 2))
    lo, hi = f[max(k - 1, 1)], f[min(k + 1, len(f) - 1)]
    return float(minimize_scalar(misfit, bounds=(lo, hi), method="bounded",
                                 options={"xatol": 1e-9}).x)


def harmonic_floor(exp: Experiment, harmonics: Sequence[int], window: tuple[float, float] | None = None,
                   frequency: float | None = None) -> float:
    """Smallest NRMSE of ``offset + sum_h (a_h sin + b_h cos)(2 pi h f t)`` on ``window``.

    A lower bound for every model whose periodic response to the record's sine contains only
    ``harmonics``: with ``[1]`` every linear time-invariant model (of any order); with the
    odd harmonics the LuGre slave (5)-(6): (5)-(6) are odd in (q, z, v) and F depends on q
    only through q2dot, so the response to ``v0 + a sin(wt)`` is a constant plus a
    half-wave-antisymmetric part, q~(t + T/2) = -q~(t), which has odd harmonics only.
    """
    f = frequency if frequency is not None else input_frequency(exp)
    m = np.ones(len(exp), bool) if window is None else (exp.time >= window[0]) & (exp.time < window[1])
    if m.sum() < 2 * len(harmonics) + 2:
        raise ParameterError(f"{exp.path or exp.name}: window {window} holds too few samples")
    t, y = exp.time[m], exp.measurement[m]
    cols = [np.ones_like(t)]
    for h in harmonics:
        cols += [np.sin(2 * np.pi * h * f * t), np.cos(2 * np.pi * h * f * t)]
    A = np.column_stack(cols)
    c, *_ = np.linalg.lstsq(A, y, rcond=None)
    return nrmse(y, A @ c)


def periodic_share(exp: Experiment, residual: np.ndarray, harmonics: int = 20) -> tuple[float, float] | None:
    """Share of a residual's power at harmonics of a sine input: ``(all harmonics, even ones)``.

    None when the input is not a sine (its voltage is not within 10 % rms of one sinusoid):
    a residual that repeats with the input is a model error the structure cannot remove,
    and its even part is what the odd model (5)-(6) cannot produce (see :func:`harmonic_floor`)."""
    v = exp.voltage - exp.voltage.mean()
    if len(v) < 8 or np.ptp(v) == 0:
        return None
    f = input_frequency(exp)
    t = exp.time
    A1 = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t)])
    c, *_ = np.linalg.lstsq(A1, v, rcond=None)
    if np.linalg.norm(v - A1 @ c) > 0.1 * np.linalg.norm(v) or f * exp.duration < 2:
        return None
    r = np.asarray(residual, float) - np.mean(residual)
    den = float(r @ r)
    if den == 0:
        return None

    def share(hs):
        A = np.column_stack([g(2 * np.pi * h * f * t) for h in hs for g in (np.sin, np.cos)])
        c, *_ = np.linalg.lstsq(A, r, rcond=None)
        return float(np.sum((A @ c) ** 2)) / den
    return share(range(1, harmonics + 1)), share(range(2, harmonics + 1, 2))


def rescale(res: FitResult, rep: dict, name: str, value: float) -> float:
    """Multiply every force-scale parameter of a slave fit by one factor c so that ``name``
    becomes ``value``; the output is unchanged ((5)-(6) are homogeneous in M2, B2, K2, K',
    sigma0, sigma1, sigma2, Fc, Fs: p and c*p give the same v -> q).

    Used when a fit held M2 and let K2 float (a sine record does not fix the force scale): the
    answer is brought back to the datasheet stiffness, e.g. ``--rescale K2=3e5``.  Standard
    deviations and intervals scale along (their relative size is unchanged).  ``res.params``
    and ``rep`` (from :func:`telemicro_id.identifiability.analyse`) are changed in place;
    returns c."""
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
