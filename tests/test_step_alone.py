"""A step alone (issue 16, items 4 and 6): the at-rest rule reaches the structure tests at every depth, and
an iterate that has blown up stops its solve at once.

* A fit that holds its records' initial states at rest (``x0_rest``; :func:`telemicro_id.estimation.fit`
  does so when every record starts at rest) records the flags on the result
  :func:`telemicro_id.shooting.output_error_fit` returns, so the score and Wald tests
  (:func:`telemicro_id.identifiability.score_decrease`, :func:`~telemicro_id.identifiability.wald_increase`)
  of every stage project out only what that fit estimated.  Before, only ``fit``'s final result carried
  them, and the decimated and re-test fits counted the held initial states as free.
* :data:`telemicro_id.shooting.DIVERGED_DEFECT`: measured on the convergence study's step of truth 4, an
  iterate at 5.27e4 state ranges made the next two factorisations take 29 s and 11 s; the largest defect
  an iterate came back from was 5.6e3.
"""
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from telemicro_id import shooting
from telemicro_id.identifiability import score_decrease, wald_increase
from telemicro_id.layout import make_layout
from telemicro_id.parameters import ParameterSet
from telemicro_id.shooting import output_error_fit
from telemicro_id.synth import synth_slave_step

# the light soft stage of tests/test_estimation.py
LIGHT = {"M2": 0.3, "B2": 150.0, "K2": 5e4, "K_prime": 0.2194, "sigma0": 2e5, "sigma1": 300.0, "sigma2": 2000.0,
         "Fc": 0.22, "Fs": 0.45, "v_st": 1e-4}


@pytest.fixture(scope="module")
def step_fit():
    """A 0.1 s step from rest fitted with its initial state held at rest (four free columns)."""
    truth = ParameterSet("slave", LIGHT)
    step = synth_slave_step(truth, duration=0.1, seed=5)
    lay = make_layout(truth, fix={"K2": LIGHT["K2"]}, free=["K_prime", "sigma0", "B2", "M2"])
    full = output_error_fit([step], lay, x0_rest=True, hessian="gauss-newton")
    assert full.success, full.status
    return step, lay, full


def _counted_free(res):
    """The same result as if its initial states had been estimated (the flags before the fix)."""
    return replace(res, extra=dict(res.extra, x0_rest=[False] * len(res.experiments)))


def test_the_held_initial_state_is_left_out_of_the_score_and_wald_tests(step_fit):
    """M2 held 2 % and 5 % off the answer, the initial state at rest: the score test's predicted decrease
    is the refit's (measured 0.1967 and 1.230, both to 4 digits), the Wald test's increase within 6 %
    (0.1929, 1.171); counting the held initial state free, as the decimated fits did, predicted about half
    (0.113, 0.663; Wald 0.099, 0.604).  0.5 s CPU."""
    step, lay, full = step_fit
    assert full.extra["x0_rest"] == [True]  # recorded by output_error_fit itself
    m = full.params["M2"]
    for f in (1.02, 1.05):
        held = output_error_fit([step], lay.rebase(full.params.replace(M2=m * f)).restrict(["M2"]), x0_rest=True,
                                hessian="gauss-newton")
        assert held.success and held.extra["x0_rest"] == [True]
        got = held.extra["data_cost"] - full.extra["data_cost"]
        score, _ = score_decrease(held, "M2", [False])
        (wald,) = wald_increase(full, [{"M2": m * f}], [False])
        assert score == pytest.approx(got, rel=0.01), (f, score, got)
        assert wald == pytest.approx(got, rel=0.1), (f, wald, got)
        # the initial state counted free: the tests answer another question (about half the decrease)
        free_score, _ = score_decrease(_counted_free(held), "M2", [False])
        (free_wald,) = wald_increase(_counted_free(full), [{"M2": m * f}], [False])
        assert free_score < 0.7 * got and free_wald < 0.7 * got, (f, free_score, free_wald, got)


def test_a_fit_with_free_initial_states_records_them_free(step_fit):
    step, lay, _ = step_fit
    res = output_error_fit([step], lay, hessian="gauss-newton", max_iter=3)
    assert res.extra["x0_rest"] == [False]


def _guard(defect: float):
    """The iteration callback of a solve, fed one iterate whose largest defect is ``defect``."""
    cb = shooting._Iterations(2, 3, None, "guard")
    arg = {"x": ca.DM.zeros(2), "f": ca.DM(0.1), "g": ca.DM([0.0, -defect, 1e-3])}
    return cb, cb.eval([arg.get(n, ca.DM()) for n in ca.nlpsol_out()])


@pytest.mark.parametrize("defect, stops", [(249.0, False), (5.62e3, False), (5.27e4, True), (1e7, True)])
def test_an_iterate_past_the_guard_stops_its_solve(defect, stops):
    """Measured on the convergence study's step of truth 4: 249 state ranges, the largest defect of a stage
    that then converged or stalled ("base"); 5.62e3, an IPOPT watchdog trial of the final stage that IPOPT
    reverted two iterations later; 5.27e4, the next watchdog trial, whose factorisations took 40 s -- the old
    guard (1e6) let it through."""
    cb, out = _guard(defect)
    assert out == [int(stops)] and cb.diverged is stops and cb.last_defect == defect
