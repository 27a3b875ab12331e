"""The position-quadratic spring K2 q + K_pos q^2 as a family member (issue 15): contract, model,
fit, the gate's ``spring_monotone`` row, the controller's (16), the §9 energy audit and the C.

The loop fixture is the corrected Table IV design on the paper's slave with K_pos = 5e8 N/m^2: the
stiffness K2 + 2 K_pos q is 1e5 ... 5e5 N/m on the default stroke [runtime] q2 = +-200 um (zero at
-300 um); K_pos = 1e9 N/m^2 softens to zero at -150 um, inside it.
"""
from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from telemicro_contract.conditions import spring_force, spring_monotone
from telemicro_contract.parameters import SLAVE_SPEC, ParameterError, SlaveStructure, slave_combinations, structure_of
from telemicro_id.parameters import ParameterSet, paper_parameters, save_parameters

ROOT = Path(__file__).resolve().parents[1]
SPRING = SlaveStructure(1, "none", 0, "quadratic")


def test_contract_names_units_and_structure():
    s = SlaveStructure(2, "quadratic", 1, "quadratic")
    names = list(s.spec)
    assert names[:10] == list(SLAVE_SPEC)
    assert names[10:] == ["sigma0_2", "sigma1_2", "Fc_2", "Fs_2", "K_quad", "K_pos", "k_cr_1", "tau_cr_1"]
    assert s.spec["K_pos"].unit == "N/m^2" and s.spec["K_pos"].bound == "finite"
    assert structure_of(names) == s and s.label == "N=2 quadratic spring=quadratic creep=1"
    assert "K_pos" in next(c for c in slave_combinations(s) if c.kind == "scale").parameters
    # a member without K_pos keeps its order (files written before still read the same)
    assert list(SlaveStructure(1, "quadratic", 1).spec)[10:] == ["K_quad", "k_cr_1", "tau_cr_1"]
    with pytest.raises(ParameterError, match=r"spring 'cubic': expected one of \['linear', 'quadratic'\]"):
        SlaveStructure(spring="cubic")
    assert ParameterSet("slave", {**paper_parameters("slave"), "K_pos": -2e8}).structure == SPRING
    with pytest.raises(ParameterError, match="parameter 'K_pos'.*finite"):
        ParameterSet("slave", {**paper_parameters("slave"), "K_pos": float("nan")})


def test_static_position_solves_the_quadratic_spring():
    """At a constant voltage the stage rests where K2 q + K_pos q^2 = K' v (+ the bristle force, which
    relaxes: sigma1, sigma2 damp it out); the paper's spring at K_pos = 0 exactly."""
    from telemicro_id.models import model_of

    p = ParameterSet("slave", {**paper_parameters("slave"), "K_pos": 1e9})
    v = np.full(20000, 100.0)  # 2 s at 1e-4 s: ~30 time constants (B2 + sigma2)/(K2 + 2 K_pos q)
    x = model_of(p).simulate(p, v, Ts=1e-4)
    q, z = x[-1, 0], x[-1, 2]
    F = p["K_prime"] * 100.0 - p["sigma0"] * z  # the force left for the spring at rest
    assert spring_force(p, q) == pytest.approx(F, rel=1e-6)
    lin = q * p["K2"]
    assert abs(spring_force(p, q) - lin) > 0.05 * abs(lin)  # and the quadratic part is not negligible
    p0 = ParameterSet("slave", {**paper_parameters("slave"), "K_pos": 0.0})
    paper = paper_parameters("slave")
    np.testing.assert_array_equal(model_of(p0).simulate(p0, v[:500], Ts=1e-4)[:, :3],
                                  model_of(paper).simulate(paper, v[:500], Ts=1e-4))


