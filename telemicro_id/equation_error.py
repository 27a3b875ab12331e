"""The data-based start of the slave fit: the equation error of eqs. (5)-(6) along the measured path.

Write the bristle force of eq. (6) as ``sigma0*z = Fs*w``.  Along a measured (smoothed)
path q(t), the memory w obeys ``dw = alpha*(dq - r(q2dot)*|dq|*w)`` with ``alpha = sigma0/Fs``
and ``r = Fs/g(q2dot) = 1/(rho + (1 - rho)*exp(-(q2dot/v_st)^2))``, ``rho = Fc/Fs``: it is
known once ``(alpha, rho, v_st)`` are.  Eq. (5) is then linear in the rest,

    K'*v + F2 = M2*q'' + (B2+sigma2)*q' + K2*q + Fs*w + (sigma1/alpha)*w',

so a grid over ``(alpha, rho, v_st)`` -- v_st over the records' own velocities -- and a
non-negative least-squares fit of the linear coefficients at each grid point give a start for
the output-error fit in a fraction of a second, with the Stribeck curve found from the data
instead of carried over from the start values.  A step alone (records whose transient is a few
samples, :data:`FAST_WINDOW`) is scanned on the filtered equation (:func:`_prefilter`) with the
stage made to slide (:func:`_sliding_alphas`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.optimize import nnls
from scipy.signal import butter, filtfilt, savgol_filter

from .experiments import Experiment
from .layout import SLAVE_FORCE_SCALE, ParameterLayout
from .parameters import ParameterSet
from .records import decimate, delayed, inputs, smoothing_window

__all__ = ["EE_ALPHAS", "EE_RHOS", "EE_VST_FACTORS", "EECandidate", "equation_error_candidates",
           "equation_error_start", "delay_scan"]

#: Grid of alpha = sigma0/Fs [1/m] (4 per decade; refined to 16 per decade around the best).
EE_ALPHAS = np.logspace(1.0, 10.0, 37)
#: Grid of the Stribeck ratio rho = Fc/Fs (1: no Stribeck effect); eq. (6) needs rho <= 1.
EE_RHOS = (1.0, 0.8, 0.6, 0.4, 0.25, 0.1)
#: Grid of v_st as a factor of the records' largest |q2dot| (log-spaced 0.03 ... 3).
EE_VST_FACTORS = tuple(np.logspace(-1.5, 0.5, 9))
#: Candidates handed on (the best grid point of each distinct (rho, v_st) cell first).
EE_CANDIDATES = 4
#: Most samples of one record the scan reads: a longer record is decimated for it
#: (:func:`_scan_records`), so that the scan's cost stops growing with the record.  Above the
#: convergence study's records (2 000 samples at 1 kHz), the bench's 2 s and 10 s loops (2 000 and
#: 10 000) and the measured piezo-dbo record (8 000): on those the scan is unchanged.  Measured on the
#: light rig's 30 s loop (30 000 samples at 1 kHz, halved to 15 000 at 500 Hz): the same five grid
#: points (alpha, Fc/Fs, v_st), their linear coefficients moved (M2 6.1 -> 7.3 kg, Fs 0.4512 -> 0.4498 N;
#: the truth's M2 is 0.3 kg, the output-error fit finds it), scan 5.2 -> 2.5 s CPU.  Cut to 10 000
#: (a third) the flat curve's alpha changed; to 2 000 (1/15) the 2nd to 4th cells.
SCAN_SAMPLES = 15_000


@dataclass(frozen=True)
class EECandidate:
    """One grid point of the scan and its least-squares coefficients.

    Attributes
    ----------
    residual : float
        Weighted rms equation error [N].
    alpha, rho, v_st : float
        sigma0/Fs [1/m], Fc/Fs and v_st [m/s] of the grid point.
    params : ParameterSet
        The start it gives.
    offsets : tuple of float
        Output offset per record [m] (0 where none is estimated).
    """

    residual: float
    alpha: float
    rho: float
    v_st: float
    params: ParameterSet
    offsets: tuple = ()

    def path_states(self, experiments: Sequence[Experiment]) -> list[np.ndarray]:
        """State trajectories along the measured path, consistent with this candidate (nx x N each):
        the smoothed position (offset removed), its derivative, and the bristle state
        z = Fs*w/sigma0 of eq. (6) along it.

        As the multiple-shooting NLP's initial guess they start it at the data's misfit with
        defects of the size of the equation error: measured on a light stage with the Stribeck
        effect in its loop, 8-10 IPOPT iterations to the noise floor, where the simulation at the
        same parameters as the guess took 40-100 or ended in a wrong basin.

        Parameters
        ----------
        experiments : sequence of Experiment
            The records of the scan, in its order.
        """
        return path_states(experiments, [self])[0]


def path_states(experiments: Sequence[Experiment], candidates: Sequence[EECandidate]) -> list[list[np.ndarray]]:
    """:meth:`EECandidate.path_states` of every candidate (one list per candidate, empty when a record
    is too short to smooth): each record smoothed once (:func:`_signals`) and every candidate's
    bristle memory integrated in one pass (:func:`_bristle_memory`, one column per candidate: the same
    operations on each column as alone, so the same numbers).  Measured on convergence-study truth
    11's decimated loop (2 000 samples, 5 candidates): the smoothing repeated per candidate was
    ~0.06 s CPU of the fit."""
    out: list[list[np.ndarray]] = [[] for _ in candidates]
    if not candidates:
        return out
    for e, exp in enumerate(experiments):
        s = _signals(exp, False)
        if s is None:
            return [[] for _ in candidates]
        alphas = np.array([c.alpha for c in candidates])
        ratio = np.column_stack([_stribeck_ratio(s["qd"], c.rho, c.v_st) for c in candidates])
        W = _bristle_memory(s["dq"], alphas, ratio)
        for j, c in enumerate(candidates):
            o = (c.offsets or [0.0] * len(experiments))[e]
            out[j].append(np.vstack([s["q"] - o, s["qd"], W[:, j] * c.params["Fs"] / c.params["sigma0"]]))
    return out


def _signals(exp: Experiment, offset: bool, fast: bool = False) -> dict | None:
    """Smoothed q, q', q'' (window of :func:`telemicro_id.records.smoothing_window`) and the inputs;
    ``eq``: the regressors of eq. (5) as the scan uses them, ``pre``: the filter applied to them
    (``fast``: :func:`_prefilter`, else none)."""
    Ts = exp.sample_time
    y = exp.measurement.astype(float)
    win = smoothing_window(y, Ts)
    if win < 5:
        return None
    q = savgol_filter(y, win, 2)
    qd = savgol_filter(y, win, 2, deriv=1, delta=Ts)
    qdd = savgol_filter(y, win, 2, deriv=2, delta=Ts)
    U = inputs(exp, 2)
    pre, v = (_prefilter(win) if fast else _IDENTITY), U[0]
    if fast:  # the ZOH input held over [t_k, t_k+1): at the smoothed t_k, its mean
        v = 0.5 * (v + np.concatenate([v[:1], v[:-1]]))
    eq = {n: pre(x) for n, x in (("v", v), ("F2", U[1]), ("q", q), ("qd", qd), ("qdd", qdd))}
    return dict(q=q, qd=qd, qdd=qdd, v=U[0], F2=U[1], dq=np.diff(q, prepend=q[0]), Ts=Ts, offset=offset,
                eq=eq, pre=pre, win=win)


#: A smoothing window shorter than this [s] marks a fast record (a step's millisecond transient).
#: When every record of the scan is fast (a step alone), the regressors are low-pass filtered, the
#: input taken at mid-sample (:func:`_prefilter`) and the stage made to slide
#: (:func:`_sliding_alphas`); a scan with a slow record (a loop, with or without a step) is as
#: before (measured: the filtered step in a loop + step scan moved study truth 1's joint fit from
#: its noise floor to 4.2x it on the short test records).
FAST_WINDOW = 2e-3


def _fast(experiments: Sequence[Experiment]) -> bool:
    """Every record is fast (:data:`FAST_WINDOW`)."""
    return all(smoothing_window(e.measurement.astype(float), e.sample_time) * e.sample_time < FAST_WINDOW
               for e in experiments)


def _IDENTITY(x):
    return x


def _sliding_alphas(alphas: np.ndarray, sig) -> np.ndarray:
    """The grid of alpha = sigma0/Fs on fast records: a pre-sliding displacement 1/alpha of at most
    half the records' travel (the stage slides, eq. (6)).

    On a step, a grid point with 1/alpha beyond the travel never leaves pre-sliding: its bristles
    are a linear spring-damper (Fs*w ~ sigma0*q, sigma1/alpha*w' ~ sigma1*q'), Fs and sigma0 apart
    have no effect, and its equation error is as low as a sliding one's.  Measured on the study's
    0.2 s steps (truths 0, 4): the scan chose sigma0/Fs at 1e-3 of the truth there, and the
    excitation screen then held sigma0 and Fs at that point as "not excited"."""
    travel = max(float(np.ptp(s["q"])) for s in sig)
    keep = alphas[alphas >= 2.0 / travel] if travel > 0 else alphas
    return keep if keep.size else alphas[-1:]


def _prefilter(win: int):
    """The filter applied to every term of eq. (5) in the scan of fast records (:data:`FAST_WINDOW`):
    a zero-phase 2nd-order Butterworth low-pass at 1/(2 pi window) [Hz, window in seconds].

    Eq. (5) is linear in its coefficients, so the same linear filter on every term keeps it exact
    while it removes the noise that the short window's q'' and q' carry (the state-variable-filter
    form of the equation error).  Measured on the convergence study's 0.2 s P-loop steps (truths 0,
    3, 4, 2 nm noise), least squares at the true (sigma0/Fs, Fc/Fs, v_st) with K2 given: unfiltered
    K' and B2+sigma2 came out at 0.23-0.76x the truth and Fs negative; filtered (and the input at
    mid-sample), K' 0.89-1.01x, B2+sigma2 0.89-1.01x, Fs 1.0-1.1x on truths 0 and 3 (M2 stays poor:
    0.3-2.6x)."""
    b, a = butter(2, min(0.9, 1.0 / (math.pi * win)))  # cut-off 1/(2 pi win Ts) over the Nyquist 1/(2 Ts)
    return lambda x: filtfilt(b, a, x, axis=0)


def _bristle_memory(dq: np.ndarray, alphas: np.ndarray, ratio: np.ndarray, w0: np.ndarray | None = None) -> np.ndarray:
    """w = sigma0*z/Fs along a measured path, for every column of ``alphas`` and ``ratio``, eq. (6).

    ``alphas``: (n_grid,) values of sigma0/Fs; ``ratio``: (N, n_grid) values of Fs/g(q2dot).
    Over one sample with a monotone displacement dq, dw = alpha*(dq - r*|dq|*w) integrates
    exactly to w+ = s/r + (w - s/r)*exp(-alpha*r*|dq|), s = sign(dq).  Returns N x n_grid: from
    w = 0 at the first sample, or (``w0``, n_grid) the memory at the sample before the first (a later
    part of a record, the same numbers as along the whole)."""
    N = len(dq)
    W = np.zeros((N, len(alphas)))
    decay = np.exp(-np.abs(dq)[:, None] * ratio * alphas[None, :])
    target = np.sign(dq)[:, None] / ratio
    if w0 is not None and N:
        np.subtract(w0, target[0], out=W[0])
        np.multiply(W[0], decay[0], out=W[0])
        np.add(W[0], target[0], out=W[0])
    for k in range(1, N):  # W[k] = target[k] + (W[k-1] - target[k])*decay[k], in place (no temporaries)
        w = W[k]
        np.subtract(W[k - 1], target[k], out=w)
        np.multiply(w, decay[k], out=w)
        np.add(w, target[k], out=w)
    return W


def _stribeck_ratio(qd: np.ndarray, rho: float, v_st: float) -> np.ndarray:
    """r = Fs/g(q2dot) of eq. (6) with g = Fs*(rho + (1 - rho)*exp(-(q2dot/v_st)^2))."""
    return 1.0 / (rho + (1.0 - rho) * np.exp(-(qd / v_st) ** 2))


#: Largest number of memory samples (rows x grid points) held at once by :func:`_scan` (64 MB per
#: array).  The memory recursion steps through the rows in Python with every grid column at once, a
#: chunk of rows at a time (the memory carried over): one Python step per sample whatever the record's
#: length.  Blocks of grid columns over the whole record (as before) took N x ceil(N n_grid / 8e6)
#: steps, quadratic in N beyond 4 700 samples: measured on the light rig's 30 s loop (30 000 samples at
#: 1 kHz, 1 702 points, load 6), 12.85 -> 8.58 s CPU, the same candidates to the last bit (and on its
#: 2 s loop, one chunk: the same computation as before).  A filtered record (a step) is one chunk.
_SCAN_BLOCK = 8_000_000


def _fixed_columns(s: dict, unknown, free, ref, e: int, n_rec: int, offsets: bool):
    """Regressors of one record that do not depend on the grid, and the grid-free right-hand side.

    Returns ``(F, b0)``: F holds the unknown coefficients' columns other than Fs and sigma1 (and
    the output-offset columns), b0 the input side minus the held coefficients' terms."""
    eq = s["eq"]
    col = {"K_prime": eq["v"], "M2": -eq["qdd"], "B2+sigma2": -eq["qd"], "K2": -eq["q"]}
    cols = [col[n] for n in unknown if n in col]
    if offsets:  # the output offset o enters as K2*(q - o): a free constant of either sign
        one = np.zeros((len(s["q"]), 2 * n_rec))
        if s["offset"]:
            one[:, 2 * e], one[:, 2 * e + 1] = 1.0, -1.0
        cols += list(one.T)
    b = -eq["F2"].copy()
    for n in ("K_prime", "M2", "K2"):
        if n not in free:
            b -= ref[n] * col[n]
    if "B2+sigma2" not in unknown:
        b -= (ref["B2"] + ref["sigma2"]) * col["B2+sigma2"]
    F = np.column_stack(cols) if cols else np.zeros((len(b), 0))
    return F, b


