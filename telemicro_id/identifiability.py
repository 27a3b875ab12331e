"""What the data can and cannot determine: sensitivities, intervals, residual tests.

For a fitted model (:class:`telemicro_id.estimation.FitResult`) this module computes

* the scaled sensitivity matrix ``S = d y_hat / d log p / s_e`` of the simulated output with
  respect to the log of *every* model parameter (fixed ones too), each record's rows divided
  by its residual noise level ``s_e``; initial states and offsets are nuisance parameters
  and are projected out;
* its singular values and the directions of the small ones, named by the parameters they
  move (e.g. the common force scale ``M2, B2, K2, K_prime, sigma0, ...`` or ``B2 - sigma2``);
* the Gauss-Newton covariance of the free parameters, ``(J' J)^-1`` with ``J`` the scaled
  sensitivity of the free columns (and the nuisance), from which standard deviations,
  95 % intervals (in log scale, so they stay positive) and correlations follow; a record whose noise a
  sensor's low-pass correlated (:func:`telemicro_id.records.noise_colour`) has its rows divided by
  ``s_e sqrt(tau)`` instead, tau = 1 + 2 sum rho_k of that noise: its N samples carry the information
  of N/tau independent ones on a parameter whose sensitivity is slow against the noise's correlation
  time (exact there, conservative for a fast one);
* residual whiteness (autocorrelation) and cross-correlation with the input;
* the parameters the fit held by its own decisions (:func:`held_by_decision`) are not known: their
  columns are in ``J`` and marginalised out, and their offset from where the records put them
  (:func:`_held_step`) is added (:func:`_with_bias`), so no interval is conditional on a value the
  records could not determine ("identifiable only given X = value" says when it would be);
* whether the records determine the response at another input (:func:`response_uncertainty`): the
  predicted output std on a standard validation input against the noise.

A free parameter is called identifiable when its 95 % interval is narrower than
``REL_HALF_WIDTH`` (±5 %) of its value; a structurally unidentifiable combination
(zero singular value) is named whatever the threshold.
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Mapping, Sequence

import numpy as np

from .layout import RATIO_MIN
from .records import noise_colour
from .simulate import nrmse

__all__ = ["REL_HALF_WIDTH", "RESPONSE_STD_LIMIT", "sensitivities", "analyse", "residual_tests", "held_by_decision",
           "response_uncertainty", "validation_experiment", "score_decrease",
           "score_decreases"]

#: A free parameter is "identifiable" when its 95 % interval lies within ±5 % of the value.
REL_HALF_WIDTH = 0.05
SV_WEAK = 1e-3
#: ``_free_covariance(..., stable=True)`` takes the QR when the Gram's smallest eigenvalue is below this
#: fraction of its largest: the Gram's rounding (~eps of the largest) then moves a small eigenvector's
#: components by ~eps/1e-10 = 2e-6 and a unit column's variance through it by up to (2e-6)^2/1e-10 = 4e-2.
STABLE_GRAM = 1e-10
Z95 = 1.959963984540054


def record_sensitivities(r, theta: np.ndarray, offset: bool, rest: bool = False):
    """Output sensitivities of one :class:`telemicro_id.records.Record` along its state guess.

    Returns ``(S_theta, S_nuisance)``: N x n_theta, d y_hat / d log p (physical output units),
    and N x (nx [+1]), d y_hat / d x0 (scaled states) [and d y_hat / d offset]; no d y_hat / d x0
    columns when the fit held the record's initial state at rest (``rest``)."""
    k = r.kernels
    N, nx = r.N, k.nx
    Jx, Jt = _step_jacobians(r, [theta])
    nth = k.ntheta
    P, C = _affine_scan(Jx[0], Jt[0])  # d x_n / d theta from 0, d x_n / d x_0 from the identity
    St = np.zeros((N, nth))
    Sx = np.zeros((N, nx))
    Sx[0, 0] = 1.0
    St[1:], Sx[1:] = C[:, 0, :], P[:, 0, :]
    St *= r.D[0]
    Sx *= r.D[0]
    if rest:
        Sx = Sx[:, :0]
    nuis = np.column_stack([Sx, np.ones(N)]) if offset else Sx
    return St, nuis


#: Samples per chunk of :func:`_affine_scan` (measured 2026-12-17 on 20 000 / 300 000 samples, nx 3, 10
#: columns: 16 -> 0.0096 / 0.34 s, 32 -> 0.0075 / 0.25 s, 64 -> 0.0064 / 0.23 s, 256 -> 0.0075 / 0.23 s CPU).
SCAN_CHUNK = 64


