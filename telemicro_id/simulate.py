"""Open-loop simulation of a model on a logged experiment, and the NRMSE fit measure.

NRMSE = ||y - y_hat|| / ||y - mean(y)|| (fit % = 100*(1 - NRMSE), as MATLAB's ``compare``).
"""
from __future__ import annotations

import numpy as np

from .experiments import Experiment
from .models import Model, master_model, model_of, slave_model
from .parameters import ParameterSet

__all__ = ["nrmse", "model_for", "simulate_experiment"]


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
