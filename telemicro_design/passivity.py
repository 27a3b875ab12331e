"""Deployment gate: the passivity and stability conditions of the paper, checked on a design.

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

gamma_max of (25) is the largest gamma with -dV/dt >= gamma V along (24) with F~ = 0: the
smallest generalised eigenvalue of the pencil (W, P), V = x' P x, -dV/dt = x' W x,
x = (q_E, q_E'), solved with :func:`scipy.linalg.eigh` (and cross-checked against the SDP
"maximise gamma s.t. W - gamma P >= 0" in cvxpy by :func:`decay_rate_max_sdp`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from .decomposition import shape_damping_as_printed
from .design import FLYWHEELS, Design

__all__ = [
    "Check",
    "Report",
    "CHECK_IDS",
    "FLYWHEEL_SAFETY",
    "lugre_rho",
    "lyapunov_matrices",
    "delta_v_max",
    "decay_rate_max",
    "decay_rate_max_sdp",
    "run_checks",
    "check_design",
    "suggest_design",
]

CHECK_IDS = ("lugre_parameters", "lugre_passivity", "slave_passivity", "proposition_1",
             "lyapunov_positive_definite", "delta_v", "decay_rate", "flywheel_L1", "flywheel_L2",
             "flywheel_E1", "flywheel_E2")

#: Safety factor on the initial flywheel kinetic energy used by the suggestions:
#: suggested M_f x0^2/2 = FLYWHEEL_SAFETY * (right-hand side of (35 i), (42), (48)),
#: and |x0| = sqrt(FLYWHEEL_SAFETY) * f_o for (35 ii).
FLYWHEEL_SAFETY = 1.2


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


def _compare(cid, equation, lhs, relation, rhs, message, label, extra_ok=True) -> Check:
    lhs, rhs = float(lhs), float(rhs)
    margin = lhs - rhs if relation in (">", ">=") else rhs - lhs
    if not math.isfinite(margin):
        ok = False
    elif relation in (">", "<"):
        ok = margin > 0.0
    else:
        ok = margin >= 0.0
    return Check(cid, equation, bool(ok and extra_ok), lhs, rhs, relation, margin, message, label)


# ----------------------------------------------------------------------------------------------
# the quantities behind the checks

def lugre_rho(sigma1: float, sigma2: float, Fc: float, Fs: float) -> float:
    """rho = sigma2 - sigma1 (Fs - Fc)/Fc: the margin of (10), the input-strict passivity index of
    q' -> F_H of the LuGre model (6) (Barabanov-Ortega)."""
    return sigma2 - sigma1 * (Fs - Fc) / Fc


def lyapunov_matrices(epsilon: float, Kv: float, Kp: float, M_E: float):
    """P and W with V = x'Px (23) and -dV/dt = x'Wx (24, F~ = 0), x = (q_E, q_E').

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
    """
    P, W = _scaled_pencil(epsilon, Kv, Kp, M_E)
    if np.linalg.eigvalsh(P).min() <= 0:
        return float("nan")
    return float(scipy.linalg.eigh(W, P, eigvals_only=True)[0])


def decay_rate_max_sdp(epsilon: float, Kv: float, Kp: float, M_E: float,
                       solver: str = "CLARABEL") -> float:
    """gamma_max of (25) as the SDP ``max gamma s.t. W - gamma P >= 0`` (cvxpy).

    The independent cross-check of :func:`decay_rate_max`.
    """
    import cvxpy as cp

    P, W = _scaled_pencil(epsilon, Kv, Kp, M_E)
    g = cp.Variable()
    S = cp.Variable((2, 2), symmetric=True)
    prob = cp.Problem(cp.Maximize(g), [S == W - g * P, S >> 0])
    prob.solve(solver=solver)
    if prob.status not in ("optimal", "optimal_inaccurate"):
        raise RuntimeError(f"decay-rate SDP: solver {solver} returned status {prob.status}")
    return float(g.value)


# ----------------------------------------------------------------------------------------------

