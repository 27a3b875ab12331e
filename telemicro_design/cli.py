"""``telemicro-design``: controller designs, their passivity gate and (later) closed-loop simulation.

Sub-commands
------------
``check DESIGN.toml [--json] [--suggest OUT.toml]``
    Run every passivity/stability check of :mod:`telemicro_design.passivity` with the identified
    and the believed parameters.  Prints a table (check, equation, parameters, lhs, rhs, margin,
    pass) or, with ``--json``, ``{"passed", "checks": [...], "suggestions": {...}, ...}``.
    ``--suggest OUT.toml`` writes the nearest passing design.

Exit status: 0 when every check holds, 1 when any fails, 2 on bad input (the message names the
file and the key).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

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
        written = save_design(target, ns.suggest, header=(
            f"written by telemicro-design check --suggest from {design.path}\n"
            f"changes: {note}"))
    if ns.json:
        out = report.to_dict()
        if written:
            out["suggested_design"] = str(written)
        print(json.dumps(out, indent=2))
    else:
        print(report.format_table())
        if written:
            print(f"wrote {written}")
    return 0 if report.passed else 1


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
    c.set_defaults(func=_cmd_check)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point; returns the exit status."""
    ap = build_parser()
    ns = ap.parse_args(argv)
    try:
        return ns.func(ns)
    except (DesignError, ValueError) as exc:
        print(f"telemicro-design {ns.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
