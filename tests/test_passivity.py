"""The passivity gate on the paper's designs: the numbers the issue states, both parameter sets.

Only the Table IV report runs the sampled loop's checks too (tests/test_sampled_loop.py tests
them); the others are about the paper's 22 conditions and their suggestions (``sampled=False``)."""
import math

import pytest

from telemicro_design.design import load_design
from telemicro_design.passivity import (CHECK_IDS, FLYWHEEL_SAFETY, check_design, decay_rate_max,
                                        decay_rate_max_sdp, delta_v_max, lugre_rho, run_checks,
                                        suggest_design)

M_E = 1.674346291070963  # Table IV's M1 = 7.3304, M2 = 2.17


@pytest.fixture(scope="module")
def paper(root):
    return load_design(root / "data/designs/paper_table_iv.toml")


@pytest.fixture(scope="module")
def report(paper):
    return check_design(paper)


def test_table_iv_outcome(report):
    from telemicro_design.sampled_loop import CHECK_IDS as SAMPLED_IDS

    ids = [c.id for c in report.checks]
    paper_ids = [i for i in CHECK_IDS if i not in ("actuator_invertible", "spring_monotone")]  # only with K_quad, K_pos
    assert ids == paper_ids * 2 + list(SAMPLED_IDS)  # the paper's 22, then the sampled loop's 2
    assert [c.parameters for c in report.checks] == ["identified"] * 11 + ["believed"] * 11 + ["identified"] * 2
    assert {(c.id, c.parameters) for c in report.failed()} == {("delta_v", "identified"),
                                                               ("delta_v", "believed")}
    assert not report.passed
    dv = report.get("delta_v")
    assert (dv.lhs, dv.relation) == (5.0, "<=")
    assert dv.rhs == pytest.approx(0.915, abs=5e-4)
    assert dv.margin == pytest.approx(0.915 - 5.0, abs=5e-4)
    rho = report.get("lugre_passivity")
    assert rho.margin == pytest.approx(1.966e4, rel=1e-3)
    assert rho.margin == pytest.approx(2e4 - 800 * 3 / 7, rel=1e-12)
    assert report.get("decay_rate").rhs == pytest.approx(0.12, abs=1e-6)
    assert report.get("proposition_1").rhs == pytest.approx(0.12, rel=1e-12)  # 2 eps
    L1 = report.get("flywheel_L1")
    assert L1.lhs == pytest.approx(40.5) and L1.relation == ">"
    assert L1.rhs == pytest.approx(6.44, abs=5e-3) and L1.passed
    mu = report.derived["identified"]["mu"]
    assert L1.rhs == pytest.approx(4.5 + abs(mu) / (1 + mu) * 2.0, rel=1e-12)
    assert report.get("flywheel_E1").rhs == pytest.approx(2.0)  # V0 = 0: only M_f f_o^2 / 2
    assert report.get("slave_passivity").lhs == pytest.approx(1078.67 + 2e4)


def test_believed_parameters_change_the_numbers(report):
    b = report.get("delta_v", "believed")
    assert b.rhs == pytest.approx(math.sqrt(14.13 * 1.5 / 15.63 / 2), rel=1e-6)  # 0.823
    assert report.get("lugre_passivity", "believed").margin == pytest.approx(4e4 - 1600 * 6 / 14)
    assert report.get("flywheel_L1", "believed").rhs > report.get("flywheel_L1").rhs
    assert report.derived["believed"]["M_E"] == pytest.approx(14.13 * 1.5 / 15.63)


def test_shape_flywheels_off_fails_e1_e2(root):
    r = check_design(load_design(root / "data/designs/paper_shape_flywheels_off.toml"), sampled=False)
    failed = {c.id for c in r.failed()}
    assert failed == {"delta_v", "flywheel_E1", "flywheel_E2"}
    assert r.get("flywheel_E1").rhs == pytest.approx(0.5 * 30 ** 2)
    assert r.get("flywheel_E2").rhs == pytest.approx(0.5 * 35 ** 2)
    s = r.suggestions
    assert s["flywheels.E1.x0"]["suggested"] == pytest.approx(math.sqrt(FLYWHEEL_SAFETY) * 30, rel=1e-2)
    assert s["flywheels.E1.x0"]["suggested"] >= math.sqrt(FLYWHEEL_SAFETY) * 30
    assert s["flywheels.E2.x0"]["suggested"] >= math.sqrt(FLYWHEEL_SAFETY) * 35
    assert check_design(r.corrected, sampled=False).passed


