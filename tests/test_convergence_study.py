"""Issue 16, item 6, short version of ``benchmarks/bench_convergence.py``: rigs with the Stribeck
effect active, fitted from the paper's values with only the datasheet K2, reach their noise floor
(validation NRMSE <= 1.2x the truth's own) and no parameter the report calls identifiable is more
than 3 sigma from the truth.

The truths are draws of the benchmark (seed 0); the records are shorter (1 s loop, 0.1 s step,
0.5 s validation).  The cases the full study shows failing are listed in docs/identification.md,
"Convergence study", each with the command that reproduces it.  A step alone is held to what the
step record carries (the fit from the truth on the same record), not to the loop's noise floor.
"""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_convergence import (NRMSE_RATIO_TARGET, SIGMA_TARGET, identifiable_errors, records,  # noqa: E402
                               response_check, stribeck_truth, study_case, validation_record)

from telemicro_id.estimation import FitError, fit  # noqa: E402
from telemicro_id.identifiability import held_by_decision  # noqa: E402
from telemicro_id.parameters import paper_parameters  # noqa: E402
from telemicro_id.recipes import validate  # noqa: E402

#: (truth index among the seed-0 draws, case, the columns that must be among the identifiable).
#: Measured (load ~4, 2 cores): val/floor 1.00-1.03, worst identifiable 0.8-1.9 sigma, 2-7 s each (the
#: loop + step ones 13 s: the loop is fitted alone first).  Truth 0's loop + step meets too (val/floor
#: 1.0006, worst 2.1 sigma; 65.6 from the data alone) but takes 28 s: measured in
#: docs/identification.md, not here (the suite's time budget).  Truth 9's loop (v_st 2.7x the peak
#: |q2dot|) is the v_st profile's case: on main 90de550 its curve was held (F = 5.23 against 6.96,
#: val/floor 1.16, K_prime 6.1 sigma off); with the profile, fitted (F = 8.81), val/floor 1.01, worst
#: 0.2 sigma (17 s at load 8, in place of truth 0's loop, 22 s at that load).
CASES = [(9, "loop", {"K_prime", "sigma0"}), (4, "loop", {"K_prime", "sigma0", "v_st"}),
         (1, "loop+step", {"K_prime", "sigma0", "v_st"}), (3, "loop+step", {"K_prime", "sigma0", "v_st"})]


@pytest.fixture(scope="module")
def truths():
    rng = np.random.default_rng(0)
    return [stribeck_truth(rng)[0] for _ in range(12)]


def _case(truths, i, case):
    return study_case(truths[i], case, duration=1.0, step=0.1, seed=100 + 10 * i, validation=0.5)


@pytest.mark.parametrize("i, case, seen", CASES)
def test_stribeck_rig_reaches_its_noise_floor_from_the_paper(truths, i, case, seen):
    r = _case(truths, i, case)
    assert r["success"], r["status"]
    assert r["report_error"] is None, r["report_error"]
    assert r["ratio"] <= NRMSE_RATIO_TARGET, (r["nrmse"], r["floor"])
    wrong = [(e["name"], round(e["sigmas"], 1)) for e in r["identifiable"] if e["sigmas"] > SIGMA_TARGET]
    assert not wrong, wrong
    # the records carry the Stribeck drop: the fit finds it, and the sigma check is not vacuous
    assert r["stribeck"] == "fitted"
    assert seen <= {e["name"] for e in r["identifiable"]}
    # and the report says these records determine the response at another input (its 3 Hz check)
    # (measured: predicted std 1.58, 0.27, 0.28, 0.73x the noise; truth 9's the largest, M2 held by the
    # F-test at the paper's 2.17 kg, which one period does not tell)
    assert not r["undetermined"], r["response_ratio"]
    if i == 9:  # found by the v_st profile: its curve-free fit did not converge from the data-based starts
        assert any("v_st profile" in n and n.endswith("kept") for n in r["notes"]), r["notes"]


