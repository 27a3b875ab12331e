"""Output-error identification: exact assembled derivatives, accuracy from the paper's start on data
whose truth is far from Tables I-III (issue 3, item 7), offsets, the passive option."""
import json
import math

import casadi as ca
import numpy as np
import pytest

import telemicro_id.estimation as est
import telemicro_id.shooting as shooting
import telemicro_id.starts as starts
import telemicro_id.structure as structure
from telemicro_id.records import make_record
from telemicro_id.cli import main
from telemicro_id.experiments import load_experiment
from telemicro_id.identifiability import analyse
from telemicro_id.kernels import step_kernels
from telemicro_id.parameters import ParameterError, ParameterSet, paper_parameters
from telemicro_id.recipes import identify_master, validate
from telemicro_id.synth import synth_slave_sine, synth_slave_step, synth_slave_tracking

# Our own truth, a factor 2.7 ... 22 away from Tables II-III (K2 is the datasheet value, fixed).
SLAVE_TRUTH = {"M2": 0.6, "B2": 400.0, "K2": 3.0e5, "K_prime": 0.75, "sigma0": 1.5e5, "sigma1": 3.0e3,
               "sigma2": 5.0e3, "Fc": 2.0, "Fs": 3.5, "v_st": 2.0}
# Table I: a = 67, k = 648.1; ours 3.35x and 3.9x away.
MASTER_TRUTH = {"a": 20.0, "k": 2500.0, "J": 0.35e-4, "L_eff": 0.15}


def _toml(path, model, values):
    path.write_text(f'model = "{model}"\n[parameters]\n' + "".join(f"{k} = {v!r}\n" for k, v in values.items()))
    return path


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """10 kHz records made by `telemicro-id synth` (2 nm sensor noise, quantised encoder)."""
    d = tmp_path_factory.mktemp("rig")
    s = _toml(d / "slave.toml", "slave", SLAVE_TRUTH)
    m = _toml(d / "master.toml", "master", MASTER_TRUTH)
    # Seeds: over seeds 0-7 of this set-up, 43 of 48 95 % intervals held the truth (90 %).
    assert main(["synth", "slave_step", "--slave", str(s), "--duration", "0.1", "--seed", "6", "--out", str(d)]) == 0
    assert main(["synth", "slave_sine", "--slave", str(s), "--duration", "1.0", "--seed", "7", "--out", str(d)]) == 0
    assert main(["synth", "slave_sine", "--slave", str(s), "--frequency", "3", "--duration", "0.5",
                 "--seed", "8", "--out", str(d)]) == 0
    assert main(["synth", "master_step", "--master", str(m), "--out", str(d)]) == 0
    return d


@pytest.fixture(scope="module")
def slave_fit(rig):
    exps = [load_experiment(rig / "slave_step_52V.csv"), load_experiment(rig / "slave_sine_1Hz.csv")]
    res = est.fit(exps, "slave", paper_parameters("slave"), fix={"K2": 3e5})
    return res, analyse(res)


