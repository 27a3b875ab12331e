"""``telemicro-design``: controller designs, their passivity gate and (later) closed-loop simulation.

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

from telemicro_contract.cli import run_command
from telemicro_contract.io import Outputs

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
                  f" -> {'EXTRACTS' if c['extracts'] else 'none'}"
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
        print(f"  position error rms {summary['position_error_rms'] * um:.3f} um, "
              f"max {summary['position_error_max'] * um:.3f} um")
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


def build_parser() -> argparse.ArgumentParser:
    """The argument parser; sub-commands are sub-parsers with ``func`` set to their handler."""
    ap = argparse.ArgumentParser(prog="telemicro-design", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)

    c = sub.add_parser("check", help="passivity gate: run every check on a design file",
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

    s = sub.add_parser("simulate", help="closed-loop simulation of section 9 on a design file",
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
    return run_command("telemicro-design", ns.command, ns.func, ns)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
