"""Closed-loop simulation of section 9 and its energy audit, on the paper's design (Table IV)."""
from pathlib import Path

import numpy as np
import pytest

from telemicro_design.closed_loop import (ScenarioError, plant_function, plant_initial_state,
                                          plant_measure, simulate)
from telemicro_design.controller import flywheel_energy_bound
from telemicro_design.design import load_design
from telemicro_design.energy import energy_audit, summarize
from telemicro_id.models import master_model, slave_model

ROOT = Path(__file__).resolve().parents[1]
DESIGNS = ROOT / "data/designs"


@pytest.fixture(scope="module")
def design():
    return load_design(DESIGNS / "paper_table_iv.toml")


def test_plant_is_the_identification_model(design):
    """Without operator and wall the composite step is exactly the models' own RODAS3 steps."""
    free = design.replace(scenario={"human_K": 0.0, "human_B": 0.0})  # q2 < wall: F2 = 0
    plant = plant_function(free)
    assert plant.name() == "plant_step" and plant.name_out() == ["x_next", "meas"]
    x = np.array([0.2, 1.5, 3e-6, 1e-4, 2e-6])
    xn, meas = (np.asarray(v).ravel() for v in plant(x, [3.0, 20.0], 0.0))
    xm = np.asarray(master_model().step(1e-4, 2)(x[:2], [3.0, 0.0], design.master.vector())).ravel()
    xs = np.asarray(slave_model().step(1e-4, 2)(x[2:], [20.0, 0.0], design.slave.vector())).ravel()
    np.testing.assert_allclose(xn, np.concatenate([xm, xs]), rtol=1e-13, atol=1e-20)
    np.testing.assert_allclose(meas, [xn[0], xn[2], 0.0, 0.0], atol=1e-20)


def test_operator_and_wall_forces(design):
    m = plant_measure(design)
    L = design.master["L_eff"]
    # at t = 5 s the operator pulls toward 60 deg; slave 4 um into the wall at 16 um
    x = np.array([np.radians(50.0), 0.1, 20e-6, 0.0, 0.0])
    meas = np.asarray(m(x, 5.0)).ravel()
    assert meas[2] == pytest.approx(70.0 * L * np.radians(10.0) - 50.0 * L * 0.1, rel=1e-12)
    assert meas[3] == pytest.approx(-3e4 * 4e-6, rel=1e-9)
    assert np.asarray(m(x, 1.0)).ravel()[2] == pytest.approx(70 * L * np.radians(-30) - 50 * L * 0.1)
    assert np.asarray(m(x, 12.5)).ravel()[2] == pytest.approx(70 * L * np.radians(-50) - 50 * L * 0.1)
    np.testing.assert_array_equal(plant_initial_state(design), np.zeros(5))


def test_bad_scenario_names_the_key(design):
    """A bad [scenario] never reaches the simulation: the design refuses it when it loads."""
    from telemicro_design.design import DesignError
    with pytest.raises(DesignError, match=r"\[scenario\] key 'targets' must be a list of \[t_start, t_end, angle_deg\]"):
        design.replace(scenario={"targets": [[0.0, 1.0]]})
    with pytest.raises(ScenarioError, match=r"duration must be > 0 s, got -1"):
        simulate(design, duration=-1)


@pytest.fixture(scope="module")
def nominal(design):
    r = simulate(design)
    return r, summarize(r)


def test_paper_design_tracks_position_and_reflects_force(nominal):
    """Fig. 7: position tracking in free motion and contact; the contact force reaches the operator."""
    r, s = nominal
    assert s["samples"] == 150000
    assert s["position_error_rms"] < 0.5e-6          # measured 0.31 um
    assert s["position_error_max"] < 2.5e-6           # measured 1.8 um (at the 60 deg step)
    assert s["contact_seconds"] > 8.0                 # touches at ~3.7 s, leaves at ~12.1 s
    assert 0.40 < s["contact_force_max"] < 0.55       # measured 0.488 N
    assert s["force_error_rms"] < 0.1 * s["contact_force_max"]   # measured 0.043 N
    # steady contact at 11.9 s: operator force equals the wall force
    k = int(11.9 / 1e-4)
    assert r.meas["F1"][k] == pytest.approx(-r.meas["F2"][k], rel=0.03)
    # free motion at 3.4 s (20 deg) and 14.9 s: no contact, little operator force
    for t in (3.4, 14.9):
        k = int(t / 1e-4)
        assert r.meas["F2"][k] == 0.0 and abs(r.meas["F1"][k]) < 0.01


