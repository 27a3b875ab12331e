"""The main job of the README (``make demo``): the whole chain on the shipped data and the sim rig.

    identify -> design -> check -> simulate -> generate -> build -> run -> report

Each stage runs the same console command a lab engineer would type (printed before it runs), so
the demo is also a check that the command-line contract holds end to end.  Everything goes to
``--out`` (default ``out/demo``); ``report.json`` and ``report.png`` sum it up.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

import numpy as np
import tomli_w

from telemicro_contract.errors import SolverError
from telemicro_contract.formats import LOG_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data"
#: The design the demo deploys: Table IV with delta_v corrected (see the file's header).
DEPLOYED = DATA / "designs" / "corrected_table_iv.toml"

__all__ = ["run", "main"]


class DemoError(SolverError):
    """A stage of the demo failed; the message names the stage and the command."""


def _bin(name: str) -> str:
    exe = Path(sys.executable).with_name(name)
    return str(exe) if exe.is_file() else name


def _stage(name: str, args: list, ok=(0,), show: bool = True) -> subprocess.CompletedProcess:
    cmd = [str(a) for a in args]
    shown = " ".join([Path(cmd[0]).name] + [c.replace(str(ROOT) + "/", "") for c in cmd[1:]])
    print(f"\n[{name}] $ {shown}", flush=True)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, text=True, capture_output=True)
    out = (proc.stdout or "").rstrip()
    if out and show:
        print("\n".join("    " + line for line in out.splitlines()[-40:]))
    if proc.returncode not in ok:
        err = (proc.stderr or "").strip()
        raise DemoError(f"stage '{name}' failed (exit {proc.returncode}): {shown}\n{err}")
    print(f"    ({time.perf_counter() - t0:.1f} s)")
    return proc


def _gate(design: Path, narrowable: bool = False) -> dict:
    """Run the passivity gate on ``design`` (its JSON report, so the count does not depend on
    the table's layout) and print one line per check.  With ``narrowable``, a design that fails
    only `actuator_invertible` is not refused: the same gate run's --suggest wrote the narrower
    voltage range beside it, returned as ``"narrowed"`` (the gate runs once, not again for it)."""
    narrowed = design.with_name(design.stem + "_narrowed.toml")
    suggest = ["--suggest", narrowed] if narrowable else []
    chk = _stage("check", [_bin("telemicro-design"), "check", design, "--json", *suggest], ok=(0, 1), show=False)
    rep = json.loads(chk.stdout)
    failed = [c["id"] for c in rep["checks"] if not c["passed"]]
    if narrowable and failed and set(failed) == {"actuator_invertible"}:
        print(f"    (the fitted K_quad turns phi over inside the design's voltage range: --suggest narrowed it, "
              f"{narrowed.name})")
        return {"narrowed": narrowed}
    if narrowable:
        narrowed.unlink(missing_ok=True)  # not needed: the design passes as is, or fails for another reason
    for c in rep["checks"]:
        print(f"    {c['id']:<28} {c['equation']:<11} {c['parameters']:<11} margin {c['margin']:<12.5g} "
              f"{'yes' if c['passed'] else 'NO'}")
    if chk.returncode != 0:
        raise DemoError(f"the passivity gate refused the deployed design {design}: "
                        + "; ".join(c["message"] for c in rep["checks"] if not c["passed"]))
    return {"passed": bool(rep["passed"]), "checks": len(rep["checks"]), "failed": failed}


def _deployed_design(out: Path, master_fit: Path | None, slave_fit: Path | None) -> Path:
    """The deployed design with [master]/[slave] pointing at the fitted parameter files."""
    data = tomllib.loads(DEPLOYED.read_text())
    if master_fit is not None:
        data["master"] = {"file": str(master_fit.resolve())}
    if slave_fit is not None:
        data["slave"] = {"file": str(slave_fit.resolve())}
    target = out / "design.toml"
    header = (f"# Written by `make demo` from {DEPLOYED.relative_to(ROOT)}: the identified parameters\n"
              "# replace Tables I-III; everything else is that design.\n")
    target.write_text(header + tomli_w.dumps(data))
    return target


def _compare(out: Path, sim_dir: Path, log: Path) -> dict:
    """Rig log of the C loop against the Python closed-loop simulation of the same design.

    The two are compared cycle by cycle (the controller's time, cycle x Ts); the periods the
    loop missed (the log's ``period`` column skips them) are shown against the deadlines' time,
    so a 15 s run that ends at 14.8 s of controller time says why.
    """
    from telemicro_id.experiments import load_experiment
    from telemicro_id.figures import legend_outside, new_figure, save_figure

    rig = load_experiment(log)
    sim = np.load(sim_dir / "timeseries.npz")
    n = min(len(rig), sim["time"].shape[0])
    q2_rig = rig.measurement[:n]
    q2_sim = sim["meas_q2"][:n]
    cols = rig.columns()
    theta_key = next(c.name for c in LOG_COLUMNS if c.c_id == "COL_THETA")  # the angle as the loop read it
    period_key = next(c.name for c in LOG_COLUMNS if c.c_id == "COL_PERIOD")
    th_rig = cols[theta_key][:n]
    th_sim = sim["meas_theta"][:n]
    t = rig.time[:n]
    period = cols[period_key]
    Ts = rig.sample_time
    deadline_time = period * Ts
    missed = period - np.arange(len(period)) - period[0]
    fig, ax = new_figure(3, 1, figsize=(9, 6.5), sharex=True)
    ax[0].plot(t, np.degrees(th_sim), label="Python simulation")
    ax[0].plot(t, np.degrees(th_rig), "--", label="C loop on the sim rig")
    ax[0].set_ylabel("master angle [deg]")
    legend_outside(ax[0])
    ax[1].plot(t, q2_sim * 1e6, label="Python simulation")
    ax[1].plot(t, q2_rig * 1e6, "--", label="C loop on the sim rig")
    ax[1].set_ylabel("slave q2 [µm]")
    ax[1].set_xlabel("controller time = cycle × Ts [s] (both compared cycle by cycle)", fontsize=8)
    ax[2].plot(deadline_time, missed, color="C3", lw=0.8)
    ax[2].set_ylabel("missed periods", fontsize=9)
    ax[2].set_xlabel("deadline time = period × Ts [s]")
    ax[2].set_title(f"{len(period)} cycles over {deadline_time[-1] + Ts:.3g} s of deadlines: {int(missed[-1])} periods "
                    f"missed (skipped, not run late), so the cycles end at {rig.time[-1] + Ts:.3g} s of controller time",
                    fontsize=8)
    for a in ax:
        a.grid(alpha=0.3)
    save_figure(fig, out / "report.png", dpi=110)
    return {
        "samples_compared": int(n),
        "missed_periods": int(missed[-1]),
        "q2_max_abs_difference_m": float(np.max(np.abs(q2_rig - q2_sim))),
        "theta_max_abs_difference_rad": float(np.max(np.abs(th_rig - th_sim))),
    }


def _measured(out: Path, master_fit: Path) -> dict:
    """Identify -> check -> generate on a measured record (piezo-dbo, data/README.md), with the
    paper's slave and as a family member.

    One fit command with only the datasheet stiffness given: the records decide Fc/Fs, v_st and
    M2 (docs/real_data.md).  The paper's slave fit is reported poor -- the measured loop's even
    harmonics are beyond eqs. (5)-(6) -- and kept with --accept-poor; the family member adds the
    quadratic actuator term (docs/model_family.md).  Their parameters then go through the gate in
    place of Tables II-III and into generated C."""
    dbo = DATA / "piezo-dbo" / "piezo_dbo_model.csv"
    report = _identify_check_generate(out / "measured", "piezo_dbo.json", "measured", master_fit, dbo, [])
    report["family"] = _identify_check_generate(out / "measured" / "family", "piezo_dbo_family.json",
                                                "measured, family", master_fit, dbo, ["--asymmetry", "quadratic"])
    return report


def _identify_check_generate(out: Path, name: str, label: str, master_fit: Path, dbo: Path, extra: list) -> dict:
    """Fit ``dbo`` (1-20 s, K2 from the datasheet, ``extra`` fit options), validate on the unseen
    20-40 s, gate the deployed design with it and generate C.  phi(v) = K' v + K_quad v^2 must be
    invertible on the voltages the controller applies (eq. (5'), `actuator_invertible`): when a
    fitted K_quad turns it over inside the deployed design's range (and nothing else fails), the
    gate's own --suggest narrows the voltage range and the narrowed design is what goes on."""
    out.mkdir(parents=True, exist_ok=True)
    fit = out / name
    _stage(f"identify ({label})", [_bin("telemicro-id"), "fit", dbo, "--segment", "1:20", "--fix", "K2=3e5", *extra,
                                   "--accept-poor", "--quiet", "--out", fit])
    val = _stage(f"validate ({label})", [_bin("telemicro-id"), "validate", fit, dbo, "--score", "20:", "--json"])
    design = _deployed_design(out, master_fit, fit)
    gate = _gate(design, narrowable=True)
    narrowed = gate.pop("narrowed", None)
    if narrowed is not None:
        design = narrowed
        gate = _gate(design)
    rt = out / "rt"
    _stage(f"generate ({label})", [_bin("telemicro-runtime"), "generate", design, "--out", rt])
    doc = json.loads(fit.read_text())
    return {"parameters": {n: v["value"] for n, v in doc["parameters"].items()},
            "unseen_nrmse": json.loads(val.stdout)[0]["nrmse"], "check": gate,
            "voltage_range_narrowed": narrowed is not None,
            "generated": sorted(p.name for p in rt.iterdir())}


def run(out: Path, duration: float | None = None) -> dict:
    """Run every stage into ``out`` and return the report.

    Parameters
    ----------
    out : Path
        Output directory (replaced).
    duration : float, optional
        Scenario length [s] (default the design's).
    """
    out = Path(out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    t_start = time.perf_counter()
    report: dict = {}

    exps = sorted((DATA / "experiments").glob("*.csv"))
    _stage("data", [_bin("telemicro-id"), "show", *exps])

    exp = DATA / "experiments"
    master_fit, slave_fit = out / "master.json", out / "slave.json"
    # paper §3.2: a, k from the 24 V step, J from the datasheet (the step does not see it)
    _stage("identify", [_bin("telemicro-id"), "fit", exp / "master_step_24V.csv", "--model", "master",
                        "--fix", "J=0.35e-4", "--fix", "L_eff=0.15", "--quiet", "--out", master_fit])
    # paper §3.4: the linear part from the P-loop step and LuGre from the 1 Hz loop, jointly;
    # K2 from the datasheet (without one fixed force-scale parameter only ratios are identifiable)
    _stage("identify", [_bin("telemicro-id"), "fit", exp / "slave_step_52V.csv", exp / "slave_sine_1Hz.csv",
                        "--model", "slave", "--fix", "K2=3e5", "--quiet", "--out", slave_fit,
                        "--plot", out / "slave_fit.png"])
    val = _stage("validate", [_bin("telemicro-id"), "validate", slave_fit, exp / "slave_sine_0p5Hz.csv",
                              exp / "slave_sine_3Hz.csv", exp / "slave_sine_10Hz.csv", "--json"])
    report["identify"] = {
        "master": json.loads(master_fit.read_text())["parameters"],
        "slave": json.loads(slave_fit.read_text())["parameters"],
        "validation": json.loads(val.stdout),
    }

    design = _deployed_design(out, master_fit, slave_fit)
    report["design"] = str(design)

    paper = DATA / "designs" / "paper_table_iv.toml"
    refused = _stage("check", [_bin("telemicro-design"), "check", paper], ok=(1,))
    report["check_paper_table_iv"] = {"passed": refused.returncode == 0}
    print("    (Table IV as printed is refused: its delta_v breaks (43); the deployed design corrects it)")
    report["check"] = _gate(design)

    sim_dir = out / "sim"
    dur = [] if duration is None else ["--duration", str(duration)]
    _stage("simulate", [_bin("telemicro-design"), "simulate", design, "--out", sim_dir, *dur], ok=(0,))
    report["simulation"] = json.loads((sim_dir / "summary.json").read_text())

    rt = out / "rt"
    _stage("generate", [_bin("telemicro-runtime"), "generate", design, "--out", rt])
    _stage("build", [_bin("telemicro-runtime"), "build", rt])
    log = out / "rig_log.csv"
    summary = out / "rig_summary.json"
    run_dur = duration or report["simulation"].get("duration") or 15.0
    # The sim rig on a machine without a real-time kernel: its scheduler stalls a process for up
    # to ~0.1 s now and then (docs/runtime.md), so the demo raises the timing watchdog from the
    # design's 10 periods to 1 s.  On a rig, keep the design's bound.
    print("    (timing watchdog raised to 10000 periods = 1 s for the sim rig on this non-real-time machine)")
    _stage("run", [_bin("telemicro-runtime"), "run", rt, "--rig", "sim", "--duration", run_dur,
                   "--log", log, "--summary", summary, "--set", "missed_periods_max=10000"])
    report["run"] = json.loads(summary.read_text())

    report["measured"] = _measured(out, master_fit)

    print("\n[report]")
    report["c_vs_python"] = _compare(out, sim_dir, log)
    report["wall_seconds"] = time.perf_counter() - t_start
    (out / "report.json").write_text(json.dumps(report, indent=2, default=str) + "\n")
    r, s, c = report["run"], report["simulation"], report["c_vs_python"]
    lat = r.get("latency_us", {})
    for v in report["identify"]["validation"]:
        print(f"    identified slave on {Path(v['file']).name}: validation NRMSE {100 * v['nrmse']:.3f} %")
    m = report["measured"]
    print(f"    measured piezo-dbo loop (only K2 given): NRMSE {100 * m['unseen_nrmse']:.3f} % on the unseen 20-40 s; "
          f"its parameters in the deployed design: gate {'PASSES' if m['check']['passed'] else 'FAILS'} "
          f"{m['check']['checks']} checks; C generated")
    f = m["family"]
    print(f"    measured piezo-dbo, family member (+ quadratic actuator term): NRMSE {100 * f['unseen_nrmse']:.3f} % "
          f"on the unseen 20-40 s; gate {'PASSES' if f['check']['passed'] else 'FAILS'} {f['check']['checks']} checks"
          f"{' (voltage range narrowed by --suggest)' if f['voltage_range_narrowed'] else ''}; C generated")
    print(f"    passivity gate: Table IV as printed refused; deployed design "
          f"{'PASSES' if report['check']['passed'] else 'FAILS'} all {report['check']['checks']} checks")
    print(f"    simulation: position error rms {s.get('position_error_rms', float('nan')):.3e} m, "
          f"contact force max {s.get('contact_force_max', float('nan')):.3f} N, "
          f"controller energy max {s.get('controller_energy_max', float('nan')):.3g} J "
          f"<= bound {s.get('energy_bound', float('nan')):.3g} J")
    print(f"    C loop: {r.get('cycles')} cycles, {r.get('missed_deadlines')} missed, latency p99 "
          f"{lat.get('p99') or float('nan'):.1f} us, max {lat.get('max') or float('nan'):.1f} us, "
          f"log dropped {r.get('log_dropped')}, "
          f"safe state {r.get('safe_state')}")
    print(f"    C loop vs Python simulation: max |dq2| = {c['q2_max_abs_difference_m']:.3e} m, "
          f"max |dtheta| = {c['theta_max_abs_difference_rad']:.3e} rad over {c['samples_compared']} samples")
    print(f"    wrote {out / 'report.json'} and {out / 'report.png'} ({report['wall_seconds']:.1f} s in all)")
    return report


def main(argv=None) -> int:
    """``python -m telemicro_demo [--out DIR] [--duration S]``: exit 0, or 1 when a stage fails.

    Parameters
    ----------
    argv : sequence of str, optional
        Command-line arguments.

    Returns
    -------
    int
    """
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/demo", help="output directory (default out/demo; replaced)")
    ap.add_argument("--duration", type=float, help="scenario length [s] (default: the design's, 15 s)")
    ns = ap.parse_args(argv)
    try:
        run(Path(ns.out), ns.duration)
    except DemoError as exc:
        print(f"demo: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