def test_assembled_jacobian_and_hessian_are_exact(monkeypatch):
    """The sparse NLP derivatives built from the per-sample kernels equal CasADi's own AD; the Hessian
    plus the Levenberg-Marquardt damping of the free columns (``shooting.PARAMETER_DAMPING / N`` on
    their diagonal, times the objective's multiplier), which only shapes IPOPT's steps."""
    paper = paper_parameters("slave")
    e = synth_slave_sine(paper, frequency=20.0, duration=0.004, seed=2)
    lay = est.make_layout(paper, fix={"K2": 3e5}, tie=[("B2", "sigma2")])
    monkeypatch.setattr("telemicro_id.records.step_kernels", lambda *a, **k: step_kernels(*a, compile=False))
    recs = [make_record("slave", e, paper, True, 1e-7), make_record("slave", e, paper, False, 1e-7)]
    nlp = shooting._OutputErrorNLP(recs, lay, shooting._passive_constraint(lay)[0],
                                   damping=shooting.PARAMETER_DAMPING)
    w, g, f = nlp.nlp["x"], nlp.nlp["g"], nlp.nlp["f"]
    lf, lg = ca.MX.sym("lf"), ca.MX.sym("lg", nlp.ng)
    rng = np.random.default_rng(0)
    w0 = nlp.initial(rng.normal(size=lay.nf) * 0.1) + rng.normal(size=nlp.nw) * 0.01
    lg0 = rng.normal(size=nlp.ng)
    J_ref = ca.Function("J", [w], [ca.jacobian(g, w)])(w0).full()
    H_ref = ca.Function("H", [w, lf, lg], [ca.triu(ca.hessian(lf * f + ca.dot(lg, g), w)[0])])(w0, 0.7, lg0).full()
    J = ca.DM(nlp.jac_g(w0, [])[1]).full()
    H = ca.DM(nlp.hess_l(w0, [], 0.7, lg0)).full()
    assert np.abs(J - J_ref).max() <= 1e-12 * np.abs(J_ref).max()
    damping = np.zeros_like(H_ref)
    damping[np.arange(lay.nf), np.arange(lay.nf)] = 0.7 * shooting.PARAMETER_DAMPING / sum(r.N for r in recs)
    assert shooting.PARAMETER_DAMPING > 0
    assert np.abs(H - H_ref - damping).max() <= 1e-12 * np.abs(H_ref).max()


def test_batched_scan_solves_equal_the_per_point_ones():
    """The equation-error scan's batched NNLS (``_nnls_grams``) gives each grid point's residual and
    coefficients bit for bit as ``_nnls_gram`` alone does: interior points, points whose least-squares
    answer has a negative coefficient (NNLS), and a batch with a singular point (each on its own, inf)."""
    from telemicro_id import equation_error as ee

    rng = np.random.default_rng(3)
    A = rng.normal(size=(40, 50, 4))
    b = A @ np.array([1.0, 2.0, 0.5, 3.0]) + rng.normal(size=(40, 50)) * 0.1
    b[::2] = A[::2] @ np.array([1.0, -2.0, 0.5, 3.0])          # half of them want a negative coefficient
    G, c, bb = np.einsum("gia,gib->gab", A, A), np.einsum("gia,gi->ga", A, b), np.einsum("gi,gi->g", b, b)
    for Gs in (G, np.concatenate([G, np.zeros((1, 4, 4)) - np.eye(4)])):   # the second: a non-PD point
        cs, bs = (c, bb) if len(Gs) == len(G) else (np.vstack([c, c[:1]]), np.append(bb, bb[0]))
        got = ee._nnls_grams(Gs, cs, bs)
        want = [ee._nnls_gram(Gs[j], cs[j], float(bs[j])) for j in range(len(Gs))]
        assert [r for r, _ in got] == [r for r, _ in want]
        assert all(np.array_equal(x, y) for (_, x), (_, y) in zip(got, want))
    assert sum(np.any(ee._nnls_gram(G[j], c[j], float(bb[j]))[1] == 0.0) for j in range(len(G))) >= 10
    assert math.isinf(got[-1][0])


def test_solver_blas_single_threaded_only_while_solving():
    """MUMPS' OpenBLAS runs on one thread inside the solve and gets its thread count back after."""
    blas = shooting._solver_blas()
    if blas is None:
        pytest.skip("this CasADi build brings no OpenBLAS of its own")
    before = blas.openblas_get_num_threads()
    with shooting._single_threaded_blas():
        assert blas.openblas_get_num_threads() == 1
    assert blas.openblas_get_num_threads() == before


def test_slave_fit_from_the_paper_recovers_a_far_truth(slave_fit, rig):
    res, rep = slave_fit
    assert res.success
    truth = ParameterSet("slave", SLAVE_TRUTH)
    # validation on another frequency (3 Hz), open loop from rest, exact |q2dot|
    (row,) = validate(res.params, [load_experiment(rig / "slave_sine_3Hz.csv")])
    assert row["nrmse"] <= 0.005
    assert row["nrmse"] < 0.001  # measured 0.018 %: the noise floor is ~0.015 %
    checked = []
    for c in rep["columns"]:
        if not c["identifiable"]:
            continue
        true = sum(truth[n] for n in c["name"].split("+"))
        assert c["value"] == pytest.approx(true, rel=0.02), c["name"]
        assert c["ci95"][0] <= true <= c["ci95"][1], c["name"]
        checked.append(c["name"])
    assert set(checked) == {"M2", "B2+sigma2", "K_prime", "sigma0", "sigma1", "Fs"}