def test_energy_audit_holds_on_paper_design(nominal, design):
    r, s = nominal
    a = energy_audit(r)
    c2 = flywheel_energy_bound(design)
    assert s["energy_bound"] == c2 == pytest.approx(135.16)
    assert np.all(a["controller_energy"] <= c2)
    assert 0 < s["controller_energy_max"] < 1e-3      # measured 2.2e-4 J: the flywheels are huge
    assert s["flywheel_ledger_max_abs"] < 1e-12 * 150000 * c2
    assert all(v >= 0.99 * design.flywheels[n]["x0"] for n, v in s["flywheel_min_speed"].items())
    assert s["P1_on_fraction"] == s["P2_on_fraction"] == 1.0
    names = [v["assumption"] for v in s["assumption_violations"]]
    assert names == ["V >= delta_v^2 qE'^2"]         # delta_v = 5 > 0.915 breaks (43)
    assert s["G_L_max"] < design.bounds["G_L_bar"] and s["A_abs_max"] < design.bounds["A_max"]


def test_shape_flywheels_off_degrade_position_tracking(nominal, design):
    """Figs 8-9: E1, E2 thresholds 30 and 35 (> their initial speeds): q_E grows."""
    off = load_design(DESIGNS / "paper_shape_flywheels_off.toml")
    assert off.flywheels["E1"]["f_o"] == 30.0 and off.flywheels["E2"]["f_o"] == 35.0
    r = simulate(off)
    s = summarize(r)
    nom = nominal[1]
    assert s["P1_on_fraction"] == s["P2_on_fraction"] == 0.0
    # Fig. 8: "V(t) should increase" -- measured mean 6.8e-6 J against 2.3e-7 J
    assert np.mean(r.diag["V"]) > 10 * np.mean(nominal[0].diag["V"])
    assert s["position_error_rms"] > 4 * nom["position_error_rms"]   # measured 1.65 vs 0.31 um
    assert s["controller_energy_max"] <= s["energy_bound"]


def test_locked_thresholds_of_the_paper_do_not_switch_L_off(nominal, design):
    """Disagreement with Figs 10-11: f_o = 7 and 10 stay below x0 = 9 and 13.4, and the locked
    flywheels exchange micro-joules, so they stay ON and nothing changes."""
    locked = load_design(DESIGNS / "paper_locked_flywheels_off.toml")
    assert locked.flywheels["L1"]["f_o"] == 7.0 and locked.flywheels["L2"]["f_o"] == 10.0
    s = summarize(simulate(locked))
    assert s["G_L_max"] < 1e-6 < locked.bounds["G_L_bar"]   # measured 1.5e-8 J against 2 J
    assert s["flywheel_on_fraction"]["L1"] == s["flywheel_on_fraction"]["L2"] == 1.0
    assert s["force_error_rms"] == pytest.approx(nominal[1]["force_error_rms"], rel=1e-6)


def test_locked_flywheels_below_threshold_degrade_force_tracking(nominal, design):
    """Thresholds above the initial speeds (L1: 30 > 9, L2: 40 > 13.4): force tracking degrades."""
    s = summarize(simulate(design.replace(flywheels={"L1": {"f_o": 30.0}, "L2": {"f_o": 40.0}})))
    nom = nominal[1]
    assert s["flywheel_on_fraction"]["L1"] == 0.0
    assert s["force_error_rms"] > 5 * nom["force_error_rms"]   # measured 0.46 vs 0.043 N
    assert s["position_error_rms"] < 2 * nom["position_error_rms"]
    assert s["controller_energy_max"] <= s["energy_bound"]


def test_cli_simulate_writes_summary_series_and_figures(tmp_path, capsys):
    import json

    from telemicro_design.cli import main

    out = tmp_path / "run"
    rc = main(["simulate", str(DESIGNS / "paper_table_iv.toml"), "--duration", "0.5", "--out", str(out)])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    for key in ("position_error_rms", "position_error_max", "force_error_rms", "contact_force_max",
                "controller_energy_max", "energy_bound", "flywheel_min_speed",
                "assumption_violations", "wall_seconds"):
        assert key in s
    assert s["samples"] == 5000 and s["force_error_rms"] is None   # no contact in 0.5 s
    assert set(s["flywheel_min_speed"]) == {"L1", "L2", "E1", "E2"}
    for name in ("positions", "forces", "tracking_error", "flywheels", "lyapunov", "energy"):
        assert (out / f"{name}.png").stat().st_size > 1000
    with np.load(out / "timeseries.npz") as z:
        assert z["time"].size == 5000 and "q_E" in z and "state_xf_L1" in z
    assert not list(out.glob("*.tmp*"))
    assert "position error rms" in capsys.readouterr().out


