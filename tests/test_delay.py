"""A sensor/DAQ delay between input and output (telemicro_id.delay): the shift, the decision, the file field."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from telemicro_id.cli import main
from telemicro_id.delay import decide_delay, file_delay, fit_with_delay, refine_delay
from telemicro_id.experiments import save_experiment
from telemicro_id.parameters import ParameterError, load_parameters, paper_parameters
from telemicro_id.recipes import validate
from telemicro_id.records import delayed
from telemicro_id.synth import delay_output, synth_slave_sine, synth_slave_step

RIG3 = Path(__file__).resolve().parents[1] / "benchmarks" / "rigs" / "rig3.toml"


@pytest.fixture(scope="module")
def truth():
    return load_parameters(RIG3, "slave")


@pytest.fixture(scope="module")
def step(truth):
    return synth_slave_step(truth, duration=0.2, seed=1)


@pytest.fixture(scope="module")
def loop(truth):
    return synth_slave_sine(truth, frequency=1.0, duration=1.0, seed=0)


def test_delayed_pairs_the_input_with_the_later_output(step):
    late = delay_output(step, 3)
    back = delayed(late, 3)
    assert len(back) == len(step) - 3
    np.testing.assert_array_equal(back.measurement, step.measurement[:-3])
    np.testing.assert_array_equal(back.voltage, step.voltage[:-3])
    assert delayed(step, 0) is step


def _decide(exps, truth):
    return decide_delay(exps, "slave", paper_parameters("slave"), fix={"K2": truth["K2"]})


def test_auto_finds_no_delay_on_a_step_without_one(step, truth):
    d, text, info = _decide([step], truth)
    assert d == 0 and text.startswith("delay: 0 samples") and info["tried"] == 10


def test_auto_finds_a_step_delayed_by_three_samples(step, truth):
    d, text, info = _decide([delay_output(step, 3)], truth)
    # the equation error finds the delay (F far above its threshold) and about where: it absorbs part of
    # the lag in its linear coefficients, the output-error fit refines it (refine_delay)
    assert 2 <= d <= 3, text
    assert info["F"] > 5 * info["threshold"]


def test_a_slow_loop_alone_decides_no_delay(loop, truth):
    # on a 1 Hz loop a lag acts as a damping change -K2 d Ts: the equation error falls with the lag up to
    # beyond the 1 ms bound whether there is a delay or not; that is no delay
    for rec in (loop, delay_output(loop, 2)):
        d, text, info = _decide([rec], truth)
        assert d == 0, text
        assert "beyond the bound" in text and info["F"] > info["threshold"]


def test_refine_delay_walks_to_the_least_misfit(step):
    class Res:
        def __init__(self, c):
            self.extra, self.cost, self.success, self.notes = {"data_cost": c}, c, True, []

    misfit = {0: 5.0, 1: 2.0, 2: 1.0, 3: 0.7, 4: 0.9}
    res, entry = refine_delay(lambda recs: Res(misfit[len(step) - len(recs[0])]), [step], 1, Res(misfit[1]),
                              {"detail": "delay: 1 samples", "samples": 1})
    assert entry["samples"] == 3 and res.extra["data_cost"] == 0.7
    assert sorted(entry["misfit"]) == ["0", "1", "2", "3", "4"]


def test_validate_applies_the_files_delay(tmp_path, step, truth, capsys):
    rec = save_experiment(delay_output(step, 3), tmp_path / "late.csv")
    report = json.loads(json.dumps(truth.to_dict()))
    none, late = tmp_path / "p_none.json", tmp_path / "p_late.json"
    none.write_text(json.dumps(report))
    late.write_text(json.dumps(dict(report, delay={"samples": 3})))
    assert file_delay(none) == 0 and file_delay(late) == 3
    nrmse = {}
    for f in (none, late):
        assert main(["validate", str(f), str(rec), "--json", "-q"]) == 0
        nrmse[f.stem[2:]] = json.loads(capsys.readouterr().out)[0]["nrmse"]
    floor = validate(truth, [step])[0]["nrmse"]
    assert nrmse["late"] < 1.05 * floor < 1.05 * nrmse["none"] / 3


@pytest.mark.parametrize("value, words", [("-1", ">= 0 samples"), ("x", "whole number"),
                                          ("5000", "longer than")])
def test_bad_delay_exits_2(tmp_path, step, value, words, capsys):
    rec = save_experiment(step, tmp_path / "s.csv")
    assert main(["fit", str(rec), "--fix", "K2=5e5", f"--delay={value}", "--out", str(tmp_path / "o.json")]) == 2
    err = capsys.readouterr().err
    assert "--delay" in err and words in err


def test_bad_delay_field_in_a_parameter_file(tmp_path, truth):
    f = tmp_path / "p.json"
    f.write_text(json.dumps(dict(truth.to_dict(), delay={"samples": -2})))
    with pytest.raises(ParameterError, match="field 'delay'"):
        file_delay(f)


def test_fit_with_delay_given_is_a_note(step):
    class Res:
        notes: list = []

    seen = []
    res, entry = fit_with_delay(lambda recs: seen.append(len(recs[0])) or Res(), [step], 2, "slave",
                                paper_parameters("slave"))
    assert seen == [len(step) - 2] and entry["samples"] == 2 and entry["decided"] == "given"
    assert res.notes[-1].startswith("delay: 2 samples (0.2 ms): given")
