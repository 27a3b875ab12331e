"""The deployment gate's checks: one function per check id, in the table :data:`CHECKS`.

Every check states the paper's equation, both sides of its inequality and a signed margin
(positive = holds, in the units of the two sides).  The checks run twice, with the identified
parameters (the plant as fitted) and with the parameters the controller believes
(``[uncertainty]``, Table IV's hatted values); the design passes only if every check holds in both.

=============================  =========  ==============================================
id                             equation   inequality (lhs ? rhs)
=============================  =========  ==============================================
``lugre_parameters``           (6)        Fc <= Fs, with sigma0 > 0, sigma1, sigma2 >= 0,
                                          Fc > 0, v_st > 0, all finite
``lugre_passivity``            (10)       sigma2 >= sigma1 (Fs - Fc)/Fc; margin rho
``slave_passivity``            (10),(14)  B2 + sigma2 >= sigma1 (Fs - Fc)/Fc
``actuator_invertible``        (5)        K' + 2 K_quad v > 0 at both ends of the slave's voltage
                                          range (Design.slave_voltage_range), so the
                                          controller's v = phi^-1(u) exists (only for a slave
                                          with the asymmetric term K_quad)
``spring_monotone``            (5)        K2 + 2 K_pos q > 0 at both ends of the slave's stroke
                                          (Design.slave_stroke: [runtime] q2_min/max, where
                                          the loop latches its safe state), so the spring's
                                          storage K2 q^2/2 + K_pos q^3/3 is convex there (only
                                          for a slave with the quadratic spring K_pos)
``proposition_1``              Prop. 1    gamma < min(2 eps, 2 (Kv/M_E - eps)), i.e.
                                          Kv > (eps + gamma/2) M_E and eps > gamma/2
``lyapunov_positive_definite`` (23)       eps^2 M_E < Kp
``delta_v``                    (43)       delta_v <= sqrt(M_E/2 - eps^2 M_E^2/(2 Kp))
``decay_rate``                 (25)       gamma <= gamma_max(eps, Kv, Kp, M_E)
``flywheel_L1``                (35 i)     M_f x0^2/2 > M_f f_o^2/2 + |mu|/(1+mu) G_L_bar
``flywheel_L2``                (35 ii)    |x0| > f_o
``flywheel_E1``                (42)       M_f x0^2/2 > M_f f_o^2/2 + 2 F_E_hat_max/(gamma delta_v) V0^(1/2)
``flywheel_E2``                (48)       M_f x0^2/2 > M_f f_o^2/2 + 2 A_max/(gamma delta_v) V0^(1/2)
=============================  =========  ==============================================

The first five are the slave's own conditions, evaluated by
:func:`telemicro_contract.conditions.slave_conditions` (the same function a fit can call on its
estimate); for a slave with N bristle elements (docs/model_family.md) (6) names the tightest
element and (10) is the sum over the elements, with each element's need in the message.  gamma_max of (25) is the largest gamma with -dV/dt >= gamma V along (24) with
F~ = 0: the smallest generalised eigenvalue of the pencil (W, P), V = x' P x, -dV/dt = x' W x,
x = (q_E, q_E'), solved with :func:`scipy.linalg.eigh` (and cross-checked against the SDP
"maximise gamma s.t. W - gamma P >= 0" in cvxpy by :func:`decay_rate_max_sdp`).

A new check is one function ``(GateInputs) -> Condition`` and one row of :data:`CHECKS`; a function
that answers None does not apply to the design (``actuator_invertible`` for a slave without the
asymmetric term, ``spring_monotone`` for one without the quadratic spring).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.linalg

from telemicro_contract.conditions import Condition, compare, lugre_rho, slave_conditions, spring_monotone
from telemicro_contract.errors import SolverError

__all__ = [
    "Check",
    "GateInputs",
    "CHECKS",
    "CHECK_IDS",
    "lugre_rho",
    "lyapunov_matrices",
    "delta_v_max",
    "decay_rate_max",
    "decay_rate_max_sdp",
    "run_checks",
]


@dataclass(frozen=True)
class Check:
    """Outcome of one check.

    Attributes
    ----------
    id : str
        One of :data:`CHECK_IDS`.
    equation : str
        The paper's equation, e.g. ``"(10)"``.
    passed : bool
    lhs, rhs : float
        The two sides of ``lhs relation rhs``.
    relation : str
        ``"<"``, ``"<="``, ``">"`` or ``">="``.
    margin : float
        ``lhs - rhs`` for ``>``/``>=``, ``rhs - lhs`` for ``<``/``<=`` (positive: holds).
    message : str
        What was checked, with the numbers, and what it means.
    parameters : str
        ``"identified"`` or ``"believed"``.
    """

    id: str
    equation: str
    passed: bool
    lhs: float
    rhs: float
    relation: str
    margin: float
    message: str
    parameters: str = "identified"

    @classmethod
    def of(cls, condition: Condition, parameters: str) -> "Check":
        """The check of a :class:`~telemicro_contract.conditions.Condition`.

        Parameters
        ----------
        condition : Condition
            The evaluated inequality.
        parameters : {"identified", "believed"}
            Which parameter set it was evaluated with.

        Returns
        -------
        Check
        """
        c = condition
        return cls(c.id, c.equation, c.passed, c.lhs, c.rhs, c.relation, c.margin, c.message, parameters)

    def to_dict(self) -> dict:
        """JSON entry ``{"id", "equation", "parameters", "passed", "lhs", "relation", "rhs",
        "margin", "message"}`` (non-finite numbers become ``null``)."""
        return {"id": self.id, "equation": self.equation, "parameters": self.parameters,
                "passed": bool(self.passed), "lhs": _json_num(self.lhs),
                "relation": self.relation, "rhs": _json_num(self.rhs),
                "margin": _json_num(self.margin), "message": self.message}


def _json_num(x: float):
    x = float(x)
    return x if math.isfinite(x) else None


# ----------------------------------------------------------------------------------------------
# the quantities behind the checks

def lyapunov_matrices(epsilon: float, Kv: float, Kp: float, M_E: float):
    """P and W with V = x'Px (23) and -dV/dt = x'Wx (24, F~ = 0), x = (q_E, q_E').

    Parameters
    ----------
    epsilon : float
        Cross term of (23) [1/s].
    Kv : float
        Velocity gain [N*s/m].
    Kp : float
        Position gain [N/m].
    M_E : float
        Shape-system inertia [kg].

    Returns
    -------
    P, W : numpy.ndarray, 2 x 2
        P = [[Kp/2, eps M_E/2], [eps M_E/2, M_E/2]],
        W = [[eps Kp, eps Kv/2], [eps Kv/2, Kv - eps M_E]].
    """
    P = np.array([[Kp / 2.0, epsilon * M_E / 2.0], [epsilon * M_E / 2.0, M_E / 2.0]])
    W = np.array([[epsilon * Kp, epsilon * Kv / 2.0], [epsilon * Kv / 2.0, Kv - epsilon * M_E]])
    return P, W


def delta_v_max(epsilon: float, Kp: float, M_E: float) -> float:
    """Largest delta_v with V >= delta_v^2 q_E'^2 for all (q_E, q_E'), eq. (43).

    Minimising V (23) over q_E at fixed q_E' gives V_min = (M_E/2 - eps^2 M_E^2/(2 Kp)) q_E'^2,
    so delta_v,max = sqrt(M_E/2 - eps^2 M_E^2/(2 Kp)); NaN when V is not positive definite.

    Parameters
    ----------
    epsilon : float
        Cross term of (23) [1/s].
    Kp : float
        Position gain [N/m].
    M_E : float
        Shape-system inertia [kg].

    Returns
    -------
    float
        [sqrt(kg)].
    """
    s = M_E / 2.0 - epsilon ** 2 * M_E ** 2 / (2.0 * Kp)
    return math.sqrt(s) if s > 0 else float("nan")


def _scaled_pencil(epsilon, Kv, Kp, M_E):
    # congruence with T = diag(P11, P22)^(-1/2) keeps the generalised eigenvalues and brings the
    # entries (Kp ~ 5e6 against M_E ~ 1) to order one
    P, W = lyapunov_matrices(epsilon, Kv, Kp, M_E)
    T = np.diag(1.0 / np.sqrt(np.diag(P)))
    return T @ P @ T, T @ W @ T


def decay_rate_max(epsilon: float, Kv: float, Kp: float, M_E: float) -> float:
    """Largest decay rate gamma that (24) allows in (25): min generalised eigenvalue of (W, P).

    Solved with :func:`scipy.linalg.eigh` on the symmetric-definite pencil; NaN when P is not
    positive definite (then (23) is not a Lyapunov function and no rate exists).

    Parameters
    ----------
    epsilon : float
        Cross term of (23) [1/s].
    Kv : float
        Velocity gain [N*s/m].
    Kp : float
        Position gain [N/m].
    M_E : float
        Shape-system inertia [kg].

    Returns
    -------
    float
        gamma_max [1/s].
    """
    P, W = _scaled_pencil(epsilon, Kv, Kp, M_E)
    if np.linalg.eigvalsh(P).min() <= 0:
        return float("nan")
    return float(scipy.linalg.eigh(W, P, eigvals_only=True)[0])


def decay_rate_max_sdp(epsilon: float, Kv: float, Kp: float, M_E: float,
                       solver: str = "CLARABEL") -> float:
    """gamma_max of (25) as the SDP ``max gamma s.t. W - gamma P >= 0`` (cvxpy).

    The independent cross-check of :func:`decay_rate_max`.

    Parameters
    ----------
    epsilon : float
        Cross term of (23) [1/s].
    Kv : float
        Velocity gain [N*s/m].
    Kp : float
        Position gain [N/m].
    M_E : float
        Shape-system inertia [kg].
    solver : str, optional
        cvxpy solver name.

    Returns
    -------
    float
        gamma_max [1/s].
    """
    import cvxpy as cp

    P, W = _scaled_pencil(epsilon, Kv, Kp, M_E)
    g = cp.Variable()
    S = cp.Variable((2, 2), symmetric=True)
    prob = cp.Problem(cp.Maximize(g), [S == W - g * P, S >> 0])
    prob.solve(solver=solver)
    if prob.status not in ("optimal", "optimal_inaccurate"):
        raise SolverError(f"decay-rate SDP: solver {solver} returned status {prob.status}")
    return float(g.value)


# ----------------------------------------------------------------------------------------------
# the inputs of one run of the checks, and one function per check

@dataclass(frozen=True)
class GateInputs:
    """What the checks read, for one parameter set of a design.

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design.
    believed : bool
        Use the believed parameters (``[uncertainty]``) instead of the identified ones.
    """

    design: object
    believed: bool

    @cached_property
    def p(self) -> dict:
        """The model values (:meth:`Design.parameters`)."""
        return self.design.parameters(self.believed)

    @cached_property
    def M_E(self) -> float:
        """Shape-system inertia of the decomposition (15)-(19) [kg]."""
        return float(self.design.decomposition(self.believed).M_E)

    @cached_property
    def mu(self) -> float:
        """mu = M_L/M'_L - 1 of (29)."""
        d = self.design.decomposition(self.believed)
        return float(d.M_L / self.design.controller["M_L_des"] - 1.0)

    @cached_property
    def slave(self) -> dict:
        """The slave's conditions (6), (10), (14), ``actuator_invertible`` and ``spring_monotone`` (5) by id."""
        out = {c.id: c for c in slave_conditions(self.p, self.design.slave_voltage_range())}
        out["spring_monotone"] = spring_monotone(self.p, self.design.slave_stroke())
        return out

    @property
    def c(self) -> dict:
        """``[controller]``."""
        return self.design.controller


