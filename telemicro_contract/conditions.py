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

and, for a family member, ``actuator_invertible`` (K' + 2 K_quad v > 0 on the voltage range) and
``spring_monotone`` (K2 + 2 K_pos q > 0 on the stroke).

``telemicro_design``'s deployment gate shows these very results (checks of the same ids), and a
fit can call the same function on its estimate.  :func:`compare` is the comparison behind every
check of the gate: both sides, the relation and a signed margin (positive = holds).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

__all__ = ["Condition", "compare", "lugre_rho", "element_need", "slave_conditions", "actuator_force",
           "actuator_invertible", "spring_force", "spring_monotone", "SLAVE_CONDITION_IDS"]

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


def _elements(p: Mapping[str, float]) -> list:
    """Per bristle element, ``(sigma0, sigma1, Fc, Fs)`` as floats (element 1 the paper's names)."""
    from .parameters import structure_of
    return [tuple(float(p[n]) for n in names) for names in structure_of(p).element_names]


def element_need(sigma1: float, Fc: float, Fs: float) -> float:
    """sigma1 (Fs - Fc)/Fc: the viscous damping one bristle element needs for (10).

    Parameters
    ----------
    sigma1 : float
        The element's bristle damping [N*s/m].
    Fc, Fs : float
        Its Coulomb and static levels [N].
    """
    return sigma1 * (Fs - Fc) / Fc


def slave_conditions(p: Mapping[str, float], voltage_range: tuple | None = None) -> tuple:
    """The conditions (6), (10) and (10)-(14) of a slave parameter set, for any family member.

    With N bristle elements (generalized Maxwell-slip, docs/model_family.md) each element i is a
    LuGre model (6) without viscous term: (6) must hold per element (Fc_i <= Fs_i ...), and its map
    q' -> F_i is input-strictly passive with index -sigma1_i (Fs_i - Fc_i)/Fc_i (Barabanov-Ortega).
    The elements share q', so F_H = sum F_i + sigma2 q' has index sigma2 - sum_i sigma1_i (Fs_i -
    Fc_i)/Fc_i: (10) is that sum (it holds iff sigma2 can be split over the elements so that (10)
    holds for each), and slave_passivity adds B2.  N = 1 is the paper's (10) exactly.  Creep
    (Maxwell) elements are passive springs and dampers and enter no condition; the asymmetric
    actuator term acts on the input side and enters :data:`actuator_invertible` instead.

    Parameters
    ----------
    p : mapping
        At least ``B2, sigma0, sigma1, sigma2, Fc, Fs, v_st`` (and every element's) in SI units (a
        fit's output, a ``ParameterSet``, a design's identified or believed values).
    voltage_range : (float, float), optional
        The slave's voltage range [V]: with it, a fourth condition ``actuator_invertible``.

    Returns
    -------
    tuple of Condition
        ``lugre_parameters`` (6), ``lugre_passivity`` (10) and ``slave_passivity`` (10), (14), in
        this order (:data:`SLAVE_CONDITION_IDS`), then ``actuator_invertible`` when asked for.
    """
    els = _elements(p)
    s2, vst = float(p["sigma2"]), float(p["v_st"])
    one = len(els) == 1
    bad = []
    for i, (s0, s1, Fc, _Fs) in enumerate(els, start=1):
        tag = "" if i == 1 else f"_{i}"
        bad += [f"{n}{tag} = {v:g} must be {r}" for n, v, r, ok in (
            ("sigma0", s0, "> 0", s0 > 0), ("sigma1", s1, ">= 0", s1 >= 0)) if not (ok and math.isfinite(v))]
        if i == 1:
            bad += [f"sigma2 = {s2:g} must be >= 0"] if not (s2 >= 0 and math.isfinite(s2)) else []
        bad += [f"Fc{tag} = {Fc:g} must be > 0"] if not (Fc > 0 and math.isfinite(Fc)) else []
        if i == 1:
            bad += [f"v_st = {vst:g} must be > 0"] if not (vst > 0 and math.isfinite(vst)) else []
    worst = min(range(len(els)), key=lambda i: els[i][3] - els[i][2] if math.isfinite(els[i][3] - els[i][2])
                else -math.inf)
    Fc, Fs = els[worst][2], els[worst][3]
    tail = ("; " + "; ".join(bad) if bad else "; sigma0 > 0, sigma1, sigma2 >= 0, v_st > 0 hold")
    if one:
        msg = f"LuGre parameters of (6): Fc = {Fc:g} N <= Fs = {Fs:g} N" + tail
    else:
        levels = ", ".join(f"Fc_{i} = {e[2]:g} <= Fs_{i} = {e[3]:g}" for i, e in enumerate(els, start=1))
        msg = (f"LuGre parameters of (6) for each of the {len(els)} elements ({levels} N; element 1 is "
               f"sigma0, sigma1, Fc, Fs); the tightest is element {worst + 1}" + tail.replace("sigma0 > 0, sigma1",
                                                                                         "every sigma0 > 0, sigma1"))
    params = compare("lugre_parameters", "(6)", Fc, "<=", Fs, msg, extra_ok=not bad)

    needs = [element_need(s1, Fc_i, Fs_i) for (_s0, s1, Fc_i, Fs_i) in els]
    need = sum(needs)
    if one:
        s1, Fc, Fs = els[0][1], els[0][2], els[0][3]
        rho = lugre_rho(s1, s2, Fc, Fs)
        side = (1.0 / Fs) * (1.0 + s2 / s1) if s1 > 0 else float("inf")
        head = (f"(10) 1/Fc = {1 / Fc:.4g} <= (1/Fs)(1 + sigma2/sigma1) = {side:.4g}, i.e. sigma2 = {s2:g} >= "
                f"sigma1 (Fs - Fc)/Fc = {need:.6g} N s/m; ")
        what = "sigma1 (Fs - Fc)/Fc"
    else:
        rho = s2 - need
        head = (f"(10) over {len(els)} elements: sigma2 = {s2:g} >= sum_i sigma1_i (Fs_i - Fc_i)/Fc_i = "
                f"{need:.6g} N s/m (per element " + ", ".join(f"{n:.4g}" for n in needs) + "); ")
        what = "sum_i sigma1_i (Fs_i - Fc_i)/Fc_i"
    lugre = compare(
        "lugre_passivity", "(10)", s2, ">=", need,
        head + f"rho = {rho:.6g} N s/m is the input-strict passivity "
        "index of q' -> F_H (needs also |sigma0 z(0)| <= Fs, true for z(0) = 0). It depends on the "
        "split of B2 + sigma2, which no fit can identify: with fitted parameters rely on "
        "slave_passivity.")
    bsum = float(p["B2"]) + s2
    slave = compare(
        "slave_passivity", "(10), (14)", bsum, ">=", need,
        f"B2 + sigma2 = {bsum:.6g} >= {what} = {need:.6g} N s/m: B2 q'^2 + F_H q' of the "
        "proof of Theorem 2 is passive; B2 + sigma2 is identifiable, so this is the condition to rely "
        "on when the slave parameters come from a fit")
    if voltage_range is None:
        return params, lugre, slave
    return params, lugre, slave, actuator_invertible(p, voltage_range)


def actuator_force(p: Mapping[str, float], v):
    """The actuator force K' v (+ K_quad v^2 with the asymmetric term) [N] of eq. (5).

    Parameters
    ----------
    p : mapping
        ``K_prime`` [N/V] (and ``K_quad`` [N/V^2] when present).
    v : float, array or casadi.SX
        Voltage [V].

    The one expression of the actuator force: ``telemicro_id.models`` builds the symbolic model from
    it (with ``p`` a mapping of CasADi symbols), the design's energy audit evaluates it on numbers.
    """
    if "K_quad" in p:
        return p["K_prime"] * v + p["K_quad"] * v * v
    return p["K_prime"] * v


def actuator_invertible(p: Mapping[str, float], voltage_range: tuple) -> Condition:
    """The actuator force is strictly increasing on the voltage range, so the controller inverts it.

    d(K' v + K_quad v^2)/dv = K' + 2 K_quad v > 0 at both ends of [v_min, v_max] (it is affine in
    v).  Then the controller's voltage v = phi^-1(u) gives the plant exactly the force u it asked
    for, and the passivity argument of Theorem 2 (which is about the force-velocity port) is that
    of the paper.  Without the term it is K' > 0.

    Parameters
    ----------
    p : mapping
        ``K_prime`` (and ``K_quad``).
    voltage_range : (float, float)
        [V].
    """
    v_lo, v_hi = (float(v) for v in voltage_range)
    Kp, Kq = float(p["K_prime"]), float(p.get("K_quad", 0.0))
    slopes = (Kp + 2.0 * Kq * v_lo, Kp + 2.0 * Kq * v_hi)
    low = min(slopes)
    if "K_quad" not in p:
        msg = f"actuator force K' v with K' = {Kp:g} N/V > 0: invertible on any voltage range"
    else:
        bad = v_lo if slopes[0] <= slopes[1] else v_hi
        ok = low > 0
        msg = (f"actuator force K' v + K_quad v^2 (K' = {Kp:g} N/V, K_quad = {Kq:g} N/V^2) "
               + ("is" if ok else "is NOT") + f" strictly increasing on [{v_lo:g}, {v_hi:g}] V: smallest slope "
               f"K' + 2 K_quad v = {low:.6g} N/V at v = {bad:g} V must be > 0, or the controller cannot "
               "invert it (it turns over at " + (f"v = {-Kp / (2 * Kq):.6g} V" if Kq else "no voltage")
               + ("" if ok else ", inside the range: narrow [options] slave_voltage_min/max to the increasing "
                  "branch or refit K_quad") + ")")
    return compare("actuator_invertible", "(5)", low, ">", 0.0, msg)


def spring_force(p: Mapping[str, float], q):
    """The spring force K2 q (+ K_pos q^2 with the position-quadratic spring) [N] of eq. (5).

    Parameters
    ----------
    p : mapping
        ``K2`` [N/m] (and ``K_pos`` [N/m^2] when present).
    q : float, array or casadi.SX
        Stage position [m].

    The one expression of the spring force: ``telemicro_id.models`` builds the symbolic model from it.
    """
    if "K_pos" in p:
        return p["K2"] * q + p["K_pos"] * q * q
    return p["K2"] * q


def spring_monotone(p: Mapping[str, float], stroke: tuple) -> Condition:
    """The spring force is strictly increasing on the stroke, so its storage is convex there.

    s(q) = K2 q + K_pos q^2 has the stiffness s'(q) = K2 + 2 K_pos q, affine in q: it is > 0 on
    [q_min, q_max] iff it is > 0 at both ends.  Then U(q) = K2 q^2/2 + K_pos q^3/3 (U' = s) is
    strictly convex on the stroke, and U(q) = q^2 (K2 + 2 K_pos q/3)/2 >= 0 there (K2 + 2 K_pos q/3
    lies between K2 and K2 + 2 K_pos q, both > 0 when 0 is in the stroke): U is the spring's storage
    in Theorem 2's argument, which holds as the paper's on the stroke (docs/passivity.md, "The
    position-quadratic spring").  Without the term
    it is K2 >= 0 (the paper's spring: any stroke).

    Parameters
    ----------
    p : mapping
        ``K2`` (and ``K_pos``).
    stroke : (float, float)
        The positions the stage may take [m], q_min < q_max.
    """
    q_lo, q_hi = (float(q) for q in stroke)
    K2, Kp = float(p["K2"]), float(p.get("K_pos", 0.0))
    slopes = (K2 + 2.0 * Kp * q_lo, K2 + 2.0 * Kp * q_hi)
    low = min(slopes)
    if "K_pos" not in p:
        return compare("spring_monotone", "(5)", K2, ">=", 0.0,
                       f"spring force K2 q with K2 = {K2:g} N/m >= 0: monotone on any stroke")
    bad = q_lo if slopes[0] <= slopes[1] else q_hi
    ok = low > 0
    soft = -K2 / (2.0 * Kp) if Kp else None
    msg = (f"spring force K2 q + K_pos q^2 (K2 = {K2:g} N/m, K_pos = {Kp:g} N/m^2) "
           + ("is" if ok else "is NOT") + f" strictly increasing on the stroke [{q_lo:g}, {q_hi:g}] m: smallest "
           f"stiffness K2 + 2 K_pos q = {low:.6g} N/m at q = {bad:g} m must be > 0, or the storage "
           "U = K2 q^2/2 + K_pos q^3/3 is not convex there and Theorem 2's argument fails (the stiffness "
           "reaches 0 at " + (f"q = {soft:.6g} m" if soft is not None else "no position")
           + ("" if ok else ", inside the stroke: narrow [runtime] q2_min/q2_max to where the stiffness is positive "
              "or refit K_pos") + ")")
    return compare("spring_monotone", "(5)", low, ">", 0.0, msg)
