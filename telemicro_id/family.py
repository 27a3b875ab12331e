"""Members of the slave model family next to a fitted one (docs/model_family.md).

The family (:class:`telemicro_contract.parameters.SlaveStructure`): N parallel LuGre bristle
elements (generalized Maxwell-slip), an optional quadratic actuator term K_quad v^2, an optional
position-quadratic spring K_pos q^2 and m creep (Maxwell) elements, all in the one symbolic
source :func:`telemicro_id.models.slave_model`.

What is here (tested): the parsing of ``--elements`` / ``--asymmetry`` / ``--spring`` /
``--creep`` values (:func:`parse_choice`), the refusal of a member too large for the records
(:func:`check_size`), the fit of a member from the paper's slave fit -- K_quad, K_pos and creep by
linear least squares on the output sensitivities (:func:`linear_start`), the boxed output-error NLP from there
(:func:`refine`, :func:`fit_member`), N >= 2 elements on a ladder of presliding lengths
(:func:`ladder_lengths`, :func:`ladder_start`, :func:`fit_elements`) -- and ``auto``
(:func:`select`: a held-back window and BIC).

Measured (docs/model_family.md): on piezo-dbo the quadratic term takes the unseen 20-40 s from
2.00 % to 0.84 %; N = 2 and N = 4 on the ladder converge there (N = 4 in 42 s) but do not
improve the unseen window (0.86 %, 0.85 %); on synthetic 2- and 3-element records the ladder
fit recovers the totals within 1 %.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from telemicro_contract.parameters import ParameterError, SlaveStructure

from .experiments import Experiment
from .parameters import ParameterSet
from .simulate import nrmse, simulate_experiment

__all__ = ["TAU_GRID", "BOX", "HOLD_BACK", "parse_choice", "check_size",
           "member_set", "LADDER_TOP", "LADDER_SPAN", "ladder_lengths", "ladder_set",
           "ladder_start", "LinearStart", "linear_start", "refine", "fit_member", "fit_elements",
           "information", "held_back_nrmse", "candidates", "select", "format_selection"]

def parse_choice(what: str, value, limit: int, allowed=()) -> object:
    """``--elements`` / ``--creep`` / ``--asymmetry`` as given: "auto", or its value, checked.

    Parameters
    ----------
    what : str
        The option's name, for the message.
    value : str or int
        As given.
    limit : int
        Largest count (0 for a non-count option).
    allowed : sequence of str, optional
        The words of a non-count option.
    """
    v = str(value).strip()
    if v == "auto":
        return "auto"
    if allowed:
        if v not in allowed:
            raise ParameterError(f"--{what} {value!r}: expected auto or one of {list(allowed)}")
        return v
    if v == "none":
        v = "0"
    try:
        n = int(v)
    except ValueError:
        raise ParameterError(f"--{what} {value!r}: expected auto or an integer") from None
    lo = 1 if what == "elements" else 0
    if not lo <= n <= limit:
        raise ParameterError(f"--{what} {n}: must be {lo} ... {limit}"
                             + (" (1 is the paper's LuGre slave)" if what == "elements" else ""))
    return n


def check_size(structure: SlaveStructure, experiments: Sequence[Experiment], n_base: int) -> None:
    """Refuse a member with more free parameters than the records can carry (one per 10 samples).

    Parameters
    ----------
    structure : SlaveStructure
        The member asked for.
    experiments : sequence of Experiment
        The records it would be fitted to.
    n_base : int
        Free columns of the paper's slave on these records; each further element adds 3
        (sigma0_i, Fc_i, Fs_i), the asymmetric term 1, the quadratic spring 1, each creep element 2.

    Raises
    ------
    ParameterError
        With the count and what to do.
    """
    n = sum(len(e) for e in experiments)
    k = (n_base + 3 * (structure.elements - 1) + (structure.asymmetry != "none") + (structure.spring != "linear")
         + 2 * structure.creep)
    if k > n / 10:
        raise ParameterError(f"{structure.label}: {k} free parameters for {n} samples -- too many for these "
                             f"records (at most one per 10 samples): give fewer --elements / --creep or "
                             "longer records")


# ---------------------------------------------------------------------------------------------
# The fit of a member: the paper's slave first, then the terms that enter the force balance
# linearly (K_quad v^2, K_pos q^2, k_cr_j (q - w_j) at a chosen tau_cr_j) by linear least squares on the
# output's sensitivities, then the output-error NLP from there (docs/model_family.md, "Fit").

#: Log grid of creep time constants [s] the linear start chooses from (issue 15: 0.1 ... 10 s).
TAU_GRID = (0.3, 1.0, 3.0, 10.0)
#: Relative step of the finite-difference sensitivities of the linear start.
SENS_STEP = 1e-3
#: A base column whose output sensitivity is below this fraction of the largest one is not moved.
WEAK = 1e-3
#: Trust region of the refinement: every free column within this factor of the linear start.
BOX = 10.0


def member_set(base: ParameterSet, structure: SlaveStructure, values: dict | None = None) -> ParameterSet:
    """``base`` (the paper's slave) as the member ``structure`` with the new terms at ``values``
    (K_quad, K_pos, k_cr_j default 0, tau_cr_j default :data:`TAU_GRID` in turn).

    Parameters
    ----------
    base : ParameterSet
        The paper's ten parameters (a member's further names are ignored).
    structure : SlaveStructure
        N = 1 with its asymmetric term, spring and creep elements.
    values : dict, optional
        Values of the new names.
    """
    vals = {n: base[n] for n in SlaveStructure().spec}
    vals.update({"K_quad": 0.0, "K_pos": 0.0})
    for j, (k, t) in enumerate(structure.creep_names):
        vals[k], vals[t] = 0.0, TAU_GRID[j % len(TAU_GRID)]
    vals.update(values or {})
    return ParameterSet("slave", {n: vals[n] for n in structure.spec}, "family start")


def _x0_member(x0: np.ndarray, structure: SlaveStructure, of: SlaveStructure = SlaveStructure()) -> np.ndarray:
    """The initial state ``x0`` of the member ``of`` extended to ``structure`` (by state name): new
    bristle states 0, new creep elements relaxed (w_j = q2)."""
    have = dict(zip(of.states, x0))
    return np.array([have.get(n, x0[0] if n.startswith("w_cr") else 0.0) for n in structure.states])


def _outputs(p: ParameterSet, base, structure: SlaveStructure) -> list:
    """The member's simulated outputs on the base fit's records, from its estimated initial
    states, with its offsets (compiled integrator: the starts simulate hundreds of times)."""
    out = []
    for e, exp in enumerate(base.experiments):
        y = simulate_experiment(p, exp, x0=_x0_member(base.x0(e), structure, base.params.structure),
                                compiled=True)
        out.append(y + base.offsets[e])
    return out


@dataclass
class LinearStart:
    """The linear least-squares start of a member (:func:`linear_start`).

    Attributes
    ----------
    params : ParameterSet
        The member's start.
    taus : tuple of float
        The creep time constants chosen [s].
    nrmse : list of float
        Per record, the NRMSE of the linearised least-squares prediction (fraction).
    rejected : list of tuple
        Time-constant sets left out because a k_cr_j came out negative.
    """

    params: ParameterSet
    taus: tuple
    nrmse: list
    rejected: list


def linear_start(base, structure: SlaveStructure, taus: Sequence[float] | None = None) -> LinearStart:
    """Start of a member with K_quad, K_pos and creep from the paper's slave fit ``base``.

    K_quad v^2, K_pos q2^2 and, at a chosen tau_cr_j, k_cr_j (q2 - w_j) enter the force balance
    (5') linearly; the fit's free columns move the output smoothly.  The output's sensitivities to
    all of them (finite differences of the one model's simulation from the fit's initial states)
    give one linear least-squares problem on the fit's residual, noise-normalised per record: its
    solution is the start (a Gauss-Newton step from the paper's fit, K_quad, K_pos and k_cr_j from
    0; K_pos's step is 1e-3 K2 over the records' largest |q2|, so the force K_pos q2^2 it adds is
    1e-3 of the spring's at the end of the stroke).
    Without ``taus`` the creep time constants are the best set of ``structure.creep`` values of
    :data:`TAU_GRID` (up to the records' length) with every k_cr_j >= 0.

    Parameters
    ----------
    base : FitResult
        Fit of the paper's slave (:func:`telemicro_id.estimation.fit`).
    structure : SlaveStructure
        The member (N = 1).
    taus : sequence of float, optional
        Creep time constants [s] to hold.

    Raises
    ------
    FitError
        When no set of time constants gives every k_cr_j >= 0.
    """
    from itertools import combinations

    from .shooting import FitError

    if structure.elements != 1:
        raise ParameterError(f"{structure.label}: the linear start adds K_quad, K_pos and creep to one element only")
    lay = base.layout
    p0 = lay.values(base.s)
    s0 = np.asarray(base.s, float)
    plain = SlaveStructure(1, structure.asymmetry, 0, structure.spring)
    y0 = _outputs(member_set(p0, plain), base, plain)
    noise = base.extra.get("noise") or [1.0] * len(y0)
    ymeas = np.concatenate([e.measurement / s for e, s in zip(base.experiments, noise)])
    stack = lambda ys: np.concatenate([y / s for y, s in zip(ys, noise)])  # noqa: E731
    r = ymeas - stack(y0)
    if not np.all(np.isfinite(r)):
        raise FitError(f"{structure.label}: the paper's slave fit simulated from its estimated initial states is not "
                       f"finite after sample {int(np.argmin(np.isfinite(r)))} (its fit left a state that runs away): "
                       "no linear start from it; fit the paper's slave alone first (telemicro-id fit without the "
                       "family options) and check its report")
    cols, names = [], []
    for j, c in enumerate(lay.columns):
        d = np.zeros(lay.nf)
        d[j] = SENS_STEP
        up = _outputs(member_set(lay.values(s0 + d), plain), base, plain)
        dn = _outputs(member_set(lay.values(s0 - d), plain), base, plain)
        cols.append((stack(up) - stack(dn)) / (2 * SENS_STEP))
        names.append(c.name)
    # a column the output hardly sees (e.g. B2+sigma2 near 0) stays where the base fit left it
    sizes = [float(np.linalg.norm(c)) for c in cols]
    weak = [j for j, n in enumerate(sizes) if n < WEAK * max(sizes)]
    for j in weak:
        cols[j] = np.zeros_like(cols[j])

    def term(name: str, step: float) -> None:  # sensitivity to a term of (5') linear in its coefficient, from 0
        up = _outputs(member_set(p0, plain, {name: step}), base, plain)
        dn = _outputs(member_set(p0, plain, {name: -step}), base, plain)
        cols.append((stack(up) - stack(dn)) / (2 * step))
        names.append(name)

    if structure.asymmetry == "quadratic":  # K_quad v^2: a force 1e-3 K' v at the largest |v|
        vmax = max(float(np.max(np.abs(e.voltage))) for e in base.experiments)
        term("K_quad", SENS_STEP * p0["K_prime"] / max(vmax, 1e-300))
    if structure.spring == "quadratic":  # K_pos q2^2: a force 1e-3 K2 q2 at the largest |q2|
        qmax = max(float(np.max(np.abs(e.measurement - o))) for e, o in zip(base.experiments, base.offsets))
        term("K_pos", SENS_STEP * p0["K2"] / max(qmax, 1e-300))
    for e, exp in enumerate(base.experiments):
        if base.extra.get("offset", [True] * len(y0))[e] or base.offsets[e] != 0.0:
            cols.append(np.concatenate([np.full(len(x.measurement), 1.0 / s if i == e else 0.0)
                                        for i, (x, s) in enumerate(zip(base.experiments, noise))]))
            names.append(f"offset {exp.name}")
    m = structure.creep
    one = SlaveStructure(1, structure.asymmetry, 1, structure.spring)
    longest = max(float(e.time[-1] - e.time[0]) for e in base.experiments)
    grid = tuple(taus) if taus is not None else tuple(t for t in TAU_GRID if t <= longest / 2)
    creep_cols = {}
    for t in grid if m else ():  # no creep element asked: no creep sensitivities to simulate
        dk = SENS_STEP * p0["K2"]
        yk = _outputs(member_set(p0, one, {"k_cr_1": dk, "tau_cr_1": t}), base, one)
        creep_cols[t] = (stack(yk) - stack(_outputs(member_set(p0, one, {"tau_cr_1": t}), base, one))) / dk
    best, rejected = None, []
    sets = [tuple(taus)] if taus is not None else list(combinations(grid, m))
    if m and not sets:
        raise ParameterError(f"{structure.label}: {m} creep time constants from {list(TAU_GRID)} s do not fit in "
                             f"records of {longest:g} s: give fewer creep elements or longer records")
    for ts in sets:
        A = np.column_stack(cols + [creep_cols[t] for t in ts])
        scale = np.maximum(np.linalg.norm(A, axis=0), 1e-300)
        th = np.linalg.lstsq(A / scale, r, rcond=None)[0] / scale
        ks = th[len(cols):]
        if np.any(ks < 0):
            rejected.append(ts)
            continue
        res = float(np.linalg.norm(r - A @ th))
        if best is None or res < best[0]:
            best = (res, ts, th)
    if best is None:
        raise FitError(f"{structure.label}: no set of {m} creep time constants from {list(grid)} s gives every "
                       "k_cr_j >= 0 on these records (the slow part of the residual is not creep towards the "
                       "static stiffness): fit without creep (--creep none)")
    _, ts, th = best
    vals = {}
    pb = lay.values(s0 + np.clip(th[:lay.nf], -np.log(BOX), np.log(BOX)))
    for n in ("K_quad", "K_pos"):
        if n in names:
            vals[n] = float(th[names.index(n)])
    for j, (k, t) in enumerate(structure.creep_names):
        vals[k], vals[t] = float(th[len(cols) + j]), float(ts[j])
    start = member_set(pb, structure, vals)
    fitted = []
    A = np.column_stack(cols + [creep_cols[t] for t in ts]) if ts else np.column_stack(cols)
    lin = stack(y0) + A @ th
    i = 0
    for exp, s in zip(base.experiments, noise):
        n = len(exp.measurement)
        fitted.append(nrmse(exp.measurement, lin[i:i + n] * s))
        i += n
    return LinearStart(start, tuple(ts), fitted, rejected)


def refine(base, start: ParameterSet, structure: SlaveStructure, *, max_iter: int = 300,
           hessian: str = "gauss-newton", stream=None):
    """The output-error NLP (:func:`telemicro_id.shooting.output_error_fit`) of the member from
    its start: the smaller fit's columns plus the member's new ones -- K_quad, K_pos and k_cr_j (tau_cr_j
    held), sigma0_i and Fs_i (moving Fc_i; sigma1_i held at 0) of new elements --, every
    column within a factor :data:`BOX` of the start (a trust region by bounds: the lesson of
    docs/model_family.md) and within the base fit's own bounds; k_cr_j > 0 (log scale), K_quad
    and K_pos keep the sign the linear start gave them.

    Parameters
    ----------
    base : FitResult
        The smaller member's fit the start was made from.
    start : ParameterSet
        The member's start (:func:`linear_start`).
    structure : SlaveStructure
        The member.
    max_iter : int, optional
        IPOPT iterations.
    hessian : {"gauss-newton", "exact"}, optional
        Lagrangian Hessian.
    stream : file, optional
        Progress lines.

    Returns
    -------
    FitResult
    """
    from .layout import Column, ParameterLayout

    lay = base.layout
    cols = list(lay.columns)
    have = set(lay.free)
    new = (([("K_quad",)] if structure.asymmetry == "quadratic" else [])
           + ([("K_pos",)] if structure.spring == "quadratic" else []) + [(k,) for k, _ in structure.creep_names])
    for s0, s1, fc, fs in structure.element_names[1:]:  # sigma1_i held at 0: no damping need in (10)
        new += [(s0,), (fs, fc)]
    cols += [Column(n[0], n) for n in new if n[0] not in have and start[n[0]] != 0.0]
    box = np.log(BOX)
    lo, hi = np.full(len(cols), -box), np.full(len(cols), box)
    for j, c in enumerate(lay.columns):  # the base fit's own bounds, relative to the new reference
        shift = np.log(c.value(start) / c.value(lay.reference))
        lo[j], hi[j] = max(lo[j], lay.lower[j] - shift), min(hi[j], lay.upper[j] - shift)
    layout = ParameterLayout("slave", start, tuple(cols), lo, hi)
    return _solve(base, layout, structure, max_iter=max_iter, hessian=hessian, stream=stream)


def _solve(base, layout, structure: SlaveStructure, *, max_iter: int, hessian: str, stream):
    """The output-error NLP of ``structure`` with ``layout`` on the records of the smaller fit
    ``base``, from its initial states and with its offsets."""
    from dataclasses import replace

    from .shooting import output_error_fit

    offs = [bool(o) or b != 0.0 for o, b in zip(base.extra.get("offset", [False] * len(base.offsets)),
                                               base.offsets)]
    res = output_error_fit(base.experiments, layout, offset=offs, abs_eps=base.abs_eps,
                           x0s=[_x0_member(base.x0(e), structure, base.params.structure)
                                for e in range(len(base.experiments))],
                           max_iter=max_iter, hessian=hessian, stream=stream, label=structure.label)
    res.extra["offset"] = offs
    return replace(res, layout=layout)


#: Share of each record held back by ``auto`` (its last part, never fitted by the candidates).
HOLD_BACK = 0.2
#: ``auto`` takes a member whose held-back NRMSE is within this factor of the best one's, with the
#: lowest BIC among those.
HELD_SLACK = 1.01
def fit_member(base, structure: SlaveStructure, *, taus: Sequence[float] | None = None, max_iter: int = 300,
               stream=None):
    """Fit the member ``structure`` from the paper's slave fit ``base``: the linear start
    (:func:`linear_start`), then :func:`refine`; with N >= 2 elements then :func:`fit_elements`;
    the paper's member returns ``base``.

    Parameters
    ----------
    base : FitResult
        Fit of the paper's slave (:func:`telemicro_id.estimation.fit`) on the records.
    structure : SlaveStructure
        The member.
    taus : sequence of float, optional
        Creep time constants to hold (default: chosen from :data:`TAU_GRID`).
    max_iter : int, optional
        IPOPT iterations of the refinement.
    stream : file, optional
        Progress lines.

    Raises
    ------
    FitError
        When the refinement does not converge (``err.result`` holds its best point), or no creep
        time constants give k_cr_j >= 0.
    """
    if structure.elements != 1:
        one = fit_member(base, SlaveStructure(1, structure.asymmetry, structure.creep, structure.spring), taus=taus,
                         max_iter=max_iter, stream=stream)
        return fit_elements(one, structure, max_iter=max_iter, stream=stream)
    if structure.is_paper:
        return base
    ls = linear_start(base, structure, taus)
    res = refine(base, ls.params, structure, max_iter=max_iter, stream=stream)
    res.notes = list(base.notes) + [
        f"{structure.label}: linear start from the paper's slave fit (K_quad, K_pos, k_cr_j by least squares on the "
        f"output sensitivities, tau_cr = {list(ls.taus)} s; linearised NRMSE "
        + ", ".join(f"{100 * v:.3f} %" for v in ls.nrmse) + "), refined within x" + f"{BOX:g} of it"]
    res.extra["linear_start"] = {"taus": list(ls.taus), "nrmse": ls.nrmse, "rejected": [list(t) for t in ls.rejected]}
    return _finish(res, base, structure, "the linear start", "best point kept in the error's result")


def _finish(res, smaller, structure: SlaveStructure, start: str, hint: str):
    """Bookkeeping of a member's fit: the smaller fit's stages first, the gate's conditions, the
    residual's quality; FitError naming ``start`` and ``hint`` when the NLP did not converge."""
    from telemicro_contract.conditions import slave_conditions

    from .estimation import fit_quality
    from .shooting import FitError

    res.stages = list(smaller.stages) + res.stages
    res.iterations = sum(st["iterations"] for st in res.stages)
    res.seconds = sum(st["seconds"] for st in res.stages)
    res.extra["hessian"] = "gauss-newton"
    if res.success:
        res.extra["conditions"] = [{"id": c.id, "passed": c.passed, "message": c.message}
                                   for c in slave_conditions(res.params)]
    res.extra["quality"] = fit_quality(res)
    if not res.success:
        raise FitError(f"{structure.label}: IPOPT did not converge from {start}: {res.status} after "
                       f"{res.iterations} iterations ({hint})", res)
    return res


#: The longest presliding length of the ladder of N >= 2 elements, relative to the records' stroke.
LADDER_TOP = 2.0
#: The ladder spans this factor below its longest length.
LADDER_SPAN = 10.0
#: Smallest stiffness a ladder element may take, relative to the one-element fit's sigma0.
LADDER_FLOOR = 1e-3
#: Largest stiffness a ladder element may take, relative to the one-element fit's sigma0.
LADDER_CEIL = 10.0
#: Relative cost change at which the ladder start stops (the NLP after it does the rest).
LADDER_FTOL = 1e-4
#: The output-error NLP after the ladder start keeps every column within this factor of it
#: (measured on piezo-dbo 1-20 s: within x10 the multiple-shooting states diverge for N = 4,
#: within x1.5 N = 4 converges and N = 3 reaches the iteration limit, within x1.2 N = 2, 3, 4
#: converge in 10-14 iterations).
POLISH_BOX = 1.2


def ladder_lengths(experiments: Sequence[Experiment], n: int) -> np.ndarray:
    """Presliding lengths Fs_i/sigma0_i of N elements, log-spaced from :data:`LADDER_TOP` x the
    records' stroke (the largest peak-to-peak of the measured position) down by a factor
    :data:`LADDER_SPAN`, longest first -- the fixed ladder of Maxwell-slip / Prandtl-Ishlinskii
    identification: an element much longer than the stroke never slips (a spring), one much
    shorter is a Coulomb level.  Element 1 (the paper's, with the bristle damping sigma1) is the
    longest: damping on a short element makes the ODE stiff (measured: a 1.5 um element with
    piezo-dbo's sigma1 = 1e4 N s/m simulates to NaN at 5 ms).

    Parameters
    ----------
    experiments : sequence of Experiment
        The records.
    n : int
        Elements (>= 2).
    """
    stroke = max(float(np.ptp(e.measurement)) for e in experiments)
    return LADDER_TOP * stroke * LADDER_SPAN ** (-np.arange(n) / (n - 1))


def ladder_set(p: ParameterSet, structure: SlaveStructure, lengths, stiffness) -> ParameterSet:
    """``p`` (the one-element member's fit) with its element replaced by N elements of presliding
    lengths ``lengths`` and stiffnesses ``stiffness``: Fs_i = length_i sigma0_i, Fc_i/Fs_i as
    element 1's (so g_i / sigma0_i, and z_i along a given path, do not depend on sigma0_i: eq.
    (6') makes F_H linear in the sigma0_i), bristle damping on element 1 only (sigma1_i = 0, no
    need in (10)).

    Parameters
    ----------
    p : ParameterSet
        The one-element member's fit.
    structure : SlaveStructure
        The member with N elements (same asymmetry and creep as ``p``).
    lengths, stiffness : sequence of float
        Per element [m], [N/m].
    """
    vals = dict(p)
    ratio = p["Fc"] / p["Fs"]
    for i, ((s0, s1, fc, fs), L, k) in enumerate(zip(structure.element_names, lengths, stiffness)):
        vals[s0], vals[fs], vals[fc] = float(k), float(L * k), float(ratio * L * k)
        vals[s1] = p["sigma1"] if i == 0 else 0.0
    return ParameterSet("slave", {n: vals[n] for n in structure.spec}, "ladder start")


def _ladder_layout(one, start: ParameterSet, structure: SlaveStructure, lengths, lengths_free: bool,
                   polish: float | None = None):
    """Columns of the ladder fit: the one-element fit's columns except element 1's levels (within
    x ``box`` of ``start`` and the fit's own bounds), each element's stiffness (moving sigma0_i,
    Fs_i, Fc_i: its length kept) within [:data:`LADDER_FLOOR`, :data:`LADDER_CEIL`] x the
    one-element sigma0, and with ``lengths_free`` each length (moving Fs_i, Fc_i) within half a
    ladder step of its rung of ``lengths`` -- the boxes do not overlap, so the elements stay
    ordered and cannot swap roles; with ``polish`` every column also within that factor of
    ``start``."""
    from .layout import Column, ParameterLayout

    lay = one.layout
    levels = {"sigma0", "Fs", "Fc"}
    keep = [j for j, c in enumerate(lay.columns) if not levels & set(c.moves)]
    cols = [lay.columns[j] for j in keep]
    lo, hi = [], []
    for j in keep:  # the one-element fit's own bounds, relative to the new reference, within x BOX
        c = lay.columns[j]
        shift = np.log(c.value(start) / c.value(lay.reference))
        lo.append(max(-np.log(BOX), lay.lower[j] - shift))
        hi.append(min(np.log(BOX), lay.upper[j] - shift))
    k1 = one.params["sigma0"]
    for s0, _, fc, fs in structure.element_names:
        cols.append(Column(s0, (s0, fs, fc)))
        lo.append(np.log(LADDER_FLOOR * k1 / start[s0]))
        hi.append(np.log(LADDER_CEIL * k1 / start[s0]))
    if lengths_free:
        half = 0.5 * np.log(LADDER_SPAN) / (structure.elements - 1)
        for (s0, _, fc, fs), L in zip(structure.element_names, lengths):
            cols.append(Column(fs, (fs, fc)))
            at = np.log(L * start[s0] / start[fs])
            lo.append(at - half)
            hi.append(at + half)
    b = np.log(polish) if polish else np.inf
    lo, hi = np.maximum(np.array(lo), -b), np.minimum(np.array(hi), b)
    return ParameterLayout("slave", start, tuple(cols), np.minimum(lo, 0.0), np.maximum(hi, 0.0))


def ladder_start(one, structure: SlaveStructure, lengths=None, *, lengths_free: bool = True,
                 max_nfev: int | None = None):
    """Start of N elements on the ladder of presliding lengths (:func:`ladder_lengths`) from the
    one-element member's fit ``one``: the stiffnesses (from an equal split of element 1's
    sigma0), the fit's other columns and the output offsets by bounded nonlinear least squares on
    the simulated output from the fit's initial states (:func:`scipy.optimize.least_squares`, trust-region
    reflective, finite-difference Jacobian) -- single shooting, so no state can run away; F_H is
    linear in the sigma0_i along a path (:func:`ladder_set`), so few iterations are needed.

    Parameters
    ----------
    one : FitResult
        Fit of the member with one element.
    structure : SlaveStructure
        The member with N >= 2 elements.
    lengths : sequence of float, optional
        Presliding lengths [m] (default :func:`ladder_lengths` of the fit's records).
    lengths_free : bool, optional
        Fit each length within half a ladder step too (False: the fixed ladder).
    max_nfev : int, optional
        Simulations allowed (default: scipy's).

    Returns
    -------
    (ParameterSet, scipy.optimize.OptimizeResult)
    """
    from scipy.optimize import least_squares

    n = structure.elements
    if lengths is None:
        lengths = ladder_lengths(one.experiments, n)
    p = ladder_set(one.params, structure, lengths, np.full(n, one.params["sigma0"] / n))
    lay = _ladder_layout(one, p, structure, lengths, lengths_free)
    noise = one.extra.get("noise") or [1.0] * len(one.experiments)
    ymeas = np.concatenate([e.measurement / s for e, s in zip(one.experiments, noise)])

    m = len(one.experiments)

    def residual(x):  # x: the layout's log-factors, then each record's offset change / its noise level
        ys = _outputs(lay.values(x[:lay.nf]), one, structure)
        r = np.concatenate([y / sd + d for y, sd, d in zip(ys, noise, x[lay.nf:])]) - ymeas
        return np.where(np.isfinite(r), r, 1e6)

    sol = least_squares(residual, np.zeros(lay.nf + m),
                        bounds=(np.r_[lay.lower, np.full(m, -np.inf)], np.r_[lay.upper, np.full(m, np.inf)]),
                        method="trf", diff_step=SENS_STEP, x_scale="jac", ftol=LADDER_FTOL, max_nfev=max_nfev)
    return lay.values(sol.x[:lay.nf]), sol


def fit_elements(one, structure: SlaveStructure, *, lengths_free: bool = False, hessian: str = "gauss-newton",
                 max_iter: int = 300, stream=None):
    """N >= 2 bristle elements from the one-element member's fit ``one`` (eq. (6')): the ladder
    start (:func:`ladder_start`: presliding lengths on the ladder :func:`ladder_lengths`,
    stiffnesses and the other columns by bounded least squares on the simulated output), then
    the output-error NLP with every column within x :data:`POLISH_BOX` of that start
    (:func:`_ladder_layout`).  Measured (docs/model_family.md): on piezo-dbo N = 2 and N = 4
    converge with the lengths held (N = 4 with them free reaches IPOPT's iteration limit); on
    synthetic 2- and 3-element records the totals come back within 1 %.

    Parameters
    ----------
    one : FitResult
        Fit of the member with one element (same asymmetry and creep).
    structure : SlaveStructure
        The member with N >= 2.
    lengths_free : bool, optional
        Fit each length within half a ladder step of its rung too (False: the fixed ladder).
    hessian : {"gauss-newton", "exact"}, optional
        Lagrangian Hessian of the NLP.
    max_iter : int, optional
        IPOPT iterations.
    stream : file, optional
        Progress lines.

    Raises
    ------
    FitError
        When the NLP does not converge (``err.result`` holds its best point).
    """
    lengths = ladder_lengths(one.experiments, structure.elements)
    start, _ = ladder_start(one, structure, lengths, lengths_free=lengths_free)
    layout = _ladder_layout(one, start, structure, lengths, lengths_free, polish=POLISH_BOX)
    res = _solve(one, layout, structure, max_iter=max_iter, hessian=hessian, stream=stream)
    fitted = [res.params[fs] / res.params[s0] for s0, _, _, fs in structure.element_names]
    at = res.layout.s_of(res.params)
    pinned = [c.name for c, v, lo, hi in zip(layout.columns, at, layout.lower, layout.upper)
              if min(v - lo, hi - v) < 1e-3]
    res.extra["on_bounds"] = pinned
    res.notes = list(one.notes) + [
        f"{structure.label}: ladder start from the one-element fit (presliding lengths "
        + ", ".join(f"{v:.3g}" for v in lengths) + " m, stiffnesses by bounded least squares on the simulated output), refined within x"
        + f"{POLISH_BOX:g} of it with "
        + ("each length within half a ladder step" if lengths_free else "the lengths held")
        + "; presliding lengths Fs_i/sigma0_i = " + ", ".join(f"{v:.3g}" for v in fitted) + " m, sigma0_i = "
        + ", ".join(f"{res.params[s0]:.3g}" for s0, _, _, _ in structure.element_names) + " N/m; on a bound: "
        + (", ".join(pinned) if pinned else "none")]
    return _finish(res, one, structure, "the ladder start", "best point kept in the error's result; "
                   "docs/model_family.md, N >= 2")


def information(res) -> dict:
    """Columns, misfit and information criteria of a fit: ``k`` free columns (with one offset and
    one initial state set per record counted once each as in the NLP), ``n`` samples,
    AIC = n ln(RSS/n) + 2k, BIC = n ln(RSS/n) + k ln n, RSS of the noise-normalised residual.

    Parameters
    ----------
    res : FitResult
        A fit.
    """
    n = int(sum(len(e) for e in res.experiments))
    k = int(res.layout.nf) + int(sum(bool(o) for o in res.extra.get("offset", [])))
    rss = 2.0 * n * float(res.extra.get("data_cost", res.cost))
    ll = n * np.log(max(rss, 1e-300) / n)
    return {"columns": k, "samples": n, "cost": float(res.cost), "aic": float(ll + 2 * k),
            "bic": float(ll + k * np.log(n))}


def held_back_nrmse(res, records: Sequence[Experiment], structure: SlaveStructure) -> list:
    """Per record, the NRMSE of ``res`` on the part of the whole record after its fit window
    (simulated from the fit's initial state through the fit window, with its offset).

    Parameters
    ----------
    res : FitResult
        A fit on the first parts of ``records``.
    records : sequence of Experiment
        The whole records, in the order of the fit's.
    structure : SlaveStructure
        The fit's member.
    """
    out = []
    for e, (whole, part) in enumerate(zip(records, res.experiments)):
        seg = whole.segment(part.time[0], float("inf"))
        x0 = res.x0(e)
        y = simulate_experiment(res.params, seg, x0=x0) + res.offsets[e]
        m = seg.time > part.time[-1]
        out.append(nrmse(seg.measurement[m], y[m]))
    return out


def _refit_on(whole, parts: Sequence[Experiment]):
    """The paper's slave fit ``whole`` refitted on the first parts of its records: one output-error
    NLP with its columns, from its values and initial states."""
    from .shooting import output_error_fit

    offs = [bool(o) for o in whole.extra.get("offset", [False] * len(parts))]
    res = output_error_fit(parts, whole.layout.rebase(whole.params), offset=offs, abs_eps=whole.abs_eps,
                           x0s=[whole.x0(e) for e in range(len(parts))], hessian="gauss-newton",
                           label="paper's slave on the first parts")
    res.extra["offset"] = offs
    if not res.success:
        from .shooting import FitError

        raise FitError(f"the paper's slave refitted on the first {100 * (1 - HOLD_BACK):g} % of the records did "
                       f"not converge: {res.status}", res)
    return res


def candidates(asymmetry, creep, elements=1, spring="linear") -> list:
    """The members ``auto`` chooses from: every asymmetry of ``asymmetry`` ("auto": none and
    quadratic) and spring of ``spring`` ("auto": linear and quadratic) with 0 ... ``creep`` creep
    elements ("auto": 0 ... 2) and 1 ... ``elements`` bristle elements ("auto": 1 and 2).

    Parameters
    ----------
    asymmetry : str
        "none", "quadratic" or "auto".
    creep : int or str
        A count or "auto".
    elements : int or str, optional
        A count or "auto".
    spring : str, optional
        "linear", "quadratic" or "auto".
    """
    asyms = ["none", "quadratic"] if asymmetry == "auto" else [asymmetry]
    springs = ["linear", "quadratic"] if spring == "auto" else [spring]
    creeps = range(0, 3) if creep == "auto" else [creep]
    ns = (1, 2) if elements == "auto" else (elements,)
    return [SlaveStructure(n, a, c, k) for n in ns for a in asyms for k in springs for c in creeps]


def select(experiments: Sequence[Experiment], base_fit, asymmetry, creep, elements=1, spring="linear", *,
           max_iter: int = 300, stream=None) -> tuple:
    """``auto``: fit every candidate on the first (1 - :data:`HOLD_BACK`) of each record, score it
    on the rest (held-back NRMSE) and by BIC (the paper's slave of the first parts is one NLP
    from its fit on the whole records, with the same columns: its own staged fit diverged on
    piezo-dbo 1-16.2 s); the chosen member is the one with the lowest BIC
    among those within :data:`HELD_SLACK` of the best held-back NRMSE, then refitted on the whole
    records; when that refit does not converge, its row says so and the rule chooses among the
    others (measured on piezo-dbo: N = 1 + quadratic spring + 1 creep element won the held-back
    window, and its refit on 1-20 s reached IPOPT's iteration limit).

    Parameters
    ----------
    experiments : sequence of Experiment
        The records.
    base_fit : callable
        ``base_fit(experiments) -> FitResult`` of the paper's slave (the fit's options applied).
    asymmetry, creep, elements, spring
        As given (see :func:`candidates`).
    max_iter : int, optional
        IPOPT iterations per refinement.
    stream : file, optional
        Progress lines.

    Returns
    -------
    (SlaveStructure, FitResult on the whole records, table as a list of dict)
    """
    from .shooting import FitError

    whole = base_fit(list(experiments))
    parts = [e.segment(e.time[0], e.time[0] + (1 - HOLD_BACK) * (e.time[-1] - e.time[0])) for e in experiments]
    base = _refit_on(whole, parts)
    rows, ones = [], {}
    for st in candidates(asymmetry, creep, elements, spring):
        row = {"member": st.label, "structure": st}
        key = (st.asymmetry, st.creep, st.spring)
        try:
            if st.elements == 1 or key not in ones:
                ones[key] = fit_member(base, SlaveStructure(1, *key), max_iter=max_iter, stream=stream)
            r = ones[key] if st.elements == 1 else fit_elements(ones[key], st, max_iter=max_iter, stream=stream)
        except FitError as exc:
            row.update(status=str(exc).split(":")[1].strip() if ":" in str(exc) else str(exc))
            rows.append(row)
            continue
        held = held_back_nrmse(r, experiments, st)
        row.update(information(r), held_back=float(np.sqrt(np.mean(np.square(held)))), status="converged")
        rows.append(row)
    ok = [r for r in rows if r["status"] == "converged"]
    if not ok:
        raise FitError("no candidate member converged:\n" + format_selection(rows))
    for r in rows:
        r["chosen"] = False
    while ok:
        best = min(r["held_back"] for r in ok)
        chosen = min((r for r in ok if r["held_back"] <= HELD_SLACK * best), key=lambda r: r["bic"])
        try:
            res = fit_member(whole, chosen["structure"], max_iter=max_iter, stream=stream)
        except FitError as exc:  # its refit on the whole records failed: say so, choose among the others
            chosen["status"] = "chosen, but its refit on the whole records did not converge (" + (
                str(exc).split(":")[2].strip() if str(exc).count(":") >= 2 else str(exc)) + ")"
            ok.remove(chosen)
            continue
        chosen["chosen"] = True
        return chosen["structure"], res, rows
    raise FitError("no chosen member could be refitted on the whole records:\n" + format_selection(rows))


def format_selection(rows: list) -> str:
    """The table ``auto`` chose from: member, columns, cost, held-back NRMSE, AIC, BIC.

    Parameters
    ----------
    rows : list of dict
        From :func:`select`.
    """
    w = max([24] + [len(r["member"]) for r in rows])
    lines = [f"{'member':<{w}} {'columns':>7} {'cost':>10} {'held-back NRMSE':>16} {'AIC':>11} {'BIC':>11}  status"]
    for r in rows:
        if "cost" not in r:
            lines.append(f"{r['member']:<{w}} {'':>7} {'':>10} {'':>16} {'':>11} {'':>11}  {r['status']}")
            continue
        lines.append(f"{r['member']:<{w}} {r['columns']:>7d} {r['cost']:>10.4g} {100 * r['held_back']:>14.3f} % "
                     f"{r['aic']:>11.1f} {r['bic']:>11.1f}  "
                     + ("chosen" if r.get("chosen") else "" if r["status"] == "converged" else r["status"]))
    return "\n".join(lines)