def run_checks(design: Design, believed: bool = False) -> list[Check]:
    """All checks of :data:`CHECK_IDS` with the identified (default) or believed parameters."""
    label = "believed" if believed else "identified"
    p = design.parameters(believed)
    d = design.decomposition(believed)
    c = design.controller
    M_E = float(d.M_E)
    eps, Kv, Kp, gamma, dv = c["epsilon"], c["Kv"], c["Kp"], c["gamma"], c["delta_v"]
    s0, s1, s2, Fc, Fs, vst = (p[k] for k in ("sigma0", "sigma1", "sigma2", "Fc", "Fs", "v_st"))
    out = []

    # (6) ----------------------------------------------------------------------------------
    bad = [f"{n} = {v:g} must be {r}" for n, v, r, ok in (
        ("sigma0", s0, "> 0", s0 > 0), ("sigma1", s1, ">= 0", s1 >= 0), ("sigma2", s2, ">= 0", s2 >= 0),
        ("Fc", Fc, "> 0", Fc > 0), ("v_st", vst, "> 0", vst > 0))
        if not (ok and math.isfinite(v))]
    msg = (f"LuGre parameters of (6): Fc = {Fc:g} N <= Fs = {Fs:g} N"
           + ("; " + "; ".join(bad) if bad else "; sigma0 > 0, sigma1, sigma2 >= 0, v_st > 0 hold"))
    out.append(_compare("lugre_parameters", "(6)", Fc, "<=", Fs, msg, label, extra_ok=not bad))

    # (10) ---------------------------------------------------------------------------------
    need = s1 * (Fs - Fc) / Fc
    rho = lugre_rho(s1, s2, Fc, Fs)
    side = (1.0 / Fs) * (1.0 + s2 / s1) if s1 > 0 else float("inf")
    fitted = design.sources.get("slave", "inline") != "inline"
    origin = (f" The slave parameters come from {design.sources['slave']} (a fit?): rely on "
              "slave_passivity." if fitted and not believed else "")
    out.append(_compare(
        "lugre_passivity", "(10)", s2, ">=", need,
        f"(10) 1/Fc = {1 / Fc:.4g} <= (1/Fs)(1 + sigma2/sigma1) = {side:.4g}, i.e. sigma2 = {s2:g} >= "
        f"sigma1 (Fs - Fc)/Fc = {need:.6g} N s/m; rho = {rho:.6g} N s/m is the input-strict passivity "
        "index of q' -> F_H (needs also |sigma0 z(0)| <= Fs, true for z(0) = 0). It depends on the "
        "split of B2 + sigma2, which no fit can identify: with fitted parameters rely on "
        "slave_passivity." + origin, label))
    bsum = p["B2"] + s2
    out.append(_compare(
        "slave_passivity", "(10), (14)", bsum, ">=", need,
        f"B2 + sigma2 = {bsum:.6g} >= sigma1 (Fs - Fc)/Fc = {need:.6g} N s/m: B2 q'^2 + F_H q' of the "
        "proof of Theorem 2 is passive; B2 + sigma2 is identifiable, so this is the condition to rely "
        "on when the slave parameters come from a fit", label))

    # Proposition 1 ------------------------------------------------------------------------
    g_prop = min(2.0 * eps, 2.0 * (Kv / M_E - eps))
    out.append(_compare(
        "proposition_1", "Prop. 1", gamma, "<", g_prop,
        f"Kv = {Kv:g} > (eps + gamma/2) M_E = {(eps + gamma / 2) * M_E:.6g} and eps = {eps:g} > "
        f"gamma/2 = {gamma / 2:g}, i.e. gamma = {gamma:g} < min(2 eps, 2 (Kv/M_E - eps)) = "
        f"{g_prop:.6g} 1/s (M_E = {M_E:.6g} kg)", label))

    # (23), (43), (25) -------------------------------------------------------------------
    out.append(_compare(
        "lyapunov_positive_definite", "(23)", eps ** 2 * M_E, "<", Kp,
        f"V of (23) is positive definite iff eps^2 M_E = {eps ** 2 * M_E:.6g} < Kp = {Kp:g}", label))
    dmax = delta_v_max(eps, Kp, M_E)
    out.append(_compare(
        "delta_v", "(43)", dv, "<=", dmax,
        f"V >= delta_v^2 q_E'^2 of (43) needs delta_v = {dv:g} <= sqrt(M_E/2 - eps^2 M_E^2/(2 Kp)) "
        f"= {dmax:.6g}", label))
    gmax = decay_rate_max(eps, Kv, Kp, M_E)
    out.append(_compare(
        "decay_rate", "(25)", gamma, "<=", gmax,
        f"gamma = {gamma:g} <= gamma_max = {gmax:.6g} 1/s, the largest rate with -dV/dt >= gamma V "
        "along (24) (smallest generalised eigenvalue of (W, P), SciPy eigh)", label))

    # flywheels (35), (42), (48) ----------------------------------------------------------
    mu = float(d.M_L / c["M_L_des"] - 1.0)
    b = design.bounds
    fw = design.flywheels
    L1 = fw["L1"]
    e0 = 0.5 * L1["M_f"] * L1["x0"] ** 2
    need = 0.5 * L1["M_f"] * L1["f_o"] ** 2 + abs(mu) / (1.0 + mu) * b["G_L_bar"]
    out.append(_compare(
        "flywheel_L1", "(35 i)", e0, ">", need,
        f"M_f x0^2/2 = {e0:.6g} J > M_f f_o^2/2 + |mu|/(1+mu) G_L_bar = {need:.6g} J "
        f"(mu = M_L/M'_L - 1 = {mu:.6g}, f_o = {L1['f_o']:g}, G_L_bar = {b['G_L_bar']:g})", label))
    L2 = fw["L2"]
    out.append(_compare(
        "flywheel_L2", "(35 ii)", abs(L2["x0"]), ">", L2["f_o"],
        f"|x0| = {abs(L2['x0']):g} > f_o = {L2['f_o']:g}", label))
    sqV0 = math.sqrt(b["V0"])
    for name, eq, bound_key in (("E1", "(42)", "F_E_hat_max"), ("E2", "(48)", "A_max")):
        f = fw[name]
        e0 = 0.5 * f["M_f"] * f["x0"] ** 2
        need = 0.5 * f["M_f"] * f["f_o"] ** 2 + 2.0 * b[bound_key] / (gamma * dv) * sqV0
        note = "" if (not b["V0"] or dv <= dmax) else \
            f"; note: delta_v = {dv:g} violates (43), so this bound is not valid"
        out.append(_compare(
            f"flywheel_{name}", eq, e0, ">", need,
            f"M_f x0^2/2 = {e0:.6g} J > M_f f_o^2/2 + 2 {bound_key}/(gamma delta_v) V0^(1/2) = "
            f"{need:.6g} J (f_o = {f['f_o']:g}, V0 = {b['V0']:g}){note}", label))
    return out


