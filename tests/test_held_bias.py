"""A parameter the fit held by its own decision is not where its records put it: the report's intervals and
its check of the response at other inputs count the held value's bias (``identifiability._held_step``,
``_with_bias``), and a flat Stribeck curve is analysed at the v_st where the records point most at a drop
(``identifiability._likeliest_drop``)."""
from __future__ import annotations

import math
import re
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from bench_convergence import (SIGMA_TARGET, identifiable_errors, records, rig_truth,  # noqa: E402
                               stribeck_truth)

from telemicro_id.estimation import fit  # noqa: E402
from telemicro_id.identifiability import RESPONSE_STD_LIMIT, validation_experiment  # noqa: E402
from telemicro_id.parameters import paper_parameters  # noqa: E402
from telemicro_id.records import noise_level  # noqa: E402
from telemicro_id.simulate import simulate_experiment  # noqa: E402


def _fitted(truth, case, duration, seed):
    recs = records(truth, case, duration, 0.2, seed)
    res = fit(recs, "slave", paper_parameters("slave"), fix={"K2": truth["K2"]})
    assert res.success, res.status
    return res


def _response_error(res, truth) -> float:
    """rms(fit - truth) on the report's own validation input, over the noise the report compares with."""
    exp = validation_experiment(res)
    d = np.asarray(simulate_experiment(res.params, exp)) - np.asarray(simulate_experiment(truth, exp))
    return math.sqrt(float(np.mean(d * d))) / min(noise_level(e.measurement) for e in res.experiments)


def test_a_held_inertia_s_offset_is_named_and_in_the_predicted_response():
    # own rig 1's 2 s loop (bench_convergence --rig benchmarks/rigs/rig1.toml --cases loop): M2 held at 0.686 kg,
    # the first value the walk's score test accepts (truth 0.25 kg); the score still points down, 2.1 of its std.
    # On main the report predicted 0.62x the noise on its validation input where the fit is 0.73x off.
    truth, _ = rig_truth(str(ROOT / "benchmarks" / "rigs" / "rig1.toml"))
    res = _fitted(truth, "loop", 2.0, seed=100)
    rep = res.identifiability()
    assert "M2" in res.layout.fixed
    m = re.search(r"about their own estimate ([0-9.e+-]+)", rep["parameters"]["M2"]["status"])
    assert m, rep["parameters"]["M2"]["status"]
    assert abs(math.log(float(m.group(1)) / truth["M2"])) < abs(math.log(res.params["M2"] / truth["M2"])) / 2
    assert rep["response"]["ratio"] >= _response_error(res, truth), rep["response"]
    assert max((e["sigmas"] for e in identifiable_errors(res, truth)), default=0.0) <= SIGMA_TARGET


def test_a_flat_curve_and_a_held_inertia_call_nothing_wrong_identifiable():
    # the wider set's truth 1 (bench_convergence --truths 10 --seed 7 --ratio 0.9 --duration 1 --cases loop+step):
    # the curve held flat (truth Fc/Fs 0.9, v_st 1.86e-4 m/s; held v_st 1.85e-7 m/s), M2 held at 2.17 kg (truth
    # 0.89); on main sigma0 and sigma1 were called identifiable 4.3 and 6.3 sigma off, the response determined
    rng = np.random.default_rng(7)
    truth = [stribeck_truth(rng) for _ in range(2)][1][0]
    truth = truth.replace(Fc=0.9 * truth["Fs"])
    res = _fitted(truth, "loop+step", 1.0, seed=110)
    assert res.params["Fc"] == res.params["Fs"] and "M2" in res.layout.fixed
    worst = max((e["sigmas"] for e in identifiable_errors(res, truth)), default=0.0)
    assert worst <= SIGMA_TARGET, identifiable_errors(res, truth)
    resp = res.identifiability()["response"]
    assert not resp["determined"], resp
    assert _response_error(res, truth) > RESPONSE_STD_LIMIT  # the call is right: the fit is that far off there