def test_smooth_abs_has_no_visible_bias(slave_fit):
    """The records were made with the exact |q2dot|; the fit uses sqrt(q2dot^2 + eps^2) with eps
    1e-4 of the record's rms velocity. The estimates agree with the truth far inside 0.1 %."""
    res, _ = slave_fit
    assert res.abs_eps <= 1e-3 * 1e-4  # rms velocity of the 1 Hz loop ~ 7e-5 m/s
    for n in ("K_prime", "sigma0", "Fs"):
        assert res.params[n] == pytest.approx(SLAVE_TRUTH[n], rel=1e-3)


def test_report_names_what_the_data_cannot_determine(slave_fit):
    res, rep = slave_fit
    p = rep["parameters"]
    assert "only B2+sigma2" in p["B2"]["status"] and p["B2"]["std"] is None
    # v_st = 2 m/s is far above the records' velocities: the curve is flat, held at Fc = Fs
    assert p["K2"]["fixed"] and p["v_st"]["fixed"] and p["Fc"]["fixed"]
    assert p["Fc"]["status"].startswith("held at Fc/Fs = 1")
    assert res.params["Fc"] == res.params["Fs"]
    assert "v_st" in rep["insensitive"]
    text = "\n".join(rep["statement"])
    assert "B2 - sigma2" in text and "structural" in text
    assert "common factor on M2, B2, K2, K_prime" in text and "set by the fixed K2" in text
    (stribeck,) = [n for n in res.notes if n.startswith("Stribeck curve (Fc/Fs, v_st): held -- F = ")]
    F, thr = (float(x) for x in stribeck.split("F = ")[1].split(" at level")[0].split(" against "))
    assert F < thr
    # the step shows M2: fitted by the F-test (measured F = 632 against 10.9: the held model is the joint
    # fit warm from the loop's own answer, whose other parameters already absorb part of the wrong M2)
    (m2,) = [n for n in res.notes if n.startswith("M2: fitted -- F = ")]
    F, thr = (float(x) for x in m2.split("F = ")[1].split(" at level")[0].split(" against "))
    assert F > 10 * thr
    assert res.notes[0].startswith("slave_sine_1Hz (the record that slides the stage farthest) fitted alone first")


def test_no_fixed_scale_fixes_K2_and_says_so(rig):
    """K2 is held (no force scale given); M2 is not held by the layout but decided from the data."""
    exps = [load_experiment(rig / "slave_sine_1Hz.csv")]
    notes = []
    lay = est.default_layout("slave", paper_parameters("slave"), exps, notes=notes)
    assert "K2" in lay.fixed and "M2" in lay.free
    assert any("give the datasheet stiffness (--fix K2=VALUE)" in n for n in notes)


def test_master_a_and_k_within_one_percent(rig):
    res, rep = identify_master(load_experiment(rig / "master_step_24V.csv"))
    assert res.params["a"] == pytest.approx(MASTER_TRUTH["a"], rel=0.01)
    assert res.params["k"] == pytest.approx(MASTER_TRUTH["k"], rel=0.01)
    assert rep["parameters"]["J"]["fixed"]
    assert rep["derived"]["B"] == pytest.approx(res.params["a"] * MASTER_TRUTH["J"], rel=1e-12)
    for n in ("a", "k"):
        lo, hi = rep["parameters"][n]["ci95"]
        assert lo <= MASTER_TRUTH[n] <= hi


