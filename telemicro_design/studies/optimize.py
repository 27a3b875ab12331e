"""Constrained design optimisation: the controller and flywheel values that track the scenario
best with every check of the gate kept (docs/studies.md).

minimise    J(z) = objective of the scenario (:data:`OBJECTIVES`) of the design with
            v_i = v0_i * exp(z_i) for each varied key (log scale: gains span decades)
subject to  every check of :func:`telemicro_design.passivity.all_checks`, with the identified and
            the believed parameters (and, robust, with each believed-parameter sample):
            margin / max(|lhs|, |rhs|) >= :data:`MARGIN_TOL`;
            |z_i| <= log(range_factor).

The method is COBYQA (SciPy; Powell's derivative-free trust-region method with linear models
of the objective and constraints), not IPOPT through the simulation: the scenario's objective is
not smooth in the design -- the voltage saturation, the flywheel switches g(x)x = min(1, |x|/f_o),
the regions C1/C2 (41), (47), the wall max(0, q2 - x_w) and |q2'| of the LuGre model make it
piecewise, and its finite-difference slopes do not settle as the step shrinks
(``benchmarks/bench_optimize.py`` measures it).  The gate's checks are closed-form and cheap;
each objective value is one closed-loop run (compiled to C), or one per sample when robust, run
on an executor of :mod:`telemicro_contract.executors`.

The answer is the best *evaluated* design that passes the whole gate (:func:`check_design`), so
it is a design file that passes ``telemicro-design check``, never an extrapolation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from telemicro_contract.errors import InputError, SolverError

from ..closed_loop import believed_samples, simulate
from ..design import Design
from ..energy import summarize
from ..passivity import all_checks, check_design
from .keys import key_value, resolve_key, with_values

__all__ = ["OBJECTIVES", "MARGIN_TOL", "OptimizeError", "OptimizeResult", "objective_value", "optimize_design"]

#: Objectives: a metric of :func:`telemicro_design.energy.summarize`, or ``tracking`` = position
#: error rms / its start value + force error rms in contact / its start value.
OBJECTIVES = ("position_error_rms", "position_error_max", "force_error_rms", "tracking")
#: Smallest relative margin every check must keep (strict inequalities of the paper included).
MARGIN_TOL = 1e-6
#: Objective of a run that diverged (times the start's objective).
UNSTABLE_PENALTY = 1e3


class OptimizeError(InputError):
    """Bad optimisation request (key, objective, start value); the message names it and the fix."""


def _metrics(task) -> dict:
    """Position and force error metrics of one run (executor task: ``(design, duration)``)."""
    design, duration = task
    try:
        s = summarize(simulate(design, duration=duration, jit=True))
    except RuntimeError as exc:
        if "non-finite" not in str(exc):
            raise
        return {"unstable": True}
    return {k: s[k] for k in ("position_error_rms", "position_error_max", "force_error_rms")}


def objective_value(metrics: list, objective: str, reference: dict | None = None) -> float:
    """The objective of a list of runs' metrics (their mean; ``inf`` when one diverged).

    Parameters
    ----------
    metrics : list of dict
        From the runs (one per believed sample).
    objective : str
        One of :data:`OBJECTIVES`.
    reference : dict, optional
        ``{"position_error_rms", "force_error_rms"}`` of the start, for ``tracking``.

    Returns
    -------
    float
    """
    vals = []
    for m in metrics:
        if m.get("unstable"):
            return math.inf
        if objective == "tracking":
            f = m["force_error_rms"]
            v = m["position_error_rms"] / reference["position_error_rms"]
            if f is not None and reference.get("force_error_rms"):
                v += f / reference["force_error_rms"]
        else:
            v = m[objective]
            if v is None:
                raise OptimizeError(f"--objective {objective}: the scenario has no contact, so there is no "
                                    "force error: lengthen [scenario] duration or choose position_error_rms")
        vals.append(float(v))
    return float(np.mean(vals))


@dataclass
class OptimizeResult:
    """What :func:`optimize_design` found.

    Attributes
    ----------
    design : Design
        The best evaluated design that passes the gate (the start when none improved on it).
    start_objective, objective : float
        The objective of the start and of ``design``.
    start_passes : bool
        Whether the start passes the gate.
    values : dict
        ``{key: (start value, optimised value)}``.
    evaluations : int
        Objective evaluations (closed-loop runs = evaluations x samples).
    history : list of dict
        Every evaluation: ``{"z", "objective", "feasible"}``.
    method : str
    message : str
        The optimiser's final message.
    tightest : str
        The binding check of the result (``id/parameters``, its relative margin).
    """

    design: Design
    start_objective: float
    objective: float
    start_passes: bool
    values: dict
    evaluations: int
    history: list = field(default_factory=list)
    method: str = "COBYQA"
    message: str = ""
    tightest: str = ""

    @property
    def improvement(self) -> float:
        """start objective / final objective (> 1: better)."""
        return self.start_objective / self.objective if self.objective > 0 else math.inf


def _relative_margins(designs: list) -> np.ndarray:
    out = []
    for d in designs:
        for c in all_checks(d):
            r = c.margin / max(abs(c.lhs), abs(c.rhs), 1e-300) if math.isfinite(c.margin) else -1.0
            out.append(r - MARGIN_TOL)
    return np.array(out)


def optimize_design(design: Design, vary, objective: str = "position_error_rms", robust: int = 0,
                    spread: float = 0.3, seed: int = 0, executor=None, max_evals: int = 120,
                    range_factor: float = 10.0, duration: float | None = None, stream=None) -> OptimizeResult:
    """Minimise ``objective`` over the ``vary`` keys subject to every gate check (module docstring).

    Parameters
    ----------
    design : Design
        The start (it may fail the gate: the constraints pull it back).
    vary : sequence of str
        Design keys (``Kp`` or ``controller.Kp``); their start values must be > 0.
    objective : str, optional
        One of :data:`OBJECTIVES`.
    robust : int, optional
        0: the design's own believed values; N > 0: the mean objective over N believed-parameter
        samples (:func:`telemicro_design.closed_loop.believed_samples`, log-normal with ``spread``)
        and every gate check with each of them.
    spread : float, optional
        Log-normal spread of the samples.
    seed : int, optional
        Seed of the samples.
    executor : telemicro_contract.executors.Executor, optional
        Runs the samples of one evaluation (default: in this process).
    max_evals : int, optional
        Objective evaluations at most.
    range_factor : float, optional
        Each value stays within [start / range_factor, start * range_factor].
    duration : float, optional
        Seconds of the scenario per run [s] (default: the design's).
    stream : file, optional
        One line per evaluation.

    Returns
    -------
    OptimizeResult
    """
    from scipy.optimize import Bounds, NonlinearConstraint, minimize

    from telemicro_contract.executors import SerialExecutor

    if objective not in OBJECTIVES:
        raise OptimizeError(f"--objective {objective!r} is unknown: choose one of {list(OBJECTIVES)}")
    keys = [resolve_key(k.strip(), "--vary", OptimizeError) for k in vary if k.strip()]
    if not keys:
        raise OptimizeError("--vary names no key: give e.g. --vary Kp,Kv")
    if len(set(keys)) != len(keys):
        raise OptimizeError(f"--vary names a key twice: {keys}")
    x0 = []
    for k in keys:
        v = key_value(design, k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
            raise OptimizeError(f"--vary {k}: the start value {v!r} is not a positive number; the search is in "
                                "log scale around it: set a positive start in the design file")
        x0.append(float(v))
    if not (range_factor > 1.0 and math.isfinite(range_factor)):
        raise OptimizeError(f"--range {range_factor}: must be a finite factor > 1")
    if int(max_evals) < 2 * len(keys) + 2:
        raise OptimizeError(f"--max-evals {max_evals}: COBYQA needs at least {2 * len(keys) + 2} "
                            f"evaluations for {len(keys)} key(s)")
    executor = executor or SerialExecutor()
    believed = believed_samples(design, robust, spread=spread, seed=seed) if robust else [None]
    x0 = np.array(x0)

    def at(z) -> Design:
        return with_values(design, {k: float(v) for k, v in zip(keys, x0 * np.exp(z))})

    def runs(d: Design) -> list:
        return [d if b is None else d.replace(believed=b) for b in believed]

    def metrics(d: Design) -> list:
        res = executor.map(_metrics, [(r, duration) for r in runs(d)])
        bad = [r for r in res if not r.ok]
        if bad:
            raise SolverError(f"optimize: a closed-loop run failed: {bad[0].error}")
        return [r.value for r in res]

    z0 = np.zeros(len(keys))
    start = design
    m0 = metrics(start)
    reference = {k: float(np.mean([m[k] for m in m0 if m.get(k) is not None] or [math.nan]))
                 for k in ("position_error_rms", "force_error_rms")}
    if not math.isfinite(reference["position_error_rms"]):
        raise SolverError("optimize: the start design's closed loop diverges; start from a stable design")
    J0 = objective_value(m0, objective, reference)
    history = [{"z": z0.tolist(), "objective": J0, "feasible": bool(np.all(_relative_margins(runs(start)) >= 0))}]
    cache = {tuple(z0): J0}

    def fun(z):
        key = tuple(np.round(z, 15))
        if key not in cache:
            d = at(z)
            J = objective_value(metrics(d), objective, reference)
            J = J if math.isfinite(J) else UNSTABLE_PENALTY * J0
            cache[key] = J
            feas = bool(np.all(_relative_margins(runs(d)) >= 0))
            history.append({"z": list(map(float, z)), "objective": J, "feasible": feas})
            if stream is not None:
                vals = ", ".join(f"{k.split('.')[-1]}={v:.5g}" for k, v in zip(keys, x0 * np.exp(z)))
                print(f"eval {len(history) - 1}: {vals} -> {objective} {J:.6g}{'' if feas else ' (infeasible)'}",
                      file=stream, flush=True)
        return cache[key]

    def cons(z):
        return _relative_margins(runs(at(z)))

    lim = math.log(range_factor)
    res = minimize(fun, z0, method="COBYQA", bounds=Bounds(-lim * np.ones(len(keys)), lim * np.ones(len(keys))),
                   constraints=[NonlinearConstraint(cons, 0.0, np.inf)],
                   options={"maxfev": int(max_evals), "initial_tr_radius": 0.5, "final_tr_radius": 1e-3})
    start_passes = check_design(start, suggest=False).passed
    best = None
    for h in sorted(history, key=lambda h: h["objective"]):
        if not h["feasible"]:
            continue
        cand = at(np.array(h["z"]))
        if all(check_design(r, suggest=False).passed for r in runs(cand)):
            best = (cand, h)
            break
    if best is None:
        raise SolverError(f"optimize: none of the {len(history)} evaluated designs passes every check of the "
                          f"gate ({res.message}); widen --range or vary other keys")
    final, h = best
    checks = [c for r in runs(final) for c in all_checks(r)]
    tight = min(checks, key=lambda c: c.margin / max(abs(c.lhs), abs(c.rhs), 1e-300))
    rel = tight.margin / max(abs(tight.lhs), abs(tight.rhs), 1e-300)
    return OptimizeResult(
        design=final, start_objective=J0, objective=h["objective"], start_passes=start_passes,
        values={k: (float(a), float(b)) for k, a, b in zip(keys, x0, x0 * np.exp(np.array(h["z"])))},
        evaluations=len(history), history=history, message=str(res.message),
        tightest=f"{tight.id}/{tight.parameters} (relative margin {rel:.3g})")
