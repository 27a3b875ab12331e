"""A held M2 its records reject, whose walk finds no value they accept: the records' own data-based
estimates, M2 free on the score's side, restart the fit (inertia._restarted_inertia).

The case: the wider convergence study's truth 9 (``bench_convergence.py --truths 10 --seed 7 --ratio 0.9
--duration 1 --cases loop``; M2 0.272 kg, Fc/Fs 0.9, v_st 2.5x the loop's peak |q2dot|), its 1 s loop.
No decimated fit with M2 free converges; at the full-rate answer, M2 held at the paper's 2.17 kg, the
score test gives F = 1.64e3 against 10.9, and the walk's held fits (0.686 kg: F = 1.69e3) stay in the
wrong basin.  Before (main 51b536a): M2 reported contradicted, 3 Hz validation 54.3x the floor.  Now
the restart from the equation-error estimates reaches M2 0.2707 kg, F = 2.71e3 against 10.8, 1.25x the
floor (the fit from the truth on the same records: 1.20x), every identifiable within 1.1 sigma.
Measured 2026-12-17: 73 s wall at load 10 (about 35 s CPU)."""
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_convergence import SIGMA_TARGET, stribeck_truth, study_case  # noqa: E402


def test_a_rejected_m2_the_walk_cannot_move_is_restarted_from_the_records():
    rng = np.random.default_rng(7)
    truth, _ = [stribeck_truth(rng) for _ in range(10)][9]
    truth = truth.replace(Fc=0.9 * truth["Fs"])
    r = study_case(truth, "loop", 1.0, 0.2, seed=190)
    assert r["success"], r["status"]
    m2 = next(d for d in r["decisions"] if d["what"] == "M2")
    assert "score test F = " in m2["detail"] and "walked by factors" in m2["detail"], m2["detail"]  # the case
    assert m2["fitted"] and "restarted from the records' equation-error estimates" in m2["detail"], m2["detail"]
    assert abs(math.log(r["params"]["M2"] / truth["M2"])) < math.log(1.1), r["params"]["M2"]
    assert r["ratio"] <= 1.5, r["ratio"]  # 54.3 before; the fit from the truth 1.20
    assert r["worst_sigma"] <= SIGMA_TARGET, r["identifiable"]
