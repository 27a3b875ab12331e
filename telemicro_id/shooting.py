"""The multiple-shooting output-error NLP, solved by IPOPT.

    min  sum_e sum_k ((y_e[k] - q_e[k] - offset_e) / s_e)^2 / (2 N)
    s.t. x_e[k+1] = step(x_e[k], u_e[k], p)          (multiple shooting)

The states of every sample are decision variables, initialised with the simulation at the
start parameters; the solver may leave the dynamics violated on the way (the defects close
only at convergence), which lets multiple shooting converge from far where single shooting
needs luck.  Parameters in log scale (:mod:`telemicro_id.layout`), states scaled by their
range in the data, residuals by each record's noise level (:mod:`telemicro_id.records`).

The derivatives come from per-sample kernels (:mod:`telemicro_id.kernels`) compiled once
and cached; the NLP's sparse Jacobian and Hessian are assembled from their mapped blocks.
"""
from __future__ import annotations

import contextlib
import ctypes
import math
import os
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from telemicro_contract.errors import SolverError

from .experiments import Experiment
from .layout import ParameterLayout
from .parameters import ParameterSet
from .records import Record, default_abs_eps, make_record

__all__ = ["FitError", "FitResult", "STAT_TOL", "output_error_fit"]

#: Iterations allowed to a first stage; one that does not converge within them is abandoned
#: and the next starts from the last good point.  An iteration bound, not wall time: the
#: fit's path is the same on any machine.
STAGE1_MAX_ITER = 80
#: An iterate whose largest defect exceeds this (scaled states: 1 = the state's range) has
#: blown up; the solve is stopped there (see ``_Iterations``).  Measured on the convergence study (each
#: iteration of the loop fits of truths 0-11, the step fits of 0-4, seed 0): the step of truth 4 took
#: an IPOPT watchdog trial step from 0.034 to 5.3e4 state ranges, and the factorisations there took 29 s
#: and 11 s (MUMPS reallocating three times for fill-in), 40 of the fit's 73 s -- the former limit 1e6
#: let it through.  The largest defect an iterate came back from was 5.6e3 (an earlier watchdog trial
#: of the same solve, reverted by IPOPT in 2 iterations of 0.05 s), the largest in a stage that then
#: converged or stalled 249: the limit lies between what IPOPT recovers from cheaply and what stalls it.
DIVERGED_DEFECT = 1e4
#: A start whose cost (mean squared residual in noise units / 2; 0.5 at the noise floor) is
#: below this is "near the noise": its first stage uses the Gauss-Newton Hessian.
NEAR_NOISE_COST = 2.0
#: A solve with ``stall=True`` stops when its last STALL_ITERATIONS iterations lowered the misfit by
#: less than the noise can tell and did not close the defects (3x, or below STALL_DEFECT).
STALL_ITERATIONS = 10
STALL_DEFECT = 1e-6
#: A watched column (``output_error_fit(watch=...)``) within this of a bound (log scale) for
#: BOUND_WATCH_ITERATIONS iterations in a row stops the solve: its answer is on the bound.
BOUND_WATCH_TOL = 1e-2
BOUND_WATCH_ITERATIONS = 4
#: Converged when the last step moved the parameters by less than sqrt(STAT_TOL) standard
#: deviations (Mahalanobis): 2 N |delta cost| < STAT_TOL, see ``_OutputErrorNLP.solve``.
STAT_TOL = 1e-2
#: IPOPT's initial barrier parameter for a stage that starts at a converged answer of the same
#: structure (``output_error_fit(warm=True)``: the full-rate stage after the decimated one).  Only the
#: free columns have bounds, and they start inside them; IPOPT's default 0.1 spends the first
#: iteration(s) pushing that barrier down.  Measured on the light rig's warm 2 s fit (20 000 samples,
#: 3 rounds alternating): 4 -> 3 iterations, 1.67 -> 1.47 s CPU for the stage; the answer moved in the
#: 7th digit (M2 0.30285635 -> 0.30285627), far inside its 1 % interval.
WARM_MU_INIT = 1e-4
#: A converged answer's defects are below this (scaled states: of each state's range).  Not looser: for a
#: position defect d to move the cost by less than the statistical stop, d <~ 0.1 / (sqrt(N) D0 / sigma), 5e-9
#: on the light rig's 300 000 samples (D0 / sigma = 36 000; docs/identification.md, speed18).
DEFECT_TOL = 1e-8
#: IPOPT's acceptable level (the statistical stop, ``_OutputErrorNLP.solve``) is taken with the defects below
#: this instead; the answer's trajectory is then closed by simulating each record from its initial state at
#: the answer's parameters with the NLP's own step (:meth:`_OutputErrorNLP.closed`), on which every defect
#: vanishes, and kept when that moved the cost by less than the statistical stop
#: itself, 2 N |delta cost| < STAT_TOL -- the defects matter only through the cost, and this measures their
#: effect instead of bounding it.  Otherwise IPOPT goes on from the iterate with the defects held to
#: DEFECT_TOL.  Measured on the light rig's 30 s loop, its full-rate stage (300 000 samples): iteration 3
#: has the final cost and defects of 1.9e-8, IPOPT's 4th iteration only closed them (a factorisation,
#: 2.5-5 s CPU of a 14-17 s stage); closed by simulation instead, 2 N delta cost = -2.1e-7, M2 moved by
#: 7.5e-7 relative (its 95 % interval: ~1 %).  1e-6: the defect level taken as closed elsewhere
#: (STALL_DEFECT, ``multistart``'s usable answer).
ACCEPT_DEFECT = 1e-6
# Such a warm stage with the Gauss-Newton Hessian also starts its constraint multipliers at zero
# (IPOPT's ``constr_mult_init_max`` 0) instead of IPOPT's least-squares estimate: that Hessian does not
# depend on the multipliers, so the primal step of the KKT system [W J'; J 0] does not either (its
# multiplier part is the new multiplier itself), and the estimate costs one more factorisation of an
# augmented system as large as an iteration's.  Measured on the light rig's 30 s loop, its full-rate stage
# (300 000 samples, 4 iterations both ways; IPOPT's timing statistics, CPU): initialisation 2.50 -> 0.58 s,
# the first iteration's factorisation +0.66 s, so ~0.7 s of a 17-18 s stage; M2 moved in the 12th digit
# (0.29897528019312986 -> 0.29897528019223407); on the 2 s loop's stage the answer is the same to 17 digits.
#: Levenberg-Marquardt damping of the free columns in the Hessian IPOPT steps with: PARAMETER_DAMPING / N
#: on each column's diagonal (the information of a prior of std 1 on its log scale, about the current
#: iterate).  The Hessian only shapes the steps: the gradient, hence the answer (a KKT point of the NLP),
#: is unchanged.  A column the records determine to a relative std s has information 1/s^2 >> 1 (s = 0.1:
#: its step changes by ~1 %); one they do not see (a step alone: M2 of an overdamped stage, Fs of bristles
#: that never slide) moved unboundedly along a Gauss-Newton step: measured on the convergence study's
#: truth 10, the 0.2 s step fitted from the truth itself left the defects at 190 state ranges in its 4th
#: iteration and diverged (K' x1e6, sigma0 x3e-6); with the damping (and the record held at rest,
#: ``records.starts_at_rest``) the fit from the paper's values converges.  Used where the records all start
#: at rest (a step alone, ``estimation._at_rest``): on every fit it broke the measured piezo-dbo 0-10 s fit
#: from the paper's values (Diverging_Iterates_Stopped after 200 iterations; it converges undamped).
PARAMETER_DAMPING = 1.0


