"""A free M2 the records do not see below some value: the full-rate solve stalls, and goes on with M2 bounded at
the floor of what the sampling can see (inertia.bound_slid_inertia).

The case (lead's rig 1, session 10): a light stage damped mostly by its bristles (M2 0.25 kg, B2 + sigma2 2e4 N s/m:
its inertial lag M2/B is an eighth of a sample), its 2 s, 1 Hz, 10 V loop, fitted from the paper's values with K2
given.  The loop's misfit falls by less than the noise as M2 goes to zero; before (main 1bda05f) the full-rate stage
slid in log M2 from 69 kg for its whole budget and the fit exited 1 (498 iterations, 60 s CPU).  Now it stalls after
20 iterations at M2 0.023 kg, goes on bounded below at the floor and converges there in 70 (19 s CPU in all),
3 Hz validation 0.0548 % against the truth's 0.0512 %."""
import math

import pytest

from telemicro_id.estimation import fit
from telemicro_id.experiments import load_experiment, save_experiment
from telemicro_id.parameters import paper_parameters
from telemicro_id.recipes import validate
from telemicro_id.inertia import INERTIA_UNSEEN, M2_AT_FLOOR, inertia_floor
from telemicro_id.synth import synth_slave_sine

RIG = dict(M2=0.25, B2=122.0, K2=6e4, K_prime=0.2194, sigma0=5e4, sigma1=800.0, sigma2=2e4, Fc=0.25, Fs=0.5,
           v_st=5e-5)


def test_the_floor_is_the_impedance_fraction_at_nyquist():
    truth = paper_parameters("slave").replace(**RIG)
    exp = synth_slave_sine(truth, duration=0.5)
    w = math.pi / exp.sample_time
    expected = INERTIA_UNSEEN * math.hypot(6e4 + 5e4, (122.0 + 800.0 + 2e4) * w) / w ** 2
    assert inertia_floor(truth, [exp]) == pytest.approx(expected, rel=1e-12)
    assert 5e-4 < inertia_floor(truth, [exp]) < 1e-3  # 140x below the convergence study's lightest stage


def test_a_sliding_m2_is_bounded_at_the_floor_and_the_fit_converges(tmp_path):
    truth = paper_parameters("slave").replace(**RIG)
    save_experiment(synth_slave_sine(truth, amplitude=10.0, frequency=1.0, duration=2.0), tmp_path / "loop.csv")
    loop = load_experiment(tmp_path / "loop.csv")
    res = fit([loop], "slave", paper_parameters("slave"), fix={"K2": 6e4})
    assert res.success, res.status
    labels = [s["label"] for s in res.stages]
    assert any(lb.startswith("full rate, M2 bounded below at") for lb in labels), labels  # the case of this test
    full = sum(s["iterations"] for s in res.stages if s["label"].startswith("full rate"))
    assert full < 150, full  # the slide ran 300 full-rate iterations and did not converge
    floor = inertia_floor(res.params, [loop])
    assert floor <= res.params["M2"] * (1 + 1e-9) and res.params["M2"] < M2_AT_FLOOR * floor
    m2 = next(d for d in res.extra["decisions"] if d["what"] == "M2")
    assert "slid" in m2["detail"] and "from above only" in m2["detail"], m2["detail"]
    # what the records do see is right: the 3 Hz response within the study's 1.2x of the truth's own
    val = synth_slave_sine(truth, amplitude=10.0, frequency=3.0, duration=1.0, seed=5)
    ratio = validate(res.params, [val])[0]["nrmse"] / validate(truth, [val])[0]["nrmse"]
    assert ratio <= 1.2, ratio
    for name in ("K_prime", "sigma0", "sigma1", "Fc", "Fs", "v_st"):
        assert abs(res.params[name] / truth[name] - 1) < 0.01, (name, res.params[name])
