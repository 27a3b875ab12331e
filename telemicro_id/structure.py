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
it held are tested again on the full records, and a fitted curve the records place only loosely is
profiled: :mod:`telemicro_id.stribeck_curve` (score tests of a drop over the records' velocities, a
full-rate profile over v_st, the curves the records do not reject handed to the report) and
:mod:`telemicro_id.inertia` (a score test of the held M2, then a walk over the held value; during the
full-rate solve, a free M2 that slides at an unchanged misfit bounded below at the floor of what the
sampling can see).  Both use this module's tests (:func:`f_test`, :func:`_score_fs`, :func:`_test`).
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
from .shooting import NEAR_NOISE_COST, FitResult, output_error_fit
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
    basis : str
        What decided it: ``"test"`` (an F-test or score test of the records, :func:`_test`),
        ``"unsolved"`` (no fit with it free, or none with it held, converged; :func:`_unsolved`) or
        ``"unexcited"`` (held before solving: the records cannot see it, :func:`unexcited`).  The
        re-tests at the answer take up what a test or an unsolved structure held, never an unexcited one.
    F : float
        The F statistic of a test (inf when no fit with the group held converged, 0 when none with it
        free did; :func:`_f_of`), nan when no test was made.
    """

    what: str
    fitted: bool
    detail: str
    basis: str = "test"
    F: float = math.nan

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
    decisions.append(Decision(STRIBECK_GROUP, False, basis="unexcited",
                              detail=f"not excited by these records: at the data-based candidate with a drop the "
                              f"records see best (Fc/Fs = {drop.params['Fc'] / drop.params['Fs']:.2g}, v_st = {drop.params['v_st']:.3g} "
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
    """The layout with the Stribeck curve flat: Fc = Fs (the ratio held at 1), v_st held, eq. (6).  A start
    beyond the layout's bounds on a single parameter is moved onto them (a start on a bound is a valid
    start): a candidate with M2 = 2.17e-7 kg, below its bound, raised "lies outside its bounds" from inside
    the structure decisions (measured: rig 2's loop + step behind a 1 kHz sensor low-pass)."""
    p = params.replace(Fc=FLAT_RATIO * params["Fs"])
    s = layout.s_of(p)
    moved = {c.name: p[c.name] * math.exp(b - a) for c, a, b in zip(layout.columns, s, np.clip(s, layout.lower, layout.upper))
             if a != b and not c.is_sum and not c.is_ratio and c.name != "Fs"}
    p = p.replace(**moved) if moved else p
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
            dec = replace(dec, fitted=False, detail=dec.detail + tail)
        else:
            dec = replace(dec, fitted=True)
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
                            "fitted as the best point reached has it (no structure fit converged)", basis="unsolved"))
    return out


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
                                     f"it held not needed){_extra(g, full)}", F=F)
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
        return False, Decision(name, False, "no fit with it free converged", basis="unsolved", F=0.0)
    if null is None:
        return True, Decision(name, True, "no fit with it held converged", basis="unsolved", F=math.inf)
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
        return False, Decision(name, False, detail + f"; but {', '.join(edge)} ended on its bound: not kept", F=F)
    return sig, Decision(name, sig, detail, F=F)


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
    if not math.isnan(dec.F):
        return dec.F
    return math.inf if dec.fitted else 0.0
