"""Symbolic CasADi models of the master (eqs. (2)-(4)) and of the LuGre slave (eqs. (5)-(6)).

The slave is a family (docs/model_family.md, :class:`SlaveStructure` of the contract): N parallel
bristle elements (generalized Maxwell-slip, element i a LuGre (6) with its own sigma0_i, sigma1_i,
Fc_i, Fs_i and the common v_st), an optional quadratic actuator term, an optional
position-quadratic spring and m creep (Maxwell) elements; :func:`slave_model` without a
structure is the paper's (5)-(6), the very same expression.

These expressions are the single source of truth for the dynamics: the identification fits
them, the controller and the closed-loop simulator of ``telemicro_design`` reuse them, and
``telemicro_runtime`` exports them to C.  Nothing else in the project writes the dynamics
again.

Each model is a :class:`Model` with named ``casadi.Function`` objects:

``rhs(x, u, p) -> xdot``
    continuous-time right-hand side;
``output(x, p) -> y``
    the measured output (master angle, slave position);
``step(Ts, n_sub)(x, u, p) -> x_next``
    one sample period of ``Ts`` with the input held (zero-order hold), integrated with the
    L-stable Rosenbrock method RODAS3 (order 3) on ``n_sub`` sub-steps.

The slave is stiff: the LuGre terms sigma1, sigma2 add ~2e4 N s/m of damping to a 2 kg mass,
which puts a pole near -1e4 rad/s, exactly 1/Ts.  An explicit method (RK4) is at its stability
limit there and diverges for a ten times more damped stage; RODAS3 is L-stable (the fast pole
is damped for any step) and linearly implicit (one 3x3 linear system per step, no Newton
iteration), so a step is a fixed, branch-free expression graph (354 SX instructions for the
slave) that differentiates exactly for IPOPT and generates plain C.  Measured against a
VODE-BDF reference at rtol 1e-11 (tests/test_models.py): relative position error 7e-6
(paper values), 8e-6 (ten times more damped), 4e-5 (ten times stiffer) on a 5 Hz, 10 V sine
with a 5 V step; error falls 8x per halving of the step (third order).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from telemicro_contract import conditions
from telemicro_contract.parameters import SlaveStructure

from .parameters import MASTER_SPEC, SLAVE_SPEC, ParameterSet

__all__ = [
    "Model",
    "master_model",
    "slave_model",
    "model_of",
    "biased_model",
    "master_rhs",
    "slave_rhs",
    "lugre_g",
    "lugre_z_dot",
    "lugre_force",
    "element_parameters",
    "actuator_force",
    "spring_force",
    "hysteresis_force",
    "creep_force",
    "smooth_abs",
    "rosenbrock_step",
]



def smooth_abs(x, eps: float = 0.0):
    """|x|, or the smooth sqrt(x^2 + eps^2) when ``eps > 0``.

    The smooth form over-estimates |x| by at most ``eps`` and keeps the LuGre invariance
    |sigma0*z| <= Fs (it is never smaller than |x|).

    Parameters
    ----------
    x : casadi.SX or float
        The argument.
    eps : float, optional
        Smoothing, in the unit of ``x`` (0: exact |x|).
    """
    if eps > 0.0:
        return ca.sqrt(x * x + eps * eps)
    return ca.fabs(x)


def lugre_g(qd, p: Mapping):
    """Stribeck curve g(q2dot) = Fc + (Fs - Fc) exp(-(q2dot/v_st)^2), eq. (6).

    Parameters
    ----------
    qd : casadi.SX or float
        Velocity q2' [m/s].
    p : mapping
        ``Fc``, ``Fs`` [N], ``v_st`` [m/s].
    """
    return p["Fc"] + (p["Fs"] - p["Fc"]) * ca.exp(-((qd / p["v_st"]) ** 2))


def lugre_z_dot(qd, z, p: Mapping, abs_eps: float = 0.0):
    """Bristle dynamics zdot = q2dot - sigma0*|q2dot|/g(q2dot)*z, eq. (6).

    Parameters
    ----------
    qd : casadi.SX or float
        Velocity q2' [m/s].
    z : casadi.SX or float
        Bristle state [m].
    p : mapping
        ``sigma0`` [N/m], ``Fc``, ``Fs`` [N], ``v_st`` [m/s].
    abs_eps : float, optional
        Smoothing of |q2'| [m/s] (0: exact).
    """
    return qd - p["sigma0"] * smooth_abs(qd, abs_eps) / lugre_g(qd, p) * z


def lugre_force(qd, z, p: Mapping, abs_eps: float = 0.0):
    """Hysteresis force F_H = sigma0*z + sigma1*zdot + sigma2*q2dot, eq. (6).

    Parameters
    ----------
    qd : casadi.SX or float
        Velocity q2' [m/s].
    z : casadi.SX or float
        Bristle state [m].
    p : mapping
        ``sigma0`` [N/m], ``sigma1``, ``sigma2`` [N*s/m], ``Fc``, ``Fs`` [N], ``v_st`` [m/s].
    abs_eps : float, optional
        Smoothing of |q2'| [m/s] (0: exact).
    """
    return p["sigma0"] * z + p["sigma1"] * lugre_z_dot(qd, z, p, abs_eps) + p["sigma2"] * qd


def master_rhs(x, u, p: Mapping):
    """Master DC motor, eqs. (3)-(4): theta' = omega, J*omega' + B*omega = K*v + F1*L_eff.

    With B = a*J and K = k*J this is omega' = -a*omega + k*v + F1*L_eff/J.  (The paper's
    eq. (3) prints ``-k*v``; with its positive k = 648.1 and K = k*J = 0.0227 > 0 the sign of
    the voltage term is +, as in the transfer function (2).)

    Parameters
    ----------
    x : [theta (rad), omega (rad/s)]
    u : [v (V), F1 (N), operator force at L_eff]
    p : mapping with ``a, k, J, L_eff``
    """
    omega = x[1]
    v, F1 = u[0], u[1]
    return ca.vertcat(omega, -p["a"] * omega + p["k"] * v + F1 * p["L_eff"] / p["J"])


def element_parameters(p: Mapping, structure: SlaveStructure) -> list:
    """Per bristle element, its mapping ``sigma0, sigma1, sigma2, Fc, Fs, v_st`` for eq. (6).

    Element 1 carries the viscous term sigma2, the others have none (one sigma2 q2' for the stage).

    Parameters
    ----------
    p : mapping
        The slave's named parameters (symbols or floats).
    structure : SlaveStructure
        The family member.
    """
    out = []
    for i, (s0, s1, fc, fs) in enumerate(structure.element_names):
        out.append({"sigma0": p[s0], "sigma1": p[s1], "sigma2": p["sigma2"] if i == 0 else 0.0,
                    "Fc": p[fc], "Fs": p[fs], "v_st": p["v_st"]})
    return out


def hysteresis_force(qd, zs, p: Mapping, structure: SlaveStructure, abs_eps: float = 0.0):
    """F_H = sum_i (sigma0_i z_i + sigma1_i z_i') + sigma2 q2': eq. (6) summed over the elements.

    Parameters
    ----------
    qd : casadi.SX or float
        Velocity q2' [m/s].
    zs : sequence
        The bristle states z_1 ... z_N [m].
    p : mapping
        The slave's named parameters.
    structure : SlaveStructure
        The family member.
    abs_eps : float, optional
        Smoothing of |q2'| [m/s] (0: exact).
    """
    els = element_parameters(p, structure)
    F = lugre_force(qd, zs[0], els[0], abs_eps)
    for z, e in zip(zs[1:], els[1:]):
        F = F + lugre_force(qd, z, e, abs_eps)
    return F


def actuator_force(v, p: Mapping, structure: SlaveStructure):
    """K' v, or K' v + K_quad v^2 with the asymmetric term, eq. (5).

    Parameters
    ----------
    v : casadi.SX or float
        Voltage [V].
    p : mapping
        ``K_prime`` (and ``K_quad``).
    structure : SlaveStructure
        The family member.
    """
    return conditions.actuator_force(_members(p, structure), v)


def spring_force(q, p: Mapping, structure: SlaveStructure):
    """K2 q, or K2 q + K_pos q^2 with the position-quadratic spring, eq. (5).

    The stiffness is K2 + 2 K_pos q (a stiffening stage for K_pos q > 0), the spring's storage
    U(q) = K2 q^2/2 + K_pos q^3/3; the gate's ``spring_monotone`` checks the stiffness stays
    positive on the design's stroke (docs/passivity.md).

    Parameters
    ----------
    q : casadi.SX or float
        Stage position q2 [m].
    p : mapping
        ``K2`` (and ``K_pos``).
    structure : SlaveStructure
        The family member.
    """
    return conditions.spring_force(_members(p, structure), q)


def _members(p: Mapping, structure: SlaveStructure) -> Mapping:
    """``p`` as the contract's force expressions read it: a member's term (K_quad, K_pos) present
    exactly when the structure has it (a values mapping may carry a term the member does not use)."""
    drop = [n for n, on in (("K_quad", structure.asymmetry == "quadratic"), ("K_pos", structure.spring == "quadratic"))
            if not on and n in p]
    return {k: v for k, v in p.items() if k not in drop} if drop else p


def creep_force(q, ws, p: Mapping, structure: SlaveStructure):
    """Force of the creep (Maxwell) elements on the stage, sum_j k_cr_j (q2 - w_j), and their w_j'.

    Element j is a spring k_cr_j in series with a damper k_cr_j tau_cr_j: w_j' = (q2 - w_j)/tau_cr_j.
    Under a constant force the stage first moves as against K2 + sum k_cr_j, then creeps towards the
    static K2 with the time constants tau_cr_j; the elements store k (q2 - w)^2/2 and dissipate, so
    they are passive (docs/model_family.md).

    Parameters
    ----------
    q : casadi.SX or float
        Stage position q2 [m].
    ws : sequence
        The creep elements' states w_j [m].
    p : mapping
        The slave's named parameters (``k_cr_j``, ``tau_cr_j``).
    structure : SlaveStructure
        The family member.

    Returns
    -------
    (force, list of w_j')
    """
    F, wd = 0.0, []
    for w, (k, tau) in zip(ws, structure.creep_names):
        F = F + p[k] * (q - w)
        wd.append((q - w) / p[tau])
    return F, wd


def slave_rhs(x, u, p: Mapping, abs_eps: float = 0.0, structure: SlaveStructure | None = None):
    """Slave piezo stage, eqs. (5)-(6): M2*q'' + B2*q' + K2*q + F_H = K'*v + F2.

    With a family member (docs/model_family.md): F_H summed over the N bristle elements, K' v with
    the asymmetric term, K2 q with the position-quadratic spring, and the creep elements' force on
    the left-hand side.

    Parameters
    ----------
    x : [q2 (m), q2dot (m/s), z (m)] (then z_2 ... z_N, w_cr_1 ... w_cr_m)
    u : [v (V), F2 (N), environment force]
    p : mapping with ``M2, B2, K2, K_prime, sigma0, sigma1, sigma2, Fc, Fs, v_st`` (and the
        structure's further names)
    abs_eps : float
        0 for the exact |q2dot|; > 0 for the smooth form used by gradient-based fits.
    structure : SlaveStructure, optional
        The family member (default the paper's).
    """
    if structure is None or structure.is_paper:
        q, qd, z = x[0], x[1], x[2]
        v, F2 = u[0], u[1]
        FH = lugre_force(qd, z, p, abs_eps)
        qdd = (p["K_prime"] * v + F2 - p["B2"] * qd - p["K2"] * q - FH) / p["M2"]
        return ca.vertcat(qd, qdd, lugre_z_dot(qd, z, p, abs_eps))
    n = structure.elements
    q, qd = x[0], x[1]
    zs = [x[2 + i] for i in range(n)]
    ws = [x[2 + n + j] for j in range(structure.creep)]
    v, F2 = u[0], u[1]
    FH = hysteresis_force(qd, zs, p, structure, abs_eps)
    Fcr, wd = creep_force(q, ws, p, structure)
    qdd = (actuator_force(v, p, structure) + F2 - p["B2"] * qd - spring_force(q, p, structure) - FH - Fcr) / p["M2"]
    zd = [lugre_z_dot(qd, z, e, abs_eps) for z, e in zip(zs, element_parameters(p, structure))]
    return ca.vertcat(qd, qdd, *zd, *wd)


@dataclass(frozen=True)
class RosenbrockMethod:
    """Coefficients of a Rosenbrock method in the transformed (KPP) form.

    Stage i solves (I/(h*gamma) - J) K_i = f(x + sum_j a_ij K_j) + sum_j (c_ij/h) K_j,
    and x+ = x + sum_i m_i K_i, with J = df/dx at x (autonomous: u held over the step).
    """

    name: str
    order: int
    gamma: float
    a: tuple  # strictly lower triangle, row by row
    c: tuple
    m: tuple


#: RODAS3 (Sandu et al., Atmos. Environ. 31, 1997): 4 stages, order 3, L-stable, stiffly accurate.
RODAS3 = RosenbrockMethod("rodas3", 3, 0.5, (0.0, 2.0, 0.0, 2.0, 0.0, 1.0),
                          (4.0, 1.0, -1.0, 1.0, -1.0, -8.0 / 3.0), (2.0, 0.0, 1.0, 1.0))
_G2 = 1.0 + 1.0 / np.sqrt(2.0)
#: ROS2 (Verwer et al., SIAM J. Sci. Comput. 20, 1999): 2 stages, order 2, L-stable.
ROS2 = RosenbrockMethod("ros2", 2, _G2, (1.0 / _G2,), (-2.0 / _G2,), (1.5 / _G2, 0.5 / _G2))
METHODS = {m.name: m for m in (RODAS3, ROS2)}

#: Steps per piece in :meth:`Model.simulate` (a mapaccum built once per model and sample time).
SIM_CHUNK = 2048


def accumulate_in_chunks(acc: ca.Function, x0, U: np.ndarray, *args) -> np.ndarray:
    """The states after each step of ``U`` (nu x M, one column a step): ``acc``, a mapaccum of
    :data:`SIM_CHUNK` steps ``(x, U_piece, *args) -> x_1 ... x_SIM_CHUNK``, run from ``x0`` in pieces, the
    last one padded with its last input (one length built once); nx x M.  ``args`` are passed to every
    piece as they are (a mapaccum that maps them per step takes them SIM_CHUNK columns wide)."""
    M = U.shape[1]
    out = np.empty((np.size(x0), M))
    x = np.asarray(x0, float).ravel()
    for k0 in range(0, M, SIM_CHUNK):
        n = min(SIM_CHUNK, M - k0)
        Uk = U[:, k0:k0 + n] if n == SIM_CHUNK else np.pad(U[:, k0:k0 + n], ((0, 0), (0, SIM_CHUNK - n)), mode="edge")
        out[:, k0:k0 + n] = np.asarray(acc(x, Uk, *args))[:, :n]
        x = out[:, k0 + n - 1]
    return out


def rosenbrock_step(rhs: ca.Function, h: float, n_sub: int = 1,
                    method: RosenbrockMethod = RODAS3) -> ca.Function:
    """``n_sub`` Rosenbrock sub-steps of total length ``h`` for x' = rhs(x, u, p), u held (ZOH).

    Parameters
    ----------
    rhs : casadi.Function
        ``(x, u, p) -> xdot`` built on SX.
    h : float
        Step length [s].
    n_sub : int
        Number of equal sub-steps.
    method : RosenbrockMethod
        :data:`RODAS3` (default) or :data:`ROS2`.

    Returns
    -------
    casadi.Function
        ``(x, u, p) -> x_next`` as one SX expression graph (no iteration, no branches).
    """
    x = ca.SX.sym("x", rhs.size1_in(0))
    u = ca.SX.sym("u", rhs.size1_in(1))
    p = ca.SX.sym("p", rhs.size1_in(2))
    hs = h / n_sub
    n = x.shape[0]
    fx = rhs(x, u, p)
    Winv = ca.inv(ca.SX.eye(n) / (hs * method.gamma) - ca.jacobian(fx, x))
    K = []
    idx = 0
    for i in range(len(method.m)):
        xi, corr = x, ca.SX.zeros(n)
        for j in range(i):
            xi = xi + method.a[idx + j] * K[j]
            corr = corr + (method.c[idx + j] / hs) * K[j]
        idx += i
        fi = fx if i == 0 else rhs(xi, u, p)
        K.append(ca.mtimes(Winv, fi + corr))
    xn1 = x
    for mi, Ki in zip(method.m, K):
        xn1 = xn1 + mi * Ki
    one = ca.Function(method.name, [x, u, p], [xn1])
    xn = x
    for _ in range(n_sub):
        xn = one(xn, u, p)
    return ca.Function("step", [x, u, p], [xn], ["x", "u", "p"], ["x_next"])


@dataclass(frozen=True)
class Model:
    """A continuous-time model with its named CasADi functions.

    Attributes
    ----------
    name : str
        ``"master"`` or ``"slave"``.
    states, inputs, outputs, parameters : tuple of str
        Names of the entries of x, u, y and p (p in the order of the parameter
        specification, i.e. of :meth:`ParameterSet.vector`).
    rhs : casadi.Function
        ``(x, u, p) -> xdot``.
    output : casadi.Function
        ``(x, p) -> y``.
    abs_eps : float
        Smoothing of |q2'| in the LuGre model [m/s] (0: exact).
    _cache : dict
        Built step and simulation functions (internal).
    """

    name: str
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    parameters: tuple[str, ...]
    rhs: ca.Function
    output: ca.Function
    abs_eps: float = 0.0
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def nx(self) -> int:
        return len(self.states)

    @property
    def nu(self) -> int:
        return len(self.inputs)

    def step(self, Ts: float = 1e-4, n_sub: int = 1, method: str = "rodas3") -> ca.Function:
        """Discrete-time step ``(x, u, p) -> x_next`` over ``Ts`` with u held (ZOH).

        Parameters
        ----------
        Ts : float, optional
            Sample time [s].
        n_sub : int, optional
            Sub-steps of the integrator per sample.
        method : str, optional
            Integrator: ``"rodas3"`` (default) or ``"ros2"``.
        """
        key = ("step", float(Ts), int(n_sub), method)
        if key not in self._cache:
            f = rosenbrock_step(self.rhs, Ts, n_sub, METHODS[method])
            x, u, p = (ca.SX.sym(n, f.size1_in(i)) for i, n in enumerate("xup"))
            self._cache[key] = ca.Function(
                f"{self.name}_step", [x, u, p], [f(x, u, p)], ["x", "u", "p"], ["x_next"]
            )
        return self._cache[key]

    def simulate(
        self,
        params: ParameterSet | Sequence[float],
        u: np.ndarray,
        x0: Sequence[float] | None = None,
        Ts: float = 1e-4,
        n_sub: int = 1,
        compiled: bool = False,
    ) -> np.ndarray:
        """Simulate with the input samples ``u`` (N x nu, or N for the voltage alone).

        Parameters
        ----------
        params : ParameterSet or sequence of float
            The model's parameters (SI units).
        u : numpy.ndarray
            Inputs per sample, N x nu (voltage [V], force [N]), or N voltages.
        x0 : sequence of float, optional
            Initial state (default at rest).
        Ts : float, optional
            Sample time [s].
        n_sub : int, optional
            Sub-steps per sample.
        compiled : bool, optional
            Run the pieces as compiled C (:func:`telemicro_id.kernels.compiled_chunk`, cached on
            disk; the same numbers as the virtual machine, 2.6x faster for a 4-element member):
            for the many simulations of a fit's start (``telemicro_id.family``).  Without a C
            compiler the virtual machine runs.

        Returns
        -------
        numpy.ndarray
            States, N x nx; row k is the state at sample k (row 0 is ``x0``).
        """
        u = np.asarray(u, dtype=float)
        if u.ndim == 1:
            u = np.column_stack([u] + [np.zeros_like(u)] * (self.nu - 1))
        N = u.shape[0]
        p = params.vector() if isinstance(params, ParameterSet) else list(params)
        x0 = np.zeros(self.nx) if x0 is None else np.asarray(x0, dtype=float)
        if N < 2:
            return x0.reshape(1, -1)
        X = np.empty((N, self.nx))
        X[0] = x0
        U = u[:-1].T
        whole = None
        if compiled:
            from .kernels import compiled_chunk

            whole = compiled_chunk(self, Ts, n_sub)
        if whole is not None:  # one compiled length
            X[1:] = accumulate_in_chunks(whole, x0, U, p).T
            return X
        for k0 in range(0, N - 1, SIM_CHUNK):  # fixed-length pieces: one build, reused
            n = min(SIM_CHUNK, N - 1 - k0)
            X[k0 + 1:k0 + 1 + n] = np.asarray(self._chunk(n, Ts, n_sub)(X[k0], U[:, k0:k0 + n], p)).T
        return X

    def _chunk(self, n: int, Ts: float, n_sub: int) -> ca.Function:
        """``n`` steps of :meth:`step` as one mapaccum (``(x, U, p) -> x_1 ... x_n``), cached.

        :meth:`simulate` runs a record in pieces of :data:`SIM_CHUNK` steps: building a mapaccum
        costs about 3.5 us per step (measured: 1.06 s for 300 000 steps, 4x the evaluation), a
        piece is built once per model and sample time."""
        key = ("chunk", int(n), float(Ts), int(n_sub))
        if key not in self._cache:
            self._cache[key] = self.step(Ts, n_sub).mapaccum("acc", int(n))
        return self._cache[key]

    def outputs_of(self, X: np.ndarray, params: ParameterSet | Sequence[float]) -> np.ndarray:
        """Measured output for each row of the state trajectory ``X`` (N x ny).

        Parameters
        ----------
        X : numpy.ndarray
            States, N x nx.
        params : ParameterSet or sequence of float
            The model's parameters.
        """
        p = params.vector() if isinstance(params, ParameterSet) else list(params)
        key = ("output", X.shape[0])
        if key not in self._cache:  # building the map cost 44 ms per call on 8 000 samples (profiled)
            self._cache[key] = self.output.map(X.shape[0])
        return np.asarray(self._cache[key](X.T, p)).T


def _named(spec: Mapping, p) -> dict:
    return {name: p[i] for i, name in enumerate(spec)}


@lru_cache(maxsize=None)
def master_model() -> Model:
    """The master DC motor model, eqs. (2)-(4); output: the angle theta [rad]."""
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 2)
    p = ca.SX.sym("p", len(MASTER_SPEC))
    P = _named(MASTER_SPEC, p)
    rhs = ca.Function("master_rhs", [x, u, p], [master_rhs(x, u, P)], ["x", "u", "p"], ["xdot"])
    out = ca.Function("master_output", [x, p], [x[0]], ["x", "p"], ["angle"])
    return Model("master", ("theta", "omega"), ("voltage", "F1"), ("angle",),
                 tuple(MASTER_SPEC), rhs, out)


def slave_model(abs_eps: float = 0.0, structure: SlaveStructure | None = None) -> Model:
    """The slave model, eqs. (5)-(6) (or a family member); output: the position q2 [m].

    Parameters
    ----------
    abs_eps : float
        0 (default) evaluates |q2dot| exactly; a positive value [m/s] uses the smooth
        sqrt(q2dot^2 + abs_eps^2), for gradient-based estimation.
    structure : SlaveStructure, optional
        The family member (default: the paper's single LuGre element, no extra term); a
        ``ParameterSet``'s is ``params.structure``.
    """
    return _slave_model(float(abs_eps), structure or SlaveStructure())


@lru_cache(maxsize=None)
def _slave_model(abs_eps: float, structure: SlaveStructure) -> Model:
    spec = structure.spec
    states = structure.states
    x = ca.SX.sym("x", len(states))
    u = ca.SX.sym("u", 2)
    p = ca.SX.sym("p", len(spec))
    P = _named(spec, p)
    rhs = ca.Function("slave_rhs", [x, u, p], [slave_rhs(x, u, P, abs_eps, structure)], ["x", "u", "p"],
                      ["xdot"])
    out = ca.Function("slave_output", [x, p], [x[0]], ["x", "p"], ["position"])
    return Model("slave", states, ("voltage", "F2"), ("position",), tuple(spec), rhs, out, abs_eps)


def model_of(params: ParameterSet, abs_eps: float = 0.0) -> Model:
    """The model a parameter set belongs to: the master, or the slave's family member.

    Parameters
    ----------
    params : ParameterSet
        Its ``model`` and (slave) ``structure`` decide.
    abs_eps : float, optional
        Smoothing of |q2'| for the slave.
    """
    if params.model == "master":
        return master_model()
    return slave_model(abs_eps, params.structure)


@lru_cache(maxsize=None)
def biased_model(name: str, abs_eps: float = 0.0, structure: SlaveStructure | None = None) -> Model:
    """The master or slave with a constant actuator bias b [V] as one more state (b' = 0).

    The actuator sees ``v + b``: the amplifier's or DAQ's voltage offset, or a constant force
    offset ``K'*b`` (slave) -- the two are the same thing in eqs. (3) and (5).  On a stage with a
    spring (K2 > 0) a bias only shifts the rest position by ``K'*b/K2`` (the LuGre force does not
    depend on the position), so beside an output offset it is seen only in the first transient; on
    a friction-driven stage (K2 = 0) or the master's free motor it drives a drift, and the
    identification estimates it per record as one more initial state.

    Parameters
    ----------
    name : {"master", "slave"}
    abs_eps : float
        Smoothing of |q2dot| (slave), as in :func:`slave_model`.
    structure : SlaveStructure, optional
        The slave's family member (default the paper's).
    """
    base = master_model() if name == "master" else slave_model(abs_eps, structure)
    nx = base.nx
    x = ca.SX.sym("x", nx + 1)
    u = ca.SX.sym("u", base.nu)
    p = ca.SX.sym("p", len(base.parameters))
    ub = ca.vertcat(u[0] + x[nx], u[1:])
    xdot = ca.vertcat(base.rhs(x[:nx], ub, p), 0)
    rhs = ca.Function(f"{name}_bias_rhs", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"])
    out = ca.Function(f"{name}_bias_output", [x, p], [base.output(x[:nx], p)], ["x", "p"], list(base.outputs))
    return Model(f"{name}_bias", base.states + ("bias",), base.inputs, base.outputs, base.parameters,
                 rhs, out, base.abs_eps)