def _slave_condition(cid: str):
    def check(x: GateInputs) -> Condition:
        return x.slave[cid]
    check.__name__ = f"check_{cid}"
    check.__doc__ = f"``{cid}`` of :func:`telemicro_contract.conditions.slave_conditions`."
    return check


def check_lugre_passivity(x: GateInputs) -> Condition:
    """(10) as the slave's conditions state it, plus where fitted values came from."""
    c = x.slave["lugre_passivity"]
    slave = x.design.slave
    if x.believed or not slave.only_combined("sigma2"):
        return c
    combo = next(k for k in slave.combinations if "sigma2" in k.split("+"))
    origin = (f" The slave parameters come from {x.design.sources.get('slave', 'a fit')}, a fit that "
              f"identifies only {combo}: rely on slave_passivity.")
    return Condition(c.id, c.equation, c.lhs, c.relation, c.rhs, c.margin, c.passed, c.message + origin)


def check_actuator_invertible(x: GateInputs):
    """(5) with the asymmetric term: phi(v) = K' v + K_quad v^2 strictly increasing on the voltage range.

    Only for a slave with ``K_quad`` (docs/model_family.md); without it the force K' v is
    invertible by K' > 0, which the parameter file already guarantees, so the row does not apply
    (None).
    """
    return x.slave["actuator_invertible"] if "K_quad" in x.p else None


