"""The slave family (issue 15, docs/model_family.md) through the gate, the controller, the §9 loop and C.

The fixture is a physically sensible member written from the contract's names: the paper's slave
element (sigma0 = 5e4 N/m, Fs = 10 N, 200 um presliding) split in three elements of 120, 267 and
300 um with the same totals, a small quadratic actuator term (K_quad = 1e-4 N/V^2, 7 % of K' v at
150 V, phi' > 0 on +-150 V) and two creep elements (tau = 1 s and 0.1 s), in the corrected
Table IV design.
"""
from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from telemicro_contract.parameters import SlaveStructure
from telemicro_id.parameters import ParameterSet, paper_parameters, save_parameters

ROOT = Path(__file__).resolve().parents[1]
MEMBER = SlaveStructure(3, "quadratic", 2)


def family_values(K_quad: float = 1e-4) -> dict:
    """The fixture's slave values (names of telemicro_contract.parameters.slave_spec)."""
    p = dict(paper_parameters("slave"))
    p.update(sigma0=2.5e4, sigma1=400.0, Fc=2.1, Fs=3.0)          # 120 um
    p.update(sigma0_2=1.5e4, sigma1_2=240.0, Fc_2=2.8, Fs_2=4.0)  # 267 um
    p.update(sigma0_3=1.0e4, sigma1_3=160.0, Fc_3=2.1, Fs_3=3.0)  # 300 um
    p.update(K_quad=K_quad, k_cr_1=6e4, tau_cr_1=1.0, k_cr_2=3e4, tau_cr_2=0.1)
    return p


def write_family_design(directory: Path, K_quad: float = 1e-4) -> Path:
    """corrected_table_iv.toml with ``[slave] file = "family.json"`` (the fixture's values)."""
    directory.mkdir(parents=True, exist_ok=True)
    save_parameters(ParameterSet("slave", family_values(K_quad)), directory / "family.json")
    text = (ROOT / "data" / "designs" / "corrected_table_iv.toml").read_text()
    text = re.sub(r"\[slave\].*?\n\n", '[slave]\nfile = "family.json"\n\n', text, flags=re.S)
    # Table IV's believed sigma0, sigma1, Fc, Fs are the single element's: the split believes its own
    text = re.sub(r"\n(sigma0|sigma1|Fc|Fs) = [^\n]*", "", text)
    path = directory / "family.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def family_path(tmp_path_factory) -> Path:
    return write_family_design(tmp_path_factory.mktemp("family"))


@pytest.fixture(scope="module")
def family(family_path):
    from telemicro_design.design import load_design

    return load_design(family_path)


@pytest.fixture(scope="module")
def family_run(family):
    from telemicro_design.closed_loop import simulate

    return simulate(family)


# ---------------------------------------------------------------------------------------------
# (a) the gate

def test_the_gate_passes_a_sensible_member_with_the_family_rows(family):
    from telemicro_design.passivity import check_design

    assert family.structure == MEMBER
    report = check_design(family, suggest=False)
    assert report.passed, report.format_table()
    for label in ("identified", "believed"):
        inv = report.get("actuator_invertible", label)
        # smallest slope K' + 2 K_quad v on [-150, 150] V: 0.2194 - 2e-4*150
        assert inv.passed and inv.margin == pytest.approx(0.2194 - 2 * 1e-4 * 150, rel=1e-12)
        assert "turns over at v = -1097 V" in inv.message
        rho = report.get("lugre_passivity", label)
        assert "over 3 elements" in rho.message and rho.rhs == pytest.approx(800 * 0.9 / 2.1, rel=1e-12)
        assert "tightest is element 1" in report.get("lugre_parameters", label).message


def test_paper_designs_have_no_actuator_row(root):
    from telemicro_design.design import load_design
    from telemicro_design.passivity import run_checks

    ids = [c.id for c in run_checks(load_design(root / "data" / "designs" / "corrected_table_iv.toml"))]
    assert "actuator_invertible" not in ids and len(ids) == 11


