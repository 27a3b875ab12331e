"""The full-rate NLP's build (branch long30): the step kernel's parameter block comes transposed, so the
defects' parameter Jacobian is one product and one transpose of its map, and the Jacobian stays exact."""
import casadi as ca
import numpy as np
import pytest

from telemicro_id import shooting
from telemicro_id.kernels import step_kernels
from telemicro_id.layout import make_layout
from telemicro_id.parameters import paper_parameters
from telemicro_id.records import make_record
from telemicro_id.synth import synth_master_step


def test_step_kernel_gives_the_parameter_block_transposed():
    """J's third output is (dG/dtheta)' (n_theta x nx), CasADi's own Jacobian of the step G transposed, at a
    random point: mapped over the samples it is the defects' parameter Jacobian transposed
    (``shooting._parameter_jacobian``)."""
    k = step_kernels("master", 1e-4, compile=False)
    rng = np.random.default_rng(4)
    xs, u = rng.normal(size=k.nx), rng.normal(size=1)
    th, d = np.log(np.abs(np.asarray(paper_parameters("master").vector()))), np.full(k.nx, 2.0)
    X, TH = ca.SX.sym("x", k.nx), ca.SX.sym("t", k.ntheta)
    ref = ca.Function("r", [X, TH], [ca.jacobian(k.G(X, u, TH, d), TH)])(xs, th).full()
    got = k.J(xs, u, th, d)[2]
    assert got.shape == (k.ntheta, k.nx)
    assert np.abs(got.full() - ref.T).max() <= 1e-12 * np.abs(ref).max()


@pytest.mark.parametrize("offset", [False, True])
def test_biased_master_nlp_jacobian_with_structural_zeros_is_exact(monkeypatch, offset):
    """The master's dG/dtheta with an actuator bias state has structural zeros (8 of 12): the product T' (dG/dtheta)' is then
    sparse before its transpose, and the assembled constraint Jacobian still equals CasADi's AD of the
    constraints, with and without an output offset's column."""
    p = paper_parameters("master")
    monkeypatch.setattr("telemicro_id.records.step_kernels", lambda *a, **kw: step_kernels(*a, **{**kw, "compile": False}))
    e = synth_master_step(p, voltage=2.0, duration=0.004, t_step=0.001)
    lay = make_layout(p, fix={"J": p["J"]})
    r = make_record("master", e, p, offset, 0.0, bias=True)
    assert r.kernels.J.sparsity_out(2).nnz() < r.kernels.nx * r.kernels.ntheta
    nlp = shooting._OutputErrorNLP([r], lay)
    w, g = nlp.nlp["x"], nlp.nlp["g"]
    rng = np.random.default_rng(1)
    w0 = nlp.initial(rng.normal(size=lay.nf) * 0.1) + rng.normal(size=nlp.nw) * 0.01
    J_ref = ca.Function("J", [w], [ca.jacobian(g, w)])(w0).full()
    J = ca.DM(nlp.jac_g(w0, [])[1]).full()
    assert np.abs(J - J_ref).max() <= 1e-12 * np.abs(J_ref).max()


def test_warm_gauss_newton_stage_skips_the_least_squares_multipliers(monkeypatch):
    """A warm stage with the Gauss-Newton Hessian starts its multipliers at zero (``constr_mult_init_max`` 0,
    the comment after ``shooting.WARM_MU_INIT``): its primal steps do not depend on them, so it reaches the
    answer of the same stage with IPOPT's least-squares estimate, in as many iterations; an exact-Hessian stage
    keeps the estimate (its Hessian depends on the multipliers)."""
    from telemicro_id.layout import make_layout
    from telemicro_id.synth import synth_slave_sine

    truth = paper_parameters("slave")
    e = synth_slave_sine(truth, frequency=20.0, duration=0.05, seed=3)
    lay = make_layout(truth.replace(M2=truth["M2"] * 1.05, sigma1=truth["sigma1"] * 0.9), free=["M2", "sigma1", "Fs"])
    seen, real = [], ca.nlpsol

    def nlpsol(name, plugin, nlp, opts, drop=False):
        seen.append(dict(opts["ipopt"]))
        if drop:
            opts = {**opts, "ipopt": {k: v for k, v in opts["ipopt"].items() if k != "constr_mult_init_max"}}
        return real(name, plugin, nlp, opts)

    runs = {}
    for drop in (False, True):
        monkeypatch.setattr(shooting.ca, "nlpsol", lambda *a, drop=drop: nlpsol(*a, drop=drop))
        runs[drop] = shooting.output_error_fit([e], lay, abs_eps=1e-7, hessian="gauss-newton", warm=True)
    assert seen[0]["constr_mult_init_max"] == 0.0
    assert runs[False].success and runs[True].success
    assert runs[False].iterations == runs[True].iterations
    assert np.abs(runs[False].s - runs[True].s).max() < 1e-9
    shooting.output_error_fit([e], lay, abs_eps=1e-7, hessian="exact", warm=True, max_iter=1)
    assert "constr_mult_init_max" not in seen[-1]