def check_spring_monotone(x: GateInputs):
    """(5) with the quadratic spring: s(q) = K2 q + K_pos q^2 strictly increasing on the stroke.

    Only for a slave with ``K_pos`` (docs/passivity.md, "The position-quadratic spring"); the
    paper's spring K2 q is monotone by K2 >= 0, which the parameter file already guarantees, so
    the row does not apply (None).
    """
    return x.slave["spring_monotone"] if "K_pos" in x.p else None


def check_proposition_1(x: GateInputs) -> Condition:
    """Proposition 1: gamma < min(2 eps, 2 (Kv/M_E - eps))."""
    eps, Kv, gamma, M_E = x.c["epsilon"], x.c["Kv"], x.c["gamma"], x.M_E
    g_prop = min(2.0 * eps, 2.0 * (Kv / M_E - eps))
    return compare(
        "proposition_1", "Prop. 1", gamma, "<", g_prop,
        f"Kv = {Kv:g} > (eps + gamma/2) M_E = {(eps + gamma / 2) * M_E:.6g} and eps = {eps:g} > "
        f"gamma/2 = {gamma / 2:g}, i.e. gamma = {gamma:g} < min(2 eps, 2 (Kv/M_E - eps)) = "
        f"{g_prop:.6g} 1/s (M_E = {M_E:.6g} kg)")


