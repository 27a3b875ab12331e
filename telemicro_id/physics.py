"""The slave's physical and passivity conditions that the deployment gate checks, eqs. (6), (10), (14).

One function, :func:`slave_conditions`, used by the gate (``telemicro_design.passivity``) and
by the identification on a fit's output, so that a fitted parameter file is judged by the very
conditions the gate will apply:

* ``lugre_parameters``, eq. (6): 0 < Fc <= Fs, sigma0 > 0, sigma1, sigma2 >= 0, v_st > 0, finite;
* ``lugre_passivity``, eq. (10): rho = sigma2 - sigma1 (Fs - Fc)/Fc >= 0 (depends on the split
  of B2 + sigma2, which no fit identifies);
* ``slave_passivity``, eqs. (10), (14): B2 + sigma2 >= sigma1 (Fs - Fc)/Fc (identifiable).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

__all__ = ["Condition", "slave_conditions"]


@dataclass(frozen=True)
class Condition:
    """One condition ``lhs relation rhs`` with its signed margin (positive: holds).

    Attributes
    ----------
    id : str
        ``"lugre_parameters"``, ``"lugre_passivity"`` or ``"slave_passivity"``.
    equation : str
        The paper's equation, e.g. ``"eq. (10)"``.
    lhs, rhs : float
        The two sides.
    relation : str
        ``"<="`` or ``">="``.
    margin : float
        ``lhs - rhs`` for ``>=``, ``rhs - lhs`` for ``<=``.
    passed : bool
    message : str
        What was checked, with the numbers.
    """

    id: str
    equation: str
    lhs: float
    relation: str
    rhs: float
    margin: float
    passed: bool
    message: str

    def to_dict(self) -> dict:
        num = lambda x: x if math.isfinite(x) else None  # noqa: E731
        return {"id": self.id, "equation": self.equation, "lhs": num(self.lhs), "relation": self.relation,
                "rhs": num(self.rhs), "margin": num(self.margin), "passed": self.passed, "message": self.message}


def _cond(cid, eq, lhs, rel, rhs, message, extra_ok=True) -> Condition:
    lhs, rhs = float(lhs), float(rhs)
    margin = lhs - rhs if rel == ">=" else rhs - lhs
    ok = bool(math.isfinite(margin) and margin >= 0.0 and extra_ok)
    return Condition(cid, eq, lhs, rel, rhs, margin, ok, message)


def slave_conditions(p: Mapping[str, float]) -> list[Condition]:
    """The conditions of eqs. (6), (10), (14) on the slave parameters ``p`` [SI units]."""
    s0, s1, s2, Fc, Fs, vst = (float(p[k]) for k in ("sigma0", "sigma1", "sigma2", "Fc", "Fs", "v_st"))
    bad = [f"{n} = {v:g} must be {r}" for n, v, r, ok in (
        ("sigma0", s0, "> 0", s0 > 0), ("sigma1", s1, ">= 0", s1 >= 0), ("sigma2", s2, ">= 0", s2 >= 0),
        ("Fc", Fc, "> 0", Fc > 0), ("v_st", vst, "> 0", vst > 0)) if not (ok and math.isfinite(v))]
    out = [_cond("lugre_parameters", "eq. (6)", Fc, "<=", Fs,
                 f"Fc = {Fc:g} N <= Fs = {Fs:g} N" + ("; " + "; ".join(bad) if bad else
                                                      "; sigma0 > 0, sigma1, sigma2 >= 0, v_st > 0"),
                 extra_ok=not bad)]
    need = s1 * (Fs - Fc) / Fc if Fc > 0 else math.inf
    out.append(_cond("lugre_passivity", "eq. (10)", s2, ">=", need,
                     f"sigma2 = {s2:g} >= sigma1 (Fs - Fc)/Fc = {need:.6g} N s/m (rho = {s2 - need:.6g})"))
    bsum = float(p["B2"]) + s2
    out.append(_cond("slave_passivity", "eqs. (10), (14)", bsum, ">=", need,
                     f"B2 + sigma2 = {bsum:.6g} >= sigma1 (Fs - Fc)/Fc = {need:.6g} N s/m"))
    return out