def test_output_offset_is_estimated(rig):
    e = load_experiment(rig / "slave_sine_1Hz.csv")
    shifted = est.decimate(e, 1)
    object.__setattr__(shifted, "measurement", e.measurement - 80e-6)
    res = est.fit([shifted], "slave", paper_parameters("slave").replace(M2=0.6))
    assert res.extra["offset"] == [True]
    assert res.offsets[0] == pytest.approx(-80e-6, abs=2e-9)
    assert res.params["K_prime"] == pytest.approx(SLAVE_TRUTH["K_prime"], rel=2e-3)


def test_passive_option_enforces_eq10_and_reports_the_cost(rig):
    exps = [load_experiment(rig / "slave_sine_1Hz.csv")]
    init = paper_parameters("slave").replace(M2=0.6)
    # with Fc held at 1 N, eq. (10) needs B2+sigma2 >= sigma1*(Fs-Fc)/Fc ~ 7500 > the true 5400
    res = est.fit(exps, "slave", init, fix={"K2": 3e5, "Fc": 1.0, "v_st": 45.0}, passive=True)
    p = res.params
    ps = res.extra["passive"]
    assert p["sigma2"] >= p["sigma1"] * (p["Fs"] - p["Fc"]) / p["Fc"] * (1 - 1e-6)
    assert ps["margin_rho"] >= -1e-6 * p["sigma2"]
    # the unconstrained optimum (the truth: B2+sigma2 = 5400) is not passive, so it costs fit:
    # measured cost 18.0 vs 0.50 (x36)
    assert ps["cost_increase_relative"] > 10.0
    assert ps["unconstrained_status"] == "Solve_Succeeded"


# Two far truths of the earlier `benchmarks/bench_convergence.py` (flat curves, K2 and M2 given;
# `git show 1921d0d:benchmarks/bench_convergence.py`, seed 0, draws 3 and 5): every parameter a
# factor 2-30 from Tables II-III (K2 x4.2 and x2.6, sigma1 /11 and x18, Fs /3 and /28, ...).
FAR_TRUTHS = [
    {"M2": 8.89, "B2": 52.2, "K2": 1.25e6, "K_prime": 2.72, "sigma0": 4.66e5, "sigma1": 72.9,
     "sigma2": 885.0, "Fc": 22.2, "Fs": 3.33, "v_st": 16.2},
    {"M2": 0.0915, "B2": 1.09e4, "K2": 7.83e5, "K_prime": 1.95, "sigma0": 5.34e5, "sigma1": 1.44e4,
     "sigma2": 1.93e5, "Fc": 24.2, "Fs": 0.362, "v_st": 10.1},
]


@pytest.mark.parametrize("k", range(len(FAR_TRUTHS)))
def test_converges_from_the_paper_on_far_truths(k):
    """Issue item 1: from Tables II-III, no tuning, to the noise floor (1 s, 10 kHz, 1 Hz loop)."""
    truth = ParameterSet("slave", FAR_TRUTHS[k])
    exp = synth_slave_sine(truth, frequency=1.0, duration=1.0, seed=20 + k)
    val = synth_slave_sine(truth, frequency=3.0, duration=0.5, seed=30 + k)
    res = est.fit([exp], "slave", paper_parameters("slave"), fix={"K2": truth["K2"], "M2": truth["M2"]})
    assert res.success
    floor = validate(truth, [val])[0]["nrmse"]
    assert validate(res.params, [val])[0]["nrmse"] <= 1.2 * floor
    rep = analyse(res)
    checked = [c for c in rep["columns"] if c["identifiable"]]
    assert {"K_prime", "sigma0"} <= {c["name"] for c in checked}
    for c in checked:
        true = sum(truth[n] for n in c["name"].split("+"))
        assert c["value"] == pytest.approx(true, rel=0.05), c["name"]
        assert abs(c["value"] - true) <= 4.0 * c["std"], c["name"]


# --- issue 16: rigs unlike Tables II-III, from the defaults with only the datasheet K2 --------------------
# A light, soft stage whose Stribeck velocity lies inside the 1 Hz loop's velocities (peak |q2dot| ~ 2.6e-4
# m/s), Fc/Fs = 0.49: the fit that held Fc, v_st at the paper's 7 N, 45 m/s validated at 16.5 % here.
LIGHT = {"M2": 0.3, "B2": 150.0, "K2": 5e4, "K_prime": 0.2194, "sigma0": 2e5, "sigma1": 300.0, "sigma2": 2000.0,
         "Fc": 0.22, "Fs": 0.45, "v_st": 1e-4}


