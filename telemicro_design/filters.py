"""Discrete-time low-pass filters of the controller's sensor chain (section 10).

The paper filters the force sensors and the velocities obtained by differentiating the measured
positions with first-order low-pass filters cut at 20 Hz.  The coefficients come from SciPy's
zero-order-hold discretisation of 1/(s/omega_c + 1) (:func:`scipy.signal.cont2discrete`), so the
discrete pole is exp(-omega_c*Ts) exactly; the update itself is one multiply-add, written on
CasADi symbols so that it is part of the generated controller.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.signal import cont2discrete

from telemicro_contract.errors import InputError

__all__ = ["FilterError", "lowpass_coefficient", "lowpass_update"]


class FilterError(InputError):
    """A filter cut-off or sample time is not acceptable; the message names it."""


def lowpass_coefficient(cutoff_hz: float | None, Ts: float, name: str = "cutoff") -> float:
    """Pole ``a`` of the ZOH-discretised first-order low-pass y+ = a*y + (1 - a)*u.

    Parameters
    ----------
    cutoff_hz : float or None
        Cut-off frequency [Hz]; ``0`` or ``None`` means no filter (a = 0, y+ = u).
    Ts : float
        Sample time [s].
    name : str
        Name of the option, for the error message.

    Returns
    -------
    float
        a = exp(-2*pi*cutoff_hz*Ts), from :func:`scipy.signal.cont2discrete` (method ``zoh``).
    """
    if not (isinstance(Ts, (int, float)) and math.isfinite(Ts) and Ts > 0):
        raise FilterError(f"sample time must be a positive number of seconds, got {Ts!r}")
    if cutoff_hz is None or cutoff_hz == 0:
        return 0.0
    if not (isinstance(cutoff_hz, (int, float)) and math.isfinite(cutoff_hz) and cutoff_hz > 0):
        raise FilterError(f"option '{name}' must be a cut-off frequency >= 0 Hz (0 = off), "
                          f"got {cutoff_hz!r}")
    if cutoff_hz >= 0.5 / Ts:
        raise FilterError(f"option '{name}' = {cutoff_hz} Hz is not below the Nyquist frequency "
                          f"{0.5 / Ts:g} Hz of Ts = {Ts} s: lower it or set 0 to switch the filter off")
    wc = 2.0 * math.pi * float(cutoff_hz)
    _, den, *_ = cont2discrete(([wc], [1.0, wc]), Ts, method="zoh")
    return float(-np.ravel(den)[1])


def lowpass_update(y, u, a):
    """One sample of the first-order low-pass: ``a*y + (1 - a)*u`` (floats or CasADi symbols).

    Parameters
    ----------
    y : float or casadi.SX
        Filter state (previous output).
    u : float or casadi.SX
        Input, same unit.
    a : float or casadi.SX
        Pole from :func:`lowpass_coefficient`.
    """
    return a * y + (1.0 - a) * u
