"""The Python API's fit and validate carry the sensor/DAQ delay as the CLI does (telemicro_id.api)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from telemicro_id import api
from telemicro_id.parameters import ParameterError, load_parameters
from telemicro_id.recipes import validate as validate_set
from telemicro_id.records import delayed
from telemicro_id.synth import delay_output, synth_slave_step

RIG3 = Path(__file__).resolve().parents[1] / "benchmarks" / "rigs" / "rig3.toml"


@pytest.fixture(scope="module")
def truth():
    return load_parameters(RIG3, "slave")


@pytest.fixture(scope="module")
def late(truth):
    return delay_output(synth_slave_step(truth, duration=0.2, seed=1), 3)


@pytest.fixture(scope="module")
def fitted(late, truth):
    return api.fit([late], fix={"K2": truth["K2"]}, delay=3)


def test_fit_with_a_given_delay_records_it(fitted):
    assert fitted.extra["delay"]["samples"] == 3 and fitted.extra["delay"]["decided"] == "given"
    assert fitted.notes[-1].startswith("delay: 3 samples (0.3 ms): given")


def test_validate_of_the_result_applies_its_delay(fitted, late):
    row = api.validate(fitted, [late])[0]
    assert row["nrmse"] == pytest.approx(validate_set(fitted.params, [delayed(late, 3)])[0]["nrmse"], rel=1e-12)
    # the same parameters scored without the shift the fit was made with: the lag is 3 samples of a fast step
    blind = api.validate(fitted.params, [late])[0]
    assert blind["nrmse"] > 1.5 * row["nrmse"], (blind, row)


def test_validate_of_a_file_applies_its_delay_field(tmp_path, fitted, late):
    f = tmp_path / "p.json"
    f.write_text(json.dumps(dict(fitted.params.to_dict(), delay={"samples": 3})))
    assert api.validate(f, [late])[0]["nrmse"] == pytest.approx(api.validate(fitted, [late])[0]["nrmse"], rel=1e-9)
    assert api.validate(f, [late], delay=0)[0]["nrmse"] == pytest.approx(
        api.validate(fitted.params, [late])[0]["nrmse"], rel=1e-9)


def test_default_is_auto_as_the_cli(truth):
    res = api.fit([synth_slave_step(truth, duration=0.2, seed=2)], fix={"K2": truth["K2"]})
    assert res.extra["delay"]["decided"] == "auto" and res.extra["delay"]["samples"] == 0


@pytest.mark.parametrize("value, words", [(-1, "a delay is >= 0"), ("x", "auto"), (10 ** 6, "samples")])
def test_bad_delay_is_refused_before_fitting(late, value, words):
    with pytest.raises(ParameterError, match=words):
        api.fit([late], delay=value)


def test_compare_figure_draws_each_model_with_its_delay(tmp_path, fitted, late, capsys):
    import numpy as np

    from telemicro_id.cli import main
    from telemicro_id.compare import plot_compare

    fig = plot_compare([fitted.params, fitted.params], ["late", "blind"], late, None, [3, 0])
    scale = fig.axes[0].lines[0].get_ydata()[-1] / late.measurement[-1]  # the axes' SI prefix
    shifted, blind = (np.std(line.get_ydata()) / scale for line in fig.axes[1].lines)
    expect = api.validate(fitted, [late])[0]["nrmse"] * np.std(delayed(late, 3).measurement)
    assert shifted == pytest.approx(expect, rel=0.02) and blind > 1.5 * shifted
    assert "delay 3 samples" in fig.axes[0].get_legend_handles_labels()[1][1]
    f = tmp_path / "p.json"
    f.write_text(json.dumps(dict(fitted.params.to_dict(), delay={"samples": 3})))
    rec = tmp_path / "late.csv"
    from telemicro_id.experiments import save_experiment
    save_experiment(late, rec)
    assert main(["compare", str(f), str(rec), "--plot", str(tmp_path / "c.png")]) == 0
    assert (tmp_path / "c.png").stat().st_size > 10_000
