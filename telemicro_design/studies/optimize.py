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

__all__ = ["OBJECTIVES", "MARGIN_TOL", "OptimizeError", "OptimizeResult", "Problem", "objective_value",
           "optimize_design"]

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


@dataclass
class Problem:
    """The optimisation problem in log coordinates z (picklable: one local search is a task).

    Attributes
    ----------
    design : Design
        The start.
    keys : list of str
        Varied dotted keys.
    x0 : numpy.ndarray
        Their start values.
    believed : list
        Believed-parameter sets of the robust samples (``[None]``: the design's own).
    objective : str
    duration : float or None
        Seconds of the scenario per run [s] (None: the design's).
    reference : dict
        Start metrics for the ``tracking`` objective.
    J0 : float
        The start's objective.
    limit : float
        |z_i| <= limit = log(range factor).
    verbose : bool
        Print one line per evaluation.
    """

    design: Design
    keys: list
    x0: np.ndarray
    believed: list
    objective: str
    duration: float | None
    reference: dict = field(default_factory=dict)
    J0: float = math.nan
    limit: float = math.log(10.0)
    verbose: bool = False

    def at(self, z) -> Design:
        """The design at z (v = x0 * exp(z)).

        Parameters
        ----------
        z : array_like
            Log coordinates log(v / v0), one per key [-].
        """
        return with_values(self.design, {k: float(v) for k, v in zip(self.keys, self.x0 * np.exp(z))})

    def runs(self, d: Design) -> list:
        """``d`` with each robust sample's believed values (or ``[d]``).

        Parameters
        ----------
        d : Design
        """
        return [d if b is None else d.replace(believed=b) for b in self.believed]

    def metrics(self, d: Design) -> list:
        """The runs' metrics, in this process.

        Parameters
        ----------
        d : Design
        """
        return [_metrics((r, self.duration)) for r in self.runs(d)]

    def margins(self, z) -> np.ndarray:
        """Relative margins minus :data:`MARGIN_TOL` of every check of every run (>= 0: feasible).

        Parameters
        ----------
        z : array_like
            Log coordinates log(v / v0), one per key [-].
        """
        return _relative_margins(self.runs(self.at(z)))


def _local_search(task: tuple) -> dict:
    """One local search from ``z_start`` (an executor task): ``{"history", "message"}``.

    Parameters
    ----------
    task : tuple
        ``(problem, z_start, method, max_evals)``; method ``"COBYQA"`` or ``"SLSQP"`` (gradient-based
        with finite differences, the comparison of benchmarks/bench_optimize.py).
    """
    from scipy.optimize import Bounds, NonlinearConstraint, minimize

    pb, z_start, method, max_evals = task
    history: list = []
    cache: dict = {}

    def fun(z):
        key = tuple(np.round(z, 15))
        if key not in cache:
            d = pb.at(z)
            J = objective_value(pb.metrics(d), pb.objective, pb.reference)
            J = J if math.isfinite(J) else UNSTABLE_PENALTY * pb.J0
            cache[key] = J
            feas = bool(np.all(_relative_margins(pb.runs(d)) >= 0))
            history.append({"z": list(map(float, z)), "objective": J, "feasible": feas})
            if pb.verbose:
                vals = ", ".join(f"{k.split('.')[-1]}={v:.5g}" for k, v in zip(pb.keys, pb.x0 * np.exp(z)))
                print(f"eval {len(history)}: {vals} -> {pb.objective} {J:.6g}{'' if feas else ' (infeasible)'}",
                      flush=True)
        return cache[key] / pb.J0  # order one for the optimiser (a rms error is ~1e-7 m)

    n = len(pb.keys)
    bounds = Bounds(-pb.limit * np.ones(n), pb.limit * np.ones(n))
    cons = [NonlinearConstraint(pb.margins, 0.0, np.inf)]
    if method == "COBYQA":
        res = minimize(fun, z_start, method="COBYQA", bounds=bounds, constraints=cons,
                       options={"maxfev": int(max_evals), "initial_tr_radius": 1.0, "final_tr_radius": 1e-4})
    else:
        res = minimize(fun, z_start, method="SLSQP", bounds=bounds,
                       constraints=[{"type": "ineq", "fun": pb.margins}],
                       options={"maxiter": int(max_evals), "ftol": 1e-12})
    return {"history": history, "message": str(res.message)}


