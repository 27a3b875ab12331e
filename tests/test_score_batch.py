"""The flat-curve re-test's score tests in one pass (``identifiability.score_decreases``): the same
decreases and Gauss-Newton steps as one :func:`~telemicro_id.identifiability.score_decrease` per v_st,
to rounding, at a fraction of the cost.

``stribeck_curve.retest_flat_curve`` scores a drop of the held flat curve (Fc = Fs, eq. (6)) at five v_st.
On a flat curve v_st does not act: the records, the trajectory, the state Jacobians and every
sensitivity column but d/d log Fc and d/d log Fs are the same at every v_st, so the batch computes
those once and only the two columns per v_st.  Where they are not the same (a curve with a drop),
it computes that variant one by one."""
import functools
from dataclasses import replace

import numpy as np
import pytest

from telemicro_id import identifiability
from telemicro_id.identifiability import score_decrease, score_decreases
from telemicro_id.layout import make_layout
from telemicro_id.parameters import ParameterSet
from telemicro_id.shooting import output_error_fit
from telemicro_id.stribeck_curve import VST_SCORE_FACTORS
from telemicro_id.structure import _record_velocities, _stribeck_flat
from telemicro_id.synth import synth_slave_sine

# the light soft stage of tests/test_estimation.py, its curve dropping 50 % at 1e-4 m/s
LIGHT = {"M2": 0.3, "B2": 150.0, "K2": 5e4, "K_prime": 0.2194, "sigma0": 2e5, "sigma1": 300.0, "sigma2": 2000.0,
         "Fc": 0.22, "Fs": 0.45, "v_st": 1e-4}
FREE = ["K_prime", "sigma0", "sigma1", "B2", "Fc", "Fs"]


@functools.cache
def _fit(flat: bool):
    """A 0.5 s, 1 Hz loop of the light stage (its curve flat, or with its drop) fitted with M2 and v_st
    held (and the curve held flat, or free); the fit and the loop's peak |q2dot| [m/s]."""
    truth = ParameterSet("slave", LIGHT)
    if flat:
        truth = truth.replace(Fc=truth["Fs"])
    exp = synth_slave_sine(truth, duration=0.5, seed=3)
    lay = make_layout(truth, fix={"K2": LIGHT["K2"], "M2": LIGHT["M2"], "v_st": LIGHT["v_st"]}, free=FREE)
    if flat:
        lay = _stribeck_flat(lay, truth)
    res = output_error_fit([exp], lay, hessian="gauss-newton", max_iter=30)
    assert res.success, res.status
    return res, _record_velocities([exp])[1]


def _one_by_one(res, name, variants):
    return [score_decrease(replace(res, params=res.params.replace(**v)), name, [False]) for v in variants]


def _counting(monkeypatch):
    calls = []
    real = identifiability.score_decrease

    def counted(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(identifiability, "score_decrease", counted)
    return calls


def test_the_flat_curves_five_score_tests_share_all_but_the_curves_columns(monkeypatch):
    """The re-test's five v_st (0.03 ... 3x the peak |q2dot|): the decreases and steps equal the one-by-one
    tests' within 1e-9 relative (measured: within 3e-11), and none of the five falls back to a one-by-one
    test."""
    res, vmax = _fit(flat=True)
    assert res.params["Fc"] == res.params["Fs"]
    variants = [{"v_st": f * vmax} for f in VST_SCORE_FACTORS]
    want = _one_by_one(res, "Fc", variants)
    calls = _counting(monkeypatch)
    got = score_decreases(res, "Fc", variants, [False])
    assert not calls  # every variant took the shared path
    for (dc, step), (dc1, step1) in zip(got, want):
        assert dc > 0 and np.isfinite(step)
        assert dc == pytest.approx(dc1, rel=1e-9, abs=0) and step == pytest.approx(step1, rel=1e-9, abs=0)
    # the tests do differ with v_st: the batch does not return one test five times
    assert len({round(dc, 12) for dc, _ in got}) == len(got)


def test_where_v_st_acts_each_variant_is_scored_on_its_own(monkeypatch):
    """A curve with its drop (Fc/Fs 0.49 at v_st 1e-4 m/s): v_st changes the state Jacobians, so the
    variants are scored one by one -- the same numbers as those tests, exactly."""
    res, vmax = _fit(flat=False)
    assert res.params["Fc"] < 0.9 * res.params["Fs"]
    variants = [{"v_st": f * vmax} for f in (0.3, 1.0, 3.0)]
    want = _one_by_one(res, "M2", variants)
    calls = _counting(monkeypatch)
    got = score_decreases(res, "M2", variants, [False])
    assert len(calls) == len(variants)
    assert got == want


def test_a_test_at_the_same_answer_reuses_its_sensitivities_and_gives_the_same_numbers(monkeypatch):
    """After the flat curve's batch, the score test of the held M2 at the same result takes the kept
    sensitivities and projection (no second propagation, no second SVD) and gives what it gives on a copy
    of that result, bit for bit."""
    res, vmax = _fit(flat=True)
    score_decreases(res, "Fc", [{"v_st": vmax}], [False])
    propagations, projections = [], []
    real, basis = identifiability.record_sensitivities, identifiability._basis
    monkeypatch.setattr(identifiability, "record_sensitivities",
                        lambda *a, **k: propagations.append(1) or real(*a, **k))
    monkeypatch.setattr(identifiability, "_basis", lambda *a, **k: projections.append(1) or basis(*a, **k))
    kept = score_decrease(res, "M2", [False])
    assert not propagations and not projections
    fresh = score_decrease(replace(res), "M2", [False])
    assert len(propagations) == 1 and len(projections) == 1
    assert kept == fresh and kept[0] > 0
    # another answer (the parameters or the at-rest flags differ) is not served the kept ones
    score_decrease(replace(res, params=res.params.replace(B2=1.01 * res.params["B2"])), "M2", [False])
    assert len(propagations) == 2


def test_no_variants_no_tests():
    assert score_decreases(_fit(flat=True)[0], "Fc", [], [False]) == []
