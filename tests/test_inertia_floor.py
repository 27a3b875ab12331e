"""A free M2 the records cannot see below some value stops at the sampling's floor (estimation.inertia_floor).

A light stage damped mostly by the bristles (M2 0.25 kg, B2 + sigma2 2e4 N s/m: its inertial lag M2/B is an
eighth of a sample) and its 1 Hz loop: the misfit keeps falling, by less than the noise, as M2 goes to zero.
With only the 1e6 default span in log M2 IPOPT slid on for its whole budget (measured on the full 2 s loop:
498 iterations, exit 1)."""
import math

import pytest

from telemicro_id import estimation as E
from telemicro_id.parameters import paper_parameters
from telemicro_id.records import decimate, default_abs_eps
from telemicro_id.shooting import output_error_fit
from telemicro_id.synth import synth_slave_sine

RIG = dict(M2=0.25, B2=122.0, K2=6e4, K_prime=0.2194, sigma0=5e4, sigma1=800.0, sigma2=2e4, Fc=0.25, Fs=0.5,
           v_st=5e-5)


@pytest.fixture(scope="module")
def loop():
    truth = paper_parameters("slave").replace(**RIG)
    return truth, synth_slave_sine(truth, amplitude=10.0, frequency=1.0, duration=2.0, seed=0)


def test_the_floor_is_the_impedance_fraction_at_nyquist(loop):
    truth, exp = loop
    w = math.pi / exp.sample_time
    expected = E.INERTIA_UNSEEN * math.hypot(6e4 + 5e4, (122.0 + 800.0 + 2e4) * w) / w ** 2
    assert E.inertia_floor(truth, [exp]) == pytest.approx(expected, rel=1e-12)
    assert 5e-4 < expected < 1e-3  # far below the study's lightest stage (0.1 kg)
    lay = E.default_layout("slave", truth.replace(M2=2.17), [exp], {"K2": 6e4})
    j = lay.column_names.index("M2")
    assert lay.lower[j] == pytest.approx(math.log(expected / 2.17), rel=1e-12)
    given = E.default_layout("slave", truth.replace(M2=2.17), [exp], {"K2": 6e4}, bounds={"M2": (1e-5, None)})
    assert given.lower[j] == pytest.approx(math.log(1e-5 / 2.17), rel=1e-12)  # a --bound of the user's wins


def test_a_free_m2_the_records_cannot_see_stops_at_the_floor(loop):
    """The full-rate loop from the paper's 2.17 kg: converged at the floor (37 iterations, 7.7 s CPU
    measured); without it (main 51b536a) 100 iterations end short of a solution with M2 sliding."""
    truth, exp = loop
    start = truth.replace(M2=2.17)
    lay = E.default_layout("slave", start, [exp], {"K2": 6e4}, stribeck="free")
    res = output_error_fit([exp], lay, offset=True, abs_eps=default_abs_eps(exp), max_iter=100,
                           hessian="gauss-newton")
    floor = E.inertia_floor(start, [exp])
    assert res.success and res.stages[-1]["iterations"] < 100
    assert floor * (1 - 1e-6) <= res.params["M2"] < 1.01 * floor
    # at the noise: with M2 held at the true 0.25 kg the fit reaches 0.49723 (2 nm white noise: 0.5 expected)
    assert res.stages[-1]["cost"] < 0.4975
    assert res.params["Fs"] == pytest.approx(0.5, rel=5e-3) and res.params["v_st"] == pytest.approx(5e-5, rel=5e-3)