def check_lyapunov_positive_definite(x: GateInputs) -> Condition:
    """(23): V is positive definite iff eps^2 M_E < Kp."""
    eps, Kp, M_E = x.c["epsilon"], x.c["Kp"], x.M_E
    return compare(
        "lyapunov_positive_definite", "(23)", eps ** 2 * M_E, "<", Kp,
        f"V of (23) is positive definite iff eps^2 M_E = {eps ** 2 * M_E:.6g} < Kp = {Kp:g}")


def check_delta_v(x: GateInputs) -> Condition:
    """(43): delta_v <= sqrt(M_E/2 - eps^2 M_E^2/(2 Kp))."""
    dv = x.c["delta_v"]
    dmax = delta_v_max(x.c["epsilon"], x.c["Kp"], x.M_E)
    return compare(
        "delta_v", "(43)", dv, "<=", dmax,
        f"V >= delta_v^2 q_E'^2 of (43) needs delta_v = {dv:g} <= sqrt(M_E/2 - eps^2 M_E^2/(2 Kp)) "
        f"= {dmax:.6g}")


def check_decay_rate(x: GateInputs) -> Condition:
    """(25): gamma <= gamma_max of the pencil (W, P)."""
    gamma = x.c["gamma"]
    gmax = decay_rate_max(x.c["epsilon"], x.c["Kv"], x.c["Kp"], x.M_E)
    return compare(
        "decay_rate", "(25)", gamma, "<=", gmax,
        f"gamma = {gamma:g} <= gamma_max = {gmax:.6g} 1/s, the largest rate with -dV/dt >= gamma V "
        "along (24) (smallest generalised eigenvalue of (W, P), SciPy eigh)")


