"""Speed and accuracy of the slave fit against the SciPy baseline (issue 3, item 9).

Baseline (the best options we know for it): ``scipy.optimize.least_squares`` method 'trf',
finite differences with ``diff_step=1e-3``, ``x_scale=1``, on log-parameters, each residual a
``solve_ivp`` LSODA simulation of the same CasADi right-hand side (voltage interpolated
linearly between samples; rtol 1e-6, atol 1e-12 m -- the defaults' atol 1e-6 m is larger than
the whole stroke, and rtol 1e-8 made one simulation take 22 s).  Ours: ``telemicro_id.estimation.fit`` (IPOPT, multiple shooting).
Same data (a 1 Hz, 10 V loop of 2 s at 10 kHz, 2 nm noise, truth far from Tables II-III),
same start (the paper's values), K2 fixed, Fc and v_st held (invisible at v_st = 45 m/s),
B2 + sigma2 as one parameter, M2 held at the truth (a 1 Hz loop does not show it).  Validation:
open-loop NRMSE on a 3 Hz record.  Printed: wall times, their ratio, both NRMSEs, at 10 kHz
and decimated to 1 kHz; the baseline once more at 10 kHz from our fit's own start (its
equation-error estimate), to show both reach the same optimum; then our fit time for 2, 10
and 30 s records.

    .venv/bin/python benchmarks/bench_fit.py [--quick]

``--quick`` skips the baseline at 10 kHz (minutes) and the 30 s record.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares

from telemicro_id.estimation import decimate, default_layout, equation_error_start, fit
from telemicro_id.models import slave_model
from telemicro_id.parameters import paper_parameters
from telemicro_id.recipes import validate
from telemicro_id.synth import synth_slave_sine

TRUTH = paper_parameters("slave").replace(M2=0.6, B2=400.0, K_prime=0.75, sigma0=1.5e5, sigma1=3e3,
                                          sigma2=5e3, Fc=2.0, Fs=3.5, v_st=2.0)
FREE = ["B2+sigma2", "K_prime", "sigma0", "sigma1", "Fs"]


def start():
    return paper_parameters("slave").replace(M2=TRUTH["M2"])


def ours(exp):
    t0 = time.perf_counter()
    res = fit([exp], "slave", start(), fix={"K2": 3e5, "M2": TRUTH["M2"]})
    return res.params, time.perf_counter() - t0, res.iterations


def baseline(exp, p0=None):
    """least_squares (trf, FD diff_step 1e-3, x_scale 1, log-parameters) over solve_ivp LSODA."""
    p0 = p0 or start()
    rhs = slave_model().rhs
    t, v, y = exp.time, exp.voltage, exp.measurement

    def params_of(s):
        d = dict(p0)
        total = (p0["B2"] + p0["sigma2"]) * np.exp(s[0])
        frac = p0["sigma2"] / (p0["B2"] + p0["sigma2"])
        d.update(B2=total * (1 - frac), sigma2=total * frac, K_prime=p0["K_prime"] * np.exp(s[1]),
                 sigma0=p0["sigma0"] * np.exp(s[2]), sigma1=p0["sigma1"] * np.exp(s[3]),
                 Fs=p0["Fs"] * np.exp(s[4]))
        return [d[n] for n in p0.names]

    def residual(s):
        p = params_of(s)
        f = lambda tt, x: np.asarray(rhs(x, [np.interp(tt, t, v), 0.0], p)).ravel()  # noqa: E731
        sol = solve_ivp(f, (t[0], t[-1]), [0.0, 0.0, 0.0], method="LSODA", t_eval=t, rtol=1e-6, atol=1e-12)
        if not sol.success or sol.y.shape[1] != len(t):
            return np.full(len(t), 1e3)
        return (sol.y[0] - y) / np.std(y)

    t0 = time.perf_counter()
    r = least_squares(residual, np.zeros(len(FREE)), method="trf", diff_step=1e-3, x_scale=1.0)
    p = paper_parameters("slave").replace(**dict(zip(p0.names, params_of(r.x))))
    return p, time.perf_counter() - t0, r.nfev


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ns = ap.parse_args(argv)
    fit_exp = synth_slave_sine(TRUTH, frequency=1.0, duration=2.0, seed=11)
    val = synth_slave_sine(TRUTH, frequency=3.0, duration=1.0, seed=12)
    ours(decimate(fit_exp, 10))  # compile (or load from the cache) the kernels once, as a user's second run
    print(f"{'rate':>7} {'ours [s]':>9} {'baseline [s]':>13} {'speed-up':>9} {'NRMSE ours':>11} {'NRMSE baseline':>15}")
    for label, factor in (("10 kHz", 1), ("1 kHz", 10)):
        e = decimate(fit_exp, factor)
        p1, t1, it = ours(e)
        n1 = validate(p1, [val])[0]["nrmse"]
        if ns.quick and factor == 1:
            print(f"{label:>7} {t1:9.2f} {'(skipped)':>13} {'':>9} {100 * n1:10.3f}%")
            continue
        p2, t2, nfev = baseline(e)
        n2 = validate(p2, [val])[0]["nrmse"]
        print(f"{label:>7} {t1:9.2f} {t2:13.2f} {t2 / t1:8.1f}x {100 * n1:10.3f}% {100 * n2:14.3f}%", flush=True)
    if not ns.quick:
        # the same optimum: the baseline started where our fit starts (its equation-error estimate)
        lay = default_layout("slave", start(), [fit_exp], fix={"K2": 3e5, "M2": TRUTH["M2"]})
        p0 = equation_error_start(lay, [decimate(fit_exp, 10)], [False])
        p2, t2, nfev = baseline(fit_exp, p0)
        n2 = validate(p2, [val])[0]["nrmse"]
        print(f"baseline at 10 kHz started from our equation-error estimate: {t2:.2f} s ({nfev} simulations), "
              f"NRMSE {100 * n2:.3f}%")
    print("\nour fit time vs record length (10 kHz, 1 Hz loop):")
    base = None
    for dur in (2.0, 10.0) if ns.quick else (2.0, 10.0, 30.0):
        e = synth_slave_sine(TRUTH, frequency=1.0, duration=dur, seed=13)
        _, t1, it = ours(e)
        base = base or t1 / dur
        print(f"  {dur:5.0f} s: {t1:6.2f} s ({it} iterations), {t1 / dur / base:.2f}x the 2 s time per second of data",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
