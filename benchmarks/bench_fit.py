"""Speed of the slave fit, side by side with a SciPy baseline in one run (issue 16, item 7).

Rigs (synthetic, 10 kHz, 2 nm noise, ``telemicro_id.synth``), the Stribeck effect active:

* ``light``: the hardest known case, a light soft stage (M2 0.3 kg, K2 5e4 N/m, Fc/Fs 0.49,
  v_st 1e-4 m/s inside the 1 Hz loop's velocities, peak |q2dot| ~ 2.6e-4 m/s);
* ``0``, ``1``, ...: truths of ``benchmarks/bench_convergence.py`` (its seed 0 draws).

Per rig and case (``--case loop``: the 1 Hz, 10 V loop of ``--duration`` s; ``loop+step``: and
the 52 V P-loop step), both fitted from the paper's values with only K2 given (the truth's):

* **ours**: ``telemicro_id.estimation.fit(records, "slave", paper, fix={"K2": ...})`` -- run once
  untimed first (kernels compiled or loaded from the cache, as on a user's second run), then
  timed;
* **baseline**: ``scipy.optimize.least_squares`` ('trf', bounds, ``x_scale`` 1) on the log of the
  same free columns as ours may move (M2, B2+sigma2, K', sigma0, sigma1, Fs, Fc/Fs <= 1, v_st;
  K2 held), each residual a ``solve_ivp`` simulation of the same CasADi right-hand side per
  record, divided by the record's noise level.  Tuned: LSODA with the CasADi Jacobian of the
  rhs, rtol 1e-6, atol 1e-12 m (the default atol 1e-6 m is the whole stroke; rtol 1e-8 made one
  simulation 17x slower); the logged voltage interpolated linearly half a sample late (the
  records hold each sample's voltage over the sample: without the shift the truth itself
  misfits by 4x the noise, with it at the noise); its Jacobian by forward differences with a
  fixed log step of 1e-3 (scipy's 2-point rule steps ``diff_step * |x|`` and falls back to
  1.5e-8 at x = 0, the start in these coordinates: there it differenced LSODA's error, went
  uphill and stopped on `xtol` at the start); v_st inside 1e-3 ... 1e4 x the records' peak
  |q2dot| (ours: 1e3; from a start on a bound trf's steps were 1e-10); a failed simulation
  costs more than any real misfit.  Two starts (``--baseline-starts``): ``paper``, the paper's
  values as ours gets them (Fc/Fs 0.7, v_st brought to 1e3 x the peak |q2dot| as ours does),
  and ``ee``, the equation-error estimate ours computes from the data before solving (the
  local solvers compared from one point).  It stops at scipy's own tests or after
  ``--budget`` seconds (its best point kept).

Printed: both wall times and CPU times, the speed-up (baseline / ours), both validation NRMSEs on a 3 Hz
record (open loop from rest) and the noise floor (the truth's own NRMSE there), and like for
like: the baseline's own misfit at our answer and when (wall and CPU seconds) its best point first
came within 1 % of it, if it did.  Then: the warm
fit of 2 s of 10 kHz data (light rig, target <= 2 s); fit time against record length 2, 10,
30 s (light rig loop, target 30 s <= 15x the 2 s time; ``--length-rounds`` rounds of the 2 s and 30 s
fits interleaved (``--short-repeats`` 2 s fits per round, their median), the target decided on the median of
the rounds' CPU ratios, their spread printed); the measured 8 k-sample piezo-dbo fit
by its documented CLI command (target <= 30 s, unseen 20-40 s NRMSE <= 2.04 %); a summary of the
targets.  Every time is printed with the load average, and as a ratio against a machine
reference measured in this run (one baseline simulation of the light rig's 2 s loop), so that
runs on a busy machine can be compared; and the CPU seconds of both (this process's
``time.process_time``: on the shared 2 cores a loaded machine stretches the wall time 2-4x, the CPU
time far less).

    .venv/bin/python benchmarks/bench_fit.py [--rigs light,0,3] [--case loop] [--budget 600]
        [--baseline-starts paper,ee] [--warm-repeats 1] [--length-rounds 3] [--short-repeats 3] [--skip-lengths] [--skip-piezo] [--json OUT.json]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_convergence import records, stribeck_truth, val_nrmse, validation_record  # noqa: E402

from telemicro_id.delay import fit_with_delay  # noqa: E402
from telemicro_id.equation_error import equation_error_start  # noqa: E402
from telemicro_id.estimation import FitError, default_layout, fit  # noqa: E402
from telemicro_id.models import slave_model  # noqa: E402
from telemicro_id.parameters import ParameterSet, paper_parameters  # noqa: E402
from telemicro_id.records import noise_level, velocity  # noqa: E402
from telemicro_id.recipes import validate  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: The light soft stage of tests/test_estimation.py (issue 16's second rig).
LIGHT = ParameterSet("slave", {"M2": 0.3, "B2": 150.0, "K2": 5e4, "K_prime": 0.2194, "sigma0": 2e5,
                               "sigma1": 300.0, "sigma2": 2000.0, "Fc": 0.22, "Fs": 0.45, "v_st": 1e-4})
#: The columns the baseline moves (log scale), as ours may.
BASE_COLUMNS = ("M2", "B2+sigma2", "K_prime", "sigma0", "sigma1", "Fs", "Fc/Fs", "v_st")
#: Forward-difference step of the baseline's Jacobian, in log-factor (0.1 % of a parameter).
FD_STEP = 1e-3
PIEZO = ["data/piezo-dbo/piezo_dbo_model.csv", "--segment", "1:20", "--fix", "K2=3e5", "--accept-poor"]


def load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def rig(name: str, truths: dict) -> ParameterSet:
    return LIGHT if name == "light" else truths[int(name)]


class _Budget(Exception):
    pass


class Baseline:
    """least_squares over solve_ivp on the CasADi rhs (see the module doc)."""

    rtol = 1e-6  #: LSODA's relative tolerance

    def __init__(self, recs, start: ParameterSet, budget: float, tol: dict | None = None):
        """``tol``: least_squares' ``xtol``/``ftol``/``gtol`` (None: scipy's defaults, 1e-8 each)."""
        self.recs, self.start, self.budget, self.tol = recs, start, budget, dict(tol or {})
        m = slave_model()
        x, u, p = ca.SX.sym("x", 3), ca.SX.sym("u", 2), ca.SX.sym("p", len(start.names))
        self.rhs = m.rhs
        self.jac = ca.Function("slave_rhs_jac", [x, u, p], [ca.jacobian(m.rhs(x, u, p), x)])
        self.scale = [noise_level(e.measurement) for e in recs]
        vmax = max(float(np.max(np.abs(velocity(e.measurement, e.sample_time)))) for e in recs)
        # ours bounds v_st to 1e-3 ... 1e3 x the records' peak |q2dot| and starts it there; the baseline's
        # upper bound is 10x higher so that this start is interior (trf's first trust region is scaled by
        # the distance to the bounds: from a start on one, its steps were 1e-10 and it stopped on `xtol`)
        self.v_bounds = (1e-3 * vmax, 1e4 * vmax)
        self.sims = 0
        self.best = (math.inf, None)
        self.ratio0 = min(start["Fc"] / start["Fs"], 1.0)
        self.t0, self.hi, self._last = time.perf_counter(), None, None
        self.c0, self.trace = time.process_time(), []   # (wall s, CPU s, misfit) at each new best point

    def params(self, s) -> ParameterSet:
        """The parameters at log-factors ``s`` from the start (Fc/Fs relative to the start's ratio)."""
        p0 = self.start
        tot = (p0["B2"] + p0["sigma2"]) * math.exp(s[1])
        frac = p0["sigma2"] / (p0["B2"] + p0["sigma2"])
        Fs = p0["Fs"] * math.exp(s[5])
        return p0.replace(M2=p0["M2"] * math.exp(s[0]), B2=tot * (1 - frac), sigma2=tot * frac,
                          K_prime=p0["K_prime"] * math.exp(s[2]), sigma0=p0["sigma0"] * math.exp(s[3]),
                          sigma1=p0["sigma1"] * math.exp(s[4]), Fs=Fs, Fc=Fs * self.ratio0 * math.exp(s[6]),
                          v_st=p0["v_st"] * math.exp(s[7]))

    def simulate(self, p: ParameterSet, e) -> np.ndarray | None:
        """Position of record ``e`` at ``p``: LSODA, the voltage linear between samples, half a sample late."""
        t, v, h, pv = e.time, e.voltage, e.sample_time / 2, p.vector()
        f = lambda tt, x: np.asarray(self.rhs(x, [np.interp(tt - h, t, v), 0.0], pv)).ravel()  # noqa: E731
        jac = lambda tt, x: np.asarray(self.jac(x, [np.interp(tt - h, t, v), 0.0], pv))  # noqa: E731
        self.sims += 1
        sol = solve_ivp(f, (t[0], t[-1]), [0.0, 0.0, 0.0], method="LSODA", t_eval=t, jac=jac, rtol=self.rtol,
                        atol=1e-12)
        return sol.y[0] if sol.success and sol.y.shape[1] == len(t) else None

    def residual(self, s) -> np.ndarray:
        if time.perf_counter() - self.t0 > self.budget:
            raise _Budget
        p = self.params(s)
        out = []
        for e, sc in zip(self.recs, self.scale):
            q = self.simulate(p, e)
            # a failed simulation must cost more than any real misfit: the no-motion residual, 10x
            out.append(10.0 * np.abs(e.measurement) / sc + 1e3 if q is None else (e.measurement - q) / sc)
        r = np.concatenate(out)
        c = float(r @ r)
        if c < self.best[0]:
            self.best = (c, np.array(s, float))
            self.trace.append((time.perf_counter() - self.t0, time.process_time() - self.c0, c))
        self._last = (np.array(s, float), r)
        return r

    def jacobian(self, s) -> np.ndarray:
        """Forward differences with a fixed log step FD_STEP (inward at an upper bound).  scipy's own
        2-point rule steps diff_step * |x|, and at x = 0 (the start, in these coordinates) it falls
        back to 1.5e-8: differences of LSODA's error, not of the model (measured: the first trust
        region step went uphill, 15 rejections, `xtol` at the start)."""
        x0, r0 = self._last if self._last is not None and np.array_equal(self._last[0], s) else (s, self.residual(s))
        J = np.empty((len(r0), len(s)))
        for j in range(len(s)):
            h = FD_STEP if s[j] + FD_STEP <= self.hi[j] else -FD_STEP
            x = np.array(s, float)
            x[j] += h
            J[:, j] = (self.residual(x) - r0) / h
        self._last = (np.array(x0, float), r0)
        return J

    def run(self) -> dict:
        p0 = self.start
        s0 = np.zeros(len(BASE_COLUMNS))
        lo, hi = np.full(len(s0), -math.log(1e4)), np.full(len(s0), math.log(1e4))
        lo[6], hi[6] = math.log(1e-3 / self.ratio0), -math.log(self.ratio0)  # 1e-3 <= Fc/Fs <= 1, eq. (6)
        lo[7], hi[7] = (math.log(b / p0["v_st"]) for b in self.v_bounds)
        hi[6] = max(hi[6], 1e-12)
        self.hi = hi
        self._last = None
        self.t0, c0 = time.perf_counter(), time.process_time()
        self.c0, self.trace, self.best = c0, [], (math.inf, None)
        try:
            r = least_squares(self.residual, s0, jac=self.jacobian, bounds=(lo, hi), method="trf", x_scale=1.0,
                              **self.tol)
            s, status = r.x, f"scipy: {r.message}"
            if self.best[1] is not None and self.best[0] < 2.0 * r.cost:
                s = self.best[1]  # a finite-difference probe fitted better than the last accepted point: kept
        except _Budget:  # best point kept; none when the budget was spent before this leg evaluated one
            s = self.best[1] if self.best[1] is not None else s0
            status = f"budget of {self.budget:g} s reached (best point kept)"
        return {"params": self.params(s), "seconds": time.perf_counter() - self.t0,
                "cpu_s": time.process_time() - c0, "simulations": self.sims, "status": status, "trace": self.trace}

    def misfit(self, p: ParameterSet) -> float:
        """The baseline's own misfit (sum of squared noise-normalised residuals, simulated from rest) at ``p``."""
        out = []
        for e, sc in zip(self.recs, self.scale):
            q = self.simulate(p, e)
            out.append(np.full(len(e.measurement), np.inf) if q is None else (e.measurement - q) / sc)
        r = np.concatenate(out)
        return float(r @ r)


def reached(trace: list, target: float) -> tuple | None:
    """The first (wall s, CPU s) of a baseline trace at a misfit <= ``target`` (None: never)."""
    return next(((w, c) for w, c, m in trace if m <= target), None)


def baseline_start(truth: ParameterSet, recs, which: str = "paper") -> ParameterSet:
    """The baseline's start: ``"paper"``, the paper's values with the truth's K2 and v_st brought
    inside the bounds ours uses (1e-3 ... 1e3 x the records' peak |q2dot|); ``"ee"``, the
    equation-error estimate ours starts from (``telemicro_id.equation_error``, best candidate):
    the local solvers compared from the same data-based point."""
    p = paper_parameters("slave").replace(K2=truth["K2"])
    vmax = max(float(np.max(np.abs(velocity(e.measurement, e.sample_time)))) for e in recs)
    p = p.replace(v_st=float(np.clip(p["v_st"], 1e-3 * vmax, 1e3 * vmax)))
    if which == "ee":
        lay = default_layout("slave", p, recs, fix={"K2": truth["K2"]})
        q = equation_error_start(lay, recs, [False] * len(recs))
        if q is None:
            raise RuntimeError("no equation-error start for the baseline")
        # inside the baseline's bounds: Fc/Fs below 1 (its column's upper bound), v_st within the bounds
        p = q.replace(Fc=min(q["Fc"], 0.999 * q["Fs"]), v_st=float(np.clip(q["v_st"], 1.01e-3 * vmax, 1e3 * vmax)))
    return p


def ours(recs, truth, delay: bool = True) -> tuple:
    """``(result, wall seconds)``; the CPU seconds of this process in ``result.extra["cpu_s"]`` (on a
    shared machine the wall time depends on the others' load, the CPU time much less).  As ``telemicro-id
    fit`` runs it: the delay decided first (``--delay auto``, :func:`telemicro_id.delay.fit_with_delay`), or
    without ``delay`` the fit alone."""
    t0, c0 = time.perf_counter(), time.process_time()
    start, fix = paper_parameters("slave"), {"K2": truth["K2"]}
    try:
        res = (fit_with_delay(lambda r: fit(r, "slave", start, fix=fix), recs, "auto", "slave", start, fix=fix)[0]
               if delay else fit(recs, "slave", start, fix=fix))
    except FitError as err:
        res = err.result
    res.extra["cpu_s"] = time.process_time() - c0
    return res, time.perf_counter() - t0


def compare(name: str, truth: ParameterSet, case: str, duration: float, budget: float, starts: list,
            ref: float) -> dict:
    """Ours (warm) and the baseline from each of ``starts`` on one rig; the numbers of one row."""
    recs = records(truth, case, duration, 0.2, seed=700)
    val = validation_record(truth, seed=700)
    floor = validate(truth, [val])[0]["nrmse"]
    ours(recs, truth)  # warm: kernels compiled / loaded from the cache
    res, t1 = ours(recs, truth)
    n1 = val_nrmse(res.params, val)
    row = {"rig": name, "case": case, "ours_s": t1, "ours_cpu_s": res.extra["cpu_s"], "ours_status": res.status,
           "ours_nrmse": n1, "floor": floor,
           "ours_iterations": res.iterations, "load": os.getloadavg(), "ours_in_ref": t1 / ref, "baselines": {}}
    for which in starts:
        bl = Baseline(recs, baseline_start(truth, recs, which), budget)
        b = bl.run()
        n2 = val_nrmse(b["params"], val)
        # like for like: when (if ever) the baseline's own misfit came within 1 % of its misfit at our answer
        mine = bl.misfit(res.params)
        at = reached(b["trace"], 1.01 * mine)
        row["baselines"][which] = {"seconds": b["seconds"], "cpu_s": b["cpu_s"], "nrmse": n2, "status": b["status"],
                                   "simulations": b["simulations"], "speedup": b["seconds"] / t1,
                                   "params": {n: b["params"][n] for n in b["params"]}, "load": os.getloadavg(),
                                   "misfit": b["trace"][-1][2] if b["trace"] else math.inf, "misfit_at_ours": mine,
                                   "reached_ours_s": None if at is None else at[0],
                                   "reached_ours_cpu_s": None if at is None else at[1]}
    return row


def length_ratio(rounds: list[dict]) -> dict:
    """The 30 s / 2 s ratio of interleaved rounds (each ``{"2": (wall, cpu), "30": (wall, cpu)}``): per round,
    its median and spread (min, max), CPU and wall, and the ratio of the medians.  The target (<= 15x) is
    decided on the median of the rounds' CPU ratios (on the shared machine the wall time follows the
    others' load); the verdict says whether the rounds agree or lie on both sides of it."""
    rep = {}
    for k, i in (("wall", 0), ("cpu", 1)):
        r = [x["30"][i] / x["2"][i] for x in rounds]
        rep[k] = {"ratios": r, "median": float(np.median(r)), "min": min(r), "max": max(r),
                  "median_2s": float(np.median([x["2"][i] for x in rounds])),
                  "median_30s": float(np.median([x["30"][i] for x in rounds]))}
        rep[k]["of_medians"] = rep[k]["median_30s"] / rep[k]["median_2s"]
    c = rep["cpu"]
    met = c["median"] <= 15.0
    agree = ("every round met" if c["max"] <= 15.0 else "no round met" if c["min"] > 15.0 else
             "the rounds lie on both sides of 15x: the median decides")
    rep["met"] = met
    rep["verdict"] = (f"CPU median {c['median']:.2f}x over {len(rounds)} rounds (spread {c['min']:.2f}-{c['max']:.2f}x; "
                      f"ratio of the medians {c['of_medians']:.2f}x), wall median {rep['wall']['median']:.2f}x "
                      f"({rep['wall']['min']:.2f}-{rep['wall']['max']:.2f}x): {'met' if met else 'NOT met'} "
                      f"(target <= 15x; {agree})")
    return rep


def lengths(n_rounds: int, short_repeats: int = 3) -> dict:
    """Fit time against record length (light rig loop, seed 800, warm): one untimed 2 s fit, then
    ``n_rounds`` rounds of ``short_repeats`` 2 s fits and one 30 s fit interleaved (2, 2, 2, 30, 2, 2, 2,
    30, ...; the 10 s fit once, after the first round), so that the load's drift hits both lengths alike
    and one noisy fit cannot decide the target (:func:`length_ratio`).  A round's 2 s time is the median
    of its 2 s fits: at load 6-9 one 2 s fit took 1.6-3.3 s CPU, and that denominator alone moved a
    round's ratio from 12x to 19x.  The fit alone, without the delay decision ``telemicro-id fit`` runs first:
    that decision costs about the same at 2 s and 30 s (its scan is bounded in samples), so it would lower
    the ratio without the fit getting any more linear (measured: 15.2x CPU alone, 12.7x with it)."""
    print(f"\nfit time vs record length (light rig, 1 Hz loop, 10 kHz, warm; {n_rounds} rounds of {short_repeats} "
          "2 s fits (median) and one 30 s fit, interleaved; the 10 s once; the fit alone, no delay decision):")
    recs = {d: records(LIGHT, "loop", d, 0.2, seed=800) for d in (2.0, 10.0, 30.0)}
    ours(recs[2.0], LIGHT, delay=False)
    runs, rounds = [], []
    for k in range(max(n_rounds, 1)):
        rnd = {"2": [], "30": [], "10": []}
        for dur in (2.0,) * max(short_repeats, 1) + (30.0,) + ((10.0,) if k == 0 else ()):
            res, t = ours(recs[dur], LIGHT, delay=False)
            runs.append({"round": k, "duration": dur, "seconds": t, "cpu_s": res.extra["cpu_s"],
                         "iterations": res.iterations, "status": res.status})
            rnd[f"{dur:g}"].append((t, res.extra["cpu_s"]))
            print(f"  round {k + 1}, {dur:4.0f} s: wall {t:7.2f} s, CPU {res.extra['cpu_s']:7.2f} s, "
                  f"{res.iterations} iterations, {res.status}; {load()}", flush=True)
        rnd = {d: tuple(np.median(np.asarray(v), axis=0)) for d, v in rnd.items() if v}
        rounds.append(rnd)
        print(f"  round {k + 1}: 30 s / 2 s (median of its 2 s fits) = {rnd['30'][1] / rnd['2'][1]:.2f}x CPU, "
              f"{rnd['30'][0] / rnd['2'][0]:.2f}x wall")
    rep = length_ratio(rounds)
    rep["runs"] = runs
    print("  " + rep["verdict"])
    return rep


def _children_cpu() -> float:
    """CPU seconds (user + system) of this process's finished child processes."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def piezo() -> dict:
    """The documented piezo-dbo command, timed as a user runs it; then its unseen 20-40 s NRMSE."""
    exe = Path(sys.executable).with_name("telemicro-id")
    cmd = [str(exe), "fit"] if exe.exists() else [sys.executable, "-m", "telemicro_id.cli", "fit"]
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "piezo.json"
        t0, c0 = time.perf_counter(), _children_cpu()
        p = subprocess.run(cmd + PIEZO + ["--out", str(out), "--quiet"], cwd=ROOT, capture_output=True, text=True)
        secs = time.perf_counter() - t0
        row = {"exit": p.returncode, "seconds": secs, "cpu_s": _children_cpu() - c0,
               "stderr_tail": p.stderr.strip().splitlines()[-3:]}
        if out.exists():
            v = subprocess.run(cmd[:-1] + ["validate", str(out), PIEZO[0], "--score", "20:40", "--json"], cwd=ROOT,
                               capture_output=True, text=True)
            try:
                row["unseen_nrmse"] = json.loads(v.stdout)[0]["nrmse"]
            except (ValueError, KeyError, IndexError, TypeError):
                row["validate_output"] = (v.stdout + v.stderr)[-400:]
            rep = json.loads(out.read_text())
            row["solver"] = {k: rep.get("solver", {}).get(k) for k in ("status", "iterations", "seconds")}
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rigs", default="light,0,3", help="comma-separated: light and/or bench_convergence truth indices")
    ap.add_argument("--case", default="loop", choices=["loop", "loop+step"])
    ap.add_argument("--duration", type=float, default=2.0, help="length of the 1 Hz loop of the comparison [s]")
    ap.add_argument("--budget", type=float, default=600.0, help="wall-time budget of one baseline fit [s]")
    ap.add_argument("--baseline-starts", default="paper,ee",
                    help="comma-separated starts of the baseline: paper (the paper's values), ee (our equation-error "
                         "start); empty: no baseline")
    ap.add_argument("--warm-repeats", type=int, default=1,
                    help="time the warm 2 s fit this many times (median reported: on a shared machine one run is noisy)")
    ap.add_argument("--length-rounds", type=int, default=3,
                    help="rounds of the 2 s and 30 s fits, interleaved (2, 30, 2, 30, ...): the target is decided on "
                         "the median of the rounds' ratios")
    ap.add_argument("--short-repeats", type=int, default=3,
                    help="2 s fits per round of --length-rounds (the round's 2 s time is their median)")
    ap.add_argument("--skip-lengths", action="store_true")
    ap.add_argument("--skip-piezo", action="store_true")
    ap.add_argument("--json", help="write the numbers to this file")
    ns = ap.parse_args(argv)
    names = [r.strip() for r in ns.rigs.split(",") if r.strip()]
    starts = [s.strip() for s in ns.baseline_starts.split(",") if s.strip()]
    idx = [int(n) for n in names if n != "light"]
    rng = np.random.default_rng(0)
    truths = {i: stribeck_truth(rng)[0] for i in range(max(idx, default=-1) + 1)}
    out: dict = {"load_start": os.getloadavg()}
    print(f"start: {load()}")
    # machine reference: one baseline simulation of the light rig's 2 s loop
    e = records(LIGHT, "loop", 2.0, 0.2, seed=700)
    b = Baseline(e, LIGHT, 1e9)
    t0 = time.perf_counter()
    b.simulate(LIGHT, e[0])
    ref = time.perf_counter() - t0
    out["reference_s"] = ref
    print(f"machine reference (one LSODA simulation of the light rig's 2 s, 10 kHz loop): {ref:.2f} s\n")

    print(f"{'rig':>5} {'case':>9} {'start':>6} {'ours [s]':>9} {'baseline [s]':>13} {'speed-up':>9} "
          f"{'NRMSE ours':>11} {'baseline':>9} {'floor':>8}  statuses")
    rows = []
    for n in names:
        r = compare(n, rig(n, truths), ns.case, ns.duration, ns.budget, starts, ref)
        rows.append(r)
        if not r["baselines"]:
            print(f"{n:>5} {ns.case:>9} {'-':>6} {r['ours_s']:9.2f} {'(skipped)':>13} {'':>9} "
                  f"{100 * r['ours_nrmse']:10.4f}% {'':>9} {100 * r['floor']:7.4f}%  ours {r['ours_status']}; {load()}")
        for which, bl in r["baselines"].items():
            print(f"{n:>5} {ns.case:>9} {which:>6} {r['ours_s']:9.2f} {bl['seconds']:13.1f} {bl['speedup']:8.1f}x "
                  f"{100 * r['ours_nrmse']:10.4f}% {100 * bl['nrmse']:8.4f}% {100 * r['floor']:7.4f}%  "
                  f"ours {r['ours_status']} ({r['ours_iterations']} it.); baseline {bl['status']} "
                  f"({bl['simulations']} simulations); CPU ours {r['ours_cpu_s']:.2f} s, baseline {bl['cpu_s']:.1f} s "
                  f"({bl['cpu_s'] / r['ours_cpu_s']:.1f}x); its misfit {bl['misfit']:.6g} against "
                  f"{bl['misfit_at_ours']:.6g} at our answer, " + ("never within 1 % of it" if bl["reached_ours_s"] is None else
                  f"within 1 % of it after {bl['reached_ours_s']:.1f} s ({bl['reached_ours_cpu_s']:.1f} s CPU, "
                  f"{bl['reached_ours_cpu_s'] / r['ours_cpu_s']:.1f}x ours)") + f"; {load()}", flush=True)
    out["comparison"] = rows
    light = next((r for r in rows if r["rig"] == "light"), None)
    if light is None:
        light = compare("light", LIGHT, "loop", 2.0, ns.budget, [], ref)
    if not (ns.duration == 2.0 and ns.case == "loop"):
        light = compare("light", LIGHT, "loop", 2.0, ns.budget, [], ref)
    walls, cpus = [light["ours_s"]], [light["ours_cpu_s"]]
    if ns.warm_repeats > 1:
        recs = records(LIGHT, "loop", 2.0, 0.2, seed=700)
        for _ in range(ns.warm_repeats - 1):
            res, t = ours(recs, LIGHT)
            walls.append(t)
            cpus.append(res.extra["cpu_s"])
        print(f"\nwarm 2 s fit, {len(walls)} runs: wall " + ", ".join(f"{w:.2f}" for w in walls) + " s; CPU "
              + ", ".join(f"{c:.2f}" for c in cpus) + f" s; {load()}")
    warm, warm_cpu = float(np.median(walls)), float(np.median(cpus))
    out["warm_2s"], out["warm_2s_cpu"], out["warm_2s_runs"] = warm, warm_cpu, {"wall": walls, "cpu": cpus}
    print(f"\nwarm fit of 2 s of 10 kHz data (light rig loop): {warm:.2f} s (target <= 2 s; "
          f"{warm / ref:.2f}x the machine reference; CPU {warm_cpu:.2f} s, "
          f"{light['ours_iterations']} IPOPT iterations{'; medians' if len(walls) > 1 else ''}); {load()}")

    if not ns.skip_lengths:
        out["lengths"] = lengths(ns.length_rounds, ns.short_repeats)

    if not ns.skip_piezo:
        print("\nmeasured piezo-dbo: telemicro-id fit " + " ".join(PIEZO))
        pz = piezo()
        out["piezo"] = pz
        print(f"  exit {pz['exit']}, {pz['seconds']:.1f} s wall, CPU {pz['cpu_s']:.1f} s (target <= 30 s; "
              f"{pz['seconds'] / ref:.1f}x the "
              f"machine reference), solver {pz.get('solver')}, unseen 20-40 s NRMSE "
              f"{100 * pz['unseen_nrmse']:.3f} % (target <= 2.04 %)" if "unseen_nrmse" in pz else
              f"  exit {pz['exit']}, {pz['seconds']:.1f} s: {pz}")
    print("\ntargets (issue 16, item 7):")
    for r in rows:
        for which, bl in r["baselines"].items():
            better = r["ours_nrmse"] <= bl["nrmse"]
            print(f"  {r['rig']:>5} vs baseline from {which:>5}: {bl['speedup']:.1f}x faster, NRMSE "
                  f"{'equal or better' if better else 'WORSE'} ({100 * r['ours_nrmse']:.4f} % vs "
                  f"{100 * bl['nrmse']:.4f} %; CPU {bl['cpu_s'] / r['ours_cpu_s']:.1f}x)"
                  f"{'' if bl['speedup'] >= 10 and better else '  -- target >= 10x NOT met'}"
                  + ("" if bl["status"].startswith("scipy") else " (baseline stopped by the budget: the speed-up is a "
                     "lower bound)"))
    print(f"  warm 2 s fit: {warm:.2f} s ({'met' if warm <= 2.0 else 'NOT met'}, target <= 2 s; CPU {warm_cpu:.2f} s; "
          f"{load()})")
    if "lengths" in out:
        print("  30 s / 2 s fit time: " + out["lengths"]["verdict"])
    if "piezo" in out and "unseen_nrmse" in out["piezo"]:
        pz = out["piezo"]
        print(f"  piezo-dbo: {pz['seconds']:.1f} s ({'met' if pz['seconds'] <= 30 else 'NOT met'}, target <= 30 s; "
              f"CPU {pz['cpu_s']:.1f} s), "
              f"unseen {100 * pz['unseen_nrmse']:.3f} % ({'met' if pz['unseen_nrmse'] <= 0.0204 else 'NOT met'}, "
              "target <= 2.04 %)")
    out["load_end"] = os.getloadavg()
    print(f"\nend: {load()}")
    if ns.json:
        with open(ns.json, "w") as fh:
            json.dump(out, fh, indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
