"""``telemicro-design``: controller designs, their passivity gate and closed-loop simulation.

Sub-commands
------------
``check DESIGN.toml [--json] [--suggest OUT.toml]``
    Run every passivity/stability check of :mod:`telemicro_design.passivity` with the identified
    and the believed parameters.  Prints a table (check, equation, parameters, lhs, rhs, margin,
    pass) or, with ``--json``, ``{"passed", "checks": [...], "suggestions": {...}, ...}``.
    ``--suggest OUT.toml`` writes the nearest passing design.  ``--cross-check`` adds the numerical
    LuGre cross-check (:func:`telemicro_design.lugre_passivity.cross_check`, IPOPT search for energy
    extraction) for both parameter sets; extraction found where (10) holds is a failure.

``simulate DESIGN.toml [--scenario paper] [--out DIR] [--duration S] [--no-figures] [--json]``
    Closed-loop simulation of section 9 (:mod:`telemicro_design.closed_loop`): writes
    ``DIR/timeseries.npz``, figures like Figs 6-11 and ``DIR/summary.json`` (tracking errors,
    contact force, energy audit, flywheel speeds, assumption violations, wall seconds).

``sweep STUDY.toml --out DIR [--scheduler tcp://HOST:PORT | --workers N] [--force] [--no-progress]``
    A design study (:mod:`telemicro_design.studies`): every point's gate checks with margins and
    the scenario's metrics, one table ``DIR/results.csv`` / ``results.parquet`` with provenance,
    figures; resumable (points in ``DIR/points.jsonl`` are not run again); a progress bar with an
    ETA.  Runs on a local process pool (all cores) or, with ``--scheduler`` or the environment
    variable ``TELEMICRO_SCHEDULER``, on a Dask cluster.  Exit 0 when every point ran, 1 when some
    failed (rerun to retry them), 2 on a bad study file.

``optimize DESIGN.toml --vary KEY,... --objective NAME --out BEST.toml [--robust N] [--starts N]``
    The design that minimises a tracking objective of the scenario with every gate check kept as
    a constraint (:mod:`telemicro_design.studies.optimize`); writes a design file that passes the
    gate and prints the objective before and after.  Exit 0 when the result passes the gate and
    is no worse than the start, 1 otherwise, 2 on bad input.

Exit status: 0 when every check holds, 1 when any fails, 2 on bad input (one line naming the file
and the key, the contract of :mod:`telemicro_contract.cli`); ``--suggest`` refuses an existing
file unless ``--force`` is given.  ``simulate``: 0 when the energy audit holds (generated energy <= c^2 at every
sample), 1 when it does not, 2 on bad input.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from telemicro_contract import __version__
from telemicro_contract.cli import run_command
from telemicro_contract.io import Outputs
from telemicro_contract.logs import cli_logging

from .design import DesignError, load_design, save_design

__all__ = ["main", "build_parser"]


def _cmd_check(ns) -> int:
    from .passivity import check_design

    design = load_design(ns.design)
    report = check_design(design, suggest=True)
    written = None
    if ns.suggest:
        if report.corrected is None:
            target = design
            note = "passes every check as is"
        else:
            target = report.corrected
            note = "; ".join(f"{k}: {s['current']} -> {s['suggested']}"
                             for k, s in report.suggestions.items() if s.get("suggested") is not None)
        Outputs([ns.suggest], force=ns.force)  # an earlier suggestion is not silently replaced
        written = save_design(target, ns.suggest, header=(
            f"written by telemicro-design check --suggest from {design.path}\n"
            f"changes: {note}"))
    cross, contradiction = None, False
    if ns.cross_check:
        from .lugre_passivity import cross_check

        cross = {}
        for label, bel in (("identified", False), ("believed", True)):
            cross[label] = cross_check(design.parameters(bel), ns.cross_check_vmax,
                                       ns.cross_check_horizon)
            cross[label]["lugre_passivity_holds"] = report.get("lugre_passivity", label).passed
            contradiction |= cross[label]["extracts"] and cross[label]["lugre_passivity_holds"]
    if ns.json:
        out = report.to_dict()
        if written:
            out["suggested_design"] = str(written)
        if cross is not None:
            out["cross_check"] = cross
            out["passed"] = out["passed"] and not contradiction
        print(json.dumps(out, indent=2))
    else:
        print(report.format_table())
        for label, c in (cross or {}).items():
            print(f"LuGre cross-check ({label}): rho = {c['rho']:.6g} N s/m, largest extraction found "
                  f"{c['energy']:.4g} J over |q'| <= {c['v_max']:.4g} m/s, T = {c['horizon']:.4g} s"
                  f" -> {c['verdict'].upper() if c['extracts'] else c['verdict']}"
                  + (f" (some state dissipates less than nothing from |q'| = {c['v_negative']:.4g} m/s; searched "
                     + ", ".join(f"{v:.4g}" for v, _ in c["tried"]) + " m/s)" if c["verdict"] == "inconclusive" else "")
                  + ("  CONTRADICTS (10)" if c["extracts"] and c["lugre_passivity_holds"] else ""))
        if written:
            print(f"wrote {written}")
    return 0 if report.passed and not contradiction else 1


def _cmd_simulate(ns) -> int:
    from .closed_loop import SCENARIOS, save_run, simulate

    if ns.scenario not in SCENARIOS:
        raise DesignError(f"--scenario {ns.scenario!r} is unknown: choose one of {list(SCENARIOS)} "
                          "(its parameters are the design's [scenario] section)")
    design = load_design(ns.design)
    out = Path(ns.out) if ns.out else Path("out") / "simulate" / design.name
    summary = save_run(simulate(design, duration=ns.duration), out, figures=not ns.no_figures, force=True)
    if ns.json:
        print(json.dumps(summary, indent=2))
    else:
        um = 1e6
        print(f"{design.name}: {summary['duration']:g} s, {summary['samples']} samples, "
              f"{summary['wall_seconds']:.2f} s wall")
        print(f"  position error rms {summary['position_error_rms'] * um:.3f} µm, "
              f"max {summary['position_error_max'] * um:.3f} µm")
        fe = summary["force_error_rms"]
        print(f"  contact force max {summary['contact_force_max']:.3f} N, force error rms "
              + ("(no contact)" if fe is None else f"{fe:.4f} N"))
        print(f"  generated energy max {summary['controller_energy_max']:.4g} J <= bound "
              f"{summary['energy_bound']:.4g} J: {summary['controller_energy_max'] <= summary['energy_bound']}")
        print("  flywheel min speed " + ", ".join(f"{k} {v:.4g}" for k, v in summary["flywheel_min_speed"].items()))
        for v in summary["assumption_violations"]:
            print(f"  assumption broken: {v['assumption']} {v['equation']}: worst {v['worst']:.4g} "
                  f"against {v['bound']:.4g} (first at {v['first_time']:.4f} s)")
        print(f"wrote {out}/summary.json")
    return 0 if summary["controller_energy_max"] <= summary["energy_bound"] else 1


def _cmd_sweep(ns) -> int:
    from telemicro_contract.executors import get_executor

    from .studies import load_study, run_sweep
    from .studies.sweep import check_sweep

    study = load_study(ns.study)
    progress = sys.stderr.isatty() if ns.progress is None else ns.progress
    with get_executor(ns.scheduler, ns.workers) as ex:
        print(f"{study.path}: {len(study.points)} points ({study.method}, axes {', '.join(study.keys)}) on "
              f"{ex.name} with {ex.workers} worker(s)", flush=True)
        try:
            res = run_sweep(study, ns.out, ex, force=ns.force, progress=progress, figures=not ns.no_figures)
        except KeyboardInterrupt:
            print(f"interrupted: the finished points are in {ns.out}/points.jsonl; rerun the same command "
                  "to resume", file=sys.stderr)
            return 130
    rows = res.rows
    ok = [r for r in rows if r["gate_passed"]]
    print(f"{len(rows)} of {len(study.points)} points in the table ({res.ran} run now, "
          f"{len(rows) - res.ran} resumed); {len(ok)} pass the gate")
    sim = [r for r in ok if r.get("status") == "ok"]
    if sim:
        best = min(sim, key=lambda r: r["position_error_rms"])
        print(f"best passing position error rms {best['position_error_rms'] * 1e6:.4g} um at point "
              f"{best['point']}: " + ", ".join(f"{k} = {best[k]:.6g}" for k in study.keys))
    print("wrote " + ", ".join(str(p) for p in res.files))
    check_sweep(res)
    return 0


def _cmd_optimize(ns) -> int:
    from telemicro_contract.executors import get_executor

    from .passivity import check_design
    from .studies.optimize import optimize_design

    design = load_design(ns.design)
    Outputs([ns.out], force=ns.force)  # an earlier result is not silently replaced
    if ns.duration is not None and not ns.duration > 0:
        raise DesignError(f"--duration {ns.duration}: must be > 0 s")
    with get_executor(ns.scheduler, ns.workers if ns.starts > 1 else (ns.workers or 1)) as ex:
        res = optimize_design(design, ns.vary.split(","), ns.objective, robust=ns.robust, spread=ns.spread,
                              seed=ns.seed, executor=ex, max_evals=ns.max_evals, range_factor=ns.range,
                              duration=ns.duration, starts=ns.starts, verbose=ns.verbose)
    report = check_design(res.design, suggest=False)
    changes = "; ".join(f"{k}: {a:.6g} -> {b:.6g}" for k, (a, b) in res.values.items())
    header = (f"written by telemicro-design optimize from {design.path}\n"
              f"objective {ns.objective}{f' (mean over {ns.robust} believed samples)' if ns.robust else ''}: "
              f"{res.start_objective:.6g} -> {res.objective:.6g} ({res.improvement:.3g}x); {res.method}, "
              f"{res.evaluations} evaluations\nchanged: {changes}\ntightest check: {res.tightest}")
    written = save_design(res.design, ns.out, header=header)
    out = {"objective": ns.objective, "start_objective": res.start_objective, "objective_value": res.objective,
           "improvement": res.improvement, "start_passes_gate": res.start_passes, "passes_gate": report.passed,
           "values": res.values, "evaluations": res.evaluations, "method": res.method, "message": res.message,
           "tightest": res.tightest, "design": str(written)}
    if ns.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"{design.name}: {ns.objective} {res.start_objective:.6g} (start{'' if res.start_passes else ', fails the gate'})"
              f" -> {res.objective:.6g} ({res.improvement:.3g}x better) after {res.evaluations} evaluations ({res.method})")
        for k, (a, b) in res.values.items():
            print(f"  {k}: {a:.6g} -> {b:.6g}")
        print(f"  gate: {'passes every check' if report.passed else 'FAILS'}; tightest {res.tightest}")
        print(f"wrote {written}")
    return 0 if report.passed and res.objective <= res.start_objective else 1



DESCRIPTION = """\
Controller designs (TOML), their passivity gate and the closed-loop simulation of section 9.

