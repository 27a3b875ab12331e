"""Why the optimiser is derivative-free, and what it finds from Table IV (docs/studies.md).

1. Smoothness of the objective.  The position error rms of the section 9 scenario (15 s) as a
   function of one key (Kp, then Kv, then delta_v) around the corrected Table IV: central
   finite-difference slopes dJ/dlog(v) with relative steps h = 1e-1 ... 1e-6.  A smooth J gives
   slopes that agree to more digits as h shrinks; the scenario's do not (saturation, flywheel
   switches, the regions C1/C2, the wall), which is what rules out IPOPT through the simulation.
   Also: the objective on 41 points over +-2 % of Kp, and the largest jump between neighbours
   against the mean step.
2. Gradient-based against derivative-free on the same problem: SLSQP with finite-difference
   gradients (what a gradient method through the simulation sees, without AD) and COBYQA, from
   Table IV as printed, one start each.
3. The answer: from Table IV as printed, COBYQA over Kp, Kv, M'_L, B'_L, delta_v (x/÷ --range),
   every gate check a constraint, --starts local searches on a local pool of 2 workers,
   objectives position_error_rms and tracking (position + force error, each relative to its
   start value); the metrics of Table IV, the corrected Table IV and both optima on the full
   15 s scenario; then Kp beyond the box, where the sampled loop breaks down.

    .venv/bin/python benchmarks/bench_optimize.py [--max-evals 80] [--range 10] [--starts 4]
"""
import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from telemicro_contract.executors import LocalPool  # noqa: E402
from telemicro_design.closed_loop import simulate  # noqa: E402
from telemicro_design.design import load_design  # noqa: E402
from telemicro_design.energy import summarize  # noqa: E402
from telemicro_design.passivity import check_design  # noqa: E402
from telemicro_design.studies import with_values  # noqa: E402
from telemicro_design.studies.optimize import optimize_design  # noqa: E402


def J(design, key=None, value=None):
    d = design if key is None else with_values(design, {key: value})
    return summarize(simulate(d, jit=True))["position_error_rms"]


def smoothness(design):
    print("1. central finite-difference slope dJ/dlog(v) of J = position error rms [m], 15 s scenario")
    print(f"{'key':<20}" + "".join(f"{'h=' + format(h, '.0e'):>12}" for h in (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6)))
    for key, v0 in (("controller.Kp", design.controller["Kp"]), ("controller.Kv", design.controller["Kv"]),
                    ("controller.delta_v", design.controller["delta_v"])):
        slopes = []
        for h in (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6):
            slopes.append((J(design, key, v0 * math.exp(h)) - J(design, key, v0 * math.exp(-h))) / (2 * h))
        print(f"{key:<20}" + "".join(f"{s:>12.4g}" for s in slopes))
    kp = design.controller["Kp"] * np.linspace(0.98, 1.02, 41)
    vals = np.array([J(design, "controller.Kp", v) for v in kp])
    d = np.diff(vals)
    print(f"J over Kp in [0.98, 1.02] x 5e6 (41 points): min {vals.min():.6g}, max {vals.max():.6g}; "
          f"sign changes of the step {int(np.sum(np.diff(np.sign(d)) != 0))}, "
          f"largest step / mean |step| = {np.max(np.abs(d)) / np.mean(np.abs(d)):.3g}")


def metrics_row(label, d):
    s = summarize(simulate(d, jit=True))
    ok = check_design(d, suggest=False).passed
    print(f"{label:<34} {'yes' if ok else 'NO':>5} {s['position_error_rms'] * 1e6:>10.4f} "
          f"{s['position_error_max'] * 1e6:>10.4f} {s['force_error_rms']:>10.4f} {s['contact_force_max']:>9.4f} "
          f"{s['saturated_fraction']:>8.4f} {s['controller_energy_max']:>10.3g}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--max-evals", type=int, default=80)
    ap.add_argument("--range", type=float, default=10.0)
    ap.add_argument("--starts", type=int, default=4)
    ns = ap.parse_args()
    corrected = load_design(ROOT / "data/designs/corrected_table_iv.toml")
    table_iv = load_design(ROOT / "data/designs/paper_table_iv.toml")
    t = time.perf_counter()
    smoothness(corrected)
    print(f"({time.perf_counter() - t:.1f} s)\n")
    vary = ["Kp", "Kv", "M_L_des", "B_L_des", "delta_v"]
    for method in ("SLSQP", "COBYQA"):
        t = time.perf_counter()
        r = optimize_design(table_iv, vary, "position_error_rms", max_evals=ns.max_evals, range_factor=ns.range,
                            method=method)
        print(f"2. {method:7} one start: position_error_rms {r.start_objective:.6g} -> {r.objective:.6g} "
              f"({r.improvement:.3g}x) in {r.evaluations} evaluations, {time.perf_counter() - t:.1f} s; {r.message}")
        print("   " + ", ".join(f"{k.split('.')[-1]} {b:.4g}" for k, (a, b) in r.values.items()))
    print()
    best = {}
    for objective in ("position_error_rms", "tracking"):
        t = time.perf_counter()
        with LocalPool(2) as ex:
            r = optimize_design(table_iv, vary, objective, max_evals=ns.max_evals, range_factor=ns.range,
                                starts=ns.starts, executor=ex)
        per = {}
        for h in r.history:
            if h["feasible"]:
                per[h["start"]] = min(per.get(h["start"], math.inf), h["objective"])
        print(f"3. {objective}: {r.start_objective:.6g} -> {r.objective:.6g} ({r.improvement:.3g}x) in "
              f"{r.evaluations} evaluations ({ns.starts} starts, 2 workers), {time.perf_counter() - t:.1f} s; "
              f"tightest {r.tightest}; best per start " + ", ".join(f"{v:.4g}" for _, v in sorted(per.items())))
        for k, (a, b) in r.values.items():
            at_bound = abs(math.log(b / a)) > 0.999 * math.log(ns.range)
            print(f"   {k}: {a:.6g} -> {b:.6g}{'  (at the --range bound)' if at_bound else ''}")
        best[objective] = r.design
    print(f"\n{'design (15 s scenario)':<34} {'gate':>5} {'pos rms um':>10} {'pos max um':>10} {'F rms N':>10} "
          f"{'F2 max N':>9} {'sat frac':>8} {'E gen J':>10}")
    metrics_row("Table IV as printed", table_iv)
    metrics_row("corrected Table IV (delta_v 0.82)", corrected)
    metrics_row("optimum, position_error_rms", best["position_error_rms"])
    metrics_row("optimum, tracking", best["tracking"])
    print("\nKp beyond the box (the tracking optimum's other values):")
    for kp in (1e8, 2e8, 5e8, 1e9):
        d = best["tracking"].replace(controller={"Kp": kp})
        try:
            metrics_row(f"  Kp = {kp:.0e}", d)
        except RuntimeError as exc:
            print(f"  Kp = {kp:.0e}: {exc}")


if __name__ == "__main__":
    main()