def test_cli_simulate_bad_scenario_exits_2(tmp_path, capsys):
    from telemicro_design.cli import main

    rc = main(["simulate", str(DESIGNS / "paper_table_iv.toml"), "--scenario", "moon",
               "--out", str(tmp_path)])
    assert rc == 2
    assert "--scenario 'moon' is unknown: choose one of ['paper']" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_robustness_study_metrics_equal_the_full_simulation(design):
    """The metrics-only map over believed parameters reproduces simulate() run by run."""
    from telemicro_design.closed_loop import believed_samples, robustness_study

    bs = [design.believed] + believed_samples(design, 2, spread=0.3, seed=3)
    runs = robustness_study(design, bs, duration=1.0, jit=False, threads=1)
    for b, run in zip(bs, runs):
        s = summarize(simulate(design.replace(believed=b), duration=1.0))
        assert run["finite"]
        assert run["position_error_rms"] == pytest.approx(s["position_error_rms"], rel=1e-9)
        assert run["position_error_max"] == pytest.approx(s["position_error_max"], rel=1e-9)
        assert run["controller_energy_max"] == pytest.approx(s["controller_energy_max"], rel=1e-9)
        for n in ("L1", "L2", "E1", "E2"):
            assert run["flywheel_min_speed"][n] == pytest.approx(s["flywheel_min_speed"][n], rel=1e-12)
    assert runs[1]["position_error_rms"] != runs[0]["position_error_rms"]


def test_small_flywheels_show_that_only_the_nsd_ports_are_bounded(design):
    """Flywheels 1e7 times lighter (c^2 = 1.35e-5 J, less than the run needs): the flywheels
    empty, the NSD port energy stays <= c^2 and the flywheel ledger stays exact, but the work the
    real actuators do exceeds c^2 -- (49), the 20 Hz velocity filters, the believed actuator gains
    and the sampled Kp spring are outside the continuous-time NSD argument -- and the audit says so."""
    tiny = {n: {"M_f": 1e-7} for n in ("L1", "L2", "E1", "E2")}
    runs = {}
    for mod49 in (True, False):
        r = simulate(design.replace(flywheels=tiny, options={"modification_49": mod49}))
        a = energy_audit(r)
        s = summarize(r, a)
        c2 = s["energy_bound"]
        assert c2 == pytest.approx(1.3516e-5)
        assert s["flywheel_min_speed"]["L2"] == 0.0                 # emptied
        assert s["controller_energy_internal_max"] <= c2             # measured 5.2e-6 / 6.2e-6 J
        assert s["flywheel_ledger_max_abs"] < 1e-15
        assert s["controller_energy_max"] > 2 * c2                   # measured 1.8e-4 / 4.0e-5 J
        broken = [v for v in s["assumption_violations"]
                  if v["assumption"] == "generated energy <= c^2 (actuator work)"]
        assert broken and broken[0]["equation"] == "(12), (33)" and broken[0]["bound"] == c2
        runs[mod49] = s
    assert runs[True]["controller_energy_max"] > 3 * runs[False]["controller_energy_max"]


@pytest.mark.parametrize("opts", [{"lowpass_hz": 0.0}, {"velocity_lowpass_hz": 0.0},
                                  {"lowpass_hz": 200.0, "velocity_lowpass_hz": 200.0}])
def test_the_20_hz_filters_keep_the_sampled_loop_out_of_saturation(design, opts):
    """Section 10's 20 Hz filters are not cosmetic: without them (or at 200 Hz) the sampled loop
    with Table IV's gains oscillates against the voltage limits (measured 94-100 % saturated)."""
    s = summarize(simulate(design.replace(options=opts), duration=2.0))
    nominal = summarize(simulate(design, duration=2.0))
    assert nominal["saturated_fraction"] < 0.01
    assert s["saturated_fraction"] > 0.5