@pytest.fixture(scope="module")
def light_fit():
    truth = ParameterSet("slave", LIGHT)
    loop = synth_slave_sine(truth, frequency=1.0, duration=1.5, seed=41)
    step = synth_slave_step(truth, duration=0.1, seed=42)
    res = est.fit([loop, step], "slave", paper_parameters("slave"), fix={"K2": LIGHT["K2"]})
    return truth, res, analyse(res)


def test_stribeck_inside_the_records_velocities_is_found_from_the_defaults(light_fit):
    truth, res, rep = light_fit
    val = synth_slave_sine(truth, frequency=3.0, duration=0.5, seed=43)
    floor = validate(truth, [val])[0]["nrmse"]
    assert validate(res.params, [val])[0]["nrmse"] <= 1.2 * floor   # measured 1.00x
    assert any(n.startswith("Stribeck curve (Fc/Fs, v_st): fitted") for n in res.notes)
    assert any(n.startswith("M2: fitted") for n in res.notes)
    checked = []
    for n, a in rep["parameters"].items():
        if a["identifiable"]:
            assert abs(res.params[n] - truth[n]) <= 3.0 * a["std"], n
            checked.append(n)
    assert {"M2", "K_prime", "sigma0", "Fs", "Fc", "v_st"} <= set(checked)
    # the answer passes the gate's parameter conditions (eqs. (6), (10), (14)), computed by the fit itself
    conds = {c["id"]: c for c in res.extra["conditions"]}
    assert conds["lugre_parameters"]["passed"] and conds["slave_passivity"]["passed"]
    assert res.params["Fc"] <= res.params["Fs"] and not res.extra["quality"]["poor"]


def test_closed_loop_log_fits_as_well_as_an_open_loop_one():
    """A PI position loop around the light stage tracking a 1 Hz sine (the voltage logged as applied,
    the sensor noise fed back): the same answer as from open-loop records."""
    truth = ParameterSet("slave", LIGHT)
    rec = synth_slave_tracking(truth, amplitude=20e-6, duration=1.5, seed=44)
    val = synth_slave_sine(truth, frequency=3.0, duration=0.5, seed=43)
    res = est.fit([rec], "slave", paper_parameters("slave"), fix={"K2": LIGHT["K2"]})
    floor = validate(truth, [val])[0]["nrmse"]
    assert validate(res.params, [val])[0]["nrmse"] <= 1.2 * floor   # measured 1.00x
    for n in ("M2", "K_prime", "sigma0", "Fc", "Fs", "v_st"):
        assert res.params[n] == pytest.approx(truth[n], rel=0.05), n


def test_friction_driven_stage_without_a_spring():
    """K2 = 0 (no restoring spring) is a valid slave; the force scale then comes from M2."""
    truth = paper_parameters("slave").replace(M2=0.5, K2=0.0, B2=200.0, sigma0=2e5, sigma1=400.0, sigma2=3000.0,
                                              Fc=0.3, Fs=0.5, v_st=2e-4, K_prime=0.2)
    rec = synth_slave_sine(truth, frequency=1.0, duration=1.5, seed=45)
    val = synth_slave_sine(truth, frequency=3.0, duration=0.5, seed=46)
    with pytest.raises(ParameterError, match="no force scale: K2 = 0"):
        est.fit([rec], "slave", paper_parameters("slave"), fix={"K2": 0.0})
    res = est.fit([rec], "slave", paper_parameters("slave"), fix={"K2": 0.0, "M2": 0.5})
    assert res.params["K2"] == 0.0
    floor = validate(truth, [val])[0]["nrmse"]
    assert validate(res.params, [val])[0]["nrmse"] <= 1.2 * floor   # measured 1.00x
    for n in ("K_prime", "sigma0", "Fc", "Fs"):
        assert res.params[n] == pytest.approx(truth[n], rel=0.05), n


