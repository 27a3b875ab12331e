"""What the records decide: which parameters a fit moves, and the numbers behind each decision.

Three kinds of decision, each printed by ``telemicro-id fit`` as a note:

* **structural** (:func:`held_by_structure`): what no v -> q (or v -> theta) record can
  determine whatever its excitation -- the master's J and L_eff with F1 = 0, the common force
  scale of eqs. (5)-(6) when no force-scale parameter is known, the split of B2 + sigma2;
* **excitation** (:func:`unexcited`): at the start values, the Gauss-Newton covariance of
  the output-error fit with each record's noise level predicts how well each free column
  would be determined; a column the records cannot pin down within a factor
  ``exp(UNSEEN_STD)`` is held before solving (a step alone does not excite the LuGre loop);
* **statistical** (:func:`f_test`): a group of parameters (the Stribeck curve Fc/Fs, v_st;
  the inertia M2) is fitted only when freeing it lowers the misfit by more than noise would:
  an F-test of the two fits' costs at level ``F_TEST_LEVEL``, with the effective number of
  samples of coloured residuals (lag-1 autocorrelation rho: N (1 - rho)/(1 + rho)), so that
  a misfit the model structure cannot remove does not pass for information.

The decision procedure of :func:`telemicro_id.estimation.fit`, before any full-rate solve:
:func:`_excited_at` and :func:`_stribeck_excited` (what the records excite, at the starts),
and :func:`_decide_structure` -- every subset of the tested groups fitted on the decimated
records (:func:`telemicro_id.starts._fit_from`), a curve-free fit that ends flat over the
records started again from a profile over v_st (:func:`_vst_profile`), except those whose F-test
the full model's quadratic model decides (:func:`_wald_decided`), then backward
elimination by :func:`_test`.  After the full-rate solve, a curve that test held flat and then an M2
it held are tested again on the full records (:func:`retest_flat_curve`: score tests of a drop over
the records' velocities, then a full-rate profile over v_st and a refit, the curves the records do
not reject handed to the report; :func:`retest_held_inertia`: a score test, then a walk over
the held value, or its score's step when the records accept it).  During the full-rate solve a free M2 that
slides at an unchanged misfit (the solve stalls with M2 a decade below its start) goes on bounded below at the
floor of what the sampling can see (:func:`bound_slid_inertia`, :func:`inertia_floor`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Mapping, Sequence

import numpy as np
from scipy.stats import f as f_dist

from .layout import SLAVE_FORCE_SCALE, STRIBECK_GROUP, ParameterLayout, make_layout
from .parameters import ParameterError, ParameterSet
from .quality import _residuals
from .shooting import NEAR_NOISE_COST, STALL_ITERATIONS, FitResult, output_error_fit
from .starts import _TRIED, FALLBACK_DEFECT, START_TRIES, _fallback_key, _fit_from, _Start, _usable, _warm

__all__ = ["UNSEEN_STD", "BEYOND_STD", "F_TEST_LEVEL", "STRIBECK_GROUP", "Decision",
           "held_by_structure", "unexcited", "effective_samples",
           "f_test"]

#: A free column whose predicted standard deviation (log scale) exceeds this is not excited by
#: the records: the data could not tell it within a factor e^3 = 20.
UNSEEN_STD = 3.0
#: A predicted std (log scale) beyond this has an interval factor exp(1.96 std) past a double
#: (``_factor`` prints "> 1e300"): the records carry nothing on the column there, and which of several
#: such columns is "worst" is the rounding's choice (truth 8's step: sigma0 1681, Fs 1683; main's Gram
#: gave inf for both and picked by name).  The screen takes such columns in the layout's order
#: (:func:`_worst`).
BEYOND_STD = 690.0 / 1.96
#: Predicted stds within this relative distance of the largest are a tie for the screen (:func:`_worst`).
TIE = 1e-6
#: Level of the F-test that decides whether a group of parameters is fitted.
F_TEST_LEVEL = 1e-3


@dataclass(frozen=True)
class Decision:
    """One decision about the structure of a fit.

    Attributes
    ----------
    what : str
        The parameter or group, e.g. ``"Stribeck curve (Fc/Fs, v_st)"``.
    fitted : bool
        True when the records decided to fit it, False when it is held.
    detail : str
        The numbers behind the decision.
    """

    what: str
    fitted: bool
    detail: str

    def note(self) -> str:
        return f"{self.what}: {'fitted' if self.fitted else 'held'} -- {self.detail}"


def held_by_structure(model: str, init: ParameterSet, fix: Mapping[str, float], free: Sequence[str] | None,
                      priors: Mapping[str, tuple], notes: list) -> tuple[dict, list]:
    """The parameters no record of this kind can determine: ``(fix, tie)`` with the reasons in ``notes``.

    Master: J and L_eff (a voltage -> angle record with F1 = 0 does not see them; J from the
    datasheet).  Slave: K2 when no force-scale parameter is given (held, or with a prior):
    eqs. (5)-(6) map p and c*p onto the same v -> q2; B2 and sigma2 tied (only their sum acts).

    Parameters
    ----------
    model : {"master", "slave"}
    init : ParameterSet
        Start values (the held ones are taken from it).
    fix : mapping
        Parameters the user holds [units of the parameters].
    free : sequence of str or None
        Parameters the user wants fitted (None: all).
    priors : mapping
        ``name -> (mean, std)``; a prior on a force-scale parameter sets the scale.
    notes : list
        Gets one sentence per decision.
    """
    fix = dict(fix)
    tie: list = []
    if model == "master":
        if free is None:
            for n in ("J", "L_eff"):
                if n not in fix:
                    fix[n] = init[n]
            notes.append("J and L_eff held (a voltage -> angle record with F1 = 0 does not see them; "
                         "J from the datasheet): B = a*J, K = k*J, M1, B1 follow")
        return fix, tie
    scale_known = any(fix.get(n, 0.0) > 0 for n in SLAVE_FORCE_SCALE) or any(n in priors for n in SLAVE_FORCE_SCALE)
    if not scale_known and (free is None or "K2" in free):
        if fix.get("K2", init["K2"]) <= 0:
            raise ParameterError("no force scale: K2 = 0 (a stage without a spring) fixes none; "
                                 "give one force-scale parameter, e.g. --fix M2=VALUE or --prior M2=MEAN:STD")
        fix["K2"] = init["K2"]
        notes.append(f"K2 held at {init['K2']:.6g} N/m: with no force-scale parameter given, "
                     "M2, B2, K2, K_prime and the LuGre forces are identifiable only up to a "
                     "common factor -- give the datasheet stiffness (--fix K2=VALUE)")
    if "B2" not in fix and "sigma2" not in fix:
        tie.append(("B2", "sigma2"))
        notes.append("B2 and sigma2 fitted as their sum B2+sigma2 (they multiply the same q2dot "
                     "in eqs. (5)-(6)); the split is kept as in the start values")
    return fix, tie


def _worst(std: Mapping[str, float], names: Sequence[str]) -> str:
    """The column the screen takes first among ``names`` (in the layout's order): the first beyond
    :data:`BEYOND_STD` (or not a number), else the largest std -- stds within a factor 1 + :data:`TIE`
    of it a tie that goes to the first in the layout's order, so rounding does not pick."""
    beyond = [n for n in names if not std[n] <= BEYOND_STD]
    if beyond:
        return beyond[0]
    top = max(std[n] for n in names)
    return next(n for n in names if std[n] * (1.0 + TIE) >= top)


def unexcited(layout, records, offsets, protect: Sequence[str] = ()) -> list[tuple[str, float]]:
    """Free columns the records do not excite at ``layout.reference``, in the order they were taken.

    Repeatedly takes the worst column (:func:`_worst`: beyond any meaning first, in the layout's order;
    else the largest predicted standard deviation, log scale) while it is above :data:`UNSEEN_STD`;
    returns ``[(column name, predicted std), ...]``.  The stds are the rounding-stable ones
    (:func:`telemicro_id.identifiability.predicted_std`).

    Parameters
    ----------
    layout : ParameterLayout
        The free columns and the start.
    records : list of Record
        The records along the start's trajectories.
    offsets : sequence of bool
        Output offsets estimated.
    protect : sequence of str, optional
        Columns decided elsewhere (never dropped here).
    """
    from .identifiability import predicted_std

    out = []
    lay = layout
    while lay.nf:
        std = {c.name: float(sd) for c, sd in zip(lay.columns, predicted_std(lay, records, offsets))}
        cand = [n for n in lay.column_names if n not in protect]
        if not cand:
            break
        name = _worst(std, cand)
        if not std[name] > UNSEEN_STD:
            break
        out.append((name, std[name]))
        lay = lay.restrict(lay.column(name).moves)
    return out


def effective_samples(residuals: Sequence[np.ndarray]) -> float:
    """Independent samples in coloured residuals: sum_e N_e (1 - rho_e)/(1 + rho_e), rho_e >= 0 the
    lag-1 autocorrelation of record e's residual (an AR(1) approximation).

    Parameters
    ----------
    residuals : sequence of numpy.ndarray
        One residual per record [unit of the output].
    """
    n = 0.0
    for r in residuals:
        r = np.asarray(r, float) - np.mean(r)
        den = float(r @ r)
        rho = float(r[:-1] @ r[1:]) / den if den > 0 and len(r) > 2 else 0.0
        rho = min(max(rho, 0.0), 0.9999)
        n += len(r) * (1.0 - rho) / (1.0 + rho)
    return max(n, 1.0)


def f_test(cost_null: float, cost_alt: float, k: int, n_eff: float) -> tuple[float, float, bool]:
    """F-test of a nested pair of fits: ``(F, threshold, alternative significant)``.

    ``cost_*``: the data part of the NLP cost, sum (r/s)^2 / (2 N), at the null (fewer
    parameters) and alternative fit; ``k`` parameters more in the alternative; ``n_eff``
    effective samples (:func:`effective_samples`).  F = n_eff (c0 - c1)/(k c1) against the
    F(k, n_eff) quantile at 1 - :data:`F_TEST_LEVEL`.

    Parameters
    ----------
    cost_null, cost_alt : float
        Misfits of the smaller and the larger fit.
    k : int
        Parameters more in the larger one.
    n_eff : float
        Effective samples.
    """
    if not (math.isfinite(cost_alt) and cost_alt > 0):
        return math.nan, math.nan, False
    if not math.isfinite(cost_null):
        return math.inf, math.nan, True
    F = n_eff * (cost_null - cost_alt) / (k * cost_alt)
    thr = float(f_dist.ppf(1.0 - F_TEST_LEVEL, k, max(n_eff - k, 1.0)))
    return float(F), thr, bool(F > thr)


#: Stages of a structure test stop after this many iterations (a test compares costs; the
#: chosen structure is refined at full rate afterwards).
TEST_MAX_ITER = 40
#: Ratio Fc/Fs held when the records show no Stribeck effect: the curve flat at Fs, eq. (6).
FLAT_RATIO = 1.0
#: The label of a start at a fit of another structure (see _decide_structure).
WARM_LABEL = "a fit of another structure"
#: The v_st profile of the curve-free fit's start (:func:`_vst_profile`): v_st held at these factors of
#: the records' peak |q2dot| in turn (the Stribeck drop inside, at and beyond the recorded velocities).
VST_PROFILE = tuple(float(f) for f in np.logspace(-1.0, 1.0, 5))
#: Iterations of one point of the v_st profile (a start is searched, the free fit refines it).
VST_PROFILE_ITER = 30
#: A misfit within this factor of the noise's own (0.5 per record) is "at the noise" (:func:`_base_unneeded`):
#: 10 %, where a 1 kHz record of 2000 samples at the truth scatters by sqrt(2/N) = 3 %.
AT_NOISE = 1.1
#: The label of the v_st profile's start.
PROFILE_LABEL = "the v_st profile's best point"


def _record_velocities(coarse) -> tuple[float, float]:
    """Smallest and largest of the records' peak smoothed |q2dot| [m/s]."""
    from .records import velocity

    v = [float(np.max(np.abs(velocity(e.measurement, e.sample_time)))) for e in coarse]
    return min(v), max(v)


def _factor(std: float) -> str:
    """The factor exp(1.96 std) of a log-scale 95 % interval, as text ("> 1e300" when it overflows)."""
    return f"{math.exp(1.96 * std):.3g}" if 1.96 * std < 690 else "> 1e300"


def _excited_at(current: ParameterLayout, starts, coarse, offs, abs_eps, protect) -> set:
    """The columns the records would excite at the given start (on its simulation), if any."""
    from .records import make_record

    given = next((st for st in starts if st.states is None), None)
    if given is None:
        return set()
    lay = current.rebase(given.params.replace(**{n: current.reference[n] for n in current.fixed}))
    try:
        recs = [make_record("slave", e, lay.reference, o, abs_eps) for e, o in zip(coarse, offs)]
        from .identifiability import predicted_std

        std = predicted_std(lay, recs, offs)
    except (RuntimeError, ValueError, FloatingPointError):
        return set()
    return {c.name for c, sd in zip(lay.columns, std) if sd <= UNSEEN_STD and c.name not in protect}


def _stribeck_excited(current: ParameterLayout, starts, coarse, offs, abs_eps, stribeck, structure, decisions):
    """Whether the records can see a Stribeck drop at all: the predicted intervals of Fc/Fs and v_st
    at the best data-based candidate with a drop, along its measured path.  When either would span
    more than a factor exp(1.96 UNSEEN_STD) the curve is held flat (Fc = Fs) before any solve --
    measured on the paper's 1 Hz loop (v_st = 45 m/s, the curve flat over |q2dot| < 4e-5 m/s): the
    fits with the curve free ended out of iterations or diverging, 6 s of a 14 s fit."""
    from .identifiability import predicted_std
    from .records import make_record

    if not (stribeck == "auto" and structure == "auto" and current.column("Fc/Fs") is not None
            and "v_st" in current.free):
        return current, starts
    drops = [st for st in starts if st.states is not None and not st.flat][:3]
    if not drops:
        return current, starts
    seen = []
    for st in drops:  # the candidate whose drop the records would see best
        lay = current.rebase(st.params)
        recs = [make_record("slave", e, st.params, o, abs_eps, states=X) for e, o, X in zip(coarse, offs, st.states)]
        std = dict(zip(lay.column_names, predicted_std(lay, recs, offs)))
        seen.append((max(std["Fc/Fs"], std["v_st"]), st, std))
    sd, drop, std = min(seen, key=lambda t: t[0])
    if not sd > UNSEEN_STD:
        return current, starts
    vmax = _record_velocities(coarse)[1]
    decisions.append(Decision(STRIBECK_GROUP, False,
                              f"not excited by these records: at the data-based candidate with a drop the records see best "
                              f"(Fc/Fs = {drop.params['Fc'] / drop.params['Fs']:.2g}, v_st = {drop.params['v_st']:.3g} "
                              f"m/s) the 95 % interval of Fc/Fs would span a factor {_factor(std['Fc/Fs'])} "
                              f"and of v_st {_factor(std['v_st'])} either way; held flat at Fc = Fs "
                              f"(|q2dot| <= {vmax:.3g} m/s; faster motion would show a drop)"))
    return _flat_starts(current, starts)


def _flat_starts(current: ParameterLayout, starts) -> tuple:
    """The layout and starts with the Stribeck curve held flat: the data-based candidates of a flat
    curve stay, the given start is made flat; the candidates with a drop go (their measured-path
    states carry that drop)."""
    flat = [replace(st, params=st.params.replace(Fc=st.params["Fs"]), flat=True) for st in starts
            if st.flat or st.states is None] or [replace(starts[0], flat=True)]
    return _stribeck_flat(current, current.reference), flat


def _stribeck_flat(layout: ParameterLayout, params: ParameterSet) -> ParameterLayout:
    """The layout with the Stribeck curve flat: Fc = Fs (the ratio held at 1), v_st held, eq. (6)."""
    p = params.replace(Fc=FLAT_RATIO * params["Fs"])
    fix = {n: p[n] for n in layout.fixed}
    fix["v_st"] = p["v_st"]
    free = [n for n in layout.free if n != "v_st"]
    tie = [c.parameters for c in layout.columns if c.is_sum]
    s = layout.s_of(p)
    bounds = {c.name: (p[c.name] * math.exp(lo), p[c.name] * math.exp(hi))
              for c, lo, hi in zip(layout.columns, layout.lower - s, layout.upper - s)
              if not c.is_sum and not c.is_ratio and c.name != "Fs"}
    return make_layout(p, fix, tie, bounds, free, hold_ratio="Fc" in free)


def _held(lay: ParameterLayout, name: str) -> ParameterLayout:
    """``lay`` with the single-parameter column ``name`` held at its reference value (the other
    columns and their bounds as they are: a start on a bound stays a valid start)."""
    keep = [j for j, c in enumerate(lay.columns) if c.name != name]
    return ParameterLayout(lay.model, lay.reference, tuple(lay.columns[j] for j in keep), lay.lower[keep],
                           lay.upper[keep])


def _bounded(lay: ParameterLayout, name: str, box: tuple | None) -> ParameterLayout:
    """``lay`` with column ``name`` kept inside ``box`` = (lo, hi) [its unit] as well (its reference
    moved inside first); unchanged when ``box`` is None or the column is not free."""
    c = lay.column(name)
    if box is None or c is None:
        return lay
    v = c.value(lay.reference)
    if not box[0] <= v <= box[1]:
        lay = lay.rebase(lay.reference.replace(**{name: float(np.clip(v, *box))}))
        v = c.value(lay.reference)
    j = lay.column_names.index(name)
    lower, upper = lay.lower.copy(), lay.upper.copy()
    lower[j] = max(lower[j], math.log(box[0] / v))
    upper[j] = min(upper[j], math.log(box[1] / v))
    return ParameterLayout(lay.model, lay.reference, lay.columns, lower, upper)


def _curve_flat(p: ParameterSet) -> bool:
    """Fc/Fs on 1 (within 1 %): v_st has no effect, eq. (6)."""
    return bool(p["Fc"] >= 0.99 * p["Fs"])


def _flat_over(res: FitResult | None, vmax: float) -> bool:
    """No usable curve-free fit, or one whose Stribeck curve is flat over the records (Fc/Fs on 1,
    or v_st outside the :data:`VST_PROFILE` range of the peak |q2dot| ``vmax``): the flat valley,
    where the F-test against the held curve sees F = 0 whatever the records show."""
    if res is None:
        return True
    p = res.params
    return bool(_curve_flat(p) or not VST_PROFILE[0] * vmax <= p["v_st"] <= VST_PROFILE[-1] * vmax)


def _vst_profile(start: _Start, layout_of, coarse, common, vmax: float, stages: list):
    """The start of the curve-free fit: a profile of the misfit over v_st (eq. (6)).

    The decimated fit with v_st HELD at each of :data:`VST_PROFILE` x ``vmax`` (the records' peak
    |q2dot|) in turn, Fc/Fs and the rest free, each warm from the one before (from ``start``, the
    data-based candidate with a drop, when the one before went flat: Fc/Fs on 1, where v_st has
    no effect); ``(the best point as a start, (lo, hi) the v_st bracket of its grid neighbours
    [m/s], its note, its fit when usable else None)``, or None when no point reached a feasible answer.  Without it the
    curve-free fit of a loop whose drop lies near its peak velocity slid into the flat valley (v_st
    far above or below the recorded velocities, F = 0 against the held curve) or stalled there,
    measured on convergence-study truths 1, 2, 9; the bracket keeps the free fit out of it."""
    grid = [f * vmax for f in VST_PROFILE]
    prev, pts = None, []
    for v in grid:
        src = prev if prev is not None and not _curve_flat(prev.params) else None
        p = (src.params if src is not None else start.params).replace(v_st=v)
        states = [np.asarray(X) for X in src.states] if src is not None else (
            [np.asarray(X) for X in prev.states] if prev is not None else start.states)
        lay = _held(layout_of(p), "v_st")
        r = output_error_fit(coarse, lay, states=states, max_iter=VST_PROFILE_ITER, label=f"v_st profile, "
                             f"v_st = {v:.3g} m/s held", hessian="gauss-newton", watch=("Fc/Fs",), stall=True,
                             biases=(src or start).biases, **common)
        stages += r.stages
        ok = math.isfinite(r.extra["data_cost"]) and r.extra.get("max_defect", math.inf) <= FALLBACK_DEFECT
        pts.append((r.extra["data_cost"] if ok else math.inf, v, r))
        if ok:
            prev = r
    k = int(np.argmin([c for c, _, _ in pts]))
    if not math.isfinite(pts[k][0]):
        return None
    step = grid[1] / grid[0]
    lo = grid[k - 1] if k > 0 else grid[0] / step
    hi = grid[k + 1] if k + 1 < len(grid) else grid[-1] * step
    best = pts[k][2]
    p = best.params
    note = (f"v_st profile of the curve-free fit's start (v_st held at {', '.join(f'{v:.3g}' for v in grid)} m/s, "
            f"{VST_PROFILE[0]:g}-{VST_PROFILE[-1]:g}x the peak |q2dot|; misfit "
            f"{', '.join(f'{c:.5g}' for c, _, _ in pts)}): best v_st = {pts[k][1]:.3g} m/s, Fc/Fs = "
            f"{p['Fc'] / p['Fs']:.3g}; the curve-free fits keep v_st in {lo:.3g} ... {hi:.3g} m/s (its grid "
            "neighbours: beyond them the curve is flat over the records, a valley the F-test cannot see past)")
    st = _Start(PROFILE_LABEL, p, [np.asarray(X) for X in best.states], False, "gauss-newton",
                biases=list(best.biases) or None)
    return st, (lo, hi), note, (best if _usable(best) else None)


def _profiled(res, start: _Start, layout_of, coarse, common, hessian, max_iter, label, stages, vmax, box, notes):
    """The curve-free fit ``res`` that ended flat (:func:`_flat_over`) redone from the v_st profile's
    best point (:func:`_vst_profile`), v_st kept in its bracket (set in ``box`` for the other
    curve-free fits; the profile runs once per fit).  When that free fit does not converge, the
    profile's best point stands for it (a converged fit with v_st held at a grid point: its misfit
    is an upper bound of the curve-free one's, so its F-test against the held curve is
    conservative).  The better of that and ``res`` is kept (``box`` cleared when it is ``res``)."""
    box["profiled"] = True
    prof = _vst_profile(start, layout_of, coarse, common, vmax, stages)
    if prof is None:
        notes.append("the curve-free fit ended flat over the records; a v_st profile found no feasible point")
        return res
    box["v_st"] = prof[1]
    r = _fit_from([prof[0]], layout_of, coarse, common, hessian, max_iter, label, stages, tries=1)
    got = "did not converge" if r is None else f"misfit {r.extra['data_cost']:.5g}"
    if r is None and prof[3] is not None:
        r = prof[3]
        r.extra["layout_of"] = layout_of
        got += "; the profile's best point (converged, v_st held) stands for it"
    keep = r is not None and (res is None or r.extra["data_cost"] <= res.extra["data_cost"])
    why = ("the curve-free fit " + ("did not converge" if res is None else
           f"ended flat (Fc/Fs = {res.params['Fc'] / res.params['Fs']:.3g}, v_st = {res.params['v_st']:.3g} m/s, "
           f"misfit {res.extra['data_cost']:.5g})"))
    notes.append(f"{why}; {prof[2]}; the curve-free fit from there: {got}; "
                 + ("kept" if keep else "the first one kept, v_st unbounded"))
    if not keep:
        del box["v_st"]
    return r if keep else res


def _decide_structure(current: ParameterLayout, starts, coarse, common, hessian, max_iter, stribeck,
                      structure, priors, init, decisions, stages, notes, init_name="the start value"):
    """Step (4) of :func:`fit`: the decimated fit, its structure chosen among every subset of the
    tested groups (the Stribeck curve Fc/Fs, v_st; the inertia M2) by backward elimination.

    Every subset is fitted -- the full one first, from the data-based candidates on the measured
    path; each smaller one from its own candidates and warm from the fits before it (a feasible,
    converged start), except a model without one group whose F-test the full model's quadratic
    model already puts far above the threshold (:func:`_wald_decided`) -- and then, from the full
    model, the group whose F-test against the model without it is least significant is dropped
    while it is not significant.  Measured: a light
    stage needs both groups and neither alone fits (a flat curve or the wrong M2 leaves 1e4 x
    the noise, and extending such a fit one group at a time failed); a misspecified measured
    record fitted in full slid into wrong basins (M2 in tonnes, v_st -> 1e-7 m/s) where its
    smaller models converged.  Returns ``(result, layout)`` (result None when nothing converged)."""
    from itertools import combinations

    # records not decimated (slow sampling, short records) are cheap per iteration: more of them
    it = min(max_iter, TEST_MAX_ITER if any(c.sample_time < 0.5e-3 for c in coarse) else 2 * TEST_MAX_ITER)
    vmax = _record_velocities(coarse)[1]
    S, M = STRIBECK_GROUP, "M2"
    _TRIED.clear()
    K = {S: 2, M: 1}
    groups = []
    if structure == "auto" and stribeck == "auto" and current.column("Fc/Fs") is not None and "v_st" in current.free:
        groups.append(S)
    if structure == "auto" and "M2" in current.free and "M2" not in priors:
        groups.append(M)
    flat_always = stribeck == "flat" and current.column("Fc/Fs") is not None

    box: dict = {}  # the v_st bracket of the curve-free fits, from the v_st profile

    def layout(on: frozenset):
        def of(p):
            flat = (S in groups and S not in on) or flat_always
            lay = _stribeck_flat(current, p) if flat else _bounded(current.rebase(p), "v_st", box.get("v_st"))
            return lay.restrict(["M2"]) if M in groups and M not in on else lay
        return of

    def data_starts(on: frozenset):
        """The data-based candidates that suit the structure ``on`` (M2 at its start value when held)."""
        out = []
        flat = (S in groups and S not in on) or flat_always
        for st in starts:
            if st.states is None or (flat and not st.flat) or (not flat and S in groups and st.flat):
                continue
            out.append(replace(st, params=st.params.replace(M2=init["M2"])) if (M in groups and M not in on) else st)
        return out

    def drop(p: ParameterSet) -> dict:
        """A flat start's Stribeck curve given a drop where the data-based candidates see one: from the
        flat valley the curve-free fit stays there (measured on convergence-study truth 11, loop + step
        from the loop's flat answer: Fc/Fs 0.997, v_st 4e-7 m/s)."""
        return dict(Fc=0.9 * p["Fs"], v_st=next((c.params["v_st"] for c in starts if not c.flat), vmax))

    def warm(r: FitResult, on: frozenset) -> _Start:
        ch = {}
        if M in groups and M not in on:
            ch["M2"] = init["M2"]
        if S in groups and S not in on:
            ch["Fc"] = r.params["Fs"]
        elif S in groups and r.params["Fc"] >= r.params["Fs"]:
            ch.update(drop(r.params))
        return _warm(r, WARM_LABEL, **ch)

    def given(on: frozenset):
        """The given start adapted to ``on`` (M2 at its start value when held, the curve flat when held)."""
        out = []
        for st in starts:
            if st.states is None:
                p = st.params
                if M in groups and M not in on:
                    p = p.replace(M2=init["M2"])
                if (S in groups and S not in on) or flat_always:
                    p = p.replace(Fc=p["Fs"])
                elif S in groups and p["Fc"] >= p["Fs"]:  # a fit that held the curve
                    p = p.replace(**drop(p))
                out.append(replace(st, params=p, flat=p["Fc"] >= p["Fs"]))
        return out

    given_first = starts[0].states is None  # it simulates better than the data-based candidates
    subsets = sorted((frozenset(c) for n in range(len(groups), -1, -1) for c in combinations(groups, n)),
                     key=lambda c: -len(c))
    fits: dict = {}
    decided: dict = {}  # nested structures whose F-test the full model's quadratic model decides (_wald_decided)
    warmed_from: dict = {}  # the fit each structure was first warm-started from
    for on in subsets:
        if on in decided:
            continue
        if not on and _base_unneeded(fits, subsets, K, len(coarse), decided):
            notes.append("the base model (every tested group held) not fitted: the F-tests from the full model "
                         "keep a structure without it")
            break
        best_so_far = sorted((r for r in fits.values() if r is not None), key=lambda r: r.extra["data_cost"])[:1]
        warmed = [warm(r, on) for r in best_so_far]
        if best_so_far:
            warmed_from[on] = best_so_far[0]
        # a nested model starts first from the best fit so far (adapted: a feasible point near its answer)
        ds = data_starts(on)
        cands = warmed + (given(on) if given_first else []) + ds[:2]
        tries = START_TRIES
        if not on or len(subsets) == 1:  # the smallest model: also on the simulation (a misspecified record)
            cands += [replace(st, states=None) for st in ds][:1]
            if not given_first:  # and, last, the given start
                cands += given(on)
                tries += 1
        label = "fit" if len(subsets) == 1 else ("base" if not on else " and ".join(g.split(" (")[0] for g in sorted(on))
                                                 + " fitted")
        # a start is tried after another until one ends near the noise; a nested model is only needed
        # for its misfit, so converging from a fit of another structure (next to its answer) is enough
        # -- a misspecified subset never ends near the noise
        enough = None if on == subsets[0] else (lambda r, st: r.success and st.label == WARM_LABEL)
        fits[on] = _fit_from(cands, layout(on), coarse, common, hessian, it, label, stages, tries=tries,
                             enough=enough)
        # one record only: a joint fit starts from the most exciting record's answer, whose own fit ran the
        # profile (measured on convergence-study truths 0 and 2, loop + step: the joint profile found no
        # feasible point and cost 5 solves on the longer records, 102 s against 32 s for truth 0); and a
        # record the model fits near its noise (some sane point within NEAR_NOISE_COST): on a misspecified
        # one the misfit the model cannot remove decides, not the drop (measured on the demo's piezo-dbo
        # records: the profile found no feasible point, 20-31 s each at load 8)
        near = min((r.extra["data_cost"] for r in _TRIED), default=math.inf) <= NEAR_NOISE_COST * len(coarse)
        if S in on and "profiled" not in box and len(coarse) == 1 and near and _flat_over(fits[on], vmax) and ds:
            fits[on] = _profiled(fits[on], ds[0], layout(on), coarse, common, hessian, it, label,
                                 stages, vmax, box, notes)
        # the full model's answer (after its profile) decides the F-tests that need no nested fit; not one in
        # the flat valley, where the cost is far from quadratic (measured on convergence-study truth 2's
        # loop: at the curve-free fit that ended flat, M2 = 303 kg, the prediction was F = 2.66e3; at the
        # profile's point M2 = 15.7 kg and the fitted F = -2.79)
        if on == subsets[0] and len(subsets) > 1 and fits[on] is not None and not (S in on and _flat_over(fits[on], vmax)):
            decided = _wald_decided(fits[on], on, K, init, common["offset"])
    # a larger model none of whose starts converged gets one more, from the best smaller fit (feasible;
    # freeing a group can only lower its misfit) -- so that its F-test has two converged fits to compare
    done = [r for r in fits.values() if r is not None]
    for on in subsets:
        if on in fits and fits[on] is None and done:
            base = min(done, key=lambda r: r.extra["data_cost"])
            if warmed_from.get(on) is base:  # tried from it already (measured: 47 of 190 iterations repeated)
                continue
            fits[on] = _fit_from([warm(base, on)], layout(on), coarse, common, hessian, it,
                                 ("fit" if len(subsets) == 1 else " and ".join(g.split(" (")[0] for g in sorted(on))
                                  + " fitted") if on else "base", stages)
    if not any(fits.values()):
        if not _TRIED:
            notes.append("no decimated fit converged from the data-based starts; the full-rate fit starts from "
                         "the best of them")
            return None, current
        r = min(_TRIED, key=_fallback_key)
        notes.append(f"no structure fit converged within {it} iterations; the final stage goes on from the best "
                     f"point reached ({r.stages[0]['label']}, misfit {r.extra['data_cost']:.4g}, max|defect| "
                     f"{r.extra['max_defect']:.2g})")
        lay = r.extra["layout_of"](r.params)
        decisions += _unsolved(groups, lay, init, init_name)
        return r, lay
    on, last, _ = _eliminate(fits, subsets, K, decided)
    for g in groups:
        dec = last.get(g) or _test(g, fits.get(on), fits.get(on | {g}), K[g],
                                   _extra(g, fits.get(on | {g})))[1]
        if g not in on:
            tail = (f"; held flat at Fc = Fs (no Stribeck drop seen at |q2dot| <= {vmax:.3g} m/s, where eq. (10) "
                    "then holds for any sigma1; faster motion would show one)" if g == S else
                    f"; held at {init['M2']:.6g} kg ({init_name}: freeing it does not lower the misfit beyond "
                    "noise -- the records show no other inertia; a step shows it best, or give --prior M2=MEAN:STD)")
            dec = Decision(dec.what, False, dec.detail + tail)
        else:
            dec = Decision(dec.what, True, dec.detail)
        decisions.append(dec)
    res = fits[on]
    return res, layout(on)(res.params)


def _unsolved(groups: Sequence[str], lay: ParameterLayout, init: ParameterSet, init_name: str) -> list:
    """The decisions of a structure no fit of which converged (the final stage goes on from the best point
    reached, ``lay``): each tested group as that point has it, held ones marked "no fit with it free
    converged" so that the re-tests at the answer (:func:`retest_held_inertia`) take them up -- a hold
    no test made is not the records' call (measured on a 0.2 s step of a 0.25 kg stage: M2 held at the
    paper's 2.17 kg this way, the score test at the answer F = 206 against 10.9, and K', Fc, Fs 8-100x
    off to make up for it)."""
    out = []
    for g in groups:
        if g == "M2":
            held = "M2" in lay.fixed
            value = f"held at {init['M2']:.6g} kg ({init_name})"
        else:
            held = lay.column("Fc/Fs") is None or "v_st" in lay.fixed
            value = "held flat at Fc = Fs"
        out.append(Decision(g, not held, ("no fit with it free converged; " + value) if held else
                            "fitted as the best point reached has it (no structure fit converged)"))
    return out


#: The label of the full-rate refit with a held M2 freed (:func:`retest_held_inertia`).
FREED_LABEL = "full rate, M2 freed"


def _score_f(res: FitResult, offsets, name: str = "M2", level: float = F_TEST_LEVEL) -> tuple[float, float, float, float]:
    """``(F, threshold, n_eff, step)`` of the score test of the held parameter ``name`` at ``res``:
    F = n_eff dc / (c0 - dc), dc = :func:`telemicro_id.identifiability.score_decrease`, against the
    F-test's threshold at ``level``; ``step`` the Gauss-Newton step in log ``name`` (nan: not finite)."""
    from .identifiability import score_decrease

    return _score_fs(res, [score_decrease(res, name, offsets)], level)[0]


def _score_fs(res: FitResult, decreases, level: float) -> list[tuple[float, float, float, float]]:
    """:func:`_score_f`'s ``(F, threshold, n_eff, step)`` of each score test ``(dc, step)`` of
    ``decreases`` at ``res`` (n_eff and the threshold computed once: the residuals are ``res``'s)."""
    c0 = res.extra["data_cost"]
    n_eff = effective_samples(_residuals(res))
    thr = float(f_dist.ppf(1.0 - level, 1, max(n_eff - 1.0, 1.0)))
    return [(math.nan, thr, n_eff, math.nan) if not math.isfinite(dc) else
            (n_eff * dc / max(c0 - dc, 1e-300), thr, n_eff, step) for dc, step in decreases]


def _warm_refit(prev: FitResult, lay: ParameterLayout, experiments, common: dict, hessian: str, max_iter: int,
                label: str) -> FitResult:
    """A full-rate fit of ``lay`` warm from ``prev``'s trajectories and biases (the re-tests' refits)."""
    return output_error_fit(experiments, lay, states=[np.asarray(X) for X in prev.states], max_iter=max_iter,
                            label=label, hessian=hessian, biases=prev.biases or None, **common)


#: A held M2 the full-rate records accept is moved by its score's Gauss-Newton step when that step is
#: larger than its own standard deviation (F above this) and that deviation, |step| / sqrt(F) in log M2,
#: is at most M2_STEP_MAX_STD (the records place their best M2 within a factor 1.65 at one sigma:
#: where they barely see it, the step is long and unreliable -- measured on convergence-study truth 9's
#: 1 s loop, F = 1.27: a step past x3.16 that raised its 3 Hz validation from 1.01 to 2.85x the floor)
#: (:func:`_stepped_inertia`).
M2_STEP_MIN_F = 1.0
M2_STEP_MAX_STD = 0.5


def _stepped_inertia(res: FitResult, experiments, current: ParameterLayout, common: dict, hessian: str,
                     max_iter: int, F: float, step: float, stages: list):
    """M2 held where the records accept it, moved to their best value: the one-step estimate
    M2 exp(step) from the score test's Gauss-Newton step (at most a factor :data:`M2_WALK_FACTOR`),
    the others refitted warm at full rate with M2 held there.  A value the records do not reject is
    still one they may not favour: held at the start value (the paper's 2.17 kg) with the score's F =
    9.4 against 10.8, a 1 s loop of a 1.13 kg stage validated at 1.64x the floor on a 3 Hz record, held
    at the records' side of it at 1.07x.  ``(result, text)``; the result unchanged when the step is
    below its standard deviation (F < :data:`M2_STEP_MIN_F`) or that deviation is large
    (:data:`M2_STEP_MAX_STD`), or when the refit does not lower the misfit."""
    if not (math.isfinite(step) and F >= M2_STEP_MIN_F and abs(step) / math.sqrt(F) <= M2_STEP_MAX_STD):
        return res, ""
    m = res.params["M2"] * math.exp(max(-math.log(M2_WALK_FACTOR), min(step, math.log(M2_WALK_FACTOR))))
    r = _warm_refit(res, current.rebase(res.params.replace(M2=m)), experiments, common, hessian,
                    min(max_iter, VST_PROFILE_ITER), f"full rate, M2 held at {m:.3g} kg (the score's step)")
    stages += r.stages
    if not (r.success and r.extra["data_cost"] < res.extra["data_cost"]):
        return res, (f"; the score's step to M2 = {m:.4g} kg {'ended ' + r.status if not r.success else 'fitted no better'}")
    return r, (f"; moved by the score's step to M2 = {m:.6g} kg, the records' side of {res.params['M2']:.4g} kg "
               f"(misfit {res.extra['data_cost']:.4g} -> {r.extra['data_cost']:.4g})")


#: The walk of a held M2 the full-rate records reject (:func:`retest_held_inertia`): M2 held at the
#: previous value times this factor, in the score's direction, at most M2_WALK_STEPS times (a factor
#: 100), each solve warm from the one before and at most VST_PROFILE_ITER iterations.
M2_WALK_FACTOR = math.sqrt(10.0)
M2_WALK_STEPS = 4


#: The restart of a held M2 whose walk found no value the records accept (:func:`_restarted_inertia`)
#: from the records' own equation-error estimates, M2 free, is solved with IPOPT's small initial
#: barrier parameter (``warm``): those starts lie on the measured path, at the data's misfit.  Measured
#: on a 0.2 s step of a 0.25 kg stage (the case of ``tests/test_unsolved_structure.py``), its five
#: starts at full rate, M2 bounded by 1e-6 ... 2.17 kg: with the default barrier none reached the
#: truth's basin (all diverged or ended 2-100x the misfit held at the paper's 2.17 kg), with the small
#: one, one did (misfit 0.0907 against the held 0.146, M2 0.255 kg, 31 iterations; M2 unbounded,
#: another in 53).  Those solves are chaotic: with the lower bound at 2.2e-6 kg (the layout's default
#: span) none of the five did; over four lower bounds, 3 of 20.  On the wider study's truth 9 (1 s
#: loop) a restart passes (M2 0.2707 kg, truth 0.272).
M2_RESTART_WARM = True


def _restarted_inertia(held: FitResult, experiments, current: ParameterLayout, common: dict, max_iter: int,
                       way: float, stages: list):
    """``(fit, decision)`` of the records' data-based restarts of an M2 the walk could not move to a
    value they accept: the equation-error candidates of eqs. (5)-(6) with M2 free, on the full-rate
    records (:func:`telemicro_id.equation_error.equation_error_candidates`; the regression is linear in
    M2 and the forces, so its estimates do not depend on the held value nor on the basin the held fits
    sit in), each solved at full rate with M2 free within the score's side of the rejected value (the
    score test rejected it and points that way; the layout's default span beyond it) from its path
    states with the Gauss-Newton Hessian (as :func:`telemicro_id.starts._fit_from`).  The first whose
    F-test (:func:`_test`, one parameter) against the held answer passes is the fit; none: ``(None, best
    decision)`` -- the held value stays contradicted.  Measured on that step: the walk's held fits stay
    in a basin where the stage never slides (Fs 7-38 N, truth 0.4 N), following M2 down inside it."""
    from .equation_error import equation_error_candidates, path_states

    m = held.params["M2"]
    base = current.rebase(held.params).release("M2")
    j = [c.name for c in base.columns].index("M2")
    box = (m * math.exp(base.lower[j]), m) if way < 0 else (m, m * math.exp(base.upper[j]))
    best, dec = None, None
    # only those on the side the score points to; the records smoothed once for all (path_states)
    cands = [c for c in equation_error_candidates(base, experiments, common["offset"])
             if box[0] < c.params["M2"] < box[1]]
    for c, states in zip(cands, path_states(experiments, cands)):
        lay = current.rebase(c.params).release("M2", box)
        r = output_error_fit(experiments, lay, states=states or None, max_iter=max_iter,
                             label=f"full rate, M2 free from the equation-error estimate M2 = {c.params['M2']:.3g} kg",
                             hessian="gauss-newton", warm=M2_RESTART_WARM, **common)
        stages += r.stages
        if not _usable(r) or (best is not None and r.extra["data_cost"] >= best.extra["data_cost"]):
            continue
        best = r
        won, dec = _test("M2", held, r, 1, _extra("M2", r))
        if won:
            return r, dec
    return None, dec


def retest_held_inertia(res: FitResult, experiments, current: ParameterLayout, common: dict, hessian: str,
                        max_iter: int, decisions: list, stages: list, decimated: bool = True):
    """M2 held by the decimated F-test (or because no fit with it free converged), tested again on the
    full-rate records at the full-rate answer by the score (Lagrange-multiplier) test of the held column
    (:func:`_score_f`).  When the records reject the held value (the start value: the paper's 2.17 kg),
    M2 is walked, held, by factors of :data:`M2_WALK_FACTOR` in the score's direction, each full-rate fit
    warm from the one before, until the score test stops rejecting it:

    * the score's direction turned (the misfit's minimum over M2 is bracketed): M2 is freed, bounded
      between the last two values, and refitted from the better one; it is kept free when that fit's
      F-test against the best held one passes (:func:`_test`);
    * it did not turn: the records accept that value and do not determine M2 more closely (measured on
      the convergence study's truth 2, loop + step, M2 0.133 kg: below ~0.2 kg the output barely depends
      on it; freed, M2 slid to 2.6e-6 kg in 285 iterations, 121 s, at the same misfit): held there, said so;
    * the walk ends without a value the records accept: the fit is restarted from the records' own
      equation-error estimates with M2 free on the score's side (:func:`_restarted_inertia`; the walk's
      held fits can follow M2 inside a wrong basin: measured on a 0.25 kg stage's step, a stage that
      never slides, Fs 7-38 N for 0.4 N); M2 is freed when a restart's F-test against the best held
      fit passes, otherwise held at the best one and marked as contradicted by the records
      (``extra["held_contradicted"]``).

    The decimated records hold a tenth of the samples: measured on truth 1's loop (M2 4.85 kg),
    F = 7.46 there against 10.9, M2 held at 2.17 kg and K', sigma0 4.6 sigma off.  Returns
    ``(result, layout)``; the M2 decision's detail gets the full-rate numbers."""
    k = next((j for j, d in enumerate(decisions) if d.what == "M2" and not d.fitted), None)
    if k is None or not res.success or "M2" not in res.layout.fixed:
        return res, current
    dec = decisions[k]
    if not ("F = " in dec.detail or "no fit with it free converged" in dec.detail):
        return res, current  # held as not excited, or on its bound: not the F-test's call
    offs = common["offset"]
    head = dec.detail.split("; held at ")[0]
    F, thr, n_eff, step = _score_f(res, offs)
    if not math.isfinite(F):
        return res, current
    way = math.copysign(1.0, step)
    score = (f"on the full-rate records ({n_eff:.0f} effective samples) at M2 = {res.params['M2']:.4g} kg: score "
             f"test F = {F:.3g} against {thr:.3g}")
    if F <= thr:
        tail = dec.detail[len(head):]
        stepped, moved = _stepped_inertia(res, experiments, current, common, hessian, max_iter, F, step, stages)
        if stepped is not res:
            res, tail = stepped, (" kg (the records do not determine M2 significantly: a step shows it best, or "
                                  "give --prior M2=MEAN:STD)")
        decisions[k] = Decision("M2", False, f"{head}; {score}{moved}; held at {res.params['M2']:.6g} kg"
                                + (tail.split(" kg", 1)[1] if " kg" in tail else ""))
        return res, current.rebase(res.params)
    walk = [(res, F, way)]
    for _ in range(M2_WALK_STEPS):
        prev = walk[-1][0]
        for half in (1.0, 0.5):  # a step that does not converge is tried once at half its factor
            m = prev.params["M2"] * M2_WALK_FACTOR ** (way * half)
            r = _warm_refit(prev, current.rebase(prev.params.replace(M2=m)), experiments, common, hessian,
                            min(max_iter, VST_PROFILE_ITER), f"full rate, M2 held at {m:.3g} kg")
            stages += r.stages
            if r.success:
                break
        if not r.success:
            break
        Fk, _, _, sk = _score_f(r, offs)
        wk = math.copysign(1.0, sk)
        walk.append((r, Fk, wk))
        if not (math.isfinite(Fk) and Fk > thr and wk == way):
            break
    path = ", ".join(f"{r.params['M2']:.3g} kg: F = {f:.3g}" for r, f, _ in walk[1:])
    last, F_last, w_last = walk[-1]
    said = f"{head}{' on the decimated records' if decimated else ''}; {score}; walked by factors of {M2_WALK_FACTOR:.3g} ({path})"
    if len(walk) > 1 and w_last == -way and math.isfinite(F_last):
        a, b = walk[-2][0], last
        best = min((a, b), key=lambda r: r.extra["data_cost"])
        lo, hi = sorted((a.params["M2"], b.params["M2"]))
        lay = current.rebase(best.params).release("M2", (lo, hi))
        alt = _warm_refit(best, lay, experiments, common, hessian, max_iter, FREED_LABEL)
        stages += alt.stages
        if alt.success:
            won, test = _test("M2", best, alt, 1, _extra("M2", alt))
            if won:
                decisions[k] = Decision("M2", True, f"{said}; the score turned: freed within {lo:.3g} ... "
                                        f"{hi:.3g} kg and refitted: {test.detail}")
                return alt, lay
        decisions[k] = Decision("M2", False, f"{said}; the score turned, but the refit with it free within "
                                f"{lo:.3g} ... {hi:.3g} kg {'did not pass: ' + test.detail if alt.success else 'ended ' + alt.status}; "
                                f"held at {best.params['M2']:.6g} kg")
        return best, current.rebase(best.params)
    if len(walk) > 1 and math.isfinite(F_last) and F_last <= thr:
        decisions[k] = Decision("M2", False, f"{said}; held at {last.params['M2']:.6g} kg, the first value on the walk "
                                "these records do not reject: they do not determine M2 more closely (a step or a "
                                "faster input shows the inertia, or give --prior M2=MEAN:STD)")
        return last, current.rebase(last.params)
    best = min((r for r, _, _ in walk), key=lambda r: r.extra["data_cost"])
    alt, test = _restarted_inertia(best, experiments, current, common, max_iter, way, stages)
    restart = "from the records' equation-error estimates with M2 free on the score's side"
    if alt is not None:
        decisions[k] = Decision("M2", True, f"{said}; no held value tried is accepted: restarted {restart}: "
                                f"{test.detail}")
        return alt, alt.layout.rebase(alt.params)
    said += f"; restarted {restart}: " + (test.detail if test is not None else "no restart converged")
    decisions[k] = Decision("M2", False, f"{said}; no held value tried is accepted by these records: held at "
                            f"{best.params['M2']:.6g} kg, which they contradict -- M2 is not determined and the "
                            "parameters correlated with it are biased (give --prior M2=MEAN:STD or record a step)")
    best.extra["held_contradicted"] = ["M2"]
    return best, current.rebase(best.params)


#: Fraction of the stage's impedance below which its inertia is unseen (:func:`inertia_floor`).
INERTIA_UNSEEN = 1e-3
#: A free M2 has slid when a full-rate solve stalled (``output_error_fit(stall=True)``: ten iterations
#: lowered the misfit by less than the noise can tell) with M2 this factor below the stage's start
#: (:func:`bound_slid_inertia`): a decade in log M2 at an unchanged misfit is a direction the records
#: do not see, not an approach to a minimum.
M2_SLID_FACTOR = 10.0


#: A fit bounded at :func:`inertia_floor` that ends within this factor of it ended on the bound: the statistical
#: stop (``STAT_TOL``) ends near an active bound, not on it (measured on a 0.25 kg stage's 1 Hz loop: 1.018x).
M2_AT_FLOOR = 1.1


def inertia_floor(p: ParameterSet, experiments) -> float:
    """Smallest M2 [kg] a record sampled at Ts can tell from a smaller one, eq. (5).

    The inertia term M2 s^2 of eq. (5) against the rest of the stage's impedance K + B s (K = K2 +
    sigma0, B = B2 + sigma1 + sigma2, the LuGre terms of eq. (6) linearised in presliding) at the fastest
    frequency a record carries, its Nyquist pi/Ts: below ``INERTIA_UNSEEN`` of it at every frequency the
    records hold, so a smaller M2 fits them as well (measured on a 0.25 kg stage with 2e4 N s/m of
    bristle damping, its 1 Hz loop, M2 held and the rest fitted: misfit 0.497176 at 0.05 kg, 0.497228
    at 0.25 kg, 2 N dcost = 2.1, under the noise's 10.8)."""
    Ts = min(e.sample_time for e in experiments)
    w = math.pi / Ts
    K = p["K2"] + p["sigma0"]
    B = p["B2"] + p["sigma1"] + p["sigma2"]
    return INERTIA_UNSEEN * math.hypot(K, B * w) / w ** 2


def slide_guarded(current: ParameterLayout, bounds: Mapping) -> bool:
    """Whether the full-rate solve of a slave fit watches a free M2 for a slide (:func:`bound_slid_inertia`):
    M2 free and no ``--bound M2`` of the user's (which is then the floor)."""
    return current.model == "slave" and "M2" in current.free and "M2" not in bounds


def inertia_slid(res: FitResult, m_start: float) -> bool:
    """Whether a full-rate solve watched for a stall (``output_error_fit(stall=True)``) stopped with M2 slid:
    stalled, M2 :data:`M2_SLID_FACTOR` below the stage's start ``m_start``."""
    return res.status == "Stopped_Stalled" and res.params["M2"] < m_start / M2_SLID_FACTOR


def bound_slid_inertia(res: FitResult, m_start: float, experiments, current: ParameterLayout, common: dict,
                       hessian: str, max_iter: int, decisions: list, stages: list):
    """A full-rate solve with M2 free that stalled with M2 slid (:func:`inertia_slid`), gone on with M2 bounded.

    The records do not see M2 below some value: a light stage damped mostly by its bristles, whose inertial
    lag M2/B is a fraction of a sample, fits them as well at any smaller M2, and IPOPT slides on in log M2
    with no end (measured on a 0.25 kg, 2e4 N s/m stage's 1 Hz loop: 300 iterations, 60 s CPU, M2 5e-4 kg and
    still falling).  The solve goes on from the stall's trajectories with M2 bounded below at
    :func:`inertia_floor`, and the M2 decision says that the records bound M2 from above only.

    Only a solve that slid gets the bound, so fits where M2 does not slide keep their barrier path
    (measured: a floor in every fit moved the demo's piezo-dbo decimated stage from 2.7 s to 204 s).
    Returns ``(result, layout)``."""
    m = res.params["M2"]
    base = current.rebase(res.params)
    floor = inertia_floor(res.params, experiments)
    lay = _bounded(base, "M2", (floor, math.inf))
    # on from the stall's trajectories with IPOPT's small initial barrier: the point is at the data's misfit
    r = output_error_fit(experiments, lay, states=[np.asarray(X) for X in res.states], biases=res.biases or None,
                         max_iter=max_iter, hessian=hessian, label=f"full rate, M2 bounded below at {floor:.3g} kg "
                         "(it slid)", warm=True, **common)
    stages += r.stages
    said = (f"on the full-rate records M2 slid from {m_start:.4g} to {m:.3g} kg while the misfit fell by less "
            f"than the noise can tell ({STALL_ITERATIONS} iterations): bounded below at {floor:.3g} kg, the "
            f"floor of what the records' sampling can see (there M2 s^2 is {INERTIA_UNSEEN:g} of the stage's "
            f"impedance K2 + sigma0 + (B2 + sigma1 + sigma2) s at the Nyquist frequency, eq. (5))")
    if r.success and r.params["M2"] <= M2_AT_FLOOR * floor:
        said += (f"; it ended there ({r.params['M2']:.3g} kg): the records bound M2 from above only, its "
                 "interval is one-sided (a step shows the inertia)")
    elif r.success:
        said += f"; it ended above it, at {r.params['M2']:.4g} kg"
    k = next((j for j, d in enumerate(decisions) if d.what == "M2"), None)
    dec = Decision("M2", True, said if k is None else f"{decisions[k].detail.split('; fitted M2 = ')[0]}; {said}")
    if k is None:
        decisions.append(dec)
    else:
        decisions[k] = dec
    return r, lay


#: The Stribeck velocities at which a flat curve is tested again on the full-rate records
#: (:func:`retest_flat_curve`), as factors of the records' largest |q2dot|: half-decades over the
#: range where a drop changes the output (far below it the curve is a lower Fs, above it a
#: v^2 term that 3 x already shows); the same velocities are the points of its full-rate v_st profile.
VST_SCORE_FACTORS = (0.03, 0.1, 0.3, 1.0, 3.0)
#: The label of the full-rate refit with the flat curve freed (:func:`retest_flat_curve`).
FREED_CURVE_LABEL = "full rate, Stribeck curve freed"
#: The level of the set of Stribeck curves the records do not reject (:func:`_curve_profile`): the
#: profile-likelihood 95 % set over v_st, whose spread widens the reported intervals.
PROFILE_SET_LEVEL = 0.05


def _curve_profile(res: FitResult, lay_of, scores: Sequence[tuple[float, float]], experiments, common: dict,
                   hessian: str, stages: list):
    """The full-rate profile of the misfit over v_st (eq. (6)): the fit with v_st HELD at each velocity
    of ``scores`` (``(v_st, step)``: the score tests of :func:`retest_flat_curve` at
    :data:`VST_SCORE_FACTORS` x the records' peak |q2dot|, their Gauss-Newton steps in log Fc) in turn,
    Fc/Fs from the score's step there and the rest free, each warm from the flat answer ``res`` (at most
    :data:`VST_PROFILE_ITER` iterations).  A held v_st cannot slide to a degenerate curve, as the one
    free refit did (measured on the wider set's truth 5: v_st -> 8.8e-8 m/s at the flat curve's
    misfit).  ``[(v_st, result)]`` of the converged points."""
    pts = []
    for v, step in scores:
        ratio = min(max(math.exp(step), 0.3), 0.95) if math.isfinite(step) and step < 0 else 0.95
        lay = _held(lay_of(res.params.replace(v_st=v, Fc=res.params["Fs"] * ratio)), "v_st")
        r = _warm_refit(res, lay, experiments, common, hessian, VST_PROFILE_ITER,
                        f"full rate, v_st profile, v_st = {v:.3g} m/s held")
        stages += r.stages
        if r.success and math.isfinite(r.extra["data_cost"]):
            pts.append((v, r))
    return pts


def _accepted(points: Sequence[FitResult]) -> list[FitResult]:
    """The fits among ``points`` (Stribeck curves of a profile, the flat one) whose misfit the records do
    not reject against the best of them: F = n_eff (c - c_min) / c_min at most the F(1, n_eff) quantile
    at 1 - :data:`PROFILE_SET_LEVEL` (the profile-likelihood 95 % set)."""
    best = min(points, key=lambda r: r.extra["data_cost"])
    c0 = best.extra["data_cost"]
    n_eff = effective_samples(_residuals(best))
    thr = float(f_dist.ppf(1.0 - PROFILE_SET_LEVEL, 1, max(n_eff - 1.0, 1.0)))
    return [r for r in points if n_eff * (r.extra["data_cost"] - c0) / c0 <= thr]


def _spread(res: FitResult, accepted: Sequence[ParameterSet]) -> dict:
    """``{column or parameter: [down, up]}``, the log-distances (down <= 0 <= up) from ``res`` to the
    lowest and highest value over the curves the records accept (``accepted``: the parameters of the fits
    :func:`_accepted` keeps, or of a profile set's interpolated end, :func:`_crossing`), for the report
    (``extra["curve_spread"]``): an interval is widened to cover them all
    (:func:`telemicro_id.identifiability.analyse`).  The Gauss-Newton interval at one point of the
    depth - v_st valley is local; along it the curve's depth and v_st trade, and the parameters
    correlated with the drop (B2+sigma2 absorbs its curvature) move with them: measured on the wider
    set's truth 5 (a 10 % drop at 2.1x the loop's peak |q2dot|), B2+sigma2 4.0 sigma off its interval at
    the flat curve.  A flat curve among them has no v_st: v_st is then not determined (up = inf)."""
    def values(p):
        out = {n: p[n] for n in p.names}
        out["Fc/Fs"] = p["Fc"] / p["Fs"]
        for c in res.layout.columns:
            out[c.name] = c.value(p)
        if _curve_flat(p):
            out["v_st"] = math.inf
        return out

    here, out = values(res.params), {}
    if _curve_flat(res.params):
        del here["v_st"]
    others = [values(r) for r in accepted]
    for n, v0 in here.items():
        vals = [o[n] for o in others if n in o]
        if not vals or not v0 > 0 or not all(v > 0 for v in vals):
            continue
        down, up = min(0.0, math.log(min(vals) / v0)), max(0.0, math.log(max(vals) / v0))
        if down < 0 or up > 0:
            out[n] = [down, up]
    return out


def retest_flat_curve(res: FitResult, experiments, current: ParameterLayout, curve: ParameterLayout,
                      common: dict, hessian: str, max_iter: int, decisions: list, stages: list):
    """The Stribeck curve held flat by the decimated F-test, tested again on the full-rate records at
    the full-rate answer: the score test of a drop, Fc below Fs (only that way: eq. (6)), at each v_st
    of :data:`VST_SCORE_FACTORS` times the records' largest |q2dot| (v_st acts only once Fc < Fs, so
    it is scanned, each test at the level divided by the number of velocities).  When a drop is
    significant, the curve (``curve``: the layout before the structure was decided, M2 held as
    decided) is profiled over those velocities (:func:`_curve_profile`), the best point refined with
    v_st free within its grid neighbours (kept when it converges inside them and fits better), and
    that is kept when its F-test against the flat answer passes (:func:`_test`, 2 parameters).  The
    curves the records do not reject (:func:`_accepted`, the flat one among them) go to the report as
    ``extra["curve_spread"]`` (:func:`_spread`).  The decimated records hold a tenth of the samples
    (:func:`retest_held_inertia` for M2).  Returns ``(result, layout)``."""
    k = next((j for j, d in enumerate(decisions) if d.what == STRIBECK_GROUP and not d.fitted), None)
    if k is None or not res.success or curve.column("Fc/Fs") is None or "v_st" not in curve.free:
        return res, current
    dec = decisions[k]
    if not ("F = " in dec.detail or "no fit with it free converged" in dec.detail):
        return res, current  # held as not excited: not the F-test's call
    from .identifiability import score_decreases

    vmax = _record_velocities(experiments)[1]
    # the score of log Fc with Fs held, at each v_st (on a flat curve v_st does not act: the same
    # trajectories, so the five tests share all but the Fc and Fs columns); only a drop counts (Fc <= Fs,
    # eq. (6))
    vs = [f * vmax for f in VST_SCORE_FACTORS]
    scored = _score_fs(res, score_decreases(res, "Fc", [{"v_st": v} for v in vs], common["offset"]),
                       F_TEST_LEVEL / len(VST_SCORE_FACTORS))
    tests = [(F if math.isfinite(F) and step < 0 else 0.0, v, step) for v, (F, _, _, step) in zip(vs, scored)]
    thr, n_eff = scored[0][1], scored[0][2]
    F, v, step = max(tests)
    head, _, tail = dec.detail.partition("; held flat")
    score = (f"on the full-rate records ({n_eff:.0f} effective samples) the score test of a drop below Fs at "
             f"v_st = {VST_SCORE_FACTORS[0] * vmax:.3g} ... {VST_SCORE_FACTORS[-1] * vmax:.3g} m/s: largest F = "
             f"{F:.3g} (v_st = {v:.3g} m/s) against {thr:.3g}")
    if F <= thr:
        decisions[k] = Decision(STRIBECK_GROUP, False, f"{head}; {score}" + (f"; held flat{tail}" if tail else ""))
        return res, current

    def lay_of(p):
        lay = curve.rebase(p)
        return lay.restrict(["M2"]) if "M2" in current.fixed and "M2" not in lay.fixed else lay

    pts = _curve_profile(res, lay_of, [(u, st) for _, u, st in tests], experiments, common, hessian, stages)
    if not pts:
        decisions[k] = Decision(STRIBECK_GROUP, False, f"{head}; {score}, but no fit of the full-rate v_st profile "
                                "converged" + (f"; held flat{tail}" if tail else ""))
        return res, current
    j = min(range(len(pts)), key=lambda i: pts[i][1].extra["data_cost"])
    best = pts[j][1]
    grid = [f * vmax for f in VST_SCORE_FACTORS]
    g = grid.index(pts[j][0])
    box = (grid[g - 1] if g > 0 else grid[0] / 3.0, grid[g + 1] if g + 1 < len(grid) else grid[-1] * 3.0)
    misfits = ", ".join(f"{r.extra['data_cost']:.7g} at {u:.3g}" for u, r in pts)
    profile = (f"the full-rate v_st profile (v_st held; misfit {misfits} m/s): best v_st = {pts[j][0]:.3g} m/s, Fc/Fs = {best.params['Fc'] / best.params['Fs']:.3g}")
    # v_st freed within the best point's grid neighbours: a held grid point may leave misfit on the table
    free = _warm_refit(best, _bounded(lay_of(best.params), "v_st", box), experiments, common, hessian,
                       min(max_iter, 2 * VST_PROFILE_ITER), FREED_CURVE_LABEL)
    stages += free.stages
    inside = free.success and not _at_bound(free, GROUP_COLUMNS[STRIBECK_GROUP])
    if inside and free.extra["data_cost"] <= best.extra["data_cost"]:
        alt, alt_lay, how = free, _bounded(lay_of(free.params), "v_st", box), (
            f"; v_st freed within {box[0]:.3g} ... {box[1]:.3g} m/s: {free.params['v_st']:.3g} m/s")
    else:
        alt, alt_lay = best, _held(lay_of(best.params), "v_st")
        how = (f"; v_st freed within {box[0]:.3g} ... {box[1]:.3g} m/s " + (
            f"ended {free.status}" if not free.success else f"ended at {free.params['v_st']:.3g} m/s, Fc/Fs = "
            f"{free.params['Fc'] / free.params['Fs']:.3g}" + ("" if inside else " (on a bound)")
            + f", misfit {free.extra['data_cost']:.7g}")
            + f": held at the profile's {pts[j][0]:.3g} m/s")
    won, test = _test(STRIBECK_GROUP, res, alt, 2, _extra(STRIBECK_GROUP, alt))
    # the curves the records do not reject, among every converged fit of this re-test (a free fit on
    # its box's bound too: it is a curve they accept, only not an interior optimum)
    accepted = _accepted([res] + [r for _, r in pts] + ([free] if free.success else []))
    chosen = alt if won else res
    spread = _spread(chosen, [r.params for r in accepted if r is not chosen])
    kinds = ", ".join("the flat one" if r is res else f"v_st = {r.params['v_st']:.3g} m/s (Fc/Fs = "
                      f"{r.params['Fc'] / r.params['Fs']:.3g})" for r in accepted)
    told = (f"; the curves these records do not reject (misfit within the {100 * (1 - PROFILE_SET_LEVEL):.0f} % "
            f"profile set): {kinds}" + ("; the intervals cover them all" if spread else ""))
    if spread:
        chosen.extra["curve_spread"] = spread
        told += _response_spread(chosen, [r.params for r in accepted])
    if won:
        decisions[k] = Decision(STRIBECK_GROUP, True, f"{head} on the decimated records; {score}: {profile}{how}; "
                                f"refitted at full rate: {test.detail}{told}")
        return alt, alt_lay
    decisions[k] = Decision(STRIBECK_GROUP, False, f"{head}; {score}; {profile}{how}, but it did not pass: "
                            f"{test.detail}{told}" + (f"; held flat{tail}" if tail else ""))
    return res, current


#: A nested structure is not fitted when the quadratic model at the full model's answer predicts its F
#: statistic above this many times the F-test's threshold (:func:`_wald_decided`).  The prediction is the
#: Wald counterpart of the likelihood-ratio F-test: the same statistic to second order near the null, and
#: measured below the likelihood-ratio one far from it (the light rig's 2 s loop, benchmarks/bench_fit.py:
#: M2 held at 2.17 kg, predicted F = 1.65e3, fitted 1.74e4 against 10.9).
WALD_MARGIN = 100.0


def _wald_decided(full: FitResult, on: frozenset, K: dict, init: ParameterSet, offsets) -> dict:
    """``{structure without g: Decision(g, fitted)}`` for each group ``g`` of the converged full model
    whose F-test against the model without it the Gauss-Newton quadratic model at ``full`` predicts
    above :data:`WALD_MARGIN` x the threshold (:func:`_wald`): that nested fit is not needed -- its only
    role is the F-test, which keeps ``g`` whenever the nested fit ends above the threshold's misfit or
    does not converge.  Measured on the light rig's 2 s loop: the two "M2 alone" fits (the curve held
    flat: diverging and stalled, 36 iterations) and the "Stribeck curve alone" one (5 iterations),
    1.2 s of a 3.3 s fit.  A group whose estimate ends on its bound is left to the fits (:func:`_test`)."""
    if not full.success:
        return {}
    groups = [g for g in sorted(on) if not _at_bound(full, GROUP_COLUMNS.get(g, ()))]
    out = {}
    for g, (F, thr, n_eff) in zip(groups, _wald(groups, full, K, init, offsets)):
        if math.isfinite(F) and F > WALD_MARGIN * thr:
            out[on - {g}] = Decision(g, True, f"F = {F:.3g} against {thr:.3g} at level {F_TEST_LEVEL:g} (predicted "
                                     f"at the fit with it free by the quadratic model, misfit {full.extra['data_cost']:.4g}, "
                                     f"{n_eff:.0f} effective samples: above {WALD_MARGIN:g}x the threshold, the fit with "
                                     f"it held not needed){_extra(g, full)}")
    return out


def _wald(groups: Sequence[str], alt: FitResult, K: dict, init: ParameterSet, offsets) -> list[tuple]:
    """``[(F, threshold, n_eff)]`` per group: the F statistic of the model without it against ``alt`` that
    the Gauss-Newton quadratic model at ``alt`` predicts (:func:`telemicro_id.identifiability.wald_increase`:
    the curve flat, Fc/Fs = 1; M2 at its start value), in the F-test's form and with its threshold."""
    from .identifiability import wald_increase

    if not groups:
        return []
    nulls = [{"Fc/Fs": FLAT_RATIO} if g == STRIBECK_GROUP else {"M2": init["M2"]} for g in groups]
    c1 = alt.extra["data_cost"]
    n_eff = effective_samples(_residuals(alt))
    out = []
    for g, dc in zip(groups, wald_increase(alt, nulls, offsets)):
        thr = float(f_dist.ppf(1.0 - F_TEST_LEVEL, K[g], max(n_eff - K[g], 1.0)))
        out.append((n_eff * dc / (K[g] * c1), thr, n_eff))
    return out


def _eliminate(fits: dict, subsets, K: dict, decided: Mapping | None = None) -> tuple:
    """Backward elimination from the best-fitting largest model that converged: the group whose F-test
    against the model without it is least significant is dropped while it is not significant (a test
    in ``decided``, ``{smaller structure: Decision}`` from :func:`_wald_decided`, is taken as it is).
    ``(the structure kept, the last decision of each group tested, the subsets whose fits were consulted)``."""
    decided = decided or {}
    on = max((o for o in subsets if fits.get(o) is not None), key=lambda o: (len(o), -fits[o].extra["data_cost"]))
    last: dict = {}
    seen = {on}
    while on:
        tests = {}
        for g in on:
            smaller = on - {g}
            seen.add(smaller)
            win, dec = ((True, decided[smaller]) if smaller in decided
                        else _test(g, fits.get(smaller), fits[on], K[g], _extra(g, fits[on])))
            F = _f_of(dec)
            tests[g] = (win, dec, F)
            last[g] = dec
        weakest = min(on, key=lambda g: tests[g][2])
        if tests[weakest][0] or fits.get(on - {weakest}) is None:
            break
        on = on - {weakest}
    return on, last, seen


def _base_unneeded(fits: dict, subsets, K: dict, n_records: int, decided: Mapping | None = None) -> bool:
    """The fit of the smallest structure (``subsets[-1]``, every tested group held) cannot change the
    answer: the elimination from the full model keeps a structure without consulting it, and the
    retry of a larger structure that did not converge (from the best fit so far) cannot start from it
    -- every larger one converged, or the best fit so far is at the noise (misfit within
    :data:`AT_NOISE` of what white noise alone leaves, 0.5 per record), below which a nested model's
    fit does not go.  Measured on the light rig's 2 s loop (benchmarks/bench_fit.py): its 4 starts
    took 97 of the 149 decimated iterations and ended 7500x above the full model's misfit."""
    if len(subsets) < 3:
        return False
    decided = decided or {}
    done = [fits[o] for o in subsets[:-1] if fits.get(o) is not None]
    if not done:
        return False
    at_noise = min(r.extra["data_cost"] for r in done) <= AT_NOISE * 0.5 * n_records
    if not (at_noise or len(done) + sum(o in decided for o in subsets[:-1]) == len(subsets) - 1):
        return False
    on, _, seen = _eliminate(fits, subsets[:-1], K, decided)
    return bool(on) and subsets[-1] not in seen


def _test(name: str, null: FitResult | None, alt: FitResult | None, k: int, extra: str = ""):
    """F-test of two decimated fits: (the alternative wins, Decision)."""
    if alt is None:
        return False, Decision(name, False, "no fit with it free converged")
    if null is None:
        return True, Decision(name, True, "no fit with it held converged")
    c0, c1 = null.extra["data_cost"], alt.extra["data_cost"]
    n_eff = effective_samples(_residuals(alt))
    F, thr, sig = f_test(c0, c1, k, n_eff)
    detail = (f"F = {F:.3g} against {thr:.3g} at level {F_TEST_LEVEL:g} (misfit {c0:.4g} held, {c1:.4g} free; "
              f"{n_eff:.0f} effective samples){extra}")
    edge = _at_bound(alt, GROUP_COLUMNS.get(name, ()))
    if sig and edge:
        # an estimate on a bound is no interior optimum: the test's distribution does not apply, and a
        # model that needs it there is misspecified, not identified (measured on a measured loop:
        # Fc/Fs ran to 1e-3 and M2 to 583 kg for a 13 % lower misfit, and broke eq. (10) by 9e6 N s/m)
        return False, Decision(name, False, detail + f"; but {', '.join(edge)} ended on its bound: not kept")
    return sig, Decision(name, sig, detail)


#: The columns of each tested group (their estimates must be interior for the group to be kept).
GROUP_COLUMNS = {STRIBECK_GROUP: ("Fc/Fs", "v_st"), "M2": ("M2",)}


def _at_bound(res: FitResult, columns: Sequence[str]) -> list[str]:
    """The ``columns`` of a fit whose answer lies on a bound of its layout (within 1 % in log: the
    statistical stop ends near an active bound, not on it)."""
    lay = res.layout
    out = []
    for j, c in enumerate(lay.columns):
        if c.name in columns and (res.s[j] <= lay.lower[j] + 1e-2 or res.s[j] >= lay.upper[j] - 1e-2):
            v = c.value(res.params)
            out.append(f"{c.name} = {v:.3g}")
    return out


def _extra(group: str, r: FitResult | None) -> str:
    """The fitted values of a tested group, for its decision's note."""
    if r is None:
        return ""
    if group == "M2":
        return f"; fitted M2 = {r.params['M2']:.4g} kg"
    return f"; fitted Fc/Fs = {r.params['Fc'] / r.params['Fs']:.3g}, v_st = {r.params['v_st']:.3g} m/s"


def _f_of(dec) -> float:
    """The F statistic of a decision (inf when the smaller model did not converge, 0 when the larger did not)."""
    if "F = " in dec.detail:
        return float(dec.detail.split("F = ")[1].split()[0])
    return math.inf if dec.fitted else 0.0


#: The profile of a fitted Stribeck curve (:func:`profile_fitted_curve`) steps out from the answer, each
#: way, by the Gauss-Newton 95 % half-width of log v_st at most this many times (a factor e^(3 x 1.96 std)).
CURVE_PROFILE_STEPS = 3


def _log_vst_std(res: FitResult, offsets) -> float:
    """The Gauss-Newton standard deviation of log v_st at the converged fit ``res`` (the others and each
    record's initial states and offset estimated along; :func:`telemicro_id.identifiability.predicted_std`
    on its own trajectories); nan when its sensitivities are not finite."""
    from .identifiability import _records, predicted_std

    lay = res.layout.rebase(res.params)
    try:
        std = predicted_std(lay, _records(res, offsets), offsets)
    except FloatingPointError:
        return math.nan
    return float(std[lay.column_names.index("v_st")])


def _crossing(a: FitResult, b: FitResult, Fa: float, Fb: float, thr: float) -> ParameterSet:
    """The end of the profile set between the fit ``a`` the records accept (F = ``Fa`` <= ``thr``) and the
    next one out ``b`` they reject (``Fb`` > ``thr``): every positive parameter interpolated in log, at the
    v_st where sqrt(F), linear in log v_st on a quadratic profile, reaches sqrt(thr).  Without it the
    profile set's end is the last accepted step, up to one step inside the set (measured on the 2 s loop
    of :func:`profile_fitted_curve`: F = 2.15 at 8.19e-5 m/s, 4.06 at 9.88e-5 m/s, Fc 1.15 N there
    against the crossing's 1.03 N)."""
    ra, rb = math.sqrt(max(Fa, 0.0)), math.sqrt(Fb)
    t = (math.sqrt(thr) - ra) / (rb - ra)
    pa, pb = a.params, b.params
    return pa.replace(**{n: pa[n] * (pb[n] / pa[n]) ** t for n in pa.names if pa[n] > 0 and pb[n] > 0})


def _profile_side(res: FitResult, way: float, h: float, experiments, common: dict, hessian: str,
                  n_eff: float, thr: float, stages: list) -> tuple[list, ParameterSet | None]:
    """One side (``way`` = +-1) of :func:`profile_fitted_curve`'s profile: v_st held at v exp(way k h),
    k = 1 ... :data:`CURVE_PROFILE_STEPS` (within the layout's bounds of v_st), the rest free, each fit
    warm from the one before, until the misfit's F against ``res`` passes ``thr``; when that happens past
    the first step, once more at the crossing interpolated linearly in sqrt(F) over log v_st (a quadratic
    profile is linear there), and the set's end interpolated on the last bracket (:func:`_crossing`).
    ``(the converged fits in order, that end or None)``."""
    lay0 = res.layout
    j = lay0.column_names.index("v_st")
    v0 = res.params["v_st"]
    lo, hi = v0 * math.exp(lay0.lower[j] - res.s[j]), v0 * math.exp(lay0.upper[j] - res.s[j])
    c0 = res.extra["data_cost"]

    def held_at(prev: FitResult, v: float) -> FitResult | None:
        lay = _held(lay0.rebase(prev.params.replace(v_st=v)), "v_st")
        r = _warm_refit(prev, lay, experiments, common, hessian, VST_PROFILE_ITER,
                        f"full rate, profile of the fitted curve, v_st = {v:.3g} m/s held")
        stages.extend(r.stages)
        # a flat curve has no v_st: the set's end on this side is not found (the spread says so)
        return r if r.success and math.isfinite(r.extra["data_cost"]) and not _curve_flat(r.params) else None

    def F(r: FitResult) -> float:
        return n_eff * (r.extra["data_cost"] - c0) / c0

    pts, prev = [], res
    for k in range(1, CURVE_PROFILE_STEPS + 1):
        v = v0 * math.exp(way * k * h)
        r = held_at(prev, v) if lo < v < hi else None
        if r is None:
            return pts, None
        pts.append(r)
        if F(r) <= thr:
            prev = r
            continue
        if k > 1:
            u = _crossing(prev, r, F(prev), F(r), thr)["v_st"]
            m = held_at(prev, u)
            if m is not None:
                pts.append(m)
                prev, r = (m, r) if F(m) <= thr else (prev, m)
        return pts, _crossing(prev, r, F(prev), F(r), thr)
    return pts, None


def profile_fitted_curve(res: FitResult, experiments, common: dict, hessian: str, decisions: list, stages: list):
    """The intervals of a Stribeck curve the F-test fitted, checked against the full-rate profile of the
    misfit over v_st (eq. (6)).  The report's Gauss-Newton interval is the profile's quadratic model:
    at its 95 % ends, v_st exp(+-1.96 std), the profile (v_st held, the rest refitted) would pass the
    F(1, n_eff) quantile at 1 - :data:`PROFILE_SET_LEVEL` there if the model held.  Where it does not
    (the misfit flatter along the depth - v_st valley than the quadratic model predicts), the profile is
    stepped on by that half-width (:func:`_profile_side`) until it does, and the fits the records do not
    reject (:func:`_accepted`) and the set's interpolated ends (:func:`_crossing`) go to the report as
    ``extra["curve_spread"]`` (:func:`_spread`), which widens every interval to their union with it
    (``extra["curve_spread_union"]``), and their outputs to the response check (:func:`_response_spread`).  Measured on a 2 s, 1 Hz loop of a 0.5 kg stage with a drop
    Fc/Fs = 0.667 at v_st = 2.2x the loop's peak |q2dot| (docs/identification.md, "A fitted curve the
    loop does not place"): the answer (v_st 6.07e-5 m/s, Fc 1.28 N) had Fc 4.9 std from the truth's 1.0 N;
    the profile at v_st 8.7e-5 m/s, 1.26 std out, gave F = 2.8 against 3.84, at 1e-4 m/s F = 4.2 with Fc
    1.00 N, and its curves validate at 0.05-0.5 % on a 3 Hz record: the loop does not place the curve.
    Skipped when v_st's local 95 % interval is within +-:data:`~telemicro_id.identifiability.REL_HALF_WIDTH`
    (a curve the records place: the quadratic model spans little of the valley).  Returns ``res`` (its
    decision's note gets the profile's numbers)."""
    from .identifiability import REL_HALF_WIDTH, Z95

    k = next((i for i, d in enumerate(decisions) if d.what == STRIBECK_GROUP and d.fitted), None)
    lay = res.layout
    if (k is None or not res.success or res.extra.get("curve_spread") or lay.column("Fc/Fs") is None
            or "v_st" not in lay.column_names or _curve_flat(res.params)):
        return res
    sd = _log_vst_std(res, common["offset"])
    if not (math.isfinite(sd) and Z95 * sd > REL_HALF_WIDTH):
        return res
    n_eff = effective_samples(_residuals(res))
    thr = float(f_dist.ppf(1.0 - PROFILE_SET_LEVEL, 1, max(n_eff - 1.0, 1.0)))
    h = math.sqrt(thr) * sd
    sides = [_profile_side(res, way, h, experiments, common, hessian, n_eff, thr, stages) for way in (-1.0, 1.0)]
    pts = [r for side, _ in sides for r in side]
    if not pts:
        return res
    accepted = _accepted([res] + pts)
    ends = [end for _, end in sides if end is not None]
    spread = _spread(res, [r.params for r in accepted if r is not res] + ends)
    c0 = res.extra["data_cost"]
    misfits = ", ".join(f"F = {n_eff * (r.extra['data_cost'] - c0) / c0:.3g} at {r.params['v_st']:.3g} m/s "
                        f"(Fc/Fs {r.params['Fc'] / r.params['Fs']:.3g})" for r in sorted(pts, key=lambda r: r.params["v_st"]))
    told = (f"; the full-rate profile over v_st (v_st held, steps of the local 95 % half-width {h:.3g} in log; "
            f"{n_eff:.0f} effective samples, against {thr:.3g} at level {PROFILE_SET_LEVEL:g}): {misfits}")
    if spread:
        ps = [r.params for r in accepted] + ends
        told += ("; the curves these records do not reject (the profile set's ends interpolated in sqrt(F)) reach v_st = "
                 f"{min(p['v_st'] for p in ps):.3g} ... {max(p['v_st'] for p in ps):.3g} m/s, Fc/Fs = "
                 f"{min(p['Fc'] / p['Fs'] for p in ps):.3g} ... {max(p['Fc'] / p['Fs'] for p in ps):.3g}: the intervals "
                 "cover them all")
        res.extra.update(curve_spread=spread, curve_spread_union=True)
        told += _response_spread(res, ps)
    d = decisions[k]
    decisions[k] = Decision(d.what, d.fitted, d.detail + told)
    return res


def _response_spread(res: FitResult, curves: Sequence[ParameterSet]) -> str:
    """The largest rms difference between ``res``'s output and each of ``curves``' (the Stribeck curves the
    records do not reject) on the response check's input (:func:`telemicro_id.identifiability.validation_experiment`,
    simulated from rest), set as ``res.extra["curve_response_rms"]`` for that check: curves the records
    cannot tell apart may still answer another input differently -- measured on the 2 s loop of
    :func:`profile_fitted_curve`, whose set's curves validate at 0.05-0.45 % on a 3 Hz record (the truth
    0.047 %) while the local prediction of the response's std was 2.2x the noise.  Its text for the note."""
    from .identifiability import validation_experiment
    from .simulate import simulate_experiment

    exp = validation_experiment(res)
    if exp is None or not curves:
        return ""
    with np.errstate(all="ignore"):
        y0 = simulate_experiment(res.params, exp)
        d = [float(np.sqrt(np.mean((simulate_experiment(p, exp) - y0) ** 2))) for p in curves]
    worst = max(d) if all(math.isfinite(x) for x in d) else math.inf
    res.extra["curve_response_rms"] = worst
    return f"; their outputs on a {exp.name} input differ from the answer's by up to {worst:.3g} rms"
