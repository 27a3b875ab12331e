"""A Stribeck curve the decimated F-test held flat, tested again on the full-rate records
(``stribeck_curve.retest_flat_curve``): the score test of a drop below Fs over the records' velocities,
then a full-rate profile over v_st and the curve refitted at full rate when the drop is significant;
the reported intervals cover every curve the records do not reject.

The case: a draw of the convergence study's truths (seed 7, the 4th) with Fc/Fs = 0.9 and the drop's
velocity at 0.23x the loop's peak |q2dot|, on a 1 s loop: no curve-free fit converges on the
decimated records.  Before the re-test (main 05d72da) the flat curve was kept and the fit validated
at 42x the floor on a 1 s, 3 Hz record; with it, the drop's score test gives F = 3.02e3 against 13.9
at full rate, the refit F = 1.61e4 against 6.91 (Fc/Fs 0.9, the truth's), and the fit validates at
1.19x on the 0.5 s one used here (9 s CPU)."""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_convergence import NRMSE_RATIO_TARGET, SIGMA_TARGET, STRIBECK, stribeck_truth, study_case  # noqa: E402


def _wider_set_case(index: int, seed: int):
    """A 1 s loop of the wider set's truth ``index`` (seed 7, Fc/Fs = 0.9), fitted and scored on a 0.5 s
    validation record: ``(study row, the Stribeck curve's decision)``."""
    rng = np.random.default_rng(7)
    truth = [stribeck_truth(rng)[0] for _ in range(index + 1)][index]
    r = study_case(truth.replace(Fc=0.9 * truth["Fs"]), "loop", duration=1.0, step=0.2, seed=seed, validation=0.5)
    assert r["success"], r["status"]
    return r, next(d for d in r["decisions"] if d["what"] == STRIBECK)


def test_a_flat_curve_the_full_records_reject_is_freed_and_reaches_the_floor():
    r, detail = _wider_set_case(3, seed=103)
    assert detail["fitted"] and "refitted at full rate" in detail["detail"], detail
    assert r["ratio"] <= NRMSE_RATIO_TARGET, (r["nrmse"], r["floor"])
    wrong = [(e["name"], round(e["sigmas"], 1)) for e in r["identifiable"] if e["sigmas"] > SIGMA_TARGET]
    assert not wrong, wrong
    assert {"K_prime", "sigma0"} <= {e["name"] for e in r["identifiable"]}


def test_a_drop_seen_only_as_curvature_gives_intervals_that_cover_the_truth():
    """The wider set's truth 5 (seed 7, the 6th draw, Fc/Fs = 0.9): a 10 % drop at v_st = 2.1x the 1 s
    loop's peak |q2dot|.  The decimated F-test holds the curve flat; on the full records the drop's
    score is significant (F = 15.7 against 13.8).  Before the profile (main bdb0875) the one free refit
    slid to v_st = 8.8e-8 m/s, the curve stayed flat and B2+sigma2 was called identifiable 4.0 sigma
    from the truth.  The full-rate v_st profile fits the drop (F = 7.89 against 6.91), the curves it
    does not reject (Fc/Fs 0.85-0.96) widen the intervals, and B2+sigma2 lands 0.2 sigma off."""
    r, detail = _wider_set_case(5, seed=150)
    assert detail["fitted"] and "the full-rate v_st profile" in detail["detail"], detail
    errs = {e["name"]: e for e in r["identifiable"]}
    assert "B2+sigma2" in errs, sorted(errs)
    assert errs["B2+sigma2"]["sigmas"] <= SIGMA_TARGET, errs["B2+sigma2"]
    assert "Fc/Fs" not in errs and "v_st" not in errs  # the valley: depth and v_st trade
    wrong = [(n, round(e["sigmas"], 1)) for n, e in errs.items() if e["sigmas"] > SIGMA_TARGET]
    assert not wrong, wrong
