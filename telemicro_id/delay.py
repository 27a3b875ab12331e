"""A sensor/DAQ delay between the applied input and the measured output, decided by the records.

A rig reads its sensor one or more samples after it applied the voltage (the ADC at the start of a
cycle, the DAC at its end), and a sensor's analog low-pass adds a lag (a 2nd-order Butterworth at
f_c delays slow signals by sqrt(2)/(2 pi f_c): 0.22 ms = 2.2 samples at 10 kHz for 1 kHz).  The
models of eqs. (2)-(6) are time-invariant, so y_meas(t) = q(t - d Ts) is the model driven by the
input held d samples longer: the records are shifted before the NLP
(:func:`telemicro_id.records.delayed`) and the NLP is not touched.

``--delay auto`` (:func:`decide_delay`): the equation error of eq. (5) at the data-based start
(:func:`telemicro_id.equation_error.delay_scan`) for d = 0 ... :func:`longest_delay`, the smallest
kept unless an F-test of its cost decrease (:func:`telemicro_id.structure.f_test`, the level of
the fit's other structure decisions) says the records need it.  The fit's parameter file carries
the delay (``"delay": {"samples": d, ...}``, :func:`delay_entry`); ``validate`` and ``compare``
shift the records by it; a file without it means 0 (:func:`file_delay`).
"""
from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from .experiments import Experiment
from .parameters import ParameterError, ParameterSet
from .records import auto_offset, decimate, decimation_factor, delayed

__all__ = ["MAX_DELAY", "parse_delay", "check_delay", "longest_delay", "decide_delay", "delay_entry",
           "file_delay", "apply_delay", "refine_delay", "fit_with_delay"]

#: Longest delay ``auto`` allows [s] (and at least one sample, :func:`longest_delay`): 1 ms, five times
#: the 0.22 ms of a 1 kHz 2nd-order sensor filter, the lag of a 225 Hz one, or a few cycles of a
#: 1-10 kHz DAQ.  A sensor that slow is a model of its own, not a delay.
MAX_DELAY = 1e-3
#: ``auto`` tries at most a tenth of the shortest record (the scan compares every delay on the same
#: outputs, those after the longest one).
RECORD_FRACTION = 0.1


def parse_delay(value, auto: bool = True) -> str | int:
    """``--delay`` as given: "auto" (when ``auto``) or a number of samples >= 0 (exit 2 otherwise).

    Parameters
    ----------
    value : str or int
        As given on the command line.
    auto : bool, optional
        Whether "auto" is accepted (a fit: yes; ``synth``, which makes the delay: no).
    """
    v = str(value).strip()
    either = "auto or " if auto else ""
    if v == "auto" and auto:
        return "auto"
    try:
        d = int(v)
    except ValueError:
        raise ParameterError(f"--delay {value!r}: expected {either}a whole number of samples >= 0, "
                             "e.g. --delay 2 (0: no delay)") from None
    if d < 0:
        raise ParameterError(f"--delay {d}: a delay is >= 0 samples (the output measured after the input); "
                             "give --delay 0 for none" + (" or --delay auto" if auto else ""))
    return d


def check_delay(d: int, experiments: Sequence[Experiment], flag: str = "--delay") -> None:
    """Refuse a delay that leaves a record fewer than 10 samples (exit 2 naming the record).

    Parameters
    ----------
    d : int
        Delay [samples].
    experiments : sequence of Experiment
        The records.
    flag : str
        What set it, for the message.
    """
    for e in experiments:
        if len(e) - d < 10:
            raise ParameterError(f"{flag} {d}: longer than {e.path or e.name} allows ({len(e)} samples, "
                                 f"{len(e) - d} left after the delay): give a delay below {max(len(e) - 10, 0)} "
                                 "samples or a longer record")


def longest_delay(experiments: Sequence[Experiment]) -> int:
    """The longest delay ``auto`` allows [samples]: :data:`MAX_DELAY` at the records' sample time, at
    most :data:`RECORD_FRACTION` of the shortest record, and at least 1: a DAQ that applies at the end of
    a cycle what it read at its start delays by one sample at any rate (the measured piezo-dbo record's
    200 Hz: 5 ms).

    Parameters
    ----------
    experiments : sequence of Experiment
        The records.
    """
    Ts = max(e.sample_time for e in experiments)
    n = min(len(e) for e in experiments)
    return max(1, min(int(math.floor(MAX_DELAY / Ts + 1e-9)), int(RECORD_FRACTION * n)))


