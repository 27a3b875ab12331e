"""The structure decision's Wald shortcut (structure._wald_decided): a nested fit whose F-test the full
model's quadratic model predicts far above the threshold is not fitted, and the decisions stay."""
import math

import numpy as np
import pytest

import telemicro_id.estimation as est
import telemicro_id.structure as structure
from telemicro_id.identifiability import wald_increase
from telemicro_id.parameters import ParameterSet, paper_parameters
from telemicro_id.shooting import output_error_fit
from telemicro_id.synth import synth_slave_sine

# the light soft stage of tests/test_estimation.py (Stribeck drop inside the loop's velocities)
LIGHT = {"M2": 0.3, "B2": 150.0, "K2": 5e4, "K_prime": 0.2194, "sigma0": 2e5, "sigma1": 300.0, "sigma2": 2000.0,
         "Fc": 0.22, "Fs": 0.45, "v_st": 1e-4}


@pytest.fixture(scope="module")
def fits():
    loop = synth_slave_sine(ParameterSet("slave", LIGHT), frequency=1.0, duration=1.0, seed=41)
    res = est.fit([loop], "slave", paper_parameters("slave"), fix={"K2": LIGHT["K2"]})
    saved = structure.WALD_MARGIN
    structure.WALD_MARGIN = math.inf   # every nested fit run, as before the shortcut
    try:
        every = est.fit([loop], "slave", paper_parameters("slave"), fix={"K2": LIGHT["K2"]})
    finally:
        structure.WALD_MARGIN = saved
    return res, every


def _decisions(res):
    return {d["what"]: d["fitted"] for d in res.extra["decisions"]}


def test_skipped_nested_fits_leave_the_decisions_and_the_answer(fits):
    res, every = fits
    assert _decisions(res) == _decisions(every) == {structure.STRIBECK_GROUP: True, "M2": True}
    assert all(res.params[n] == every.params[n] for n in res.params.names)  # bit-identical
    # both groups decided by the prediction (measured F = 1.2e6 and 1.34e3 against 6.96 and 10.9): only the
    # full model and the full-rate stage were solved (10 iterations, against 55 with every nested fit)
    said = [n for n in res.notes if "the fit with it held not needed" in n]
    assert len(said) == 2, res.notes
    for n in said:
        F, thr = (float(x) for x in n.split("F = ")[1].split(" at level")[0].split(" against "))
        assert F > structure.WALD_MARGIN * thr
    assert [s["label"] for s in res.stages][-1] == "full rate" and len(res.stages) == 2
    assert len(every.stages) > 2 and res.iterations < every.iterations


def test_wald_increase_is_the_held_refit_increase_near_the_answer(fits):
    """Second order near the null: M2 held 1 % and 3 % off the answer, the refit's misfit increase
    (measured 1.548e-5, 1.392e-4) within 10 % of the prediction (1.532e-5, 1.352e-4); 50 % off the
    prediction is below the refit's (measured 0.0254 against 0.0389): the shortcut errs towards fitting."""
    res, _ = fits
    offs = res.extra.get("offset", [False])
    for f in (1.01, 1.03, 1.5):
        m = res.params["M2"] * f
        (pred,) = wald_increase(res, [{"M2": m}], offs)
        lay = res.layout.rebase(res.params.replace(M2=m)).restrict(["M2"])
        held = output_error_fit(res.experiments, lay, states=[np.asarray(X) for X in res.states],
                                hessian="gauss-newton", offset=offs, abs_eps=res.abs_eps)
        assert held.success
        got = held.extra["data_cost"] - res.extra["data_cost"]
        if f < 1.1:
            assert 0.9 <= pred / got <= 1.1, (f, pred, got)
        else:
            assert 0.3 * got <= pred <= got, (f, pred, got)
    assert wald_increase(res, [{"M2": res.params["M2"]}], offs) == [pytest.approx(0.0, abs=1e-15)]
