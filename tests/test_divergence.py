"""A simulation that diverges gets a reason, not an NRMSE of nan (telemicro_id.simulate.divergence).

Measured on the shipped piezo-dbo spring member (docs/real_data.md): driven at its record's 5 ms with a
+-3.6 V sine (the fitted record never goes below 0 V), one RODAS3 step per sample leaves every bound at
t = 0.345 s while 2 sub-steps already stay within 73 um.
"""
import json

import numpy as np
import pytest

from telemicro_id.cli import main
from telemicro_id.experiments import save_experiment
from telemicro_id.parameters import load_parameters, save_parameters
from telemicro_id.recipes import validate
from telemicro_id.synth import synth_slave_sine

SPRING = "data/parameters/piezo_dbo_spring.json"


@pytest.fixture(scope="module")
def sine200(tmp_path_factory):
    """A 200 Hz, +-3.6 V, 3 Hz record of 1 s (the output is the paper slave's: only the input matters)."""
    e = synth_slave_sine(amplitude=3.6, frequency=3.0, duration=1.0, Ts=5e-3, noise=2e-8)
    return save_experiment(e, tmp_path_factory.mktemp("div") / "sine200.csv"), e


def test_discretisation_divergence_is_named_and_exits_1(sine200, capsys):
    path, e = sine200
    row = validate(load_parameters(SPRING), [e])[0]
    d = row["diverged"]
    assert row["nrmse"] is None and d["fine"] and d["substeps"] == 50
    assert 0.3 < d["time"] < 0.4  # where the one-step run leaves the record's motion
    assert np.isfinite(d["nrmse_substeps"])
    assert main(["validate", SPRING, str(path)]) == 1
    err = capsys.readouterr().err
    assert "t = 0.345 s" in err and "with 50 sub-steps per sample it stays bounded" in err
    assert main(["validate", SPRING, str(path), "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out[0]["nrmse"] is None and out[0]["diverged"]["fine"] is True


def test_an_unstable_model_is_told_apart(sine200, tmp_path, capsys):
    """A spring whose fold q = -K2/(2 K_pos) lies inside the motion diverges at any step: the model."""
    path, e = sine200
    p = load_parameters(SPRING)
    bad = p.replace(K_pos=p["K2"] / (2 * 5e-6))  # the stiffness changes sign at q = -5 um
    f = save_parameters(bad, tmp_path / "folded.json")
    row = validate(bad, [e])[0]
    assert row["diverged"]["fine"] is False and "nrmse_substeps" not in row["diverged"]
    assert main(["validate", str(f), str(path)]) == 1
    err = capsys.readouterr().err
    assert "the model itself is unstable" in err and "q = -K2 / (2 K_pos) = -5 um" in err


def test_a_bounded_run_keeps_its_nrmse(sine200):
    _, e = sine200
    row = validate(load_parameters("data/parameters/piezo_dbo_lugre.json"), [e])[0]
    assert "diverged" not in row and np.isfinite(row["nrmse"])


def test_compare_lists_a_diverged_model(sine200, capsys):
    path, _ = sine200
    assert main(["compare", SPRING, "data/parameters/piezo_dbo_lugre.json", str(path)]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.startswith("piezo_dbo_spring.json"))
    assert "diverged" in line and "sub-steps" in line
