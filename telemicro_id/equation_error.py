"""The data-based start of the slave fit: the equation error of eqs. (5)-(6) along the measured path.

Along the measured (smoothed) path, (5) is linear in K', M2, B2+sigma2, K2, Fs and
sigma1/alpha once the bristle memory w = sigma0*z/Fs is known, which depends on
alpha = sigma0/Fs (and the shape of the Stribeck curve) alone; a grid over those and a
non-negative least-squares fit of the linear coefficients give a start for the output-error
fit in milliseconds.
"""
from __future__ import annotations

import math
from typing import Sequence

import casadi as ca
import numpy as np
from scipy.optimize import nnls
from scipy.signal import savgol_filter

from .experiments import Experiment
from .layout import SLAVE_FORCE_SCALE, ParameterLayout
from .models import lugre_g
from .parameters import ParameterSet
from .records import inputs, savgol_window

__all__ = ["EE_ALPHAS", "equation_error_start"]

#: Grid of alpha = sigma0/Fs [1/m] scanned by the equation-error start (refined around the best).
EE_ALPHAS = np.logspace(1.0, 10.0, 37)


#: Regressors of (5) per coefficient: (signals, w, w', alpha) -> column.
_EE_COLUMNS = {"K_prime": lambda s, W, Wd, a: s["v"], "M2": lambda s, W, Wd, a: -s["qdd"],
               "B2": lambda s, W, Wd, a: -s["qd"], "K2": lambda s, W, Wd, a: -s["q"],
               "Fs": lambda s, W, Wd, a: -W, "sigma1": lambda s, W, Wd, a: -Wd / a}


def _bristle_memory(dq: np.ndarray, alphas: np.ndarray, ratio: np.ndarray) -> np.ndarray:
    """w = sigma0*z/Fs along a measured path, for each alpha = sigma0/Fs (eq. 6).

    With w, (6) reads dw = alpha*(dq - r*|dq|*w), r = Fs/g(q2dot); over one sample with
    a monotone displacement dq it integrates exactly to
    w+ = s/r + (w - s/r)*exp(-alpha*r*|dq|), s = sign(dq).  Returns N x len(alphas)."""
    W = np.zeros((len(dq), len(alphas)))
    w = np.zeros(len(alphas))
    decay = np.exp(-np.outer(ratio * np.abs(dq), alphas))
    target = np.sign(dq) / ratio
    for k in range(1, len(dq)):
        w = target[k] + (w - target[k]) * decay[k]
        W[k] = w
    return W


def _ee_signals(exp: Experiment, ref: ParameterSet, offset: bool):
    """Smoothed q, q2dot, q2ddot, the input force side and the bristle ratio of one record."""
    Ts = exp.sample_time
    y = exp.measurement.astype(float)
    win = savgol_window(len(y), Ts, 4e-3)
    if win < 5:
        return None
    q = savgol_filter(y, win, 2)
    qd = savgol_filter(y, win, 2, deriv=1, delta=Ts)
    qdd = savgol_filter(y, win, 2, deriv=2, delta=Ts)
    U = inputs(exp, 2)
    g = np.asarray(lugre_g(ca.DM(qd), ref)).ravel()  # the model's Stribeck curve, eq. (6)
    ratio = ref["Fs"] / np.maximum(g, 1e-12 * ref["Fs"])
    return dict(q=q, qd=qd, qdd=qdd, v=U[0], F2=U[1], dq=np.diff(q, prepend=q[0]), ratio=ratio,
                Ts=Ts, offset=offset)