def test_an_asymmetry_the_controller_cannot_invert(tmp_path, capsys):
    """check fails naming the turning voltage (exit 1); generate refuses it, even forced (exit 2)."""
    from telemicro_design.cli import main as design_main
    from telemicro_runtime.cli import main as runtime_main

    bad = write_family_design(tmp_path / "bad", K_quad=1e-3)  # phi' = 0.2194 - 2e-3*150 < 0 at -150 V
    assert design_main(["check", str(bad), "--json"]) == 1
    rows = [c for c in json.loads(capsys.readouterr().out)["checks"] if c["id"] == "actuator_invertible"]
    assert [r["passed"] for r in rows] == [False, False]
    assert rows[0]["margin"] == pytest.approx(0.2194 - 0.3, rel=1e-12)
    assert "is NOT strictly increasing on [-150, 150] V" in rows[0]["message"]
    assert "turns over at v = -109.7 V, inside the range" in rows[0]["message"]
    out = tmp_path / "gen"
    assert runtime_main(["generate", str(bad), "--out", str(out), "--force"]) == 2
    err = capsys.readouterr().err
    assert "cannot be inverted by the controller" in err and "turns over at v = -109.7 V" in err
    assert "Traceback" not in err and not out.exists()
    # --suggest narrows the voltage range to 0.9 x the turning voltage, and that design passes
    fixed = tmp_path / "fixed.toml"
    assert design_main(["check", str(bad), "--suggest", str(fixed)]) == 1
    assert "options.slave_voltage_min: -150 -> -98.7  [actuator_invertible]" in capsys.readouterr().out
    assert design_main(["check", str(fixed)]) == 0


# ---------------------------------------------------------------------------------------------
# (b) the controller for a family member

def test_actuator_inverse_is_the_increasing_root():
    from telemicro_design.controller import actuator_inverse

    Kp = 0.2194
    for Kq in (1e-4, -1e-4, 0.0):
        v = np.linspace(-150, 150, 301)
        u = Kp * v + Kq * v * v
        back = np.array([float(actuator_inverse(ui, Kp, Kq)[0]) for ui in u])
        assert np.max(np.abs(back - v)) < 1e-9
    # beyond the extremum of phi (K_quad < 0: u_max = K'^2/(4 |K_quad|) = 120.3 N): the turning voltage
    v, out = actuator_inverse(130.0, Kp, -1e-4)
    assert bool(out) and float(v) == pytest.approx(Kp / 2e-4, rel=1e-15)
    assert not bool(actuator_inverse(120.0, Kp, -1e-4)[1])


def test_controller_layout_grows_through_the_contract(family):
    from telemicro_contract.signals import PARAMETER_NAMES, STATE_NAMES
    from telemicro_design.controller import (controller_function, controller_initial_state, controller_parameters,
                                             parameter_names, state_names)

    names = parameter_names(MEMBER)
    assert names[:len(PARAMETER_NAMES)] == PARAMETER_NAMES
    assert names[len(PARAMETER_NAMES):] == tuple(f"{n}_hat" for n in (
        "sigma0_2", "sigma1_2", "Fc_2", "Fs_2", "sigma0_3", "sigma1_3", "Fc_3", "Fs_3", "K_quad",
        "k_cr_1", "tau_cr_1", "k_cr_2", "tau_cr_2"))
    assert state_names(MEMBER) == STATE_NAMES + ("z_2_hat", "z_3_hat", "w_cr_1_hat", "w_cr_2_hat")
    par = dict(zip(names, controller_parameters(family)))
    assert par["K_quad_hat"] == 1e-4 and par["tau_cr_1_hat"] == 1.0 and par["sigma0_3_hat"] == 1e4
    x0 = dict(zip(state_names(MEMBER), controller_initial_state(family, 0.2, 1.5e-5)))
    assert (x0["w_cr_1_hat"], x0["w_cr_2_hat"], x0["z_2_hat"], x0["primed"]) == (1.5e-5, 1.5e-5, 0.0, 0.0)
    f = controller_function(MEMBER)
    assert (f.size1_in(1), f.size1_in(2)) == (len(state_names(MEMBER)), len(names))


