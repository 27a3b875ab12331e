"""A Stribeck curve the F-test fits but the records do not place (``stribeck_curve.profile_fitted_curve``):
its intervals checked against the full-rate profile of the misfit over v_st, and the response at
another input checked over the curves that profile does not reject.

The case: rig 2 of the lead's session 11 (a 0.5 kg stage, Fc/Fs = 0.667 with v_st = 1e-4 m/s, 2.2x
the 1 Hz loop's peak |q2dot|), a 1 s loop.  The fit's answer (Fc/Fs 0.874, v_st 5.0e-5 m/s) sits in a
valley where the drop's depth and v_st trade: before the profile (main 1bda05f) the report called
Fc/Fs identifiable 10.8 std from the truth, v_st's interval ended at 7.0e-5 m/s, and the response
check called the 3 Hz response determined (1.6x the noise) while the fit validates there at 8.2x the
floor.  The profile's set reaches v_st 7.5e-5 m/s and Fc/Fs 0.78, so Fc/Fs is no longer called
identifiable; the truth's v_st stays outside, M2 being held at 1.3 kg (truth 0.5 kg) on this loop
(5 s CPU)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_convergence import SIGMA_TARGET, STRIBECK, identifiable_errors, records, response_check  # noqa: E402

from telemicro_id.estimation import fit  # noqa: E402
from telemicro_id.parameters import paper_parameters  # noqa: E402

RIG2 = dict(M2=0.5, B2=316.0, K2=2.0e5, K_prime=0.2194, sigma0=1.0e5, sigma1=800.0, sigma2=1.0e4,
            Fc=1.0, Fs=1.5, v_st=1.0e-4)


def test_a_fitted_curve_the_loop_does_not_place_is_not_called_identifiable_and_its_response_not_determined():
    truth = paper_parameters("slave").replace(**RIG2)
    res = fit(records(truth, "loop", 1.0, 0.2, 0), "slave", paper_parameters("slave"), fix={"K2": truth["K2"]})
    assert res.success, res.status
    dec = next(d for d in res.extra["decisions"] if d["what"] == STRIBECK)
    assert dec["fitted"] and "the full-rate profile over v_st" in dec["detail"], dec
    wrong = [(e["name"], round(e["sigmas"], 1)) for e in identifiable_errors(res, truth) if e["sigmas"] > SIGMA_TARGET]
    assert not wrong, wrong  # main: Fc/Fs identifiable 10.8 std off
    undetermined, _ = response_check(res)
    assert undetermined  # its profile set's curves differ at 3 Hz by several times the noise