def check_flywheel_L1(x: GateInputs) -> Condition:
    """(35 i): M_f x0^2/2 > M_f f_o^2/2 + |mu|/(1+mu) G_L_bar."""
    L1, b, mu = x.design.flywheels["L1"], x.design.bounds, x.mu
    e0 = 0.5 * L1["M_f"] * L1["x0"] ** 2
    need = 0.5 * L1["M_f"] * L1["f_o"] ** 2 + abs(mu) / (1.0 + mu) * b["G_L_bar"]
    return compare(
        "flywheel_L1", "(35 i)", e0, ">", need,
        f"M_f x0^2/2 = {e0:.6g} J > M_f f_o^2/2 + |mu|/(1+mu) G_L_bar = {need:.6g} J "
        f"(mu = M_L/M'_L - 1 = {mu:.6g}, f_o = {L1['f_o']:g}, G_L_bar = {b['G_L_bar']:g})")


def check_flywheel_L2(x: GateInputs) -> Condition:
    """(35 ii): |x0| > f_o."""
    L2 = x.design.flywheels["L2"]
    return compare("flywheel_L2", "(35 ii)", abs(L2["x0"]), ">", L2["f_o"],
                   f"|x0| = {abs(L2['x0']):g} > f_o = {L2['f_o']:g}")


def _check_flywheel_E(name: str, equation: str, bound_key: str):
    def check(x: GateInputs) -> Condition:
        f, b = x.design.flywheels[name], x.design.bounds
        gamma, dv = x.c["gamma"], x.c["delta_v"]
        e0 = 0.5 * f["M_f"] * f["x0"] ** 2
        need = 0.5 * f["M_f"] * f["f_o"] ** 2 + 2.0 * b[bound_key] / (gamma * dv) * math.sqrt(b["V0"])
        dmax = delta_v_max(x.c["epsilon"], x.c["Kp"], x.M_E)
        note = "" if (not b["V0"] or dv <= dmax) else \
            f"; note: delta_v = {dv:g} violates (43), so this bound is not valid"
        return compare(
            f"flywheel_{name}", equation, e0, ">", need,
            f"M_f x0^2/2 = {e0:.6g} J > M_f f_o^2/2 + 2 {bound_key}/(gamma delta_v) V0^(1/2) = "
            f"{need:.6g} J (f_o = {f['f_o']:g}, V0 = {b['V0']:g}){note}")
    check.__name__ = f"check_flywheel_{name}"
    check.__doc__ = f"{equation}: M_f x0^2/2 > M_f f_o^2/2 + 2 {bound_key}/(gamma delta_v) V0^(1/2)."
    return check


#: The gate: ``(id, equation, function)`` per check, in report order.
CHECKS = (
    ("lugre_parameters", "(6)", _slave_condition("lugre_parameters")),
    ("lugre_passivity", "(10)", check_lugre_passivity),
    ("slave_passivity", "(10), (14)", _slave_condition("slave_passivity")),
    ("actuator_invertible", "(5)", check_actuator_invertible),
    ("spring_monotone", "(5)", check_spring_monotone),
    ("proposition_1", "Prop. 1", check_proposition_1),
    ("lyapunov_positive_definite", "(23)", check_lyapunov_positive_definite),
    ("delta_v", "(43)", check_delta_v),
    ("decay_rate", "(25)", check_decay_rate),
    ("flywheel_L1", "(35 i)", check_flywheel_L1),
    ("flywheel_L2", "(35 ii)", check_flywheel_L2),
    ("flywheel_E1", "(42)", _check_flywheel_E("E1", "(42)", "F_E_hat_max")),
    ("flywheel_E2", "(48)", _check_flywheel_E("E2", "(48)", "A_max")),
)
CHECK_IDS = tuple(row[0] for row in CHECKS)


def run_checks(design, believed: bool = False) -> list:
    """All checks of :data:`CHECKS` with the identified (default) or believed parameters.

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design.
    believed : bool, optional
        Use the believed parameters (``[uncertainty]``).

    Returns
    -------
    list of Check
    """
    label = "believed" if believed else "identified"
    x = GateInputs(design, believed)
    out = []
    for cid, equation, fn in CHECKS:
        c = fn(x)
        if c is None:  # the row does not apply (actuator_invertible without K_quad, spring_monotone without K_pos)
            continue
        if (c.id, c.equation) != (cid, equation):  # pragma: no cover - a wrong table row
            raise AssertionError(f"check function {fn.__name__} answered {c.id} {c.equation} for {cid}")
        out.append(Check.of(c, label))
    return out