def test_linear_start_and_refinement_recover_k_pos():
    """Truth: the shipped piezo-dbo LuGre fit plus K_pos = 3e8 N/m^2 (stiffness +12 % at the 60 um end
    of the stroke); the paper's slave fitted to it (K2 held), then the member.  Measured on a 3 s record:
    base cost 19.7, linear start K_pos -17 %, refined +0.44 % (K', sigma0 within 3e-4), cost 0.43; the
    base fit is most of the test's 8 s."""
    from telemicro_id.estimation import fit
    from telemicro_id.family import fit_member, linear_start, member_set
    from telemicro_id.parameters import load_parameters

    from test_family import _member_record

    p1 = load_parameters("data/parameters/piezo_dbo_lugre.json")
    true = member_set(p1, SPRING, {"K_pos": 3e8})
    e = _member_record(true, T=3.0)
    base = fit([e], "slave", init=p1, fix={"K2": p1["K2"]})
    assert base.cost > 5  # the paper's slave cannot explain it (noise floor 0.5)
    ls = linear_start(base, SPRING)
    assert abs(ls.params["K_pos"] / 3e8 - 1) < 0.3, ls.params["K_pos"]
    r = fit_member(base, SPRING)
    assert r.params.structure == SPRING and r.cost < 0.6, r.cost
    err = {k: r.params[k] / true[k] - 1 for k in ("K_pos", "K_prime", "sigma0")}
    assert abs(err["K_pos"]) < 0.02 and abs(err["K_prime"]) < 0.01 and abs(err["sigma0"]) < 0.03, err
    ids = {c["id"]: c["passed"] for c in r.extra["conditions"]}
    assert ids["slave_passivity"]


@pytest.mark.parametrize("args, needle", [
    (["--spring", "cubic"], "--spring 'cubic': expected auto or one of ['linear', 'quadratic']"),
    (["--spring", "quadratic", "--starts", "2"], "--starts applies to the paper's slave fit only"),
    (["--spring", "auto", "--passive"], "--passive applies to the paper's slave fit only"),
])
def test_fit_spring_option_bad_input_exits_2(args, needle, tmp_path, capsys):
    from telemicro_id.cli import main

    rc = main(["fit", "data/piezo-dbo/piezo_dbo_model.csv", "--out", str(tmp_path / "P.json"), *args])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and "Traceback" not in err, err
    assert not (tmp_path / "P.json").exists()


def test_auto_candidates_cross_the_spring_with_the_other_options():
    from telemicro_id.family import candidates, format_selection

    got = [s.label for s in candidates("auto", 0, 1, "auto")]
    assert got == ["N=1", "N=1 spring=quadratic", "N=1 quadratic", "N=1 quadratic spring=quadratic"]
    rows = [{"member": "N=1 quadratic spring=quadratic creep=2", "status": "converged", "columns": 9, "cost": 1.0,
             "held_back": 0.0064, "aic": 1.0, "bic": 2.0, "chosen": True}]
    assert "N=1 quadratic spring=quadratic creep=2       9" in format_selection(rows)


# ---------------------------------------------------------------------------------------------
# the gate's row

def test_spring_monotone_condition_margin_and_message():
    p = {"K2": 3e5, "K_pos": 1e9}
    c = spring_monotone(p, (-200e-6, 200e-6))
    assert not c.passed and c.margin == pytest.approx(3e5 - 2 * 1e9 * 200e-6, rel=1e-12)  # -1e5 N/m
    assert "is NOT strictly increasing" in c.message and "q = -0.00015 m, inside the stroke" in c.message
    ok = spring_monotone(p, (-100e-6, 200e-6))
    assert ok.passed and ok.margin == pytest.approx(1e5, rel=1e-12)
    assert spring_monotone({"K2": 3e5, "K_pos": -1e9}, (-100e-6, 200e-6)).margin == pytest.approx(-1e5, rel=1e-12)
    assert spring_monotone({"K2": 3e5}, (-1.0, 1.0)).passed  # the paper's spring: any stroke


def _design(tmp_path: Path, K_pos: float, name: str = "spring") -> Path:
    """corrected_table_iv.toml on the paper's slave with K_pos (believed = identified)."""
    directory = tmp_path / name
    directory.mkdir()
    save_parameters(ParameterSet("slave", {**paper_parameters("slave"), "K_pos": K_pos}), directory / "slave.json")
    text = (ROOT / "data" / "designs" / "corrected_table_iv.toml").read_text()
    text = re.sub(r"\[slave\].*?\n\n", '[slave]\nfile = "slave.json"\n\n', text, flags=re.S)
    (directory / "design.toml").write_text(text)
    return directory / "design.toml"


