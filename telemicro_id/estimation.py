"""Output-error identification of the master (eqs 2-4) and the LuGre slave (eqs 5-6).

The fit minimises the squared difference between the measured output and the model's
simulated output on the logged voltage, over one or several experiments at once:

    min  sum_e sum_k ((y_e[k] - q_e[k] - offset_e) / s_e)^2 / (2 N)
    s.t. x_e[k+1] = step(x_e[k], u_e[k], p)          (multiple shooting)

a CasADi NLP solved by IPOPT with exact gradients and constraint Jacobians and the
Gauss-Newton (default) or exact Hessian of the Lagrangian.  The states of every sample are
decision variables, initialised with the simulation at the start parameters; the solver may
then leave the dynamics violated on the way (the defects close only at convergence), which
is what lets multiple shooting converge from far where single shooting needs luck.

Scaling, so that the paper's 1e-4 ... 1e5 spans do no harm:

* parameters in log scale, ``p = p_ref * exp(s)``; a column of ``s`` may carry several
  parameters that the data can only see together (``B2 + sigma2``, which multiply the same
  q2dot in (5)-(6));
* states scaled by their range in the data, constraints by the same factors;
* residuals divided by each record's noise level (estimated from its second differences),
  so experiments of different size and sensor weigh by their information.

The smooth |q2dot| (``slave_model(abs_eps)``, ``sqrt(q2dot^2 + eps^2)``) makes the LuGre
model twice differentiable.  ``abs_eps`` is chosen as a power of ten about 1e-3 of the
record's rms velocity; ``tests/test_estimation.py`` shows the bias is negligible (a fit of
data made with the exact |q2dot| recovers the truth).

The derivatives come from per-sample kernels (:mod:`telemicro_id.kernels`) compiled once
and cached; the NLP's sparse Jacobian and Hessian are assembled from their mapped blocks.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

import casadi as ca
import numpy as np
from scipy.optimize import nnls
from scipy.signal import savgol_filter

from telemicro_contract.errors import SolverError
from telemicro_contract.parameters import SLAVE_FORCE_SCALE  # only ratios identifiable unless one is held

from .experiments import Experiment
from .kernels import step_kernels
from .models import lugre_g, master_model, slave_model
from .parameters import SPECS, ParameterError, ParameterSet

__all__ = [
    "FitError",
    "ParameterLayout",
    "FitResult",
    "SLAVE_FORCE_SCALE",
    "noise_level",
    "decimate",
    "default_abs_eps",
    "output_error_fit",
]


#: Iterations allowed to a first stage; one that does not converge within them is abandoned
#: and the next starts from the last good point.  An iteration bound, not wall time: the
#: fit's path is the same on any machine.
STAGE1_MAX_ITER = 80
#: An iterate whose largest defect exceeds this (scaled states: 1 = the state's range) has
#: blown up; the solve is stopped there (see ``_Iterations``).
DIVERGED_DEFECT = 1e6
#: A start whose cost (mean squared residual in noise units / 2; 0.5 at the noise floor) is
#: below this is "near the noise": its first stage uses the Gauss-Newton Hessian.
NEAR_NOISE_COST = 2.0
#: Converged when the last step moved the parameters by less than sqrt(STAT_TOL) standard
#: deviations (Mahalanobis): 2 N |delta cost| < STAT_TOL, see ``_OutputErrorNLP.solve``.
STAT_TOL = 1e-2

#: Default log-bounds of a free parameter around its starting value: a factor of 1e4 either way.
DEFAULT_SPAN = 1e4


class FitError(SolverError):
    """The solver did not converge.  ``result`` holds the best point found (a :class:`FitResult`)."""

    def __init__(self, message: str, result: "FitResult | None" = None) -> None:
        super().__init__(message)
        self.result = result


# ----------------------------------------------------------------------------------------
# parameters: free columns in log scale
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ParameterLayout:
    """Which parameters the fit moves, and how: ``theta = log(p) = theta_ref + T s``.

    Parameters
    ----------
    model : {"master", "slave"}
    reference : ParameterSet
        The starting values (free parameters) and the fixed values.
    columns : tuple of tuple of str
        One entry per decision variable ``s_j``; a column with several names moves them by
        the same factor (their ratio stays as in ``reference``).
    lower, upper : numpy.ndarray
        Bounds on ``s`` (log of the factor relative to ``reference``).
    """

    model: str
    reference: ParameterSet
    columns: tuple[tuple[str, ...], ...]
    lower: np.ndarray
    upper: np.ndarray

    @property
    def names(self) -> list[str]:
        return self.reference.names

    @property
    def nf(self) -> int:
        return len(self.columns)

    @property
    def free(self) -> list[str]:
        return [n for c in self.columns for n in c]

    @property
    def fixed(self) -> list[str]:
        free = set(self.free)
        return [n for n in self.names if n not in free]

    @property
    def column_names(self) -> list[str]:
        return ["+".join(c) for c in self.columns]

    @property
    def T(self) -> np.ndarray:
        """0/1 matrix (n_theta x n_free): column j marks the parameters moved by ``s_j``."""
        T = np.zeros((len(self.names), self.nf))
        for j, col in enumerate(self.columns):
            for n in col:
                T[self.names.index(n), j] = 1.0
        return T

    @property
    def theta_ref(self) -> np.ndarray:
        # a parameter may be 0 (B2, sigma1, sigma2 >= 0): keep the log finite
        return np.log(np.maximum(np.asarray(self.reference.vector()), 1e-300))

    def theta(self, s) -> np.ndarray:
        return self.theta_ref + self.T @ np.asarray(s, float)

    def values(self, s) -> ParameterSet:
        v = np.exp(self.theta(s))
        ref = self.reference
        # fixed parameters keep their exact value (0 stays 0)
        vals = {n: (ref[n] if n in self.fixed else float(v[i])) for i, n in enumerate(self.names)}
        return ParameterSet(self.model, vals, "fit")

    def column_value(self, params: Mapping[str, float], j: int) -> float:
        """The identifiable combination of column ``j``: the sum of its parameters."""
        return float(sum(params[n] for n in self.columns[j]))

    def s_of(self, params: Mapping[str, float]) -> np.ndarray:
        """Log-factors ``s`` that reproduce ``params`` (for a column: its sum)."""
        return np.array([math.log(self.column_value(params, j) / self.column_value(self.reference, j))
                         for j in range(self.nf)])

    def restrict(self, hold: Iterable[str]) -> "ParameterLayout":
        """The same layout with the parameters ``hold`` fixed at their reference value."""
        hold = set(hold)
        keep = [j for j, c in enumerate(self.columns) if not (set(c) & hold)]
        return ParameterLayout(self.model, self.reference, tuple(self.columns[j] for j in keep),
                               self.lower[keep], self.upper[keep])

    def rebase(self, params: ParameterSet) -> "ParameterLayout":
        """The same free set with ``params`` as the new reference (bounds move along)."""
        s = self.s_of(params)
        return ParameterLayout(self.model, params, self.columns, self.lower - s, self.upper - s)


def make_layout(init: ParameterSet, fix: Mapping[str, float] | None = None,
                tie: Sequence[Sequence[str]] = (), bounds: Mapping[str, tuple] | None = None,
                free: Sequence[str] | None = None, span: float = DEFAULT_SPAN) -> ParameterLayout:
    """Build the :class:`ParameterLayout` of a fit.

    Parameters
    ----------
    init : ParameterSet
        Starting values.
    fix : mapping, optional
        ``name -> value`` held fixed.
    tie : sequence of sequences of str
        Groups of parameters moved by one common factor.
    bounds : mapping, optional
        ``name -> (lower, upper)`` in the parameter's unit (None for no bound).
    free : sequence of str, optional
        Parameters to fit (default: every parameter that is not fixed).
    span : float
        Default bounds: ``init / span`` ... ``init * span``.
    """
    fix = dict(fix or {})
    spec = SPECS[init.model]
    for n in list(fix) + [m for g in tie for m in g] + list(bounds or {}) + list(free or []):
        if n not in spec:
            raise ParameterError(f"unknown {init.model} parameter {n!r}: expected one of {list(spec)}")
    ref = init.replace(**fix) if fix else init
    free = [n for n in (free if free is not None else ref.names) if n not in fix]
    columns, used = [], set()
    for group in tie:
        g = tuple(n for n in group if n in free)
        if len(g) == len(group) and not (set(g) & used):
            columns.append(g)
            used |= set(g)
    columns += [(n,) for n in ref.names if n in free and n not in used]
    columns.sort(key=lambda c: ref.names.index(c[0]))
    for c in columns:
        if sum(ref[n] for n in c) <= 0.0:
            raise ParameterError(
                f"parameter {'+'.join(c)} starts at 0: a log-scale fit cannot move it; "
                f"give a positive starting value (--init) or fix it (--fix {c[0]}=0)")
    lo = np.full(len(columns), -math.log(span))
    hi = np.full(len(columns), math.log(span))
    for j, c in enumerate(columns):
        for n in c:
            if bounds and n in bounds:
                b_lo, b_hi = bounds[n]
                if b_lo is not None:
                    lo[j] = max(lo[j], math.log(max(b_lo, 1e-300) / ref[n]))
                if b_hi is not None:
                    hi[j] = min(hi[j], math.log(b_hi / ref[n]))
        if lo[j] > 0.0 or hi[j] < 0.0:
            raise ParameterError(f"starting value of {'+'.join(c)} lies outside its bounds: "
                                 f"move the start (--init) or widen the bounds")
    return ParameterLayout(init.model, ref, tuple(columns), lo, hi)


# ----------------------------------------------------------------------------------------
# records: one experiment prepared for the NLP
# ----------------------------------------------------------------------------------------
def noise_level(y: np.ndarray) -> float:
    """Measurement noise [unit of y, rms] from second differences: std(diff2(y))/sqrt(6).

    Exact for white noise on a signal that is smooth at the sample rate; an upper bound
    otherwise (the signal's own curvature adds)."""
    y = np.asarray(y, float)
    s = float(np.sqrt(np.mean(np.diff(y, 2) ** 2) / 6.0)) if len(y) > 2 else 0.0
    return max(s, 1e-9 * float(np.ptp(y)), 1e-300)


def decimate(exp: Experiment, factor: int) -> Experiment:
    """Every ``factor``-th sample, for a fast first stage.

    The measurement is sampled; the input is the mean over each block of ``factor``
    samples, held (ZOH) over ``factor * Ts``.  Holding the block's first sample instead
    delays the input by half a block, which biases the LuGre parameters of a thin loop
    (measured on the paper's 1 Hz loop at 1 kHz: Fs 4.4 instead of 10)."""
    if factor <= 1:
        return exp
    n = len(exp) // factor
    sl = slice(0, n * factor, factor)
    mean = lambda a: None if a is None else a[:n * factor].reshape(n, factor).mean(axis=1)  # noqa: E731
    return Experiment(f"{exp.name}/{factor}", exp.kind, exp.time[sl], mean(exp.voltage),
                      exp.measurement[sl], exp.sample_time * factor,
                      None if exp.reference is None else exp.reference[sl],
                      mean(exp.force), {}, dict(exp.metadata), exp.path)


def _savgol_window(n: int, Ts: float, span: float) -> int:
    """Odd Savitzky-Golay window of about ``span`` seconds (at least 5 samples), no longer than
    the record of ``n`` samples; below 5 when the record is too short for one."""
    win = max(5, int(round(span / Ts)) | 1)
    return min(win, n if n % 2 else n - 1)


def _velocity(y: np.ndarray, Ts: float) -> np.ndarray:
    win = _savgol_window(len(y), Ts, 2e-3)
    if win < 5:
        return np.gradient(y, Ts)
    return savgol_filter(y, win, 2, deriv=1, delta=Ts)


def default_abs_eps(exp: Experiment) -> float:
    """Smoothing of |q2dot|: the power of ten nearest below 1e-3 of the rms velocity.

    A power of ten keeps the compiled kernels cached across records of similar speed."""
    v = _velocity(exp.measurement, exp.sample_time)
    rms = float(np.sqrt(np.mean(v ** 2)))
    return 10.0 ** math.floor(math.log10(max(1e-3 * rms, 1e-300)))


def _inputs(exp: Experiment, nu: int) -> np.ndarray:
    force = np.zeros(len(exp)) if exp.force is None else exp.force
    return np.vstack([exp.voltage, force])[:nu]


@dataclass
class _Record:
    exp: Experiment
    kernels: object
    y: np.ndarray
    U: np.ndarray
    sigma: float
    D: np.ndarray
    O: float
    offset: bool
    X0: np.ndarray      # initial guess of the states (physical), nx x N
    off0: float

    @property
    def N(self) -> int:
        return len(self.y)

    @property
    def Ts(self) -> float:
        return self.exp.sample_time


def _state_guess(model_name: str, exp: Experiment, params: ParameterSet, offset: bool,
                 x0: Sequence[float] | None = None, states: np.ndarray | None = None):
    """Initial state trajectory: a given one, or the simulation at the start parameters.

    A simulated start is feasible (every defect zero), so IPOPT begins on the model's own
    trajectory and only has to reduce the misfit.  Measured: started with the position
    taken from the data (zero misfit, large defects) the same fit wanders for 100+
    iterations or ends in a wrong basin; started from the simulation it converges in ~15."""
    y = exp.measurement
    if states is None:
        model = master_model() if model_name == "master" else slave_model()
        states = model.simulate(params, _inputs(exp, model.nu).T, x0=x0, Ts=exp.sample_time).T
    off0 = float(np.mean(y - states[0])) if offset else 0.0
    return np.asarray(states, float), off0


def _record(model_name: str, exp: Experiment, params: ParameterSet, offset: bool,
            abs_eps: float, states=None, x0=None) -> _Record:
    if exp.model != model_name:
        raise ParameterError(f"{exp.path}: a {exp.kind} experiment belongs to the {exp.model} model, "
                             f"not to --model {model_name}")
    k = step_kernels(model_name, exp.sample_time, abs_eps if model_name == "slave" else 0.0)
    X0, off0 = _state_guess(model_name, exp, params, offset, x0=x0, states=states)
    D = np.maximum(np.max(np.abs(X0), axis=1), 1e-300)
    D[0] = max(D[0], float(np.ptp(exp.measurement)))
    if model_name == "slave":
        D[2] = max(D[2], 1e-3 * D[0])
    O = max(float(np.max(np.abs(exp.measurement))), D[0])
    return _Record(exp, k, exp.measurement.astype(float), _inputs(exp, k.model.nu),
                   noise_level(exp.measurement), D, O, offset, X0, off0)


# ----------------------------------------------------------------------------------------
# the NLP with derivatives assembled from the per-sample kernels
# ----------------------------------------------------------------------------------------
def _triplet_matrix(nrow, ncol, rows, cols, values: ca.MX) -> ca.MX:
    """Sparse MX matrix with ``values[t]`` added at ``(rows[t], cols[t])`` (duplicates summed).

    The compressed-column pattern is computed in NumPy and the values are gathered into it
    (one nonzero-index node per level of duplication) -- measured 10x cheaper to build than
    ``Sparsity.triplet`` with a mapping matrix multiplied in MX."""
    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    key = cols * int(nrow) + rows                     # column-major, rows ascending
    order = np.argsort(key, kind="stable")
    key = key[order]
    first = np.r_[True, key[1:] != key[:-1]]
    start = np.flatnonzero(first)                     # first triplet of each nonzero
    count = np.diff(np.r_[start, len(order)])
    colind = np.r_[0, np.cumsum(np.bincount(cols[order][start], minlength=int(ncol)))]
    sp = ca.Sparsity(int(nrow), int(ncol), colind.tolist(), rows[order][start].tolist())
    padded = ca.vertcat(values, ca.MX(1, 1))          # index len(values) reads a zero
    nz = 0
    for level in range(int(count.max()) if len(count) else 0):
        idx = np.where(count > level, order[np.minimum(start + level, len(order) - 1)], len(order))
        nz = nz + padded[idx.tolist()]
    return ca.MX(sp, nz) if len(count) else ca.MX(int(nrow), int(ncol))


class _Iterations(ca.Callback):
    """IPOPT iteration callback: one progress line per iteration, and a guard.

    The guard stops the solve (IPOPT's ``User_Requested_Stop``) when an iterate has blown up
    (max|defect| > DIVERGED_DEFECT in scaled states, or a non-finite cost).  Measured: along a
    direction the data do not determine, a line-search trial point reached defects of 1e27,
    and MUMPS then spent minutes reallocating for the fill-in of the next factorization --
    a single iteration that ``max_iter`` cannot bound."""

    def __init__(self, nx, ng, stream, label):
        ca.Callback.__init__(self)
        self.nx, self.ng, self.stream, self.label = nx, ng, stream, label
        self.it, self.t0, self.diverged = 0, time.perf_counter(), False
        self.construct("progress", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        n = ca.nlpsol_out(i)
        if n == "f":
            return ca.Sparsity.scalar()
        if n == "x":
            return ca.Sparsity.dense(self.nx)
        if n == "g":
            return ca.Sparsity.dense(self.ng)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        g = np.asarray(arg[ca.nlpsol_out().index("g")]).ravel()
        f = float(arg[ca.nlpsol_out().index("f")])
        inf = float(np.max(np.abs(g))) if g.size else 0.0
        if self.stream is not None:
            print(f"  [{self.label}] iter {self.it:3d}  cost {f:11.5e}  max|defect| {inf:8.2e}  "
                  f"{time.perf_counter() - self.t0:6.2f} s", file=self.stream, flush=True)
        self.it += 1
        if not (math.isfinite(f) and inf <= DIVERGED_DEFECT):
            self.diverged = True
            return [1]
        return [0]


@dataclass
class _Solution:
    s: np.ndarray
    states: list          # physical state trajectories per record (nx x N)
    offsets: list
    cost: float
    status: str
    success: bool
    iterations: int
    seconds: float
    ipopt_status: str = ""


class _OutputErrorNLP:
    def __init__(self, records: list[_Record], layout: ParameterLayout,
                 extra_constraints: ca.Function | None = None, hessian: str = "exact"):
        self.records, self.layout = records, layout
        nf = layout.nf
        T = layout.T
        ntheta = T.shape[0]
        nx = records[0].kernels.nx
        self.nx = nx
        Ntot = float(sum(r.N for r in records))
        # variable layout
        self.base, self.offidx = [], []
        nw = nf
        for r in records:
            self.base.append(nw)
            nw += nx * r.N
            self.offidx.append(nw if r.offset else None)
            nw += 1 if r.offset else 0
        self.nw = nw
        w = ca.MX.sym("w", nw)
        s = w[:nf]
        theta = ca.DM(layout.theta_ref) + ca.mtimes(ca.DM(T), s)
        f = 0
        g_parts = []
        J_rows, J_cols, J_vals = [], [], []
        H_rows, H_cols, H_vals = [], [], []
        lam_f = ca.MX.sym("lam_f")
        ng = sum(nx * (r.N - 1) for r in records) + (extra_constraints.size1_out(0) if extra_constraints else 0)
        self.ng = ng
        lam_g = ca.MX.sym("lam_g", ng)
        gbase = 0
        self.gslices = []
        for e, r in enumerate(records):
            N, b = r.N, self.base[e]
            Xs = ca.reshape(w[b:b + nx * N], nx, N)
            off = w[self.offidx[e]] if r.offset else 0
            Y = ca.DM(r.y).T
            res = (Y - r.D[0] * Xs[0, :] - r.O * off) / r.sigma
            f = f + 0.5 * ca.sumsqr(res) / Ntot
            U = ca.DM(r.U[:, :-1])
            M = N - 1
            # plain maps (theta, D broadcast): measured 3-5x cheaper to build than maps with
            # reduced (repeated) arguments; the Hessian kernel only for the exact Hessian
            kG, kJ = r.kernels.G.map(M), r.kernels.J.map(M)
            D = ca.DM(r.D)
            X0 = Xs[:, :-1]
            g_parts.append(ca.vec(Xs[:, 1:] - kG(X0, U, theta, D)))
            # constraint Jacobian: c_k = xs[k+1] - G(xs[k]); blocks -Jx, +I, -Jtheta T
            _, Jx, Jt = kJ(X0, U, theta, D)
            k = np.arange(M)
            i, j = np.meshgrid(np.arange(nx), np.arange(nx), indexing="ij")
            # vec(Jx) index: i + nx*(j + nx*k)
            rr = gbase + nx * k[None, None, :] + i[:, :, None]
            cc = b + nx * k[None, None, :] + j[:, :, None]
            J_rows.append(rr.reshape(-1, order="F"))
            J_cols.append(cc.reshape(-1, order="F"))
            J_vals.append(-ca.vec(Jx))
            ii = np.arange(nx)
            J_rows.append((gbase + nx * k[None, :] + ii[:, None]).reshape(-1, order="F"))
            J_cols.append((b + nx * (k[None, :] + 1) + ii[:, None]).reshape(-1, order="F"))
            J_vals.append(ca.DM.ones(nx * M))
            if nf:
                ci = np.arange(nf)
                # per-sample Jtheta_k T for all k at once: T' reshape(Jt', ntheta, nx*M) is
                # nf x nx*M with column i*M + k = (Jtheta_k T)[i, :]'
                JsT = ca.mtimes(ca.DM(T).T, ca.reshape(Jt.T, ntheta, nx * M))
                rr = gbase + nx * k[None, None, :] + ii[None, :, None] + 0 * ci[:, None, None]
                cc = ci[:, None, None] + 0 * ii[None, :, None] + 0 * k[None, None, :]
                # vec(JsT) index: c + nf*(i*M + k): c fastest, then k, then i
                J_rows.append(rr.transpose(0, 2, 1).reshape(-1, order="F"))
                J_cols.append(cc.transpose(0, 2, 1).reshape(-1, order="F"))
                J_vals.append(-ca.vec(JsT))
            # Hessian of the Lagrangian (upper triangle), constraint part: -lam_k' G_k.
            # Gauss-Newton leaves it out: the objective's curvature alone (positive semi-definite).
            if hessian == "exact":
                Lam = ca.reshape(lam_g[gbase:gbase + nx * M], nx, M)
                Hxx, Hxt, Htt = r.kernels.H.map(M)(X0, U, theta, D, Lam)
                up = (i <= j)
                rr = b + nx * k[None, None, :] + i[:, :, None]
                cc = b + nx * k[None, None, :] + j[:, :, None]
                sel = np.broadcast_to(up[:, :, None], rr.shape).reshape(-1, order="F")
                idx = np.flatnonzero(sel)
                H_rows.append(rr.reshape(-1, order="F")[idx])
                H_cols.append(cc.reshape(-1, order="F")[idx])
                H_vals.append(-ca.vec(Hxx)[idx.tolist()])
                if nf:
                    HsT = ca.mtimes(ca.DM(T).T, ca.reshape(Hxt.T, ntheta, nx * M))   # (s_c, xs_k_i)
                    rr = ci[:, None, None] + 0 * ii[None, :, None] + 0 * k[None, None, :]
                    cc = b + nx * k[None, None, :] + ii[None, :, None] + 0 * ci[:, None, None]
                    H_rows.append(rr.transpose(0, 2, 1).reshape(-1, order="F"))
                    H_cols.append(cc.transpose(0, 2, 1).reshape(-1, order="F"))
                    H_vals.append(-ca.vec(HsT))
                    # sum over the samples of Htheta_k: column k of reshape(Htt) is vec(Htheta_k)
                    Hsum = ca.reshape(ca.mtimes(ca.reshape(Htt, ntheta * ntheta, M), ca.DM.ones(M)), ntheta, ntheta)
                    Hss = ca.mtimes([ca.DM(T).T, Hsum, ca.DM(T)])
                    c1, c2 = np.meshgrid(ci, ci, indexing="ij")
                    m = (c1 <= c2).reshape(-1, order="F")
                    H_rows.append(c1.reshape(-1, order="F")[m])
                    H_cols.append(c2.reshape(-1, order="F")[m])
                    H_vals.append(-ca.vec(Hss)[np.flatnonzero(m).tolist()])
            # objective part (constant): d2f/dxs0^2, d2f/dxs0 doff, d2f/doff^2
            wgt = 1.0 / (r.sigma ** 2 * Ntot)
            col0 = b + nx * np.arange(N)
            H_rows.append(col0)
            H_cols.append(col0)
            H_vals.append(lam_f * ca.DM.ones(N) * (r.D[0] ** 2 * wgt))
            if r.offset:
                oi = self.offidx[e]
                H_rows.append(np.append(col0, oi))
                H_cols.append(np.append(np.full(N, oi), oi))
                H_vals.append(lam_f * ca.vertcat(ca.DM.ones(N) * (r.D[0] * r.O * wgt), N * r.O ** 2 * wgt))
            self.gslices.append(slice(gbase, gbase + nx * (N - 1)))
            gbase += nx * (N - 1)
        if extra_constraints is not None:
            ne = extra_constraints.size1_out(0)
            ce = extra_constraints(s)
            g_parts.append(ce)
            ss, ll = ca.MX.sym("s", nf), ca.MX.sym("l", ne)
            Je = ca.Function("je", [ss], [ca.jacobian(extra_constraints(ss), ss)])(s)
            re, ce_ = np.meshgrid(np.arange(ne), np.arange(nf), indexing="ij")
            J_rows.append(gbase + re.reshape(-1, order="F"))
            J_cols.append(ce_.reshape(-1, order="F"))
            J_vals.append(ca.vec(ca.densify(Je)))
            He = ca.Function("he", [ss, ll], [ca.hessian(ca.dot(ll, extra_constraints(ss)), ss)[0]])(
                s, lam_g[gbase:gbase + ne])
            c1, c2 = np.meshgrid(np.arange(nf), np.arange(nf), indexing="ij")
            m = (c1 <= c2).reshape(-1, order="F")
            H_rows.append(c1.reshape(-1, order="F")[m])
            H_cols.append(c2.reshape(-1, order="F")[m])
            H_vals.append(ca.vec(ca.densify(He))[np.flatnonzero(m).tolist()])
        g = ca.vertcat(*g_parts)
        p = ca.MX.sym("p", 0)
        Jmat = _triplet_matrix(ng, nw, np.concatenate(J_rows), np.concatenate(J_cols), ca.vertcat(*J_vals))
        Hmat = _triplet_matrix(nw, nw, np.concatenate(H_rows), np.concatenate(H_cols), ca.vertcat(*H_vals))
        self.f_fun = ca.Function("nlp_f", [w], [f])
        self.grad_f = ca.Function("nlp_grad_f", [w, p], [f, ca.gradient(f, w)], ["x", "p"], ["f", "grad"])
        self.jac_g = ca.Function("nlp_jac_g", [w, p], [g, Jmat], ["x", "p"], ["g", "jac"])
        self.hess_l = ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [Hmat],
                                  ["x", "p", "lam_f", "lam_g"], ["hess"])
        self.nlp = {"x": w, "f": f, "g": g}
        self.n_dyn = gbase
        self.n_samples = int(Ntot)
        self.hessian = hessian

    def initial(self, s0: np.ndarray) -> np.ndarray:
        w0 = np.zeros(self.nw)
        w0[:self.layout.nf] = s0
        for e, r in enumerate(self.records):
            w0[self.base[e]:self.base[e] + self.nx * r.N] = (r.X0 / r.D[:, None]).ravel(order="F")
            if r.offset:
                w0[self.offidx[e]] = r.off0 / r.O
        return w0

    def unpack(self, wv: np.ndarray):
        s = wv[:self.layout.nf].copy()
        states, offs = [], []
        for e, r in enumerate(self.records):
            Xs = wv[self.base[e]:self.base[e] + self.nx * r.N].reshape(self.nx, r.N, order="F")
            states.append(Xs * r.D[:, None])
            offs.append(float(wv[self.offidx[e]] * r.O) if r.offset else 0.0)
        return s, states, offs

    def solve(self, s0, *, x0_rest: bool = False, max_iter: int = 300, tol: float = 1e-9,
              stat_tol: float | None = STAT_TOL, stream=None, label: str = "fit",
              extra_bounds=None) -> _Solution:
        """Solve with IPOPT.  Converged: IPOPT's ``tol``, or (``stat_tol``) its acceptable level
        tied to the statistics -- the last step changed the cost by less than
        ``stat_tol / (2 N)`` (N samples), i.e. its length in parameter standard deviations
        (Mahalanobis, Gauss-Newton covariance) is below sqrt(stat_tol), with the defects
        below 1e-8 of the state ranges and IPOPT's overall error below 1e-3."""
        lay = self.layout
        lbx = np.full(self.nw, -np.inf)
        ubx = np.full(self.nw, np.inf)
        lbx[:lay.nf], ubx[:lay.nf] = lay.lower, lay.upper
        if x0_rest:
            for b in self.base:
                lbx[b:b + self.nx] = ubx[b:b + self.nx] = 0.0
        lbg = np.zeros(self.ng)
        ubg = np.zeros(self.ng)
        if self.ng > self.n_dyn:
            lbg[self.n_dyn:], ubg[self.n_dyn:] = extra_bounds
        cb = _Iterations(self.nw, self.ng, stream, label)
        opts = {
            "grad_f": self.grad_f, "jac_g": self.jac_g, "hess_lag": self.hess_l,
            "print_time": False, "calc_lam_p": False, "calc_lam_x": False, "no_nlp_grad": True,
            "iteration_callback": cb,
            "ipopt": {"print_level": 0, "sb": "yes", "tol": tol, "max_iter": max_iter,
                      **({"acceptable_tol": 1e-6, "acceptable_iter": 5} if stat_tol is None else
                         {"acceptable_tol": 1e-3, "acceptable_iter": 1, "acceptable_constr_viol_tol": 1e-8,
                          "acceptable_obj_change_tol": stat_tol / (2.0 * self.n_samples)}),
                      "fixed_variable_treatment": "make_constraint",
                      # no MUMPS scaling (the NLP is scaled already): measured on 20 000 samples,
                      # 3 iterations took 0.8 s instead of 6 s with the defaults
                      # QAMD ordering: the parameter columns couple to every sample, the KKT matrix
                      # has a few quasi-dense rows, which AMD's analysis handled superlinearly
                      # (symbolic factorisation 0.53 s at 10 000 samples, 7.3 s at 100 000; 4.9 s at
                      # 30 000 with the exact Hessian) and QAMD detects (10.9 s -> 4.0 s for the
                      # full-rate stage of a 10 s record, 6.7 s -> 1.6 s for a 30 s record's first
                      # stage; same answers).  QAMD with the indefinite exact Hessian stalled MUMPS
                      # under inertia correction; with the inertia-free test below it does not
                      # (measured: 80 iterations from the paper's start in 2.0 s).
                      "mumps_pivot_order": 6, "mumps_permuting_scaling": 0, "mumps_scaling": 0,
                      # the exact Hessian is indefinite far from the optimum: IPOPT's inertia-free
                      # curvature test (Chiang & Zavala) instead of refactorising until the inertia
                      # is right -- measured on a 1 kHz record from the paper's start, 12 iterations
                      # took 18.8 s with inertia correction (MUMPS reallocating for fill-in), 0.5 s with it
                      **({"neg_curv_test_tol": 1e-12} if self.hessian == "exact" else {})},
        }
        solver = ca.nlpsol("oe", "ipopt", self.nlp, opts)
        w0 = self.initial(np.clip(s0, lay.lower, lay.upper))
        if x0_rest:
            for b in self.base:
                w0[b:b + self.nx] = 0.0
        t0 = time.perf_counter()
        sol = solver(x0=w0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        dt = time.perf_counter() - t0
        st = solver.stats()
        wv = np.asarray(sol["x"]).ravel()
        s, states, offs = self.unpack(wv)
        raw = "Diverging_Iterates_Stopped" if cb.diverged else st["return_status"]
        # IPOPT's acceptable level here is the statistical criterion: that is our convergence
        # (IPOPT's own string is kept in ``ipopt_status``)
        status = "Solve_Succeeded" if raw == "Solved_To_Acceptable_Level" and stat_tol is not None else raw
        ok = status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        return _Solution(s, states, offs, float(sol["f"]), status, ok, int(st["iter_count"]), dt, raw)


# ----------------------------------------------------------------------------------------
# one output-error fit
# ----------------------------------------------------------------------------------------
@dataclass
class FitResult:
    """Outcome of :func:`output_error_fit`.

    Attributes
    ----------
    params : ParameterSet
        Fitted values (fixed ones as given).
    layout : ParameterLayout
        What was free, tied, fixed.
    s : numpy.ndarray
        Log-factors of the free columns relative to ``layout.reference``.
    experiments : list of Experiment
        As fitted (possibly decimated).
    states, offsets : list
        Estimated state trajectories (physical units, nx x N) and output offsets per experiment.
    cost : float
        Final objective (mean squared noise-normalised residual / 2).
    status, success, iterations, seconds
        Solver report (summed over stages in a staged fit).
    stages : list of dict
        One entry per solver call.
    notes : list of str
        What the fit decided on its own (held parameters, offsets, smoothing), to report.
    """

    params: ParameterSet
    layout: ParameterLayout
    s: np.ndarray
    experiments: list
    states: list
    offsets: list
    cost: float
    status: str
    success: bool
    iterations: int
    seconds: float
    abs_eps: float = 0.0
    stages: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)

    @property
    def model(self) -> str:
        return self.params.model

    def x0(self, e: int) -> np.ndarray:
        return self.states[e][:, 0]


def _passive_constraint(layout: ParameterLayout) -> tuple[ca.Function, str] | None:
    """sigma2 >= sigma1*(Fs - Fc)/Fc, eq. (10), written Fc*S - sigma1*(Fs - Fc) >= 0 and scaled.

    When B2 and sigma2 share a column only their sum S = B2 + sigma2 is known, and a passive
    split exists iff S >= sigma1*(Fs - Fc)/Fc (B2 >= 0); with sigma2 on its own, S = sigma2."""
    s = ca.MX.sym("s", layout.nf)
    v = ca.exp(ca.DM(layout.theta_ref) + ca.mtimes(ca.DM(layout.T), s))
    P = {n: v[i] for i, n in enumerate(layout.names)}
    tied = any(set(c) == {"B2", "sigma2"} for c in layout.columns)
    S = P["B2"] + P["sigma2"] if tied else P["sigma2"]
    ref = layout.reference
    scale = ref["Fc"] * (ref["B2"] + ref["sigma2"] if tied else max(ref["sigma2"], 1e-300))
    c = (P["Fc"] * S - P["sigma1"] * (P["Fs"] - P["Fc"])) / scale
    return ca.Function("passive", [s], [c]), ("B2+sigma2" if tied else "sigma2")


def output_error_fit(experiments: Sequence[Experiment], layout: ParameterLayout, *,
                     offset: Sequence[bool] | bool = False, abs_eps: float | None = None,
                     passive: bool = False, x0_rest: bool = False, states: list | None = None,
                     x0s: list | None = None,
                     max_iter: int = 300, tol: float = 1e-9, stat_tol: float | None = STAT_TOL, stream=None,
                     label: str = "fit", hessian: str = "exact") -> FitResult:
    """One IPOPT solve of the multiple-shooting output-error NLP.

    Parameters
    ----------
    experiments : sequence of Experiment
        All of the same model.
    layout : ParameterLayout
        Free columns, their start (``layout.reference``) and bounds.
    offset : bool or sequence of bool
        Estimate a constant output offset (per experiment).
    abs_eps : float, optional
        Smoothing of |q2dot| (slave); default :func:`default_abs_eps` of the first record.
    passive : bool
        Add the passivity constraint (10).
    x0_rest : bool
        Hold the initial state at rest (zero) instead of estimating it.
    states : list of arrays, optional
        Initial guess of the state trajectories (default: simulated at ``layout.reference``).
    x0s : list of arrays, optional
        Initial states of those simulations (default: at rest).
    tol, stat_tol : float
        IPOPT's tolerance; the statistical stop (see ``_OutputErrorNLP.solve``; None: off).
    stream : file, optional
        Where to print one progress line per iteration (None: silent).
    """
    model_name = layout.model
    offs = [offset] * len(experiments) if isinstance(offset, bool) else list(offset)
    if model_name == "slave" and abs_eps is None:
        abs_eps = min(default_abs_eps(e) for e in experiments)
    abs_eps = float(abs_eps or 0.0)
    records = [_record(model_name, e, layout.reference, o, abs_eps,
                       states=None if states is None else states[i],
                       x0=None if x0s is None else x0s[i])
               for i, (e, o) in enumerate(zip(experiments, offs))]
    extra, extra_bounds, tag = None, None, ""
    if passive:
        extra, tag = _passive_constraint(layout)
        extra_bounds = (np.zeros(1), np.full(1, np.inf))
    nlp = _OutputErrorNLP(records, layout, extra, hessian)
    sol = nlp.solve(np.zeros(layout.nf), x0_rest=x0_rest, max_iter=max_iter, tol=tol, stat_tol=stat_tol,
                    stream=stream, label=label, extra_bounds=extra_bounds)
    params = layout.values(sol.s)
    res = FitResult(params, layout, sol.s, list(experiments), sol.states, sol.offsets, sol.cost,
                    sol.status, sol.success, sol.iterations, sol.seconds, abs_eps,
                    stages=[{"label": label, "status": sol.status, "iterations": sol.iterations,
                             "seconds": sol.seconds, "samples": int(sum(r.N for r in records)),
                             "cost": sol.cost, "ipopt_status": sol.ipopt_status, "hessian": hessian}])
    res.extra["noise"] = [r.sigma for r in records]
    if passive:
        res.extra["passive_quantity"] = tag
    return res


# ----------------------------------------------------------------------------------------
# the equation-error start (slave): linear least squares along the measured path
# ----------------------------------------------------------------------------------------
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
    win = _savgol_window(len(y), Ts, 4e-3)
    if win < 5:
        return None
    q = savgol_filter(y, win, 2)
    qd = savgol_filter(y, win, 2, deriv=1, delta=Ts)
    qdd = savgol_filter(y, win, 2, deriv=2, delta=Ts)
    U = _inputs(exp, 2)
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


# ----------------------------------------------------------------------------------------
# the user's fit: defaults that follow from identifiability, stages, one call
# ----------------------------------------------------------------------------------------
def _auto_offset(exp: Experiment) -> bool:
    """A record that does not start near zero has an arbitrary sensor zero: fit an offset."""
    y = exp.measurement
    return bool(abs(y[0]) > 5.0 * noise_level(y) + 1e-2 * float(np.ptp(y)))


def default_layout(model: str, init: ParameterSet, experiments: Sequence[Experiment],
                   fix: Mapping[str, float] | None = None, bounds=None, free=None,
                   stribeck: str = "auto", notes: list | None = None) -> ParameterLayout:
    """The parameters a fit of ``experiments`` can move, with the reasons in ``notes``.

    * master: ``a`` and ``k`` (a voltage -> angle record with F1 = 0 does not see ``J`` or
      ``L_eff``; ``J`` comes from the datasheet, paper §3.2);
    * slave: ``B2`` and ``sigma2`` tied (only their sum acts, (5)-(6)); ``K2`` held at its
      start (datasheet) value when no parameter of the force scale is fixed (otherwise
      M2, B2, K2, K_prime and the LuGre forces are known only up to a common factor);
      ``Fc`` and ``v_st`` held when the Stribeck term is flat over the record's velocities
      (``stribeck="auto"``: v_st > 100 x the largest simulated |q2dot|).
    """
    notes = notes if notes is not None else []
    fix = dict(fix or {})
    tie: list = []
    if model == "master":
        if free is None:
            free = ["a", "k"]
            for n in ("J", "L_eff"):
                if n not in fix:
                    fix[n] = init[n]
            notes.append("J and L_eff held (a voltage -> angle record with F1 = 0 does not see them; "
                         "J from the datasheet): B = a*J, K = k*J, M1, B1 follow")
    else:
        if not any(n in fix for n in SLAVE_FORCE_SCALE) and (free is None or "K2" in free):
            fix["K2"] = init["K2"]
            notes.append(f"K2 held at {init['K2']:.6g} N/m: with no force-scale parameter fixed, "
                         "M2, B2, K2, K_prime and the LuGre forces are identifiable only up to a "
                         "common factor -- fix K2 from the datasheet (--fix K2=VALUE)")
        if "M2" not in fix and (free is None or "M2" in free) and not any(
                e.kind == "slave_step" for e in experiments):
            fix["M2"] = init["M2"]
            notes.append(f"M2 held at {init['M2']:.6g} kg: a slow sine barely shows the inertia "
                         "(its resonance is far above the excitation); fit a step with it to find M2")
        if "B2" not in fix and "sigma2" not in fix:
            tie.append(("B2", "sigma2"))
            notes.append("B2 and sigma2 fitted as their sum B2+sigma2 (they multiply the same q2dot "
                         "in (5)-(6)); the split is kept as in the start values")
        if stribeck == "auto" and "v_st" not in fix and "Fc" not in fix:
            ref = init.replace(**fix) if fix else init
            vmax = max(float(np.max(np.abs(slave_model().simulate(ref, _inputs(e, 2).T, Ts=e.sample_time)[:, 1])))
                       for e in experiments)
            if ref["v_st"] > 100.0 * vmax:
                fix["v_st"], fix["Fc"] = ref["v_st"], ref["Fc"]
                notes.append(f"Fc and v_st held: v_st = {ref['v_st']:.3g} m/s is > 100x the record's "
                             f"largest |q2dot| ({vmax:.2g} m/s), the Stribeck term is flat and their "
                             "gradient vanishes; to fit them start v_st near the record's velocities "
                             "(--init) or pass --stribeck free")
    return make_layout(init, fix, tie, bounds, free)


def _decimation(exp: Experiment, target_Ts: float, min_samples: int = 5000) -> int:
    if len(exp) < min_samples or exp.sample_time >= target_Ts / 1.5:
        return 1
    return max(1, int(round(target_Ts / exp.sample_time)))


def _output_error_cost(params: ParameterSet, experiments: Sequence[Experiment], offsets) -> float:
    """Cost of the NLP on the simulation from rest (single shooting): sum of the records' mean
    squared noise-normalised residuals / 2, the offset (if any) at its least-squares value."""
    model = slave_model() if params.model == "slave" else master_model()
    total = 0.0
    for e, o in zip(experiments, offsets):
        q = model.simulate(params, _inputs(e, model.nu).T, Ts=e.sample_time)[:, 0]
        r = e.measurement - q
        if o:
            r = r - np.mean(r)
        c = float(np.mean((r / noise_level(e.measurement)) ** 2)) / 2.0
        total += c if np.isfinite(c) else np.inf
    return total


def _choose_start(layout: ParameterLayout, coarse: Sequence[Experiment], offsets, notes: list,
                  mode: str = "auto") -> tuple[ParameterLayout, float]:
    """The given start or the equation-error start, whichever simulates the records better;
    and the chosen start's cost (inf when not evaluated)."""
    ee = equation_error_start(layout, coarse, offsets)
    if ee is None:
        return layout, math.inf
    c_given = _output_error_cost(layout.reference, coarse, offsets)
    c_ee = _output_error_cost(ee, coarse, offsets)
    if mode == "equation-error" or c_ee < c_given:
        changed = ", ".join(f"{n} = {ee[n]:.4g}" for c in layout.columns for n in c)
        notes.append(f"started from the equation-error estimate ({changed}): its simulation misfit is "
                     f"{c_ee:.3g} against {c_given:.3g} for the given start")
        return layout.rebase(ee), c_ee
    notes.append(f"kept the given start: its simulation misfit {c_given:.3g} is below the "
                 f"equation-error estimate's {c_ee:.3g}")
    return layout, c_given


def fit(experiments: Sequence[Experiment], model: str | None = None, init: ParameterSet | None = None,
        fix: Mapping[str, float] | None = None, bounds: Mapping[str, tuple] | None = None,
        free: Sequence[str] | None = None, offset: bool | str = "auto", passive: bool = False,
        stribeck: str = "auto", hessian: str = "auto", stage_Ts: float | None = 1e-3,
        x0_rest: bool = False, max_iter: int = 300, stream=None, start: str = "auto") -> FitResult:
    """Fit ``model`` to ``experiments`` (one command, staged).

    The slave starts from the equation-error estimate of its free parameters when that
    simulates the records better than ``init`` (``start``).  Stage 0 (slave, from ``init``
    only) holds Fs and fits the rest, stage 1 frees everything, both on the long records
    decimated to ``stage_Ts`` (default 1 kHz) and bounded to ``STAGE1_MAX_ITER`` iterations;
    stage 2 fits every record at full rate from there.  Each stage starts on the simulation
    of its start parameters and ends by the statistical stop (``STAT_TOL``).

    Parameters
    ----------
    experiments : sequence of Experiment
        One model's experiments (fitted jointly).
    model : {"master", "slave"}, optional
        Default: the experiments' model.
    init : ParameterSet, optional
        Start values (default: the paper's Tables I-III).
    fix, bounds, free
        See :func:`make_layout`; the identifiability defaults of :func:`default_layout` apply.
    offset : bool or "auto"
        Estimate an output offset per record; "auto": when a record does not start near zero.
    passive : bool
        Constrain to passive LuGre parameters, eq. (10).
    stribeck : {"auto", "free"}
        "auto" holds Fc and v_st when the Stribeck curve is flat over the record.
    hessian : {"auto", "gauss-newton", "exact"}
        Lagrangian Hessian for IPOPT.  "auto": exact on the decimated first stages (large
        residuals, where Gauss-Newton crawls), Gauss-Newton at full rate (where the exact,
        indefinite Hessian made IPOPT's inertia correction stall MUMPS for minutes on 10 kHz
        records, measured).  Both reach the same KKT point.
    stage_Ts : float or None
        Sample time of the first, decimated stage (None: single stage).
    start : {"auto", "init", "equation-error"}
        Slave: "auto" starts from the equation-error estimate
        (:func:`equation_error_start`) when its simulation fits the (decimated) records
        better than ``init``, "init" always from ``init``.
    stream : file, optional
        Progress output (e.g. ``sys.stderr``).

    Raises
    ------
    FitError
        When IPOPT does not converge; ``err.result`` holds the best point found.
    """
    from .parameters import paper_parameters

    experiments = list(experiments)
    if not experiments:
        raise ParameterError("fit: no experiment given")
    models = {e.model for e in experiments}
    model = model or experiments[0].model
    bad = [str(e.path or e.name) for e in experiments if e.model != model]
    if bad:
        raise ParameterError(f"{bad[0]}: a {experiments[0].kind if len(models) == 1 else 'different'} "
                             f"experiment cannot be fitted by the {model} model; pass only {model} experiments")
    init = init or paper_parameters(model)
    if init.model != model:
        raise ParameterError(f"--init holds {init.model} parameters, the experiments need {model}")
    notes: list[str] = []
    layout = default_layout(model, init, experiments, fix, bounds, free, stribeck, notes)
    if offset == "auto":
        offs = [_auto_offset(e) for e in experiments]
        for e, o in zip(experiments, offs):
            if o:
                notes.append(f"{e.name}: output offset estimated (the record does not start near zero)")
    else:
        offs = [bool(offset)] * len(experiments)
    abs_eps = min(default_abs_eps(e) for e in experiments) if model == "slave" else 0.0
    if model == "slave":
        notes.append(f"|q2dot| smoothed as sqrt(q2dot^2 + eps^2), eps = {abs_eps:.1e} m/s")
    stages, t_all = [], time.perf_counter()
    x0s, current = None, layout
    factors = [_decimation(e, stage_Ts) if stage_Ts else 1 for e in experiments]
    coarse = [decimate(e, f) for e, f in zip(experiments, factors)]
    from_data, c_start = False, math.inf
    if start not in ("auto", "init", "equation-error"):
        raise ParameterError(f"start={start!r}: expected 'auto', 'init' or 'equation-error'")
    if model == "slave" and start != "init":
        current, c_start = _choose_start(layout, coarse, offs, notes, start)
        from_data = current is not layout
    common = dict(offset=offs, abs_eps=abs_eps, passive=passive, x0_rest=x0_rest, stream=stream)
    # "auto": the exact Hessian on the small first stages (far from the optimum the residual is
    # large and Gauss-Newton crawls: measured 80+ iterations against 38), Gauss-Newton at full
    # rate (near the optimum both converge alike, and the exact one stalled MUMPS for minutes
    # on 10 kHz records -- also on a 0.1 s step left at 10 kHz in the first stages)
    # and on a passive (constrained) 1 kHz fit: Gauss-Newton there
    coarse_only = all(c.sample_time >= 0.5e-3 for c in coarse) and not passive
    # ... and Gauss-Newton too from a start whose residuals are near the noise already (rms below
    # NEAR_NOISE_COST: there it approximates the Hessian well; measured on the piezo-dbo record,
    # rms 5.5x the noise, it wandered off from the equation-error start where the exact one converges)
    near = c_start <= NEAR_NOISE_COST
    h_first = ("exact" if coarse_only and not near else "gauss-newton") if hessian == "auto" else hessian
    h_final = "gauss-newton" if hessian == "auto" else hessian
    # Stage 0 (slave): hold Fs, the LuGre saturation level, and fit the rest.  Measured: from the
    # paper's thin loop (Fs = 10 N) straight to a wide one, IPOPT can slide into Fs -> 0 (the
    # hysteresis switched off, a linear model) and stay; with Fs held first, the rest settles and
    # the next stage finds Fs.
    pre = []
    if model == "slave" and "Fs" in layout.free and len(layout.columns) > 1 and not from_data:
        pre.append(("stage 0, Fs held", layout.restrict(["Fs"])))
    if any(f > 1 for f in factors) or pre or (from_data and not near):
        pre.append(("stage 1, decimated" if any(f > 1 for f in factors) else "stage 1", layout))
    final_needed = any(f > 1 for f in factors) or not pre
    for label, lay in pre:
        # a stage that does not converge quickly is abandoned; the next starts where the last good one ended
        r1 = output_error_fit(coarse, lay.rebase(current.reference) if lay is not layout else current,
                              x0s=x0s, max_iter=min(max_iter, STAGE1_MAX_ITER), label=label,
                              hessian=h_first, **common)
        stages += r1.stages
        if r1.success:
            current = layout.rebase(r1.params)
            x0s = [r1.x0(i) for i in range(len(experiments))]
            res = r1
        else:
            notes.append(f"{label} ended with {r1.status}; the next stage starts from the previous values")
    if final_needed or not stages[-1]["status"].startswith("Solve"):
        res = output_error_fit(experiments, current, x0s=x0s, max_iter=max_iter,
                               label="stage 2, full rate" if stages else "fit", hessian=h_final, **common)
        stages += res.stages
    res.layout = current
    res.stages = stages
    res.notes = notes
    res.iterations = sum(s["iterations"] for s in stages)
    res.seconds = time.perf_counter() - t_all
    res.extra["offset"] = offs
    res.extra["hessian"] = hessian
    if passive and res.success:
        res = _split_passive(res)
        free_fit = output_error_fit(experiments, layout.rebase(res.params), offset=offs, abs_eps=abs_eps,
                                    x0s=[res.x0(i) for i in range(len(experiments))], max_iter=max_iter,
                                    stream=stream, label="unconstrained, for comparison", hessian=hessian)
        p = res.params
        res.extra["passive"] = {
            "constraint": "sigma2 >= sigma1*(Fs - Fc)/Fc (eq. 10)",
            "margin_rho": p["sigma2"] - p["sigma1"] * (p["Fs"] - p["Fc"]) / p["Fc"],
            "cost_passive": res.cost, "cost_unconstrained": free_fit.cost,
            "cost_increase_relative": (res.cost - free_fit.cost) / max(free_fit.cost, 1e-300),
            "unconstrained_status": free_fit.status,
        }
    if not res.success:
        raise FitError(f"IPOPT did not converge: {res.status} after {res.iterations} iterations "
                       "(best point kept in the error's result)", res)
    return res


def _split_passive(res: FitResult) -> FitResult:
    """With B2+sigma2 tied, put at least sigma1*(Fs-Fc)/Fc into sigma2 (same output, eq. (10))."""
    p = res.params
    if not any(set(c) == {"B2", "sigma2"} for c in res.layout.columns):
        return res
    need = p["sigma1"] * (p["Fs"] - p["Fc"]) / p["Fc"]
    total = p["B2"] + p["sigma2"]
    if p["sigma2"] < need:
        s2 = min(need, total)  # the constraint holds on the sum to IPOPT's tolerance
        res.params = p.replace(sigma2=s2, B2=total - s2)
        res.notes.append(f"passive split: sigma2 raised to sigma1*(Fs-Fc)/Fc = {s2:.6g}, B2 = {total - s2:.6g} "
                         "(the output depends on B2+sigma2 only)")
    return res
