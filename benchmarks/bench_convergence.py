"""Convergence from the paper's values on rigs with the Stribeck effect active (issue 16, item 6).

Random truths (seeded, deterministic; :func:`stribeck_truth`): M2 log-uniform in 0.1-10 kg;
K2, B2, K', sigma0, sigma1, sigma2 and Fs each a factor 2-30 from Tables II-III, up or down
(log-uniform factor, random direction); Fc/Fs uniform in 0.3-0.95; v_st a log-uniform factor
0.1-10 of the 1 Hz loop's own peak |q2dot| (of the truth's noiseless simulation, so that the
Stribeck drop lies inside or near the recorded velocities).  A draw is kept when the 10 V,
1 Hz loop is a hysteresis loop on a positioner (:func:`meaningful`): the drive slides the
stage (K'*10 V >= 2*Fs), the stroke K'*10 V/K2 is 5-200 um, the pre-sliding displacement
Fs/sigma0 is 1-50 % of it and the resonance sqrt(K2/M2) is above 20 Hz.

Three cases per truth, each synthesised at 10 kHz with 2 nm sensor noise
(``telemicro_id.synth``) and fitted by ``telemicro_id.estimation.fit`` from the paper's values
with no option but the datasheet stiffness (``fix={"K2": truth K2}``):

* ``loop``: the 1 Hz, 10 V open-loop sine (``--duration`` s);
* ``step``: the paper's 52 V step inside its P loop (``synth_slave_step``, ``--step`` s);
* ``loop+step``: both, fitted jointly.

Printed per case: IPOPT's status, wall seconds, the validation NRMSE on a 3 Hz, 10 V record
(1 s, open loop from rest, a noise seed of its own) against the truth's own NRMSE there (the
noise floor) and their ratio (target <= 1.2), the structure decisions (Stribeck curve and M2:
fitted or held; columns held as not excited), and every column / parameter the fit's report
calls identifiable (``res.identifiability()``) with its error in its own standard deviations,
|ln(estimate/truth)| / relative std (target <= 3, the log scale the fit and its intervals use).
A case meets both targets when the ratio is <= 1.2 and no identifiable estimate is more than 3
sigma off.  A step alone cannot excite the whole loop: what the fit holds there is printed, and
a parameter honestly reported as not identifiable is fine; a wrong "identifiable" is not.
Also printed: the fit report's own check of the response at other inputs
(``identifiability.response_uncertainty``: the predicted output std on its standard validation
input over the noise; "(undet.)" when the report says the records do not determine it), and the
failing cases that converge and are called neither poor nor undetermined (silent wrong answers).

    .venv/bin/python benchmarks/bench_convergence.py [--truths 6] [--seed 0] [--duration 2]
        [--step 0.2] [--cases loop,step,loop+step] [--only I]... [--verbose] [--json OUT.json]
        [--ratio R] [--reference]

``--ratio R`` sets every truth's Fc/Fs to R (the same draws, a weaker or stronger drop);
``--reference`` also fits each case from the truth itself and prints its val/floor: where the
records do not carry the 1.2x target (a short loop, a step), the fit from the paper's values is
judged against what they do carry.

One case, with the fit's notes: ``--only 9 --cases loop --verbose``.

``--rig FILE`` (repeatable) studies given slaves instead of random draws: a lab's own parameter files
(``.toml``/``.json`` as ``telemicro-id`` reads them), used as they are, whether or not
:func:`meaningful` would keep them. ``benchmarks/rigs/`` has six that are not the paper's (a light,
bristle-damped stage; a heavy one; weak and strong Stribeck drops; v_st beyond the loop's speeds).

Exit 0 when every case meets both targets, 1 otherwise.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from telemicro_id.delay import fit_with_delay
from telemicro_id.estimation import FitError, fit
from telemicro_id.models import slave_model
from telemicro_id.parameters import ParameterSet, load_parameters, paper_parameters
from telemicro_id.records import auto_offset, delayed
from telemicro_id.recipes import validate
from telemicro_id.starts import _sim_cost
from telemicro_id.synth import SLAVE_NOISE, synth_slave_sine, synth_slave_step

#: Parameters drawn a factor 2-30 from the paper (M2, Fc and v_st are drawn on their own scales).
MOVED = ("K2", "B2", "K_prime", "sigma0", "sigma1", "sigma2", "Fs")
#: The fitted/held decisions printed per case (the names `fit` gives them).
STRIBECK, INERTIA = "Stribeck curve (Fc/Fs, v_st)", "M2"
CASES = ("loop", "step", "loop+step")
#: Targets of issue 16, item 6.
NRMSE_RATIO_TARGET = 1.2
SIGMA_TARGET = 3.0


def meaningful(p: ParameterSet, amplitude: float = 10.0) -> bool:
    """The loop of ``amplitude`` volts shows hysteresis on a positioner (see the module doc)."""
    drive = p["K_prime"] * amplitude
    stroke = drive / p["K2"]
    return (drive >= 2.0 * p["Fs"] and 5e-6 <= stroke <= 200e-6
            and 0.01 <= p["Fs"] / p["sigma0"] / stroke <= 0.5 and np.sqrt(p["K2"] / p["M2"]) >= 2 * np.pi * 20)


def peak_velocity(p: ParameterSet, amplitude: float = 10.0, frequency: float = 1.0, Ts: float = 1e-4) -> float:
    """Peak |q2dot| [m/s] of the noiseless open-loop sine response over one period."""
    t = np.arange(int(round(1.0 / frequency / Ts))) * Ts
    x = slave_model().simulate(p, amplitude * np.sin(2 * np.pi * frequency * t), Ts=Ts)
    return float(np.max(np.abs(x[:, 1])))


def stribeck_truth(rng: np.random.Generator, lo: float = 2.0, hi: float = 30.0) -> tuple[ParameterSet, float]:
    """One truth of the module doc, redrawn until :func:`meaningful`; ``(truth, v_st / peak |q2dot|)``."""
    paper = paper_parameters("slave")
    while True:
        f = np.exp(rng.uniform(np.log(lo), np.log(hi), len(MOVED))) ** rng.choice([-1.0, 1.0], len(MOVED))
        p = paper.replace(**{n: paper[n] * float(k) for n, k in zip(MOVED, f)})
        ratio = float(rng.uniform(0.3, 0.95))
        v_factor = float(np.exp(rng.uniform(np.log(0.1), np.log(10.0))))
        p = p.replace(M2=float(np.exp(rng.uniform(np.log(0.1), np.log(10.0)))), Fc=ratio * p["Fs"])
        if not meaningful(p):
            continue
        v = peak_velocity(p.replace(v_st=1e3))  # the flat curve's peak, then once more with the drop
        p = p.replace(v_st=v_factor * v)
        p = p.replace(v_st=v_factor * peak_velocity(p))
        actual = p["v_st"] / peak_velocity(p)
        if 0.1 <= actual <= 10.0:
            return p, actual


def rig_truth(path: str) -> tuple[ParameterSet, float]:
    """A given slave (``--rig``; "paper": Tables II-III): ``(truth, v_st / peak |q2dot|)`` as
    :func:`stribeck_truth` gives a draw."""
    p = paper_parameters("slave") if path == "paper" else load_parameters(path, "slave")
    return p, p["v_st"] / peak_velocity(p)


def records(truth: ParameterSet, case: str, duration: float, step: float, seed: int,
            noise: float = SLAVE_NOISE) -> list:
    """The records of one case (seeds fixed per truth, so the cases share their records; ``noise``: the
    sensor's rms [m])."""
    out = []
    if "loop" in case:
        out.append(synth_slave_sine(truth, frequency=1.0, duration=duration, seed=seed, noise=noise))
    if "step" in case:
        out.append(synth_slave_step(truth, duration=step, seed=seed + 1, noise=noise))
    return out


def validation_record(truth: ParameterSet, seed: int, duration: float = 1.0, noise: float = SLAVE_NOISE):
    """The 3 Hz, 10 V open-loop record from rest on which every case is scored (the same sensor)."""
    return synth_slave_sine(truth, frequency=3.0, duration=duration, seed=seed + 2, noise=noise)


def identifiable_errors(res, truth: ParameterSet) -> list[dict]:
    """Every column and parameter the report calls identifiable: its estimate, the truth, the
    relative std and the error in std, |ln(estimate / truth)| / relative std."""
    rep = res.identifiability()
    out = []
    for c in rep["columns"]:
        if c["identifiable"]:
            true = res.layout.column(c["name"]).value(truth)
            out.append({"name": c["name"], "estimate": c["value"], "truth": true, "rel_std": c["relative_std"],
                        "sigmas": abs(math.log(c["value"] / true)) / max(c["relative_std"], 1e-300)})
    cols = {c["name"] for c in out}
    for n, a in rep["parameters"].items():
        if a["identifiable"] and n not in cols and a["std"]:
            est = res.params[n]
            rs = a["std"] / est
            out.append({"name": n, "estimate": est, "truth": truth[n], "rel_std": rs,
                        "sigmas": abs(math.log(est / truth[n])) / max(rs, 1e-300)})
    return out


def response_check(res) -> tuple[bool, float]:
    """``(undetermined, ratio)``: whether the fit's report says the records do not determine the
    response at other inputs (``identifiability.response_uncertainty``), and its predicted std rms
    over the noise rms on the report's standard validation input; undetermined too when the fit held a
    parameter at a value its records contradict (``extra["held_contradicted"]``: it says so)."""
    resp = res.identifiability().get("response")
    if resp is None:
        return False, math.nan
    return (not resp["determined"] or bool(res.extra.get("held_contradicted"))), float(resp["ratio"])


def held_columns(res) -> list[str]:
    """What the fit held besides K2 (the datasheet value given): parameters and the Fc/Fs ratio."""
    lay = res.layout
    held = [n for n in lay.fixed if n != "K2"]
    if "Fc" not in held and lay.column("Fc/Fs") is None:
        held.append(f"Fc/Fs={res.params['Fc'] / res.params['Fs']:.3g}")
    return held


def decision(res, what: str) -> str:
    """'fitted' / 'held' for a tested group, 'held*' when it was held as not excited, '-' when not decided."""
    for d in res.extra.get("decisions", []):
        if d["what"] == what:
            return ("fitted" if d["fitted"] else ("held*" if d.get("basis") == "unexcited" else "held"))
    return "-"


def val_nrmse(params, val) -> float:
    """The validation NRMSE of ``params`` on ``val``; infinite when ``validate`` calls the simulation diverged
    (it then names where, and gives no NRMSE)."""
    n = validate(params, [val])[0]["nrmse"]
    return math.inf if n is None else float(n)


def record_misfit(params, recs) -> float:
    """The noise-normalised sum of squares of ``params`` simulated from rest on the fitted records (each
    record's noise level from its second differences, as the fit weighs it; the offset at its least-squares
    value where the fit estimates one): a fit at the records' noise has about the truth's."""
    offs = [auto_offset(e) for e in recs]
    return 2.0 * sum(len(e) for e in recs) * _sim_cost(params, recs, offs) if recs else math.nan


def study_case(truth: ParameterSet, case: str, duration: float, step: float, seed: int,
               validation: float = 1.0, init: ParameterSet | None = None, noise: float = SLAVE_NOISE) -> dict:
    """Fit one case from the paper's values with only K2 given; the numbers of one table row
    (``validation``: length of the 3 Hz record [s]; ``init``: another start, e.g. the truth)."""
    recs = records(truth, case, duration, step, seed, noise)
    val = validation_record(truth, seed, validation, noise)
    floor = validate(truth, [val])[0]["nrmse"]
    t0 = time.perf_counter()
    crashed = None
    start, fix = init or paper_parameters("slave"), {"K2": truth["K2"]}
    delay = None
    try:  # the sensor delay decided by the records as telemicro-id fit does (--delay auto)
        res, delay = fit_with_delay(lambda r: fit(r, "slave", start, fix=fix), recs, "auto", "slave", start, fix=fix)
    except FitError as err:
        res, delay = err.result, getattr(err, "delay", None)
    except Exception as err:  # noqa: BLE001 -- a crash is a result of the study, reported with its case
        res, crashed = None, f"{type(err).__name__}: {err}"
    seconds = time.perf_counter() - t0
    if res is None:
        return {"case": case, "status": crashed, "success": False, "seconds": seconds, "nrmse": math.nan,
                "floor": floor, "ratio": math.nan, "stribeck": "-", "m2": "-", "held": [], "identifiable": [],
                "worst_sigma": math.nan, "meets": False, "notes": [], "params": {}}
    d = delay["samples"] if delay else 0
    nrmse = val_nrmse(res.params, delayed(val, d))
    misfit, truth_misfit = record_misfit(res.params, [delayed(r, d) for r in recs]), record_misfit(truth, recs)
    report_error = None
    try:
        errs = identifiable_errors(res, truth)
    except Exception as err:  # noqa: BLE001 -- the report itself failing is a finding of the study
        errs, report_error = [], f"identifiability report raised {type(err).__name__}: {err}"
    worst = max((e["sigmas"] for e in errs), default=0.0) if report_error is None else math.nan
    undetermined, response_ratio = response_check(res) if report_error is None else (False, math.nan)
    ratio = nrmse / floor
    return {"case": case, "status": res.status, "success": bool(res.success), "seconds": seconds,
            "iterations": res.iterations, "nrmse": nrmse, "floor": floor, "ratio": ratio,
            "stribeck": decision(res, STRIBECK), "m2": decision(res, INERTIA), "held": held_columns(res),
            "identifiable": errs, "worst_sigma": worst,
            "meets": bool(res.success and ratio <= NRMSE_RATIO_TARGET and worst <= SIGMA_TARGET),
            "notes": list(res.notes) + ([report_error] if report_error else []), "decisions": list(res.extra.get("decisions", [])), "report_error": report_error, "params": {n: res.params[n] for n in res.params},
            "poor": bool(res.extra.get("quality", {}).get("poor", False)),
            "undetermined": undetermined, "response_ratio": response_ratio,
            "misfit": misfit, "truth_misfit": truth_misfit, "delay": d}


def describe(truth: ParameterSet, v_factor: float) -> str:
    return (f"M2={truth['M2']:.3g} K2={truth['K2']:.3g} B2={truth['B2']:.3g} K'={truth['K_prime']:.3g} "
            f"s0={truth['sigma0']:.3g} s1={truth['sigma1']:.3g} s2={truth['sigma2']:.3g} Fc={truth['Fc']:.3g} "
            f"Fs={truth['Fs']:.3g} v_st={truth['v_st']:.3g} (Fc/Fs={truth['Fc'] / truth['Fs']:.2f}, "
            f"v_st={v_factor:.2g}x peak |q2dot|)")


def record_limited(r: dict) -> bool:
    """Whether a failing case's records do not carry the validation target (``--reference``): the fit
    from the truth on the same records validates above :data:`NRMSE_RATIO_TARGET` too, the fit from the
    paper's values within that factor of it, and nothing identifiable is wrong."""
    ref = r.get("reference_ratio")
    return (ref is not None and ref > NRMSE_RATIO_TARGET and r["ratio"] <= NRMSE_RATIO_TARGET * ref
            and r["worst_sigma"] <= SIGMA_TARGET)


def _carried(r: dict) -> str:
    """What a case's records carry, when the fit from the truth was run: its val/floor."""
    if r.get("reference_ratio") is None:
        return ""
    return f"; the fit from the truth {r['reference_ratio']:.2f}" + (" (beyond the records)" if record_limited(r) else "")


def print_row(i: int, r: dict) -> None:
    ident = " ".join(f"{e['name']}:{e['sigmas']:.1f}" for e in r["identifiable"]) or "(none)"
    if r.get("report_error"):
        ident = r["report_error"][:60]
    status = str(r["status"])[:26] + (" (poor)" if r.get("poor") else "") + (" (undet.)" if r.get("undetermined") else "")
    print(f"{i:>2} {r['case']:>9} {('yes' if r['meets'] else 'NO'):>5} {status:>33} "
          f"{r['seconds']:7.1f} {100 * r['nrmse']:9.4f}% {100 * r['floor']:8.4f}% {r['ratio']:7.2f} "
          f"{r['stribeck']:>8} {r['m2']:>7}  {ident}", flush=True)
    if r["held"]:
        print(f"{'':>13}held: {', '.join(r['held'])}", flush=True)
    if "misfit" in r:
        print(f"{'':>13}misfit on its records (simulated from rest): {r['misfit']:.6g}, the truth's "
              f"{r['truth_misfit']:.6g}", flush=True)
    if "reference_ratio" in r:
        print(f"{'':>13}the fit from the truth: {r['reference_status']}, val/floor {r['reference_ratio']:.3g}", flush=True)
    if "response_ratio" in r and not math.isnan(r["response_ratio"]):
        print(f"{'':>13}response at the report's validation input: predicted std {r['response_ratio']:.3g}x the noise"
              + (" -- undetermined" if r["undetermined"] else ""), flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--truths", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=2.0, help="length of the 1 Hz loop [s]")
    ap.add_argument("--step", type=float, default=0.2, help="length of the step record [s]")
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of " + ", ".join(CASES))
    ap.add_argument("--only", type=int, action="append", help="run only truth I (repeatable)")
    ap.add_argument("--verbose", action="store_true", help="print the fits' notes")
    ap.add_argument("--json", help="write every row (and the truths) to this file")
    ap.add_argument("--ratio", type=float, help="set every truth's Fc/Fs to this (a weaker or stronger drop)")
    ap.add_argument("--noise", type=float, default=SLAVE_NOISE,
                    help=f"the sensor's noise [m rms] on every record, the validation one too (default {SLAVE_NOISE:g})")
    ap.add_argument("--reference", action="store_true",
                    help="also fit each case from the truth: what its records carry, whatever the start")
    ap.add_argument("--rig", action="append", metavar="FILE",
                    help="study this slave parameter file instead of random truths (repeatable; e.g. benchmarks/rigs/*.toml; "
                         "'paper': Tables II-III)")
    ns = ap.parse_args(argv)
    cases = [c.strip() for c in ns.cases.split(",") if c.strip()]
    bad = [c for c in cases if c not in CASES]
    if bad:
        print(f"bench_convergence: --cases {','.join(bad)}: expected some of {','.join(CASES)}", file=sys.stderr)
        return 2
    if ns.rig:
        try:
            truths = [rig_truth(f) for f in ns.rig]
        except (OSError, ValueError, KeyError) as err:
            print(f"bench_convergence: --rig: {err}", file=sys.stderr)
            return 2
    else:
        rng = np.random.default_rng(ns.seed)
        n = max([ns.truths] + [i + 1 for i in ns.only or []])  # draws are sequential: --only 9 draws 0 ... 9
        truths = [stribeck_truth(rng) for _ in range(n)]
    if ns.ratio is not None:
        truths = [(t.replace(Fc=ns.ratio * t["Fs"]), vf) for t, vf in truths]
    print(f"{'#':>2} {'case':>9} {'meets':>5} {'status (poor: the fit says so)':>33} {'time[s]':>7} {'NRMSE 3Hz':>10} {'floor':>9} "
          f"{'ratio':>7} {'Stribeck':>8} {'M2':>7}  identifiable: error in sigma")
    rows = []
    for i, (truth, vf) in enumerate(truths):
        if ns.only and i not in ns.only:
            continue
        print(f"truth {i}" + (f" ({ns.rig[i]})" if ns.rig else "") + f": {describe(truth, vf)}", flush=True)
        for case in cases:
            r = study_case(truth, case, ns.duration, ns.step, seed=100 + 10 * i, noise=ns.noise)
            r.update(truth_index=i, truth={n: truth[n] for n in truth}, v_factor=vf)
            if ns.reference:
                ref = study_case(truth, case, ns.duration, ns.step, seed=100 + 10 * i, init=truth, noise=ns.noise)
                r.update(reference_ratio=ref["ratio"], reference_status=ref["status"])
            rows.append(r)
            print_row(i, r)
            if ns.verbose:
                for n in r["notes"]:
                    print(f"{'':>13}note: {n}")
    ok = sum(r["meets"] for r in rows)
    print(f"\n{ok} of {len(rows)} cases meet both targets (validation NRMSE <= {NRMSE_RATIO_TARGET}x the floor, "
          f"every identifiable estimate within {SIGMA_TARGET:g} sigma)")
    late = [r for r in rows if r.get("delay")]  # the records have none: --delay auto should find none
    print(f"  sensor delay decided (--delay auto; these records have none): 0 samples on {len(rows) - len(late)} of "
          f"{len(rows)}" + "".join(f"; {r['case']} {r['delay']} samples" for r in late))
    for case in cases:
        sub = [r for r in rows if r["case"] == case]
        if sub:
            print(f"  {case:>9}: {sum(r['meets'] for r in sub)} of {len(sub)}; NRMSE ratio <= 1.2: "
                  f"{sum(r['ratio'] <= NRMSE_RATIO_TARGET for r in sub)}; no wrong identifiable: "
                  f"{sum(r['worst_sigma'] <= SIGMA_TARGET for r in sub)}; median {np.median([r['seconds'] for r in sub]):.1f} s")
    for case in cases:
        sub = [r for r in rows if r["case"] == case]
        if sub:
            print(f"  {case:>9}: response called undetermined: {sum(r.get('undetermined', False) for r in sub)} of "
                  f"{len(sub)}; of the cases that meet: {sum(r.get('undetermined', False) for r in sub if r['meets'])} "
                  f"of {sum(r['meets'] for r in sub)}; of the converged that fail: "
                  f"{sum(r.get('undetermined', False) for r in sub if r['success'] and not r['meets'])} of "
                  f"{sum(r['success'] and not r['meets'] for r in sub)}")
    if ns.reference:
        near = [r for r in rows if r["meets"] or (r["success"] and r["ratio"] <= NRMSE_RATIO_TARGET * r["reference_ratio"]
                                                  and r["worst_sigma"] <= SIGMA_TARGET)]
        print(f"  meet, or validate within {NRMSE_RATIO_TARGET}x of the fit from the truth on the same records "
              f"(what they carry) with every identifiable within {SIGMA_TARGET:g} sigma: {len(near)} of {len(rows)}")
    silent = [r for r in rows if not r["meets"] and r["success"] and not r.get("poor") and not r.get("undetermined")]
    print(f"  failing silently (converged, not called poor nor undetermined by the fit): {len(silent)} of "
          f"{sum(not r['meets'] for r in rows)} failing"
          + "".join(f"\n    truth {r['truth_index']} {r['case']}: ratio {r['ratio']:.2f}, worst identifiable "
                    f"{r['worst_sigma']:.1f} sigma" + _carried(r) for r in silent))
    if ns.reference and silent:
        beyond = [r for r in silent if record_limited(r)]
        print(f"  of those, beyond their records (every identifiable within {SIGMA_TARGET:g} sigma, and the fit "
              f"from the truth validates above {NRMSE_RATIO_TARGET}x too, the fit from the paper's values within "
              f"{NRMSE_RATIO_TARGET}x of it): {len(beyond)}; silent where the records carry the target: "
              f"{len(silent) - len(beyond)}")
    if ns.json:
        with open(ns.json, "w") as fh:
            json.dump(rows, fh, indent=1, default=float)
    return 0 if ok == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
