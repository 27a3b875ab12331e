"""The quality of a fit: its residual against the noise, and what the residual's shape says.

* :func:`fit_quality` -- per record, the residual's mean square against the noise estimate and its
  lag-1 autocorrelation; a poor fit (issue 16, item 3) is named with the next thing to try;
* :func:`periodic_share` -- the share of a residual at harmonics of a sine input (a model error the
  structure cannot remove), from :func:`input_frequency`;
* :func:`harmonic_floor` -- the least-squares NRMSE of the best periodic output made of chosen
  harmonics of the input's frequency.  On a pure sine input (offset + sine) any linear model
  reaches at best the floor of harmonic 1, and the LuGre slave (5)-(6) at best that of the odd
  harmonics (the symmetry argument is in its docstring).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .experiments import Experiment
from .parameters import ParameterError
from .records import noise_colour, sensor_noise
from .shooting import FitResult
from .simulate import nrmse

__all__ = ["POOR_COST_RATIO", "POOR_AUTOCORRELATION", "excess_correlation", "fit_quality", "input_frequency", "harmonic_floor",
           "periodic_share"]


#: A fit is poor when its residual's mean square exceeds this many times the noise estimate.
POOR_COST_RATIO = 10.0
#: ... or when its lag-1 autocorrelation exceeds this with a mean square above twice the noise.
POOR_AUTOCORRELATION = 0.9


def _residuals(res: FitResult) -> list[np.ndarray]:
    return [e.measurement - X[0] - o for e, X, o in zip(res.experiments, res.states, res.offsets)]


def excess_correlation(lag1: float, noise_lag1: float) -> float:
    """The residual's lag-1 autocorrelation beyond the noise's: ``1 - (1 - lag1)/(1 - noise_lag1)``.

    ``1 - rho_1 = var(diff r) / (2 var r)``.  A residual made of the noise n and a model error m slow at
    the sample rate has ``var(diff r) = var(diff n) = 2 var(n) (1 - rho_n)``, so ``(1 - rho_r)/(1 - rho_n)
    = var(n)/var(r)``: the share of the residual that is noise, whatever the noise's colour.  White noise
    (rho_n = 0): ``lag1`` itself, the test as it was.

    Parameters
    ----------
    lag1 : float
        The residual's lag-1 autocorrelation.
    noise_lag1 : float
        The noise's (:attr:`telemicro_id.records.NoiseColour.lag1`).
    """
    return 1.0 - (1.0 - lag1) / max(1.0 - noise_lag1, 1e-12)


def fit_quality(res: FitResult) -> dict:
    """Residual against noise, per record: ``{"poor", "records": [...], "reason", "next"}``.

    A record is poorly fitted when its residual's mean square is above :data:`POOR_COST_RATIO`
    times the sensor's noise (:func:`telemicro_id.records.sensor_noise`: second differences without a
    step's edges, which :func:`telemicro_id.records.noise_level` counts -- up to 3.3x the noise on a
    0.2 s step, where a bad fit would read as at its noise; for noise a sensor's low-pass coloured, its
    spectrum's rms, :func:`telemicro_id.records.noise_colour`), or strongly coloured beyond the noise's
    own colour (:func:`excess_correlation` above :data:`POOR_AUTOCORRELATION`) at more than twice the
    noise: a residual as correlated as the sensor's noise is that noise, not a model error.

    Parameters
    ----------
    res : FitResult
        A fit.
    """
    rows = []
    for e, r in zip(res.experiments, _residuals(res)):
        s = sensor_noise(e.measurement)
        ratio = float(np.mean((r - np.mean(r)) ** 2) / s ** 2)
        rc = r - np.mean(r)
        den = float(rc @ rc) or 1.0
        lag1 = float(rc[:-1] @ rc[1:]) / den
        noise_lag1 = noise_colour(e.measurement).lag1
        beyond = excess_correlation(lag1, noise_lag1)
        poor = ratio > POOR_COST_RATIO or (beyond > POOR_AUTOCORRELATION and ratio > 2.0)
        rows.append({"record": e.name, "cost_ratio": ratio, "autocorrelation_lag1": lag1,
                     "noise_autocorrelation_lag1": noise_lag1, "poor": bool(poor)})
    bad = [r for r in rows if r["poor"]]
    out = {"poor": bool(bad), "records": rows, "reason": "", "next": ""}
    if bad:
        out["reason"] = "; ".join(f"{r['record']}: residual {math.sqrt(r['cost_ratio']):.3g}x the noise rms "
                                  f"(lag-1 autocorrelation {r['autocorrelation_lag1']:.3f}"
                                  + (f", the noise's {r['noise_autocorrelation_lag1']:.3f}" if r["noise_autocorrelation_lag1"] else "")
                                  + ")" for r in bad)
        out["next"] = _next_step(res, bad)
    return out


def _next_step(res: FitResult, bad: list) -> str:
    """What to try after a poor fit, from what the residual looks like."""
    share = [periodic_share(e, r) for e, r in zip(res.experiments, _residuals(res))
             if e.name in {b["record"] for b in bad}]
    share = [s for s in share if s is not None]
    if share and max(s[0] for s in share) > 0.5:
        tot, even = max(share)
        return (f"the residual repeats with the input ({100 * tot:.0f} % of it at harmonics of the input "
                f"frequency, {100 * even:.0f} % at even ones, which eqs. (5)-(6) cannot produce): the model "
                "structure misses it, not the solver -- a richer hysteresis model is the next step; "
                "--accept-poor keeps this fit")
    if not any(s.get("label", "").startswith("start") for s in res.stages):
        return ("try a global phase around the data-based start (--starts 8), check the records' units and "
                "sign (telemicro-id show), or add a record that excites what the notes call held")
    return "check the records' units and sign (telemicro-id show) and the noise level; --accept-poor keeps this fit"


def input_frequency(exp: Experiment) -> float:
    """Frequency [Hz] of a sine input: the peak of the voltage's spectrum, refined by a
    bounded scalar least-squares sine fit around it (to 1e-9 Hz).

    Parameters
    ----------
    exp : Experiment
        A record with a sine voltage.
    """
    from scipy.optimize import minimize_scalar

    v = exp.voltage - exp.voltage.mean()
    if np.ptp(v) == 0:
        raise ParameterError(f"{exp.path or exp.name}: constant voltage, no input frequency")
    f = np.fft.rfftfreq(len(v), exp.sample_time)
    k = int(np.argmax(np.abs(np.fft.rfft(v))[1:])) + 1
    t = exp.time

    def misfit(fr):
        A = np.column_stack([np.ones_like(t), np.sin(2 * np.pi * fr * t), np.cos(2 * np.pi * fr * t)])
        c, *_ = np.linalg.lstsq(A, exp.voltage, rcond=None)
        return float(np.sum((A @ c - exp.voltage) ** 2))
    lo, hi = f[max(k - 1, 1)], f[min(k + 1, len(f) - 1)]
    return float(minimize_scalar(misfit, bounds=(lo, hi), method="bounded",
                                 options={"xatol": 1e-9}).x)


def harmonic_floor(exp: Experiment, harmonics: Sequence[int], window: tuple[float, float] | None = None,
                   frequency: float | None = None) -> float:
    """Smallest NRMSE of ``offset + sum_h (a_h sin + b_h cos)(2 pi h f t)`` on ``window``.

    A lower bound for every model whose periodic response to the record's sine contains only
    ``harmonics``: with ``[1]`` every linear time-invariant model (of any order); with the
    odd harmonics the LuGre slave (5)-(6): (5)-(6) are odd in (q, z, v) and F depends on q
    only through q2dot, so the response to ``v0 + a sin(wt)`` is a constant plus a
    half-wave-antisymmetric part, q~(t + T/2) = -q~(t), which has odd harmonics only.

    Parameters
    ----------
    exp : Experiment
        A sine record.
    harmonics : sequence of int
        Harmonics of the input frequency allowed.
    window : (float, float), optional
        Time window scored [s].
    frequency : float, optional
        Input frequency [Hz] (default :func:`input_frequency`).
    """
    f = frequency if frequency is not None else input_frequency(exp)
    m = np.ones(len(exp), bool) if window is None else (exp.time >= window[0]) & (exp.time < window[1])
    if m.sum() < 2 * len(harmonics) + 2:
        raise ParameterError(f"{exp.path or exp.name}: window {window} holds too few samples")
    t, y = exp.time[m], exp.measurement[m]
    cols = [np.ones_like(t)]
    for h in harmonics:
        cols += [np.sin(2 * np.pi * h * f * t), np.cos(2 * np.pi * h * f * t)]
    A = np.column_stack(cols)
    c, *_ = np.linalg.lstsq(A, y, rcond=None)
    return nrmse(y, A @ c)


def periodic_share(exp: Experiment, residual: np.ndarray, harmonics: int = 20) -> tuple[float, float] | None:
    """Share of a residual's power at harmonics of a sine input: ``(all harmonics, even ones)``.

    None when the input is not a sine (its voltage is not within 10 % rms of one sinusoid):
    a residual that repeats with the input is a model error the structure cannot remove,
    and its even part is what the odd model (5)-(6) cannot produce (see :func:`harmonic_floor`).

    Parameters
    ----------
    exp : Experiment
        The record.
    residual : numpy.ndarray
        Its residual [unit of the output].
    harmonics : int, optional
        Harmonics considered.
    """
    v = exp.voltage - exp.voltage.mean()
    if len(v) < 8 or np.ptp(v) == 0:
        return None
    f = input_frequency(exp)
    t = exp.time
    A1 = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t)])
    c, *_ = np.linalg.lstsq(A1, v, rcond=None)
    if np.linalg.norm(v - A1 @ c) > 0.1 * np.linalg.norm(v) or f * exp.duration < 2:
        return None
    r = np.asarray(residual, float) - np.mean(residual)
    den = float(r @ r)
    if den == 0:
        return None

    def share(hs):
        A = np.column_stack([g(2 * np.pi * h * f * t) for h in hs for g in (np.sin, np.cos)])
        c, *_ = np.linalg.lstsq(A, r, rcond=None)
        return float(np.sum((A @ c) ** 2)) / den
    return share(range(1, harmonics + 1)), share(range(2, harmonics + 1, 2))
