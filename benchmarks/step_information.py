"""What a 0.2 s step alone can carry: a counterexample per truth (issue 16, item 6; "A step alone").

The convergence study's step-alone target (validation NRMSE on the 3 Hz record <= 1.2x the
floor) is met by none of its 12 truths.  This script constructs, per truth, a second parameter
set that the step record cannot tell from the truth, yet whose 3 Hz validation NRMSE is more
than 1.2x the floor; and the ratio that no estimator can beat in both worlds
(:func:`any_estimator`: when it is above 1.2 -- the set's own ratio above ~1.66 -- no estimator
can meet the target from that step).

The record and the criterion.  The study's step (``bench_convergence.records``, 0.2 s of the
52 V step inside the P loop, 10 kHz, noise sigma = 2 nm, its seed ``100 + 10*i + 1``).  Its
logged voltage is a function of the past measurements, so the likelihood of the record is that
of the output error with that voltage replayed: the log-likelihood ratio of two parameter sets
is half the difference of their noise-normalised sums of squares on the replay.  An alternative
``p`` is **indistinguishable** when

* ``D(p) = sum(((y(p) - y(truth)) / sigma)^2) <= 4``: the expected cost increase over the
  truth's on any noise draw of this input (the noiseless discrepancy; a likelihood-ratio test
  between the two sets has the statistic ~ D), and
* ``cost(p) - cost(truth) <= 4`` on this very record (its own noise draw);

``y`` is ``telemicro_id.simulate.simulate_experiment`` from rest (what ``validate`` and the
fits' scoring use).  The 3 Hz ratio is the study's: ``validate(p, [val]) / validate(truth, [val])``
on its 3 Hz, 1 s record.

The construction (the LuGre slave of eqs. (5)-(6), in the baseline's log-factor columns of
``bench_fit``: M2, B2+sigma2, K', sigma0, sigma1, Fs, Fc/Fs <= 1, v_st; K2 held as in the study):

1. the Gauss-Newton information of both records at the truth, ``A = Jv'Jv`` (3 Hz) and
   ``B = Js'Js`` (step), ``J`` the noise-normalised output sensitivities (forward differences of
   the simulation, log step 1e-5);
2. the generalised eigenvectors of ``(A, B)``: directions in which the step sees least and the
   3 Hz response changes most (the eigenvalue is the linear ratio of their discrepancies);
3. a line search along each of the leading ones (both signs) with the full nonlinear simulation:
   the farthest point with both step criteria met, inside the bounds (each column within a factor
   ``--factor`` of the truth, Fc <= Fs);
4. the same line search along ``--random`` seeded random combinations of all the directions (each
   weighted by the square root of its eigenvalue), the farthest 3 Hz discrepancy kept.  (A local
   constrained optimiser from the best line point was tried and dropped: SciPy's SLSQP stopped on
   "Singular matrix E in LSQ subproblem" or left the step bound, COBYLA ended where it started,
   on truth 5; the step's misfit grows far faster than its Gauss-Newton model off the truth, and
   the random lines found more: truth 9 2.98x against 1.49x, truth 5 1.62x against 1.43x);
5. the answer re-simulated: the step criteria again with 4 integrator sub-steps per sample (not an
   artefact of the integrator), and the 3 Hz ratio by ``validate``.

**The converse** (``--record loop``): the same construction on the study's 2 s, 1 Hz loop in place
of the step.  Where it finds no set beyond 1.2x, the loop pins the 3 Hz response near the truth
(within this local search: steps 1-4 explore the neighbourhood the information describes, not
the whole parameter space).

    .venv/bin/python benchmarks/step_information.py [--truths 0-11] [--record step|loop] [--random 64]
        [--factor 100] [--json OUT.json]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy.linalg import eigh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_convergence import NRMSE_RATIO_TARGET, records, stribeck_truth, val_nrmse, validation_record  # noqa: E402
from bench_fit import BASE_COLUMNS, Baseline  # noqa: E402
from bench_scipy_study import parse_truths  # noqa: E402

from telemicro_id.simulate import simulate_experiment  # noqa: E402

#: Both step criteria: noise-normalised sum of squares (a chi-square increase for a few dof).
BOUND = 4.0
#: Log step of the forward-difference sensitivities.
FD = 1e-5


class Discrepancy:
    """Noise-normalised outputs of one record, and its criteria, against the truth."""

    def __init__(self, truth, exp, n_sub: int = 1):
        self.truth, self.exp, self.n_sub = truth, exp, n_sub
        self.sigma = float(exp.metadata.get("noise_m_rms", 2e-9))  # the synthesiser's noise (the estimator of
        # telemicro_id.records.noise_level reads 4 nm on the 0.2 s step: its dynamics leak into the estimate)
        self.y_true = self.output(truth)
        r = (exp.measurement - self.y_true) / self.sigma
        self.cost_truth = float(r @ r)

    def output(self, p) -> np.ndarray:
        return simulate_experiment(p, self.exp, n_sub=self.n_sub)

    def of(self, p) -> tuple[float, float]:
        """``(D, cost increase)`` of ``p``: the noiseless discrepancy and the misfit on the record over the truth's."""
        y = self.output(p)
        if not np.all(np.isfinite(y)):
            return math.inf, math.inf
        d = (y - self.y_true) / self.sigma
        r = (self.exp.measurement - y) / self.sigma
        return float(d @ d), float(r @ r) - self.cost_truth


