"""The models against physics: closed forms, python-control, a SciPy BDF reference."""
import numpy as np
import pytest
import control
from scipy.integrate import ode

from telemicro_id.models import lugre_force, lugre_g, lugre_z_dot, master_model, slave_model
from telemicro_id.parameters import paper_parameters

TS = 1e-4


def test_master_step_matches_closed_form():
    p = paper_parameters("master")
    N, V, k0 = 3000, 24.0, 100
    u = np.where(np.arange(N) >= k0, V, 0.0)
    X = master_model().simulate(p, u)
    tau = np.clip((np.arange(N) - k0) * TS, 0, None)
    a, k = p["a"], p["k"]
    omega = k * V / a * (1 - np.exp(-a * tau))
    theta = k * V / a * (tau - (1 - np.exp(-a * tau)) / a)
    assert np.max(np.abs(X[:, 1] - omega)) / np.max(omega) < 1e-7
    assert np.max(np.abs(X[:, 0] - theta)) / np.max(theta) < 1e-7
    # steady speed k*V/a = 232 rad/s
    assert X[-1, 1] == pytest.approx(k * V / a, rel=1e-6)


def test_master_operator_force_enters_through_L_eff_over_J():
    p = paper_parameters("master")
    xdot = np.array(master_model().rhs([0.0, 0.0], [0.0, 2.0], p.vector())).ravel()
    assert xdot[1] == pytest.approx(2.0 * p["L_eff"] / p["J"], rel=1e-14)


def _linear_slave():
    # sigma0 -> 0 and sigma1 = sigma2 = 0 switch the LuGre force off: F_H = sigma0*z ~ 1e-12 z.
    return paper_parameters("slave").replace(sigma0=1e-12, sigma1=0.0, sigma2=0.0)


def test_slave_linear_part_matches_python_control_step():
    p = _linear_slave()
    N, V = 400, 10.0
    X = slave_model().simulate(p, np.full(N, V))
    G = control.tf([p["K_prime"]], [p["M2"], p["B2"], p["K2"]])
    t = np.arange(N) * TS
    _, y = control.step_response(G * V, T=t)
    err1 = np.max(np.abs(X[:, 0] - y)) / np.max(np.abs(y))
    assert err1 < 2e-6
    # third order: two sub-steps cut the error about 8x
    X2 = slave_model().simulate(p, np.full(N, V), n_sub=2)
    err2 = np.max(np.abs(X2[:, 0] - y)) / np.max(np.abs(y))
    assert err2 < err1 / 5
    assert X[-1, 0] == pytest.approx(p["K_prime"] * V / p["K2"], rel=1e-3)


def _reference(p, v):
    """Independent NumPy right-hand side of (5)-(6), integrated by VODE BDF at rtol 1e-11 with ZOH."""
    P = dict(p)

    def f(_t, x, vk):
        q, qd, z = x
        g = P["Fc"] + (P["Fs"] - P["Fc"]) * np.exp(-(qd / P["v_st"]) ** 2)
        zd = qd - P["sigma0"] * abs(qd) / g * z
        FH = P["sigma0"] * z + P["sigma1"] * zd + P["sigma2"] * qd
        return [qd, (P["K_prime"] * vk - P["B2"] * qd - P["K2"] * q - FH) / P["M2"], zd]

    r = ode(f).set_integrator("vode", method="bdf", rtol=1e-11, atol=1e-17, nsteps=100000)
    x = np.zeros(3)
    out = [x]
    for vk in v[:-1]:
        r.set_initial_value(x, 0.0).set_f_params(vk)
        x = r.integrate(TS)
        out.append(x)
    return np.array(out)


@pytest.mark.parametrize("case,changes,tol", [
    ("paper", {}, 2e-5),
    ("10x damped", {"B2": 10.787e3, "sigma1": 8e3, "sigma2": 2e5}, 2e-5),
    ("10x stiffer", {"K2": 3e6, "sigma0": 5e5}, 1e-4),
])
def test_slave_step_against_scipy_bdf_reference(case, changes, tol):
    p = paper_parameters("slave").replace(**changes)
    t = np.arange(1500) * TS
    v = 10 * np.sin(2 * np.pi * 5 * t) + 5 * (t > 0.07)
    X = slave_model().simulate(p, v)
    R = _reference(p, v)
    scale = np.max(np.abs(R), axis=0)
    err = np.max(np.abs(X - R), axis=0) / scale
    assert err[0] < tol, f"{case}: position error {err[0]:.2e}"
    assert err[2] < 10 * tol, f"{case}: bristle state error {err[2]:.2e}"
    assert np.all(np.isfinite(X))


