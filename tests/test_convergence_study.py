"""Issue 16, item 6, short version of ``benchmarks/bench_convergence.py``: rigs with the Stribeck
effect active, fitted from the paper's values with only the datasheet K2, reach their noise floor
(validation NRMSE <= 1.2x the truth's own) and no parameter the report calls identifiable is more
than 3 sigma from the truth.

The truths are draws of the benchmark (seed 0); the records are shorter (1 s loop, 0.1 s step,
0.5 s validation).  The cases the full study shows failing are listed in docs/identification.md,
"Convergence study", each with the command that reproduces it.  A step alone is held to what the
step record carries (the fit from the truth on the same record), not to the loop's noise floor.
"""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_convergence import (NRMSE_RATIO_TARGET, SIGMA_TARGET, records, stribeck_truth, study_case,  # noqa: E402
                               validation_record)

from telemicro_id.estimation import FitError, fit  # noqa: E402
from telemicro_id.parameters import paper_parameters  # noqa: E402
from telemicro_id.recipes import validate  # noqa: E402

#: (truth index among the seed-0 draws, case).  Measured (load ~4, 2 cores): val/floor 1.00-1.03,
#: worst identifiable 0.8-1.9 sigma, 2-7 s each (the loop + step ones 13 s: the loop is fitted alone
#: first).  Truth 0's loop + step meets too (val/floor 1.0006, worst 2.1 sigma; 65.6 from the data
#: alone) but takes 28 s: measured in docs/identification.md, not here (the suite's time budget).
CASES = [(0, "loop"), (4, "loop"), (1, "loop+step"), (3, "loop+step")]


@pytest.fixture(scope="module")
def truths():
    rng = np.random.default_rng(0)
    return [stribeck_truth(rng)[0] for _ in range(5)]


def _case(truths, i, case):
    return study_case(truths[i], case, duration=1.0, step=0.1, seed=100 + 10 * i, validation=0.5)


@pytest.mark.parametrize("i, case", CASES)
def test_stribeck_rig_reaches_its_noise_floor_from_the_paper(truths, i, case):
    r = _case(truths, i, case)
    assert r["success"], r["status"]
    assert r["report_error"] is None, r["report_error"]
    assert r["ratio"] <= NRMSE_RATIO_TARGET, (r["nrmse"], r["floor"])
    wrong = [(e["name"], round(e["sigmas"], 1)) for e in r["identifiable"] if e["sigmas"] > SIGMA_TARGET]
    assert not wrong, wrong
    # the records carry the Stribeck drop: the fit finds it, and the sigma check is not vacuous
    assert r["stribeck"] == "fitted"
    assert {"K_prime", "sigma0", "v_st"} <= {e["name"] for e in r["identifiable"]}


def test_step_alone_reaches_what_the_step_carries(truths):
    """Truth 3's 0.1 s step alone, from the paper's values with only K2 given (it diverged before the
    step's own data-based start, :mod:`telemicro_id.equation_error`: val/floor 8631).  A step does not
    drive the stage around its hysteresis loop, so the 3 Hz validation's floor is out of its reach:
    the fit started at the truth itself (``start="init"``) on the same record validates at 3.07x the
    floor.  The target here is what the record carries: converged, validation within 1.2x of the
    truth-start fit's, every identifiable estimate within 3 sigma, and the sigma check not vacuous.
    Measured: val/floor 3.07 (truth start 3.07), sigma0 0.2, Fs 1.5, v_st 1.0 sigma; 7 s + 2 s."""
    t = truths[3]
    r = _case(truths, 3, "step")
    assert r["success"], r["status"]
    try:
        at_truth = fit(records(t, "step", 1.0, 0.1, 130), "slave", t, fix={"K2": t["K2"]}, start="init")
    except FitError as err:  # pragma: no cover - a finding: report it with the status
        pytest.fail(f"the fit from the truth itself did not converge: {err}")
    limit = validate(at_truth.params, [validation_record(t, 130, 0.5)])[0]["nrmse"] / r["floor"]
    assert limit > NRMSE_RATIO_TARGET  # the study's target is beyond this record (else test that instead)
    assert r["ratio"] <= NRMSE_RATIO_TARGET * limit, (r["ratio"], limit)
    wrong = [(e["name"], round(e["sigmas"], 1)) for e in r["identifiable"] if e["sigmas"] > SIGMA_TARGET]
    assert not wrong, wrong
    assert {"sigma0", "Fs"} <= {e["name"] for e in r["identifiable"]}


def test_a_diverged_fit_has_a_report_that_calls_nothing_identifiable(truths):
    """Truth 0's 0.2 s step alone from the paper's values on their simulation (``start="init"``, no
    data-based start) diverges; its report through the API (``res.identifiability()``) raised
    ``LinAlgError: SVD did not converge`` on the diverged point.  (With the data-based start this
    step now converges: the start of a fast record, :mod:`telemicro_id.equation_error`.)
    Measured: 7.7 s at load 4."""
    t = truths[0]
    with pytest.raises(FitError) as err:
        fit(records(t, "step", 1.0, 0.2, 100), "slave", paper_parameters("slave"), fix={"K2": t["K2"]},
            start="init")
    res = err.value.result
    assert not res.success
    rep = res.identifiability()
    assert not any(c["identifiable"] for c in rep["columns"])
    assert not any(a["identifiable"] for a in rep["parameters"].values())
    assert rep["statement"][0].startswith("no identifiability report: the ")
    assert res.status in rep["statement"][0]
