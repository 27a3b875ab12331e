"""`make demo`'s chain, shortened to 2 s of scenario: every stage runs and its numbers hold."""
import pytest

from telemicro_demo import demo


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    return demo.run(tmp_path_factory.mktemp("demo") / "out", duration=2.0)


def test_gate_refuses_table_iv_and_passes_the_deployed_design(report):
    assert report["check_paper_table_iv"]["passed"] is False
    assert report["check"]["passed"] is True and report["check"]["checks"] == 24


def test_simulation_energy_audit_holds(report):
    s = report["simulation"]
    assert s["controller_energy_max"] <= s["energy_bound"]
    assert s["position_error_rms"] < 2e-6


def test_c_loop_on_the_sim_rig_matches_the_python_simulation(report):
    r, c = report["run"], report["c_vs_python"]
    assert r["safe_state"] is None and r["log_dropped"] == 0
    assert r["cycles"] + r["missed_deadlines"] == pytest.approx(20000, abs=2)
    assert c["samples_compared"] == r["cycles"]
    assert c["q2_max_abs_difference_m"] < 1e-12 and c["theta_max_abs_difference_rad"] < 1e-9


def test_identification_stage_recovers_the_shipped_truth(report):
    # the shipped experiments are synthetic with Tables I-III as truth (data/README.md)
    m = report["identify"]["master"]
    assert m["a"]["value"] == pytest.approx(67.0, rel=0.01) and m["k"]["value"] == pytest.approx(648.1, rel=0.01)
    s = report["identify"]["slave"]
    assert s["M2"]["value"] == pytest.approx(2.17, rel=0.02)
    assert s["sigma1"]["value"] == pytest.approx(800.0, rel=0.05)
    for v in report["identify"]["validation"]:
        assert v["nrmse"] < 0.005  # other frequencies than the fit's 1 Hz


def test_measured_record_goes_identify_check_generate(report):
    """Issue 16 item 8: one fit command on the measured piezo loop (only K2), its parameters pass the
    gate in the deployed design and C is generated from it."""
    m = report["measured"]
    assert m["unseen_nrmse"] <= 0.0204                 # docs/real_data.md: 2.017 %
    p = m["parameters"]
    assert p["K2"] == 3e5 and p["Fc"] <= p["Fs"]
    assert m["check"]["passed"] and m["check"]["checks"] == 24
    assert "tm_design.c" in m["generated"] and "manifest.json" in m["generated"]


def test_measured_family_member_goes_identify_check_generate(report):
    """Issue 15 item 5: the same record with the quadratic actuator term reaches at most half the
    best linear model's unseen NRMSE (docs/real_data.md: linear 2.871 %; measured 0.844 %), and its
    parameters pass the gate (the voltage range narrowed by --suggest where phi turns over) into C."""
    f = report["measured"]["family"]
    assert f["unseen_nrmse"] <= 0.5 * 0.02871
    assert f["parameters"]["K_quad"] != 0.0
    assert f["check"]["passed"] and f["check"]["failed"] == []
    assert "tm_design.c" in f["generated"] and "manifest.json" in f["generated"]
