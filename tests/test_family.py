"""The slave model family (issue 15): names in the contract, the N-element / asymmetric / creep model,
its conditions, and the family fit."""
import numpy as np
import pytest

from telemicro_contract.conditions import slave_conditions
from telemicro_contract.parameters import (SLAVE_SPEC, ParameterError, SlaveStructure, slave_combinations,
                                           slave_spec, structure_of)
from telemicro_id.models import model_of, slave_model
from telemicro_id.parameters import ParameterSet, paper_parameters


def _split(p, a=0.5, structure=SlaveStructure(2)):
    """N = 2 whose element 2 is element 1 scaled by a, element 1 by (1 - a): the same slave as p."""
    extra = {"sigma0_2": a * p["sigma0"], "sigma1_2": a * p["sigma1"], "Fc_2": a * p["Fc"], "Fs_2": a * p["Fs"],
             "K_quad": 0.0, "k_cr_1": 0.0, "tau_cr_1": 1.0}
    q = p.replace(**{n: (1 - a) * p[n] for n in ("sigma0", "sigma1", "Fc", "Fs")})
    return q.extended(structure, extra)


def test_paper_structure_is_the_paper_spec_and_states():
    s = SlaveStructure()
    assert slave_spec(s) is SLAVE_SPEC and s.is_paper
    assert slave_model().states == ("q2", "q2dot", "z") == s.states
    assert paper_parameters("slave").structure == s
    assert slave_model(0.0, s) is slave_model()


def test_family_names_and_structure_from_names():
    s = SlaveStructure(3, "quadratic", 2)
    names = list(s.spec)
    assert names[:10] == list(SLAVE_SPEC)
    assert names[10:] == ["sigma0_2", "sigma1_2", "Fc_2", "Fs_2", "sigma0_3", "sigma1_3", "Fc_3", "Fs_3",
                          "K_quad", "k_cr_1", "tau_cr_1", "k_cr_2", "tau_cr_2"]
    assert structure_of(names) == s
    assert s.states == ("q2", "q2dot", "z", "z_2", "z_3", "w_cr_1", "w_cr_2")
    combos = {c.name: c.kind for c in slave_combinations(s)}
    assert combos["B2+sigma2"] == "sum" and combos["sigma0+sigma0_2+sigma0_3"] == "total"
    assert "K_quad" in next(c for c in slave_combinations(s) if c.kind == "scale").parameters


@pytest.mark.parametrize("kw, needle", [
    (dict(elements=0), "1 ... 8"), (dict(elements=9), "1 ... 8"), (dict(asymmetry="cubic"), "asymmetry"),
    (dict(creep=-1), "creep"), (dict(elements=2.5), "integer")])
def test_bad_structures_are_refused_with_the_reason(kw, needle):
    with pytest.raises(ParameterError, match=needle):
        SlaveStructure(**kw)


def test_incomplete_element_in_a_file_is_named(tmp_path):
    p = dict(paper_parameters("slave"))
    with pytest.raises(ParameterError, match=r"missing slave parameter\(s\) \['Fc_2', 'Fs_2'\].*f.json"):
        ParameterSet("slave", {**p, "sigma0_2": 1e4, "sigma1_2": 1.0}, "f.json")
    with pytest.raises(ParameterError, match="unknown slave parameter.*sigma7"):
        ParameterSet("slave", {**p, "sigma7": 1.0})


def test_split_element_simulates_as_the_single_one():
    """Two elements of one presliding length are one element of the summed levels (eq. (6) is
    homogeneous in sigma0, sigma1, Fc, Fs at fixed Fs/sigma0): the family reduces to the paper."""
    p = paper_parameters("slave")
    q = _split(p, 0.3, SlaveStructure(2, "quadratic", 1))
    t = np.arange(0, 0.3, 1e-4)
    u = 5 * np.sin(2 * np.pi * 5 * t) + 2.0
    y1 = slave_model().simulate(p, u)[:, 0]
    X = model_of(q).simulate(q, u)
    assert X.shape[1] == 5
    assert np.max(np.abs(X[:, 0] - y1)) <= 1e-9 * np.max(np.abs(y1))
    assert np.allclose(X[:, 2], X[:, 3], rtol=1e-9, atol=1e-18)   # z_2 = z