def test_a_held_inertia_is_tested_again_at_full_rate(truths):
    """Truth 1's loop (M2 4.85 kg, the paper's start 2.17 kg): on the decimated records the F-test
    holds M2 (F = 10.1 against 10.9 on this 1 s loop, 7.46 on the study's 2 s one) at the start value,
    and on main b4a832d the fit converged, silent, at val/floor 2.78 with K' 4.4 sigma off.  On the
    full-rate records the score test rejects 2.17 kg, the walk brackets the minimum and M2 is freed.
    Measured: score F = 41 against 10.8, bracket 2.17 ... 6.86 kg, M2 = 4.74 kg, val/floor 1.02,
    worst identifiable 1.1 sigma; 5.9 s."""
    r = _case(truths, 1, "loop")
    assert r["success"], r["status"]
    note = next(n for n in r["notes"] if n.startswith("M2: "))
    assert "score test F = " in note and "the score turned: freed within 2.17 ... 6.86 kg" in note, note
    assert r["m2"] == "fitted" and abs(np.log(r["params"]["M2"] / truths[1]["M2"])) < 0.1, r["params"]["M2"]
    assert r["ratio"] <= NRMSE_RATIO_TARGET, (r["nrmse"], r["floor"])
    wrong = [(e["name"], round(e["sigmas"], 1)) for e in r["identifiable"] if e["sigmas"] > SIGMA_TARGET]
    assert not wrong, wrong
    assert {"K_prime", "sigma0"} <= {e["name"] for e in r["identifiable"]}


def test_step_alone_reaches_what_the_step_carries(truths):
    """Truth 3's 0.1 s step alone, from the paper's values with only K2 given (it diverged before the
    step's own data-based start, :mod:`telemicro_id.equation_error`: val/floor 8631).  A step does not
    drive the stage around its hysteresis loop, so the 3 Hz validation's floor is out of its reach:
    the fit started at the truth itself (``start="init"``) on the same record validates at 3.07x the
    floor.  The target here is what the record carries: converged, validation within 1.2x of the
    truth-start fit's, every identifiable estimate within 3 sigma, and the sigma check not vacuous.
    Measured: val/floor 3.07 (truth start 3.07), sigma0 0.2, Fs 1.5, v_st 1.0 sigma; 7 s + 2 s."""
    t = truths[3]
    r = _case(truths, 3, "step")
    assert r["success"], r["status"]
    try:
        at_truth = fit(records(t, "step", 1.0, 0.1, 130), "slave", t, fix={"K2": t["K2"]}, start="init")
    except FitError as err:  # pragma: no cover - a finding: report it with the status
        pytest.fail(f"the fit from the truth itself did not converge: {err}")
    limit = validate(at_truth.params, [validation_record(t, 130, 0.5)])[0]["nrmse"] / r["floor"]
    assert limit > NRMSE_RATIO_TARGET  # the study's target is beyond this record (else test that instead)
    assert r["ratio"] <= NRMSE_RATIO_TARGET * limit, (r["ratio"], limit)
    wrong = [(e["name"], round(e["sigmas"], 1)) for e in r["identifiable"] if e["sigmas"] > SIGMA_TARGET]
    assert not wrong, wrong
    assert {"sigma0", "Fs"} <= {e["name"] for e in r["identifiable"]}
    # 3.07x the floor at 3 Hz: the report says the step does not determine that response
    assert r["undetermined"], r["response_ratio"]