def test_priors_and_bounds_that_contradict_are_refused_before_solving(rig):
    exps = [load_experiment(rig / "slave_sine_1Hz.csv")]
    p = paper_parameters("slave")
    cases = [({"priors": {"M2": (2.17, 0.0)}}, "std must be finite and > 0"),
             ({"priors": {"M2": (-1.0, 0.4)}}, "mean must be finite and > 0"),
             ({"priors": {"K3": (1.0, 0.1)}}, "unknown slave parameter"),
             ({"priors": {"M2": (2.17, 0.4)}, "fix": {"M2": 2.0}}, "contradict each other"),
             ({"priors": {"M2": (2.17, 0.4)}, "bounds": {"M2": (3.0, 4.0)}}, "outside --bound M2"),
             ({"priors": {"Fc": (2.0, 0.1), "Fs": (1.0, 0.1)}}, r"breaks eq. \(6\)"),
             ({"fix": {"Fc": 2.0, "Fs": 1.0}}, r"breaks eq. \(6\)"),
             ({"bounds": {"M2": (4.0, 3.0)}}, "lower bound is above the upper one"),
             ({"fix": {"K2": 1e5}, "bounds": {"K2": (1.0, 2.0)}}, "--fix K2=100000 lies outside --bound K2")]
    for kw, msg in cases:
        with pytest.raises(ParameterError, match=msg):
            est.fit(exps, "slave", p, **kw)


def test_a_record_shorter_than_its_unknowns_is_refused_naming_it():
    """5 samples of a slave sine for 14 unknowns (10 parameters, 3 states, an offset): refused before any
    solve, the record named (it crashed in the data-based start's smoothing with a traceback); 15 fit."""
    p = paper_parameters("slave")
    short = synth_slave_sine(p, frequency=1.0, duration=5e-4)
    assert len(short) == 5
    with pytest.raises(ParameterError, match=r"5 samples, no more than the 14 unknowns of a slave fit"):
        est.fit([short], "slave", p, fix={"K2": p["K2"]})
    est._long_enough([synth_slave_sine(p, frequency=1.0, duration=1.5e-3)], p)   # 15 samples: no error


def test_a_prior_enters_the_fit_and_its_interval(rig):
    """A loop alone barely sees M2: with a datasheet prior M2 = 0.6 +- 0.05 kg the answer stays near it and
    its reported interval is no wider than the prior's."""
    exps = [load_experiment(rig / "slave_sine_1Hz.csv")]
    res = est.fit(exps, "slave", paper_parameters("slave"), fix={"K2": 3e5}, priors={"M2": (0.6, 0.05)})
    rep = analyse(res)
    assert res.params["M2"] == pytest.approx(0.6, abs=0.1)
    assert rep["parameters"]["M2"]["std"] <= 0.05 * 1.01
    assert "with the prior 0.6" in rep["parameters"]["M2"]["status"]


def test_fallback_start_prefers_a_nearly_feasible_point_to_a_lower_infeasible_misfit():
    """Measured on the piezo-dbo test record: the lowest misfit (7.048) sat at max|defect| 3.5e-3 and the
    final stage cycled from it for 300 iterations; the nearly feasible point (7.1505, 1.3e-6) is the optimum."""
    from types import SimpleNamespace

    pts = [SimpleNamespace(extra={"data_cost": 7.048, "max_defect": 3.5e-3}),
           SimpleNamespace(extra={"data_cost": 7.1505, "max_defect": 1.3e-6}),
           SimpleNamespace(extra={"data_cost": 30.4, "max_defect": 1e-9})]
    assert min(pts, key=starts._fallback_key) is pts[1]
    far = [SimpleNamespace(extra={"data_cost": 5.0, "max_defect": 1e-1}),
           SimpleNamespace(extra={"data_cost": 9.0, "max_defect": 1e-3})]
    assert min(far, key=starts._fallback_key) is far[0]  # none nearly feasible: the misfit decides


