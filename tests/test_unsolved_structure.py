"""A structure no decimated fit converged on: the final stage goes on from the best point reached,
and what that point holds is a decision like any other -- tested at the answer, never taken from the
start value.

The case: a light, soft stage (M2 0.25 kg, K2 6e4 N/m, Fc/Fs 0.5, v_st 5e-5 m/s inside the step's
velocities), its 0.2 s step inside the P loop alone, fitted from the paper's values with K2 given.  No
structure fit converges in 40 iterations; the best point has the curve free and M2 at the paper's
2.17 kg.  Before (main 560f165) that hold was nobody's decision: no re-test ran, the fit made up for
the 8.7x wrong M2 with K', Fc, Fs 8-100x off and called v_st identifiable 32 sigma from the truth
(7.98e-5 +- 1.2e-6 m/s).  Now the held M2 gets the score test at the answer (F = 206 against 10.9 at
2.17 kg), and when no held value on its walk is accepted, the report says M2 is contradicted and
calls nothing identifiable.  Measured: 11 s CPU."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_convergence import SIGMA_TARGET, identifiable_errors  # noqa: E402

from telemicro_id.estimation import fit  # noqa: E402
from telemicro_id.experiments import load_experiment, save_experiment  # noqa: E402
from telemicro_id.parameters import ParameterSet, paper_parameters  # noqa: E402
from telemicro_id.synth import synth_slave_step  # noqa: E402

TRUTH = ParameterSet("slave", dict(M2=0.25, B2=120.0, K2=6.0e4, K_prime=0.3, sigma0=2.5e5, sigma1=400.0,
                                   sigma2=1500.0, Fc=0.2, Fs=0.4, v_st=5.0e-5))


def test_a_hold_no_fit_decided_is_tested_at_the_answer(tmp_path):
    save_experiment(synth_slave_step(TRUTH, noise=2e-9, seed=2), tmp_path / "step.csv")
    step = load_experiment(tmp_path / "step.csv")  # the record as a lab's file gives it (what was measured)
    res = fit([step], "slave", paper_parameters("slave"), fix={"K2": TRUTH["K2"]})
    assert res.success, res.status
    said = [n for n in res.notes if n.startswith("no structure fit converged")]
    assert said, res.notes  # the case this test is about
    m2 = next(d for d in res.extra["decisions"] if d["what"] == "M2")
    assert not m2["fitted"] and m2["detail"].startswith("no fit with it free converged; on the full-rate records")
    F = float(m2["detail"].split("score test F = ")[1].split()[0])
    assert F > 100, m2["detail"]  # the records reject the start value 2.17 kg
    wrong = [(e["name"], round(e["sigmas"], 1)) for e in identifiable_errors(res, TRUTH) if e["sigmas"] > SIGMA_TARGET]
    assert not wrong, wrong
