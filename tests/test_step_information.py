"""Short versions of two evidence scripts of issue 16 (items 6 and 7).

``benchmarks/step_information.py``: a 0.2 s step alone cannot carry the 3 Hz response -- on a
convergence-study truth there is a parameter set the step record cannot tell from the truth
(noise-normalised discrepancy <= 4 and cost increase <= 4) that validates at more than 1.2x the
3 Hz noise floor, so no estimator can meet the step-alone target there.

``benchmarks/bench_scipy_study.py``: the verdict rules (a lower bound when the baseline never
reaches our misfit), the tuned baseline's restarts and stop, and its bad input.
"""
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_scipy_study  # noqa: E402
import step_information  # noqa: E402
from bench_convergence import NRMSE_RATIO_TARGET, stribeck_truth  # noqa: E402


@pytest.fixture(scope="module")
def truth3():
    rng = np.random.default_rng(0)
    return [stribeck_truth(rng)[0] for _ in range(4)][3]


def test_a_step_cannot_tell_a_set_that_misses_the_3hz_target(truth3):
    """Truth 3 (the one whose step fit from the truth converges, at 3.2x the floor): the line search
    alone (measured 1.1 s CPU: D 4.00, cost increase -0.77, 3 Hz ratio 3.39, M2 x0.894)."""
    r = step_information.counterexample(truth3, 3, "step", random=0)
    assert r["D"] <= step_information.BOUND and r["cost_increase"] <= step_information.BOUND
    assert r["ratio"] > 2.0 * NRMSE_RATIO_TARGET  # measured 3.39
    # and no estimator can meet the target in both worlds: its 3 Hz output is half their distance from one
    assert r["any_estimator"] > 1.5 * NRMSE_RATIO_TARGET  # measured 1.9
    assert 1900 < r["seen_cost_truth"] < 2100  # the truth's own misfit is the noise's: 2000 samples, chi-square
    p = r["params"]
    assert all(v > 0 for v in p.values()) and p["Fc"] <= p["Fs"]  # a physical slave (eq. (6))
    assert 0.8 < r["moved"]["M2"] < 0.95  # the inertia the step does not see: measured x0.894
    # the integrator is not what hides it: 4 sub-steps per sample tell the two apart no better
    assert r["D_fine"] <= step_information.BOUND


def test_step_information_bad_input_exits_2(capsys):
    assert step_information.main(["--truths", "x-1"]) == 2
    assert "--truths 'x-1'" in capsys.readouterr().err
    assert step_information.main(["--truths", "3", "--factor", "1"]) == 2


def test_scipy_study_verdict_is_a_lower_bound_when_never_reached():
    never = {"reached_ours_cpu_s": None, "cpu_s": 123.7, "status": "CPU budget of 112 s reached (best point kept)"}
    kind, k, text = bench_scipy_study.verdict(9.34, never)
    assert kind == "budget" and math.isclose(k, 123.7 / 9.34) and text.startswith("never, >= 13.2x")
    assert bench_scipy_study.meets(kind, k, 0.000731, 0.001393)
    assert not bench_scipy_study.meets(kind, k, 0.002, 0.001393)  # ours worse: not "equal or better"
    gave = {"reached_ours_cpu_s": None, "cpu_s": 48.6, "status": "scipy: `xtol` termination condition is satisfied."}
    kind, k, _ = bench_scipy_study.verdict(5.01, gave)
    assert kind == "gave up" and not bench_scipy_study.meets(kind, k, 0.000058, 0.000111)  # 9.7x < 10x
    got = {"reached_ours_cpu_s": 142.5, "cpu_s": 264.6, "status": "scipy: `xtol`"}
    kind, k, _ = bench_scipy_study.verdict(4.16, got)
    assert kind == "reached" and math.isclose(k, 142.5 / 4.16) and bench_scipy_study.meets(kind, k, 0.000094, 0.000135)


def test_scipy_study_verdict_on_wall_time_reads_the_wall_clock():
    bl = {"reached_ours_cpu_s": 29.3, "cpu_s": 37.0, "reached_ours_s": 17.5, "seconds": 22.0, "status": "reached"}
    assert bench_scipy_study.verdict(3.25, bl)[:2] == ("reached", 29.3 / 3.25)
    kind, k, text = bench_scipy_study.verdict(2.23, bl, "wall")
    assert kind == "reached" and math.isclose(k, 17.5 / 2.23) and text.endswith("17.5 s wall)")
    assert not bench_scipy_study.meets(kind, k, 0.000809, 0.000810)  # 7.8x on wall: missed
    never = dict(bl, reached_ours_cpu_s=None, reached_ours_s=None, status="CPU budget of 28 s reached")
    assert bench_scipy_study.verdict(2.0, never, "wall")[:2] == ("budget", 11.0)