def test_v_st_bracket_keeps_the_curve_free_fit_out_of_the_flat_valley():
    """The v_st profile's bracket (``_bounded``) bounds the v_st column to it, moving a start outside
    inside first; ``_held`` drops the column and keeps the other bounds; ``_flat_over`` calls a fit
    flat when Fc/Fs is on 1 or v_st lies outside 0.1-10x the records' peak |q2dot| (the flat valley of
    convergence-study truth 2's loop: Fc/Fs 0.05 at v_st = 0.031 m/s, peak 4e-5 m/s)."""
    from types import SimpleNamespace

    p = paper_parameters("slave").replace(Fc=0.5, Fs=1.0, v_st=0.031)
    lay = est.make_layout(p, fix={"K2": p["K2"]}, bounds={"v_st": (1e-8, 1e-1)})
    b = structure._bounded(lay, "v_st", (1e-5, 1e-4))
    j = b.column_names.index("v_st")
    assert b.reference["v_st"] == pytest.approx(1e-4)  # clipped into the bracket
    assert b.reference["v_st"] * math.exp(b.lower[j]) == pytest.approx(1e-5)
    assert b.reference["v_st"] * math.exp(b.upper[j]) == pytest.approx(1e-4)
    assert structure._bounded(lay, "v_st", None) is lay
    h = structure._held(b, "v_st")
    assert "v_st" not in h.column_names and h.nf == b.nf - 1
    assert np.array_equal(h.lower, np.delete(b.lower, j)) and np.array_equal(h.upper, np.delete(b.upper, j))
    fit_at = lambda **kw: SimpleNamespace(params=p.replace(**kw))  # noqa: E731
    vmax = 4e-5
    assert structure._flat_over(fit_at(Fc=0.05, v_st=0.031), vmax)          # v_st 775x the peak: flat
    assert structure._flat_over(fit_at(Fc=1.0, v_st=4e-5), vmax)            # Fc/Fs on 1: flat
    assert structure._flat_over(None, vmax)                                 # no curve-free fit converged
    assert not structure._flat_over(fit_at(Fc=0.8, v_st=1.3e-5), vmax)      # a drop inside the velocities


def test_base_model_is_fitted_only_when_it_can_change_the_answer():
    """``structure._base_unneeded``: the smallest structure (both groups held) is skipped when the
    elimination from the full model keeps a structure without consulting it and no retry can start
    from it (every larger fit converged, or the best one is at the noise); it is fitted otherwise."""
    from types import SimpleNamespace

    rng = np.random.default_rng(0)
    noise = rng.standard_normal(2000)
    S, M = structure.STRIBECK_GROUP, "M2"
    full, s_only, m_only, base = frozenset({S, M}), frozenset({S}), frozenset({M}), frozenset()
    subsets, K = [full, s_only, m_only, base], {S: 2, M: 1}
    lay = SimpleNamespace(columns=(), lower=np.zeros(0), upper=np.zeros(0))

    def fake(cost):  # a fit with white residuals and the given misfit (0.5 at the noise)
        return SimpleNamespace(extra={"data_cost": cost}, experiments=[SimpleNamespace(measurement=noise)],
                               states=[np.zeros((3, 2000))], offsets=[0.0], layout=lay, s=np.zeros(0),
                               params={"M2": 0.3, "Fc": 0.2, "Fs": 0.4, "v_st": 1e-4})

    both = {full: fake(0.49), s_only: fake(5.2), m_only: fake(1590.0)}
    assert structure._base_unneeded(both, subsets, K, 1)                 # both groups significant
    assert structure._base_unneeded({**both, m_only: None}, subsets, K, 1)  # the light rig: M2-only failed
    far = {full: fake(3.0), s_only: fake(30.0), m_only: None}             # best fit 6x the noise:
    assert not structure._base_unneeded(far, subsets, K, 1)              # a retry could start from the base
    weak = {full: fake(0.49), s_only: fake(0.4901), m_only: fake(1590.0)}  # M2 not significant: dropped,
    assert not structure._base_unneeded(weak, subsets, K, 1)             # then S is tested against the base
    assert not structure._base_unneeded({full: None, s_only: fake(0.49), m_only: fake(0.5)}, subsets, K, 1)