def decide_delay(experiments: Sequence[Experiment], model: str, init: ParameterSet,
                 fix: Mapping[str, float] | None = None, bounds: Mapping | None = None, offset="auto",
                 stribeck: str = "auto", priors: Mapping | None = None) -> tuple[int, str, dict]:
    """``--delay auto``: the delay [samples] the records need, with the numbers behind it.

    The equation error of eq. (5) at the data-based start for d = 0 ... :func:`longest_delay`
    (:func:`telemicro_id.equation_error.delay_scan`); the best d is kept when its cost decrease
    against d = 0 passes the F-test of the fit's structure decisions (one parameter more, the
    effective samples of the equation error's coloured residual, :func:`telemicro_id.structure.f_test`),
    else 0.  The master (no equation-error start) and records of several sample times: 0, said so.

    Parameters
    ----------
    experiments : sequence of Experiment
        The records as logged.
    model : {"master", "slave"}
    init : ParameterSet
        The fit's start values (those held enter the equation as known).
    fix, bounds, offset, stribeck, priors
        As given to :func:`telemicro_id.estimation.fit`.

    Returns
    -------
    (int, str, dict)
        The delay, the decision's sentence and its numbers (for the parameter file).
    """
    from .equation_error import delay_scan
    from .estimation import _physical_start, default_layout
    from .structure import F_TEST_LEVEL, effective_samples, f_test

    if model != "slave":
        return 0, ("delay: 0 samples: not decided on master records (no equation-error start); give "
                   "--delay N when the DAQ reads the angle N samples late"), {}
    if len({e.sample_time for e in experiments}) > 1:
        return 0, "delay: 0 samples: not decided on records of different sample times; give --delay N", {}
    D = longest_delay(experiments)
    offs = [auto_offset(e) for e in experiments] if offset == "auto" else [bool(offset)] * len(experiments)
    factors = [decimation_factor(e, 1e-3) for e in experiments]  # the grid scanned as the fit's start reads it
    bounds = dict(bounds or {})
    start = _physical_start(init, dict(fix or {}), [decimate(e, f) for e, f in zip(experiments, factors)],
                            bounds, [])
    layout = default_layout(model, start, experiments, fix, bounds, None, stribeck, [], priors)
    Ts = experiments[0].sample_time
    tried = range(D + 2)  # one beyond the bound: a least error there is no delay within it
    rows, weights = delay_scan(layout, experiments, offs, tried, factors=factors)
    if not rows:
        return 0, ("delay: 0 samples: not decided (no equation-error start: the records are too short or no "
                   "force-scale parameter is held); give --delay N"), {}
    # J[d]: the least equation error with the grid point of delay d and the linear coefficients refitted;
    # the next delay scanned is the best one of the last scan's profile, until it was scanned already
    J = {0: rows[0]}
    best = int(np.argmin([c for _, c, _ in rows]))
    while best not in J and best <= D:  # a profile least beyond the bound is no delay (below): no rescan
        rows, _ = delay_scan(layout, experiments, offs, tried, at=best, factors=factors, weights=weights)
        J[best] = rows[best]
        best = int(np.argmin([c for _, c, _ in rows]))
    if best > D:
        J[best] = rows[best]
    best = min(J, key=lambda k: J[k][1])
    c0, cb = J[0][1], J[best][1]
    n_eff = effective_samples(J[best][2])
    F, thr, sig = f_test(c0, cb, 1, n_eff) if best else (0.0, math.nan, False)
    d = best if sig and best <= D else 0
    where = (f" = {1e3 * best * Ts:.3g} ms, beyond the bound: the error falls with the lag, as a damping "
             "change does on a slow record (not a delay)") if best > D else ""
    scanned = f"0 ... {D + 1} samples scanned, 0 ... {D} = {1e3 * D * Ts:.3g} ms allowed"
    text = (f"delay: 0 samples: the equation error of eq. (5) is least without one ({c0:.4g}; {n_eff:.0f} "
            f"effective samples; {scanned})" if not best else
            f"delay: {d} samples ({1e3 * d * Ts:.3g} ms): F = {F:.3g} against {thr:.3g} at level {F_TEST_LEVEL:g} "
            f"(equation error of eq. (5) {c0:.4g} at 0 samples, {cb:.4g} at {best}{where}; {n_eff:.0f} "
            f"effective samples; {scanned})")
    info = {"F": F, "threshold": thr, "level": F_TEST_LEVEL, "n_eff": n_eff, "tried": D,
            "equation_error": {str(k): float(v[1]) for k, v in sorted(J.items())}}
    return d, text, info


def delay_entry(d: int, experiments: Sequence[Experiment], how: str, text: str, info: Mapping) -> dict:
    """The ``"delay"`` entry of a fit's parameter file.

    Parameters
    ----------
    d : int
        Delay [samples].
    experiments : sequence of Experiment
        The records (their sample time).
    how : {"auto", "given"}
    text : str
        The decision's sentence.
    info : mapping
        Its numbers.
    """
    Ts = experiments[0].sample_time
    return {"samples": int(d), "seconds": d * Ts, "sample_time": Ts, "decided": how, "detail": text,
            **{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in info.items()}}