def test_observer_tracks_every_element_and_creep_state_and_the_force_is_inverted(family, family_run):
    """§9 scenario, N = 3 + quadratic + 2 creep plant, the controller believes the same member."""
    r = family_run
    rms = lambda x: float(np.sqrt(np.mean(x ** 2)))  # noqa: E731
    # measured: bristles 0.35-0.39 % rms (max 4.6-5.0 %: the 20 Hz velocity filter's lag on the
    # transients), creep states 4e-6 - 6e-6 rms; the observer's state after sample k against the plant's at k
    for obs, true, tol in (("z_hat", "z", 0.01), ("z_2_hat", "z_2", 0.01), ("z_3_hat", "z_3", 0.01),
                           ("w_cr_1_hat", "w_cr_1", 1e-4), ("w_cr_2_hat", "w_cr_2", 1e-4)):
        est, ref = r.controller_state[obs], r.plant[true]
        assert rms(est - ref) <= tol * rms(ref), obs
        assert np.max(np.abs(est - ref)) <= 0.06 * np.max(np.abs(ref)), obs
    assert np.max(np.abs(r.plant["w_cr_1"])) > 1e-6  # the creep element did move (q2 up to 33 um)
    # the slave voltage applies exactly the commanded force through phi = K' v + K_quad v^2
    v, T2 = r.cmd["v_slave"], r.cmd["T2"]
    np.testing.assert_allclose(0.2194 * v + 1e-4 * v * v, T2, rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(1e-4 * v * v)) > 1e-3  # and the quadratic part is not negligible


def test_section_9_energy_audit_holds_for_the_member(family_run):
    from telemicro_design.energy import energy_audit

    a = energy_audit(family_run)
    assert a["assumption_violations"] == []
    assert 0 < a["controller_energy_max"] <= a["energy_bound"]
    assert a["controller_energy_internal_max"] <= a["energy_bound"]
    assert a["flywheel_ledger_max_abs"] < 1e-9
    assert family_run.meas["F2"].min() < -0.4  # the slave pushed into the wall (contact ~0.48 N)


# ---------------------------------------------------------------------------------------------
# (c), (d) the generated C and the chain check -> generate -> build -> run on the simulated rig

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                               reason="needs gcc and make")


@pytest.fixture(scope="module")
def family_deployed(family_path, tmp_path_factory) -> Path:
    from telemicro_design.cli import main as design_main
    from telemicro_runtime.cli import main as runtime_main

    out = tmp_path_factory.mktemp("family_deploy")
    assert design_main(["check", str(family_path)]) == 0
    assert runtime_main(["generate", str(family_path), "--out", str(out)]) == 0
    assert runtime_main(["build", str(out)]) == 0
    return out


@needs_gcc
def test_generated_c_controller_equals_casadi_for_the_member(family, family_deployed):
    from telemicro_design.controller import (DIAG_NAMES, controller_function, controller_initial_state,
                                             controller_parameters, state_names)

    from test_codegen import GeneratedLib, controller_c_error

    man = json.loads((family_deployed / "manifest.json").read_text())
    assert man["gate"] == {"passed": True, "failed": []} and man["state_names"] == list(state_names(MEMBER))
    assert man["diag_names"] == list(DIAG_NAMES) and man["sizes"]["par"] == 56
    f = controller_function(MEMBER)
    par0 = np.asarray(controller_parameters(family), float)
    s0 = np.asarray(controller_initial_state(family), float)
    lib = GeneratedLib(family_deployed / "libtelemicro_gen.so")
    assert controller_c_error(lib, f, par0, s0, seed=15) <= 1e-12