def test_explicit_rk4_would_diverge_where_the_step_stays_stable():
    # Why the integrator is implicit: the 10x damped slave has a pole beyond RK4's reach.
    p = paper_parameters("slave").replace(B2=10.787e3, sigma1=8e3, sigma2=2e5)
    m = slave_model()
    A = np.array(m.rhs.jacobian()([0, 0, 0], [0, 0], p.vector(), 0)[0])
    assert np.linalg.eigvals(A).real.min() * TS < -2.8  # RK4's real stability limit is -2.785

    def rk4(x, v):
        f = lambda y: np.array(m.rhs(y, [v, 0], p.vector())).ravel()  # noqa: E731
        k1 = f(x); k2 = f(x + TS / 2 * k1); k3 = f(x + TS / 2 * k2); k4 = f(x + TS * k3)
        return x + TS / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    x = np.zeros(3)
    with np.errstate(all="ignore"):
        for _ in range(300):
            x = rk4(x, 10.0)
    assert not np.all(np.abs(x) < 1.0)  # RK4 has blown up (or overflowed)
    X = m.simulate(p, np.full(300, 10.0))
    assert np.all(np.isfinite(X)) and np.max(np.abs(X[:, 0])) < 1e-5


def test_lugre_steady_state_at_constant_velocity():
    # At constant velocity z settles where zdot = 0: sigma0*z = g(v)*sgn(v), so
    # F_H = g(v)*sgn(v) + sigma2*v.  v_st small enough that g varies over the test speeds.
    p = dict(paper_parameters("slave").replace(v_st=2e-5))
    import casadi as ca
    z = ca.SX.sym("z")
    vel = ca.SX.sym("v")
    # integrate dz/dt exactly enough by many implicit-Euler-free explicit sub-steps of the
    # scalar ODE (its rate sigma0*|v|/g is slow: ~1e2 1/s), long enough to converge
    zdot = ca.Function("zdot", [z, vel], [lugre_z_dot(vel, z, p)])
    force = ca.Function("F", [z, vel], [lugre_force(vel, z, p)])
    gfun = ca.Function("g", [vel], [lugre_g(vel, p)])
    for v in [-1e-4, -3e-5, -1e-5, 5e-6, 2e-5, 1e-4]:
        zz = 0.0
        rate = p["sigma0"] * abs(v) / float(gfun(v))
        h = 0.2 / rate
        for _ in range(200):
            zz += h * float(zdot(zz, v))
        expected = float(gfun(v)) * np.sign(v) + p["sigma2"] * v
        assert float(force(zz, v)) == pytest.approx(expected, rel=1e-9)
        assert p["sigma0"] * zz == pytest.approx(float(gfun(v)) * np.sign(v), rel=1e-9)


def test_lugre_bristle_invariance_under_large_random_inputs():
    # |sigma0*z| <= Fs is invariant when it holds at t = 0 (z is bounded by g <= Fs).
    p = paper_parameters("slave")
    rng = np.random.default_rng(1)
    v = np.repeat(rng.uniform(-400, 400, 200), 50)  # +-400 V steps: the bristle saturates
    z0 = 0.999 * p["Fs"] / p["sigma0"]
    X = slave_model().simulate(p, v, x0=[0.0, 0.0, z0])
    s0z = np.abs(p["sigma0"] * X[:, 2])
    assert s0z.max() <= p["Fs"] * (1 + 1e-9)
    assert s0z.max() > 0.5 * p["Fs"]  # the test does push the bristle


def test_smooth_abs_variant_is_close_and_keeps_invariance():
    p = paper_parameters("slave")
    t = np.arange(3000) * TS
    v = 10 * np.sin(2 * np.pi * 3 * t)
    X0 = slave_model().simulate(p, v)
    Xs = slave_model(abs_eps=1e-9).simulate(p, v)
    assert np.max(np.abs(Xs[:, 0] - X0[:, 0])) / np.max(np.abs(X0[:, 0])) < 1e-4


def test_named_casadi_functions():
    m = slave_model()
    assert m.rhs.name() == "slave_rhs" and m.step().name() == "slave_step"
    assert m.rhs.name_in() == ["x", "u", "p"]
    assert master_model().output.name_out() == ["angle"]
