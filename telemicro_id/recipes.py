"""The paper's identification procedures (§3) as ready recipes, and the parameter file of a fit.

* :func:`identify_master` -- ``a`` and ``k`` from the 24 V step with the quantised encoder
  (§3.2), ``J`` fixed from the datasheet, then ``B = a*J``, ``K = k*J``, ``M1``, ``B1``
  (eqs. (7)-(8)) derived;
* :func:`identify_slave` -- the slave from any set of its experiments jointly (the step
  carries M2 and the linear part, the 1 Hz loop the LuGre hysteresis); ``recipe="paper"``
  follows the paper's order instead: the linear part from the step (LuGre held), then the
  LuGre parameters from the sine (linear part held);
* :func:`fit_report` -- the JSON document ``telemicro-id fit`` writes
  (``{"model", "parameters": {NAME: {"value", "std", "unit", "fixed", ...}}, "experiments",
  "solver", "identifiability"}``);
* :func:`validate` -- open-loop simulation NRMSE of a parameter set on experiment files.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from telemicro_contract.io import atomic_write

from .estimation import FitResult, fit
from .experiments import Experiment
from .records import auto_offset
from .identifiability import analyse
from .parameters import SPECS, ParameterError, ParameterSet, master_physical, paper_parameters
from .simulate import divergence, divergence_text, nrmse, simulate_experiment

__all__ = ["identify_master", "identify_slave", "fit_report", "write_report", "validate",
           "format_table", "SLAVE_LINEAR_PARTS", "SLAVE_LUGRE_PARTS"]

SLAVE_LINEAR_PARTS = ("M2", "B2", "K_prime")
SLAVE_LUGRE_PARTS = ("sigma0", "sigma1", "sigma2", "Fc", "Fs", "v_st")


def identify_master(step: Sequence[Experiment] | Experiment, J: float | None = None,
                    init: ParameterSet | None = None, stream=None, **kw):
    """§3.2: ``a``, ``k`` from the master step; ``J`` (datasheet) fixed; B, K, M1, B1 derived.

    Parameters
    ----------
    step : Experiment or sequence of Experiment
        Master records.
    J : float, optional
        Rotor inertia from the datasheet [kg*m^2] (default: ``init``'s).
    init : ParameterSet, optional
        Start values (default Table I).
    stream : file, optional
        Progress output.
    **kw
        Passed to :func:`telemicro_id.estimation.fit`.

    Returns
    -------
    (FitResult, dict)
        The fit and its identifiability analysis (with ``"derived"`` master quantities).
    """
    exps = [step] if isinstance(step, Experiment) else list(step)
    init = init or paper_parameters("master")
    fix = dict(kw.pop("fix", {}) or {})
    if J is not None:
        fix["J"] = J
    res = fit(exps, "master", init, fix=fix, stream=stream, **kw)
    rep = analyse(res)
    rep["derived"] = master_physical(res.params)
    return res, rep


def identify_slave(experiments: Sequence[Experiment], init: ParameterSet | None = None,
                   recipe: str = "joint", stream=None, **kw):
    """The slave from its experiments: ``recipe="joint"`` (default) fits all at once;
    ``"paper"`` fits the linear part on the step(s) with the LuGre parameters held, then the
    LuGre parameters on the sine(s) with the linear part held (§3.4), then everything jointly
    from there.

    Parameters
    ----------
    experiments : sequence of Experiment
        Slave records.
    init : ParameterSet, optional
        Start values (default Tables II-III).
    recipe : {"joint", "paper"}
        The procedure.
    stream : file, optional
        Progress output.
    **kw
        Passed to :func:`telemicro_id.estimation.fit`.

    Returns
    -------
    (FitResult, dict)
        The fit and its identifiability analysis.
    """
    init = init or paper_parameters("slave")
    exps = list(experiments)
    if recipe == "paper":
        steps = [e for e in exps if e.kind == "slave_step"]
        sines = [e for e in exps if e.kind != "slave_step"]
        fix = dict(kw.get("fix", {}) or {})
        if steps:
            r1 = fit(steps, "slave", init, fix={**{n: init[n] for n in SLAVE_LUGRE_PARTS if n != "sigma2"}, **fix},
                     stream=stream, **{k: v for k, v in kw.items() if k != "fix"})
            init = r1.params
        if sines:
            r2 = fit(sines, "slave", init, fix={**{n: init[n] for n in ("M2", "K2", "K_prime")}, **fix},
                     stream=stream, **{k: v for k, v in kw.items() if k != "fix"})
            init = r2.params
    elif recipe != "joint":
        raise ParameterError(f"unknown slave recipe {recipe!r}: expected 'joint' or 'paper'")
    res = fit(exps, "slave", init, stream=stream, **kw)
    return res, analyse(res)


def fit_report(res: FitResult, rep: Mapping, files: Sequence[str] | None = None) -> dict:
    """The parameter file of a fit: values, units, status and identifiable combinations
    (docs/model_notes.md), per-record residuals, solver and identifiability reports.

    Parameters
    ----------
    res : FitResult
        The fit.
    rep : mapping
        Its :func:`telemicro_id.identifiability.analyse` report.
    files : sequence of str, optional
        The experiment files as the user named them.

    Returns
    -------
    dict
    """
    spec = res.params.spec
    params = {}
    for n in res.params.names:
        a = rep["parameters"][n]
        params[n] = {"value": res.params[n], "std": a["std"], "unit": spec[n].unit, "fixed": a["fixed"],
                     "identifiable": a["identifiable"], "ci95": a["ci95"], "status": a["status"]}
    exps = []
    for i, (e, r) in enumerate(zip(res.experiments, rep["residuals"])):
        exps.append({"file": str(files[i]) if files else str(e.path or e.name), "kind": e.kind,
                     "samples": len(e), "nrmse": r["nrmse"], "noise_rms": r["noise_rms"],
                     "offset": res.offsets[i] if res.extra.get("offset", [False] * len(res.experiments))[i] else None,
                     "initial_state": [float(v) for v in res.x0(i)],
                     "bias": res.bias(i) if res.estimates_bias else None,
                     "residual_white": r["white"], "residual_autocorrelation_max": r["autocorrelation_max"],
                     "residual_input_correlation_max": r["cross_correlation_max"]})
    out = {
        "model": res.model,
        "parameters": params,
        "experiments": exps,
        "solver": {"status": res.status, "success": res.success, "iterations": res.iterations,
                   "seconds": res.seconds, "hessian": res.extra.get("hessian", "gauss-newton"),
                   "abs_eps": res.abs_eps, "stages": res.stages},
        "identifiability": {
            "combinations": [{k: c[k] for k in ("name", "value", "std", "ci95", "identifiable")}
                             for c in rep["columns"] if "+" in c["name"]],
            "singular_values": rep["singular_values"],
            "parameter_order": rep["parameter_order"],
            "unidentifiable_directions": rep["unidentifiable_directions"],
            "insensitive": rep["insensitive"],
            "correlation": rep["correlation"],
            "statement": rep["statement"],
            "response": _finite_or_none(rep.get("response")),
        },
        "notes": res.notes,
    }
    if "derived" in rep:
        out["derived"] = rep["derived"]
    if "passive" in res.extra:
        out["passive"] = res.extra["passive"]
    return out


def write_report(report: Mapping, path: str | Path) -> Path:
    """Write the JSON atomically (temporary name, then rename): never a half-written file.

    Parameters
    ----------
    report : mapping
        The document (:func:`fit_report`).
    path : str or Path
        ``NAME.json``.
    """
    path = Path(path)
    if path.suffix != ".json":
        raise ParameterError(f"{path}: a fit writes JSON, name the file NAME.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, json.dumps(report, indent=2, default=_plain) + "\n")


def _finite_or_none(o):
    """``o`` with every non-finite float replaced by None (strict JSON: an unbounded std is null)."""
    if isinstance(o, dict):
        return {k: _finite_or_none(v) for k, v in o.items()}
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def _plain(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


def format_table(res: FitResult, rep: Mapping) -> str:
    """Parameter table: name, value, std, unit, fixed/identifiable.

    Parameters
    ----------
    res : FitResult
        A fit.
    rep : mapping
        Its identifiability report.
    """
    spec = res.params.spec
    lines = [f"{'parameter':<10} {'value':>13} {'std':>11} {'unit':<12} status"]
    for n in res.params.names:
        a = rep["parameters"][n]
        std = "" if a["std"] is None else f"{a['std']:.3g}"
        lines.append(f"{n:<10} {res.params[n]:>13.6g} {std:>11} {spec[n].unit:<12} {a['status']}")
    for c in rep["columns"]:
        if "+" in c["name"]:
            std = "" if c["std"] is None else f"{c['std']:.3g}"  # None: not determined by these records
            lines.append(f"{c['name']:<10} {c['value']:>13.6g} {std:>11} {spec[c['name'].split('+')[0]].unit:<12} "
                         f"{'identifiable' if c['identifiable'] else 'poorly determined'} (combination)")
    if "derived" in rep:
        d = rep["derived"]
        lines.append("derived (eqs. (7)-(8)): " + ", ".join(f"{k} = {v:.6g}" for k, v in d.items()))
    return "\n".join(lines)


def validate(params: ParameterSet, experiments: Sequence[Experiment], offset: str | bool = "auto",
             score: tuple[float, float] | None = None) -> list[dict]:
    """Open-loop simulation from rest on each experiment's logged voltage: NRMSE per record.

    ``offset``: estimate a constant output offset (the mean residual) -- ``"auto"`` when the
    record does not start near zero (a sensor with an arbitrary zero).  ``score``: a time
    window ``(start, stop)``; the whole record is simulated, the NRMSE (and the offset)
    taken in the window only (e.g. the part of a record a fit did not see).

    Parameters
    ----------
    params : ParameterSet
        The model's parameters.
    experiments : sequence of Experiment
        Records of that model.
    offset : bool or "auto"
        Estimate an output offset.
    score : (float, float), optional
        Time window scored [s].
    """
    rows = []
    for e in experiments:
        if e.model != params.model:
            raise ParameterError(f"{e.path}: a {e.kind} experiment needs {e.model} parameters, "
                                 f"the file holds {params.model} parameters")
        y_hat = simulate_experiment(params, e)
        m = np.ones(len(e), bool) if score is None else (e.time >= score[0]) & (e.time < score[1])
        if not m.any():
            raise ParameterError(f"{e.path}: --score window {score} holds no sample "
                                 f"(the record spans {e.time[0]:g} ... {e.time[-1]:g} s)")
        off = auto_offset(e) if offset == "auto" else bool(offset)

        def scored(y):
            """(NRMSE on the window, the offset estimated there or 0)."""
            c = float(np.mean(e.measurement[m] - y[m])) if off else 0.0
            return nrmse(e.measurement[m], y[m] + c), c

        row = {"file": str(e.path or e.name), "kind": e.kind, "samples": len(e)}
        d = divergence(params, e, y_hat)
        if d is not None:  # no NRMSE of a diverged run: say where and why instead
            y_fine = d.pop("fine_output")
            row["diverged"] = dict(d, text=divergence_text(params, d))
            if y_fine is not None:
                row["diverged"]["nrmse_substeps"] = scored(y_fine)[0]
            rows.append(dict(row, nrmse=None, fit_percent=None, offset=None))
            continue
        err, c = scored(y_hat)
        rows.append(dict(row, nrmse=err, fit_percent=100.0 * (1.0 - err), offset=c if off else None))
    return rows


