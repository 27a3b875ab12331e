"""The starts of the decimated fit, and the fit from them in turn.

* :class:`_Start` -- a start: its parameters and, for a data-based one, the state trajectories
  along the measured path (:mod:`telemicro_id.equation_error`); :func:`_starts` the data-based
  candidates and the given start, in the order they are tried; :func:`_warm` a start at a fit's answer;
* :func:`_fit_from` -- the decimated output-error fit (:mod:`telemicro_id.shooting`) from each
  start in turn until one ends near the noise; what counts as a usable answer
  (:func:`_usable`) and, when none converged, the fallback (:data:`_TRIED`, :func:`_fallback_key`).

Used by the structure decision (:mod:`telemicro_id.structure`) and the staged fit
(:mod:`telemicro_id.estimation`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from .experiments import Experiment
from .layout import ParameterLayout
from .models import master_model, slave_model
from .parameters import ParameterSet
from .quality import POOR_COST_RATIO
from .records import inputs, noise_level
from .shooting import NEAR_NOISE_COST, FitResult, output_error_fit

#: Data-based starts tried in turn by a decimated fit until one ends near the noise.
START_TRIES = 3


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


#: Every decimated fit of the current structure search that reached a sane point (finite misfit,
#: defects below the state ranges), converged or not: the fallback when none converged.
_TRIED: list = []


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
    from .equation_error import equation_error_candidates, path_states

    ref = layout.reference
    given = _Start("the given start", ref, None, layout.model != "slave" or ref["Fc"] >= ref["Fs"])
    if layout.model != "slave" or start == "init":
        return [given]
    ee = []
    cands = equation_error_candidates(layout, coarse, offs)
    for c, states in zip(cands, path_states(coarse, cands)):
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