def _nnls_gram(G: np.ndarray, c: np.ndarray, bb: float) -> tuple[float, np.ndarray]:
    """min ||A x - b||, x >= 0, from the Gram matrix G = A'A, c = A'b and bb = b'b.

    Columns scaled to unit norm, then NNLS on the Cholesky factor R (R'R = G): the residual is
    ||b||^2 - ||R^-T c||^2 + ||R x - R^-T c||^2."""
    d = np.sqrt(np.maximum(np.diag(G), 1e-300))
    Gs = G / np.outer(d, d) + 1e-12 * np.eye(len(d))
    cs = c / d
    try:
        R = np.linalg.cholesky(Gs).T
    except np.linalg.LinAlgError:
        return math.inf, np.zeros(len(d))
    qb = np.linalg.solve(R.T, cs)
    x = np.linalg.solve(R, qb)  # interior (all >= 0): the NNLS answer is the least-squares one
    if np.all(x >= 0.0):
        return math.sqrt(max(bb - float(qb @ qb), 0.0)), x / d
    x, rnorm = nnls(R, qb)
    return math.sqrt(max(bb - float(qb @ qb), 0.0) + rnorm ** 2), x / d


def _nnls_grams(G: np.ndarray, c: np.ndarray, bb: np.ndarray) -> list[tuple[float, np.ndarray]]:
    """:func:`_nnls_gram` of every grid point (``G[j], c[j], bb[j]``): the scaling, Cholesky factors
    and triangular solves of all points in one batched LAPACK call each (the same LAPACK routines per
    matrix, so the same numbers), NNLS only where the least-squares answer has a negative coefficient.
    Measured on the light rig's scan (1 702 points): the per-point Python overhead of the loop was
    most of its 0.33 s (cProfile)."""
    n = G.shape[-1]
    d = np.sqrt(np.maximum(np.diagonal(G, axis1=1, axis2=2), 1e-300))
    Gs = G / (d[:, :, None] * d[:, None, :]) + 1e-12 * np.eye(n)
    cs = c / d
    try:
        R = np.swapaxes(np.linalg.cholesky(Gs), 1, 2)
    except np.linalg.LinAlgError:  # some point not positive definite: each on its own (inf there)
        return [_nnls_gram(G[j], c[j], float(bb[j])) for j in range(len(G))]
    qb = np.linalg.solve(np.swapaxes(R, 1, 2), cs[:, :, None])[:, :, 0]
    x = np.linalg.solve(R, qb[:, :, None])[:, :, 0]
    out = []
    for j in range(len(G)):
        q = qb[j]
        if np.all(x[j] >= 0.0):  # interior: the NNLS answer is the least-squares one
            out.append((math.sqrt(max(float(bb[j]) - float(q @ q), 0.0)), x[j] / d[j]))
            continue
        xj, rnorm = nnls(R[j], q)
        out.append((math.sqrt(max(float(bb[j]) - float(q @ q), 0.0) + rnorm ** 2), xj / d[j]))
    return out