def _affine_scan(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The linear recursion s_{n+1} = A_n s_n + B_n along a record, every n at once: ``(P, C)`` with
    ``P[n] = A_n ... A_0`` (s_{n+1} from s_0 = I, B = 0) and ``C[n]`` = s_{n+1} from s_0 = 0.  Work linear
    in the record: the record cut in chunks of :data:`SCAN_CHUNK` samples, each chunk's recursion run
    from zero for all chunks at once (SCAN_CHUNK batched steps), the chunks' end maps composed by
    :func:`_doubling_scan` (N / SCAN_CHUNK of them), then every sample's local map applied to the end of
    the chunk before.  The doubling over all N samples it replaces took log2 N passes: 1.10 s CPU on
    300 000 samples (nx 3, 10 columns) against 0.033 s on 20 000 (33x for 15x); this takes 0.23 s and
    0.0064 s, the same values within 7e-14 relative (the products summed in another order).  On
    convergence-study truth 11's 2 s loop the loop over the samples in Python cost 0.075-0.093 s CPU.
    ``A``: (n, nx, nx), ``B``: (n, nx, m)."""
    n, nx = A.shape[0], A.shape[1]
    L = min(SCAN_CHUNK, max(n, 1))
    c = -(-n // L)
    pad = c * L - n  # identity maps after the end change nothing before it
    Ab = np.concatenate([A, np.broadcast_to(np.eye(nx), (pad, nx, nx))]).reshape(c, L, nx, nx)
    Bb = np.concatenate([B, np.zeros((pad,) + B.shape[1:])]).reshape(c, L, *B.shape[1:])
    P, C = np.empty_like(Ab), np.empty_like(Bb)
    P[:, 0], C[:, 0] = Ab[:, 0], Bb[:, 0]
    for j in range(1, L):
        P[:, j] = Ab[:, j] @ P[:, j - 1]
        C[:, j] = Ab[:, j] @ C[:, j - 1] + Bb[:, j]
    Pe, Ce = _doubling_scan(P[:, -1].copy(), C[:, -1].copy())  # each chunk's end from s_0
    C[1:] += P[1:] @ Ce[:-1, None]
    P[1:] = P[1:] @ Pe[:-1, None]
    return P.reshape(c * L, nx, nx)[:n], C.reshape(c * L, *B.shape[1:])[:n]


def _doubling_scan(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_affine_scan`'s ``(P, C)`` by Hillis-Steele: log2 n passes of batched products, each
    composing a map with the one ``d`` before (n log n work: for the few chunk ends only)."""
    P, C = A.copy(), B.copy()
    d = 1
    while d < len(A):
        C[d:] = P[d:] @ C[:-d] + C[d:]  # the right-hand sides use the previous pass's P and C
        P[d:] = P[d:] @ P[:-d]
        d *= 2
    return P, C


def _rest(result) -> list[bool]:
    """Per record: whether the fit held its initial state at rest (``extra["x0_rest"]``, which
    :func:`telemicro_id.shooting.output_error_fit` records on every result it returns)."""
    rest = result.extra.get("x0_rest", False)
    return [bool(rest)] * len(result.experiments) if isinstance(rest, bool) else [bool(r) for r in rest]


def sensitivities(result):
    """Per record: output sensitivities w.r.t. log-parameters and w.r.t. the nuisance.

    Parameters
    ----------
    result : FitResult
        A fit (its parameters, state trajectories and records).

    Returns
    -------
    list of (S_theta, S_nuisance)
        ``S_theta``: N x n_theta, d y_hat / d log p (physical output units);
        ``S_nuisance``: N x (nx [+1]), d y_hat / d x0 (scaled states) and d y_hat / d offset.
    """
    theta = _log_theta(result)
    offsets = result.extra.get("offset", [False] * len(result.experiments))
    return [record_sensitivities(r, theta, r.offset, rest) for r, rest in zip(_records(result, offsets), _rest(result))]


def _log_theta(result) -> np.ndarray:
    """The fit's log-parameters (K_quad, K_pos: log |p|, the sign in the kernel)."""
    return np.log(np.maximum(np.abs(np.asarray(result.params.vector())), 1e-300))


def _records(result, offsets) -> list:
    """The fit's records as its NLP scaled them (``offsets``: whether each record's output offset is
    estimated), on its state trajectories."""
    from .records import make_record  # the same scaling as the fit

    return [make_record(result.model, exp, result.params, bool(o), result.abs_eps, states=X,
                        bias=result.estimates_bias, bias0=result.bias(e))
            for e, (exp, X, o) in enumerate(zip(result.experiments, result.states, offsets))]


#: The last :func:`_record_terms` computed: ``(result, key, terms)`` (one entry, replaced whole).
_LAST_TERMS: tuple | None = None


def _record_terms(result, offsets, rests) -> list | None:
    """Per record ``(record, weight, S_theta, S_nuisance)`` at ``result`` for the score and Wald tests:
    the sensitivities (:func:`record_sensitivities`, ``rests``: whether each record's initial state is
    held) and the weight 1 / (sigma sqrt(2 N_all)) that puts them in the NLP's misfit units; None when
    some sensitivity is not finite there.  Read-only arrays.  The last one is kept for the same result
    object at the same parameters and flags: the structure's re-tests score the flat curve
    (:func:`score_decreases`) and then a held M2 (:func:`score_decrease`) at the same answer, one
    sensitivity propagation for both (measured 0.1-0.2 s on a 2 s, 10 kHz loop)."""
    global _LAST_TERMS
    theta = _log_theta(result)
    key = (theta.tobytes(), tuple(bool(o) for o in offsets), tuple(bool(r) for r in rests))
    last = _LAST_TERMS
    if last is not None and last[0] is result and last[1] == key:
        return last[2]
    recs = _records(result, offsets)
    n_all = float(sum(r.N for r in recs))
    out = []
    for r, rest in zip(recs, rests):
        with np.errstate(all="ignore"):
            St, Sn = record_sensitivities(r, theta, r.offset, rest)
        if not _finite(St, Sn):
            out = None
            break
        St.flags.writeable = Sn.flags.writeable = False
        out.append((r, 1.0 / (r.sigma * math.sqrt(2.0 * n_all)), St, Sn))
    _LAST_TERMS = (result, key, out)
    return out


def score_decrease(result, name: str, offsets) -> tuple[float, float]:
    """``(decrease, step)``: the misfit decrease that freeing the held parameter ``name`` would bring at ``result``: the
    Gauss-Newton step of the score (Lagrange-multiplier) test, (r' s_perp)^2 / (s_perp' s_perp), with
    ``r`` the weighted residual and ``s_perp`` the sensitivity of the output to log(``name``) with its
    projection on the free columns and each record's initial states and offset removed (the free
    columns re-adjust along), in the units of the NLP's misfit (``extra["data_cost"]``,
    :func:`telemicro_id.shooting.data_cost`), and that Gauss-Newton step in log(``name``).  Nearly free
    at a converged fit: one sensitivity propagation along its trajectories.  Nan when the sensitivities
    are not finite there.

    Parameters
    ----------
    result : FitResult
        A converged fit with ``name`` held.
    name : str
        A held parameter, e.g. ``"M2"``.
    offsets : sequence of bool
        Whether each record's output offset was estimated.
    """
    lay = result.layout
    i = result.params.names.index(name)
    terms = _record_terms(result, offsets, _rest(result))
    if terms is None:
        return math.nan, math.nan
    b = np.concatenate([St[:, i] * w for _, w, St, _ in terms])
    return _score(b, _free_basis(terms, lay), _weighted_residual(result, terms))


def _score(b: np.ndarray, U: np.ndarray | None, resid: np.ndarray) -> tuple[float, float]:
    """``(decrease, step)`` of :func:`score_decrease` from the held column's weighted sensitivity ``b``,
    the orthonormal basis ``U`` it is projected off (:func:`_free_basis`; None: nothing to project) and
    the weighted residual ``resid`` (:func:`_weighted_residual`)."""
    s_perp = b if U is None else (b[:, None] - U @ (U.T @ b[:, None]))[:, 0]
    den = float(s_perp @ s_perp)
    if den <= 0:
        return 0.0, 0.0
    g = float(resid @ s_perp)
    return g * g / den, g / den


def _weighted_residual(result, terms) -> np.ndarray:
    """The records' output residuals at ``result`` in the NLP's misfit units (``terms``' weights)."""
    return np.concatenate([(r.y - np.asarray(X)[0] - off) * w
                           for (r, w, _, _), X, off in zip(terms, result.states, result.offsets)])


#: The last :func:`_free_basis` computed: ``(terms, layout, basis)``.
_LAST_BASIS: tuple | None = None


def _free_basis(terms, lay) -> np.ndarray | None:
    """The orthonormal basis (:func:`_basis`) of the weighted sensitivities of ``lay``'s free columns and
    each record's nuisance in ``terms`` (:func:`_record_terms`), which a score test projects out; None
    when there are none.  The last one is kept for the same terms and layout objects (a second score
    test at the same answer, as :func:`_record_terms` keeps its sensitivities)."""
    global _LAST_BASIS
    last = _LAST_BASIS
    if last is not None and last[0] is terms and last[1] is lay:
        return last[2]
    B = _stacked([(St @ lay.T * w, Sn * w) for _, w, St, Sn in terms], lay.nf)
    U = _basis(B) if B.shape[1] else None
    _LAST_BASIS = (terms, lay, U)
    return U


def score_decreases(result, name: str, variants: Sequence[Mapping[str, float]], offsets) -> list[tuple[float, float]]:
    """:func:`score_decrease` of the held parameter ``name`` at ``result`` with each of ``variants``' values
    replaced (e.g. ``{"v_st": v}``), in one pass: ``[(decrease, step)]``, equal to the one-by-one
    ``score_decrease(replace(result, params=result.params.replace(**v)), name, offsets)`` to rounding.

    Shared: the records (their scaling and kernels do not depend on values that keep the structure and
    signs), the residuals, the sensitivities at ``result`` (:func:`record_sensitivities`) and the
    projection of its free columns (both kept for a later test at ``result``: :func:`_record_terms`,
    :func:`_free_basis`), used for a variant whose free-column sensitivities equal ``result``'s to
    rounding (:data:`SHARED_RTOL`).  Per variant only what differs is computed: its step Jacobians are
    evaluated (one compiled call, straight into numpy), and where its state Jacobians equal
    ``result``'s, only the parameter columns that differ are propagated.
    On a flat Stribeck curve (Fc = Fs, eq. (6)) v_st does not act: the trajectory, the state Jacobians
    and every column but d/d log Fc and d/d log Fs are the same at every v_st, and the free column that
    moves Fc and Fs together is too (to rounding).  A variant where that does not hold is computed
    one by one.

    Parameters
    ----------
    result : FitResult
        A converged fit with ``name`` held.
    name : str
        A held parameter, e.g. ``"Fc"``.
    variants : sequence of mappings
        Each ``parameter name -> value`` replaced at ``result``, e.g. ``{"v_st": 1e-4}``.
    offsets : sequence of bool
        Whether each record's output offset was estimated.
    """
    alts = [result.params.replace(**v) for v in variants]
    one = [replace(result, params=p) for p in alts]
    if not alts:
        return []
    if any(p.structure != result.params.structure or p.signs() != result.params.signs() for p in alts):
        return [score_decrease(r, name, offsets) for r in one]
    lay = result.layout
    i = result.params.names.index(name)
    terms = _record_terms(result, offsets, _rest(result))
    if terms is None:
        return [score_decrease(r, name, offsets) for r in one]
    thetas = [_log_theta(result)] + [_log_theta(r) for r in one]
    alone = set()                                   # variants computed one by one
    moved = [[] for _ in one]                       # per variant, per record: {column: its sensitivity}
    for r, _, _, _ in terms:
        Jx, Jt = _step_jacobians(r, thetas)
        pairs = []                                  # (variant, column) whose Jt differs from the result's
        for k in range(len(one)):
            if not np.array_equal(Jx[k + 1], Jx[0]):
                alone.add(k)
            elif k not in alone:
                pairs += [(k, int(j)) for j in np.flatnonzero(np.any(Jt[k + 1] != Jt[0], axis=(0, 1)))]
        S = _propagated(Jx[0], np.stack([Jt[k + 1][..., j] for k, j in pairs], axis=-1)) * r.D[0] if pairs else None
        for k in range(len(one)):
            moved[k].append({j: S[:, c] for c, (kk, j) in enumerate(pairs) if kk == k})
    # a variant's free-column sensitivities differ from the result's only through its moved columns
    U = _free_basis(terms, lay)
    scale = np.maximum(np.max(np.abs(np.concatenate([St @ lay.T * w for _, w, St, _ in terms])), axis=0), 1e-300)
    shared = {}                                     # variant -> its held column's weighted sensitivity
    for k in range(len(one)):
        if k in alone or not all(_finite(*m.values()) for m in moved[k]):
            continue
        delta = np.concatenate([sum((np.outer(c - St[:, j], lay.T[j]) for j, c in m.items()),
                                    np.zeros((St.shape[0], lay.nf))) * w for m, (_, w, St, _) in zip(moved[k], terms)])
        if np.all(np.max(np.abs(delta), axis=0) <= SHARED_RTOL * scale):
            shared[k] = np.concatenate([m.get(i, St[:, i]) * w for m, (_, w, St, _) in zip(moved[k], terms)])
    res = _weighted_residual(result, terms)
    out = {k: score_decrease(one[k], name, offsets) for k in range(len(one)) if k not in shared}
    out.update({k: _score(b, U, res) for k, b in shared.items()})
    return [out[k] for k in range(len(one))]


#: :func:`score_decreases` shares the result's projection with a variant whose free-column
#: sensitivities differ from the result's by at most this, relative to each column's largest value
#: (rounding: on a flat curve they are the same sums of other terms).
SHARED_RTOL = 1e-12


def _step_jacobians(r, thetas) -> tuple[np.ndarray, np.ndarray]:
    """``(Jx, Jt)`` of the compiled step along record ``r``'s state guess at each log-parameter vector of
    ``thetas``: arrays V x (N-1) x nx x nx and V x (N-1) x nx x n_theta, written by CasADi straight into
    numpy (``Function.buffer``: the DM -> numpy copy costs more than the evaluation on 20 000 samples).
    The buffer holds each sample's structural nonzeros (column-major), scattered here into the dense
    blocks: a Jacobian with structural zeros (the master's, 6 of 9 and 8 of 12) has fewer values than
    its dense block."""
    k = r.kernels
    n, nx, nth = r.N - 1, k.nx, k.ntheta
    buf, evaluate = k.mapped("J", n, shared=True).buffer()
    # CasADi matrices are column-major: an (rows x cols) one is a C-ordered numpy (cols, rows)
    xs = np.ascontiguousarray((r.X0 / r.D[:, None])[:, :-1].T)
    u = np.ascontiguousarray(r.U[:, :-1].T, dtype=float)
    d = np.ascontiguousarray(r.D, dtype=float)
    G = np.empty((n, k.J.sparsity_out(0).nnz()))
    pats = [k.J.sparsity_out(o).get_triplet() for o in (1, 2)]  # (rows, cols) of each nonzero, in order
    nz = [np.empty((n, len(rows))) for rows, _ in pats]
    Jx, Jt = np.zeros((len(thetas), n, nx, nx)), np.zeros((len(thetas), n, nth, nx))
    ths = [np.ascontiguousarray(th, dtype=float) for th in thetas]
    for a, arg in enumerate((xs, u, None, d)):
        if arg is not None:
            buf.set_arg(a, memoryview(arg))
    buf.set_res(0, memoryview(G))
    buf.set_res(1, memoryview(nz[0]))
    buf.set_res(2, memoryview(nz[1]))
    for v, th in enumerate(ths):
        buf.set_arg(2, memoryview(th))
        evaluate()
        Jx[v][:, pats[0][1], pats[0][0]] = nz[0]
        Jt[v][:, pats[1][0], pats[1][1]] = nz[1]  # the kernel's (dG/dtheta)': rows theta, columns states
    return Jx.transpose(0, 1, 3, 2), Jt.transpose(0, 1, 3, 2)


def _propagated(Jx: np.ndarray, Jt: np.ndarray) -> np.ndarray:
    """N x m: the first state's sensitivity to ``m`` parameter columns, propagated through the step's
    Jacobians ``Jx`` ((N-1) x nx x nx) and ``Jt`` ((N-1) x nx x m) from zero, in scaled states (as
    :func:`record_sensitivities` does, by :func:`_affine_scan`, for given columns)."""
    S = np.zeros((Jt.shape[0] + 1, Jt.shape[2]))
    S[1:] = _affine_scan(Jx, Jt)[1][:, 0, :]
    return S


def wald_increase(result, nulls: Sequence[Mapping[str, float]], offsets) -> list[float]:
    """The misfit increase that holding free columns at each null's values would bring at ``result``, by
    the Gauss-Newton quadratic model: ||P_perp J_g d||^2, ``d`` the log-factor from each column's value to
    its null value, ``J_g`` the weighted output sensitivity to those columns, its projection on the other
    free columns and each record's initial states and offset removed (they re-adjust along) -- the Wald
    counterpart of :func:`score_decrease`, in the same units (``extra["data_cost"]``), one sensitivity
    propagation for all nulls.  Nan when the sensitivities are not finite there.

    Parameters
    ----------
    result : FitResult
        A converged fit with the nulls' columns free.
    nulls : sequence of mappings
        Each ``column name -> value`` under a null, e.g. ``{"Fc/Fs": 1.0}`` or ``{"M2": 2.17}``.
    offsets : sequence of bool
        Whether each record's output offset was estimated.
    """
    lay = result.layout
    terms = _record_terms(result, offsets, _rest(result))
    if terms is None:
        return [math.nan] * len(nulls)
    sens = [(St @ lay.T * w, Sn * w) for _, w, St, Sn in terms]
    out = []
    for null in nulls:
        idx = [lay.column_names.index(n) for n in null]
        d = np.array([math.log(float(v) / lay.columns[j].value(result.params)) for j, v in zip(idx, null.values())])
        rest = [j for j in range(lay.nf) if j not in idx]
        v = _project_out(np.concatenate([Js[:, idx] @ d for Js, _ in sens])[:, None],
                         _stacked([(Js[:, rest], Sn) for Js, Sn in sens], len(rest)))[:, 0]
        out.append(float(v @ v))
    return out


def _finite(*arrays) -> bool:
    """Every entry of every array finite (sensitivities of a diverged point are not)."""
    return all(bool(np.all(np.isfinite(a))) for a in arrays)


def predicted_std(layout, records, offsets) -> np.ndarray:
    """Standard deviation of each free column's log-factor that the records *would* give at
    ``layout.reference``: the Gauss-Newton covariance of the output-error fit with the noise of
    each record (initial states and offsets estimated along).  A value above 1 means the data
    do not pin the column down to within a factor e: the records do not excite it.  The covariance
    is the rounding-stable one (``_free_covariance(..., stable=True)``): the screens decide on it.

    Raises ``FloatingPointError`` when the sensitivities are not finite at that point (a start whose
    trajectory leaves the model's range: it tells nothing about what the records excite)."""
    theta = layout.theta_ref
    Tm = layout.T
    blocks = []
    for r, o in zip(records, offsets):
        with np.errstate(all="ignore"):  # not finite is raised below, with the record named
            St, Sn = record_sensitivities(r, theta, bool(o))
        if not _finite(St, Sn):
            raise FloatingPointError(f"the sensitivities are not finite at this point on {r.exp.name}")
        blocks.append((St @ Tm / r.sigma, Sn / r.sigma))
    return np.sqrt(np.maximum(np.diag(_free_covariance(blocks, layout.nf, stable=True)), 0.0))


def _stacked(blocks, nf: int, prior_rows: np.ndarray | None = None) -> np.ndarray:
    """The Jacobian of per-record (J_free, J_nuisance) blocks: the free columns shared, each record's
    nuisance its own columns (block diagonal), then optional prior rows on the free columns."""
    nn = sum(b[1].shape[1] for b in blocks)
    Ntot = sum(b[0].shape[0] for b in blocks) + (0 if prior_rows is None else prior_rows.shape[0])
    J = np.zeros((Ntot, nf + nn))
    row, col = 0, nf
    for A, B in blocks:
        n = A.shape[0]
        J[row:row + n, :nf] = A
        J[row:row + n, col:col + B.shape[1]] = B
        row += n
        col += B.shape[1]
    if prior_rows is not None:
        J[row:, :nf] = prior_rows
    return J


def _free_covariance(blocks, nf: int, prior_rows: np.ndarray | None = None, stable: bool = False) -> np.ndarray:
    """Covariance of the free columns from per-record (J_free, J_nuisance) blocks (the nuisance of
    each record its own columns) and optional prior rows on the free columns.

    ``stable``: from the SVD of the R factor of a QR of the scaled Jacobian, not from the Gram matrix.
    The Gram's eigenvalues carry a rounding of ~eps times the largest, so a singular value below ~1e-8
    of the largest is noise there and its direction mixes into every column: measured at truth 11's
    step at the paper's values (the convergence study), the smallest singular value 1.06e-9 of the
    largest came out as 4.3e-9 to 6.4e-9 (or negative, every column unseen) under 1e-14 changes of the
    sensitivities, and M2's predicted std as 2.17 or inf; the QR's gives 1.059e-9 and 3.122 each time.
    The QR costs ~100x the Gram (0.07 against 0.0006 s CPU at 20 000 x 14), so it is taken only where the
    Gram's smallest eigenvalue is below :data:`STABLE_GRAM` of its largest; the screens ask for it, the
    report keeps the Gram."""
    J = _stacked(blocks, nf, prior_rows)
    scale = np.maximum(np.linalg.norm(J, axis=0), 1e-300)
    Jn = J / scale
    # the eigen-decomposition of the scaled Gram matrix (columns ~ 20, rows up to 1e6: measured 0.14 s
    # for the SVD of a 20 000-row J, the Gram's eigh in milliseconds); its eigenvalues are the squared
    # singular values, so the same directions are kept (singular values above 1e-12 of the largest)
    lam, V = np.linalg.eigh(Jn.T @ Jn)
    lam, V = lam[::-1], V[:, ::-1]
    if stable and not lam[-1] > STABLE_GRAM * lam[0]:
        _, sv, Vt = np.linalg.svd(np.linalg.qr(Jn, mode="r"), full_matrices=True)
        lam, V = np.concatenate([sv * sv, np.zeros(Jn.shape[1] - len(sv))]), Vt.T
    keep = lam > 1e-24 * max(lam[0], 1e-300)
    Cn = (V[:, keep] / lam[keep]) @ V[:, keep].T
    # directions dropped by ``keep`` are unseen: infinite variance there
    unseen = V[:, ~keep].T
    # a column the output does not depend on (scale 1e-300, whose square underflows to 0): inf, as it is;
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):  # 0/0 there: set to inf below
        C = Cn / np.outer(scale, scale)
    Cs = C[:nf, :nf]
    if unseen.size:
        bad = np.any(np.abs(unseen[:, :nf]) > 1e-6, axis=0)
        Cs[bad, bad] = np.inf
    return Cs


