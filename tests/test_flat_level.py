"""A flat Stribeck curve whose level Fs the records do not pin: the sliding and the presliding regime of
eq. (6) both fit, and the report's intervals cover the levels the records do not reject
(``stribeck_curve.probe_flat_level``); the unexcited screen leaves Fs to the Stribeck test."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from bench_convergence import identifiable_errors  # noqa: E402

from telemicro_id.estimation import fit  # noqa: E402
from telemicro_id.parameters import paper_parameters  # noqa: E402
from telemicro_id.synth import synth_slave_sine  # noqa: E402

TRUTH = paper_parameters("slave")  # Fs = 10 N: the paper's slave never slides on its 10 V loop


@pytest.fixture(scope="module")
def noisy():
    """The paper's 1 s, 1 Hz loop with a 30 nm sensor (15x the synthesiser's default)."""
    rec = synth_slave_sine(TRUTH, frequency=1.0, duration=1.0, noise=3e-8, seed=1)
    return fit([rec], "slave", TRUTH, fix={"K2": TRUTH["K2"]})


def test_the_level_is_probed_and_the_presliding_one_accepted(noisy):
    note = next(d for d in noisy.notes if d.startswith("Stribeck curve"))
    assert "the flat level probed" in note and "the levels these records do not reject" in note, note
    assert noisy.params["Fs"] < 1.0  # the answer slides (truth 10 N): only the probe sees the other regime


def test_no_parameter_called_identifiable_beyond_3_std(noisy):
    # before the probe: K' identifiable at 0.194 +- 0.0045 N/V (truth 0.2194, 5.6 std), B2+sigma2 4 std off
    errors = identifiable_errors(noisy, TRUTH)
    assert all(e["sigmas"] <= 3.0 for e in errors), errors
    rep = noisy.identifiability()["parameters"]["K_prime"]
    assert not rep["identifiable"] and rep["ci95"][0] < TRUTH["K_prime"] * 0.98 < rep["ci95"][1], rep


def test_fs_is_left_to_the_stribeck_test_at_a_coulomb_like_start():
    """10 nm: the best data-based start had v_st = 1.2e-6 m/s (friction Fc everywhere, Fs unseen); Fs was
    held there at 0.1 N and K' called identifiable 14 std from the truth."""
    rec = synth_slave_sine(TRUTH, frequency=1.0, duration=1.0, noise=1e-8, seed=2)
    res = fit([rec], "slave", TRUTH, fix={"K2": TRUTH["K2"]})
    assert not any(n.startswith("Fs: held") for n in res.notes), res.notes
    errors = identifiable_errors(res, TRUTH)
    assert all(e["sigmas"] <= 3.0 for e in errors), errors
