"""Suggestions for a failing design: the nearest passing values, found by check-and-change rounds.

Changes, in order (later ones depend on earlier ones): eps (23) -> gamma (largest allowed by
Proposition 1 and (25)) or Kv -> delta_v (largest admissible in (43)) -> flywheel initial speeds
x0 (smallest with :data:`FLYWHEEL_SAFETY` on the energy bound).  The LuGre conditions concern the
plant and get no automatic change; a failing ``actuator_invertible`` (5) narrows the slave voltage
range to 0.9 x the voltage where K' v + K_quad v^2 turns over (saturation on); a failing
``spring_monotone`` (5) narrows the stroke [runtime] q2_min/max to 0.9 x the position where the
stiffness K2 + 2 K_pos q reaches zero (the loop latches its safe state outside it).
"""
from __future__ import annotations

import math

from ..design import FLYWHEELS, Design
from .checks import run_checks

__all__ = ["FLYWHEEL_SAFETY", "all_checks", "suggest_design"]

#: Safety factor on the initial flywheel kinetic energy used by the suggestions:
#: suggested M_f x0^2/2 = FLYWHEEL_SAFETY * (right-hand side of (35 i), (42), (48)),
#: and |x0| = sqrt(FLYWHEEL_SAFETY) * f_o for (35 ii).
FLYWHEEL_SAFETY = 1.2


def all_checks(design: Design) -> list:
    """Every check with the identified, then with the believed parameters.

    Parameters
    ----------
    design : Design

    Returns
    -------
    list of Check
    """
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
    if "actuator_invertible" in failing:
        _narrow_voltage_range(design, put)
    if "spring_monotone" in failing:
        _narrow_stroke(design, put)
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


def _narrow_voltage_range(design: Design, put) -> None:
    """(5): the slave voltage range cut at 0.9 x the nearest voltage where K' v + K_quad v^2 turns over."""
    turning = [-p["K_prime"] / (2.0 * p["K_quad"]) for p in (design.parameters(b) for b in (False, True))
               if p.get("K_quad")]
    lo, hi = design.slave_voltage_range()
    inside = [v for v in turning if lo <= v <= hi]
    if not inside:
        return
    if not design.options["saturation"]:
        put("options.saturation", True, "actuator_invertible",
            "the controller keeps its voltage inside [options] slave_voltage_min/max only with saturation on")
        return
    below = [v for v in inside if v < 0]
    above = [v for v in inside if v >= 0]
    if below:
        put("options.slave_voltage_min", _round(0.9 * max(below), up=True), "actuator_invertible",
            "0.9 x the voltage where K' v + K_quad v^2 turns over (3 significant digits, towards 0)")
    if above:
        put("options.slave_voltage_max", _round(0.9 * min(above), up=False), "actuator_invertible",
            "0.9 x the voltage where K' v + K_quad v^2 turns over (3 significant digits, towards 0)")


def _narrow_stroke(design: Design, put) -> None:
    """(5): the stroke [runtime] q2_min/max cut at 0.9 x the nearest position where K2 + 2 K_pos q = 0."""
    soft = [-p["K2"] / (2.0 * p["K_pos"]) for p in (design.parameters(b) for b in (False, True)) if p.get("K_pos")]
    lo, hi = design.slave_stroke()
    below = [q for q in soft if lo <= q < 0]
    above = [q for q in soft if 0 <= q <= hi]
    why = "0.9 x the position where the stiffness K2 + 2 K_pos q reaches 0 (3 significant digits, towards 0)"
    if below:
        put("runtime.q2_min", _round(0.9 * max(below), up=True), "spring_monotone", why)
    if above:
        put("runtime.q2_max", _round(0.9 * min(above), up=False), "spring_monotone", why)


def _M_E(design, believed):
    return float(design.decomposition(believed).M_E)


def _lookup(design: Design, key: str):
    parts = key.split(".")
    if parts[0] == "controller":
        return design.controller[parts[1]]
    if parts[0] == "flywheels":
        return design.flywheels[parts[1]][parts[2]]
    if parts[0] == "options":
        return design.options[parts[1]]
    if parts[0] == "runtime":
        return design.runtime[parts[1]]
    return None


def _apply(design: Design, prop: dict) -> Design:
    ctrl, fws, opts, rt = {}, {}, {}, {}
    for key, s in prop.items():
        if s["suggested"] is None:
            continue
        parts = key.split(".")
        if parts[0] == "controller":
            ctrl[parts[1]] = s["suggested"]
        elif parts[0] == "flywheels":
            fws.setdefault(parts[1], {})[parts[2]] = s["suggested"]
        elif parts[0] == "options":
            opts[parts[1]] = s["suggested"]
        elif parts[0] == "runtime":
            rt[parts[1]] = s["suggested"]
    changes = {}
    if ctrl:
        changes["controller"] = ctrl
    if fws:
        changes["flywheels"] = fws
    if opts:
        changes["options"] = opts
    if rt:
        changes["runtime"] = rt
    return design.replace(**changes) if changes else design


def suggest_design(design: Design, max_rounds: int = 5) -> tuple[Design, dict, bool]:
    """Nearest passing design: repeat (check, change what fails) until every check holds.

    Changes, in order (later ones depend on earlier ones): eps (23) -> gamma (largest allowed by
    Proposition 1 and (25)) or Kv -> delta_v (largest admissible in (43)) -> flywheel initial
    speeds x0 (smallest with :data:`FLYWHEEL_SAFETY` on the energy bound).  The LuGre conditions
    concern the plant and get no automatic change.

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design.
    max_rounds : int, optional
        Check-and-change rounds at most.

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
        checks = all_checks(current)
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
    return current, suggestions, all(ch.passed for ch in all_checks(current))
