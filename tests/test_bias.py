"""Actuator bias (issue 16 item 5): a constant voltage offset estimated like the output offset."""
import dataclasses
import json

import numpy as np
import pytest

from telemicro_id.cli import main
from telemicro_id.estimation import fit
from telemicro_id.experiments import save_experiment
from telemicro_id.models import biased_model, slave_model
from telemicro_id.parameters import paper_parameters
from telemicro_id.simulate import simulate_experiment
from telemicro_id.synth import synth_master_step

BIAS = 0.25  # V: an amplifier offset; on the 2 V step the motor sees 2.25 V


@pytest.fixture(scope="module")
def biased_step():
    """A master step whose motor saw the logged voltage + BIAS (the free motor drifts with it)."""
    p = paper_parameters("master")
    exp = synth_master_step(p, voltage=2.0)
    clean = simulate_experiment(p, exp)
    noise = float(np.std(exp.measurement - clean))
    y = simulate_experiment(p, exp, bias=BIAS)
    return p, dataclasses.replace(exp, measurement=y + noise * np.random.default_rng(3).standard_normal(len(y)))


def test_biased_model_adds_the_bias_to_the_voltage_and_keeps_it_constant():
    p = paper_parameters("slave").vector()
    m, mb = slave_model(), biased_model("slave")
    x, u = [1e-6, 1e-4, 1e-7], [3.0, 0.0]
    xb = np.asarray(mb.step(1e-4)(x + [0.5], u, p)).ravel()
    ref = np.asarray(m.step(1e-4)(x, [3.5, 0.0], p)).ravel()
    assert xb[-1] == 0.5 and np.max(np.abs(xb[:3] - ref) / np.abs(ref)) < 1e-12
    assert mb.states[-1] == "bias" and mb.parameters == m.parameters


def test_the_bias_is_recovered_and_the_fit_without_it_is_wrong(biased_step):
    p, exp = biased_step
    res = fit([exp], "master", p, bias=True)
    assert res.success and res.biases[0] == pytest.approx(BIAS, rel=0.05)
    for n in ("a", "k"):
        lo, hi = res.intervals[n]
        assert lo <= p[n] <= hi and res.params[n] == pytest.approx(p[n], rel=0.01)
    assert any("actuator bias estimated: +0.2" in n for n in res.notes)
    plain = fit([exp], "master", p)
    assert plain.biases == [0.0] and abs(plain.params["k"] / p["k"] - 1) > 0.05  # the bias went into k
    assert plain.extra["data_cost"] > res.extra["data_cost"]


def test_cli_fit_bias_writes_it_per_file(biased_step, tmp_path, capsys):
    _, exp = biased_step
    f = save_experiment(exp, tmp_path / "step.csv")
    out = tmp_path / "P.json"
    assert main(["fit", str(f), "--model", "master", "--bias", "--out", str(out), "--quiet"]) == 0
    doc = json.loads(out.read_text())
    assert doc["experiments"][0]["bias"] == pytest.approx(BIAS, rel=0.05)
    assert main(["fit", str(f), "--model", "master", "--out", str(tmp_path / "Q.json"), "--quiet"]) == 0
    assert json.loads((tmp_path / "Q.json").read_text())["experiments"][0]["bias"] is None