class Search:
    """The construction of the module doc for one truth: the record that must not tell (``seen``) and the
    3 Hz record that should."""

    def __init__(self, truth, seen, val, factor: float = 100.0):
        self.truth, self.val = truth, val
        self.coords = Baseline([seen], truth, math.inf)  # the log-factor columns, from the truth
        self.seen, self.shown = Discrepancy(truth, seen), Discrepancy(truth, val)
        self.floor = val_nrmse(truth, val)
        n = len(BASE_COLUMNS)
        self.lo, self.hi = np.full(n, -math.log(factor)), np.full(n, math.log(factor))
        self.hi[6] = -math.log(self.coords.ratio0)  # Fc <= Fs
        self.sims = 0

    def params(self, s):
        return self.coords.params(s)

    def jacobian(self, d: Discrepancy) -> np.ndarray:
        """Noise-normalised d y / d s at the truth (forward differences)."""
        cols = []
        for j in range(len(BASE_COLUMNS)):
            s = np.zeros(len(BASE_COLUMNS))
            s[j] = FD if FD <= self.hi[j] else -FD
            cols.append((d.output(self.params(s)) - d.y_true) / d.sigma / s[j])
            self.sims += 1
        return np.column_stack(cols)

    def directions(self, k: int = 4) -> list[tuple[float, np.ndarray]]:
        """The ``k`` leading generalised eigenvectors of (3 Hz information, step information), scaled to a linear
        step discrepancy of 1; with their eigenvalue (3 Hz discrepancy per unit of step discrepancy)."""
        Js, Jv = self.jacobian(self.seen), self.jacobian(self.shown)
        A, B = Jv.T @ Jv, Js.T @ Js
        B = B + 1e-12 * np.trace(B) * np.eye(len(B))  # a column the step does not see at all stays finite
        lam, V = eigh(A, B)
        return [(float(lam[j]), V[:, j] / math.sqrt(V[:, j] @ B @ V[:, j])) for j in np.argsort(lam)[::-1][:k]]

    def feasible(self, s) -> tuple[bool, float, float]:
        self.sims += 1
        D, dc = self.seen.of(self.params(s))
        return bool(D <= BOUND and dc <= BOUND), D, dc

    def shown_D(self, s) -> float:
        self.sims += 1
        return self.shown.of(self.params(s))[0]

    def line(self, v: np.ndarray) -> np.ndarray:
        """The farthest feasible point along ``v`` from the truth (doubling, then bisection), within the bounds."""
        tmax = min((b / x for x, b in ((x, self.hi[j] if x > 0 else self.lo[j]) for j, x in enumerate(v)) if x != 0),
                   default=math.inf)
        t_ok, t = 0.0, min(1.0, tmax)
        while self.feasible(t * v)[0]:
            t_ok = t
            if t >= tmax:
                return t * v
            t = min(2.0 * t, tmax)
        hi = t
        for _ in range(20):
            if hi - t_ok < 1e-3 * max(t_ok, 1e-6):
                break
            mid = 0.5 * (t_ok + hi)
            if self.feasible(mid * v)[0]:
                t_ok = mid
            else:
                hi = mid
        return t_ok * v

    def run(self, k: int = 4, random: int = 64) -> dict:
        """Steps 1-4 of the module doc: the line search along the ``k`` leading directions (both signs), then
        along ``random`` seeded combinations of all of them (weighted by the square root of their eigenvalue)."""
        t0, c0 = time.perf_counter(), time.process_time()
        dirs = self.directions(len(BASE_COLUMNS))
        best = max(((self.shown_D(s), s) for s in (self.line(sign * v) for _, v in dirs[:k] for sign in (1.0, -1.0))),
                   key=lambda c: c[0])
        line_ratio = self.ratio(best[1])
        V, lam = np.column_stack([v for _, v in dirs]), np.array([max(lam, 0.0) for lam, _ in dirs])
        rng = np.random.default_rng(0)
        for _ in range(random):
            w = rng.standard_normal(len(lam)) * np.sqrt(lam)
            s = self.line(V @ (w / np.linalg.norm(w)))
            d = self.shown_D(s)
            if d > best[0]:
                best = (d, s)
        return self.report(best[1], dirs[:k], line_ratio, time.perf_counter() - t0, time.process_time() - c0)

    def ratio(self, s) -> float:
        return val_nrmse(self.params(s), self.val) / self.floor

    def report(self, s, dirs, line_ratio: float, wall: float, cpu: float) -> dict:
        p = self.params(s)
        D, dc = self.seen.of(p)
        fine = Discrepancy(self.truth, self.seen.exp, n_sub=4)
        Df, dcf = fine.of(p)
        moved = {n: float(p[n] / self.truth[n]) for n in p if not math.isclose(p[n], self.truth[n], rel_tol=1e-3)}
        val_D, n_val = self.shown.of(p)[0], len(self.val)
        return {"seen_cost_truth": self.seen.cost_truth, "seen_cost_truth_fine": fine.cost_truth, "val_samples": n_val,
                "any_estimator": any_estimator(val_D, n_val), "seen_samples": len(self.seen.exp), "D": D, "cost_increase": dc,
                "D_fine": Df, "cost_increase_fine": dcf, "val_D": val_D, "ratio": self.ratio(s),
                "line_ratio": line_ratio, "eigenvalues": [lam for lam, _ in dirs], "moved": moved,
                "params": {n: p[n] for n in p}, "floor": self.floor, "simulations": self.sims, "seconds": wall,
                "cpu_s": cpu}


