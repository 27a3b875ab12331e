"""A fit whose screen meets a start where the sensitivities overflow says so in a note, not in numpy
warnings that reach the user's terminal (``identifiability.predicted_std`` raises a named
``FloatingPointError`` instead, and the screen's note says the point was skipped).

The case: a light, soft stage with a strong Stribeck drop (M2 0.12 kg, K2 1.5e4 N/m, Fc/Fs 0.3, v_st
1e-4 m/s, inside the tracked velocities) logged in a PI position loop tracking 20 um at 2 Hz, the only
record.  Before, `telemicro-id fit` printed four RuntimeWarnings ("overflow encountered in matmul",
"invalid value encountered in matmul") from the Stribeck screen's data-based candidate; the fit itself
recovers the truth (M2 0.1199 +- 0.0001 kg; 3 Hz open-loop validation 0.0057 %, the truth's)."""
import warnings

import pytest

from telemicro_id.estimation import fit
from telemicro_id.parameters import ParameterSet, paper_parameters
from telemicro_id.synth import synth_slave_tracking

TRUTH = ParameterSet("slave", dict(M2=0.12, B2=40.0, K2=1.5e4, K_prime=0.08, sigma0=4e4, sigma1=60.0, sigma2=150.0,
                                   Fc=0.06, Fs=0.2, v_st=1e-4))


def test_a_screen_point_out_of_range_is_a_note_not_a_warning():
    log = synth_slave_tracking(TRUTH, 20e-6, 2.0, duration=2.0, noise=2e-9, seed=11)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        res = fit([log], "slave", paper_parameters("slave"), fix={"K2": TRUTH["K2"]})
    assert not [str(w.message) for w in seen if issubclass(w.category, RuntimeWarning)]
    assert any("the sensitivities are not finite at this point" in n for n in res.notes), res.notes
    assert res.success, res.status
    assert res.params["M2"] == pytest.approx(TRUTH["M2"], rel=0.01)
    assert res.params["Fc"] / res.params["Fs"] == pytest.approx(0.3, rel=0.01)


def test_a_column_the_output_does_not_see_is_unseen_without_a_warning():
    """A free column with no sensitivity (scale 1e-300, whose square underflows to 0) has an infinite
    variance; before, ``_free_covariance`` printed "divide by zero encountered in divide" (seen on the
    convergence study's truth 10, loop + step, session 10)."""
    import numpy as np

    from telemicro_id.identifiability import _free_covariance

    rng = np.random.default_rng(0)
    J = np.column_stack([rng.standard_normal(200), np.zeros(200), rng.standard_normal(200)])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        C = _free_covariance([(J, np.zeros((200, 0)))], 3)
    assert np.isinf(C[1, 1]) and np.all(np.isfinite(np.diag(C)[[0, 2]]))
    assert C[0, 0] == pytest.approx(1.0 / (J[:, 0] @ J[:, 0]), rel=0.05)
