"""``telemicro-id``: logged experiments and the models behind them.

Sub-commands
------------
``synth``       write synthetic experiments from a parameter set (the rig simulator)
``import-dbo``  convert the measured piezo-dbo data set into experiment files
``show``        validate experiment files and print what they hold (``--json`` for JSON)

Exit status: 0 on success, 2 on bad input (the message names the file and the problem).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .experiments import ExperimentError, load_experiment, save_experiment
from .parameters import ParameterError, load_parameters, paper_parameters
from . import synth as _synth

__all__ = ["main"]


def _params(arg: str | None, model: str):
    if arg in (None, "paper"):
        return paper_parameters(model)
    return load_parameters(arg, model)


def _cmd_synth(ns) -> int:
    if ns.kind == "paper-set":
        files = _synth.synth_paper_set(ns.out, _params(ns.master, "master"),
                                       _params(ns.slave, "slave"), seed=ns.seed)
    else:
        common = dict(Ts=ns.sample_time, seed=ns.seed)
        if ns.kind == "master_step":
            exp = _synth.synth_master_step(_params(ns.master, "master"), voltage=ns.amplitude or 24.0,
                                           duration=ns.duration or 0.2, **common)
        elif ns.kind == "slave_step":
            exp = _synth.synth_slave_step(_params(ns.slave, "slave"), reference=ns.amplitude or 52.0,
                                          duration=ns.duration or 0.2, noise=ns.noise,
                                          cutoff=ns.lowpass, **common)
        else:
            exp = _synth.synth_slave_sine(_params(ns.slave, "slave"), amplitude=ns.amplitude or 10.0,
                                          frequency=ns.frequency, duration=ns.duration,
                                          noise=ns.noise, cutoff=ns.lowpass, **common)
        out = Path(ns.out)
        target = out / f"{exp.name}.csv" if out.suffix == "" else out
        files = [save_experiment(exp, target)]
    for f in files:
        print(f"wrote {f}")
    return 0


def _cmd_import_dbo(ns) -> int:
    from .dbo import convert_dbo

    for f in convert_dbo(ns.src, ns.out):
        print(f"wrote {f}")
    return 0


def _summary(exp) -> dict:
    y = exp.measurement
    return {
        "file": str(exp.path), "kind": exp.kind, "model": exp.model, "samples": len(exp),
        "sample_time": exp.sample_time, "duration": exp.duration,
        "voltage_range": [float(exp.voltage.min()), float(exp.voltage.max())],
        f"{exp.measurement_name}_range": [float(y.min()), float(y.max())],
        "synthetic": bool(exp.metadata.get("synthetic", False)),
    }


def _cmd_show(ns) -> int:
    rows = [_summary(load_experiment(f)) for f in ns.files]
    if ns.json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            meas = [k for k in r if k.endswith("_range") and k != "voltage_range"][0]
            print(f"{r['file']}: {r['kind']} ({r['model']}), {r['samples']} samples at "
                  f"{1 / r['sample_time']:g} Hz, {r['duration']:g} s, voltage "
                  f"{r['voltage_range'][0]:.4g}..{r['voltage_range'][1]:.4g} V, {meas[:-6]} "
                  f"{r[meas][0]:.4g}..{r[meas][1]:.4g}{' (synthetic)' if r['synthetic'] else ''}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="telemicro-id", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)

    s = sub.add_parser("synth", help="write synthetic experiments (rig simulator)")
    s.add_argument("kind", choices=["master_step", "slave_step", "slave_sine", "paper-set"],
                   help="experiment to make; 'paper-set' writes all of the paper's (§3) plus validation sines")
    s.add_argument("--master", help="master parameter file (.toml/.json) or 'paper' (Table I)")
    s.add_argument("--slave", help="slave parameter file (.toml/.json) or 'paper' (Tables II-III)")
    s.add_argument("--amplitude", type=float, help="step voltage / sine amplitude [V]")
    s.add_argument("--frequency", type=float, default=1.0, help="sine frequency [Hz] (default 1)")
    s.add_argument("--duration", type=float, help="record length [s]")
    s.add_argument("--sample-time", type=float, default=1e-4, help="Ts [s] (default 1e-4)")
    s.add_argument("--noise", type=float, default=_synth.SLAVE_NOISE, help="slave sensor noise [m rms]")
    s.add_argument("--lowpass", type=float, help="slave sensor low-pass cut-off [Hz] (default none)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", required=True, help="output file NAME.csv or directory")
    s.set_defaults(func=_cmd_synth)

    d = sub.add_parser("import-dbo", help="convert the measured piezo-dbo data set")
    d.add_argument("src", help="directory with Model_Vi_Do.dat and Test_Vi_Do_Di.dat")
    d.add_argument("--out", required=True, help="output directory")
    d.set_defaults(func=_cmd_import_dbo)

    w = sub.add_parser("show", help="validate experiment files and summarise them")
    w.add_argument("files", nargs="+")
    w.add_argument("--json", action="store_true", help="print JSON")
    w.set_defaults(func=_cmd_show)
    return ap


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    try:
        return ns.func(ns)
    except (ExperimentError, ParameterError) as exc:
        print(f"telemicro-id: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
