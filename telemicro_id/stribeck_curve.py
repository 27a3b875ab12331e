"""The Stribeck curve after the full-rate solve: whether the records carry a drop, and which curves they accept.

Two decisions of :func:`telemicro_id.estimation.fit` on the full-rate records (the curve's decision on the
decimated ones, :func:`telemicro_id.structure._decide_structure`, comes first), each printed as a note
with its numbers:

* **a curve held flat** (:func:`retest_flat_curve`): score tests of a drop at v_st over the records'
  velocities (``VST_SCORE_FACTORS``); rejected flatness, a full-rate profile over v_st and a refit
  with the curve free, decided by :func:`telemicro_id.structure.f_test`;
* **a fitted curve whose v_st is wide** (:func:`profile_fitted_curve`): a full-rate profile at its
  interval's ends, stepping out while the records do not reject the point (F < chi2(1) 95 %).

The curves the records do not reject (:func:`_accepted`, level ``PROFILE_SET_LEVEL``) widen the
reported intervals (:func:`_spread`) and, where their outputs at the report's 3 Hz check differ by
more than the noise, make the response at other inputs undetermined (:func:`_response_spread`).
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Sequence

import numpy as np
from scipy.stats import f as f_dist

from .layout import STRIBECK_GROUP, ParameterLayout
from .parameters import ParameterSet
from .quality import _residuals
from .shooting import FitResult
from .structure import (F_TEST_LEVEL, GROUP_COLUMNS, VST_PROFILE_ITER, Decision, _at_bound, _bounded, _curve_flat,
                        _extra, _held, _record_velocities, _score_fs, _test, _warm_refit, effective_samples)

# the functions are steps of telemicro_id.estimation.fit (its internal state in, a decision out), not an API
__all__ = ["VST_SCORE_FACTORS", "PROFILE_SET_LEVEL", "LEVEL_PROBE_STD", "LEVEL_PROBE_FACTORS", "LEVEL_PROBE_STEPS"]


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
    n_eff, thr = _profile_level(best)
    return [r for r in points if _profile_f(r, best, n_eff) <= thr]


def _profile_level(res: FitResult) -> tuple[float, float]:
    """``(n_eff, threshold)`` of a profile set around ``res``: the effective samples of its residuals
    (:func:`~telemicro_id.structure.effective_samples`) and the F(1, n_eff) quantile at
    1 - :data:`PROFILE_SET_LEVEL`."""
    n_eff = effective_samples(_residuals(res))
    return n_eff, float(f_dist.ppf(1.0 - PROFILE_SET_LEVEL, 1, max(n_eff - 1.0, 1.0)))


def _profile_f(r: FitResult, best: FitResult, n_eff: float) -> float:
    """The profile statistic of ``r`` (one parameter held) against ``best``: F = n_eff (c - c_best) / c_best,
    the data costs' relative increase over the effective samples (F(1, n_eff) if the model holds)."""
    c0 = best.extra["data_cost"]
    return n_eff * (r.extra["data_cost"] - c0) / c0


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
    if dec.basis == "unexcited":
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


#: The profile of a fitted Stribeck curve (:func:`profile_fitted_curve`) steps out from the answer, each
#: way, by the Gauss-Newton 95 % half-width of log v_st at most this many times (a factor e^(3 x 1.96 std)).
CURVE_PROFILE_STEPS = 3


def _log_std(res: FitResult, offsets, name: str) -> float:
    """The Gauss-Newton standard deviation of log ``name`` (v_st; Fs for :func:`probe_flat_level`) at the
    converged fit ``res`` (the others and each record's initial states and offset estimated along;
    :func:`telemicro_id.identifiability.predicted_std` on its own trajectories); nan when its
    sensitivities are not finite."""
    from .identifiability import _records, predicted_std

    lay = res.layout.rebase(res.params)
    try:
        std = predicted_std(lay, _records(res, offsets), offsets)
    except FloatingPointError:
        return math.nan
    return float(std[lay.column_names.index(name)])