def _ee_solve(j, a, sig, mem, mem_d, unknown, free, ref, damp_free):
    """One alpha of :func:`equation_error_start`: NNLS of the free coefficients; (residual, coefficients)."""
    rows, rhs = [], []
    for e, (s, W, Wd) in enumerate(zip(sig, mem, mem_d)):
        cols = [_EE_COLUMNS["B2" if n == "B2+sigma2" else n](s, W[:, j], Wd[:, j], a) for n in unknown]
        if s["offset"]:  # the output offset o enters as K2*(q - o): a free constant of either sign
            one = np.zeros((len(s["q"]), 2 * len(sig)))
            one[:, 2 * e], one[:, 2 * e + 1] = 1.0, -1.0
            cols += list(one.T)
        b = -s["F2"].copy()
        fixed = {"K_prime": s["v"], "M2": -s["qdd"], "K2": -s["q"], "sigma1": -Wd[:, j] / a}
        for n, col in fixed.items():
            if n not in free:
                b -= ref[n] * col
        if not damp_free:
            b += (ref["B2"] + ref["sigma2"]) * s["qd"]
        if "Fs" not in free:
            b += ref["Fs"] * W[:, j]
        rows.append(np.column_stack(cols) if cols else np.zeros((len(b), 0)))
        rhs.append(b)
    A, b = np.vstack(rows), np.concatenate(rhs)
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0.0] = 1.0
    # NNLS on the thin QR factor: the same minimiser, measured 3.6 s -> ms on 30 000 rows
    Q, R = np.linalg.qr(A / scale)
    qb = Q.T @ b
    x, rnorm = nnls(R, qb)
    resid2 = max(float(b @ b - qb @ qb), 0.0) + rnorm ** 2
    return math.sqrt(resid2), x[:len(unknown)] / scale[:len(unknown)]


def equation_error_start(layout: ParameterLayout, experiments: Sequence[Experiment],
                         offsets: Sequence[bool]) -> ParameterSet | None:
    """A start for the slave's free parameters from the equation error of (5)-(6).

    Along the measured (smoothed) path, (5) is linear in K', M2, B2+sigma2, K2, Fs and
    sigma1/alpha once the bristle memory w = sigma0*z/Fs (:func:`_bristle_memory`) is known,
    which depends on alpha = sigma0/Fs alone:

        K'*v + F2 = M2*q'' + (B2+sigma2)*q' + K2*q + Fs*w + (sigma1/alpha)*w'

    For each alpha of a log grid, a non-negative least-squares fit of the free
    coefficients (fixed ones moved to the left); the alpha of smallest residual wins.
    Fc and v_st keep their start values (in g).  Returns ``None`` when no force-scale
    parameter is fixed (the equation is then homogeneous) or the records are too short."""
    ref = layout.reference
    free = {n for c in layout.columns for n in c}
    if layout.model != "slave" or not (set(SLAVE_FORCE_SCALE) - free):
        return None
    sig = [_ee_signals(e, ref, o) for e, o in zip(experiments, offsets)]
    if any(s is None for s in sig):
        return None
    damp_free = ("B2" in free) or ("sigma2" in free)
    unknown = [n for n in ("K_prime", "M2", "K2", "Fs", "sigma1") if n in free]
    if damp_free:
        unknown.insert(2, "B2+sigma2")

    def scan(alphas):
        mem = [_bristle_memory(s["dq"], alphas, s["ratio"]) for s in sig]
        mem_d = [np.gradient(W, s["Ts"], axis=0) for W, s in zip(mem, sig)]
        fits = [_ee_solve(j, alphas[j], sig, mem, mem_d, unknown, free, ref, damp_free)
                for j in range(len(alphas))]
        j = int(np.argmin([f[0] for f in fits]))
        return float(alphas[j]), fits[j][1]

    if "sigma0" in free:  # a grid of 4 per decade, then 16 per decade around its best
        a, _ = scan(EE_ALPHAS)
        a, x = scan(a * np.logspace(-0.25, 0.25, 9))
    else:
        a, x = scan(np.array([ref["sigma0"] / ref["Fs"]]))
    coef = dict(zip(unknown, x))
    vals = {}
    for n, c in coef.items():
        if n == "B2+sigma2":
            r0 = ref["B2"] + ref["sigma2"]
            if "B2" in free and "sigma2" in free:  # tied: keep the start's split
                vals["B2"], vals["sigma2"] = ref["B2"] * c / r0, ref["sigma2"] * c / r0
            elif "B2" in free:
                vals["B2"] = c - ref["sigma2"]
            else:
                vals["sigma2"] = c - ref["B2"]
        else:
            vals[n] = c
    Fs = vals.get("Fs", ref["Fs"])
    if "sigma0" in free:
        vals["sigma0"] = a * Fs
    out = {}
    for n, v in vals.items():
        if n in free:
            out[n] = max(float(v), 1e-2 * ref[n]) if ref[n] > 0 else float(v)
    start = ref.replace(**out)
    # keep the start inside the layout's bounds
    s = np.clip(layout.s_of(start), layout.lower, layout.upper)
    return layout.values(s) if np.all(np.isfinite(s)) else None