def test_compiled_simulation_gives_the_virtual_machines_states():
    """The family fit's starts simulate as compiled C (kernels.compiled_chunk): the same states to
    the last bit, also in the last, padded piece (3 000 samples = 2 048 + 952)."""
    import shutil

    from telemicro_id.kernels import compiled_chunk

    q = _split(paper_parameters("slave"), 0.3, SlaveStructure(2, "quadratic", 1))
    t = np.arange(0, 0.3, 1e-4)
    u = np.column_stack([5 * np.sin(2 * np.pi * 5 * t) + 2.0, 0.1 * np.cos(2 * np.pi * 3 * t)])
    m = model_of(q)
    x0 = [1e-7, 0.0, 1e-8, -1e-8, 0.0]
    vm, cc = m.simulate(q, u, x0=x0), m.simulate(q, u, x0=x0, compiled=True)
    assert len(t) == 3000 and np.array_equal(vm, cc)
    assert compiled_chunk(m, 1e-4).class_name() == ("External" if shutil.which("gcc") else "MXFunction")
    assert np.abs(vm[-1, 0]) > 1e-6   # a real trajectory


def test_quadratic_term_and_creep_act():
    p = paper_parameters("slave")
    s = SlaveStructure(1, "quadratic", 1)
    t = np.arange(0, 2.0, 1e-3)
    u = np.full_like(t, 10.0)
    base = slave_model().simulate(p, u, Ts=1e-3)[:, 0]
    q = p.extended(s, {"K_quad": 0.1 * p["K_prime"], "k_cr_1": 0.0, "tau_cr_1": 0.5})
    X = model_of(q).simulate(q, u, Ts=1e-3)
    # at a constant 10 V the force K' v + K_quad v^2 is that of K' twice as large
    twice = slave_model().simulate(p.replace(K_prime=2 * p["K_prime"]), u, Ts=1e-3)[:, 0]
    assert np.max(np.abs(X[:, 0] - twice)) <= 1e-9 * np.max(np.abs(twice))
    c = p.extended(s, {"K_quad": 0.0, "k_cr_1": p["K2"], "tau_cr_1": 0.5})
    Y = model_of(c).simulate(c, u, Ts=1e-3)[:, 0]
    # creep: the stage settles (0.06 s) against K2 + k_cr first, then creeps towards K' v/K2 as the
    # Maxwell element relaxes (tau 0.5 s): measured 0.71 of the static stroke at 0.5 s, 0.94 at 2 s
    r = Y / np.where(base == 0, np.nan, base)
    k = np.searchsorted(t, [0.3, 0.5, 1.0, 1.999])
    assert r[k[1]] < 0.75 and r[k[-1]] > 0.9 and np.all(np.diff(r[k[0]:]) > 0)


def test_conditions_per_element_sum_of_needs():
    p = paper_parameters("slave")
    q = _split(p, 0.5)
    c6, c10, c14 = slave_conditions(q)
    one = slave_conditions(p)
    # same needs in total: element needs are sigma1_i (Fs_i - Fc_i)/Fc_i, homogeneous of degree 1
    assert c10.rhs == pytest.approx(one[1].rhs / 1.0 * 1.0, rel=1e-12)
    assert c14.margin == pytest.approx(one[2].margin, rel=1e-12)
    bad = slave_conditions({**q, "Fc_2": 2 * q["Fs_2"]})[0]
    assert not bad.passed and "tightest is element 2" in bad.message


def test_choice_values_are_checked_with_the_reason():
    from telemicro_id.family import parse_choice

    assert parse_choice("elements", "auto", 8) == "auto" and parse_choice("elements", "4", 8) == 4
    assert parse_choice("creep", "none", 4) == 0
    assert parse_choice("asymmetry", "quadratic", 0, ("none", "quadratic")) == "quadratic"
    for what, val, needle in (("elements", "0", r"--elements 0: must be 1 \.\.\. 8"),
                              ("elements", "two", "expected auto or an integer"),
                              ("creep", "5", r"--creep 5: must be 0 \.\.\. 4")):
        with pytest.raises(ParameterError, match=needle):
            parse_choice(what, val, 8 if what == "elements" else 4)
    with pytest.raises(ParameterError, match=r"--asymmetry 'cubic'.*\['none', 'quadratic'\]"):
        parse_choice("asymmetry", "cubic", 0, ("none", "quadratic"))


def test_a_member_too_large_for_the_records_is_refused():
    from telemicro_id.experiments import Experiment
    from telemicro_id.family import check_size

    t = np.arange(200) * 1e-3
    e = Experiment("short", "slave_loop", t, np.sin(t), 1e-6 * np.sin(t), 1e-3)
    check_size(SlaveStructure(2), [e], 7)                        # 10 parameters for 200 samples
    with pytest.raises(ParameterError, match=r"N=8 quadratic creep=4: 37 free parameters for 200 samples"):
        check_size(SlaveStructure(8, "quadratic", 4), [e], 7)


