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
from typing import Mapping, Sequence

import numpy as np

from .equation_error import equation_error_start
from .experiments import Experiment
from .layout import DEFAULT_SPAN, SLAVE_FORCE_SCALE, ParameterLayout, make_layout
from .models import master_model, slave_model
from .parameters import ParameterError, ParameterSet
from .records import auto_offset, decimate, decimation_factor, default_abs_eps, inputs, noise_level
from .shooting import STAGE1_MAX_ITER, NEAR_NOISE_COST, STAT_TOL, FitError, FitResult, output_error_fit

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
]


def default_layout(model: str, init: ParameterSet, experiments: Sequence[Experiment],
                   fix: Mapping[str, float] | None = None, bounds=None, free=None,
                   stribeck: str = "auto", notes: list | None = None) -> ParameterLayout:
    """The parameters a fit of ``experiments`` can move, with the reasons in ``notes``.

    * master: ``a`` and ``k`` (a voltage -> angle record with F1 = 0 does not see ``J`` or
      ``L_eff``; ``J`` comes from the datasheet, paper §3.2);
    * slave: ``B2`` and ``sigma2`` tied (only their sum acts, (5)-(6)); ``K2`` held at its
      start (datasheet) value when no parameter of the force scale is fixed (otherwise
      M2, B2, K2, K_prime and the LuGre forces are known only up to a common factor);
      ``Fc`` and ``v_st`` held when the Stribeck term is flat over the record's velocities
      (``stribeck="auto"``: v_st > 100 x the largest simulated |q2dot|).
    """
    notes = notes if notes is not None else []
    fix = dict(fix or {})
    tie: list = []
    if model == "master":
        if free is None:
            free = ["a", "k"]
            for n in ("J", "L_eff"):
                if n not in fix:
                    fix[n] = init[n]
            notes.append("J and L_eff held (a voltage -> angle record with F1 = 0 does not see them; "
                         "J from the datasheet): B = a*J, K = k*J, M1, B1 follow")
    else:
        if not any(n in fix for n in SLAVE_FORCE_SCALE) and (free is None or "K2" in free):
            fix["K2"] = init["K2"]
            notes.append(f"K2 held at {init['K2']:.6g} N/m: with no force-scale parameter fixed, "
                         "M2, B2, K2, K_prime and the LuGre forces are identifiable only up to a "
                         "common factor -- fix K2 from the datasheet (--fix K2=VALUE)")
        if "M2" not in fix and (free is None or "M2" in free) and not any(
                e.kind == "slave_step" for e in experiments):
            fix["M2"] = init["M2"]
            notes.append(f"M2 held at {init['M2']:.6g} kg: a slow sine barely shows the inertia "
                         "(its resonance is far above the excitation); fit a step with it to find M2")
        if "B2" not in fix and "sigma2" not in fix:
            tie.append(("B2", "sigma2"))
            notes.append("B2 and sigma2 fitted as their sum B2+sigma2 (they multiply the same q2dot "
                         "in (5)-(6)); the split is kept as in the start values")
        if stribeck == "auto" and "v_st" not in fix and "Fc" not in fix:
            ref = init.replace(**fix) if fix else init
            vmax = max(float(np.max(np.abs(slave_model().simulate(ref, inputs(e, 2).T, Ts=e.sample_time)[:, 1])))
                       for e in experiments)
            if ref["v_st"] > 100.0 * vmax:
                fix["v_st"], fix["Fc"] = ref["v_st"], ref["Fc"]
                notes.append(f"Fc and v_st held: v_st = {ref['v_st']:.3g} m/s is > 100x the record's "
                             f"largest |q2dot| ({vmax:.2g} m/s), the Stribeck term is flat and their "
                             "gradient vanishes; to fit them start v_st near the record's velocities "
                             "(--init) or pass --stribeck free")
    return make_layout(init, fix, tie, bounds, free)



def _output_error_cost(params: ParameterSet, experiments: Sequence[Experiment], offsets) -> float:
    """Cost of the NLP on the simulation from rest (single shooting): sum of the records' mean
    squared noise-normalised residuals / 2, the offset (if any) at its least-squares value."""
    model = slave_model() if params.model == "slave" else master_model()
    total = 0.0
    for e, o in zip(experiments, offsets):
        q = model.simulate(params, inputs(e, model.nu).T, Ts=e.sample_time)[:, 0]
        r = e.measurement - q
        if o:
            r = r - np.mean(r)
        c = float(np.mean((r / noise_level(e.measurement)) ** 2)) / 2.0
        total += c if np.isfinite(c) else np.inf
    return total


