"""The start of an output-error fit: candidates from the data, refined on the simulation misfit.

The multiple-shooting NLP (:mod:`telemicro_id.shooting`) converges fast from a start near the
optimum and can slide into a wrong basin from far (measured on a light stage with the Stribeck
effect in its loop: from every parameter 1.6x off, IPOPT ended at 7000x the noise).  So the
start is prepared in two steps:

* candidates: the given start and the equation-error estimates of
  :mod:`telemicro_id.equation_error` (one per Stribeck shape);
* each refined by a derivative-free coordinate search on the single-shooting simulation
  misfit (:class:`SimulationCost`, the compiled step kernels mapped over a batch of parameter
  sets: ~2 ms per 3000-sample simulation), which repairs what the equation error sees worst --
  the inertia M2 of a slow loop (its q'' is buried in the derivative noise) and sigma1.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from .experiments import Experiment
from .kernels import step_kernels
from .layout import ParameterLayout
from .parameters import ParameterSet
from .records import inputs, noise_level

__all__ = ["SimulationCost", "POLISH_FACTORS", "polish"]

#: Factors tried on each free column by :func:`polish`, per sweep.
POLISH_FACTORS = (0.1, 0.3, 0.6, 1.6, 3.0, 10.0)


class SimulationCost:
    """The NLP's misfit of parameter sets simulated from rest (single shooting), in batches.

    ``cost(P)`` for P of shape (n_theta, K) log-parameters returns K values of
    sum_e mean(((y_e - q_e - o_e)/s_e)^2)/2 (0.5 per record at the noise floor), the offset
    o_e (when estimated) at its least-squares value; non-finite simulations cost inf."""

    def __init__(self, model_name: str, experiments: Sequence[Experiment], offsets: Sequence[bool]):
        self.records = []
        for e, o in zip(experiments, offsets):
            k = step_kernels(model_name, e.sample_time, 0.0)
            U = inputs(e, k.model.nu)
            self.records.append((k, U, e.measurement.astype(float), noise_level(e.measurement), bool(o)))
        self._maps: dict = {}
        self.evaluations = 0

    def _sim(self, i: int, K: int):
        key = (i, K)
        if key not in self._maps:
            k, U, *_ = self.records[i]
            acc = k.G.mapaccum("acc", U.shape[1] - 1)
            self._maps[key] = acc.map("batch", "serial", K, [1, 3], []) if K > 1 else acc
        return self._maps[key]

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        theta = np.atleast_2d(np.asarray(theta, float))
        if theta.shape[0] == 1 and theta.shape[1] != 1:
            theta = theta.T
        K = theta.shape[1]
        self.evaluations += K
        total = np.zeros(K)
        for i, (k, U, y, sigma, off) in enumerate(self.records):
            nx = k.nx
            X = np.asarray(self._sim(i, K)(np.zeros((nx, K)), U[:, :-1], theta, np.ones(nx)))
            q = np.vstack([np.zeros((1, K)), X[0].reshape(K, -1).T])  # (N, K): row 0 the rest state
            r = y[:, None] - q
            if off:
                r = r - r.mean(axis=0)
            c = 0.5 * np.mean((r / sigma) ** 2, axis=0)
            total += np.where(np.isfinite(c), c, np.inf)
        return total

    def of(self, params: ParameterSet) -> float:
        """The cost of one parameter set."""
        return float(self(np.log(np.maximum(np.asarray(params.vector()), 1e-300))[:, None])[0])


def polish(layout: ParameterLayout, params: ParameterSet, cost: SimulationCost, sweeps: int = 2,
           factors: Sequence[float] = POLISH_FACTORS) -> tuple[ParameterSet, float]:
    """Coordinate search on the free columns of ``layout`` from ``params``: in each sweep every
    column is multiplied by each of ``factors`` (within its bounds) in one batch, the best
    kept if it lowers the misfit.  Deterministic; returns the refined set and its cost."""
    lay = layout.rebase(params)
    s = np.zeros(lay.nf)
    T, th0 = lay.T, lay.theta_ref
    best = float(cost((th0 + T @ s)[:, None])[0])
    logs = np.log(np.asarray(factors, float))
    for _ in range(sweeps):
        improved = False
        for j in range(lay.nf):
            trial = np.clip(s[j] + logs, lay.lower[j], lay.upper[j])
            trial = trial[np.abs(trial - s[j]) > 1e-12]
            if trial.size == 0:
                continue
            S = np.tile(s[:, None], (1, trial.size))
            S[j] = trial
            c = cost(th0[:, None] + T @ S)
            i = int(np.argmin(c))
            if c[i] < best * (1 - 1e-9):
                best, s = float(c[i]), S[:, i].copy()
                improved = True
        if not improved:
            break
    return lay.values(s), best