def test_parameter_sets_cross_process_boundaries():
    """Multi-start and sweeps send parameter sets to worker processes by pickle: the paper's and a
    family member's come back equal, with their specification (a stored mapping proxy broke them)."""
    import pickle

    from telemicro_id.family import ladder_set, member_set

    p = paper_parameters("slave")
    member = ladder_set(member_set(p, SlaveStructure(1, "quadratic", 1), {"K_quad": 0.01, "k_cr_1": 1e3}),
                        SlaveStructure(2, "quadratic", 1), [2e-5, 2e-6], [p["sigma0"] / 2] * 2)
    for x in (p, member, paper_parameters("master")):
        y = pickle.loads(pickle.dumps(x))
        assert dict(y) == dict(x) and y.structure == x.structure and list(y.spec) == list(x.spec)


# --- the family fit (telemicro_id.family: linear start, refinement, auto, CLI) -------------------

def _member_record(p, T=8.0, Ts=5e-3, noise=2e-8, seed=1):
    """A biased 1 Hz sine 0 ... 3.6 V (as piezo-dbo) through the member p, with white sensor noise."""
    from telemicro_id.experiments import Experiment

    t = np.arange(int(round(T / Ts))) * Ts
    v = 1.8 - 1.8 * np.cos(2 * np.pi * t)
    y = model_of(p).simulate(p, v, Ts=Ts)[:, 0] + noise * np.random.default_rng(seed).standard_normal(len(t))
    return Experiment("member", "slave_sine", t, v, y, Ts)


@pytest.fixture(scope="module")
def member_fit():
    """Truth: the shipped piezo-dbo LuGre fit plus K_quad = -2 % K' /V and a creep element of 0.1 K2 at 1 s;
    the paper's slave fitted to it (K2 held)."""
    from telemicro_id.estimation import fit
    from telemicro_id.family import member_set
    from telemicro_id.parameters import load_parameters

    p1 = load_parameters("data/parameters/piezo_dbo_lugre.json")
    st = SlaveStructure(1, "quadratic", 1)
    true = member_set(p1, st, {"K_quad": -0.02 * p1["K_prime"], "k_cr_1": 0.1 * p1["K2"], "tau_cr_1": 1.0})
    e = _member_record(true)
    return true, st, e, fit([e], "slave", init=p1, fix={"K2": p1["K2"]})


def test_linear_start_and_refinement_recover_k_quad_and_creep(member_fit):
    from telemicro_id.family import fit_member, linear_start

    true, st, e, base = member_fit
    assert base.cost > 50  # the paper's slave cannot explain it (noise floor 0.5)
    ls = linear_start(base, st, taus=[1.0])
    err = {k: ls.params[k] / true[k] - 1 for k in ("K_quad", "k_cr_1")}
    assert abs(err["K_quad"]) < 0.10 and abs(err["k_cr_1"]) < 0.3, err  # measured -6.9 %, +21 %
    r = fit_member(base, st, taus=[1.0])
    err = {k: r.params[k] / true[k] - 1 for k in ("K_quad", "k_cr_1", "K_prime", "sigma0")}
    assert abs(err["K_quad"]) < 0.02 and abs(err["k_cr_1"]) < 0.10, err  # measured +0.3 %, -6.0 %
    assert abs(err["K_prime"]) < 0.01 and abs(err["sigma0"]) < 0.03, err
    assert r.cost < 0.6  # the noise floor (0.5 for white noise of the record's level): measured 0.458
    assert r.params["tau_cr_1"] == 1.0 and r.params.structure == st


def test_linear_start_chooses_creep_time_constants_with_positive_stiffness(member_fit):
    from telemicro_id.family import linear_start

    true, st, e, base = member_fit
    ls = linear_start(base, st)
    assert ls.taus == (1.0,) and ls.params["k_cr_1"] > 0  # the truth's, from the grid 0.3, 1, 3 s
    from telemicro_id.simulate import nrmse, simulate_experiment
    y0 = simulate_experiment(base.params, e, x0=base.x0(0)) + base.offsets[0]
    assert ls.nrmse[0] < 0.35 * nrmse(e.measurement, y0)  # measured 0.53 % against 1.92 %


def test_two_elements_that_do_not_converge_say_so(member_fit):
    """N >= 2 from the ladder start next to the one-element member: an NLP that stops short raises
    FitError with the reason (never a result)."""
    from telemicro_id.family import fit_elements, fit_member
    from telemicro_id.shooting import FitError

    true, st, e, base = member_fit
    one = fit_member(base, st, taus=[1.0])
    with pytest.raises(FitError, match="N=2 quadratic creep=1: IPOPT did not converge from the ladder start") as ei:
        fit_elements(one, SlaveStructure(2, "quadratic", 1), max_iter=2)
    assert ei.value.result.params.structure == SlaveStructure(2, "quadratic", 1)