def _scan(sig, grid, unknown, free, ref, weights):
    """Residual and coefficients at every grid point ``(alpha, rho, v_st)``, from Gram matrices.

    The columns that vary over the grid are Fs's ``-w`` and sigma1's ``-w'/alpha``; everything
    else is computed once, so a grid point costs its memory recursion and a k x k NNLS."""
    n_rec = len(sig)
    any_off = any(s["offset"] for s in sig)
    fixed = [_fixed_columns(s, unknown, free, ref, e, n_rec, any_off) for e, s in enumerate(sig)]
    # Gram of [F, b0] summed over the records (weighted)
    FB = [np.column_stack([F, b]) * weights[e] for e, (F, b) in enumerate(fixed)]
    G0 = sum(A.T @ A for A in FB)
    nG = len(grid)
    GW = np.zeros((G0.shape[0], nG))
    GWd = np.zeros((G0.shape[0], nG))
    ww, wwd, wdwd = np.zeros(nG), np.zeros(nG), np.zeros(nG)
    alphas = np.array([g[0] for g in grid])
    for e, s in enumerate(sig):
        N = len(s["dq"])
        # rows of a chunk (every grid column at once, the memory carried from chunk to chunk), and columns
        # of a block within it; a filtered record (s["pre"], zero-phase over the whole record) in one chunk
        rows = N if s["pre"] is not _IDENTITY else min(N, max(2, _SCAN_BLOCK // nG))
        step = max(1, _SCAN_BLOCK // rows)
        shapes: dict = {}  # the curve's ratio depends on (rho, v_st) only: once per shape, not per alpha
        for _, rho, vst in grid:
            if (rho, vst) not in shapes:
                shapes[rho, vst] = _stribeck_ratio(s["qd"], rho, vst)
        for j0 in range(0, nG, step):
            sl = slice(j0, min(nG, j0 + step))
            last = None  # the memory at the row before the chunk
            for k0 in range(0, N, rows):
                # rows k0 ... k1 of the memory, one more at each inner edge for the central difference of
                # np.gradient (the same numbers as on the whole record)
                k1 = min(N, k0 + rows)
                hi = min(N, k1 + 1)
                ratio = np.column_stack([shapes[rho, vst][k0:hi] for _, rho, vst in grid[sl]])
                Wm = _bristle_memory(s["dq"][k0:hi], alphas[sl], ratio, last)
                W = (Wm if last is None else np.vstack([last, Wm])) * weights[e]
                Wd = np.gradient(W, s["Ts"], axis=0)
                if last is not None:
                    W, Wd = W[1:], Wd[1:]
                last = Wm[k1 - k0 - 1]
                W, Wd = s["pre"](W[:k1 - k0]), s["pre"](Wd[:k1 - k0])
                F = FB[e][k0:k1]
                GW[:, sl] += F.T @ W
                GWd[:, sl] += F.T @ Wd
                ww[sl] += np.einsum("ij,ij->j", W, W)
                wwd[sl] += np.einsum("ij,ij->j", W, Wd)
                wdwd[sl] += np.einsum("ij,ij->j", Wd, Wd)
    k = G0.shape[0] - 1  # columns of F (the last row/column of G0 is b0)
    # every grid point's full Gram of [F, w, wd, b0] at once: M[j] is (k+3) x (k+3)
    M = np.zeros((nG, k + 3, k + 3))
    M[:, :k, :k] = G0[:k, :k]
    M[:, :k, k], M[:, :k, k + 1], M[:, :k, k + 2] = GW[:k].T, GWd[:k].T, G0[:k, k]
    M[:, k, k], M[:, k, k + 1], M[:, k + 1, k + 1] = ww, wwd, wdwd
    M[:, k, k + 2], M[:, k + 1, k + 2], M[:, k + 2, k + 2] = GW[k], GWd[k], G0[k, k]
    iu = np.triu_indices(k + 3, 1)
    M[:, iu[1], iu[0]] = M[:, iu[0], iu[1]]
    # A = [F, -w (Fs), -wd/a (sigma1)] restricted to the unknowns, b = b0 + Fs_ref w + s1_ref/a wd
    na = k + ("Fs" in free) + ("sigma1" in free)
    TA = np.zeros((nG, k + 3, na))
    TA[:, np.arange(k), np.arange(k)] = 1.0
    col = k
    if "Fs" in free:
        TA[:, k, col] = -1.0
        col += 1
    if "sigma1" in free:
        TA[:, k + 1, col] = -1.0 / alphas
    tb = np.zeros((nG, k + 3))
    tb[:, k + 2] = 1.0
    if "Fs" not in free:
        tb[:, k] += ref["Fs"]
    if "sigma1" not in free:
        tb[:, k + 1] += ref["sigma1"] / alphas
    G = np.einsum("gia,gij,gjb->gab", TA, M, TA)
    c = np.einsum("gia,gij,gj->ga", TA, M, tb)
    bb = np.einsum("gi,gij,gj->g", tb, M, tb)
    lin = [n for n in unknown if n not in ("Fs", "sigma1")]
    out = []
    solved = _nnls_grams(G, c, bb)
    for j, (a, rho, vst) in enumerate(grid):
        r, x = solved[j]
        # x in the order [F's unknowns, offset columns, Fs, sigma1]; back to the order of ``unknown``
        coef = dict(zip(lin, x[:len(lin)]))
        i = k
        for n in ("Fs", "sigma1"):
            if n in free:
                coef[n] = x[i]
                i += 1
        # per-record output offsets: the pair of offset columns carries K2*o (either sign)
        offc = x[len(lin):k]
        out.append((r, a, rho, vst, np.array([coef[n] for n in unknown]),
                    np.array([offc[2 * e] - offc[2 * e + 1] for e in range(n_rec)]) if offc.size else np.zeros(n_rec)))
    return out


def _record_residuals(sig, point, unknown, free, ref) -> np.ndarray:
    """rms equation error of each record at one grid point (unweighted), for the record weights."""
    r, a, rho, vst, x, _ = point
    coef = dict(zip(unknown, x))
    out = []
    for s in sig:
        W = _bristle_memory(s["dq"], np.array([a]), _stribeck_ratio(s["qd"], rho, vst)[:, None])[:, 0]
        W, Wd = s["pre"](W), s["pre"](np.gradient(W, s["Ts"]))
        eq = s["eq"]
        val = {n: coef.get(n, ref[n]) for n in ("K_prime", "M2", "K2", "Fs", "sigma1")}
        damp = coef.get("B2+sigma2", ref["B2"] + ref["sigma2"])
        res = (val["K_prime"] * eq["v"] + eq["F2"] - val["M2"] * eq["qdd"] - damp * eq["qd"] - val["K2"] * eq["q"]
               - val["Fs"] * W - val["sigma1"] / a * Wd)
        if s["offset"]:
            res = res - np.mean(res)
        out.append(float(np.sqrt(np.mean(res ** 2))))
    return np.array(out)


def _to_params(point, unknown, free, ref: ParameterSet) -> ParameterSet:
    """The parameter set of one grid point; free parameters the scan found at 0 stay small but > 0."""
    r, a, rho, vst, x, _ = point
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
    out = {}
    for n, v in vals.items():  # a coefficient NNLS put at its bound 0 keeps 1 % of the start
        if n in free:
            out[n] = max(float(v), 1e-2 * ref[n]) if ref[n] > 0 else float(v)
    Fs = out.get("Fs", ref["Fs"])
    if "sigma0" in free:
        out["sigma0"] = a * Fs
    if "Fc" in free:
        out["Fc"] = rho * Fs
    if "v_st" in free:
        out["v_st"] = vst
    return ref.replace(**out)


def _scan_records(experiments: Sequence[Experiment]) -> list[Experiment]:
    """The records as the scan reads them: one longer than :data:`SCAN_SAMPLES` decimated
    (:func:`telemicro_id.records.decimate`) by the smallest factor that brings it within them."""
    return [decimate(e, -(-len(e) // SCAN_SAMPLES)) for e in experiments]


def _unknown(free) -> list[str]:
    """The linear coefficients of eq. (5) a scan solves for, in its order (B2 and sigma2 as their sum)."""
    unknown = [n for n in ("K_prime", "M2", "K2", "Fs", "sigma1") if n in free]
    if "B2" in free or "sigma2" in free:
        unknown.insert(2, "B2+sigma2")
    return unknown


def equation_error_candidates(layout: ParameterLayout, experiments: Sequence[Experiment],
                              offsets: Sequence[bool], n: int = EE_CANDIDATES) -> list[EECandidate]:
    """Starts for the slave's free parameters from the equation error of eqs. (5)-(6), best first.

    The grid: :data:`EE_ALPHAS` (when sigma0 is free) x the Stribeck shapes ``(rho, v_st)``
    of :data:`EE_RHOS` x :data:`EE_VST_FACTORS` times the records' largest smoothed |q2dot|
    (when Fc and v_st are free; otherwise the start's own curve).  Each record's rows are
    weighted by the inverse of its rms equation error at the first pass's best point (a fast
    step, whose derivatives are rough, would otherwise outweigh a slow loop), then the grid is
    scanned again and alpha refined around the best.  Returns the best point of each of the
    ``n`` best distinct ``(rho, v_st)`` cells, best first (and the best flat curve, rho = 1,
    when it is not among them); empty when no force-scale parameter is fixed (the equation
    is then homogeneous) or a record is too short.  A record longer than :data:`SCAN_SAMPLES`
    is scanned decimated (:func:`_scan_records`).

    Parameters
    ----------
    layout : ParameterLayout
        What is free and the start values of the rest.
    experiments : sequence of Experiment
        Slave records (decimated ones are fine).
    offsets : sequence of bool
        Whether each record has an output offset.
    n : int, optional
        Number of distinct Stribeck shapes returned.
    """
    ref = layout.reference
    free = set(layout.free)
    if layout.model != "slave" or not (set(SLAVE_FORCE_SCALE) - free):
        return []
    if not any(ref[n] > 0 for n in set(SLAVE_FORCE_SCALE) - free):  # only zeros held (K2 = 0)
        return []
    experiments = _scan_records(experiments)
    fast = _fast(experiments)
    sig = [_signals(e, o, fast) for e, o in zip(experiments, offsets)]
    if any(s is None for s in sig):
        return []
    unknown = _unknown(free)
    vmax = max(float(np.max(np.abs(s["qd"]))) for s in sig)
    if "Fc" in free and "v_st" in free and vmax > 0:
        shapes = [(1.0, ref["v_st"])] + [(rho, f * vmax) for rho in EE_RHOS if rho < 1 for f in EE_VST_FACTORS]
    else:
        shapes = [(ref["Fc"] / ref["Fs"], ref["v_st"])]
    alphas = EE_ALPHAS if "sigma0" in free else np.array([ref["sigma0"] / ref["Fs"]])
    if "sigma0" in free and fast:
        alphas = _sliding_alphas(alphas, sig)
    weights = np.ones(len(sig))
    for _ in range(2):  # second pass with the record weights of the first pass's best point
        pts = _scan(sig, [(a, rho, v) for rho, v in shapes for a in alphas], unknown, free, ref, weights)
        best = min(pts, key=lambda p: p[0])
        if len(sig) == 1:
            break
        res = _record_residuals(sig, best, unknown, free, ref)
        weights = 1.0 / np.maximum(res, 1e-300)
        weights /= weights.max()
    cells: dict = {}
    for p in sorted(pts, key=lambda p: p[0]):
        cells.setdefault((p[2], p[3]), p)
    chosen = list(cells.values())[:n]
    flat = [p for p in cells.values() if p[2] == 1.0]
    if len(shapes) > 1 and flat and flat[0] not in chosen:  # the best flat curve, for the Stribeck test
        chosen.append(flat[0])
    if len(alphas) > 1:  # refine alpha around each chosen cell's best: 16 per decade
        chosen = [min(_scan(sig, [(p[1] * f, p[2], p[3]) for f in np.logspace(-0.25, 0.25, 9)],
                            unknown, free, ref, weights), key=lambda q: q[0]) for p in chosen]
    out = []
    for p in sorted(chosen, key=lambda p: p[0]):
        params = _to_params(p, unknown, free, ref)
        s = np.clip(layout.s_of(params), layout.lower, layout.upper)
        if np.all(np.isfinite(s)):
            params = layout.values(s)
            K2 = params["K2"]
            offs = tuple(float(c) / K2 if (K2 > 0 and sg["offset"]) else 0.0 for c, sg in zip(p[5], sig))
            out.append(EECandidate(float(p[0]), float(p[1]), float(p[2]), float(p[3]), params, offs))
    return out


def equation_error_start(layout: ParameterLayout, experiments: Sequence[Experiment],
                         offsets: Sequence[bool]) -> ParameterSet | None:
    """The best of :func:`equation_error_candidates` (None when there is none).

    Parameters
    ----------
    layout : ParameterLayout
        What is free and the start values of the rest.
    experiments : sequence of Experiment
        Slave records.
    offsets : sequence of bool
        Whether each record has an output offset.
    """
    c = equation_error_candidates(layout, experiments, offsets, n=1)
    return c[0].params if c else None


def _delayed_system(s: dict, W: np.ndarray, Wd: np.ndarray, alpha: float, d: int, top: int, unknown, free,
                    ref, e: int, n_rec: int, offsets: bool):
    """The least-squares system of eq. (5) for one record with its input ``d`` samples earlier than its
    output (:func:`telemicro_id.records.delayed`): the output side (q, q', q'', the bristle memory) from
    sample ``top`` (the longest delay tried) on, the input side (v, F2) from top - d, so that every delay
    is scored on the same outputs; the columns and right-hand side of :func:`_scan`.  Two smoothing
    windows at either end are left out: there the Savitzky-Golay fit is one-sided (and the filter of a
    fast record starts), and its derivatives carry most of the error (measured on rig 3's 0.2 s step:
    59 % of the equation error in its last 50 samples, window 11; on its 1 Hz loop 46 % in its first
    window of 193), which moves with the record's last samples, not with the delay."""
    n, m = len(s["q"]), 2 * s["win"]
    eq = s["eq"]
    o, i = slice(top + m, n - m), slice(top + m - d, n - m - d)
    cut = {"v": eq["v"][i], "F2": eq["F2"][i], "q": eq["q"][o], "qd": eq["qd"][o], "qdd": eq["qdd"][o]}
    F, b = _fixed_columns({"eq": cut, "q": s["q"][o], "offset": s["offset"]}, unknown, free, ref, e, n_rec,
                          offsets)
    w, wd = W[o], Wd[o] / alpha
    cols = [F] + [-c[:, None] for c, name in ((w, "Fs"), (wd, "sigma1")) if name in free]
    for c, name in ((w, "Fs"), (wd, "sigma1")):
        if name not in free:
            b = b + ref[name] * c
    return np.hstack(cols), b


def delay_scan(layout: ParameterLayout, experiments: Sequence[Experiment], offsets: Sequence[bool],
               delays: Sequence[int], at: int = 0, factors: Sequence[int] | None = None,
               weights: np.ndarray | None = None) -> tuple[list[tuple], np.ndarray]:
    """The equation error of eqs. (5)-(6) with the output ``d`` samples later than the input, for each d.

    The best grid point (alpha, Fc/Fs, v_st) of :func:`equation_error_candidates` on the records shifted
    by ``at`` samples (:func:`telemicro_id.records.delayed`) and decimated by ``factors`` (as the fit's
    start reads them) is held, and eq. (5), linear in the rest, solved again at the records' own rate
    for every delay: the bristle memory and the smoothed q, q', q'' are computed once, a delay only
    pairs the input of sample k with them at k + d.  The grid point is the one of delay ``at``: measured
    on rig 3's 0.2 s step delayed by 2 samples, the point of d = 0 put the least equation error at
    d = 1 (a fast record's curve shape absorbs part of the lag), the point of d = 1 at d = 2.  Each
    record is weighted by the inverse of its rms equation error at d = 0 (as the scan weights its
    records), or by ``weights``.  The input of a slow record is taken at mid-sample as on a fast one
    (:func:`_signals`): measured on rig 3's 1 Hz loop at 10 kHz with its true parameters, the equation
    error with the input as held was least between d = 0 and d = 1, with it at mid-sample at d = 0.

    Parameters
    ----------
    layout : ParameterLayout
        What is free and the start values of the rest.
    experiments : sequence of Experiment
        Slave records at their own sample rate.
    offsets : sequence of bool
        Whether each record has an output offset.
    delays : sequence of int
        The delays tried [samples], each shorter than every record by more than 5 samples.
    at : int, optional
        The delay of the grid scan [samples].
    factors : sequence of int, optional
        Decimation of each record for the grid scan (default 1).
    weights : numpy.ndarray, optional
        The records' weights (default: from d = 0).

    Returns
    -------
    (list of (int, float, list of numpy.ndarray), numpy.ndarray)
        Per delay: d, the weighted sum of squared equation errors [N^2] over the outputs from sample
        max(delays) on (the same for every d) and each record's weighted residual (empty when the scan
        has no candidate: no force-scale parameter held, a record too short); and the weights.
    """
    factors = factors or [1] * len(experiments)
    grid = [decimate(delayed(e, at), f) for e, f in zip(experiments, factors)]
    cands = equation_error_candidates(layout, grid, offsets, n=1)
    if not cands:
        return [], np.ones(len(experiments))
    c, ref, free = cands[0], layout.reference, set(layout.free)
    unknown = _unknown(free)
    fast = _fast(experiments)
    sig = [_signals(e, o, fast) for e, o in zip(experiments, offsets)]
    if any(s is None for s in sig):
        return [], np.ones(len(experiments))
    if not fast:  # the ZOH input at t_k: the mean of the values held before and after it (as on fast records)
        for s in sig:
            s["eq"] = dict(s["eq"], v=0.5 * (s["v"] + np.concatenate([s["v"][:1], s["v"][:-1]])))
    mem = []
    for s in sig:
        W = _bristle_memory(s["dq"], np.array([c.alpha]), _stribeck_ratio(s["qd"], c.rho, c.v_st)[:, None])[:, 0]
        mem.append((s["pre"](W), s["pre"](np.gradient(W, s["Ts"]))))
    any_off = any(s["offset"] for s in sig)
    top = max(int(d) for d in delays)

    def solve(d, weights):
        systems = [_delayed_system(s, W, Wd, c.alpha, d, top, unknown, free, ref, e, len(sig), any_off)
                   for e, (s, (W, Wd)) in enumerate(zip(sig, mem))]
        A = np.vstack([a * w for (a, _), w in zip(systems, weights)])
        b = np.concatenate([bb * w for (_, bb), w in zip(systems, weights)])
        _, x = _nnls_gram(A.T @ A, A.T @ b, float(b @ b))
        r = b - A @ x
        edges = np.cumsum([len(bb) for _, bb in systems])[:-1]
        return float(r @ r), np.split(r, edges)

    if weights is None and len(sig) == 1:
        weights = np.ones(1)
    if weights is None:
        _, res0 = solve(0, np.ones(len(sig)))
        weights = 1.0 / np.maximum([math.sqrt(float(np.mean(r * r))) for r in res0], 1e-300)
        weights /= weights.max()
    return [(int(d), *solve(int(d), weights)) for d in delays], weights