def test_a_parameter_held_by_the_data_is_not_taken_as_known(truths):
    """Truth 11's 0.2 s step alone (the study's record): the excitation screen holds M2 at the data-based
    start's 0.0217 kg (truth 0.101 kg; its interval spans 8.8e11 there and 3.12 > UNSEEN_STD at the
    paper's values, rounding-stable: the test below) and sigma0 at 3.65e4 N/m (truth 1.05e5).  Until
    session 13 it held Fs -- and with it Fc, the Stribeck shape kept -- at a bad start's 0.1 N (truth
    0.45 N); the screen now leaves Fs to the Stribeck test, which holds the curve flat (Fc = Fs = 0.097 N).
    The report once called K' and B2+sigma2 identifiable 23 and 12 sigma off: their intervals were
    conditional on held values the report left out.  Now the held columns' uncertainty (from the records
    alone) is in every interval: nothing wrong is called identifiable, K' says it is identifiable only
    given the held values, and the response at 3 Hz (26x the floor) is called undetermined.
    Measured (session 13): predicted std 273x the noise at the report's 3 Hz input (limit 3)."""
    t = truths[11]
    res = fit(records(t, "step", 1.0, 0.2, 210), "slave", paper_parameters("slave"), fix={"K2": t["K2"]})
    assert res.success, res.status
    ratio = validate(res.params, [validation_record(t, 210, 0.5)])[0]["nrmse"] / \
        validate(t, [validation_record(t, 210, 0.5)])[0]["nrmse"]
    assert ratio > 10  # the silent wrong answer of the study: converged, far from the floor
    assert held_by_decision(res) == ["M2", "sigma0", "v_st", "Fc"]
    wrong = [(e["name"], round(e["sigmas"], 1)) for e in identifiable_errors(res, t) if e["sigmas"] > SIGMA_TARGET]
    assert not wrong, wrong
    rep = res.identifiability()
    k = rep["parameters"]["K_prime"]
    assert not k["identifiable"] and "identifiable only given M2 = 0.0217, sigma0 = 3.652e+04" in k["status"], k["status"]
    undetermined, response_ratio = response_check(res)
    assert undetermined, response_ratio
    said = [s for s in rep["statement"] if s.startswith("these records do not determine the response")]
    assert said and "record next: an open-loop sine that slides the stage" in said[0], rep["statement"]


class _Screened(Exception):
    """Raised at the hand-over from the excitation screens to the structure test (what they held)."""


def _screened(t, monkeypatch, rel=0.0, seed=0):
    """Truth ``t``'s 0.2 s step from the paper's values (K2 given) up to the end of the excitation screens:
    ``(held parameters, [(decision, fitted), ...])``; the output sensitivities scaled entrywise by
    ``1 + rel N(0, 1)`` (seeded)."""
    import telemicro_id.estimation as est
    import telemicro_id.identifiability as idf

    exact, rng = idf.record_sensitivities, np.random.default_rng(seed)

    def rounded(*args, **kw):
        St, Sn = exact(*args, **kw)
        return St * (1.0 + rel * rng.standard_normal(St.shape)), Sn * (1.0 + rel * rng.standard_normal(Sn.shape))

    def stop(current, starts, coarse, common, h_first, max_iter, stribeck, structure, priors, init, decisions, *a):
        raise _Screened(sorted(current.fixed), [(d.what, d.fitted) for d in decisions])

    with monkeypatch.context() as m:
        m.setattr(idf, "record_sensitivities", rounded)
        m.setattr(est, "_decide_structure", stop)
        with pytest.raises(_Screened) as got:
            fit(records(t, "step", 1.0, 0.2, 210), "slave", paper_parameters("slave"), fix={"K2": t["K2"]})
    return got.value.args


def test_the_excitation_screens_do_not_flip_under_rounding(truths, monkeypatch):
    """Truth 11's step (the case above): a prefix scan of the sensitivities (c6269969, 1e-14 from the loop)
    flipped the screen at the paper's values -- M2 held "not excited" or not.  The Gram's smallest
    eigenvalue there was rounding (singular value 1.06e-9 of the largest came out 3e-9 to 6e-9 or
    negative; M2's std 2.17 or inf).  From the QR: 1.059e-9, M2's std 3.122 against UNSEEN_STD = 3 (so
    M2 is held), and the same decisions with the sensitivities changed by 1e-12 relative, two draws
    (M2 3.123).  Measured: ~1.5 s per screen."""
    t = truths[11]
    want = _screened(t, monkeypatch)
    # Fs is left to the Stribeck test (session 13): the screen holds M2 and sigma0
    assert want == (["K2", "M2", "sigma0"], [("M2", False), ("sigma0", False)]), want
    for seed in (1, 2):
        assert _screened(t, monkeypatch, 1e-12, seed) == want