@pytest.fixture(scope="module")
def two_element_fit():
    """Truth: the shipped piezo-dbo LuGre fit split 60/40 into two elements on the rungs of the
    2-element ladder (122 and 12.2 um presliding lengths); the paper's slave fitted to it (K2 held)."""
    from telemicro_id.estimation import fit
    from telemicro_id.family import ladder_lengths, ladder_set
    from telemicro_id.parameters import load_parameters

    p1 = load_parameters("data/parameters/piezo_dbo_lugre.json")
    st = SlaveStructure(2)
    L = ladder_lengths([_member_record(p1)], 2)
    true = ladder_set(p1, st, L, [0.6 * p1["sigma0"], 0.4 * p1["sigma0"]])
    e = _member_record(true)
    return true, st, L, fit([e], "slave", init=p1, fix={"K2": p1["K2"]})


@pytest.mark.parametrize("free", [False, True])
def test_two_elements_on_the_ladder_are_recovered(two_element_fit, free):
    """The ladder fit (fixed rungs, or each length within half a step of its rung) recovers the
    totals sum sigma0_i, sum Fs_i and the lengths of a two-element record; the one-element fit
    cannot explain it (measured: cost 50 -> 0.67 fixed, 0.44 free; totals +0.8 / +0.5 % fixed,
    < 0.05 % free; lengths: the rungs 2 % off the truth (the record's stroke moved them), 0.15 %
    free)."""
    from telemicro_id.family import fit_elements

    true, st, L, base = two_element_fit
    assert base.cost > 20
    r = fit_elements(base, st, lengths_free=free)
    names = st.element_names
    for k, tol in ((0, 0.002 if free else 0.02), (3, 0.002 if free else 0.02)):  # sigma0, Fs
        total = sum(r.params[n[k]] for n in names) / sum(true[n[k]] for n in names) - 1
        assert abs(total) < tol, (names[0][k], total)
    lengths = [r.params[fs] / r.params[s0] for s0, _, _, fs in names]
    for got, want in zip(lengths, L):
        assert abs(got / want - 1) < (0.005 if free else 0.04)
    shares = [r.params[s0] / true[s0] - 1 for s0, _, _, _ in names]
    assert max(map(abs, shares)) < (0.01 if free else 0.1), shares
    assert r.cost < (0.5 if free else 0.8)  # noise floor 0.5
    assert "ladder start" in r.notes[-1]


def _cli(args, capsys):
    from telemicro_id.cli import main

    rc = main(args)
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.mark.parametrize("args, needle", [
    (["--elements", "0"], "--elements 0: must be 1 ... 8"),
    (["--elements", "x"], "expected auto or an integer"),
    (["--creep", "9"], "--creep 9: must be 0 ... 4"),
    (["--asymmetry", "cubic"], "--asymmetry 'cubic': expected auto or one of"),
    (["--asymmetry", "quadratic", "--starts", "2"], "--starts applies to the paper's slave fit only"),
])
def test_fit_family_options_bad_input_exits_2(args, needle, tmp_path, capsys):
    rc, out, err = _cli(["fit", "data/piezo-dbo/piezo_dbo_model.csv", "--out", str(tmp_path / "P.json"), *args],
                        capsys)
    assert rc == 2 and needle in err, err
    assert not (tmp_path / "P.json").exists()


def test_fit_member_too_large_for_the_record_exits_2(tmp_path, capsys):
    rc, out, err = _cli(["fit", "data/piezo-dbo/piezo_dbo_model.csv", "--segment", "1:1.5", "--creep", "4",
                         "--out", str(tmp_path / "P.json")], capsys)
    assert rc == 2 and "too many for these records" in err, err


@pytest.mark.parametrize("k_quad, chosen", [(-0.02, "N=1 quadratic"), (0.0, "N=1")])
def test_auto_picks_the_true_member(k_quad, chosen):
    """A record of N = 1 + K_quad picks the quadratic member; a record of the paper's slave picks it."""
    from telemicro_id.estimation import fit
    from telemicro_id.family import member_set, select
    from telemicro_id.parameters import load_parameters

    p1 = load_parameters("data/parameters/piezo_dbo_lugre.json")
    st = SlaveStructure(1, "quadratic" if k_quad else "none", 0)
    true = member_set(p1, st, {"K_quad": k_quad * p1["K_prime"]})
    e = _member_record(true, T=6.0, seed=2)
    got, res, rows = select([e], lambda recs: fit(recs, "slave", init=p1, fix={"K2": p1["K2"]}), "auto", 0)
    assert got.label == chosen, rows
    assert [r["member"] for r in rows] == ["N=1", "N=1 quadratic"] and all(r["status"] == "converged" for r in rows)
    held = {r["member"]: r["held_back"] for r in rows}
    if k_quad:
        assert held["N=1 quadratic"] < 0.3 * held["N=1"], held
        assert res.params["K_quad"] == pytest.approx(true["K_quad"], rel=0.02)
    else:
        assert res.params.structure.is_paper