class FitError(SolverError):
    """The solver did not converge.  ``result`` holds the best point found (a :class:`FitResult`).

    Parameters
    ----------
    message : str
        What happened, with the solver's status.
    result : FitResult, optional
        The best point found.
    """

    def __init__(self, message: str, result: "FitResult | None" = None) -> None:
        super().__init__(message)
        self.result = result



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


@lru_cache(maxsize=1)
def _solver_blas():
    """The OpenBLAS that CasADi's MUMPS calls (``libcasadi-tp-openblas`` next to the casadi
    package), or None when this CasADi build brings none (another BLAS: left as it is).

    The copy IPOPT's plugin loaded, taken by its name among the loaded libraries (``RTLD_NOLOAD``):
    the wheel ships the library three times as plain files (``.so``, ``.so.0``, ``.so.0.3``, no
    symlinks), MUMPS loads ``.so.0`` by its soname, and opening another of the files by its path
    maps a second, independent OpenBLAS.  Until 2026-12-17 this opened ``.so`` after IPOPT had
    loaded ``.so.0`` (both in /proc/self/maps): the thread count was set on a library no solver
    used, and MUMPS kept its second thread (0.41 s of another thread's CPU inside the 2 s fit's
    full-rate solve, docs/identification.md, "The solver's BLAS on one thread, at last")."""
    names = [lib.name for lib in sorted(Path(ca.__file__).parent.glob("libcasadi-tp-openblas.so*"))]
    for attempt in range(2):
        if attempt:
            ca.load_nlpsol("ipopt")  # not loaded yet (CasADi warns when it is: so only now)
        for name in names:
            try:
                blas = ctypes.CDLL(name, mode=getattr(os, "RTLD_NOLOAD", 0))
                blas.openblas_get_num_threads.restype = ctypes.c_int
                blas.openblas_set_num_threads.argtypes = [ctypes.c_int]
                return blas
            except (OSError, AttributeError):
                continue
    return None