def file_delay(path: str | Path) -> int:
    """The delay [samples] a parameter file carries (``delay.samples``, or ``delay = N``); 0 without it.

    Parameters
    ----------
    path : str or Path
        A parameter file (.json from fit, or .toml), already readable (:func:`load_parameters`).
    """
    path = Path(path)
    text = path.read_text()
    data = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    entry = data.get("delay", 0)
    d = entry.get("samples", 0) if isinstance(entry, dict) else entry
    if isinstance(d, bool) or not isinstance(d, int) or d < 0:
        raise ParameterError(f"{path}: field 'delay' = {entry!r}: expected a whole number of samples >= 0 "
                             "(or {\"samples\": N}); remove it for no delay")
    return d


def apply_delay(d: int, experiments: Sequence[Experiment], where: str) -> list[Experiment]:
    """The records shifted by ``d`` samples (:func:`telemicro_id.records.delayed`), checked first.

    Parameters
    ----------
    d : int
        Delay [samples].
    experiments : sequence of Experiment
        The records as logged.
    where : str
        What set the delay (the option or the parameter file), for the message.
    """
    check_delay(d, experiments, where)
    return [delayed(e, d) for e in experiments]


def refine_delay(run, experiments: Sequence[Experiment], d: int, res, entry: Mapping):
    """The delay ``auto`` found (d > 0), refined by the output-error fit itself: the neighbours d - 1 and
    d + 1 fitted, then on in the direction the misfit falls (within 0 ... :func:`longest_delay`).

    Every delay has the same parameters, so the least misfit (the NLP's ``data_cost``) is the maximum
    likelihood delay.  The equation error only finds whether and about where: it absorbs part of a lag
    in its linear coefficients (measured on rig 3's loop + step at 10 kHz delayed by 2 samples: it
    chose 1; the fits at 1 and 2 reach misfits 0.965 and 0.484 on the decimated stage, 3 Hz ... the
    step's NRMSE 0.114 % and 0.065 %, and the truth's M2 = 3 kg is 3.69 kg at 1, 3.002 kg at 2).

    Parameters
    ----------
    run : callable
        The fit: records -> FitResult (raises FitError).
    experiments : sequence of Experiment
        The records as logged.
    d : int
        The delay ``auto`` chose [samples] and ``res`` its fit.
    res : FitResult
    entry : mapping
        Its :func:`delay_entry`.

    Returns
    -------
    (FitResult, dict)
        The fit at the kept delay and its entry.
    """
    from .shooting import FitError

    D = longest_delay(experiments)
    fits = {d: res}

    def misfit(k: int) -> float:
        if k not in fits:
            try:
                fits[k] = run(apply_delay(k, experiments, "--delay"))
            except FitError:
                fits[k] = None
        r = fits[k]
        return float(r.extra.get("data_cost", r.cost)) if r is not None and r.success else math.inf

    best = d
    while True:
        nxt = min([best] + [k for k in (best - 1, best + 1) if 0 <= k <= D], key=misfit)
        if nxt == best:
            break
        best = nxt
    Ts = experiments[0].sample_time
    told = ", ".join(f"{k}: {misfit(k):.4g}" for k in sorted(fits))
    text = (f"delay: {best} samples ({1e3 * best * Ts:.3g} ms): the output-error fits' misfit by delay {told} "
            f"(the least kept; the equation error's choice: {entry['detail'].removeprefix('delay: ')})")
    out = dict(entry, samples=int(best), seconds=best * Ts, detail=text,
               misfit={str(k): (misfit(k) if math.isfinite(misfit(k)) else None) for k in sorted(fits)})
    return fits[best], out


def fit_with_delay(run, experiments: Sequence[Experiment], delay, model: str, init: ParameterSet, **decide):
    """A fit (``run``: records -> FitResult) of the records shifted by the delay given or decided.

    ``delay``: "auto" (:func:`decide_delay`, then :func:`refine_delay` when it finds one) or a number of
    samples.  The decision is the fit's last note (the first ones stay the fit's own account of its path).
    A :class:`~telemicro_id.shooting.FitError` of the fit is raised with the entry as its ``delay`` attribute.

    Parameters
    ----------
    run : callable
        The fit of a list of records.
    experiments : sequence of Experiment
        The records as logged.
    delay : "auto" or int
    model : {"master", "slave"}
    init : ParameterSet
        The fit's start values.
    **decide
        ``fix``, ``bounds``, ``offset``, ``stribeck``, ``priors`` as given to the fit.

    Returns
    -------
    (FitResult, dict)
        The fit and its :func:`delay_entry`.
    """
    from .shooting import FitError

    delay = parse_delay(delay)
    if delay == "auto":
        d, text, info = decide_delay(experiments, model, init, **decide)
        entry = delay_entry(d, experiments, "auto", text, info)
    else:
        d = delay
        entry = delay_entry(d, experiments, "given", f"delay: {d} samples ({1e3 * d * experiments[0].sample_time:.3g}"
                            f" ms): given (--delay {d})", {})
    try:
        res = run(apply_delay(d, experiments, "--delay"))
        if entry["decided"] == "auto" and d > 0:
            res, entry = refine_delay(run, experiments, d, res, entry)
    except FitError as err:
        err.delay = entry
        raise
    res.notes.append(entry["detail"])
    return res, entry
