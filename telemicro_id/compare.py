"""Models side by side on records, as MATLAB's ``compare``: NRMSE, fit %, AIC/BIC and the
harmonic floors (docs/model_family.md, "compare").

Per model and record: the open-loop simulation from rest of :func:`telemicro_id.recipes.validate`
(the same numbers as ``telemicro-id validate``), fit % = 100 (1 - NRMSE), the number k of
parameters the file's fit estimated (a sum identifiable only as a sum counted once; ``None``
for a values-only file), AIC = n ln(RSS/n) + 2k and BIC = n ln(RSS/n) + k ln n on the scored
window (RSS in the record's unit squared; only differences between models mean something).
Per sine record: the harmonic floors of :func:`telemicro_id.multistart.harmonic_floor` (harmonic
1: any linear model; odd harmonics: any paper slave (5)-(6); all harmonics: any periodic model).
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from .delay import apply_delay, file_delay
from .experiments import Experiment
from .parameters import ParameterSet, load_parameters
from .recipes import validate
from .records import auto_offset
from .simulate import left_range, simulate_experiment

__all__ = ["FLOOR_HARMONICS", "free_count", "compare", "floors", "format_compare", "plot_compare"]

#: Highest harmonic of the floors (the records' 200 samples per period carry far more).
FLOOR_HARMONICS = 39


def free_count(path: str | Path) -> int | None:
    """Parameters a fit estimated, from its file's ``fixed`` and ``status`` fields (a sum such as
    B2+sigma2 that only acts as a sum counted once); None when the file holds values only.

    Parameters
    ----------
    path : str or Path
        A parameter file written by ``telemicro-id fit``.
    """
    if Path(path).suffix != ".json":
        return None
    params = json.loads(Path(path).read_text()).get("parameters", {})
    if not params or any("fixed" not in v for v in params.values()):
        return None
    free = [n for n, v in params.items() if not v["fixed"]]
    sums = {v["status"].split(" is identifiable")[0].removeprefix("only ") for n, v in params.items()
            if not v["fixed"] and str(v.get("status", "")).startswith("only ")}
    return len(free) - sum(len(s.split("+")) - 1 for s in sums)


def compare(files: Sequence[str | Path], experiments: Sequence[Experiment],
            score: tuple[float, float] | None = None) -> list[dict]:
    """One row per model and record: ``model`` (file), ``file`` (record), ``nrmse``, ``fit_percent``,
    ``offset``, ``k``, ``aic``, ``bic``, ``samples`` (a run that diverged: ``nrmse`` None and
    ``diverged`` as in :func:`telemicro_id.recipes.validate`).

    Parameters
    ----------
    files : sequence of path
        Parameter files.
    experiments : sequence of Experiment
        Records.
    score : (float, float), optional
        Time window scored [s] (the whole record is simulated).
    """
    rows = []
    for f in files:
        p = load_parameters(f)
        k = free_count(f)
        shifted = apply_delay(file_delay(f), experiments, f"{f}: delay")  # the file's sensor delay (telemicro_id.delay)
        for e, v in zip(shifted, validate(p, shifted, "auto", score=score)):
            n = _scored(e, score)
            if v["nrmse"] is None:  # the simulation diverged: no fit measure, the reason instead
                rows.append({"model": str(f), "file": v["file"], "nrmse": None, "fit_percent": None, "offset": None,
                             "k": k, "samples": n, "aic": None, "bic": None, "diverged": v["diverged"]})
                continue
            rss = (v["nrmse"] ** 2) * _ss(e, score)
            ll = n * math.log(max(rss, 1e-300) / n)
            rows.append({"model": str(f), "file": v["file"], "nrmse": v["nrmse"], "fit_percent": v["fit_percent"],
                         "offset": v["offset"], "k": k, "samples": n,
                         "aic": None if k is None else ll + 2 * k, "bic": None if k is None else ll + k * math.log(n)})
    return rows


def _mask(e: Experiment, score) -> np.ndarray:
    return np.ones(len(e), bool) if score is None else (e.time >= score[0]) & (e.time < score[1])


def _scored(e: Experiment, score) -> int:
    return int(_mask(e, score).sum())


def _ss(e: Experiment, score) -> float:
    """||y - mean y||^2 on the scored window (NRMSE^2 times it is the RSS)."""
    y = e.measurement[_mask(e, score)]
    return float(np.sum((y - y.mean()) ** 2))


def floors(e: Experiment, score=None) -> dict | None:
    """The harmonic floors of a sine record on the scored window (None for another record).

    Parameters
    ----------
    e : Experiment
        A record.
    score : (float, float), optional
        Time window [s].
    """
    from .multistart import harmonic_floor

    if e.kind != "slave_sine":
        return None
    hs = range(1, FLOOR_HARMONICS + 1)
    return {"harmonic 1 (any linear model)": harmonic_floor(e, [1], score),
            f"odd harmonics 1...{FLOOR_HARMONICS} (any paper slave (5)-(6))": harmonic_floor(e, list(hs)[::2], score),
            f"all harmonics 1...{FLOOR_HARMONICS} (any periodic model)": harmonic_floor(e, list(hs), score)}


def format_compare(rows: list[dict], experiments: Sequence[Experiment], score=None) -> str:
    """The table: one line per model and record, then each sine record's floors.

    Parameters
    ----------
    rows : list of dict
        From :func:`compare`.
    experiments : sequence of Experiment
        The records (for the floors).
    score : (float, float), optional
        Time window [s].
    """
    w = max(len(Path(r["model"]).name) for r in rows)
    lines = [f"{'model':<{w}}  {'record':<24} {'NRMSE':>9} {'fit':>8} {'k':>3} {'AIC':>10} {'BIC':>10}"]
    for r in rows:
        ic = lambda v: f"{v:>10.1f}" if v is not None else f"{'n/a':>10}"  # noqa: E731
        if r["nrmse"] is None:
            lines.append(f"{Path(r['model']).name:<{w}}  {Path(r['file']).name:<24} {'diverged':>9}   "
                         f"{r['diverged']['text']}")
            continue
        lines.append(f"{Path(r['model']).name:<{w}}  {Path(r['file']).name:<24} {100 * r['nrmse']:>7.3f} % "
                     f"{r['fit_percent']:>6.2f} % {('-' if r['k'] is None else r['k']):>3} {ic(r['aic'])} {ic(r['bic'])}")
    for e in experiments:
        fl = floors(e, score)
        if fl:
            lines.append(f"floors on {e.name}" + ("" if score is None else f" [{score[0]:g}:{score[1]:g}]") + ":")
            lines += [f"  {name}: {100 * v:.3f} %" for name, v in fl.items()]
    return "\n".join(lines)


def plot_compare(params: Sequence[ParameterSet], labels: Sequence[str], e: Experiment, score=None,
                 delays: Sequence[int] | None = None):
    """Measured vs each model over the scored window (top) and each model's residual (bottom), each model
    on the record shifted by its own sensor delay as :func:`compare` scores it.

    Parameters
    ----------
    params : sequence of ParameterSet
        The models.
    labels : sequence of str
        Their names in the legend.
    e : Experiment
        The record (the first one given).
    score : (float, float), optional
        Time window [s].
    delays : sequence of int, optional
        Each model's delay [samples] (its file's, :func:`telemicro_id.delay.file_delay`); default 0.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from .figures import legend_outside, new_figure, si_scale

    m = _mask(e, score)
    scale, unit = si_scale(e.measurement[m], "m") if e.model == "slave" else (1.0, "rad")
    fig, (a, b) = new_figure(2, 1, figsize=(11, 6.5), sharex=True)
    a.plot(e.time[m], e.measurement[m] * scale, "k", lw=1.0, label="measured")
    for p, lab, d in zip(params, labels, delays or [0] * len(params)):
        ed = apply_delay(d, [e], f"{lab}: delay")[0]  # the time axis is the output's: the measured curve as above
        md = _mask(ed, score)
        y = simulate_experiment(p, ed)
        if left_range(ed, y) is not None:  # a diverged run would set the axes to 1e100 m
            a.plot([], [], "--", lw=0.8, label=f"{lab}: diverged (see the table)")
            continue
        y = y + (float(np.mean(ed.measurement[md] - y[md])) if auto_offset(ed) else 0.0)  # as validate
        a.plot(ed.time[md], y[md] * scale, "--", lw=0.8, label=lab + (f" (delay {d} samples)" if d else ""))
        r = (ed.measurement - y)[md]
        b.plot(ed.time[md], r * scale, lw=0.6, label=f"{lab}: rms {np.std(r) * scale:.3g} {unit}")
    a.set_ylabel(f"{e.measurement_name} [{unit}]")
    a.set_title(f"{e.name}: measured and simulated from rest" + ("" if score is None else
                                                                 f", scored {score[0]:g}...{score[1]:g} s"), fontsize=9)
    legend_outside(a)
    b.set_xlabel("time [s]")
    b.set_ylabel(f"residual [{unit}]")
    legend_outside(b)
    return fig