@needs_gcc
def test_c_loop_on_the_sim_rig_reproduces_the_python_loop_for_the_member(family_deployed, family_run, tmp_path):
    """The sim rig's plant is plant_function of the design: the N = 3 + quadratic + creep slave."""
    from telemicro_id.experiments import load_experiment
    from telemicro_runtime.run import run

    log = tmp_path / "family.csv"
    s = run(family_deployed, clock="free", realtime=False, log=log, log_diag=False)
    assert s["exit_code"] == 0 and s["cycles"] == 150000 and s["log_dropped"] == 0 and s["safe_state"] is None
    exp, ref = load_experiment(log), family_run
    np.testing.assert_array_equal(exp.time, ref.time)
    pairs = {"theta": (exp.extra["theta"], ref.meas["theta"]), "q2": (exp.measurement, ref.meas["q2"]),
             "F2": (exp.force, ref.meas["F2"]), "T2": (exp.extra["T2"], ref.cmd["T2"]),
             "v_slave": (exp.extra["cmd_slave_voltage"], ref.cmd["v_slave"])}
    pairs.update({n: (exp.extra[f"state_{n}"], v) for n, v in ref.controller_state.items()})
    assert {"state_z_3_hat", "state_w_cr_2_hat"} <= set(exp.extra)
    worst = {n: float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)) for n, (a, b) in pairs.items()}
    assert max(worst.values()) <= 1e-9, worst


def test_robustness_metrics_and_linearization_take_the_member(family, family_run):
    """The in-loop metrics (optimize --robust, studies) use the true K' v + K_quad v^2 as the audit does."""
    from telemicro_design.closed_loop import batch_metrics, loop_margins
    from telemicro_design.energy import energy_audit

    m = batch_metrics([family], jit=False)[0]
    a = energy_audit(family_run)
    assert m["controller_energy_max"] == pytest.approx(a["controller_energy_max"], rel=1e-9)
    margins = loop_margins(family)  # measured: gain margin 8.26, phase margin 42.8 deg
    assert margins["gain_margin"] > 2.0 and margins["phase_margin_deg"] > 30.0


def test_a_member_inline_in_the_design_and_saved_back(family, tmp_path):
    """[slave] may hold the member's names itself (as --suggest writes it); a gap is refused by name."""
    from telemicro_design.controller import controller_parameters
    from telemicro_design.design import DesignError, load_design, save_design

    saved = save_design(family, tmp_path / "inline.toml")
    again = load_design(saved)
    assert again.structure == MEMBER and again.sources["slave"] == "inline"
    np.testing.assert_array_equal(controller_parameters(again), controller_parameters(family))
    text = saved.read_text()
    broken = tmp_path / "gap.toml"
    broken.write_text(re.sub(r"\nFs_2 = [^\n]*", "", text))
    with pytest.raises(DesignError, match=r"gap.toml: \[slave\].*missing slave parameter\(s\) \['Fs_2'\]"):
        load_design(broken)


def _member_design(tmp_path: Path, values: dict, name: str) -> Path:
    """corrected_table_iv.toml on ``values`` with believed = identified slave hysteresis values."""
    directory = tmp_path / name
    directory.mkdir()
    save_parameters(ParameterSet("slave", values), directory / "slave.json")
    text = (ROOT / "data" / "designs" / "corrected_table_iv.toml").read_text()
    text = re.sub(r"\[slave\].*?\n\n", '[slave]\nfile = "slave.json"\n\n', text, flags=re.S)
    text = re.sub(r"\n(sigma0|sigma1|Fc|Fs) = [^\n]*", "", text)
    (directory / "design.toml").write_text(text)
    return directory / "design.toml"


