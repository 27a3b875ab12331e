"""Measured piezo data (issue 3 item 8): LuGre slave vs the best linear model on piezo-dbo.

Protocol (docs/real_data.md): fit on 0-20 s of the 1 Hz record, simulate the whole record from
rest, score the NRMSE on the unseen 20-40 s with the output offset fitted there.

The issue's target (LuGre <= 0.5 x linear) is NOT reachable by the slave model (5)-(6) on this
record: its response to a sine holds only odd harmonics, and the best odd-harmonic output is
0.694 x the best linear one (measured below).  The tests assert that bound, that it holds for a
fitted model, and the measured margin of the shipped fits.
"""
import numpy as np
import pytest

from telemicro_id.experiments import load_experiment
from telemicro_id.multistart import harmonic_floor, input_frequency, linear_fit, lugre_starts, multistart_fit
from telemicro_id.parameters import ParameterError, load_parameters, paper_parameters
from telemicro_id.recipes import validate
from telemicro_id.simulate import simulate_experiment

UNSEEN = (20.0, float("inf"))


@pytest.fixture(scope="module")
def rec(data_dir):
    return load_experiment(data_dir / "piezo-dbo" / "piezo_dbo_model.csv")


@pytest.fixture(scope="module")
def test_rec(data_dir):
    return load_experiment(data_dir / "piezo-dbo" / "piezo_dbo_test.csv")


def unseen(p, rec):
    return validate(p, [rec], score=UNSEEN)[0]["nrmse"]


def test_input_is_a_1hz_sine(rec):
    assert input_frequency(rec) == pytest.approx(1.0, abs=1e-6)


def test_harmonic_floors_put_the_target_out_of_reach(rec):
    lin = harmonic_floor(rec, [1], UNSEEN)              # any linear time-invariant model
    odd = harmonic_floor(rec, range(1, 40, 2), UNSEEN)  # any LuGre slave (5)-(6)
    every = harmonic_floor(rec, range(1, 40), UNSEEN)   # any periodic model
    assert lin == pytest.approx(0.02854, rel=1e-3)
    assert odd == pytest.approx(0.01981, rel=1e-3)
    assert every == pytest.approx(0.00508, rel=1e-2)
    assert odd / lin == pytest.approx(0.694, abs=0.002) and odd / lin > 0.5


def test_shipped_fits_measured_margin(data_dir, rec, test_rec):
    """The shipped fits: LuGre by the one command of docs/real_data.md (1-20 s, only K2 given), linear by
    the earlier 4-start fit: 2.017 % / 2.871 % on 20-40 s, 9.57 % / 8.72 % on the authors' test record."""
    pl = load_parameters(data_dir / "parameters" / "piezo_dbo_lugre.json", "slave")
    pn = load_parameters(data_dir / "parameters" / "piezo_dbo_linear.json", "slave")
    e_l, e_n = unseen(pl, rec), unseen(pn, rec)
    lin_floor = harmonic_floor(rec, [1], UNSEEN)
    odd_floor = harmonic_floor(rec, range(1, 40, 2), UNSEEN)
    # the linear comparison is the best linear one: within 1 % of the floor of ANY linear model
    assert lin_floor <= e_n < 1.01 * lin_floor
    # LuGre: better than linear by the measured margin, and (as it must) not below its floor
    assert odd_floor <= e_l < 0.75 * e_n
    assert e_l <= 0.0204                                   # issue 16 item 8: at least as good as 2.04 %
    assert e_l / e_n == pytest.approx(0.703, abs=0.01)
    t_l, t_n = validate(pl, [test_rec])[0]["nrmse"], validate(pn, [test_rec])[0]["nrmse"]
    assert t_l == pytest.approx(0.0957, abs=0.002) and t_n == pytest.approx(0.0872, abs=0.002)


def test_shipped_measured_fit_passes_the_gates_parameter_checks(data_dir):
    """Issue 16 item 8: the fit of measured data passes the conditions the gate checks, eqs. (6), (10), (14)."""
    from telemicro_contract.conditions import slave_conditions

    p = load_parameters(data_dir / "parameters" / "piezo_dbo_lugre.json", "slave")
    conds = {c.id: c for c in slave_conditions(p)}
    assert set(conds) == {"lugre_parameters", "lugre_passivity", "slave_passivity"}
    assert all(c.passed for c in conds.values()), [c.message for c in conds.values() if not c.passed]
    assert p["Fc"] <= p["Fs"] and p["M2"] == pytest.approx(2.17)  # M2 held: freeing it found no lower misfit


def test_fitted_lugre_response_has_only_odd_harmonics(data_dir, rec):
    """The symmetry argument of harmonic_floor, checked on a fitted model: the simulated
    periodic response (20-40 s) has even harmonics below 1e-3 of the fundamental."""
    p = load_parameters(data_dir / "parameters" / "piezo_dbo_lugre.json", "slave")
    y = simulate_experiment(p, rec)[rec.time >= 20.0][:4000]
    spec = np.abs(np.fft.rfft(y.reshape(20, 200).mean(axis=0)))
    assert spec[1] > 0 and max(spec[2], spec[4], spec[6]) < 1e-3 * spec[1]
    assert spec[3] > 1e-3 * spec[1]  # odd distortion is there


def test_multistart_from_the_paper_values_beats_linear_on_unseen_data(rec):
    """One start each, M2 and K2 held (shorter than the shipped 16-start fit: ~11 s): LuGre
    fitted on 0-10 s from Tables II-III, linear from the same start; ratio on 20-40 s measured
    0.722 (2.074 %; 0.718 when fitted on 0-20 s, twice the time)."""
    part = rec.segment(0, 10)
    lug, rows = multistart_fit([part], paper_parameters("slave"), starts=1, timeout=None)
    lin, _ = linear_fit([part], paper_parameters("slave"), starts=1, fix={"K2": 3e5}, timeout=None)
    assert rows[0].status == "Solve_Succeeded"
    ratio = unseen(lug.params, rec) / unseen(lin.params, rec)
    assert 0.69 <= ratio < 0.75


def test_bad_input_is_named(rec):
    with pytest.raises(ParameterError, match="too few samples"):
        harmonic_floor(rec, range(1, 40), (0.0, 0.05))
    with pytest.raises(ParameterError, match="at least 1 start"):
        lugre_starts(paper_parameters("slave"), 0, ["sigma0"])
    with pytest.raises(ParameterError, match="cannot spread"):
        lugre_starts(paper_parameters("slave"), 3, ["K2"])