def _choose_start(layout: ParameterLayout, coarse: Sequence[Experiment], offsets, notes: list,
                  mode: str = "auto") -> tuple[ParameterLayout, float]:
    """The given start or the equation-error start, whichever simulates the records better;
    and the chosen start's cost (inf when not evaluated)."""
    ee = equation_error_start(layout, coarse, offsets)
    if ee is None:
        return layout, math.inf
    c_given = _output_error_cost(layout.reference, coarse, offsets)
    c_ee = _output_error_cost(ee, coarse, offsets)
    if mode == "equation-error" or c_ee < c_given:
        changed = ", ".join(f"{n} = {ee[n]:.4g}" for c in layout.columns for n in c)
        notes.append(f"started from the equation-error estimate ({changed}): its simulation misfit is "
                     f"{c_ee:.3g} against {c_given:.3g} for the given start")
        return layout.rebase(ee), c_ee
    notes.append(f"kept the given start: its simulation misfit {c_given:.3g} is below the "
                 f"equation-error estimate's {c_ee:.3g}")
    return layout, c_given


def fit(experiments: Sequence[Experiment], model: str | None = None, init: ParameterSet | None = None,
        fix: Mapping[str, float] | None = None, bounds: Mapping[str, tuple] | None = None,
        free: Sequence[str] | None = None, offset: bool | str = "auto", passive: bool = False,
        stribeck: str = "auto", hessian: str = "auto", stage_Ts: float | None = 1e-3,
        x0_rest: bool = False, max_iter: int = 300, stream=None, start: str = "auto") -> FitResult:
    """Fit ``model`` to ``experiments`` (one command, staged).

    The slave starts from the equation-error estimate of its free parameters when that
    simulates the records better than ``init`` (``start``).  Stage 0 (slave, from ``init``
    only) holds Fs and fits the rest, stage 1 frees everything, both on the long records
    decimated to ``stage_Ts`` (default 1 kHz) and bounded to ``STAGE1_MAX_ITER`` iterations;
    stage 2 fits every record at full rate from there.  Each stage starts on the simulation
    of its start parameters and ends by the statistical stop (``STAT_TOL``).

    Parameters
    ----------
    experiments : sequence of Experiment
        One model's experiments (fitted jointly).
    model : {"master", "slave"}, optional
        Default: the experiments' model.
    init : ParameterSet, optional
        Start values (default: the paper's Tables I-III).
    fix, bounds, free
        See :func:`make_layout`; the identifiability defaults of :func:`default_layout` apply.
    offset : bool or "auto"
        Estimate an output offset per record; "auto": when a record does not start near zero.
    passive : bool
        Constrain to passive LuGre parameters, eq. (10).
    stribeck : {"auto", "free"}
        "auto" holds Fc and v_st when the Stribeck curve is flat over the record.
    hessian : {"auto", "gauss-newton", "exact"}
        Lagrangian Hessian for IPOPT.  "auto": exact on the decimated first stages (large
        residuals, where Gauss-Newton crawls), Gauss-Newton at full rate (where the exact,
        indefinite Hessian made IPOPT's inertia correction stall MUMPS for minutes on 10 kHz
        records, measured).  Both reach the same KKT point.
    stage_Ts : float or None
        Sample time of the first, decimated stage (None: single stage).
    start : {"auto", "init", "equation-error"}
        Slave: "auto" starts from the equation-error estimate
        (:func:`equation_error_start`) when its simulation fits the (decimated) records
        better than ``init``, "init" always from ``init``.
    stream : file, optional
        Progress output (e.g. ``sys.stderr``).

    Raises
    ------
    FitError
        When IPOPT does not converge; ``err.result`` holds the best point found.
    """
    from .parameters import paper_parameters

    experiments = list(experiments)
    if not experiments:
        raise ParameterError("fit: no experiment given")
    models = {e.model for e in experiments}
    model = model or experiments[0].model
    bad = [str(e.path or e.name) for e in experiments if e.model != model]
    if bad:
        raise ParameterError(f"{bad[0]}: a {experiments[0].kind if len(models) == 1 else 'different'} "
                             f"experiment cannot be fitted by the {model} model; pass only {model} experiments")
    init = init or paper_parameters(model)
    if init.model != model:
        raise ParameterError(f"--init holds {init.model} parameters, the experiments need {model}")
    notes: list[str] = []
    layout = default_layout(model, init, experiments, fix, bounds, free, stribeck, notes)
    if offset == "auto":
        offs = [auto_offset(e) for e in experiments]
        for e, o in zip(experiments, offs):
            if o:
                notes.append(f"{e.name}: output offset estimated (the record does not start near zero)")
    else:
        offs = [bool(offset)] * len(experiments)
    abs_eps = min(default_abs_eps(e) for e in experiments) if model == "slave" else 0.0
    if model == "slave":
        notes.append(f"|q2dot| smoothed as sqrt(q2dot^2 + eps^2), eps = {abs_eps:.1e} m/s")
    stages, t_all = [], time.perf_counter()
    x0s, current = None, layout
    factors = [decimation_factor(e, stage_Ts) if stage_Ts else 1 for e in experiments]
    coarse = [decimate(e, f) for e, f in zip(experiments, factors)]
    from_data, c_start = False, math.inf
    if start not in ("auto", "init", "equation-error"):
        raise ParameterError(f"start={start!r}: expected 'auto', 'init' or 'equation-error'")
    if model == "slave" and start != "init":
        current, c_start = _choose_start(layout, coarse, offs, notes, start)
        from_data = current is not layout
    common = dict(offset=offs, abs_eps=abs_eps, passive=passive, x0_rest=x0_rest, stream=stream)
    # "auto": the exact Hessian on the small first stages (far from the optimum the residual is
    # large and Gauss-Newton crawls: measured 80+ iterations against 38), Gauss-Newton at full
    # rate (near the optimum both converge alike, and the exact one stalled MUMPS for minutes
    # on 10 kHz records -- also on a 0.1 s step left at 10 kHz in the first stages)
    # and on a passive (constrained) 1 kHz fit: Gauss-Newton there
    coarse_only = all(c.sample_time >= 0.5e-3 for c in coarse) and not passive
    # ... and Gauss-Newton too from a start whose residuals are near the noise already (rms below
    # NEAR_NOISE_COST: there it approximates the Hessian well; measured on the piezo-dbo record,
    # rms 5.5x the noise, it wandered off from the equation-error start where the exact one converges)
    near = c_start <= NEAR_NOISE_COST
    h_first = ("exact" if coarse_only and not near else "gauss-newton") if hessian == "auto" else hessian
    h_final = "gauss-newton" if hessian == "auto" else hessian
    # Stage 0 (slave): hold Fs, the LuGre saturation level, and fit the rest.  Measured: from the
    # paper's thin loop (Fs = 10 N) straight to a wide one, IPOPT can slide into Fs -> 0 (the
    # hysteresis switched off, a linear model) and stay; with Fs held first, the rest settles and
    # the next stage finds Fs.
    pre = []
    if model == "slave" and "Fs" in layout.free and len(layout.columns) > 1 and not from_data:
        pre.append(("stage 0, Fs held", layout.restrict(["Fs"])))
    if any(f > 1 for f in factors) or pre or (from_data and not near):
        pre.append(("stage 1, decimated" if any(f > 1 for f in factors) else "stage 1", layout))
    final_needed = any(f > 1 for f in factors) or not pre
    for label, lay in pre:
        # a stage that does not converge quickly is abandoned; the next starts where the last good one ended
        r1 = output_error_fit(coarse, lay.rebase(current.reference) if lay is not layout else current,
                              x0s=x0s, max_iter=min(max_iter, STAGE1_MAX_ITER), label=label,
                              hessian=h_first, **common)
        stages += r1.stages
        if r1.success:
            current = layout.rebase(r1.params)
            x0s = [r1.x0(i) for i in range(len(experiments))]
            res = r1
        else:
            notes.append(f"{label} ended with {r1.status}; the next stage starts from the previous values")
    if final_needed or not stages[-1]["status"].startswith("Solve"):
        res = output_error_fit(experiments, current, x0s=x0s, max_iter=max_iter,
                               label="stage 2, full rate" if stages else "fit", hessian=h_final, **common)
        stages += res.stages
    res.layout = current
    res.stages = stages
    res.notes = notes
    res.iterations = sum(s["iterations"] for s in stages)
    res.seconds = time.perf_counter() - t_all
    res.extra["offset"] = offs
    res.extra["hessian"] = hessian
    if passive and res.success:
        res = _split_passive(res)
        free_fit = output_error_fit(experiments, layout.rebase(res.params), offset=offs, abs_eps=abs_eps,
                                    x0s=[res.x0(i) for i in range(len(experiments))], max_iter=max_iter,
                                    stream=stream, label="unconstrained, for comparison", hessian=hessian)
        p = res.params
        res.extra["passive"] = {
            "constraint": "sigma2 >= sigma1*(Fs - Fc)/Fc (eq. 10)",
            "margin_rho": p["sigma2"] - p["sigma1"] * (p["Fs"] - p["Fc"]) / p["Fc"],
            "cost_passive": res.cost, "cost_unconstrained": free_fit.cost,
            "cost_increase_relative": (res.cost - free_fit.cost) / max(free_fit.cost, 1e-300),
            "unconstrained_status": free_fit.status,
        }
    if not res.success:
        raise FitError(f"IPOPT did not converge: {res.status} after {res.iterations} iterations "
                       "(best point kept in the error's result)", res)
    return res


def _split_passive(res: FitResult) -> FitResult:
    """With B2+sigma2 tied, put at least sigma1*(Fs-Fc)/Fc into sigma2 (same output, eq. (10))."""
    p = res.params
    if not any(set(c) == {"B2", "sigma2"} for c in res.layout.columns):
        return res
    need = p["sigma1"] * (p["Fs"] - p["Fc"]) / p["Fc"]
    total = p["B2"] + p["sigma2"]
    if p["sigma2"] < need:
        s2 = min(need, total)  # the constraint holds on the sum to IPOPT's tolerance
        res.params = p.replace(sigma2=s2, B2=total - s2)
        res.notes.append(f"passive split: sigma2 raised to sigma1*(Fs-Fc)/Fc = {s2:.6g}, B2 = {total - s2:.6g} "
                         "(the output depends on B2+sigma2 only)")
    return res