def test_gate_row_fails_for_a_spring_that_softens_to_zero_inside_the_stroke(tmp_path, capsys):
    """check exits 1 naming the position; --suggest narrows q2_min to 0.9 x it and that design passes;
    generate refuses the failing design (exit 1 naming the row, as any failing gate) unless forced."""
    from telemicro_design.cli import main as design_main
    from telemicro_runtime.cli import main as runtime_main

    bad = _design(tmp_path, 1e9, "bad")
    assert design_main(["check", str(bad), "--json"]) == 1
    rows = [c for c in json.loads(capsys.readouterr().out)["checks"] if c["id"] == "spring_monotone"]
    assert [r["passed"] for r in rows] == [False, False]
    assert rows[0]["margin"] == pytest.approx(-1e5, rel=1e-9)
    assert "stiffness reaches 0 at q = -0.00015 m, inside the stroke" in rows[0]["message"]
    fixed = tmp_path / "fixed.toml"
    assert design_main(["check", str(bad), "--suggest", str(fixed)]) == 1
    assert "runtime.q2_min: -0.0002 -> -0.000135  [spring_monotone]" in capsys.readouterr().out
    assert design_main(["check", str(fixed)]) == 0
    capsys.readouterr()
    out = tmp_path / "gen"
    assert runtime_main(["generate", str(bad), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "spring_monotone" in err and "Traceback" not in err and not out.exists()


def test_paper_designs_have_no_spring_row():
    from telemicro_design.design import load_design
    from telemicro_design.passivity import run_checks

    ids = [c.id for c in run_checks(load_design(ROOT / "data" / "designs" / "corrected_table_iv.toml"))]
    assert "spring_monotone" not in ids


# ---------------------------------------------------------------------------------------------
# the controller (16), the §9 audit, the C

@pytest.fixture(scope="module")
def spring_design(tmp_path_factory):
    return _design(tmp_path_factory.mktemp("spring"), 5e8)


@pytest.fixture(scope="module")
def spring_run(spring_design):
    from telemicro_design.closed_loop import simulate
    from telemicro_design.design import load_design

    return simulate(load_design(spring_design), duration=1.5)


def test_controller_compensates_the_quadratic_spring_in_16(spring_run):
    """K_L^ = F_H^ + K2^ q_L + K_pos^ q_L^2 at every sample (K2^ = 3.2e5 N/m believed, Table IV; K_pos^ =
    the identified 5e8 N/m^2), and the K_pos part is not negligible."""
    d = spring_run.diag
    q_L = d["q_L"]
    assert spring_run.design.parameters(True)["K2"] == 3.2e5
    np.testing.assert_allclose(d["K_L_hat"], d["F_H_hat"] + 3.2e5 * q_L + 5e8 * q_L * q_L, rtol=1e-12, atol=1e-12)
    # measured: |q_L| <= 9.8 um, K_pos q_L^2 up to 0.048 N = 1.6 % of K2 q_L (the identity above resolves it)
    assert np.max(np.abs(5e8 * q_L * q_L)) > 0.01 * np.max(np.abs(3.2e5 * q_L)), np.max(np.abs(q_L))


def test_section_9_energy_audit_holds_with_the_quadratic_spring(spring_run):
    from telemicro_design.energy import energy_audit

    a = energy_audit(spring_run)
    assert spring_run.design.structure == SPRING
    assert a["assumption_violations"] == []
    assert 0 < a["controller_energy_max"] <= a["energy_bound"]
    assert a["flywheel_ledger_max_abs"] < 1e-9


needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                               reason="needs gcc and make")


@needs_gcc
def test_generated_c_controller_equals_casadi_with_the_quadratic_spring(spring_design, tmp_path):
    from telemicro_design.controller import controller_function, controller_initial_state, controller_parameters
    from telemicro_design.design import load_design
    from telemicro_runtime.build import build
    from telemicro_runtime.cli import main as runtime_main

    from test_codegen import GeneratedLib, controller_c_error

    out = tmp_path / "gen"
    assert runtime_main(["generate", str(spring_design), "--out", str(out)]) == 0
    build(out, targets=("libtelemicro_gen.so",))  # the generated functions only (the loop: test_family_loop)
    man = json.loads((out / "manifest.json").read_text())
    assert man["gate"] == {"passed": True, "failed": []}
    design = load_design(spring_design)
    par0 = np.asarray(controller_parameters(design), float)
    assert par0[-1] == 5e8  # K_pos_hat, the last entry of the member's par
    lib = GeneratedLib(out / "libtelemicro_gen.so")
    assert controller_c_error(lib, controller_function(SPRING), par0,
                              np.asarray(controller_initial_state(design), float), seed=16) <= 1e-12


def test_auto_falls_back_when_the_chosen_members_refit_does_not_converge(monkeypatch):
    """The selection rule on stand-in fits: the winner's refit on the whole records fails (as measured on
    piezo-dbo for N=1 spring=quadratic creep=1), its row says so, and the next by the rule is taken."""
    import telemicro_id.family as fam
    from telemicro_id.shooting import FitError

    held = {"N=1 spring=quadratic": 0.0066, "N=1 spring=quadratic creep=1": 0.0064,
            "N=1 spring=quadratic creep=2": 0.0065}
    whole, parts = object(), object()

    def fit_member(base, st, **kw):
        if base is whole and st.creep:
            raise FitError(f"{st.label}: IPOPT did not converge from the linear start: Maximum_Iterations_Exceeded")
        return st

    monkeypatch.setattr(fam, "_refit_on", lambda w, p: parts)
    monkeypatch.setattr(fam, "fit_member", fit_member)
    monkeypatch.setattr(fam, "held_back_nrmse", lambda r, recs, st: [held.get(st.label, 0.02)])
    monkeypatch.setattr(fam, "information", lambda st: {"columns": 6, "samples": 100, "cost": 1.0, "aic": 0.0,
                                                        "bic": -1000.0 * st.creep - 10.0 * (st.spring != "linear")})

    class Rec:
        time = np.array([0.0, 1.0])

        def segment(self, a, b):
            return self

    st, res, rows = fam.select([Rec()], lambda recs: whole, "none", "auto", 1, "auto")
    assert st == res == SPRING
    text = fam.format_selection(rows)
    failed = [r["member"] for r in rows if r["status"].startswith("chosen, but its refit")]
    assert failed == ["N=1 spring=quadratic creep=1", "N=1 spring=quadratic creep=2"], text
    assert "chosen, but its refit on the whole records did not converge (Maximum_Iterations_Exceeded)" in text
    assert [r["member"] for r in rows if r["chosen"]] == ["N=1 spring=quadratic"]


# ---------------------------------------------------------------------------------------------
# the measured member (docs/real_data.md)

SHIPPED = ROOT / "data" / "parameters" / "piezo_dbo_spring.json"


def test_the_shipped_spring_member_on_the_measured_records(data_dir):
    """data/parameters/piezo_dbo_spring.json (`--asymmetry quadratic --spring quadratic`, 1-20 s): below
    the SINDy bar (0.67 % in-sample) on the unseen 20-40 s, 0.22 of the best linear model; on the
    authors' test record worse than the shipped K_quad member (measured 0.638 %, 9.81 % vs 9.21 %)."""
    from telemicro_id.experiments import load_experiment
    from telemicro_id.parameters import load_parameters
    from telemicro_id.recipes import validate

    p = load_parameters(SHIPPED)
    assert p.structure == SlaveStructure(1, "quadratic", 0, "quadratic")
    rec = load_experiment(data_dir / "piezo-dbo" / "piezo_dbo_model.csv")
    test = load_experiment(data_dir / "piezo-dbo" / "piezo_dbo_test.csv")
    unseen = validate(p, [rec], score=(20.0, 40.0))[0]["nrmse"]
    lin = validate(load_parameters(data_dir / "parameters" / "piezo_dbo_linear.json"), [rec],
                   score=(20.0, 40.0))[0]["nrmse"]
    assert unseen == pytest.approx(0.00638, abs=0.0002) and unseen < 0.0067 and unseen / lin < 0.25
    assert validate(p, [test])[0]["nrmse"] == pytest.approx(0.0981, abs=0.002)


def test_the_shipped_spring_member_goes_through_the_gate(tmp_path):
    """In the corrected Table IV design, believed as fitted: the fitted stiffness K2 + 2 K_pos q reaches 0
    at -164 um, inside the default stroke +-200 um; spring_monotone alone fails, --suggest narrows
    q2_min to -147 um and that design passes and keeps the §9 audit."""
    from telemicro_design.closed_loop import simulate
    from telemicro_design.design import load_design
    from telemicro_design.energy import energy_audit
    from telemicro_design.passivity import all_checks, suggest_design

    shutil.copy(SHIPPED, tmp_path / SHIPPED.name)
    text = (ROOT / "data" / "designs" / "corrected_table_iv.toml").read_text()
    text = re.sub(r"\[slave\].*?\n\n", f'[slave]\nfile = "{SHIPPED.name}"\n\n', text, flags=re.S)
    text = re.sub(r"(?ms)^\[uncertainty\].*?\n\n", "", text)
    (tmp_path / "dbo.toml").write_text(text)
    design = load_design(tmp_path / "dbo.toml")
    assert {c.id for c in all_checks(design) if not c.passed} == {"spring_monotone"}
    design, suggestions, ok = suggest_design(design)
    assert ok and set(suggestions) == {"runtime.q2_min"}, suggestions
    assert -1.7e-4 < suggestions["runtime.q2_min"]["suggested"] < -1.3e-4
    a = energy_audit(simulate(design, duration=2.0))
    assert a["assumption_violations"] == [] and 0 < a["controller_energy_max"] <= a["energy_bound"]


def test_export_of_a_member_names_its_units(tmp_path, capsys):
    """`telemicro-id export` of a family file (it raised KeyError 'K_quad' before): the member's
    parameters with their units; the linearisation at rest is exact for the spring (2 K_pos q = 0)."""
    import scipy.io

    from telemicro_id.cli import main

    assert main(["export", str(SHIPPED), "--out", str(tmp_path / "m.mat")]) == 0
    m = scipy.io.loadmat(tmp_path / "m.mat", simplify_cells=True)
    assert m["parameters"]["K_pos"]["unit"] == "N/m^2" and m["parameters"]["K_quad"]["unit"] == "N/V^2"
    assert m["parameters"]["K_pos"]["value"] == pytest.approx(9.16e8, rel=0.01)


@pytest.mark.parametrize("believed", [0.0, 1e9])
def test_believed_k_pos_other_than_the_plants_keeps_the_audit(spring_design, tmp_path, believed):
    """[uncertainty] K_pos (the controller's K_pos_hat) off or twice the plant's 5e8: the compensation in
    (16) is wrong, the locked flywheel L2 still pays it energy-exactly, the §9 audit holds."""
    from telemicro_design.closed_loop import simulate
    from telemicro_design.design import load_design
    from telemicro_design.energy import energy_audit

    text = re.sub(r"(?m)^\[uncertainty\][^\n]*", f"[uncertainty]\nK_pos = {believed!r}", spring_design.read_text())
    path = spring_design.parent / f"believed_{believed:g}.toml"
    path.write_text(text)
    d = load_design(path)
    assert (d.parameters(True)["K_pos"], d.parameters(False)["K_pos"]) == (believed, 5e8)
    run = simulate(d, duration=1.5)
    q_L = run.diag["q_L"]
    np.testing.assert_allclose(run.diag["K_L_hat"], run.diag["F_H_hat"] + 3.2e5 * q_L + believed * q_L * q_L,
                               rtol=1e-12, atol=1e-12)
    a = energy_audit(run)
    assert a["assumption_violations"] == [] and 0 < a["controller_energy_max"] <= a["energy_bound"]
    assert a["flywheel_ledger_max_abs"] < 1e-9