def _project_out(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A minus its least-squares projection on the columns of B."""
    if B.shape[1] == 0:
        return A
    U = _basis(B)
    return A - U @ (U.T @ A)


def _basis(B: np.ndarray) -> np.ndarray:
    """An orthonormal basis of the columns of B (those of its column-normalised singular values above
    1e-10 of the largest), for :func:`_project_out`."""
    Bn = B / np.maximum(np.linalg.norm(B, axis=0), 1e-300)
    U, s, _ = np.linalg.svd(Bn, full_matrices=False)
    return U[:, s > 1e-10 * s[0]]


def residual_tests(r: np.ndarray, u: np.ndarray, max_lag: int = 20) -> dict:
    """Whiteness of ``r`` and its cross-correlation with the input ``u`` (lags 0..max_lag).

    Returns the largest |normalised correlation| at lags 1..max_lag (auto) and 0..max_lag
    (cross), the 95 % band 1.96/sqrt(N) of a white residual, and whether each stays inside.

    Parameters
    ----------
    r : numpy.ndarray
        Residual [unit of the output].
    u : numpy.ndarray
        Input [V].
    max_lag : int, optional
        Largest lag [samples].
    """
    r = np.asarray(r, float) - np.mean(r)
    u = np.asarray(u, float) - np.mean(u)
    N = len(r)
    band = Z95 / math.sqrt(N)
    den = float(np.dot(r, r)) or 1.0
    auto = np.array([np.dot(r[:-k], r[k:]) / den for k in range(1, max_lag + 1)])
    du = math.sqrt(den * (float(np.dot(u, u)) or 1.0))
    cross = np.array([np.dot(u[:N - k], r[k:]) / du for k in range(0, max_lag + 1)])
    return {
        "band95": band,
        "autocorrelation_max": float(np.max(np.abs(auto))),
        "autocorrelation_lag1": float(auto[0]),
        "white": bool(np.max(np.abs(auto)) <= band),
        "cross_correlation_max": float(np.max(np.abs(cross))),
        "uncorrelated_with_input": bool(np.max(np.abs(cross)) <= band),
    }


def _name_direction(v: np.ndarray, names: list[str]) -> str:
    v = v / v[np.argmax(np.abs(v))]
    parts = [(n, c) for n, c in zip(names, v) if abs(c) > 0.1]
    same = all(c > 0 for _, c in parts) and all(abs(c - 1) < 0.05 for _, c in parts)
    if same and len(parts) > 1:
        return "common factor on " + ", ".join(n for n, _ in parts)
    return " ".join(f"{c:+.2f}*log({n})" for n, c in parts)


def _structural(result, S: np.ndarray, names: list[str]) -> list[dict]:
    """The known structural non-identifiabilities of (5)-(6), checked on the sensitivities."""
    out = []
    if result.model != "slave":
        return out
    col = {n: S[:, i] for i, n in enumerate(names)}
    ref = np.linalg.norm(S)
    p = result.params
    # d y / d B2 == d y / d sigma2: in log coordinates S_B2 / B2 == S_sigma2 / sigma2
    if p["B2"] > 0 and p["sigma2"] > 0:
        d = np.linalg.norm(col["B2"] / p["B2"] - col["sigma2"] / p["sigma2"]) / max(
            np.linalg.norm(col["B2"] / p["B2"]), 1e-300)
        out.append({"direction": "B2 - sigma2 (only B2 + sigma2 acts)", "structural": bool(d < 1e-6),
                    "detail": f"|dy/dB2 - dy/dsigma2| / |dy/dB2| = {d:.1e}"})
    from .layout import SLAVE_FORCE_SCALE

    v = np.array([1.0 if n in SLAVE_FORCE_SCALE else 0.0 for n in names])
    d = float(np.linalg.norm(S @ v) / max(ref, 1e-300))
    held = [n for n in SLAVE_FORCE_SCALE if n in result.layout.fixed]
    out.append({"direction": "common factor on " + ", ".join(SLAVE_FORCE_SCALE), "structural": bool(d < 1e-6),
                "detail": f"|S v| / |S| = {d:.1e}; "
                          + (f"set by the fixed {', '.join(held)}" if held else "no parameter fixed: fix K2")})
    return out


def held_by_decision(result) -> list[str]:
    """Parameters the fit held by its own decisions -- a structure test, the excitation screen --
    not given by the user (``--fix``, a ``free`` list) nor held by the model's
    structure: every parameter held now that was free before the records decided
    (``result.extra["held_given"]``, the parameters held before any data-based decision, set by
    :func:`telemicro_id.estimation.fit`), so that a column held together with another one counts
    too (Fs held as not excited holds Fc with it, the Stribeck shape kept: measured on the convergence
    study's truth 11 step, where K' was called identifiable 23 sigma off with Fc left out).  A result
    without that list (a fit of another kind): the single parameters its decisions name.  The Stribeck
    curve held flat adds Fc (a drop below Fs at the held v_st; v_st itself has no sensitivity at Fc = Fs).

    Parameters
    ----------
    result : FitResult
        A fit of :func:`telemicro_id.estimation.fit`.
    """
    from .layout import STRIBECK_GROUP

    names = result.params.names
    fixed = list(result.layout.fixed)
    given = result.extra.get("held_given")
    decisions = result.extra.get("decisions", [])
    if given is not None:
        out = [n for n in fixed if n not in set(given)]
    else:
        out = []
        for d in decisions:
            if not d["fitted"] and d["what"] in names and d["what"] in fixed and d["what"] not in out:
                out.append(d["what"])
    user = set(given or ())
    flat = any(not d["fitted"] and d["what"] == STRIBECK_GROUP for d in decisions)
    if flat and "Fc" in names and "Fc" not in out and "Fc" not in user:
        out.append("Fc")  # the curve held flat: a drop (Fc below Fs) at the held v_st
    return out


#: The standard validation input of :func:`response_uncertainty`, ``VALIDATION_DURATION`` s at
#: ``VALIDATION_FREQUENCY`` Hz (3x the paper's 1 Hz loop) from rest: for records that drive both ways the
#: sine of their largest |voltage| (the convergence study's validation record), for records that never
#: go below 0 V (a unipolar piezo) the raised cosine 0 ... their largest voltage.
VALIDATION_FREQUENCY = 3.0
VALIDATION_DURATION = 1.0
#: The records determine the response at that input when the rms of its predicted standard deviation
#: is at most this multiple of the sensor noise rms (docs/identification.md, "Held parameters and the
#: response at other inputs"): the linearised prediction is pessimistic -- measured on the convergence
#: study, loop fits validating within 1.02x the noise floor predicted up to 1.7x the noise, the
#: converged step fits (3-390x the floor) 19-1.6e4x.
RESPONSE_STD_LIMIT = 3.0
#: The std of log(Fc/Fs) uniform over eq. (6)'s range RATIO_MIN <= Fc/Fs <= 1 (:func:`_physical_covariance`).
RATIO_PRIOR_STD = math.log(1.0 / RATIO_MIN) / math.sqrt(12.0)
#: What records show which columns best (the advice of an undetermined response).
_FRICTION = ("Fs", "Fc", "Fc/Fs", "v_st", "sigma0", "sigma1")
_RATE = ("M2", "B2", "sigma2", "B2+sigma2")


def _physical_covariance(blocks_h, lay, held: list, prior_rows_h, Ch: np.ndarray) -> np.ndarray:
    """``Ch`` (free columns, then the held parameters) with eq. (6)'s range of the Stribeck ratio as a
    prior: RATIO_MIN <= Fc/Fs <= 1, log-uniform, std ln(1/RATIO_MIN)/sqrt(12) on the column Fc/Fs (or
    on a held Fc, which moves the ratio alone).  For the response at another input only: the local
    Gauss-Newton covariance of a barely determined Stribeck curve spans the ratio far beyond eq. (6)
    (measured: a 1 s loop, log-std 513 of Fc/Fs against 7.1 of v_st, the direction of the two that the
    record does not tell apart), and its straight-line extrapolation to another input is then not an
    uncertainty the model can have.  ``Ch`` itself when there is no such column."""
    names = list(lay.column_names) + list(held)
    cols = [j for j, n in enumerate(names) if n == "Fc/Fs" or (n == "Fc" and j >= lay.nf)]
    if not cols:
        return Ch
    rows = np.zeros((len(cols), len(names)))
    for i, j in enumerate(cols):
        rows[i, j] = 1.0 / RATIO_PRIOR_STD
    rows = rows if prior_rows_h is None else np.vstack([prior_rows_h, rows])
    return _free_covariance(blocks_h, len(names), rows)


def validation_experiment(result):
    """The standard validation input of :func:`response_uncertainty` as an experiment (a slave sine, a
    master response to any voltage); None for a model without such a kind.

    Parameters
    ----------
    result : FitResult
        The fit (its model, and its records' sample time and voltage range).
    """
    from telemicro_contract.formats import KINDS

    from .experiments import Experiment

    kind = {"slave": "slave_sine", "master": "master_response"}.get(result.model)
    if kind not in KINDS:
        return None
    Ts = result.experiments[0].sample_time
    lo = min(float(np.min(e.voltage)) for e in result.experiments)
    hi = max(float(np.max(e.voltage)) for e in result.experiments)
    t = np.arange(int(round(VALIDATION_DURATION / Ts))) * Ts
    w = 2 * np.pi * VALIDATION_FREQUENCY * t
    if lo >= 0.0:  # records driven one way only (a unipolar piezo): 0 ... hi from rest, never below 0 V
        v, lo = 0.5 * hi * (1.0 - np.cos(w)), 0.0
    else:  # records that drive both ways: the sine of their largest |voltage|
        hi = max(hi, -lo)
        v, lo = hi * np.sin(w), -hi
    return Experiment(f"validation_{VALIDATION_FREQUENCY:g}Hz_{lo:.3g}_{hi:.3g}V", kind, t, v, np.zeros_like(t), Ts)


def response_uncertainty(result, Tm: np.ndarray, Ch: np.ndarray, hidx: list, noise_rms: float) -> dict | None:
    """Whether the records determine the output at another input: the standard deviation of the fit's
    output on :func:`validation_experiment` that the covariance ``Ch`` of the free columns *and* the
    parameters held by the fit's decisions (``hidx``; their uncertainty from the records alone)
    predicts, sigma_k^2 = a_k' Ch a_k with a_k the sensitivity of sample k to those columns (from rest,
    no nuisance).  ``determined`` when its rms is at most :data:`RESPONSE_STD_LIMIT` x ``noise_rms``.

    Parameters
    ----------
    result : FitResult
        The fit.
    Tm : numpy.ndarray
        Its layout's map of the free columns to the log-parameters (``layout.T``).
    Ch : numpy.ndarray
        Covariance (log scale) of the free columns, then of the held parameters; inf where the
        records do not determine a direction.
    hidx : list of int
        Indices (in the parameter order) of the parameters held by the fit's decisions.
    noise_rms : float
        The sensor noise [unit of the output].

    Returns
    -------
    dict or None
        ``input``, ``std_rms``, ``ratio`` (to ``noise_rms``), ``limit``, ``contributions`` (per column:
        its own share, largest first), ``determined`` and, when not, a ``statement``; None when there is
        no validation input for the model.
    """
    from .records import make_record

    exp = validation_experiment(result)
    if exp is None:
        return None
    names = result.params.names
    cols = list(result.layout.column_names) + [names[i] for i in hidx]
    theta = _log_theta(result)
    out = {"input": f"{VALIDATION_FREQUENCY:g} Hz open-loop sine over {exp.voltage.min():.4g} ... {exp.voltage.max():.4g} V, "
                    f"{VALIDATION_DURATION:g} s from rest", "noise_rms": noise_rms, "std_rms": math.inf,
           "ratio": math.inf, "limit": RESPONSE_STD_LIMIT, "contributions": {}, "determined": False}
    with np.errstate(all="ignore"):
        try:
            r = make_record(result.model, exp, result.params, False, result.abs_eps)
            St, _ = record_sensitivities(r, theta, False)
        except (RuntimeError, ValueError) as exc:
            St = None
            why = f"the fit cannot be simulated on it ({exc})"
    if St is not None and not _finite(St, r.X0[0]):
        St, why = None, "the fit's output or its sensitivities there are not finite"
    if St is None:
        out["statement"] = f"the response at other inputs is not determined: on a {out['input']} {why}"
        return out
    A = np.column_stack([St @ Tm, St[:, hidx]])
    d = np.diag(Ch)
    seen = np.linalg.norm(A, axis=0) > 1e-9 * max(float(np.linalg.norm(A)), 1e-300)
    unknown = seen & ~np.isfinite(d)
    ok = np.isfinite(d)
    Cf = np.where(np.isfinite(Ch), Ch, 0.0)[np.ix_(ok, ok)]
    var = np.einsum("ki,ij,kj->k", A[:, ok], Cf, A[:, ok])
    std_rms = math.inf if unknown.any() else math.sqrt(max(float(np.mean(var)), 0.0))
    contrib = {c: (math.inf if unknown[j] else math.sqrt(float(np.mean(A[:, j] ** 2)) * d[j]))
               for j, c in enumerate(cols) if seen[j]}
    out.update(std_rms=std_rms, ratio=std_rms / max(noise_rms, 1e-300),
               contributions=dict(sorted(contrib.items(), key=lambda kv: -kv[1])))
    out["determined"] = bool(out["ratio"] <= RESPONSE_STD_LIMIT)
    if not out["determined"]:
        out["statement"] = _undetermined_response(out, [names[i] for i in hidx],
                                                  tuple(e.kind for e in result.experiments))
    # the Stribeck curves the records do not reject (stribeck_curve._response_spread): their outputs there, simulated
    spread = result.extra.get("curve_response_rms")
    if out["determined"] and spread is not None and not spread <= RESPONSE_STD_LIMIT * noise_rms:
        out.update(determined=False, curve_spread_rms=spread)
        out["statement"] = (f"these records do not determine the response at other inputs: on a {out['input']} the "
                            f"Stribeck curves they do not reject differ in output by up to {spread:.3g} rms, "
                            f"{spread / max(noise_rms, 1e-300):.3g}x the noise rms (the curve's depth and v_st trade "
                            "along a valley); record next: "
                            + _friction_record(tuple(e.kind for e in result.experiments)) + ", and fit it together with these")
    return out


def _friction_record(kinds: tuple) -> str:
    """The record that shows the friction next, given the records' ``kinds``: a loop already recorded asks
    for one at another frequency or amplitude, otherwise a hysteresis loop."""
    return ("an open-loop sine at another frequency or amplitude than the loop(s) recorded" if "slave_sine" in kinds else
            "an open-loop sine that slides the stage back and forth (a hysteresis loop, e.g. 1 Hz)")


def _undetermined_response(resp: dict, held: list, kinds: tuple = ()) -> str:
    """The sentence of an undetermined response: how far, from what, and what to record next (``kinds``:
    the records' kinds -- a loop already recorded asks for one at another frequency or amplitude)."""
    top = [c for c, v in resp["contributions"].items() if v > 0.3 * RESPONSE_STD_LIMIT * resp["noise_rms"]][:4]
    who = ", ".join(c + (" (held)" if c in held else "") for c in top)
    size = ("is not bounded" if not math.isfinite(resp["ratio"]) else
            f"has a predicted std of {resp['std_rms']:.3g} rms, {resp['ratio']:.3g}x the noise rms")
    nxt = []
    if any(c in _FRICTION for c in top):
        nxt.append(_friction_record(kinds) + ", for the friction")
    if any(c in _RATE for c in top):
        nxt.append("a faster sine for the inertia and damping" if any(k.endswith("_step") for k in kinds) else
                   "a step (or a faster sine) for the inertia and damping")
    if not nxt:
        nxt.append(f"the {resp['input']} itself")
    return (f"these records do not determine the response at other inputs: on a {resp['input']} the fit's output "
            f"{size}" + (f", mostly from {who}" if who else "") + "; record next: " + "; ".join(nxt) +
            ", and fit it together with these")


def ci95_log(value: float, rel_std: float) -> list | None:
    """95 % interval of a log-scale parameter: ``value * exp(+-1.96 * rel_std)``.

    ``None`` when the interval spans more than e^50 either way (the data say nothing about the
    parameter; ``math.exp`` would overflow for the huge standard deviations of a direction the
    record does not excite)."""
    if not math.isfinite(rel_std) or Z95 * rel_std >= 50.0:
        return None
    return [value * math.exp(-Z95 * rel_std), value * math.exp(Z95 * rel_std)]


def analyse(result) -> dict:
    """Identifiability report, standard deviations and residual tests of a fit.

    Parameters
    ----------
    result : FitResult
        A fit (priors in ``result.extra["priors"]`` enter as pseudo-observations).

    Returns
    -------
    dict
        ``singular_values`` (relative, all parameters), ``unidentifiable_directions`` (named),
        ``columns`` (per free column: value, std, ci95, identifiable), ``parameters``
        (per parameter: std, ci95, status), ``correlation`` (free columns), ``noise``,
        ``residuals`` (per record), ``statement`` (a few sentences).
    """
    result = _likeliest_drop(result)
    lay = result.layout
    names = result.params.names
    with np.errstate(all="ignore"):
        sens = sensitivities(result)
    bad = [exp.name for exp, (St, Sn), X in zip(result.experiments, sens, result.states) if not _finite(St, Sn, X[0])]
    if bad:
        return _undetermined(result, f"the output or its sensitivities are not finite at this point on "
                                     f"{', '.join(bad)} ({result.status}): no interval can be computed there")
    try:
        return _analyse(result, lay, names, sens)
    except np.linalg.LinAlgError as exc:
        return _undetermined(result, f"the sensitivities at this point cannot be decomposed ({exc}; "
                                     f"{result.status}): no interval can be computed there")


def _likeliest_drop(result):
    """``result`` analysed at the v_st where its records point most at a drop, when the fit held the
    Stribeck curve flat (Fc = Fs) by its own decision and v_st with it: the largest score decrease of a
    held log Fc below Fs (:func:`score_decreases`) over the velocities the flat-curve re-test scans
    (:data:`telemicro_id.stribeck_curve.VST_SCORE_FACTORS` times the records' largest |q2dot|).  Else
    ``result`` itself.

    Why: at Fc = Fs, v_st has no effect (eq. (6)): the trajectory, and every column but the held Fc's,
    are the same at any v_st, so the held value (a start, a decimated fit's leftover) only picks the
    direction in which the held curve's uncertainty and bias (:func:`_held_step`) are linearised.  v_st
    is a nuisance parameter present only under the alternative (a drop); the records' own choice is the
    one whose score is largest, the sup-score of Davies' problem.  Measured on the wider set's truth 1
    (loop + step, truth Fc/Fs 0.9, v_st 1.86e-4 m/s): held at v_st = 1.85e-7 m/s the held Fc column is
    nearly zero and sigma0, sigma1 were called identifiable 4.3 and 6.3 sigma off; the re-test's largest
    score is at 1.66e-4 m/s."""
    from .layout import STRIBECK_GROUP
    from .stribeck_curve import VST_SCORE_FACTORS
    from .structure import _record_velocities

    p = result.params
    held = held_by_decision(result)
    flat = any(not d["fitted"] and d["what"] == STRIBECK_GROUP for d in result.extra.get("decisions", []))
    if not (flat and "Fc" in held and "v_st" in held and math.isclose(p["Fc"], p["Fs"], rel_tol=1e-9)):
        return result
    vs = [f * _record_velocities(result.experiments)[1] for f in VST_SCORE_FACTORS]
    offsets = result.extra.get("offset", [False] * len(result.experiments))
    scored = score_decreases(result, "Fc", [{"v_st": v} for v in vs], offsets)
    drops = [(dec, v) for v, (dec, step) in zip(vs, scored) if math.isfinite(dec) and step < 0]
    return replace(result, params=p.replace(v_st=max(drops)[1])) if drops else result


def _not_at_optimum(result, columns: list, params: dict, statement: list) -> None:
    """An unconverged fit: its intervals are kept (they describe that point), but nothing is called
    identifiable -- the point is no optimum, and an interval around it says nothing about where the
    data's optimum is (measured on the convergence study's step alone: truths 1 and 4 ended out of
    iterations with M2 5.4 sigma and v_st 247 sigma from the truth inside "identifiable" intervals)."""
    why = f"the fit did not converge ({result.status}): nothing is called identifiable at a point that is no optimum"
    for c in columns:
        c["identifiable"] = False
    for a in params.values():
        if a["identifiable"]:
            a["identifiable"] = False
            a["status"] = "not at an optimum (the fit did not converge)"
    statement.insert(0, why)


def _contradicted(result, columns: list, params: dict, statement: list) -> None:
    """A parameter held at a value the full-rate records reject (its score test,
    :func:`telemicro_id.inertia.retest_held_inertia`, when no held value tried was accepted and no
    fit with it free converged): the answer is conditional on a wrong value, so nothing is called
    identifiable and the statement says which value the records contradict."""
    held = ", ".join(f"{n} = {result.params[n]:.4g}" for n in result.extra["held_contradicted"])
    for c in columns:
        c["identifiable"] = False
    for a in params.values():
        if a["identifiable"]:
            a["identifiable"] = False
            a["status"] = f"conditional on {held}, which these records contradict"
    statement.insert(0, f"these records do not determine {held.split(' =')[0]}: held at {held}, which they "
                        "contradict (score test), so nothing is called identifiable; give a --prior or record a step")


def _undetermined(result, reason: str) -> dict:
    """The report of a point where no sensitivity analysis is possible (a diverged fit): nothing is
    called identifiable, every free column "not determined", and the reason in the statement."""
    lay = result.layout
    free = set(lay.free)
    columns = [{"name": c.name, "value": lay.column_value(result.params, j), "std": None, "ci95": None,
                "relative_std": math.inf, "identifiable": False} for j, c in enumerate(lay.columns)]
    params = {n: {"std": None, "ci95": None, "fixed": n not in free, "identifiable": False,
                  "status": "not determined (no report at this point)" if n in free else "fixed"}
              for n in result.params.names}
    nc = len(columns)
    return {
        "singular_values": [], "parameter_order": result.params.names, "unidentifiable_directions": [],
        "insensitive": [], "columns": columns, "parameters": params,
        "correlation": {"names": [c["name"] for c in columns], "matrix": np.eye(nc).tolist()},
        "covariance_log": {"names": [c["name"] for c in columns], "matrix": [[None] * nc for _ in range(nc)]},
        "noise_rms": [], "residuals": [], "response": None, "statement": [f"no identifiability report: {reason}"],
    }


def _analyse(result, lay, names, sens) -> dict:
    """:func:`analyse` on finite sensitivities."""
    Tm = lay.T
    nf = lay.nf
    rows_full, resid_tests, noise = [], [], []
    blocks, blocks_h, resids = [], [], []
    held = held_by_decision(result)
    hidx = [names.index(n) for n in held]
    for e, (exp, (St, Sn)) in enumerate(zip(result.experiments, sens)):
        y_hat = result.states[e][0] + result.offsets[e]
        r = exp.measurement - y_hat
        dof = max(len(r) - nf / len(sens) - Sn.shape[1], 1)
        s_e = max(math.sqrt(float(np.dot(r, r)) / dof), 1e-300)
        noise.append(s_e)
        resid_tests.append({"file": str(exp.path or exp.name), "nrmse": nrmse(exp.measurement, y_hat),
                            "noise_rms": s_e, **residual_tests(r, exp.voltage)})
        w_e = s_e * math.sqrt(noise_colour(exp.measurement).tau)  # correlated noise: less information
        rows_full.append(_project_out(St / w_e, Sn / w_e))
        blocks.append((St @ Tm / w_e, Sn / w_e))
        blocks_h.append((np.column_stack([St @ Tm, St[:, hidx]]) / w_e, Sn / w_e))
        resids.append(r / w_e)
    # datasheet priors: one pseudo-observation each, d p / d s = p T_n, with the prior's std
    priors = {n: v for n, v in result.extra.get("priors", {}).items() if n in lay.free}
    prior_rows = np.array([result.params[n] * Tm[names.index(n)] / std for n, (_, std) in priors.items()]) \
        if priors else None
    prior_resid = np.array([(mean - result.params[n]) / std for n, (mean, std) in priors.items()]) if priors else None
    # covariance of the free columns with the nuisance of every record (block structure); a parameter the
    # fit held by its own decision (a structure test, the excitation screen) is not known: its uncertainty
    # enters the others' intervals (estimated along, marginalised out), so that they are not conditional
    # on a choice the records could not make (measured on a 1 Hz loop whose truth has M2 = 0.10 kg, held
    # at 2.17 kg at the same misfit: B2+sigma2 8.4 sigma from the truth with the conditional interval,
    # 1.1 sigma with this one)
    prior_rows_h = prior_rows if prior_rows is None or not hidx else \
        np.column_stack([prior_rows, np.zeros((prior_rows.shape[0], len(hidx)))])
    Ch = _free_covariance(blocks_h, nf + len(hidx), prior_rows_h)
    # the held values are not where the records put them: their Gauss-Newton step's bias enters too
    step = _held_step(result, blocks_h, resids, nf, held, prior_rows_h, prior_resid) if hidx else None
    Ch_local, Ch = Ch, _with_bias(Ch, step)
    Cs = Ch[:nf, :nf]
    # the intervals as they would be if the held values were known: "identifiable only given" them
    Cc = _free_covariance(blocks, nf, prior_rows) if hidx else Cs
    held_std = {n: float(np.sqrt(Ch_local[nf + i, nf + i])) if np.isfinite(Ch_local[nf + i, nf + i]) else math.inf
                for i, n in enumerate(held)}
    held_step = {n: 0.0 if step is None else float(step[nf + i]) for i, n in enumerate(held)}
    std_s = np.sqrt(np.maximum(np.where(np.isfinite(np.diag(Cs)), np.diag(Cs), np.inf), 0.0))
    # directions of the free set that the data do not determine
    Jp = np.vstack([_project_out(A, B) for A, B in blocks] + ([prior_rows] if prior_rows is not None else []))
    sc_f = np.maximum(np.linalg.norm(Jp, axis=0), 1e-300)
    _, sv, Vt = np.linalg.svd(Jp / sc_f, full_matrices=False) if nf else (None, np.zeros(0), np.zeros((0, 0)))
    weak_free = [Vt[i] for i in range(len(sv)) if sv[i] < SV_WEAK * sv[0]]
    Cf = np.where(np.isfinite(Cs), Cs, 0.0)
    d = np.sqrt(np.maximum(np.diag(Cf), 1e-300))
    corr = Cf / np.outer(d, d)
    columns = []
    for j, c in enumerate(lay.columns):
        val = lay.column_value(result.params, j)
        sd = float(std_s[j])
        weak = any(abs(v[j]) > 0.3 for v in weak_free)
        ident = bool(Z95 * sd <= REL_HALF_WIDTH and not weak)
        columns.append({"name": c.name, "value": val, "std": val * sd if math.isfinite(sd) else None,
                        "ci95": ci95_log(val, sd), "relative_std": sd, "identifiable": ident})
    # all parameters: singular values of the full scaled sensitivity (nuisance projected out)
    S = np.vstack(rows_full)
    sc = np.maximum(np.linalg.norm(S, axis=0), 1e-300)
    svf = np.linalg.svd(S / sc, compute_uv=False)
    rel = svf / svf[0]
    directions = _structural(result, S, names)
    for v in weak_free:
        directions.append({"direction": _name_direction(v, lay.column_names), "structural": False,
                           "detail": "a direction of the free parameters these data barely determine"})
    insensitive = [n for n, s in zip(names, sc) if s < 1e-9 * sc.max()]
    _cover_spread(result, columns, {})  # the columns first: a sum's status below quotes its interval
    params = {}
    sums = {n: c for c in lay.columns if c.is_sum for n in c.parameters}
    free = set(lay.free)
    for n in names:
        if n in sums:
            cj = next(x for x in columns if x["name"] == sums[n].name)
            std_txt = "" if cj["std"] is None else f" ± {cj['std']:.2g}"
            params[n] = {"std": None, "ci95": None, "fixed": False, "identifiable": False,
                         "status": f"only {cj['name']} is identifiable ({cj['value']:.6g}{std_txt})"}
        elif n == "Fc" and lay.column("Fc/Fs") is None and n in free:  # the ratio held, Fc moves with Fs
            ratio = result.params["Fc"] / result.params["Fs"]
            params[n] = {"std": None, "ci95": None, "fixed": True, "identifiable": False,
                         "status": f"held at Fc/Fs = {ratio:.6g} (moves with Fs)"}
        elif n in free:
            t = Tm[names.index(n)]
            sub = Cs[np.ix_(t > 0, t > 0)]  # only its own columns: an unseen other column (inf) is no nan here
            var = float(t[t > 0] @ sub @ t[t > 0]) if np.all(np.isfinite(sub)) else math.inf
            rs = math.sqrt(max(var, 0.0))
            weak = any(abs(float(v @ t)) > 0.3 for v in weak_free)
            ident = bool(Z95 * rs <= REL_HALF_WIDTH and not weak)
            p = result.params[n]
            ci = ci95_log(p, rs)  # a signed K_quad < 0: |p| on log scale, the interval in increasing order
            params[n] = {"std": abs(p) * rs if math.isfinite(rs) else None, "ci95": ci and sorted(ci), "fixed": False,
                         "identifiable": ident,
                         "status": "identifiable" if ident else
                         (f"poorly determined (95 % interval ±{100 * Z95 * rs:.3g} %)" if math.isfinite(rs)
                          else "not determined by these data")}
            given = _given_only(t, Cc, weak) if hidx and not ident else None
            if given is not None:
                params[n]["status"] += (f"; identifiable only given {', '.join(f'{h} = {result.params[h]:.4g}' for h in held)}"
                                        f" (then ±{100 * Z95 * given:.3g} %), which these records do not determine")
            if n in priors:
                params[n]["status"] += f" (with the prior {priors[n][0]:.6g} ± {priors[n][1]:.2g})"
        elif n in held_std:
            rs = held_std[n]
            params[n] = {"std": None, "ci95": None, "fixed": True, "identifiable": False,
                         "status": "held by the fit's own decision (its note says why; " + (
                             f"these records alone give ±{100 * Z95 * rs:.3g} %" if math.isfinite(rs) and Z95 * rs < 50
                             else "these records do not determine it") + _held_offset(result.params[n], held_step[n], rs)
                + "; its uncertainty and offset are in the other intervals)"}
        else:
            params[n] = {"std": None, "ci95": None, "fixed": True, "identifiable": False,
                         "status": "fixed" + (" (no effect on this output)" if n in insensitive else "")}
    _cover_spread(result, [], params)
    statement = _statement(result, columns, directions, insensitive)
    from .records import noise_rms

    sensor = min(noise_rms(e.measurement) for e in result.experiments)
    response = response_uncertainty(result, Tm, _with_bias(_physical_covariance(blocks_h, lay, held, prior_rows_h, Ch_local),
                                                           step), hidx, sensor)
    if response is not None and not response["determined"]:
        statement.append(response["statement"])
    if not result.success:
        _not_at_optimum(result, columns, params, statement)
    elif result.extra.get("held_contradicted"):
        _contradicted(result, columns, params, statement)
    return {
        "singular_values": [float(x) for x in rel],
        "parameter_order": names,
        "unidentifiable_directions": directions,
        "insensitive": insensitive,
        "columns": columns,
        "parameters": params,
        "correlation": {"names": [c["name"] for c in columns], "matrix": corr.tolist()},
        "covariance_log": {"names": [c["name"] for c in columns],
                           "matrix": [[float(x) if math.isfinite(x) else None for x in row] for row in Cs]},
        "noise_rms": noise,
        "residuals": resid_tests,
        "response": response,
        "statement": statement,
    }


def _cover_spread(result, columns: list, params: dict) -> None:
    """The intervals widened to cover the Stribeck curves the full-rate records do not reject
    (``extra["curve_spread"]``, :func:`telemicro_id.stribeck_curve.retest_flat_curve`: per column or
    parameter the log-distances [down, up] to its lowest and highest value over that profile set):
    the interval becomes [value e^(down - 1.96 std), value e^(up + 1.96 std)] and its std the larger half
    width / 1.96, so that "identifiable" and the error in std are judged on it.  The Gauss-Newton
    interval at one curve is local: along the depth - v_st valley of a drop the records see only as
    curvature it held B2+sigma2 4.0 std from the truth (the wider set's truth 5).

    With ``extra["curve_spread_union"]`` (:func:`telemicro_id.stribeck_curve.profile_fitted_curve`: the profile
    of a curve fitted with v_st free, whose local interval already spans v_st's direction) the interval is
    the union [value e^min(down, -1.96 std), value e^max(up, 1.96 std)]: for v_st the profile-likelihood
    interval where it reaches past the local one; adding 1.96 std past the set's ends would count v_st's
    uncertainty twice (measured on the convergence study's loops of truths 1, 5, 6: F = 3.3-4.5 at the
    local interval's ends against 3.84, a profile nearly quadratic, and their intervals doubled that way)."""
    spread = result.extra.get("curve_spread") or {}
    if not spread:
        return
    union = bool(result.extra.get("curve_spread_union"))
    for entry, name in [(c, c["name"]) for c in columns] + [(a, n) for n, a in params.items() if not a["fixed"]]:
        if name not in spread or entry.get("std") is None and "relative_std" not in entry:
            continue
        value = entry["value"] if "value" in entry else result.params[name]
        sd = entry["relative_std"] if "relative_std" in entry else abs(entry["std"] / value)
        down, up = spread[name]
        lo, hi = (min(down, -Z95 * sd), max(up, Z95 * sd)) if union else (down - Z95 * sd, up + Z95 * sd)
        wide = max(-lo, hi) / Z95
        ci = None if not (math.isfinite(wide) and Z95 * wide < 50.0) else sorted([value * math.exp(lo), value * math.exp(hi)])
        was = entry["identifiable"]
        entry.update(ci95=ci, std=abs(value) * wide if math.isfinite(wide) else None,
                     identifiable=bool(was and Z95 * wide <= REL_HALF_WIDTH))
        if "relative_std" in entry:
            entry["relative_std"] = wide
        if "status" in entry and not entry["identifiable"]:
            entry["status"] = (f"poorly determined over the Stribeck curves these records do not reject (95 % "
                               f"interval {'unbounded' if ci is None else f'{ci[0]:.4g} ... {ci[1]:.4g}'})")


def _held_step(result, blocks_h, resids, nf: int, held: list, prior_rows_h, prior_resid) -> np.ndarray | None:
    """The Gauss-Newton step ``[d_free, d_held]`` (log scale) from the held values to where the records put
    them: ``d_held`` = (S_h,perp' S_h,perp)^-1 S_h,perp' r, the held columns' weighted sensitivities with
    the free columns, each record's initial states and offset (and the priors' rows) projected out -- the
    joint score step of :func:`score_decrease` -- and ``d_free = -H_ff^-1 H_fh d_held`` the free columns'
    move along (the implicit-function sensitivity d theta_free / d theta_held of the free optimality
    condition, with the Gauss-Newton blocks of the same Jacobian).  A held Fc is kept within eq. (6)'s
    RATIO_MIN <= Fc/Fs <= 1 (a flat curve's score may point above Fs, where no curve is).  A held column
    the output does not depend on (v_st at Fc = Fs) steps 0.  None when no held column acts."""
    nh = len(held)
    J = _stacked(blocks_h, nf + nh, prior_rows_h)
    R = np.concatenate(list(resids) + ([prior_resid] if prior_resid is not None else []))
    norm = np.linalg.norm(J, axis=0)
    hcols = [nf + i for i in range(nh) if norm[nf + i] > 1e-9 * norm.max()]
    if not hcols:
        return None
    others = [j for j in range(J.shape[1]) if j < nf or j >= nf + nh]
    Jo, Sh = J[:, others], J[:, hcols]
    U = _basis(Jo)
    Sp, rp = Sh - U @ (U.T @ Sh), R - U @ (U.T @ R)
    sc = np.maximum(np.linalg.norm(Sp, axis=0), 1e-300)
    dh = np.linalg.lstsq(Sp / sc, rp, rcond=1e-12)[0] / sc
    for k, j in enumerate(hcols):
        if held[j - nf] == "Fc":  # eq. (6): RATIO_MIN <= Fc/Fs <= 1
            ratio = result.params["Fc"] / result.params["Fs"]
            dh[k] = min(max(dh[k], math.log(RATIO_MIN / ratio)), math.log(1.0 / ratio))
    so = np.maximum(np.linalg.norm(Jo, axis=0), 1e-300)
    do = -np.linalg.lstsq(Jo / so, Sh @ dh, rcond=1e-12)[0] / so
    step = np.zeros(nf + nh)
    step[:nf] = do[:nf]
    step[hcols] = dh
    return step


def _with_bias(C: np.ndarray, step: np.ndarray | None) -> np.ndarray:
    """The second moment about the reported values of the free columns and the held parameters:
    ``C + step step'`` (``step``: :func:`_held_step`), ``C`` itself without a step.

    Why: the marginal covariance ``C`` (the held parameters estimated along) is the spread of the estimate
    in the model where they are free, and the Gauss-Newton model centres that estimate at the reported
    values plus ``step``: the held ones at h + d_held (where the records put them), the free ones moved
    along by d_free = g d_held, g = d theta_free / d theta_held = -H_ff^-1 H_fh.  The report gives the
    values at h, so its intervals are that distribution seen from h: spread and offset added in
    quadrature.  Where the records accept the held value (the score statistic d_held' C_hh^-1 d_held ~ 1)
    this adds about the held part of ``C`` once more; where the score points away (own rig 1's loop: M2
    held at 0.686 kg, step -1.23 in log M2, 2.1 of its own std, truth 0.25 kg) the offset dominates.
    Inf stays inf."""
    if step is None:
        return C
    with np.errstate(invalid="ignore"):
        return C + np.outer(step, step)


def _held_offset(value: float, step: float, rel_std: float) -> str:
    """The clause of a held parameter's status that says where its records put it (:func:`_held_step`:
    ``step`` in log scale, ``rel_std`` its own std there), when that is more than one std away."""
    if not (step and math.isfinite(rel_std) and abs(step) > rel_std):
        return ""
    return f" about their own estimate {value * math.exp(step):.4g}, {abs(step) / rel_std:.2g} std from the held value"


def _given_only(t: np.ndarray, Cc: np.ndarray, weak: bool) -> float | None:
    """The relative std of the parameter ``t`` picks out when the held parameters are taken as known
    (covariance ``Cc``), when that would call it identifiable; else None."""
    sub = Cc[np.ix_(t > 0, t > 0)]
    if weak or not np.all(np.isfinite(sub)):
        return None
    rs = math.sqrt(max(float(t[t > 0] @ sub @ t[t > 0]), 0.0))
    return rs if Z95 * rs <= REL_HALF_WIDTH else None


def _statement(result, columns, directions, insensitive) -> list[str]:
    out = []
    for d in directions:
        kind = "not identifiable (structural)" if d["structural"] else "barely determined"
        if d["structural"] or "free" in d.get("detail", ""):
            out.append(f"{kind}: {d['direction']} -- {d['detail']}")
    weak = [c["name"] for c in columns if not c["identifiable"]]
    if weak:
        out.append("free but poorly determined by these data: " + ", ".join(weak))
    if insensitive:
        out.append("no effect on the output at the fitted values: " + ", ".join(insensitive))
    return out