def test_scipy_study_bad_input_exits_2(capsys):
    assert bench_scipy_study.main(["--truths", "a"]) == 2
    assert "--truths 'a'" in capsys.readouterr().err
    assert bench_scipy_study.main(["--truths", "0", "--starts", "nowhere"]) == 2
    assert "nowhere" in capsys.readouterr().err
    assert bench_scipy_study.main(["--truths", "0", "--ratio", "1.5"]) == 2
    assert "--ratio <= 1 (got 1.5)" in capsys.readouterr().err
    assert bench_scipy_study.main(["--truths", "0", "--duration", "0"]) == 2
    assert "--duration > 0 (got 0)" in capsys.readouterr().err


@pytest.fixture(scope="module")
def short_loop(truth3):
    """50 ms of truth 3's 1 Hz loop: cheap simulations for the tuned baseline's bookkeeping."""
    from telemicro_id.synth import synth_slave_sine
    return [synth_slave_sine(truth3, frequency=1.0, duration=0.05, seed=130)]


def test_tuned_baseline_restarts_from_its_answer_within_one_cpu_budget(truth3, short_loop):
    """Loose tolerances make each least_squares leg stop early: the tuned baseline restarts from its own
    answer (a restart that descends is followed by another), one CPU budget over all legs, and a trace
    of strictly decreasing misfits on one clock."""
    from bench_fit import baseline_start
    # a budget of 3 s CPU: at load 8 a 1.5 s one was once spent inside the first leg (CPU seconds stretch
    # with the machine's load too); at load 7, 1.5 s gave 3 legs and 3 s gave 7
    bl = bench_scipy_study.TunedBaseline(short_loop, baseline_start(truth3, short_loop, "paper"), 3.0, -math.inf,
                                         tol={"xtol": 1e-2, "ftol": 1e-2, "gtol": 1e-2})
    b = bl.run()
    assert b["legs"] >= 2, b["status"]
    assert b["status"].startswith(("stationary", "CPU budget")), b["status"]
    assert b["cpu_s"] < 3.0 + 1.0  # one budget for all legs (a residual may finish after it); measured 3 legs
    cpu, m = [c for _, c, _ in b["trace"]], [x for _, _, x in b["trace"]]
    assert all(x > y for x, y in zip(m, m[1:])) and all(x <= y for x, y in zip(cpu, cpu[1:]))
    assert m[-1] < 0.5 * m[0]  # it descended
    assert math.isclose(bl.misfit(b["params"]), m[-1], rel_tol=1e-6)  # the answer is the trace's last point


def test_a_leg_started_with_its_budget_spent_keeps_the_best_point_so_far(truth3, short_loop):
    """A leg can start when the CPU budget is already spent (a loaded machine): its first residual stops it
    before it evaluates a point.  It keeps the start (it crashed on ``params(None)`` in a suite run at load 8)."""
    from bench_fit import baseline_start
    start = baseline_start(truth3, short_loop, "paper")
    bl = bench_scipy_study.TunedBaseline(short_loop, start, -1.0, -math.inf)
    b = bl.run()
    assert b["status"].startswith("CPU budget"), b["status"]
    assert b["legs"] == 1 and b["trace"] == []
    assert all(math.isclose(b["params"][n], start[n], rel_tol=1e-12) for n in start.names)


def test_tuned_baseline_stops_once_it_reaches_the_target(truth3, short_loop):
    """Reaching the misfit to reach decides the verdict: it stops there (measured 12 simulations, 0.1 s)."""
    from bench_fit import baseline_start
    bl = bench_scipy_study.TunedBaseline(short_loop, baseline_start(truth3, short_loop, "paper"), 4.0, math.inf)
    target = 0.9 * bl.misfit(bl.start)
    bl.target = target
    b = bl.run()
    assert b["status"].startswith("reached our misfit"), b["status"]
    assert b["trace"][-1][2] <= target < b["trace"][0][2]
    assert math.isclose(bl.misfit(b["params"]), b["trace"][-1][2], rel_tol=1e-6)


def test_the_multistart_baselines_drawn_starts_are_deterministic_physical_and_spread(truth3):
    """Where the tuned baseline ends stationary, the multi-started one draws its next start around its
    best point: the same draws for the same seed, Fc <= Fs (eq. (6)) and v_st inside its box, each
    log-factor spread by SPREAD (0.5) -- the Fc/Fs factor one-sided where the best point sits at Fc = Fs."""
    from bench_convergence import records
    from bench_fit import baseline_start

    recs = records(truth3, "loop", 0.05, 0.2, 130)
    start = baseline_start(truth3, recs, "paper")
    draws = []
    for seed in (5, 5, 6):
        bl = bench_scipy_study.MultiStartBaseline(recs, start, 1.0, math.inf, np.random.default_rng(seed))
        draws.append([bl.drawn_start(start) for _ in range(200)])
    assert [list(d.vector()) for d in draws[0]] == [list(d.vector()) for d in draws[1]]
    assert list(draws[0][0].vector()) != list(draws[2][0].vector())
    lo, hi = bl.v_bounds
    for d in draws[0]:
        assert 0 < d["Fc"] <= d["Fs"] and lo <= d["v_st"] <= hi and all(v > 0 for v in d.values())
    m2 = np.log([d["M2"] / start["M2"] for d in draws[0]])
    assert abs(np.mean(m2)) < 0.1 and 0.4 < np.std(m2) < 0.6  # N(0, 0.5) in log M2