def test_locked_flywheels_off_initial_conditions_still_hold(root):
    r = check_design(load_design(root / "data/designs/paper_locked_flywheels_off.toml"), sampled=False)
    assert {c.id for c in r.failed()} == {"delta_v"}
    assert r.get("flywheel_L1").rhs == pytest.approx(0.5 * 49 + 1.9387, abs=1e-3)
    assert r.get("flywheel_L2").margin == pytest.approx(3.4)


def test_corrected_preset_passes_everything(root):
    r = check_design(load_design(root / "data/designs/corrected_table_iv.toml"), sampled=False)
    assert r.passed and not r.failed() and r.suggestions == {}
    assert min(c.margin for c in r.checks) > 0
    assert r.get("delta_v", "believed").margin == pytest.approx(0.823422 - 0.82, abs=1e-6)


def test_suggestion_is_the_largest_admissible_delta_v(paper, report):
    s = report.suggestions["controller.delta_v"]
    assert s["current"] == 5.0 and s["suggested"] == 0.823  # min over both sets, 3 digits down
    assert report.corrected.controller["delta_v"] == 0.823
    assert check_design(report.corrected, sampled=False).passed


def test_suggestions_fix_gamma_flywheels_with_v0(paper):
    bad = paper.replace(controller={"gamma": 0.2}, bounds={"V0": 1e-2})
    r = check_design(bad, sampled=False)
    failed = {c.id for c in r.failed()}
    # E1 holds only thanks to the inadmissible delta_v = 5; it fails once gamma and delta_v
    # are corrected, and the second round of suggestions raises its initial speed
    assert failed == {"proposition_1", "decay_rate", "delta_v", "flywheel_E2"}
    assert "(43), so this bound is not valid" in r.get("flywheel_E1").message
    assert r.suggestions["controller.gamma"]["suggested"] == pytest.approx(0.119)
    fixed = r.corrected
    assert fixed.controller["gamma"] == pytest.approx(0.119)
    assert check_design(fixed, sampled=False).passed
    # E1 initial energy = 1.2 x its bound (42) with the corrected gamma and delta_v
    e1 = fixed.flywheels["E1"]
    bound = 0.5 * 4 + 2 * 4.0 / (0.119 * 0.823) * math.sqrt(1e-2)
    assert r.suggestions["flywheels.E1.x0"]["current"] == 2.4
    assert math.sqrt(2 * FLYWHEEL_SAFETY * bound) == pytest.approx(4.9401, abs=1e-4)
    assert e1["x0"] == 4.95  # rounded up to 3 significant digits
    assert 0.5 * e1["x0"] ** 2 >= FLYWHEEL_SAFETY * bound


def test_lyapunov_failure_suggests_eps_then_the_rest(paper):
    r = check_design(paper.replace(controller={"epsilon": 2e3}), sampled=False)
    assert not r.get("lyapunov_positive_definite").passed
    assert math.isnan(r.get("delta_v").rhs) and not r.get("delta_v").passed
    eps = r.suggestions["controller.epsilon"]["suggested"]
    assert eps == pytest.approx(0.5 * math.sqrt(5e6 / (14.13 * 2.17 / (14.13 + 2.17))), rel=5e-3) \
        or eps == pytest.approx(0.5 * math.sqrt(5e6 / M_E), rel=5e-3)
    assert r.corrected is not None and check_design(r.corrected, sampled=False).passed


def test_lugre_violation_gets_no_automatic_fix(paper):
    # sigma2 = 300 < sigma1 (Fs - Fc)/Fc = 342.9: (10) fails, B2 + sigma2 still passes
    bad = paper.replace(slave={**paper.slave, "sigma2": 300.0}, believed={"sigma2": 300.0})
    r = check_design(bad, sampled=False)
    lp = r.get("lugre_passivity")
    assert not lp.passed and lp.margin == pytest.approx(300 - 800 * 3 / 7)
    assert r.get("slave_passivity").passed
    assert r.suggestions["slave.lugre_passivity"]["suggested"] is None
    _, _, ok = suggest_design(bad)
    assert not ok


