"""IPOPT's statistical stop taken with the defects below ``shooting.ACCEPT_DEFECT`` and the answer's trajectory
closed by simulation (branch speed20): the answer still meets ``DEFECT_TOL``, its cost and parameters are those
of the stricter solve within the statistical stop, in fewer iterations; when the closure would move the cost,
IPOPT goes on to the strict tolerance."""
import numpy as np
import pytest

from telemicro_id import estimation as est
from telemicro_id import shooting
from telemicro_id.parameters import ParameterSet, paper_parameters
from telemicro_id.synth import synth_slave_sine

# the light soft stage of tests/test_estimation.py; its 0.5 s loop (seed 800) ends the full-rate stage with
# defects between DEFECT_TOL and ACCEPT_DEFECT
LIGHT = {"M2": 0.3, "B2": 150.0, "K2": 5e4, "K_prime": 0.2194, "sigma0": 2e5, "sigma1": 300.0, "sigma2": 2000.0,
         "Fc": 0.22, "Fs": 0.45, "v_st": 1e-4}


def _fit(loop):
    res = est.fit([loop], "slave", paper_parameters("slave"), fix={"K2": LIGHT["K2"]})
    full = [s for s in res.stages if s["label"] == "full rate"]
    assert len(full) == 1 and full[0]["status"] == "Solve_Succeeded"
    return res, full[0]


@pytest.fixture(scope="module")
def loop():
    return synth_slave_sine(ParameterSet("slave", LIGHT), frequency=1.0, duration=0.5, seed=800)


@pytest.fixture(scope="module")
def strict(loop):
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(shooting, "ACCEPT_DEFECT", shooting.DEFECT_TOL)
        return _fit(loop)


def _same_answer(res, ref, n):
    """Within the statistical stop: the cost by less than STAT_TOL / (2 N), every fitted parameter by less than
    sqrt(STAT_TOL) of its standard deviation (the stop's own measure, ``shooting.STAT_TOL``)."""
    assert res.extra["max_defect"] <= shooting.DEFECT_TOL
    assert 2 * n * abs(res.extra["data_cost"] - ref.extra["data_cost"]) < shooting.STAT_TOL
    cols = ref.identifiability()["columns"]
    assert [c["name"] for c in cols] == [c.name for c in res.layout.columns]
    for j, c in enumerate(cols):
        assert c["std"] is not None, c["name"]
        assert abs(res.layout.column_value(res.params, j) - c["value"]) < np.sqrt(shooting.STAT_TOL) * c["std"], c["name"]


def test_closed_by_simulation_saves_the_iteration_that_only_closed_the_defects(loop, strict, monkeypatch):
    ref, ref_stage = strict
    closed, seen = shooting._OutputErrorNLP.closed, []

    def spy(nlp, wv, *a):
        out = closed(nlp, wv, *a)
        if out is not None:  # the NLP's own constraints at the closed point: the defects vanish
            seen.append(float(np.max(np.abs(np.asarray(nlp.jac_g(out[0], [])[0])[:nlp.n_dyn]))))
        return out

    monkeypatch.setattr(shooting._OutputErrorNLP, "closed", spy)
    res, stage = _fit(loop)
    assert stage["iterations"] < ref_stage["iterations"]
    assert seen and max(seen) <= 1e-14
    _same_answer(res, ref, stage["samples"])


def test_a_closure_that_moves_the_cost_goes_on_to_the_strict_tolerance(loop, strict, monkeypatch):
    ref, ref_stage = strict
    monkeypatch.setattr(shooting._OutputErrorNLP, "closed", lambda self, *a: None)
    res, stage = _fit(loop)
    assert stage["iterations"] >= ref_stage["iterations"]
    _same_answer(res, ref, stage["samples"])