@contextlib.contextmanager
def _single_threaded_blas():
    """MUMPS' BLAS on one thread while IPOPT runs (restored after).

    The dense fronts of this KKT matrix are small (a few parameter rows coupled to every sample):
    a second BLAS thread only spins.  Measured on the full-rate stage of the light rig's warm 2 s fit
    (20 000 samples, load 1.8; OPENBLAS_NUM_THREADS=1 against the default 2): 3.17 -> 1.62 s CPU,
    2.30 -> 1.64 s wall, the same iterates and cost to the last printed digit."""
    blas = _solver_blas()
    if blas is None:
        yield
        return
    before = blas.openblas_get_num_threads()
    blas.openblas_set_num_threads(1)
    try:
        yield
    finally:
        blas.openblas_set_num_threads(before)


def _state_jacobian(Jx: ca.MX, nx: int, M: int, offset: bool) -> ca.MX:
    """d(defects)/d(states) of one record: rows c_k = xs[k+1] - G(xs[k]) (k < M), columns xs[0..M]
    (and the offset's, empty): the blocks -dG/dxs_k at (k, k) and +I at (k, k+1), assembled in
    compressed-column order directly -- column (k, j) holds +1 (row k-1, j) then -Jx_k[:, j] -- without
    the triplet sort and gather of :func:`_triplet_matrix` (measured: most of the NLP build at full
    rate, 0.25 of 0.41 s on 20 000 samples).  ``Jx`` is the mapped kernel's nx x nx*M output.  The
    columns of xs[1..M-1] are one contiguous run of ``vec([1; -Jx])`` (a nonzero slice, not a column
    slice of a matrix: measured on 299 999 samples, 1.39 -> 0.63 s CPU to build, the same nonzeros)."""
    negJ = -Jx
    ones = ca.DM.ones(1, nx * M)
    nz = ca.vertcat(ca.vec(negJ[:, :nx]), ca.vec(ca.vertcat(ones, negJ))[nx * (nx + 1):], ca.DM.ones(nx))
    return ca.MX(_state_jacobian_sparsity(nx, M, offset), nz)


@lru_cache(maxsize=16)
def _state_jacobian_sparsity(nx: int, M: int, offset: bool) -> ca.Sparsity:
    """The pattern of :func:`_state_jacobian` (the same for every stage of one record length)."""
    k = np.arange(1, M)[:, None, None]
    j = np.arange(nx)[None, :, None]
    mid = np.concatenate([np.broadcast_to(nx * (k - 1) + j, (M - 1, nx, 1)),
                          np.broadcast_to(nx * k + np.arange(nx)[None, None, :], (M - 1, nx, nx))], axis=2)
    rows = np.concatenate([np.tile(np.arange(nx), nx), mid.ravel(), nx * (M - 1) + np.arange(nx)])
    counts = np.concatenate([np.full(nx, nx), np.full(nx * (M - 1), nx + 1), np.ones(nx, dtype=int)])
    colind = np.concatenate([[0], np.cumsum(counts), np.full(int(offset), counts.sum())])
    return ca.Sparsity(nx * M, nx * (M + 1) + int(offset), colind.tolist(), rows.tolist())


def _parameter_jacobian(JtT: ca.MX, T: np.ndarray) -> ca.MX:
    """d(defects)/d(free columns) of one record, (nx*M) x nf dense, rows c_k[i] at i + nx*k:
    -dG/dtheta_k T.  ``JtT`` is the mapped kernel's n_theta x nx*M output ((dG/dtheta_k)' of every
    sample side by side, :class:`telemicro_id.kernels.StepKernels`), so the result is -(T' JtT)': one
    product and one transpose (measured on 299 999 samples: 1.37 -> 0.44 s CPU to build against the
    n_theta strided column slices of dG/dtheta it replaces, the same nonzeros)."""
    return -ca.mtimes(ca.DM(T).T, JtT).T


