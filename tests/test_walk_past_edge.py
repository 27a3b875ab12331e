"""A held M2 the full-rate records reject is walked past the first value they accept while their score
still points on with a step longer than its own standard deviation (``structure.M2_WALK_ON_F``): that
first value lies on the edge of the accepted set, not at the records' best."""
from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from bench_convergence import NRMSE_RATIO_TARGET, rig_truth, study_case  # noqa: E402


def test_a_light_stage_loop_holds_m2_at_the_records_best_not_the_edge():
    # benchmarks/rigs/rig1.toml: M2 0.25 kg, the 2 s 1 Hz loop of the study (seed 100).  Held at the
    # first accepted value on main: M2 0.686 kg (F = 4.51 there, its step -1.23 in log M2), 3 Hz 1.24x.
    truth, _ = rig_truth(str(ROOT / "benchmarks" / "rigs" / "rig1.toml"))
    r = study_case(truth, "loop", 2.0, 0.2, seed=100)
    assert r["success"] and r["m2"] == "held"
    m2 = next(d for d in r["decisions"] if d["what"] == "M2")
    assert "0.217 kg: F = " in m2["detail"], m2["detail"]
    assert r["params"]["M2"] < 0.4, r["params"]["M2"]  # truth 0.25 kg; the edge 0.686 kg
    assert r["ratio"] <= NRMSE_RATIO_TARGET, r["ratio"]
    assert r["worst_sigma"] <= 3.0
