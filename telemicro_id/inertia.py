"""The inertia M2 after the decimated stages: a held M2 tested again, a free M2 that slides bounded.

Two decisions of :func:`telemicro_id.estimation.fit` on the full-rate records, each printed as a note
with its numbers (the tests themselves, :func:`telemicro_id.structure.f_test` and the score tests'
:func:`telemicro_id.structure._score_fs`, live with the other structure decisions):

* **a held M2** (:func:`retest_held_inertia`): the score test of freeing it at the full-rate answer;
  rejected, a walk over the held value (:func:`_stepped_inertia`) or a refit with M2 free from a
  restart (:func:`_restarted_inertia`), the first value the records accept held;
* **a free M2 that slides** (:func:`slide_guarded`, :func:`inertia_slid`, :func:`bound_slid_inertia`):
  a full-rate solve that stalls with M2 a decade below its start goes on with M2 bounded below at the
  floor of what the sampling can see, eq. (5) at the Nyquist frequency (:func:`inertia_floor`).
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from .layout import ParameterLayout
from .parameters import ParameterSet
from .shooting import STALL_ITERATIONS, FitResult, output_error_fit
from .starts import _usable
from .structure import F_TEST_LEVEL, VST_PROFILE_ITER, Decision, _bounded, _extra, _score_fs, _test, _warm_refit

# the functions are steps of telemicro_id.estimation.fit (its internal state in, a decision out), not an API
__all__ = ["INERTIA_UNSEEN", "M2_AT_FLOOR"]


#: The label of the full-rate refit with a held M2 freed (:func:`retest_held_inertia`).
FREED_LABEL = "full rate, M2 freed"


def _score_f(res: FitResult, offsets, name: str = "M2", level: float = F_TEST_LEVEL) -> tuple[float, float, float, float]:
    """``(F, threshold, n_eff, step)`` of the score test of the held parameter ``name`` at ``res``:
    F = n_eff dc / (c0 - dc), dc = :func:`telemicro_id.identifiability.score_decrease`, against the
    F-test's threshold at ``level``; ``step`` the Gauss-Newton step in log ``name`` (nan: not finite)."""
    from .identifiability import score_decrease

    return _score_fs(res, [score_decrease(res, name, offsets)], level)[0]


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
    if dec.basis == "unexcited":
        return res, current  # held as not excited: not the F-test's call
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