#: A parameter set of truth 10 (factors of the truth, K2 as given) that the study's 0.2 s step cannot tell
#: from the truth: found by the step fit started at the truth (``start="init"``, damped steps, the record
#: held at rest), which walks down a valley towards bristles that never slide (Fs x1121, sigma0 x46) and
#: stops there after 300 iterations.  The factors are the fit's own: the step's misfit is so sensitive
#: along the pinned direction that three significant digits put D at 1.4e4.
TRUTH10_STEP_TWIN = {"M2": 0.019153007518252458, "B2": 2.271672597765855, "K_prime": 2.3391147193578585,
                     "sigma0": 45.798592114073564, "sigma1": 24.48966836378397, "sigma2": 2.271672597765855,
                     "Fc": 2.306236057900696, "Fs": 1121.2575935382495, "v_st": 0.7195087709012743}


def test_a_step_alone_does_not_pin_truth_10s_response(truths):
    """study16 found no set on truth 10 that the step cannot tell from the truth (its search stays within
    x100 of each parameter: best 1.003x) and called the step-alone failure there the estimator's.  This
    one is x1121 in Fs: on the study's step its noiseless discrepancy D and its misfit increase are within
    study16's bounds (4 each; measured 3.14 and -3.65), and at 3 Hz it validates at 63x the floor -- no
    estimator can be below 32x in both worlds.  So on a step alone the 1.2x target is beyond the record
    on truth 10 as well (docs/identification.md, "A step alone", branch step17)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from step_information import BOUND, Discrepancy, any_estimator

    t = truths[10]
    twin = t.replace(**{n: t[n] * f for n, f in TRUTH10_STEP_TWIN.items()})
    step, val = records(t, "step", 2.0, 0.2, 200)[0], validation_record(t, 200)
    D, increase = Discrepancy(t, step).of(twin)
    assert D <= BOUND and increase <= BOUND, (D, increase)
    floor = validate(t, [val])[0]["nrmse"]
    assert validate(twin, [val])[0]["nrmse"] / floor > 30.0
    assert any_estimator(Discrepancy(t, val).of(twin)[0], len(val)) > 30.0


def test_truth_10s_step_alone_converges_at_its_noise(truths):
    """The study's 0.2 s step of truth 10 from the paper's values, K2 given: on main 9382755 it diverged
    (Diverging_Iterates_Stopped, val/floor 278), and so did the fit from the truth itself -- IPOPT's
    undamped Gauss-Newton steps along columns the step cannot see (M2 of an overdamped stage, Fs of
    bristles that never slide) left the defects at 190 state ranges by its 4th iteration, and the free
    initial state was used as a nuisance (an initial velocity 140x the record's peak).  With the record
    held at rest (it starts at rest) and the steps damped (``shooting.PARAMETER_DAMPING``) it converges
    with its misfit within the chi-square spread of the truth's (8 free columns: their joint 95 % region
    is 15.5) and validates at the floor.  Measured: misfit 2035.6 against the truth's 2027.8, val/floor
    1.044; 3.3 s CPU."""
    r = study_case(truths[10], "step", 2.0, 0.2, seed=200)
    assert r["success"], r["status"]
    assert any("starts at rest" in n for n in r["notes"]), r["notes"]
    assert abs(r["misfit"] - r["truth_misfit"]) <= 15.5, (r["misfit"], r["truth_misfit"])
    assert r["ratio"] <= NRMSE_RATIO_TARGET, (r["nrmse"], r["floor"])
    wrong = [(e["name"], round(e["sigmas"], 1)) for e in r["identifiable"] if e["sigmas"] > SIGMA_TARGET]
    assert not wrong, wrong
