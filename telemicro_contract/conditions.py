"""The slave's physical and passivity conditions, one function for the gate and the identification.

:func:`slave_conditions` evaluates, on any slave parameter mapping (a fit's output, a design's
identified or believed values):

====================  ===========  ================================================================
id                    equation     inequality (lhs relation rhs)
====================  ===========  ================================================================
``lugre_parameters``  (6)          Fc <= Fs, with sigma0 > 0, sigma1, sigma2 >= 0, Fc > 0, v_st > 0,
                                   all finite
``lugre_passivity``   (10)         sigma2 >= sigma1 (Fs - Fc)/Fc; its margin is rho
``slave_passivity``   (10), (14)   B2 + sigma2 >= sigma1 (Fs - Fc)/Fc
====================  ===========  ================================================================

``telemicro_design``'s deployment gate shows these very results (checks of the same ids), and a
fit can call the same function on its estimate.  :func:`compare` is the comparison behind every
check of the gate: both sides, the relation and a signed margin (positive = holds).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

__all__ = ["Condition", "compare", "lugre_rho", "slave_conditions", "SLAVE_CONDITION_IDS"]

SLAVE_CONDITION_IDS = ("lugre_parameters", "lugre_passivity", "slave_passivity")


@dataclass(frozen=True)
class Condition:
    """Outcome of one inequality of the paper.

    Attributes
    ----------
    id : str
        Name of the condition, e.g. ``"lugre_passivity"``.
    equation : str
        The paper's equation, e.g. ``"(10)"``.
    lhs, rhs : float
        The two sides of ``lhs relation rhs``, in the unit of the condition.
    relation : str
        ``"<"``, ``"<="``, ``">"`` or ``">="``.
    margin : float
        ``lhs - rhs`` for ``>``/``>=``, ``rhs - lhs`` for ``<``/``<=`` (positive: holds).
    passed : bool
        Whether it holds (a non-finite margin never does).
    message : str
        What was checked, with the numbers, and what it means.
    """

    id: str
    equation: str
    lhs: float
    relation: str
    rhs: float
    margin: float
    passed: bool
    message: str


def compare(cid: str, equation: str, lhs: float, relation: str, rhs: float, message: str,
            extra_ok: bool = True) -> Condition:
    """``lhs relation rhs`` as a :class:`Condition`.

    Parameters
    ----------
    cid, equation : str
        Id and the paper's equation.
    lhs, rhs : float
        The two sides.
    relation : {"<", "<=", ">", ">="}
        Strict relations need a positive margin, the others a nonnegative one.
    message : str
        The explanation, with the numbers.
    extra_ok : bool, optional
        Further side conditions (the condition fails when False).

    Returns
    -------
    Condition
    """
    lhs, rhs = float(lhs), float(rhs)
    margin = lhs - rhs if relation in (">", ">=") else rhs - lhs
    if not math.isfinite(margin):
        ok = False
    elif relation in (">", "<"):
        ok = margin > 0.0
    else:
        ok = margin >= 0.0
    return Condition(cid, equation, lhs, relation, rhs, margin, bool(ok and extra_ok), message)


def lugre_rho(sigma1: float, sigma2: float, Fc: float, Fs: float) -> float:
    """rho = sigma2 - sigma1 (Fs - Fc)/Fc, the margin of eq. (10).

    It is the input-strict passivity index of q' -> F_H of the LuGre model (6) (Barabanov-Ortega).

    Parameters
    ----------
    sigma1, sigma2 : float
        LuGre bristle damping and viscous term [N*s/m].
    Fc, Fs : float
        Coulomb and static levels [N].

    Returns
    -------
    float
        rho [N*s/m].
    """
    return sigma2 - sigma1 * (Fs - Fc) / Fc


def slave_conditions(p: Mapping[str, float]) -> tuple:
    """The conditions (6), (10) and (10)-(14) of a slave parameter set.

    Parameters
    ----------
    p : mapping
        At least ``B2, sigma0, sigma1, sigma2, Fc, Fs, v_st`` in SI units (a fit's output, a
        ``ParameterSet``, a design's identified or believed values).

    Returns
    -------
    tuple of Condition
        ``lugre_parameters`` (6), ``lugre_passivity`` (10) and ``slave_passivity`` (10), (14), in
        this order (:data:`SLAVE_CONDITION_IDS`).
    """
    s0, s1, s2, Fc, Fs, vst = (float(p[k]) for k in ("sigma0", "sigma1", "sigma2", "Fc", "Fs", "v_st"))
    bad = [f"{n} = {v:g} must be {r}" for n, v, r, ok in (
        ("sigma0", s0, "> 0", s0 > 0), ("sigma1", s1, ">= 0", s1 >= 0), ("sigma2", s2, ">= 0", s2 >= 0),
        ("Fc", Fc, "> 0", Fc > 0), ("v_st", vst, "> 0", vst > 0))
        if not (ok and math.isfinite(v))]
    msg = (f"LuGre parameters of (6): Fc = {Fc:g} N <= Fs = {Fs:g} N"
           + ("; " + "; ".join(bad) if bad else "; sigma0 > 0, sigma1, sigma2 >= 0, v_st > 0 hold"))
    params = compare("lugre_parameters", "(6)", Fc, "<=", Fs, msg, extra_ok=not bad)

    need = s1 * (Fs - Fc) / Fc
    rho = lugre_rho(s1, s2, Fc, Fs)
    side = (1.0 / Fs) * (1.0 + s2 / s1) if s1 > 0 else float("inf")
    lugre = compare(
        "lugre_passivity", "(10)", s2, ">=", need,
        f"(10) 1/Fc = {1 / Fc:.4g} <= (1/Fs)(1 + sigma2/sigma1) = {side:.4g}, i.e. sigma2 = {s2:g} >= "
        f"sigma1 (Fs - Fc)/Fc = {need:.6g} N s/m; rho = {rho:.6g} N s/m is the input-strict passivity "
        "index of q' -> F_H (needs also |sigma0 z(0)| <= Fs, true for z(0) = 0). It depends on the "
        "split of B2 + sigma2, which no fit can identify: with fitted parameters rely on "
        "slave_passivity.")
    bsum = float(p["B2"]) + s2
    slave = compare(
        "slave_passivity", "(10), (14)", bsum, ">=", need,
        f"B2 + sigma2 = {bsum:.6g} >= sigma1 (Fs - Fc)/Fc = {need:.6g} N s/m: B2 q'^2 + F_H q' of the "
        "proof of Theorem 2 is passive; B2 + sigma2 is identifiable, so this is the condition to rely "
        "on when the slave parameters come from a fit")
    return params, lugre, slave