def test_decay_rate_scipy_against_cvxpy_sdp():
    for eps, Kv, Kp, me in [(0.06, 7.45, 5e6, M_E), (0.5, 3.0, 1.0, 1.0), (0.2, 2.0, 0.3, 1.0)]:
        g = decay_rate_max(eps, Kv, Kp, me)
        assert g == pytest.approx(decay_rate_max_sdp(eps, Kv, Kp, me), abs=1e-5 * max(1, g))
    # a case where the coupling eps Kv q qE' matters: gamma_max well below 2 eps
    # (25) is stricter than Proposition 1 when the coupling eps Kv qE qE' of (24) matters
    assert decay_rate_max(0.5, 3.0, 1.0, 1.0) == pytest.approx(0.690599, abs=1e-6)  # 2 eps = 1
    assert math.isnan(decay_rate_max(10.0, 1.0, 1.0, 1.0))


def test_helpers():
    assert delta_v_max(0.06, 5e6, M_E) == pytest.approx(0.91497, abs=1e-5)
    assert math.isnan(delta_v_max(10.0, 1.0, 1.0))
    assert lugre_rho(800, 2e4, 7, 10) == pytest.approx(19657.142857)


def test_json_shape(report):
    d = report.to_dict()
    assert set(d) >= {"passed", "checks", "suggestions"} and d["passed"] is False
    assert set(d["checks"][0]) >= {"id", "equation", "passed", "lhs", "rhs", "margin", "message",
                                   "parameters"}
    assert "controller.delta_v" in d["suggestions"]
    assert run_checks(report.design, believed=True)[5].to_dict()["parameters"] == "believed"


def test_fitted_slave_points_to_slave_passivity(tmp_path, paper, root):
    """The fit's "only B2+sigma2 is identifiable" reaches the gate through the parameter file;
    a file without it (or inline values) gets no such note."""
    from telemicro_id.parameters import ParameterSet, save_parameters
    fitted = ParameterSet("slave", dict(paper.slave), combinations=["B2+sigma2"])
    save_parameters(fitted, tmp_path / "fit.json")
    save_parameters(paper.slave, tmp_path / "plain.json")
    text = (root / "data/designs/paper_table_iv.toml").read_text()
    start, end = text.index("\n[slave]") + 1, text.index("\n[scaling]") + 1
    for name in ("fit", "plain"):
        (tmp_path / f"{name}.toml").write_text(text[:start] + f'[slave]\nfile = "{name}.json"\n\n' + text[end:])
    d = load_design(tmp_path / "fit.toml")
    assert d.slave.combinations == ("B2+sigma2",) and d.replace(controller={"Kv": 8.0}).slave.combinations
    r = check_design(d, sampled=False)
    assert ("fit.json, a fit that identifies only B2+sigma2: rely on slave_passivity"
            in r.get("lugre_passivity").message)
    assert "a fit that" not in r.get("lugre_passivity", "believed").message
    assert r.get("lugre_passivity").margin == pytest.approx(19657.142857)
    plain = check_design(load_design(tmp_path / "plain.toml"), sampled=False)
    assert "a fit that" not in plain.get("lugre_passivity").message
    assert plain.get("lugre_passivity").margin == r.get("lugre_passivity").margin


def test_report_notes_the_printed_b_e(report):
    assert any("337.48" in n and "667.81" in n for n in report.derived["notes"])
    assert "note: B_E as printed in (19)" in report.format_table()
    assert report.derived["identified"]["M_E"] == pytest.approx(M_E)


def test_fc_above_fs_fails_lugre_parameters(paper):
    r = check_design(paper.replace(believed={"Fc": 25.0}), suggest=False, sampled=False)
    c = r.get("lugre_parameters", "believed")
    assert not c.passed and (c.lhs, c.rhs, c.margin) == (25.0, 20.0, -5.0)
    assert r.get("lugre_parameters").passed and not r.passed