#: A flat curve's level Fs is probed (:func:`probe_flat_level`) when the Gauss-Newton std of log Fs is
#: above this: its 95 % interval beyond a factor e^(0.98) = 2.7 either way, the range over which the
#: regime of eq. (6) changes (the bristles' saturation sigma0 |z| / Fs moves by as much).
LEVEL_PROBE_STD = 0.5
#: ... at Fs times these factors: a decade below (the stage slides at a lower level) and above (the
#: bristles of eq. (6) stay within a tenth of their saturation, sigma0 |z| <= Fs, over the records),
#: each way stepped on by the same factor while the records do not reject the level, at most
#: :data:`LEVEL_PROBE_STEPS` times (a level 1000x above is the presliding limit, a linear stage).
LEVEL_PROBE_FACTORS = (0.1, 10.0)
LEVEL_PROBE_STEPS = 3


def probe_flat_level(res: FitResult, experiments, common: dict, hessian: str, decisions: list, stages: list):
    """A flat Stribeck curve (Fc = Fs) whose level Fs the records do not pin (Gauss-Newton std of log Fs
    above :data:`LEVEL_PROBE_STD`), refitted with Fs held at :data:`LEVEL_PROBE_FACTORS` x its value
    (within its bounds; the rest free, warm from ``res``).  The level decides the regime of eq. (6): a
    lower one makes the stage slide, a higher one keeps the bristles in presliding, where sigma0 acts as
    a spring beside K2 and the loop's hysteresis is the bristles' alone.  Records that show neither
    regime clearly are fitted by both, with K' and sigma0 traded along the presliding gain K'/(K2 +
    sigma0), and the Gauss-Newton interval at one of them is local: measured on the paper's slave
    (Tables II-III, Fs = 10 N, never sliding), a 1 s loop with 30 nm noise, the answer (Fs 0.25 N,
    sigma0 9.6e3 N/m) called K' identifiable at 0.194 +- 0.0045 N/V, the truth's 0.2194 5.6 std away.
    The fits the records do not reject (:func:`_accepted`) widen the intervals (``extra["curve_spread"]``,
    merged with a spread already there) and go to the response check (:func:`_response_spread`); a probe
    that fits better than ``res`` is refitted with Fs free from there and kept when it stays better.
    Returns ``res`` or that refit, its Stribeck decision's note extended with the probe's numbers."""
    k = next((i for i, d in enumerate(decisions) if d.what == STRIBECK_GROUP and not d.fitted), None)
    lay = res.layout
    if k is None or not res.success or not _curve_flat(res.params) or "Fs" not in lay.column_names:
        return res
    sd = _log_std(res, common["offset"], "Fs")
    if not (math.isfinite(sd) and sd > LEVEL_PROBE_STD):
        return res
    j = lay.column_names.index("Fs")
    fs = res.params["Fs"]
    lo, hi = fs * math.exp(lay.lower[j] - res.s[j]), fs * math.exp(lay.upper[j] - res.s[j])
    n_eff, thr = _profile_level(res)
    pts = []
    for f in LEVEL_PROBE_FACTORS:  # each way, warm from the level before, while the records accept it
        prev = res
        for step in range(1, LEVEL_PROBE_STEPS + 1):
            v = fs * f ** step
            if not lo < v < hi:
                break
            r = _warm_refit(prev, _held(lay.rebase(prev.params.replace(Fs=v, Fc=v * prev.params["Fc"] / prev.params["Fs"])),
                                        "Fs"), experiments, common, hessian, VST_PROFILE_ITER,
                            f"full rate, flat curve's level Fs = {v:.3g} N held")
            stages += r.stages
            if not (r.success and math.isfinite(r.extra["data_cost"])):
                break
            pts.append(r)
            if _profile_f(r, res, n_eff) > thr:
                break
            prev = r
    if not pts:
        return res
    misfits = ", ".join(f"F = {_profile_f(r, res, n_eff):.3g} at Fs = {r.params['Fs']:.3g} N (K' {r.params['K_prime']:.4g}, "
                        f"sigma0 {r.params['sigma0']:.3g})" for r in pts)
    told = (f"; the flat level probed (Fs held at decades from {fs:.3g} N while the records accept it, its "
            f"log-std {sd:.3g}; {n_eff:.0f} effective samples, against {thr:.3g} at level {PROFILE_SET_LEVEL:g}): {misfits}")
    better = min(pts, key=lambda r: r.extra["data_cost"])
    if better.extra["data_cost"] < res.extra["data_cost"]:
        free = _warm_refit(better, lay.rebase(better.params), experiments, common, hessian, VST_PROFILE_ITER,
                           "full rate, flat curve's level freed")
        stages += free.stages
        if free.success and free.extra["data_cost"] < res.extra["data_cost"] and _curve_flat(free.params):
            told += f"; refitted with Fs free from the better probe: Fs = {free.params['Fs']:.3g} N"
            pts, res = [res] + [r for r in pts if r is not better], free
    accepted = [r for r in _accepted([res] + pts) if r is not res]
    spread = _spread(res, [r.params for r in accepted])
    if spread:
        merged = dict(res.extra.get("curve_spread") or {})  # with the curves' spread already there
        for n, (d, u) in spread.items():
            d0, u0 = merged.get(n, (0.0, 0.0))
            merged[n] = [min(d0, d), max(u0, u)]
        res.extra["curve_spread"] = merged
        told += ("; the levels these records do not reject: Fs = " + ", ".join(f"{r.params['Fs']:.3g}" for r in accepted)
                 + " N: the intervals cover them" + _response_spread(res, [r.params for r in accepted]))
    d = decisions[k]
    decisions[k] = replace(d, detail=d.detail + told)
    return res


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
    # in log: a step of a huge half-width overflowed math.exp (rig 5 behind a 1 kHz sensor low-pass)
    log_lo, log_hi = math.log(v0) + lay0.lower[j] - res.s[j], math.log(v0) + lay0.upper[j] - res.s[j]

    def held_at(prev: FitResult, v: float) -> FitResult | None:
        lay = _held(lay0.rebase(prev.params.replace(v_st=v)), "v_st")
        r = _warm_refit(prev, lay, experiments, common, hessian, VST_PROFILE_ITER,
                        f"full rate, profile of the fitted curve, v_st = {v:.3g} m/s held")
        stages.extend(r.stages)
        # a flat curve has no v_st: the set's end on this side is not found (the spread says so)
        return r if r.success and math.isfinite(r.extra["data_cost"]) and not _curve_flat(r.params) else None

    def F(r: FitResult) -> float:
        return _profile_f(r, res, n_eff)

    pts, prev = [], res
    for k in range(1, CURVE_PROFILE_STEPS + 1):
        lv = math.log(v0) + way * k * h
        r = held_at(prev, math.exp(lv)) if log_lo < lv < log_hi else None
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
    sd = _log_std(res, common["offset"], "v_st")
    if not (math.isfinite(sd) and Z95 * sd > REL_HALF_WIDTH):
        return res
    n_eff, thr = _profile_level(res)
    h = math.sqrt(thr) * sd
    sides = [_profile_side(res, way, h, experiments, common, hessian, n_eff, thr, stages) for way in (-1.0, 1.0)]
    pts = [r for side, _ in sides for r in side]
    if not pts:
        return res
    accepted = _accepted([res] + pts)
    ends = [end for _, end in sides if end is not None]
    spread = _spread(res, [r.params for r in accepted if r is not res] + ends)
    misfits = ", ".join(f"F = {_profile_f(r, res, n_eff):.3g} at {r.params['v_st']:.3g} m/s "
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
    decisions[k] = replace(d, detail=d.detail + told)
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