@dataclass(frozen=True)
class Report:
    """The checks of a design with both parameter sets, and the suggestions for failing ones.

    Attributes
    ----------
    design : Design
    checks : list of Check
        Identified-parameter checks first, then the believed-parameter ones.
    suggestions : dict
        ``"DOTTED.KEY" -> {"current", "suggested", "check", "reason"}`` (empty when all pass);
        see :func:`suggest_design`.
    corrected : Design or None
        The design with the suggestions applied (None when nothing to change).
    derived : dict
        Scaling (8), decomposition (15)-(19) and mu per parameter set.
    """

    design: Design
    checks: list
    suggestions: dict = field(default_factory=dict)
    corrected: Design | None = None
    derived: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        """True when every check holds with both parameter sets."""
        return all(c.passed for c in self.checks)

    def failed(self) -> list:
        """The failing checks."""
        return [c for c in self.checks if not c.passed]

    def get(self, cid: str, parameters: str = "identified") -> Check:
        """The check ``cid`` of the given parameter set."""
        for c in self.checks:
            if c.id == cid and c.parameters == parameters:
                return c
        from .sampled_loop import CHECK_IDS as SAMPLED_IDS

        raise KeyError(f"no check {cid!r} with {parameters} parameters; ids are "
                       f"{list(CHECK_IDS) + list(SAMPLED_IDS)}")

    def to_dict(self) -> dict:
        """``{"passed", "design", "checks": [...], "suggestions": {...}, "derived": {...}}``."""
        return {"passed": self.passed,
                "design": str(self.design.path) if self.design.path else None,
                "checks": [c.to_dict() for c in self.checks],
                "suggestions": self.suggestions,
                "derived": self.derived}

    def format_table(self) -> str:
        """Readable table: check, equation, parameters, lhs, relation, rhs, margin, pass."""
        head = f"{'check':28} {'eq.':10} {'params':10} {'lhs':>12}    {'rhs':>12} {'margin':>12}  pass"
        lines = [f"design: {self.design.path or '<design>'}"]
        for label in ("identified", "believed"):
            d = self.derived.get(label)
            if d:
                lines.append(f"  {label:10}  M1 = {d['M1']:.5g}  B1 = {d['B1']:.5g}  M_L = {d['M_L']:.5g}  "
                             f"B_L = {d['B_L']:.5g}  M_E = {d['M_E']:.5g}  B_E = {d['B_E']:.5g}  "
                             f"B_LE = {d['B_LE']:.5g}  mu = {d['mu']:.5g}")
        for note in self.derived.get("notes", []):
            lines.append(f"  note: {note}")
        lines += [head, "-" * len(head)]
        for c in self.checks:
            lines.append(f"{c.id:28} {c.equation:10} {c.parameters:10} {c.lhs:12.5g} {c.relation:>2} "
                         f"{c.rhs:12.5g} {c.margin:12.5g}  {'yes' if c.passed else 'NO'}")
        lines.append("")
        for c in self.failed():
            lines.append(f"FAILED {c.id} ({c.parameters}): {c.message}")
        if self.suggestions:
            lines.append("")
            lines.append("suggestions (nearest passing values):")
            for key, s in self.suggestions.items():
                cur = "" if s.get("current") is None else f"{s['current']:g} -> "
                sug = "(no automatic fix)" if s.get("suggested") is None else f"{s['suggested']:g}"
                lines.append(f"  {key}: {cur}{sug}  [{s['check']}] {s['reason']}")
        lines.append("")
        n = len(self.failed())
        lines.append("PASSED: every check holds with identified and believed parameters" if not n
                     else f"FAILED: {n} of {len(self.checks)} checks do not hold")
        return "\n".join(lines)


