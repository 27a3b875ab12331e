"""Open-loop simulation of a model on a logged experiment, and the NRMSE fit measure.

NRMSE = ||y - y_hat|| / ||y - mean(y)|| (fit % = 100*(1 - NRMSE), as MATLAB's ``compare``).
"""
from __future__ import annotations

import numpy as np

from .experiments import Experiment
from .models import Model, master_model, model_of, slave_model
from .parameters import ParameterSet

__all__ = ["nrmse", "model_for", "simulate_experiment", "DIVERGED_RANGE", "FINE_STEP", "left_range", "divergence",
           "divergence_text"]

#: A simulated output further than this many times the record's own peak-to-peak range from its mean
#: has left any motion the record shows: the simulation diverged (a model that is merely wrong stays
#: within a few ranges; measured: the unstable runs of docs/identification.md reach 1e102 m).
DIVERGED_RANGE = 1e3

#: Integrator step [s] of the check :func:`divergence` runs: the 10 kHz rate the paper's loop runs at,
#: where one RODAS3 step per sample resolves the slave's fastest pole (models.py, module docstring).
FINE_STEP = 1e-4


def nrmse(y: np.ndarray, y_hat: np.ndarray) -> float:
    """Normalised root-mean-square error ||y - y_hat|| / ||y - mean(y)||.

    Parameters
    ----------
    y : numpy.ndarray
        Measured output.
    y_hat : numpy.ndarray
        Simulated output, same unit.
    """
    y = np.asarray(y, float)
    y_hat = np.asarray(y_hat, float)
    den = np.linalg.norm(y - y.mean())
    if den == 0.0:
        raise ValueError("nrmse: the measured output is constant, NRMSE is undefined")
    return float(np.linalg.norm(y - y_hat) / den)


def model_for(exp: Experiment) -> Model:
    """The model that explains ``exp`` (master or slave).

    Parameters
    ----------
    exp : Experiment
        A master or slave record.
    """
    return master_model() if exp.model == "master" else slave_model()


def simulate_experiment(params: ParameterSet, exp: Experiment, x0=None, offset: float = 0.0,
                        n_sub: int = 1, bias: float = 0.0, compiled: bool = False) -> np.ndarray:
    """Simulated output on the experiment's logged voltage (and force, if logged).

    Parameters
    ----------
    params : ParameterSet
        Parameters of ``exp.model``.
    x0 : array_like, optional
        Initial state (default: at rest, zero).
    offset : float
        Output offset added to the simulated measurement.
    exp : Experiment
        The record whose logged voltage (and force) drive the model.
    n_sub : int, optional
        Integrator sub-steps per sample.
    bias : float, optional
        Constant actuator bias [V] added to the logged voltage (an estimated one,
        ``FitResult.biases``).
    compiled : bool, optional
        Run the integrator as compiled C (:meth:`telemicro_id.models.Model.simulate`).
    """
    if params.model != exp.model:
        raise ValueError(f"{exp.path}: a {exp.kind} experiment needs {exp.model} parameters, got {params.model}")
    model = model_of(params)
    force = np.zeros(len(exp)) if exp.force is None else exp.force
    X = model.simulate(params, np.column_stack([exp.voltage + bias, force]), x0=x0, Ts=exp.sample_time, n_sub=n_sub,
                       compiled=compiled)
    return model.outputs_of(X, params)[:, 0] + offset


def left_range(exp: Experiment, y_hat: np.ndarray) -> int | None:
    """The first sample where ``y_hat`` is not finite or lies more than :data:`DIVERGED_RANGE` times the
    record's peak-to-peak range from its mean (None when it never does): whether a simulation diverged,
    without :func:`divergence`'s sub-stepped second run that says why.

    Parameters
    ----------
    exp : Experiment
        The record.
    y_hat : numpy.ndarray
        Its simulated output.
    """
    y = exp.measurement
    span = float(np.ptp(y)) or float(np.max(np.abs(y))) or 1.0
    out = ~np.isfinite(y_hat) | (np.abs(np.nan_to_num(y_hat, nan=np.inf) - float(np.mean(y))) > DIVERGED_RANGE * span)
    return int(np.argmax(out)) if out.any() else None


def divergence(params: ParameterSet, exp: Experiment, y_hat: np.ndarray, **kw) -> dict | None:
    """Why a simulation of ``exp`` diverged, or None when ``y_hat`` stays within the record's motion.

    The model is integrated as every stage integrates it: one RODAS3 step per sample of the record
    (models.py).  On a slowly sampled record (the 200 Hz piezo-dbo records: 5 ms) that step can be
    beyond the stability of the linearly implicit method on the LuGre kink at an input the fitted records
    never reached, while the continuous model (5)-(6) stays bounded -- or the model itself is unstable
    there (a position-quadratic spring past its fold q = -K2 / (2 K_pos), where the stiffness changes
    sign).  The same input is simulated again with sub-steps of :data:`FINE_STEP` to tell the two apart.

    Parameters
    ----------
    params : ParameterSet
        The model's parameters.
    exp : Experiment
        The record.
    y_hat : numpy.ndarray
        Its simulation (from :func:`simulate_experiment` with ``**kw``).
    **kw
        The arguments the simulation was run with (``x0``, ``offset``, ``bias``).

    Returns
    -------
    dict or None
        ``time`` [s] where the output left the record's motion, ``sample_time``, ``substeps`` of the
        check, and ``fine``: True when the sub-stepped simulation stays within the record's motion
        (the discretisation diverged, not the model), with its output as ``fine_output``.
    """
    k = left_range(exp, y_hat)
    if k is None:
        return None
    n_sub = max(2, int(np.ceil(exp.sample_time / FINE_STEP)))
    y_fine = simulate_experiment(params, exp, n_sub=n_sub, **kw)
    fine = left_range(exp, y_fine) is None
    return {"time": float(exp.time[k]), "sample_time": float(exp.sample_time), "substeps": n_sub, "fine": fine,
            "fine_output": y_fine if fine else None}


def divergence_text(params: ParameterSet, d: dict) -> str:
    """One sentence on a :func:`divergence`: where, and whether the model or its discretisation diverged.

    Parameters
    ----------
    params : ParameterSet
        The parameters simulated (a spring's fold is named from K2 and K_pos).
    d : dict
        What :func:`divergence` returned (``time``, ``sample_time``, ``fine``, ``substeps``).
    """
    where = (f"the simulation leaves the record's motion at t = {d['time']:.4g} s (one RODAS3 step per sample of "
             f"{1e3 * d['sample_time']:.3g} ms, as the fit integrates)")
    if d["fine"]:
        return (where + f"; with {d['substeps']} sub-steps per sample it stays bounded: the parameters are beyond the "
                "stability of that discretisation on this input, which the fitted records did not reach -- use the "
                "model only inside the fitted inputs, or fit it on a faster-sampled record")
    fold = ""
    if "K_pos" in params.names and params["K_pos"] != 0.0:
        fold = f" (its spring folds at q = -K2 / (2 K_pos) = {-params['K2'] / (2 * params['K_pos']) * 1e6:.4g} um)"
    return (where + f"; with {d['substeps']} sub-steps per sample too: the model itself is unstable on this "
            "input" + fold + " -- it does not describe the stage there")