class _Iterations(ca.Callback):
    """IPOPT iteration callback: one progress line per iteration, and a guard.

    The guard stops the solve (IPOPT's ``User_Requested_Stop``) when an iterate has blown up
    (max|defect| > DIVERGED_DEFECT in scaled states, or a non-finite cost).  Measured: along a
    direction the data do not determine, a line-search trial point reached defects of 1e27,
    and MUMPS then spent minutes reallocating for the fill-in of the next factorization --
    a single iteration that ``max_iter`` cannot bound."""

    def __init__(self, nx, ng, stream, label, watch=None, stall_samples: int = 0):
        ca.Callback.__init__(self)
        self.nx, self.ng, self.stream, self.label = nx, ng, stream, label
        self.it, self.t0, self.diverged, self.last_defect = 0, time.perf_counter(), False, math.inf
        self.watch, self.near, self.at_bound = watch, 0, False
        self.stall_samples, self.costs, self.defects, self.stalled = stall_samples, [], [], False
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
        self.last_defect = inf
        if not (math.isfinite(f) and inf <= DIVERGED_DEFECT):
            self.diverged = True
            return [1]
        self.costs.append(f)
        self.defects.append(inf)
        k = STALL_ITERATIONS
        if self.stall_samples and len(self.costs) > 2 * k:
            # the last k iterations lowered neither the misfit by what the noise can tell (2 N dcost < 1)
            # nor the defects by 3x: a flat valley (a parameter the records cannot see); stop -- on a
            # feasible trajectory the point is the answer, otherwise the start failed
            no_fit = 2.0 * self.stall_samples * (min(self.costs[:-k]) - min(self.costs[-k:])) < 1.0
            no_close = min(self.defects[-k:]) > min(self.defects[:-k]) / 3.0 or inf <= STALL_DEFECT
            if no_fit and no_close:
                self.stalled = True
                return [1]
        if self.watch:  # a watched column that stays on a bound: the answer is there
            x = np.asarray(arg[ca.nlpsol_out().index("x")]).ravel()
            on = any(x[j] >= hi - BOUND_WATCH_TOL or x[j] <= lo + BOUND_WATCH_TOL for j, lo, hi in self.watch)
            self.near = self.near + 1 if on else 0
            if self.near >= BOUND_WATCH_ITERATIONS:
                self.at_bound = True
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
    max_defect: float = math.inf
    biases: list = field(default_factory=list)   # actuator bias per record [V] (0 when not estimated)