def _derived(design: Design) -> dict:
    out = {"scaling": design.scaled(), "sources": dict(design.sources)}
    p = design.identified()
    printed = shape_damping_as_printed(p["M1"], p["B1"], p["M2"], p["B2"], design.k_f)
    derived_BE = float(design.decomposition().B_E)
    notes = []
    if abs(printed - derived_BE) > 1e-6 * abs(derived_BE):
        notes.append(f"B_E as printed in (19), B1 B2/(B1 + k_f B2) = {printed:.5g}, differs from the "
                     f"derived S^-T diag(B1/k_f, B2) S^-1 value {derived_BE:.5g} N s/m (used)")
    out["notes"] = notes
    for label, bel in (("identified", False), ("believed", True)):
        d = design.decomposition(bel)
        out[label] = {"M1": design.parameters(bel)["M1"], "B1": design.parameters(bel)["B1"],
                      "M_L": d.M_L, "B_L": d.B_L, "M_E": d.M_E, "B_E": d.B_E, "B_LE": d.B_LE,
                      "S": d.S, "mu": design.mu(bel)}
    return out


def _checks(design: Design) -> list:
    return run_checks(design, believed=False) + run_checks(design, believed=True)


def _round(x: float, up: bool, sig: int = 3) -> float:
    """x rounded to ``sig`` significant digits, up or down."""
    if x == 0 or not math.isfinite(x):
        return x
    e = math.floor(math.log10(abs(x))) - sig + 1
    q = 10.0 ** e
    return float(f"{(math.ceil(x / q) if up else math.floor(x / q)) * q:.12g}")


def _proposals(design: Design, checks: list) -> dict:
    """Changes that fix the failing checks (most restrictive over both parameter sets)."""
    c = design.controller
    by = {}
    for ch in checks:
        by.setdefault(ch.id, []).append(ch)
    failing = {ch.id for ch in checks if not ch.passed}
    prop = {}

    def put(key, value, cid, reason):
        cur = _lookup(design, key)
        prop[key] = {"current": cur, "suggested": value, "check": cid, "reason": reason}

    for cid in ("lugre_parameters", "lugre_passivity", "slave_passivity"):
        if cid in failing:
            prop[f"slave.{cid}"] = {
                "current": None, "suggested": None, "check": cid,
                "reason": "the plant's (or believed) LuGre parameters violate this; it cannot be fixed "
                          "by the controller: re-identify the slave or use another actuator "
                          "(see the message for the required values)"}
    if "lyapunov_positive_definite" in failing:
        M_E = max(ch.lhs / c["epsilon"] ** 2 for ch in by["lyapunov_positive_definite"])
        put("controller.epsilon", _round(0.5 * math.sqrt(c["Kp"] / M_E), up=False),
            "lyapunov_positive_definite", "half the largest eps with eps^2 M_E < Kp")
        return prop  # the other checks depend on eps: re-check first
    if failing & {"proposition_1", "decay_rate"}:
        gmax = min(min(ch.rhs for ch in by["proposition_1"]), min(ch.rhs for ch in by["decay_rate"]))
        if gmax > 0:
            g = _round(gmax, up=False)
            if g >= gmax:  # proposition 1 is strict
                g = _round(gmax * (1 - 1e-3), up=False)
            put("controller.gamma", g, "proposition_1/decay_rate",
                "largest gamma (3 significant digits) allowed by Proposition 1 and (25)")
        else:
            M_E = max(_M_E(design, bel) for bel in (False, True))
            put("controller.Kv", _round(1.2 * (c["epsilon"] + c["gamma"] / 2) * M_E, up=True),
                "proposition_1", "1.2 x (eps + gamma/2) M_E: gamma cannot be lowered far enough")
    if "delta_v" in failing:
        dmax = min(ch.rhs for ch in by["delta_v"])
        put("controller.delta_v", _round(dmax, up=False), "delta_v",
            "largest delta_v (3 significant digits) admissible in (43) with both parameter sets")
    for name in FLYWHEELS:
        cid = f"flywheel_{name}"
        if cid not in failing:
            continue
        f = design.flywheels[name]
        if name == "L2":
            x0 = math.sqrt(FLYWHEEL_SAFETY) * f["f_o"]
            reason = f"sqrt({FLYWHEEL_SAFETY}) x f_o"
        else:
            need = max(ch.rhs for ch in by[cid])
            x0 = math.sqrt(2.0 * FLYWHEEL_SAFETY * need / f["M_f"])
            reason = f"smallest x0 with M_f x0^2/2 = {FLYWHEEL_SAFETY} x the bound"
        put(f"flywheels.{name}.x0", math.copysign(_round(x0, up=True), f["x0"] or 1.0), cid,
            reason + f" (safety factor {FLYWHEEL_SAFETY} on the energy)")
    return prop