def any_estimator(val_D: float, n_val: int) -> float:
    """The 3 Hz ratio that no estimator can beat in both worlds (the truth's and the alternative's) when the step
    cannot tell them apart: the answer's 3 Hz output is at least half their distance from one of the two, so
    one world sees ratio^2 >= 1 + (val_D / 4) / n_val (ratio^2 = |e + d|^2 / |e|^2 ~ 1 + |d|^2 / (n sigma^2), the
    noise's cross term dropped: its std is 2 |d| / (n sigma), below 1 %)."""
    return math.sqrt(1.0 + val_D / 4.0 / n_val)


def counterexample(truth, i: int, record: str = "step", step: float = 0.2, duration: float = 2.0,
                   validation: float = 1.0, factor: float = 100.0, random: int = 64) -> dict:
    """The construction on truth ``i`` of the study (its record seeds), ``record`` the one that must not tell."""
    seed = 100 + 10 * i
    seen = records(truth, record, duration, step, seed)[0]
    val = validation_record(truth, seed, validation)
    return Search(truth, seen, val, factor).run(random=random)


def found(r: dict) -> bool:
    """A counterexample: both step criteria met and the 3 Hz ratio above the target."""
    return r["ratio"] > NRMSE_RATIO_TARGET and r["D"] <= BOUND and r["cost_increase"] <= BOUND


