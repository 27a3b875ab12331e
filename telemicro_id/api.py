"""The Python API's fit and validate: files or experiments in, progress to :mod:`logging`.

:func:`fit` is :func:`telemicro_id.estimation.fit` for a script or a notebook: it takes file
names as well as :class:`~telemicro_id.experiments.Experiment` objects, finds the model from
their kind, starts from the paper's values and logs its progress (logger
``telemicro_id.estimation``, INFO) instead of printing it.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Sequence

from telemicro_contract.logs import LogStream

from .experiments import Experiment, load_experiment
from .parameters import ParameterError, ParameterSet, load_parameters

__all__ = ["fit", "validate"]

_log = logging.getLogger("telemicro_id.estimation")


def _experiments(items) -> list[Experiment]:
    if isinstance(items, (str, Path, Experiment)):
        items = [items]
    return [e if isinstance(e, Experiment) else load_experiment(e) for e in items]


def fit(experiments, model: str | None = None, init: ParameterSet | str | Path | None = None, delay="auto",
        **options):
    """Fit the master or slave model to experiments jointly (IPOPT output-error fit).

    Parameters
    ----------
    experiments : Experiment, path, or a sequence of them
        One model's records (files are loaded with :func:`~telemicro_id.experiments.load_experiment`).
    model : {"master", "slave"}, optional
        Default: the model of the experiments' kind.
    init : ParameterSet or path, optional
        Start values (default: the paper's Tables I-III).
    delay : "auto" or int, optional
        Samples between the applied input and the measured output (a sensor/DAQ delay), as
        ``telemicro-id fit --delay``: "auto" (the default) lets the records decide
        (:func:`telemicro_id.delay.fit_with_delay`).  The decision is the result's last note and its
        ``extra["delay"]``; :func:`validate` applies it when given the result.
    **options
        Those of :func:`telemicro_id.estimation.fit` (``fix``, ``bounds``, ``passive``, ``start`` ...).

    Returns
    -------
    FitResult
        ``params``, the solver report and the estimated states and offsets.

    Raises
    ------
    FitError
        When IPOPT does not converge (``err.result`` holds the best point).
    """
    from .delay import check_delay, fit_with_delay, parse_delay
    from .estimation import fit as _fit
    from .parameters import paper_parameters

    exps = _experiments(experiments)
    if not exps:
        raise ParameterError("fit: no experiment given")
    model = model or exps[0].model
    if init is not None and not isinstance(init, ParameterSet):
        init = load_parameters(init)
    init = init or paper_parameters(model)
    d = parse_delay(delay)
    if d != "auto":
        check_delay(d, exps, "delay")  # before any work
    options.setdefault("stream", LogStream(_log))
    decide = {k: options[k] for k in ("fix", "bounds", "offset", "stribeck", "priors") if k in options}
    res, entry = fit_with_delay(lambda records: _fit(records, model, init, **options), exps, d, model, init, **decide)
    res.extra["delay"] = entry
    return res


def validate(params, experiments, offset: str | bool = "auto", score: tuple[float, float] | None = None,
             delay: int | None = None) -> list[dict]:
    """Open-loop simulation of ``params`` on each record's logged voltage: NRMSE per record.

    Parameters
    ----------
    params : FitResult, ParameterSet or path
        The parameters: a fit's result, a set, or a parameter file.
    experiments : Experiment, path, or a sequence of them
        The records.
    offset : bool or "auto", optional
        Estimate a constant output offset ("auto": when a record does not start near zero).
    score : tuple of float, optional
        Time window (start, stop) [s] in which the NRMSE is taken; the whole record is simulated.
    delay : int, optional
        The sensor/DAQ delay [samples] the records are shifted by (:func:`telemicro_id.records.delayed`).
        Default: the one the fit decided (a result's ``extra["delay"]``, a file's ``delay`` field), 0 for a
        ParameterSet.

    Returns
    -------
    list of dict
        Per record: ``file``, ``kind``, ``samples``, ``nrmse`` (fraction), ``fit_percent``, ``offset``.
    """
    from .delay import apply_delay, file_delay
    from .recipes import validate as _validate
    from .shooting import FitResult

    where = "delay"
    if isinstance(params, FitResult):
        d, params = params.extra.get("delay", {}).get("samples", 0), params.params
    elif not isinstance(params, ParameterSet):
        d, where, params = file_delay(params), f"{params}: delay", load_parameters(params)
    else:
        d = 0
    d = d if delay is None else delay
    return _validate(params, apply_delay(d, _experiments(experiments), where), offset, score)