def _M_E(design, believed):
    return float(design.decomposition(believed).M_E)


def _lookup(design: Design, key: str):
    parts = key.split(".")
    if parts[0] == "controller":
        return design.controller[parts[1]]
    if parts[0] == "flywheels":
        return design.flywheels[parts[1]][parts[2]]
    return None


def _apply(design: Design, prop: dict) -> Design:
    ctrl, fws = {}, {}
    for key, s in prop.items():
        if s["suggested"] is None:
            continue
        parts = key.split(".")
        if parts[0] == "controller":
            ctrl[parts[1]] = s["suggested"]
        elif parts[0] == "flywheels":
            fws.setdefault(parts[1], {})[parts[2]] = s["suggested"]
    changes = {}
    if ctrl:
        changes["controller"] = ctrl
    if fws:
        changes["flywheels"] = fws
    return design.replace(**changes) if changes else design


def suggest_design(design: Design, max_rounds: int = 5) -> tuple[Design, dict, bool]:
    """Nearest passing design: repeat (check, change what fails) until every check holds.

    Changes, in order (later ones depend on earlier ones): eps (23) -> gamma (largest allowed by
    Proposition 1 and (25)) or Kv -> delta_v (largest admissible in (43)) -> flywheel initial
    speeds x0 (smallest with :data:`FLYWHEEL_SAFETY` on the energy bound).  The LuGre conditions
    concern the plant and get no automatic change.

    Returns
    -------
    corrected : Design
    suggestions : dict
        ``"controller.delta_v" -> {"current", "suggested", "check", "reason"}`` ...
    passed : bool
        Whether the corrected design passes every check.
    """
    suggestions: dict = {}
    current = design
    for _ in range(max_rounds):
        checks = _checks(current)
        if all(ch.passed for ch in checks):
            return current, suggestions, True
        prop = _proposals(current, checks)
        if not any(s["suggested"] is not None for s in prop.values()):
            for k, s in prop.items():
                suggestions.setdefault(k, s)
            return current, suggestions, False
        for k, s in prop.items():
            if k in suggestions:
                s = {**s, "current": suggestions[k]["current"]}
            suggestions[k] = s
        current = _apply(current, prop)
    return current, suggestions, all(ch.passed for ch in _checks(current))


def check_design(design: Design, suggest: bool = True, sampled: bool = True) -> Report:
    """Run every check with the identified and the believed parameters, then the sampled loop's.

    Parameters
    ----------
    design : Design
    suggest : bool
        Also compute the nearest passing design for failing checks (:func:`suggest_design`).
    sampled : bool
        Also check the loop the rig runs at Ts (:mod:`telemicro_design.sampled_loop`: spectral
        radius of the linearised sampled loop, actuator saturation in the simulated nominal
        scenario, ~1 s); the deployment gate always does.  False: the paper's conditions only
        (the 22 entries of this module), e.g. for sweeps.

    Returns
    -------
    Report
    """
    from .sampled_loop import sampled_checks

    checks = _checks(design) + (sampled_checks(design) if sampled else [])
    suggestions, corrected = {}, None
    if suggest and not all(c.passed for c in checks):
        corrected, suggestions, ok = suggest_design(design)
        if not ok:
            suggestions["_note"] = {"current": None, "suggested": None, "check": "-",
                                    "reason": "the corrected design still fails some check"}
    return Report(design, checks, suggestions, corrected, _derived(design))
