"""Parameters held by the fit's own decisions are not known (issue 16, items 3 and 5): which ones count
(:func:`held_by_decision`), and the check of the response at another input
(:func:`response_uncertainty`) on its edges, without a fit."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from telemicro_id.estimation import make_layout
from telemicro_id.identifiability import (RESPONSE_STD_LIMIT, VALIDATION_FREQUENCY, held_by_decision,
                                          response_uncertainty, validation_experiment)
from telemicro_id.parameters import paper_parameters
from telemicro_id.structure import STRIBECK_GROUP
from telemicro_id.synth import synth_slave_sine


def _result(fix, decisions, given, held_after=(), p=None, experiments=()):
    p = p or paper_parameters("slave")
    lay = make_layout(p, fix=fix, tie=[("B2", "sigma2")])
    if held_after:
        lay = lay.restrict(held_after)
    extra = {"decisions": [{"what": w, "fitted": f, "detail": ""} for w, f in decisions]}
    if given is not None:
        extra["held_given"] = list(given)
    return SimpleNamespace(params=p, layout=lay, extra=extra, model="slave", experiments=list(experiments),
                           abs_eps=1e-10)


def test_a_column_held_as_not_excited_holds_every_parameter_it_moved():
    """Fs held by the excitation screen moves Fc with it (the column Fs keeps Fc/Fs): both are unknown
    (the study's truth 11 step left Fc out and called K' identifiable 23 sigma off)."""
    res = _result({"K2": 3e5}, [("Fs", False)], given=["K2"], held_after=("Fs", "Fc"))
    assert sorted(held_by_decision(res)) == ["Fc", "Fs"]
    # what the user gave (--fix) is known, whatever the decisions say
    res = _result({"K2": 3e5, "M2": 2.0}, [("M2", False), ("Fs", False)], given=["K2", "M2"],
                  held_after=("Fs", "Fc"))
    assert sorted(held_by_decision(res)) == ["Fc", "Fs"]
    # the curve held flat: Fc (a drop below Fs); a user-fixed Fc is not added
    res = _result({"K2": 3e5}, [(STRIBECK_GROUP, False)], given=["K2"], held_after=("v_st",))
    assert sorted(held_by_decision(res)) == ["Fc", "v_st"]
    res = _result({"K2": 3e5, "Fc": 7.0}, [(STRIBECK_GROUP, False)], given=["K2", "Fc"], held_after=("v_st",))
    assert held_by_decision(res) == ["v_st"]
    # a result without the list (another kind of fit): the single parameters its decisions name
    res = _result({"K2": 3e5}, [("M2", False), ("sigma1", True)], given=None, held_after=("M2",))
    assert held_by_decision(res) == ["M2"]


def test_the_response_check_at_the_standard_input():
    p = paper_parameters("slave")
    rec = synth_slave_sine(p, amplitude=7.0, frequency=5.0, duration=0.06, seed=1)  # its peak at 0.05 s
    res = _result({"K2": p["K2"]}, [], given=["K2"], experiments=[rec])
    exp = validation_experiment(res)
    # the record never goes below 0 V (a third of a 5 Hz cycle, 0 ... 7 V): nor does the input, from rest
    assert float(np.min(rec.voltage)) == pytest.approx(0.0, abs=1e-12)
    assert exp.kind == "slave_sine" and exp.voltage[0] == 0.0 and np.min(exp.voltage) >= 0.0
    assert np.max(exp.voltage) == pytest.approx(7.0, rel=1e-3)
    assert exp.name == f"validation_{VALIDATION_FREQUENCY:g}Hz_0_7V"
    # a record that drives both ways: the sine of its largest |voltage|
    both = _result({"K2": p["K2"]}, [], given=["K2"], experiments=[synth_slave_sine(p, amplitude=7.0, frequency=5.0,
                                                                                    duration=0.2, seed=1)])
    v2 = validation_experiment(both).voltage
    assert np.min(v2) == pytest.approx(-7.0, rel=1e-3) and np.max(v2) == pytest.approx(7.0, rel=1e-3) and v2[0] == 0.0
    lay, nf = res.layout, res.layout.nf
    names = p.names
    # every column known exactly: the response is determined (std 0)
    ok = response_uncertainty(res, lay.T, np.zeros((nf, nf)), [], 2e-9)
    assert ok["determined"] and ok["std_rms"] == 0.0 and ok["limit"] == RESPONSE_STD_LIMIT
    # K_prime known to 10 % (log std 0.1): the output's std is 10 % of the output where K' acts
    Ch = np.zeros((nf, nf))
    j = lay.column_names.index("K_prime")
    Ch[j, j] = 0.1 ** 2
    r = response_uncertainty(res, lay.T, Ch, [], 2e-9)
    assert not r["determined"] and r["ratio"] > 100 and next(iter(r["contributions"])) == "K_prime"
    assert r["std_rms"] == pytest.approx(r["contributions"]["K_prime"], rel=1e-9)
    assert "record next:" in r["statement"]
    # what to record next depends on what is recorded: a loop already there asks for another loop, a step
    # already there for a faster sine (friction Fs and damping B2+sigma2 undetermined)
    from telemicro_id.identifiability import _undetermined_response

    resp = {**r, "contributions": {"Fs": 1e-6, "B2+sigma2": 1e-6}}
    loop = _undetermined_response(resp, [], ("slave_sine",))
    step = _undetermined_response(resp, [], ("slave_step",))
    assert "another frequency or amplitude than the loop(s) recorded" in loop and "a step (or a faster" in loop
    assert "slides the stage back and forth" in step and "a faster sine for the inertia" in step
    # a held parameter whose records say nothing (infinite variance) and which moves this output: unbounded
    h = names.index("M2")
    Ch = np.zeros((nf + 1, nf + 1))
    Ch[nf, nf] = math.inf
    r = response_uncertainty(res, lay.T, Ch, [h], 2e-9)
    assert not r["determined"] and r["std_rms"] == math.inf
    assert "is not bounded, mostly from M2 (held)" in r["statement"]
    assert "a step (or a faster sine) for the inertia" in r["statement"]


def test_the_table_of_a_combination_the_records_do_not_determine():
    """`telemicro-id fit slave_step_52V.csv --model slave --fix K2=300000` (the paper's step alone, made by
    `telemicro-id synth slave_step`) ended in a TypeError traceback after writing its file: B2+sigma2 had
    no std (not determined), and the table formatted None."""
    from telemicro_id.recipes import format_table

    p = paper_parameters("slave")
    rep = {"parameters": {n: {"std": None, "status": "fixed"} for n in p.names},
           "columns": [{"name": "B2+sigma2", "value": p["B2"] + p["sigma2"], "std": None, "identifiable": False}]}
    row = format_table(SimpleNamespace(params=p), rep).splitlines()[-1]
    assert row.split()[:2] == ["B2+sigma2", f"{p['B2'] + p['sigma2']:.6g}"] and "poorly determined (combination)" in row


def test_a_held_value_the_records_contradict_makes_nothing_identifiable():
    """A fit whose M2 stayed held at a value the full-rate records reject (the walk of
    :func:`telemicro_id.inertia.retest_held_inertia` found no value they accept and no fit with M2
    free converged: ``extra["held_contradicted"]``): its intervals are conditional on a wrong value, so
    the report calls nothing identifiable and says which value.  The same fit without the mark calls
    K', sigma0, sigma1 and Fs identifiable."""
    from telemicro_id.identifiability import analyse
    from telemicro_id.shooting import output_error_fit

    p = paper_parameters("slave")
    rec = synth_slave_sine(p, amplitude=50.0, frequency=5.0, duration=0.4, seed=3)  # slides the stage: 0.2 s
    lay = make_layout(p, fix={"K2": p["K2"], "M2": p["M2"]}, tie=[("B2", "sigma2")])
    res = output_error_fit([rec], lay, offset=[False], hessian="gauss-newton", max_iter=60)
    assert res.success, res.status
    plain = analyse(res)
    assert {"K_prime", "sigma0", "sigma1", "Fs"} <= {n for n, a in plain["parameters"].items() if a["identifiable"]}
    res.extra["held_contradicted"] = ["M2"]
    rep = analyse(res)
    assert not any(a["identifiable"] for a in rep["parameters"].values())
    assert not any(c["identifiable"] for c in rep["columns"])
    assert rep["statement"][0].startswith("these records do not determine M2: held at M2 = 2.17"), rep["statement"]
    assert "which these records contradict" in rep["parameters"]["K_prime"]["status"]
