"""Several slave records: when the joint fit from the first record's answer fails or is a poor fit, the
other records are fitted alone in turn and the joint fit started from each answer
(``estimation._joint_from_next``) before the data-based one."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from bench_convergence import NRMSE_RATIO_TARGET, SIGMA_TARGET, stribeck_truth, study_case  # noqa: E402


def test_a_poor_joint_fit_from_the_step_gives_way_to_the_one_from_the_loop():
    # the wider set's truth 2 (bench_convergence --truths 10 --seed 7 --ratio 0.9 --duration 1): its 0.2 s,
    # 52 V step has the longer path; the joint fit from the step's answer "ends better on all records"
    # than the step's answer but is a poor fit (3 Hz 130x the floor, Fs 141 sigma off, exit 1 on main)
    rng = np.random.default_rng(7)
    truth = [stribeck_truth(rng) for _ in range(3)][2][0]
    truth = truth.replace(Fc=0.9 * truth["Fs"])
    r = study_case(truth, "loop+step", 1.0, 0.2, seed=120)
    assert r["success"] and not r["poor"]
    assert "slave_sine_1Hz fitted alone next" in r["notes"][0], r["notes"][0]
    assert r["ratio"] <= NRMSE_RATIO_TARGET, r["ratio"]
    assert r["worst_sigma"] <= SIGMA_TARGET, r["identifiable"]