commands:
  check DESIGN.toml      run every passivity and stability check with the identified and the
                         believed parameters; --suggest writes the nearest passing design
  simulate DESIGN.toml   the controller on the true plant with the scenario's operator and wall:
                         time series, figures like Figs 6-11 and summary.json
  sweep STUDY.toml       a design study: the gate and the scenario over grids, Latin hypercubes or
                         Monte Carlo draws, on a local pool or a Dask cluster (resumable)
  optimize DESIGN.toml   the best tracking design with every gate check kept as a constraint

Exit status: check 0 when every check holds, 1 when any fails; simulate 0 when the energy audit
holds (generated energy <= c^2), 1 when it does not; 2 on bad input (one line naming the file
and the key). Run "telemicro-design COMMAND --help" for a command's options.
"""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser; sub-commands are sub-parsers with ``func`` set to their handler.

    Returns
    -------
    argparse.ArgumentParser
    """
    ap = argparse.ArgumentParser(prog="telemicro-design", description=DESCRIPTION,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--quiet", "-q", action="store_true", help="only warnings and errors on stderr")

    c = sub.add_parser("check", parents=[common], help="passivity gate: run every check on a design file",
                       description="Check a design (TOML) against the paper's passivity and "
                                   "stability conditions. Exit 0: all hold, 1: some fail, 2: bad input.")
    c.add_argument("design", help="design file, e.g. data/designs/paper_table_iv.toml")
    c.add_argument("--json", action="store_true", help="print the report as JSON")
    c.add_argument("--suggest", metavar="OUT.toml",
                   help="write the nearest passing design (suggested values applied) to OUT.toml")
    c.add_argument("--force", action="store_true", help="replace an existing --suggest file")
    c.add_argument("--cross-check", action="store_true",
                   help="also search numerically (IPOPT) for LuGre energy extraction, both parameter sets")
    c.add_argument("--cross-check-vmax", type=float, default=None, metavar="V",
                   help="velocity bound of the cross-check [m/s] (default 20 v_st)")
    c.add_argument("--cross-check-horizon", type=float, default=None, metavar="T",
                   help="horizon of the cross-check [s] (default 20 Fs/(sigma0 v_st))")
    c.set_defaults(func=_cmd_check)

    s = sub.add_parser("simulate", parents=[common], help="closed-loop simulation of section 9 on a design file",
                       description="Simulate the design's controller on the true plant with the "
                                   "operator and the wall of its [scenario]. Exit 0: energy audit "
                                   "holds, 1: it does not, 2: bad input.")
    s.add_argument("design", help="design file, e.g. data/designs/paper_table_iv.toml")
    s.add_argument("--scenario", default="paper", help="scenario (only 'paper': the design's [scenario])")
    s.add_argument("--out", metavar="DIR", help="output directory (default out/simulate/DESIGN)")
    s.add_argument("--duration", type=float, default=None, help="seconds (default: scenario duration)")
    s.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    s.add_argument("--json", action="store_true", help="print summary.json")
    s.set_defaults(func=_cmd_simulate)

    w = sub.add_parser("sweep", parents=[common], help="design study: gate and scenario over grids / LHS / Monte Carlo",
                       description="Run a study file (docs/studies.md): per point the gate's checks with "
                                   "margins and the scenario's metrics; one table (CSV, Parquet), figures; "
                                   "resumable. Exit 0: all points ran, 1: some failed, 2: bad input.")
    w.add_argument("study", help="study file (TOML), e.g. data/studies/gains.toml")
    w.add_argument("--out", required=True, metavar="DIR", help="output directory (resumed when it holds this study)")
    w.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run on this Dask scheduler (default: $TELEMICRO_SCHEDULER, else a local pool)")
    w.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes (default: every core; 1: in this process)")
    w.add_argument("--force", action="store_true", help="replace the results of another study in DIR")
    w.add_argument("--progress", dest="progress", action="store_true", default=None,
                   help="progress bar with ETA on stderr (default: when stderr is a terminal)")
    w.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    w.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    w.set_defaults(func=_cmd_sweep)

    o = sub.add_parser("optimize", parents=[common], help="best tracking design with every gate check kept (COBYQA)",
                       description="Minimise a tracking objective of the design's scenario over the --vary keys "
                                   "with every gate check as a constraint; write the best design that passes "
                                   "the gate. Exit 0: written and no worse than the start, 1: not, 2: bad input.")
    o.add_argument("design", help="start design, e.g. data/designs/paper_table_iv.toml")
    o.add_argument("--vary", required=True, metavar="KEY,...", help="design keys, e.g. Kp,Kv,delta_v or flywheels.E1.f_o")
    o.add_argument("--objective", default="position_error_rms",
                   help="position_error_rms (default), position_error_max, force_error_rms or tracking")
    o.add_argument("--out", required=True, metavar="BEST.toml", help="the optimised design file")
    o.add_argument("--force", action="store_true", help="replace an existing --out")
    o.add_argument("--robust", type=int, default=0, metavar="N",
                   help="mean objective over N believed-parameter samples, every check with each")
    o.add_argument("--spread", type=float, default=0.3, help="log-normal spread of the samples (default 0.3)")
    o.add_argument("--seed", type=int, default=0, help="seed of the samples")
    o.add_argument("--max-evals", type=int, default=120, help="objective evaluations at most (default 120)")
    o.add_argument("--range", type=float, default=10.0, metavar="FACTOR",
                   help="each value within [start/FACTOR, start*FACTOR] (default 10)")
    o.add_argument("--duration", type=float, default=None, metavar="S",
                   help="seconds of the scenario per run (default: the design's; the file keeps its own)")
    o.add_argument("--starts", type=int, default=1, metavar="N",
                   help="local searches: from the design and N-1 Latin-hypercube points of the box (default 1)")
    o.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run the local searches on this Dask scheduler")
    o.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes for --starts (default: every core)")
    o.add_argument("--verbose", action="store_true", help="one line per evaluation")
    o.add_argument("--json", action="store_true", help="print the result as JSON")
    o.set_defaults(func=_cmd_optimize)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point; returns the exit status (module docstring).

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
    """
    ns = build_parser().parse_args(argv)
    with cli_logging("telemicro-design", ns.command, ns.quiet):
        return run_command("telemicro-design", ns.command, ns.func, ns)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
