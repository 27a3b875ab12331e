"""Convergence from the paper's start on far truths (issue 3, item 1).

Random truths (seeded): every slave parameter a factor 2-30 from Tables II-III, up or down
(log-uniform factor, random direction), redrawn until the 10 V, 1 Hz loop is a hysteresis loop
on a positioner (:func:`meaningful`): the drive slides the stage (K'*10 V >= 2*Fs), the stroke
K'*10 V/K2 is 5-200 um (the stage's 100 um), the pre-sliding displacement Fs/sigma0 is 1-50 %
of it, and the resonance sqrt(K2/M2) is above 20 Hz.  Most unrestricted draws fail the first
rule: with Fs above the drive force the stage never slides, the loop is a line and Fs, sigma1
are not in the data at all.  For each: a synthetic 10 kHz, 10 V, 1 Hz loop
(``telemicro_id.synth``, 2 nm sensor noise), fitted by ``telemicro_id.estimation.fit`` from the
paper's values with K2 and M2 fixed at the truth (a 1 Hz loop does not show M2; K2 is the
datasheet value), no other tuning.  Printed per truth: IPOPT's status, iterations, seconds, the
largest relative error of the parameters the report calls identifiable, and the validation
NRMSE on a 3 Hz record (open loop from rest) against its noise floor (the NRMSE of the truth
itself on that record).  "converged" = IPOPT succeeded and the validation NRMSE is within 1.5x
the noise floor.

    .venv/bin/python benchmarks/bench_convergence.py [--truths 8] [--duration 2] [--seed 0] [--start init]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from telemicro_id.estimation import FitError, fit
from telemicro_id.identifiability import analyse
from telemicro_id.parameters import ParameterSet, paper_parameters
from telemicro_id.recipes import validate
from telemicro_id.synth import synth_slave_sine

#: The parameters moved away from the paper (all of the slave's).
MOVED = ("M2", "B2", "K2", "K_prime", "sigma0", "sigma1", "sigma2", "Fc", "Fs", "v_st")


def meaningful(p: ParameterSet, amplitude: float = 10.0) -> bool:
    """The loop of ``amplitude`` volts shows hysteresis on a positioner (see the module doc)."""
    drive = p["K_prime"] * amplitude
    stroke = drive / p["K2"]
    return (drive >= 2.0 * p["Fs"] and 5e-6 <= stroke <= 200e-6
            and 0.01 <= p["Fs"] / p["sigma0"] / stroke <= 0.5 and np.sqrt(p["K2"] / p["M2"]) >= 2 * np.pi * 20)


def far_truth(rng: np.random.Generator, lo: float = 2.0, hi: float = 30.0) -> ParameterSet:
    """Each parameter of :data:`MOVED` multiplied or divided by a log-uniform factor in [lo, hi],
    redrawn until :func:`meaningful`."""
    paper = paper_parameters("slave")
    while True:
        f = np.exp(rng.uniform(np.log(lo), np.log(hi), len(MOVED))) ** rng.choice([-1.0, 1.0], len(MOVED))
        p = paper.replace(**{n: paper[n] * float(k) for n, k in zip(MOVED, f)})
        if meaningful(p):
            return p


def study_one(truth: ParameterSet, duration: float, seed: int, start: str = "auto") -> dict:
    """Fit one truth from the paper's values; the numbers of one table row."""
    exp = synth_slave_sine(truth, frequency=1.0, duration=duration, seed=seed)
    val = synth_slave_sine(truth, frequency=3.0, duration=1.0, seed=seed + 1)
    floor = validate(truth, [val])[0]["nrmse"]
    t0 = time.perf_counter()
    try:
        res = fit([exp], "slave", paper_parameters("slave"), fix={"K2": truth["K2"], "M2": truth["M2"]},
                  start=start)
    except FitError as err:
        res = err.result
    seconds = time.perf_counter() - t0
    nrmse = validate(res.params, [val])[0]["nrmse"]
    rep = analyse(res)
    errs = {c["name"]: abs(c["value"] / sum(truth[n] for n in c["name"].split("+")) - 1.0)
            for c in rep["columns"] if c["identifiable"]}
    return {"success": res.success, "status": res.status, "iterations": res.iterations, "seconds": seconds,
            "max_rel_error": max(errs.values()) if errs else float("nan"),
            "worst": max(errs, key=errs.get) if errs else "-", "identifiable": sorted(errs),
            "nrmse": nrmse, "floor": floor, "converged": res.success and nrmse <= 1.5 * floor,
            "stages": [(s["label"], s["iterations"]) for s in res.stages], "notes": res.notes}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--truths", type=int, default=8)
    ap.add_argument("--duration", type=float, default=2.0, help="length of the 1 Hz record [s]")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--start", default="auto", choices=["auto", "init"],
                    help="fit(start=...): 'init' skips the equation-error start (the paper's values only)")
    ap.add_argument("--verbose", action="store_true", help="print the truths and the fits' notes")
    ns = ap.parse_args(argv)
    rng = np.random.default_rng(ns.seed)
    truths = [far_truth(rng) for _ in range(ns.truths)]
    paper = paper_parameters("slave")
    print(f"{'#':>2} {'converged':>9} {'iter':>5} {'time [s]':>8} {'max rel err':>11} {'(worst)':>10} "
          f"{'NRMSE 3 Hz':>10} {'floor':>8}  factors vs paper")
    rows = []
    for i, truth in enumerate(truths):
        r = study_one(truth, ns.duration, seed=100 + 2 * i, start=ns.start)
        rows.append(r)
        fac = " ".join(f"{n}{truth[n] / paper[n]:.2g}" for n in MOVED)
        print(f"{i:>2} {('yes' if r['converged'] else 'NO'):>9} {r['iterations']:>5} {r['seconds']:8.2f} "
              f"{100 * r['max_rel_error']:10.3f}% {r['worst']:>10} {100 * r['nrmse']:9.4f}% "
              f"{100 * r['floor']:7.4f}%  {fac}", flush=True)
        if ns.verbose:
            print("    identifiable:", ", ".join(r["identifiable"]), "| stages:", r["stages"], "|", r["status"])
            for n in r["notes"]:
                print("    note:", n)
    ok = sum(r["converged"] for r in rows)
    print(f"\n{ok} of {len(rows)} converged; median {np.median([r['seconds'] for r in rows]):.2f} s, "
          f"{np.median([r['iterations'] for r in rows]):.0f} iterations")
    return 0 if ok == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