def test_an_element_split_in_two_of_one_length_closes_the_loop_as_the_paper(tmp_path):
    """Eq. (6) is homogeneous at fixed Fs/sigma0: plant and observer of the split are the paper's."""
    from telemicro_design.closed_loop import simulate
    from telemicro_design.design import load_design

    p = dict(paper_parameters("slave"))
    split = dict(p, sigma0=0.3 * p["sigma0"], sigma1=0.3 * p["sigma1"], Fc=0.3 * p["Fc"], Fs=0.3 * p["Fs"],
                 sigma0_2=0.7 * p["sigma0"], sigma1_2=0.7 * p["sigma1"], Fc_2=0.7 * p["Fc"], Fs_2=0.7 * p["Fs"])
    one = simulate(load_design(_member_design(tmp_path, p, "one")), duration=1.0)
    two = simulate(load_design(_member_design(tmp_path, split, "two")), duration=1.0)
    assert two.design.structure == SlaveStructure(2)
    for sig in ("q2", "F2"):
        scale = np.max(np.abs(one.meas[sig])) or 1.0
        assert np.max(np.abs(two.meas[sig] - one.meas[sig])) <= 1e-8 * scale, sig
    np.testing.assert_allclose(two.cmd["v_slave"], one.cmd["v_slave"], rtol=0, atol=1e-8 * np.max(np.abs(one.cmd["v_slave"])))
    np.testing.assert_allclose(two.controller_state["z_hat"], two.controller_state["z_2_hat"], rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("structure", [SlaveStructure(1, "quadratic", 0), SlaveStructure(1, "none", 1),
                                       SlaveStructure(8, "quadratic", 4)], ids=lambda s: s.label)
def test_any_member_the_contract_allows_runs_the_loop(tmp_path, structure):
    from telemicro_design.closed_loop import simulate
    from telemicro_design.design import load_design
    from telemicro_design.energy import energy_audit
    from telemicro_design.passivity import run_checks

    base = dict(paper_parameters("slave"))
    p, n = dict(base), structure.elements
    for i, names in enumerate(structure.element_names, start=1):  # presliding lengths 1 ... 2x the paper's
        share, length = 1.0 / n, 1.0 + (i - 1) / max(n - 1, 1)
        p.update(zip(names, (share * base["sigma0"] / length, share * base["sigma1"], share * base["Fc"],
                             share * base["Fs"])))
    if structure.asymmetry == "quadratic":
        p["K_quad"] = -2e-4  # the even part of the other sign
    for j, (k, tau) in enumerate(structure.creep_names):
        p[k], p[tau] = 2e4, 10.0 ** (j - 1)  # 0.1 ... 100 s
    design = load_design(_member_design(tmp_path, p, "member"))
    assert design.structure == structure
    assert all(c.passed for b in (False, True) for c in run_checks(design, b))
    a = energy_audit(simulate(design, duration=1.0))
    assert a["assumption_violations"] == [] and a["controller_energy_max"] <= a["energy_bound"]
    assert a["flywheel_ledger_max_abs"] < 1e-9


def test_believed_member_values_in_uncertainty_and_the_audit_under_mismatch(family_path, tmp_path):
    """[uncertainty] takes the member's names (checked by their bounds); a controller that believes 3x
    the quadratic term and no first creep element still keeps the energy audit (measured: generated
    energy 2.27e-4 J against c^2 = 135 J, flywheel ledger 8e-11 J)."""
    from telemicro_design.closed_loop import simulate
    from telemicro_design.design import DesignError, load_design
    from telemicro_design.energy import energy_audit

    base = family_path.read_text()

    def with_uncertainty(name, lines):
        p = tmp_path / f"{name}.toml"
        p.write_text(re.sub(r"(?m)^\[uncertainty\][^\n]*", "[uncertainty]\n" + lines, base))
        shutil.copy(family_path.parent / "family.json", tmp_path / "family.json")
        return p

    d = load_design(with_uncertainty("mismatch", "K_quad = 3e-4\nk_cr_1 = 0.0"))
    assert (d.believed["K_quad"], d.believed["k_cr_1"], d.identified()["K_quad"]) == (3e-4, 0.0, 1e-4)
    assert "K_quad" in d.believed_given
    a = energy_audit(simulate(d))
    assert a["assumption_violations"] == [] and a["controller_energy_max"] <= a["energy_bound"]
    assert a["flywheel_ledger_max_abs"] < 1e-9
    with pytest.raises(DesignError, match=r"bad.toml: \[uncertainty\] key 'tau_cr_1'.*-1"):
        load_design(with_uncertainty("bad", "tau_cr_1 = -1.0"))
    paper = tmp_path / "paper.toml"
    paper.write_text(re.sub(r"(?m)^\[uncertainty\][^\n]*", "[uncertainty]\nK_quad = 1e-4",
                            (ROOT / "data" / "designs" / "corrected_table_iv.toml").read_text()))
    with pytest.raises(DesignError, match=r"paper.toml: \[uncertainty\] key 'K_quad' is unknown"):
        load_design(paper)


def test_the_shipped_example_is_the_fixture(family):
    """data/designs/family_example.toml (the docs' commands) is this member, inline."""
    from telemicro_design.controller import controller_parameters
    from telemicro_design.design import load_design

    shipped = load_design(ROOT / "data" / "designs" / "family_example.toml")
    assert dict(shipped.slave) == family_values() and shipped.structure == MEMBER
    np.testing.assert_array_equal(controller_parameters(shipped), controller_parameters(family))


def test_actuator_row_uses_the_range_the_controller_can_apply(family):
    """The options' saturation range, or the amplifier's [runtime] limits with saturation off."""
    from telemicro_design.passivity import run_checks

    def margin(d):
        return next(c.margin for c in run_checks(d) if c.id == "actuator_invertible")

    wide = family.replace(runtime={"slave_voltage_min": -200.0})
    assert wide.slave_voltage_range() == (-150.0, 150.0) and margin(wide) == pytest.approx(0.2194 - 0.03)
    off = wide.replace(options={"saturation": False})
    assert off.slave_voltage_range() == (-200.0, 150.0) and margin(off) == pytest.approx(0.2194 - 0.04)


def test_the_measured_family_file_goes_through_the_gate(tmp_path):
    """data/parameters/piezo_dbo_family.json (the fit side's piezo-dbo member, issue 15 item 5) in the
    corrected Table IV design, believed as fitted: its quadratic term may turn over inside +-150 V
    (the record spans 0-3.6 V; measured on the fit side's file of 4970482: K_quad = -0.123 N/V^2 turns
    at 27.2 V); then the gate names it and --suggest's narrower range passes the paper's checks and
    keeps the §9 energy audit."""
    from telemicro_design.closed_loop import simulate
    from telemicro_design.design import load_design
    from telemicro_design.energy import energy_audit
    from telemicro_design.passivity import all_checks, suggest_design

    fit = ROOT / "data" / "parameters" / "piezo_dbo_family.json"
    if not fit.is_file():
        pytest.skip("data/parameters/piezo_dbo_family.json ships with the fit side of issue 15")
    shutil.copy(fit, tmp_path / fit.name)
    text = (ROOT / "data" / "designs" / "corrected_table_iv.toml").read_text()
    text = re.sub(r"\[slave\].*?\n\n", f'[slave]\nfile = "{fit.name}"\n\n', text, flags=re.S)
    text = re.sub(r"(?ms)^\[uncertainty\].*?\n\n", "", text)
    (tmp_path / "dbo.toml").write_text(text)
    design = load_design(tmp_path / "dbo.toml")
    assert not design.structure.is_paper
    failed = {c.id for c in all_checks(design) if not c.passed}
    assert failed <= {"actuator_invertible"}, failed
    if failed:
        design, suggestions, ok = suggest_design(design)
        assert ok and set(suggestions) <= {"options.slave_voltage_min", "options.slave_voltage_max"}
    a = energy_audit(simulate(design))
    assert a["assumption_violations"] == [] and a["controller_energy_max"] <= a["energy_bound"]
