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
from .parameters import ParameterSet, load_parameters

__all__ = ["fit", "validate"]

_log = logging.getLogger("telemicro_id.estimation")


def _experiments(items) -> list[Experiment]:
    if isinstance(items, (str, Path, Experiment)):
        items = [items]
    return [e if isinstance(e, Experiment) else load_experiment(e) for e in items]


def fit(experiments, model: str | None = None, init: ParameterSet | str | Path | None = None, **options):
    """Fit the master or slave model to experiments jointly (IPOPT output-error fit).

    Parameters
    ----------
    experiments : Experiment, path, or a sequence of them
        One model's records (files are loaded with :func:`~telemicro_id.experiments.load_experiment`).
    model : {"master", "slave"}, optional
        Default: the model of the experiments' kind.
    init : ParameterSet or path, optional
        Start values (default: the paper's Tables I-III).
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
    from .estimation import fit as _fit

    exps = _experiments(experiments)
    if init is not None and not isinstance(init, ParameterSet):
        init = load_parameters(init)
    options.setdefault("stream", LogStream(_log))
    return _fit(exps, model, init, **options)


def validate(params: ParameterSet | str | Path, experiments, offset: str | bool = "auto",
             score: tuple[float, float] | None = None) -> list[dict]:
    """Open-loop simulation of ``params`` on each record's logged voltage: NRMSE per record.

    Parameters
    ----------
    params : ParameterSet or path
        The parameters (or a parameter file).
    experiments : Experiment, path, or a sequence of them
        The records.
    offset : bool or "auto", optional
        Estimate a constant output offset ("auto": when a record does not start near zero).
    score : tuple of float, optional
        Time window (start, stop) [s] in which the NRMSE is taken; the whole record is simulated.

    Returns
    -------
    list of dict
        Per record: ``file``, ``kind``, ``samples``, ``nrmse`` (fraction), ``fit_percent``, ``offset``.
    """
    from .recipes import validate as _validate

    if not isinstance(params, ParameterSet):
        params = load_parameters(params)
    return _validate(params, _experiments(experiments), offset, score)