class _OutputErrorNLP:
    def __init__(self, records: list[Record], layout: ParameterLayout,
                 extra_constraints: ca.Function | None = None, hessian: str = "exact",
                 priors: Mapping[str, tuple[float, float]] | None = None, damping: float = 0.0):
        self.records, self.layout = records, layout
        nf = layout.nf
        T = layout.T
        ntheta = T.shape[0]
        nx = records[0].kernels.nx
        self.nx = nx
        # the physical states (an estimated actuator bias is one more, constant state)
        self.nphys = nx - (1 if records[0].bias else 0)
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
        J_par, J_state = [], []   # per record: d/d(free columns), d/d(its states and offset)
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
            # plain maps (theta, D broadcast); maps with reduced (repeated) arguments build no cheaper
            # (measured on 299 999 samples: J 1.30-1.43 s CPU against 1.08 s and 0.22 s for the plain
            # map's call); the Hessian kernel only for the exact Hessian
            kG, kJ = r.kernels.mapped("G", M), r.kernels.mapped("J", M)
            D = ca.DM(r.D)
            X0 = Xs[:, :-1]
            g_parts.append(ca.vec(Xs[:, 1:] - kG(X0, U, theta, D)))
            # constraint Jacobian: c_k = xs[k+1] - G(xs[k]); blocks -Jx, +I, -Jtheta T
            _, Jx, JtT = kJ(X0, U, theta, D)
            J_state.append(_state_jacobian(Jx, nx, M, bool(r.offset)))
            if nf:
                J_par.append(_parameter_jacobian(JtT, T))
            # Hessian of the Lagrangian (upper triangle), constraint part: -lam_k' G_k.
            # Gauss-Newton leaves it out: the objective's curvature alone (positive semi-definite).
            if hessian == "exact":
                k = np.arange(M)
                i, j = np.meshgrid(np.arange(nx), np.arange(nx), indexing="ij")
                ii, ci = np.arange(nx), np.arange(nf)
                Lam = ca.reshape(lam_g[gbase:gbase + nx * M], nx, M)
                Hxx, Hxt, Htt = r.kernels.mapped("H", M)(X0, U, theta, D, Lam)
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
            J_par.append(ca.densify(Je))
            He = ca.Function("he", [ss, ll], [ca.hessian(ca.dot(ll, extra_constraints(ss)), ss)[0]])(
                s, lam_g[gbase:gbase + ne])
            c1, c2 = np.meshgrid(np.arange(nf), np.arange(nf), indexing="ij")
            m = (c1 <= c2).reshape(-1, order="F")
            H_rows.append(c1.reshape(-1, order="F")[m])
            H_cols.append(c2.reshape(-1, order="F")[m])
            H_vals.append(ca.vec(ca.densify(He))[np.flatnonzero(m).tolist()])
        if priors and nf:
            # datasheet priors: 0.5*((p - mean)/std)^2 / N, p = exp(theta); Hessian in s exact, or
            # its Gauss-Newton part ((p/std)^2 T'T) -- positive semi-definite like the rest of it
            Hp = ca.MX(nf, nf)
            for n, (mean, std) in priors.items():
                i = layout.names.index(n)
                t = ca.DM(T[i:i + 1, :])
                pn = ca.exp(theta[i])
                f = f + 0.5 * ((pn - mean) / std) ** 2 / Ntot
                curv = pn * pn if hessian != "exact" else pn * (2.0 * pn - mean)
                Hp = Hp + lam_f * curv / (std * std * Ntot) * ca.mtimes(t.T, t)
            c1, c2 = np.meshgrid(np.arange(nf), np.arange(nf), indexing="ij")
            m = (c1 <= c2).reshape(-1, order="F")
            H_rows.append(c1.reshape(-1, order="F")[m])
            H_cols.append(c2.reshape(-1, order="F")[m])
            H_vals.append(ca.vec(Hp)[np.flatnonzero(m).tolist()])
        if nf and damping:
            # Levenberg-Marquardt damping of the free columns (see PARAMETER_DAMPING)
            H_rows.append(np.arange(nf))
            H_cols.append(np.arange(nf))
            H_vals.append(lam_f * ca.DM.ones(nf) * (damping / Ntot))
        g = ca.vertcat(*g_parts)
        p = ca.MX.sym("p", 0)
        # [d/d(free columns) | the records' state blocks on the diagonal]; extra constraints: no state column
        ne = ng - gbase
        Jmat = ca.horzcat(ca.vertcat(*J_par) if J_par else ca.MX(ng, 0),
                          ca.vertcat(ca.diagcat(*J_state), ca.MX(ne, nw - nf)))
        Hmat = _triplet_matrix(nw, nw, np.concatenate(H_rows), np.concatenate(H_cols), ca.vertcat(*H_vals))
        self.f_fun = ca.Function("nlp_f", [w], [f])
        self.grad_f = ca.Function("nlp_grad_f", [w, p], [f, ca.gradient(f, w)], ["x", "p"], ["f", "grad"])
        self.jac_g = ca.Function("nlp_jac_g", [w, p], [g, Jmat], ["x", "p"], ["g", "jac"])
        self.hess_l = ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [Hmat],
                                  ["x", "p", "lam_f", "lam_g"], ["hess"])
        self.nlp = {"x": w, "f": f, "g": g}
        self.extra = extra_constraints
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
        """Free columns, physical state trajectories, output offsets and actuator biases [V]."""
        s = wv[:self.layout.nf].copy()
        states, offs, biases = [], [], []
        for e, r in enumerate(self.records):
            Xs = wv[self.base[e]:self.base[e] + self.nx * r.N].reshape(self.nx, r.N, order="F")
            X = Xs * r.D[:, None]
            states.append(X[:self.nphys])
            biases.append(float(X[-1, 0]) if r.bias else 0.0)
            offs.append(float(wv[self.offidx[e]] * r.O) if r.offset else 0.0)
        return s, states, offs, biases

    def rest_flags(self, x0_rest) -> list[bool]:
        """``x0_rest`` (one bool, or one per record) as one bool per record."""
        if isinstance(x0_rest, (bool, np.bool_)):
            return [bool(x0_rest)] * len(self.records)
        return [bool(r) for r in x0_rest]

    def solve(self, s0, *, x0_rest: bool | Sequence[bool] = False, max_iter: int = 300, tol: float = 1e-9,
              stat_tol: float | None = STAT_TOL, stream=None, label: str = "fit",
              extra_bounds=None, watch: Sequence[str] = (), stall: bool = False, warm: bool = False) -> _Solution:
        """Solve with IPOPT.  Converged: IPOPT's ``tol``, or (``stat_tol``) its acceptable level
        tied to the statistics -- the last step changed the cost by less than
        ``stat_tol / (2 N)`` (N samples), i.e. its length in parameter standard deviations
        (Mahalanobis, Gauss-Newton covariance) is below sqrt(stat_tol), with the defects
        below DEFECT_TOL (1e-8 of the state ranges) and IPOPT's overall error below 1e-3.  IPOPT
        takes that level with the defects below ACCEPT_DEFECT; such an answer's trajectory is then
        closed by simulation (:meth:`closed`), or IPOPT goes on with the defects held to DEFECT_TOL."""
        lay = self.layout
        lbx = np.full(self.nw, -np.inf)
        ubx = np.full(self.nw, np.inf)
        lbx[:lay.nf], ubx[:lay.nf] = lay.lower, lay.upper
        rest = self.rest_flags(x0_rest)
        for b, r in zip(self.base, rest):  # the physical states; a bias stays free
            if r:
                lbx[b:b + self.nphys] = ubx[b:b + self.nphys] = 0.0
        lbg = np.zeros(self.ng)
        ubg = np.zeros(self.ng)
        if self.ng > self.n_dyn:
            lbg[self.n_dyn:], ubg[self.n_dyn:] = extra_bounds
        watched = [(j, lay.lower[j], lay.upper[j] if c.name != "Fc/Fs" else lay.upper[j])
                   for j, c in enumerate(lay.columns) if c.name in (watch or ())]
        watched = [(j, lo if lay.columns[j].name != "Fc/Fs" else -np.inf, hi) for j, lo, hi in watched]
        cb = _Iterations(self.nw, self.ng, stream, label, watched, self.n_samples if stall else 0)
        opts = {
            "grad_f": self.grad_f, "jac_g": self.jac_g, "hess_lag": self.hess_l,
            "print_time": False, "calc_lam_p": False, "calc_lam_x": False, "no_nlp_grad": True,
            "iteration_callback": cb,
            "ipopt": {"print_level": 0, "sb": "yes", "tol": tol, "max_iter": max_iter,
                      **({"acceptable_tol": 1e-6, "acceptable_iter": 5} if stat_tol is None else
                         {"acceptable_tol": 1e-3, "acceptable_iter": 1, "acceptable_constr_viol_tol": ACCEPT_DEFECT,
                          "acceptable_obj_change_tol": stat_tol / (2.0 * self.n_samples)}),
                      **({"mu_init": WARM_MU_INIT} if warm else {}),
                      **({"constr_mult_init_max": 0.0} if warm and self.hessian != "exact" else {}),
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
        for b, r in zip(self.base, rest):
            if r:
                w0[b:b + self.nphys] = 0.0
        t0 = time.perf_counter()
        with _single_threaded_blas():
            sol = solver(x0=w0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        st = solver.stats()
        wv, fv = np.asarray(sol["x"]).ravel(), float(sol["f"])
        if (st["return_status"] == "Solved_To_Acceptable_Level" and stat_tol is not None and not cb.diverged
                and cb.last_defect > DEFECT_TOL):
            closed = self.closed(wv, fv, stat_tol, lbg[self.n_dyn:], ubg[self.n_dyn:])
            if closed is not None:
                wv, cb.last_defect = closed
                fv = float(self.f_fun(wv))
            else:  # the defects moved the cost: IPOPT goes on from the iterate, defects held to DEFECT_TOL
                opts["ipopt"].update(acceptable_constr_viol_tol=DEFECT_TOL, mu_init=WARM_MU_INIT,
                                     max_iter=max(max_iter - int(st["iter_count"]), 1))
                iters = int(st["iter_count"])
                solver = ca.nlpsol("oe", "ipopt", self.nlp, opts)
                with _single_threaded_blas():
                    sol = solver(x0=wv, lam_g0=sol["lam_g"], lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
                st = dict(solver.stats())
                st["iter_count"] = iters + int(st["iter_count"])
                wv, fv = np.asarray(sol["x"]).ravel(), float(sol["f"])
        dt = time.perf_counter() - t0
        s, states, offs, biases = self.unpack(wv)
        raw = ("Diverging_Iterates_Stopped" if cb.diverged else "Stopped_At_Bound" if cb.at_bound
               else "Stopped_Stalled" if cb.stalled else st["return_status"])
        # IPOPT's acceptable level here is the statistical criterion: that is our convergence
        # (IPOPT's own string is kept in ``ipopt_status``)
        status = "Solve_Succeeded" if raw == "Solved_To_Acceptable_Level" and stat_tol is not None else raw
        ok = status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        return _Solution(s, states, offs, fv, status, ok, int(st["iter_count"]), dt, raw,
                         cb.last_defect, biases)

    def closed(self, wv: np.ndarray, f: float, stat_tol: float, lbe: np.ndarray,
               ube: np.ndarray) -> tuple[np.ndarray, float] | None:
        """``(w, max|defect|)``: the iterate ``wv`` (cost ``f``) with every record's states replaced by the
        simulation from its initial state at the iterate's parameters by the NLP's own step
        (:meth:`telemicro_id.kernels.StepKernels.simulate`: every defect vanishes), or None when that moves
        the cost by the statistical stop or more (2 N |delta cost| >= ``stat_tol``), or leaves the extra
        constraints (bounds ``lbe``, ``ube``: the passivity (10)) violated by more than DEFECT_TOL (see
        ACCEPT_DEFECT)."""
        lay, nx = self.layout, self.nx
        s = wv[:lay.nf]
        theta = np.asarray(ca.DM(lay.theta_ref) + ca.mtimes(ca.DM(lay.T), ca.DM(s))).ravel()  # as the NLP's
        worst = 0.0
        if self.extra is not None:
            ce = np.asarray(self.extra(s)).ravel()
            worst = float(np.max(np.maximum(lbe - ce, ce - ube), initial=0.0))
        w = wv.copy()
        for e, r in enumerate(self.records):
            b = self.base[e]
            X = r.kernels.simulate(wv[b:b + nx], r.U, theta, r.D)
            if not np.all(np.isfinite(X)):
                return None
            w[b:b + nx * r.N] = X.ravel(order="F")
        if worst > DEFECT_TOL or not 2.0 * self.n_samples * abs(float(self.f_fun(w)) - f) < stat_tol:
            return None
        return w, worst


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
    biases : list of float
        Estimated constant actuator bias per experiment [V] (0 where not estimated; see
        ``extra["bias"]``): the actuator saw the logged voltage plus it.
    cost : float
        Final objective (mean squared noise-normalised residual / 2).
    status, success, iterations, seconds
        Solver report (summed over stages in a staged fit).
    stages : list of dict
        One entry per solver call.
    abs_eps : float
        Smoothing of |q2dot| used [m/s].
    stages : list of dict
        One entry per solver call.
    notes : list of str
        What the fit decided on its own (held parameters, offsets, smoothing, the structure's
        tests), to report.
    extra : dict
        Further results: ``"noise"``, ``"priors"``, ``"data_cost"``, ``"decisions"``,
        ``"conditions"`` (the gate's eqs. (6), (10), (14) on the answer), ``"quality"``.

    The identifiability report (:func:`telemicro_id.identifiability.analyse`) is computed on
    first use: :meth:`identifiability`, :attr:`covariance`, :attr:`intervals`.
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
    biases: list = field(default_factory=list)

    @property
    def model(self) -> str:
        return self.params.model

    def x0(self, e: int) -> np.ndarray:
        """The estimated initial state of record ``e`` [physical units].

        Parameters
        ----------
        e : int
            Record index.
        """
        return self.states[e][:, 0]

    @property
    def estimates_bias(self) -> bool:
        """Whether the fit estimated an actuator bias per record (``fit(..., bias=True)``)."""
        return bool(any(self.extra.get("bias", [])))

    def bias(self, e: int) -> float:
        """The estimated actuator bias of record ``e`` [V] (0 when none was estimated).

        Parameters
        ----------
        e : int
            Record index.
        """
        return self.biases[e] if self.biases else 0.0

    def identifiability(self) -> dict:
        """The identifiability report of :func:`telemicro_id.identifiability.analyse` (computed once)."""
        if "identifiability" not in self.extra:
            from .identifiability import analyse

            self.extra["identifiability"] = analyse(self)
        return self.extra["identifiability"]

    @property
    def covariance(self) -> tuple[list, np.ndarray]:
        """``(column names, covariance)`` of the free columns' log-factors (Gauss-Newton, priors in)."""
        rep = self.identifiability()
        return list(rep["covariance_log"]["names"]), np.asarray(rep["covariance_log"]["matrix"])

    @property
    def intervals(self) -> dict:
        """95 % interval per parameter ``[low, high]`` [its unit], None where not estimated."""
        return {n: a["ci95"] for n, a in self.identifiability()["parameters"].items()}


def _passive_constraint(layout: ParameterLayout) -> tuple[ca.Function, str] | None:
    """sigma2 >= sigma1*(Fs - Fc)/Fc, eq. (10), written Fc*S - sigma1*(Fs - Fc) >= 0 and scaled.

    When B2 and sigma2 share a column only their sum S = B2 + sigma2 is known, and a passive
    split exists iff S >= sigma1*(Fs - Fc)/Fc (B2 >= 0); with sigma2 on its own, S = sigma2."""
    s = ca.MX.sym("s", layout.nf)
    v = ca.exp(ca.DM(layout.theta_ref) + ca.mtimes(ca.DM(layout.T), s))
    P = {n: v[i] for i, n in enumerate(layout.names)}
    tied = layout.column("B2+sigma2") is not None
    S = P["B2"] + P["sigma2"] if tied else P["sigma2"]
    ref = layout.reference
    scale = ref["Fc"] * (ref["B2"] + ref["sigma2"] if tied else max(ref["sigma2"], 1e-300))
    c = (P["Fc"] * S - P["sigma1"] * (P["Fs"] - P["Fc"])) / scale
    return ca.Function("passive", [s], [c]), ("B2+sigma2" if tied else "sigma2")


def data_cost(records: Sequence[Record], states: Sequence[np.ndarray], offsets: Sequence[float]) -> float:
    """The misfit part of the NLP's cost (priors left out): sum_e sum_k (r/s_e)^2 / (2 N)."""
    N = float(sum(r.N for r in records))
    total = 0.0
    for r, X, o in zip(records, states, offsets):
        total += 0.5 * float(np.sum(((r.y - X[0] - o) / r.sigma) ** 2)) / N
    return total


def output_error_fit(experiments: Sequence[Experiment], layout: ParameterLayout, *,
                     offset: Sequence[bool] | bool = False, abs_eps: float | None = None,
                     passive: bool = False, x0_rest: bool | Sequence[bool] = False, states: list | None = None,
                     x0s: list | None = None,
                     max_iter: int = 300, tol: float = 1e-9, stat_tol: float | None = STAT_TOL, stream=None,
                     label: str = "fit", hessian: str = "exact",
                     priors: Mapping[str, tuple[float, float]] | None = None,
                     watch: Sequence[str] = (), stall: bool = False, bias: bool = False,
                     biases: Sequence[float] | None = None, warm: bool = False,
                     damping: float = 0.0) -> FitResult:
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
    x0_rest : bool or sequence of bool
        Hold the initial state at rest (zero) instead of estimating it (per experiment).
    states : list of arrays, optional
        Initial guess of the state trajectories (default: simulated at ``layout.reference``).
    x0s : list of arrays, optional
        Initial states of those simulations (default: at rest).
    tol, stat_tol : float
        IPOPT's tolerance; the statistical stop (see ``_OutputErrorNLP.solve``; None: off).
    max_iter : int
        IPOPT's iteration limit.
    stream : file, optional
        Where to print one progress line per iteration (None: silent).
    label : str
        The stage's name in the progress lines and ``stages``.
    hessian : {"exact", "gauss-newton"}
        Lagrangian Hessian given to IPOPT.
    priors : mapping, optional
        ``name -> (mean, std)`` [unit of the parameter]: a Gaussian prior (a datasheet value with
        its uncertainty) added to the cost as ``((p - mean)/std)^2 / (2 N)``.
    watch : sequence of str, optional
        Columns whose staying on a bound stops the solve (status ``Stopped_At_Bound``; for
        ``"Fc/Fs"`` its upper bound 1 only): a structure test whose answer is the smaller model.
    stall : bool
        Stop (status ``Stopped_Stalled``) when ten iterations lowered the misfit by less than the
        noise can tell and did not close the defects: a structure test in a flat valley.
    bias : bool
        Estimate a constant actuator bias [V] per experiment (one more, constant state of every
        record; free also with ``x0_rest``).
    biases : sequence of float, optional
        Its guesses (default 0).
    warm : bool
        The start is a converged answer of the same structure (e.g. on the decimated records):
        IPOPT starts with a small barrier parameter (:data:`WARM_MU_INIT`).
    damping : float
        Levenberg-Marquardt damping of IPOPT's steps on the free columns (:data:`PARAMETER_DAMPING`;
        0: none).
    """
    model_name = layout.model
    offs = [offset] * len(experiments) if isinstance(offset, bool) else list(offset)
    if model_name == "slave" and abs_eps is None:
        abs_eps = min(default_abs_eps(e) for e in experiments)
    abs_eps = float(abs_eps or 0.0)
    records = [make_record(model_name, e, layout.reference, o, abs_eps,
                       states=None if states is None else states[i],
                       x0=None if x0s is None else x0s[i],
                       bias=bias, bias0=0.0 if biases is None else biases[i])
               for i, (e, o) in enumerate(zip(experiments, offs))]
    extra, extra_bounds, tag = None, None, ""
    if passive:
        extra, tag = _passive_constraint(layout)
        extra_bounds = (np.zeros(1), np.full(1, np.inf))
    priors = {n: v for n, v in (priors or {}).items() if n in layout.free}
    nlp = _OutputErrorNLP(records, layout, extra, hessian, priors, damping)
    sol = nlp.solve(np.zeros(layout.nf), x0_rest=x0_rest, max_iter=max_iter, tol=tol, stat_tol=stat_tol,
                    stream=stream, label=label, extra_bounds=extra_bounds, watch=watch, stall=stall, warm=warm)
    params = layout.values(sol.s)
    res = FitResult(params, layout, sol.s, list(experiments), sol.states, sol.offsets, sol.cost,
                    sol.status, sol.success, sol.iterations, sol.seconds, abs_eps,
                    stages=[{"label": label, "status": sol.status, "iterations": sol.iterations,
                             "seconds": sol.seconds, "samples": int(sum(r.N for r in records)),
                             "cost": sol.cost, "ipopt_status": sol.ipopt_status, "hessian": hessian}],
                    biases=list(sol.biases))
    res.extra["noise"] = [r.sigma for r in records]
    res.extra["priors"] = dict(priors)
    res.extra["data_cost"] = data_cost(records, sol.states, sol.offsets)
    res.extra["max_defect"] = sol.max_defect
    res.extra["bias"] = [bool(bias)] * len(records)
    res.extra["x0_rest"] = nlp.rest_flags(x0_rest)  # what the score, Wald tests and intervals leave out
    if passive:
        res.extra["passive_quantity"] = tag
    return res