def print_row(i: int, r: dict) -> None:
    moved = ", ".join(f"{n} x{f:.4g}" for n, f in sorted(r["moved"].items(), key=lambda kv: -abs(math.log(kv[1]))))
    print(f"{i:>2} {r['seen_cost_truth']:10.1f} ({r['seen_samples']}) {r['D']:6.2f} {r['cost_increase']:7.2f} "
          f"{r['seen_cost_truth_fine']:10.1f} {r['D_fine']:6.2f} {r['cost_increase_fine']:7.2f} {r['line_ratio']:9.3g} {r['ratio']:9.3g} "
          f"{'yes' if found(r) else 'no':>5} {r['any_estimator']:8.3g} "
          f"{r['cpu_s']:6.1f}  {moved}", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--truths", default="0-11", help="truth indices of bench_convergence: 0-11 or 0,3,4")
    ap.add_argument("--record", default="step", choices=["step", "loop"], help="the record that must not tell")
    ap.add_argument("--factor", type=float, default=100.0, help="each column within this factor of the truth")
    ap.add_argument("--random", type=int, default=64, help="line searches along random combinations of the directions")
    ap.add_argument("--json", help="write the rows to this file")
    ns = ap.parse_args(argv)
    try:
        idx = parse_truths(ns.truths)
    except ValueError:
        print(f"step_information: --truths {ns.truths!r}: expected indices like 0-11 or 0,3,4", file=sys.stderr)
        return 2
    if not idx or min(idx) < 0 or ns.factor <= 1 or ns.random < 0:
        print(f"step_information: expected truth indices >= 0 (got {ns.truths!r}), --factor > 1 and --random >= 0",
              file=sys.stderr)
        return 2
    rng = np.random.default_rng(0)
    truths = [stribeck_truth(rng)[0] for _ in range(max(idx) + 1)]
    print(f"start {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}; record that must not tell: {ns.record}; "
          f"bound {BOUND:g} on D and on the cost increase")
    print(f"{'#':>2} {'cost truth (N)':>17} {'D':>6} {'dcost':>7} {'truth n4':>10} {'D n4':>6} {'dc n4':>7} {'3Hz line':>9} "
          f"{'3Hz ratio':>9} {'>1.2':>5} {'any est.':>8} {'CPU s':>6}  moved (factor of the truth)")
    rows = []
    for i in idx:
        r = counterexample(truths[i], i, ns.record, factor=ns.factor, random=ns.random)
        r["truth_index"] = i
        rows.append(r)
        print_row(i, r)
    n = sum(found(r) for r in rows)
    m = sum(found(r) and r["any_estimator"] > NRMSE_RATIO_TARGET for r in rows)
    print(f"\n{n} of {len(rows)} truths: a set the {ns.record} record cannot tell from the truth (D <= {BOUND:g}, cost "
          f"increase <= {BOUND:g}) validates at > {NRMSE_RATIO_TARGET}x the 3 Hz floor; on {m} of them no estimator "
          f"can meet {NRMSE_RATIO_TARGET}x in both worlds ('any est.' > {NRMSE_RATIO_TARGET})")
    print(f"end {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}")
    if ns.json:
        with open(ns.json, "w") as fh:
            json.dump(rows, fh, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
