"""Ours against the SciPy baseline on the convergence study's loop cases, side by side (issue 16, item 7).

For each truth of ``benchmarks/bench_convergence.py`` (its seed-0 draws) and its **loop** case
(2 s of the 1 Hz, 10 V sine at 10 kHz, 2 nm noise, the study's record seeds ``100 + 10*i``):

* **ours**: ``fit(records, "slave", paper, fix={"K2": truth K2})``, exactly as the study calls it
  (``bench_fit.ours``), run once untimed first (kernels compiled or loaded from the cache), then
  timed ``OURS_REPEATS`` times before the baselines and once after each: the median of those CPU
  seconds (``time.process_time``; one run's varies by +-13 % with the load), wall, IPOPT iterations;
* **the baseline** of ``benchmarks/bench_fit.py`` (``least_squares`` over ``solve_ivp``), from
  ``ee`` (our equation-error estimate: the local solvers compared from one data-based point) and
  from ``paper`` (the paper's values, as ours starts), stopped by a **CPU-time budget** (the
  machine is shared, the wall time of a niced run depends on the others' load).  By default
  **tuned** as a demanding user would (:class:`TunedBaseline`): ``xtol = ftol = gtol = 1e-12``
  (scipy's 1e-8 stopped it on ``xtol`` above our misfit), and when it stops anyway above our
  misfit, a restart from its own answer, all legs in one budget; it stops once it reaches our
  misfit, on the budget, or when a restart does not descend (``--baseline tuned``); and by default
  **multi-started** (:class:`MultiStartBaseline`): where the tuned one would stop at a stationary
  point of its rough LSODA objective, it restarts from points drawn around its best one until it
  reaches our misfit or spends its budget, so that every run is decided.  ``--baseline default``
  runs bench_fit's tuning unchanged (:class:`CpuBudgetBaseline`: one run, scipy's tolerances).

Scored as ``bench_fit`` does: the 3 Hz validation NRMSE of both (the study's record, its own
noise seed) against the floor (the truth's own NRMSE there), and **like for like**: the
baseline's own misfit (noise-normalised sum of squares on the fitted record, its LSODA
simulation) at our answer, and the CPU seconds after which its best point first came within
1 % of it.  The speed-up at equal misfit is that CPU time over ours; if the baseline never came
within 1 %, the speed-up at equal NRMSE is at least its total CPU over ours (a LOWER BOUND:
printed ">= X").  The same verdict on wall time (``time.perf_counter``: the baseline's wall seconds
to equal misfit over the median of ours' timed runs): on an idle machine the baseline's trust-region
linear algebra spreads over both cores (truth 11 from ``paper``: 29.3 s CPU in 17.5 s wall), ours
runs one BLAS thread, so the two clocks can disagree.

The budget: ``--budget-factor F`` times our CPU of that truth, at most ``--budget`` s.  With F
>= 10 a baseline stopped by the budget before reaching our misfit has shown ">= 10x" already:
running it longer costs CPU on the shared machine and cannot change the verdict (a larger
factor gives a larger lower bound).  A baseline that stops on its own tests before 10x our CPU
without reaching our misfit is counted apart: ours is strictly better there, and the ratio of
the times is below 10.  (The tuned baseline's restarts leave it only two such stops: the budget,
or a restart from its answer that does not lower its misfit -- a stationary point of its own
objective above ours.  The multi-started one has only the budget and our misfit.)

    nice -n 10 .venv/bin/python benchmarks/bench_scipy_study.py [--truths 0-5] [--starts ee,paper]
        [--budget-factor 12] [--budget 600] [--baseline multistart|tuned|default] [--rtol 1e-6]
        [--seed 0] [--ratio R] [--duration 2] [--json OUT.json]

``--seed 7 --ratio 0.9 --duration 1`` runs the convergence study's wider set (bench_convergence's
options of those names).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_convergence import records, stribeck_truth, val_nrmse, validation_record  # noqa: E402
from bench_fit import BASE_COLUMNS, Baseline, _Budget, baseline_start, load, ours, reached  # noqa: E402
from telemicro_id.parameters import ParameterSet  # noqa: E402


#: The issue's target: >= 10x faster at equal or better validation NRMSE.
SPEEDUP_TARGET = 10.0
#: Within 1 % of the baseline's misfit at our answer counts as equal (bench_fit's rule).
EQUAL = 1.01


class CpuBudgetBaseline(Baseline):
    """``bench_fit.Baseline`` (its tuning unless ``tol`` is given), stopped after ``cpu_budget`` CPU
    seconds of this process (instead of wall seconds; its best point kept)."""

    def __init__(self, recs, start, cpu_budget: float, tol: dict | None = None):
        super().__init__(recs, start, math.inf, tol)
        self.cpu_budget = cpu_budget
        self.cpu0 = None  # CPU clock at the start of run() (legs of a restart share one budget)

    def residual(self, s) -> np.ndarray:
        if time.process_time() - self.cpu0 > self.cpu_budget:
            raise _Budget
        return super().residual(s)

    def leg(self) -> dict:
        """One least_squares run from ``self.start`` (bench_fit's ``Baseline.run``)."""
        b = Baseline.run(self)
        if b["status"].startswith("budget"):
            b["status"] = f"CPU budget of {self.cpu_budget:.0f} s reached (best point kept)"
        return b

    def run(self) -> dict:
        self.cpu0 = time.process_time()
        return self.leg()


#: The tuned baseline's tolerances: tight enough that least_squares does not stop on a step or a
#: decrease of 1e-8 (its defaults) while it still descends.
TIGHT = {"xtol": 1e-12, "ftol": 1e-12, "gtol": 1e-12}
#: A restart counts as a descent when it lowers the misfit by more than this fraction.
DESCENT = 1e-9


class TunedBaseline(CpuBudgetBaseline):
    """The baseline as a demanding user would run it: tolerances ``TIGHT`` and, when least_squares
    stops anyway above ``target`` (the misfit to reach: its own misfit at our answer, within 1 %), a
    restart from its own answer (a fresh trust region; the log-factor box re-centred there, the
    physical bounds on Fc/Fs and v_st unchanged), all within one CPU budget.  It stops when it
    reaches ``target`` (the verdict is decided then), when the budget is spent, or when a restart
    does not lower the misfit by more than ``DESCENT`` (a stationary point above ours)."""

    def __init__(self, recs, start, cpu_budget: float, target: float, tol: dict | None = None):
        super().__init__(recs, start, cpu_budget, TIGHT if tol is None else tol)
        self.target, self.reached_target, self.draws = target, False, 0

    def residual(self, s) -> np.ndarray:
        r = super().residual(s)
        if self.best[0] <= self.target:
            self.reached_target = True
            raise _Budget  # stop here: the point that reached the target is the best point kept
        return r

    def drawn_start(self, best: ParameterSet) -> ParameterSet | None:
        """The start after a leg that did not lower the misfit: none (the tuned baseline stops there,
        stationary)."""
        return None

    def run(self) -> dict:
        self.cpu0, w0 = time.process_time(), time.perf_counter()
        trace, legs, best, best_p = [], [], math.inf, self.start
        while True:
            b = self.leg()
            legs.append(b["status"])
            dw, dc = self.t0 - w0, self.c0 - self.cpu0  # this leg's clocks started late by these
            trace += [(w + dw, c + dc, m) for w, c, m in b["trace"] if m < best]
            leg_best = min([math.inf] + [m for _, _, m in b["trace"]])
            improved = leg_best < best * (1 - DESCENT)
            if leg_best < best:  # the leg's best point: least_squares' answer, or where the budget/target stopped it
                best, best_p = leg_best, b["params"]
            if self.reached_target or b["status"].startswith("CPU budget"):
                status = "reached our misfit (stopped there)" if self.reached_target else b["status"]
                break
            start = b["params"] if improved else self.drawn_start(best_p)  # from its own answer, or a draw
            if start is None:
                status = "stationary: a restart from its answer did not lower the misfit"
                break
            self.start, self.ratio0 = start, min(start["Fc"] / start["Fs"], 1.0)
        draws = self.draws
        return {"params": best_p, "seconds": time.perf_counter() - w0, "cpu_s": time.process_time() - self.cpu0,
                "simulations": self.sims,
                "status": f"{status}; {len(legs)} leg(s)" + (f", {draws} from drawn starts" if draws else "") + ": "
                          + ", ".join(f"{n}x {m}" for m, n in Counter(legs).items()),
                "legs": len(legs), "trace": trace}


#: The multi-start baseline's spread around its best point: natural-log standard deviation of each
#: log-factor of a perturbed start (x/÷ 1.65 at 1 sigma).
SPREAD = 0.5


class MultiStartBaseline(TunedBaseline):
    """:class:`TunedBaseline` that spends its whole budget: where the tuned one ends **stationary** (a
    restart from its answer does not descend: a point of its own, rough, objective above ours), it
    restarts from a point drawn around its best one (each log-factor ``N(0, SPREAD)``, from ``rng``:
    deterministic), as a user would multi-start a local solver.  After a leg that lowers its best
    misfit it restarts from that leg's answer, after one that does not from a new draw around the
    best.  It stops only when it reaches ``target`` or when the budget is spent, so every run is
    decided: a ratio at equal misfit, or a lower bound at the budget."""

    def __init__(self, recs, start, cpu_budget: float, target: float, rng: np.random.Generator,
                 tol: dict | None = None):
        super().__init__(recs, start, cpu_budget, target, tol)
        self.rng = rng

    def drawn_start(self, best: ParameterSet) -> ParameterSet:
        """A start drawn around ``best``, inside the baseline's physical bounds (Fc <= Fs, v_st's box)."""
        self.start, self.ratio0 = best, min(best["Fc"] / best["Fs"], 1.0)
        q = self.params(self.rng.normal(0.0, SPREAD, len(BASE_COLUMNS)))
        self.draws += 1
        return q.replace(Fc=min(q["Fc"], q["Fs"]), v_st=float(np.clip(q["v_st"], *self.v_bounds)))


#: Timed runs of ours before the baselines (after one untimed warm-up); one more runs after each
#: baseline.  Its CPU seconds vary with the shared machine's load (truth 11 at load 6-9: 3.41 to 4.40 s
#: for the same 38 iterations within one run), so the ratios use the median of them all.
OURS_REPEATS = 3


def parse_truths(text: str) -> list[int]:
    """``"0-5"`` or ``"0,3,4"`` -> the truth indices."""
    out = []
    for part in text.split(","):
        part = part.strip()
        if "-" in part:
            a, b = part.split("-")
            out.extend(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    return out


#: The clocks a verdict is taken on: (the baseline's seconds to equal misfit, its total seconds, unit).
CLOCKS = {"cpu": ("reached_ours_cpu_s", "cpu_s", "CPU"), "wall": ("reached_ours_s", "seconds", "wall")}


def verdict(ours_s: float, bl: dict, clock: str = "cpu") -> tuple[str, float, str]:
    """``(kind, ratio, text)`` on ``clock`` ("cpu": ``time.process_time``, "wall": ``time.perf_counter``;
    ``ours_s`` ours on that clock): "reached" (the baseline came within 1 % of our misfit: ratio = its
    seconds then / ours), "budget" (stopped by the budget without: ratio = its total seconds / ours, a
    lower bound) or "gave up" (stopped by scipy's own tests without: the same lower bound)."""
    at, total, unit = CLOCKS[clock]
    if bl[at] is not None:
        k = bl[at] / ours_s
        return "reached", k, f"{k:.1f}x (equal misfit after {bl[at]:.1f} s {unit})"
    k = bl[total] / ours_s
    kind = "budget" if bl["status"].startswith("CPU budget") else "gave up"
    return kind, k, f"never, >= {k:.1f}x ({'budget' if kind == 'budget' else 'its own stop'} after {bl[total]:.1f} s {unit})"


def meets(kind: str, ratio: float, ours_nrmse: float, bl_nrmse: float) -> bool:
    """>= 10x at equal or better NRMSE: the ratio (or its lower bound) >= 10 and our validation NRMSE no
    worse than the baseline's at its stop (when it reached our misfit, within 1 % of it)."""
    return ratio >= SPEEDUP_TARGET and (kind == "reached" or ours_nrmse <= bl_nrmse)


def one_truth(i: int, truth, starts: list[str], factor: float, cap: float, kind: str = "multistart",
              rtol: float = Baseline.rtol, duration: float = 2.0) -> dict:
    """Ours (warm) and the baseline from each start on truth ``i``'s loop case (``duration`` s): the
    numbers of its rows (``kind``: "multistart" :class:`MultiStartBaseline`, "tuned"
    :class:`TunedBaseline`, "default" bench_fit's tuning unchanged; ``rtol``: LSODA's)."""
    seed = 100 + 10 * i  # the study's seeds (bench_convergence.main)
    recs = records(truth, "loop", duration, 0.2, seed)
    val = validation_record(truth, seed)
    floor = val_nrmse(truth, val)
    ours(recs, truth)  # warm
    timed = [ours(recs, truth) for _ in range(OURS_REPEATS)]
    res, wall = timed[0]
    cpus = [r.extra["cpu_s"] for r, _ in timed]
    cpu = float(np.median(cpus))  # sets the budget; the verdicts use the median with the runs after
    row = {"truth": i, "ours_wall_runs": [w for _, w in timed], "ours_cpu_runs": cpus,
           "ours_status": res.status, "ours_iterations": res.iterations,
           "ours_nrmse": val_nrmse(res.params, val), "floor": floor, "load": os.getloadavg(),
           "baselines": {}}
    for n, which in enumerate(starts):
        start, budget = baseline_start(truth, recs, which), min(cap, factor * cpu)
        if kind == "multistart":
            bl = MultiStartBaseline(recs, start, budget, math.inf, np.random.default_rng(1000 + 10 * i + n))
        elif kind == "tuned":
            bl = TunedBaseline(recs, start, budget, math.inf)
        else:
            bl = CpuBudgetBaseline(recs, start, budget)
        bl.rtol = rtol
        mine = bl.misfit(res.params)
        bl.target, bl.sims = EQUAL * mine, 0
        b = bl.run()
        at = reached(b["trace"], EQUAL * mine)
        d = {"seconds": b["seconds"], "cpu_s": b["cpu_s"], "status": b["status"], "simulations": b["simulations"],
             "nrmse": val_nrmse(b["params"], val), "misfit": b["trace"][-1][2] if b["trace"] else math.inf,
             "misfit_at_ours": mine, "budget_cpu_s": bl.cpu_budget, "load": os.getloadavg(),
             "reached_ours_s": None if at is None else at[0], "reached_ours_cpu_s": None if at is None else at[1],
             "legs": b.get("legs", 1)}
        row["baselines"][which] = d
        again, w = ours(recs, truth)  # ours again, at the load of just now
        row["ours_cpu_runs"].append(again.extra["cpu_s"])
        row["ours_wall_runs"].append(w)
    row["ours_cpu_s"] = float(np.median(row["ours_cpu_runs"]))
    row["ours_s"] = float(np.median(row["ours_wall_runs"]))
    for d in row["baselines"].values():
        d["kind"], d["ratio"], d["text"] = verdict(row["ours_cpu_s"], d)
        d["meets"] = meets(d["kind"], d["ratio"], row["ours_nrmse"], d["nrmse"])
        d["wall_kind"], d["wall_ratio"], d["wall_text"] = verdict(row["ours_s"], d, "wall")
        d["meets_wall"] = meets(d["wall_kind"], d["wall_ratio"], row["ours_nrmse"], d["nrmse"])
    return row


def print_row(r: dict) -> None:
    runs = ", ".join(f"{c:.2f}" for c in r["ours_cpu_runs"])
    walls = ", ".join(f"{w:.2f}" for w in r["ours_wall_runs"])
    print(f"truth {r['truth']}: ours {r['ours_cpu_s']:.2f} s CPU (median of {runs}) / {r['ours_s']:.2f} s wall "
          f"(median of {walls}), "
          f"{r['ours_iterations']} it., "
          f"{r['ours_status']}; val NRMSE {100 * r['ours_nrmse']:.4f} % (floor {100 * r['floor']:.4f} %, "
          f"{r['ours_nrmse'] / r['floor']:.2f}x)", flush=True)
    for which, d in r["baselines"].items():
        print(f"   baseline from {which:>5}: {d['status']}, {d['cpu_s']:.1f} s CPU / {d['seconds']:.1f} s wall "
              f"({d['simulations']} sims); val NRMSE at its stop {100 * d['nrmse']:.4f} % "
              f"({d['nrmse'] / r['floor']:.2f}x the floor); its misfit {d['misfit']:.6g} vs {d['misfit_at_ours']:.6g} "
              f"at ours; CPU to equal misfit: {d['text']}; wall: {d['wall_text']}; >= 10x at equal or better NRMSE: "
              f"{'yes' if d['meets'] else 'NO'} on CPU, {'yes' if d['meets_wall'] else 'NO'} on wall; {load()}", flush=True)


def summary(rows: list[dict], starts: list[str]) -> list[str]:
    out = []
    for which in starts:
        ds = [r["baselines"][which] for r in rows if which in r["baselines"]]
        gave = [r["truth"] for r in rows if not r["baselines"][which]["meets"]
                and r["baselines"][which]["kind"] == "gave up" and r["ours_nrmse"] <= r["baselines"][which]["nrmse"]]
        out.append(f"baseline from {which}: {sum(d['meets'] for d in ds)} of {len(ds)} truths meet >= 10x at equal or "
                   f"better NRMSE on CPU, {sum(d['meets_wall'] for d in ds)} on wall (reached our misfit: "
                   f"{sum(d['kind'] == 'reached' for d in ds)}; CPU ratios "
                   + ", ".join(f"{r['truth']}: {r['baselines'][which]['ratio']:.1f}x"
                               + ("" if r["baselines"][which]["kind"] == "reached" else " (lower bound)") for r in rows)
                   + "; wall ratios " + ", ".join(f"{r['truth']}: {r['baselines'][which]['wall_ratio']:.1f}x" for r in rows)
                   + ")" + (f"; gave up below 10x without reaching ours (ours strictly better): truths {gave}"
                            if gave else ""))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--truths", default="0-5", help="truth indices of bench_convergence: 0-5 or 0,3,4")
    ap.add_argument("--starts", default="ee,paper", help="comma-separated baseline starts: ee, paper")
    ap.add_argument("--budget-factor", type=float, default=12.0,
                    help="CPU budget of one baseline run in multiples of our CPU on that truth (>= 10 decides the target)")
    ap.add_argument("--budget", type=float, default=600.0, help="cap of that budget [CPU s]")
    ap.add_argument("--baseline", choices=("multistart", "tuned", "default"), default="multistart",
                    help="multistart: tuned, and restarts drawn around its best point until it reaches our misfit "
                         "or spends its budget (MultiStartBaseline); tuned: tolerances 1e-12 and restarts from its "
                         "own answer (TunedBaseline); default: bench_fit's tuning unchanged (scipy's tolerances, one run)")
    ap.add_argument("--rtol", type=float, default=Baseline.rtol,
                    help=f"the baseline's LSODA relative tolerance (bench_fit's: {Baseline.rtol:g})")
    ap.add_argument("--seed", type=int, default=0, help="the truths' draw seed (bench_convergence --seed; the wider set: 7)")
    ap.add_argument("--ratio", type=float, default=None,
                    help="set every truth's Fc/Fs to this (bench_convergence --ratio; the wider set: 0.9)")
    ap.add_argument("--duration", type=float, default=2.0, help="the loop's length [s] (the wider set: 1)")
    ap.add_argument("--json", help="write the rows to this file")
    ns = ap.parse_args(argv)
    try:
        idx = parse_truths(ns.truths)
    except ValueError:
        print(f"bench_scipy_study: --truths {ns.truths!r}: expected indices like 0-5 or 0,3,4", file=sys.stderr)
        return 2
    starts = [s.strip() for s in ns.starts.split(",") if s.strip()]
    bad = [s for s in starts if s not in ("ee", "paper")]
    if (bad or not idx or min(idx) < 0 or ns.budget_factor <= 0 or not 0 < ns.rtol < 1 or not ns.duration > 0
            or (ns.ratio is not None and not 0 < ns.ratio <= 1)):
        print(f"bench_scipy_study: expected --starts among ee,paper (got {ns.starts!r}), truth indices >= 0 "
              f"(got {ns.truths!r}), --budget-factor > 0, 0 < --rtol < 1 (got {ns.rtol:g}), --duration > 0 "
              f"(got {ns.duration:g}) and 0 < --ratio <= 1 (got {ns.ratio})", file=sys.stderr)
        return 2
    rng = np.random.default_rng(ns.seed)
    truths = [stribeck_truth(rng)[0] for _ in range(max(idx) + 1)]
    if ns.ratio is not None:  # as bench_convergence --ratio does
        truths = [t.replace(Fc=ns.ratio * t["Fs"]) for t in truths]
    print(f"start {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}: {load()}; baseline {ns.baseline}, LSODA rtol "
          f"{ns.rtol:g}; truths of seed {ns.seed}" + ("" if ns.ratio is None else f", Fc/Fs {ns.ratio:g}")
          + f", {ns.duration:g} s loops", flush=True)
    rows = []
    for i in idx:
        rows.append(one_truth(i, truths[i], starts, ns.budget_factor, ns.budget, ns.baseline, ns.rtol, ns.duration))
        print_row(rows[-1])
    print("\nsummary (issue 16, item 7: >= 10x faster than the SciPy baseline at equal or better validation NRMSE):")
    for line in summary(rows, starts):
        print("  " + line)
    print(f"end {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}: {load()}")
    if ns.json:
        with open(ns.json, "w") as fh:
            json.dump(rows, fh, indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