def optimize_design(design: Design, vary, objective: str = "position_error_rms", robust: int = 0,
                    spread: float = 0.3, seed: int = 0, executor=None, max_evals: int = 120,
                    range_factor: float = 10.0, duration: float | None = None, starts: int = 1,
                    method: str = "COBYQA", verbose: bool = False) -> OptimizeResult:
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
        Seed of the samples and of the extra starts.
    executor : telemicro_contract.executors.Executor, optional
        Runs the local searches, one task per start (default: in this process).
    max_evals : int, optional
        Objective evaluations of one local search at most.
    range_factor : float, optional
        Each value stays within [start / range_factor, start * range_factor].
    duration : float, optional
        Seconds of the scenario per run [s] (default: the design's).
    starts : int, optional
        Local searches: from the design, and ``starts - 1`` from Latin-hypercube points of the box
        (a local method finds a local optimum; the best passing design of all wins).
    method : {"COBYQA", "SLSQP"}, optional
        Derivative-free (default) or gradient-based with finite differences (for comparison).
    verbose : bool, optional
        One line per evaluation on stdout.

    Returns
    -------
    OptimizeResult
    """
    from scipy.stats import qmc

    from telemicro_contract.executors import SerialExecutor

    if objective not in OBJECTIVES:
        raise OptimizeError(f"--objective {objective!r} is unknown: choose one of {list(OBJECTIVES)}")
    if method not in ("COBYQA", "SLSQP"):
        raise OptimizeError(f"method {method!r}: choose COBYQA or SLSQP")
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
    if int(starts) < 1:
        raise OptimizeError(f"--starts {starts}: need at least 1")
    executor = executor or SerialExecutor()
    believed = believed_samples(design, robust, spread=spread, seed=seed) if robust else [None]
    pb = Problem(design, keys, np.array(x0), believed, objective, duration, limit=math.log(range_factor),
                 verbose=verbose)
    m0 = pb.metrics(design)
    if any(m.get("unstable") for m in m0):
        raise SolverError("optimize: the start design's closed loop diverges; start from a stable design")
    pb.reference = {k: float(np.mean([m[k] for m in m0 if m.get(k) is not None] or [math.nan]))
                    for k in ("position_error_rms", "force_error_rms")}
    pb.J0 = J0 = objective_value(m0, objective, pb.reference)
    z0 = np.zeros(len(keys))
    history = [{"z": z0.tolist(), "objective": J0, "feasible": bool(np.all(pb.margins(z0) >= 0)), "start": 0}]
    zs = [z0]
    if starts > 1:
        u = qmc.LatinHypercube(d=len(keys), seed=seed).random(int(starts) - 1)
        zs += [pb.limit * (2.0 * row - 1.0) for row in u]
    out = executor.map(_local_search, [(pb, z, method, max_evals) for z in zs])
    bad = [r for r in out if not r.ok]
    if bad:
        raise SolverError(f"optimize: a local search failed: {bad[0].error}")
    messages = []
    for i, r in enumerate(out):
        history += [{**h, "start": i} for h in r.value["history"]]
        messages.append(r.value["message"])
    start_passes = check_design(design, suggest=False).passed
    best = None
    for h in sorted(history, key=lambda h: h["objective"]):
        if not h["feasible"]:
            continue
        cand = pb.at(np.array(h["z"]))
        if all(check_design(r, suggest=False).passed for r in pb.runs(cand)):
            best = (cand, h)
            break
    if best is None:
        raise SolverError(f"optimize: none of the {len(history)} evaluated designs passes every check of the "
                          f"gate ({messages[0]}); widen --range or vary other keys")
    final, h = best
    checks = [c for r in pb.runs(final) for c in all_checks(r)]
    tight = min(checks, key=lambda c: c.margin / max(abs(c.lhs), abs(c.rhs), 1e-300))
    rel = tight.margin / max(abs(tight.lhs), abs(tight.rhs), 1e-300)
    return OptimizeResult(
        design=final, start_objective=J0, objective=h["objective"], start_passes=start_passes,
        values={k: (float(a), float(b)) for k, a, b in zip(keys, pb.x0, pb.x0 * np.exp(np.array(h["z"])))},
        evaluations=len(history), history=history, method=method, message=messages[h["start"]],
        tightest=f"{tight.id}/{tight.parameters} (relative margin {rel:.3g})")
