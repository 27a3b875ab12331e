"""``telemicro-id``: logged experiments and the models behind them.

Sub-commands
------------
``synth``       write synthetic experiments from a parameter set (the rig simulator)
``import-dbo``  convert the measured piezo-dbo data set into experiment files
``show``        validate experiment files and print what they hold (``--json`` for JSON)
``fit``         identify master or slave parameters from experiment files (IPOPT output-error fit)
``validate``    simulate a parameter file open loop on experiment files and print the NRMSE
``compare``     several parameter files side by side on experiment files (NRMSE, fit %, AIC/BIC, floors)
``export``      the linearised model and the parameters of a parameter file as MATLAB data

Exit status: 0 on success, 2 on bad input (one line naming the file or field and the fix, the
contract of :mod:`telemicro_contract.cli`), 1 when a fit does not converge (the best point is
printed and written to OUT.failed.json; OUT itself is left as it was).  ``fit`` refuses an
existing ``--out`` or ``--plot`` unless ``--force`` is given, and writes both only when the whole
command succeeded.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from telemicro_contract import __version__
from telemicro_contract.cli import run_command
from telemicro_contract.formats import COLUMN_QUANTITY, KINDS, UNITS
from telemicro_contract.io import Outputs
from telemicro_contract.logs import LogStream, cli_logging

from .experiments import ExperimentError, load_experiment, save_experiment, si_format
from .parameters import ParameterError, load_parameters, paper_parameters
from . import synth as _synth

__all__ = ["main"]


def _params(arg: str | None, model: str):
    if arg in (None, "paper"):
        return paper_parameters(model)
    return load_parameters(arg, model)


def _cmd_synth(ns) -> int:
    out = Path(ns.out)
    if ns.kind == "paper-set":
        exps = _synth.paper_set(_params(ns.master, "master"), _params(ns.slave, "slave"), seed=ns.seed)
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
        from .delay import check_delay, parse_delay

        d = parse_delay(ns.delay, auto=False)
        if d:
            check_delay(d, [exp])  # the fit's own messages: >= 0, shorter than the record
            exp = _synth.delay_output(exp, d)
        exps = [exp]
    if ns.kind == "paper-set" or out.suffix == "":  # a folder: one file per experiment, named after it
        out.mkdir(parents=True, exist_ok=True)
        targets = [out / f"{e.name}.csv" for e in exps]
    else:
        targets = [out]
    sidecars = [t.with_suffix(".json") for t in targets if t.suffix == ".csv"]
    Outputs(targets + sidecars, force=ns.force)  # refuses to overwrite a record (measured, perhaps) or a .json beside it
    for e, t in zip(exps, targets):
        print(f"wrote {save_experiment(e, t)}")  # itself atomic: the record and its sidecar, or neither
    return 0


def _cmd_import_dbo(ns) -> int:
    from .dbo import convert_dbo

    for f in convert_dbo(ns.src, ns.out):
        print(f"wrote {f}")
    return 0


def _pairs(items, flag: str, example: str) -> dict:
    out = {}
    for it in items or []:
        name, sep, val = it.partition("=")
        if not sep or not name.strip() or not val.strip():
            raise ExperimentError(f"{flag} {it!r}: expected NAME=VALUE, e.g. {flag} {example}")
        if name.strip() in out and out[name.strip()] != val.strip():
            raise ExperimentError(f"{flag} {name.strip()} given twice ({out[name.strip()]!r}, {val.strip()!r}): give one")
        out[name.strip()] = val.strip()
    return out


def _load(ns) -> list:
    """The experiment files of a command, with its --column/--unit/--kind; refuses implausible
    records unless --accept-implausible (where the command has it)."""
    columns = _pairs(ns.column, "--column", "position=x_um")
    units = _pairs(ns.unit, "--unit", "position=um")
    exps = [load_experiment(f, columns=columns, units=units, kind=ns.kind) for f in ns.files]
    if not getattr(ns, "accept_implausible", True):
        for e in exps:
            if e.implausible:
                raise ExperimentError(f"{e.path}: {e.implausible[0]}" + (f" (and {len(e.implausible) - 1} more "
                                      "finding(s), see telemicro-id show)" if len(e.implausible) > 1 else "")
                                      + "; fix the record or its units, or pass --accept-implausible if the record is right")
    return exps


def _ranges(exp) -> dict:
    cols = {"voltage": (exp.voltage, "V"), exp.measurement_name: (exp.measurement,
                                                                  "m" if exp.model == "slave" else "rad")}
    if exp.force is not None:
        cols["force"] = (exp.force, "N")
    return {n: [float(c.min()), float(c.max()), u] for n, (c, u) in cols.items()}


def _summary(exp) -> dict:
    return {
        "file": str(exp.path), "kind": exp.kind, "model": exp.model, "samples": len(exp),
        "sample_time": exp.sample_time, "duration": exp.duration,
        "voltage_range": [float(exp.voltage.min()), float(exp.voltage.max())],
        f"{exp.measurement_name}_range": [float(exp.measurement.min()), float(exp.measurement.max())],
        "synthetic": bool(exp.metadata.get("synthetic", False)),
        "columns": {n: {"column": s.column, "unit": s.unit, "factor_to_si": s.factor, "unit_from": s.given or "SI"}
                    for n, s in exp.sources.items()},
        "further_columns": {n: exp.extra_units.get(n) for n in exp.extra},
        "implausible": list(exp.implausible),
    }


def _show_text(exp) -> list[str]:
    lines = [f"{exp.path}: {exp.kind} ({exp.model}), {len(exp)} samples at {si_format(1 / exp.sample_time, 'Hz')} "
             f"(Ts {si_format(exp.sample_time, 's')}), {exp.duration:g} s"
             + (" (synthetic)" if exp.metadata.get("synthetic") else "")]
    for name, src in exp.sources.items():
        scale = "" if src.factor == 1.0 else f" x {src.factor:g}"
        origin = {"sidecar": "sidecar", "option": "--unit", "file": "file"}.get(src.given, "no unit given: SI")
        lines.append(f"  {name:<10} <- '{src.column}' [{src.unit or '-'}]{scale} ({origin})")
    if exp.extra:
        lines.append("  further columns, as logged: " + ", ".join(
            f"{n} [{exp.extra_units[n]}]" if n in exp.extra_units else n for n in exp.extra))
    lines.append("  in SI: " + "; ".join(f"{n} {si_format(lo, u)} ... {si_format(hi, u)}"
                                          for n, (lo, hi, u) in _ranges(exp).items()))
    return lines


def _cmd_show(ns) -> int:
    exps = _load(ns)
    if ns.json:
        print(json.dumps([_summary(e) for e in exps], indent=2))
    else:
        for e in exps:
            print("\n".join(_show_text(e)))
    return 0


def _fixes(items) -> dict:
    out = {}
    for it in items or []:
        name, sep, val = it.partition("=")
        if not sep:
            raise ParameterError(f"--fix {it!r}: expected NAME=VALUE, e.g. --fix K2=3e5")
        try:
            out[name.strip()] = float(val)
        except ValueError:
            raise ParameterError(f"--fix {it!r}: {val!r} is not a number") from None
    return out


def _bounds(items) -> dict:
    out = {}
    for it in items or []:
        name, sep, rng = it.partition("=")
        lo, sep2, hi = rng.partition(":")
        if not sep or not sep2:
            raise ParameterError(f"--bound {it!r}: expected NAME=LOWER:UPPER (either may be empty)")
        try:
            out[name.strip()] = (float(lo) if lo else None, float(hi) if hi else None)
        except ValueError:
            raise ParameterError(f"--bound {it!r}: LOWER and UPPER must be numbers") from None
    return out


def _priors(items) -> dict:
    """``--prior NAME=MEAN:STD`` (repeatable): a datasheet value with its uncertainty."""
    out = {}
    for it in items or []:
        name, sep, rng = it.partition("=")
        mean, sep2, std = rng.partition(":")
        if not sep or not sep2:
            raise ParameterError(f"--prior {it!r}: expected NAME=MEAN:STD, e.g. --prior M2=2.17:0.4")
        try:
            out[name.strip()] = (float(mean), float(std))
        except ValueError:
            raise ParameterError(f"--prior {it!r}: MEAN and STD must be numbers") from None
    return out


def _window(arg, flag):
    if not arg:
        return None
    a, sep, b = arg.partition(":")
    try:
        return (float(a) if a else -float("inf"), float(b) if b else float("inf"))
    except ValueError:
        raise ParameterError(f"{flag} {arg!r}: expected START:STOP in seconds (either may be empty)") from None


def _rescale_arg(arg: str, model: str) -> tuple[str, float]:
    from .estimation import SLAVE_FORCE_SCALE

    name, sep, val = arg.partition("=")
    try:
        value = float(val) if sep else float("nan")
    except ValueError:
        value = float("nan")
    if not value > 0:
        raise ParameterError(f"--rescale {arg!r}: expected NAME=VALUE with VALUE > 0, e.g. --rescale K2=3e5")
    if model != "slave" or name.strip() not in SLAVE_FORCE_SCALE:
        raise ParameterError(f"--rescale {arg!r}: applies to a slave force-scale parameter, one of "
                             f"{list(SLAVE_FORCE_SCALE)}")
    return name.strip(), value


def _figure_format(path: str) -> None:
    """Refuse, before any work, a figure file whose format matplotlib cannot write."""
    from matplotlib.figure import Figure

    fmt = Path(path).suffix.lstrip(".").lower()
    formats = Figure().canvas.get_supported_filetypes()
    if fmt not in formats:
        raise ParameterError(f"--plot {path}: matplotlib cannot write '.{fmt}': name the figure NAME.png "
                             f"(or one of {', '.join('.' + f for f in sorted(formats))})")


def _cmd_fit(ns) -> int:
    from .delay import check_delay, fit_with_delay, parse_delay
    from .estimation import FitError, fit
    from .identifiability import analyse
    from .parameters import master_physical
    from .recipes import fit_report, format_table, write_report

    exps = _load(ns)
    win = _window(ns.segment, "--segment")
    if win:
        exps = [e.segment(*win) for e in exps]
    model = ns.model or _model_of(exps)
    wrong = [e for e in exps if e.model != model]
    if wrong:
        raise ExperimentError(f"{wrong[0].path}: a {wrong[0].kind} experiment belongs to the {wrong[0].model} "
                              f"model, not to --model {model}")
    init = _params(ns.init, model)
    out = Path(ns.out)
    if out.suffix != ".json":
        raise ParameterError(f"--out {out}: a fit writes JSON, name the file NAME.json")
    for f in ns.files:  # --force replaces an earlier result, never what describes a record being read
        if out.resolve() == Path(f).with_suffix(".json").resolve():
            raise ParameterError(f"--out {out}: that is the sidecar of {f} (its kind, sample time, units), which "
                                 f"the fit reads; name the fit another file, e.g. --out {out.stem}_fit.json")
    if ns.plot:
        _figure_format(ns.plot)
    outputs = Outputs([out, ns.plot], force=ns.force)  # refuse an earlier result before fitting
    offset = {"auto": "auto", "yes": True, "no": False}[ns.offset]
    stream = LogStream(logging.getLogger("telemicro_id.estimation"))  # progress: stderr unless --quiet
    kw = dict(fix=_fixes(ns.fix), bounds=_bounds(ns.bound), offset=offset, passive=ns.passive,
              stribeck=ns.stribeck, hessian=ns.hessian, max_iter=ns.max_iter, start=ns.start,
              priors=_priors(ns.prior), structure=ns.structure, bias=ns.bias)
    if model == "master":
        kw.pop("structure")
    rescale_to = _rescale_arg(ns.rescale, model) if ns.rescale else None
    if ns.starts < 1:
        raise ParameterError(f"--starts {ns.starts}: need at least 1 start")
    if ns.starts > 1 and model != "slave":
        raise ParameterError("--starts spreads LuGre start values: it needs --model slave")
    member = _member_options(ns, model)
    d = parse_delay(ns.delay)
    if d != "auto":
        check_delay(d, exps)  # before any work

    def run(records):
        if member is not None:
            return _fit_member(records, init, member, stream, kw, ns.max_iter)
        if ns.starts > 1:
            from .multistart import multistart_fit

            return multistart_fit(records, init, ns.starts, stream=stream, timeout=ns.start_timeout, **kw)[0]
        return fit(records, model, init, stream=stream, **kw)

    try:
        res, delay = fit_with_delay(run, exps, d, model, init, fix=kw["fix"], bounds=kw["bounds"], offset=offset,
                                    stribeck=ns.stribeck, priors=kw["priors"])
    except FitError as exc:
        best, delay = exc.result, getattr(exc, "delay", None)
        print(f"telemicro-id: fit did not converge: {exc}", file=sys.stderr)
        if best is not None:
            print("best point found:", file=sys.stderr)
            for n in best.params.names:
                print(f"  {n:<10} {best.params[n]:.6g}", file=sys.stderr)
            failed = out.with_name(out.stem + ".failed.json")
            write_report({"model": best.model,
                          "parameters": {n: {"value": best.params[n]} for n in best.params.names},
                          "solver": {"status": best.status, "success": False, "iterations": best.iterations,
                                     "seconds": best.seconds, "stages": best.stages},
                          "notes": best.notes, "delay": delay}, failed)
            print(f"best point written to {failed} ({out} left unchanged)", file=sys.stderr)
        return 1
    rep = analyse(res)
    quality = res.extra.get("quality", {})
    if quality.get("poor") and not ns.accept_poor:
        poor = out.with_name(out.stem + ".poor.json")
        write_report(dict(fit_report(res, rep, [f"{f}[{ns.segment}]" if win else f for f in ns.files]),
                          delay=delay), poor)
        for n in res.notes:
            print(f"note: {n}", file=sys.stderr)
        print(f"telemicro-id: poor fit: {quality['reason']}.\nnext: {quality['next']}.\n"
              f"the fit is written to {poor} ({out} left unchanged); --accept-poor writes it to {out}",
              file=sys.stderr)
        return 1
    if ns.rescale:
        from .multistart import rescale

        rescale(res, rep, *rescale_to)
    if model == "master":
        rep["derived"] = master_physical(res.params)
    report = dict(fit_report(res, rep, [f"{f}[{ns.segment}]" if win else f for f in ns.files]), delay=delay)
    with outputs:  # both files, or (when a step fails) neither
        write_report(report, outputs.path(out))
        if ns.plot:
            from .fitplots import plot_fit, save_figure

            save_figure(plot_fit(res), outputs.path(ns.plot))
    if ns.json:
        print(json.dumps(report, indent=2))
        return 0
    for n in res.notes:
        print(f"note: {n}")
    print(format_table(res, rep))
    for e in report["experiments"]:
        print(f"{e['file']}: NRMSE {100 * e['nrmse']:.4f} %  (noise {e['noise_rms']:.3g}, "
              f"residual {'white' if e['residual_white'] else 'not white'}: max autocorrelation "
              f"{e['residual_autocorrelation_max']:.3f}, max input correlation {e['residual_input_correlation_max']:.3f})")
    for s in rep["statement"]:
        print(f"identifiability: {s}")
    if quality.get("poor"):
        print(f"poor fit accepted (--accept-poor): {quality['reason']}; next: {quality['next']}")
    if "passive" in report:
        ps = report["passive"]
        print(f"passive (eq. (10)): margin rho = {ps['margin_rho']:.6g}; cost {ps['cost_passive']:.6g} vs "
              f"{ps['cost_unconstrained']:.6g} unconstrained ({100 * ps['cost_increase_relative']:+.3g} %)")
    print(f"solver: {res.status}, {res.iterations} iterations, {res.seconds:.2f} s; wrote {out}")
    return 0


def _member_options(ns, model: str):
    """``--elements / --asymmetry / --spring / --creep`` checked (exit 2 on a bad value); None for the paper's
    slave (today's fit, unchanged)."""
    from telemicro_contract.parameters import MAX_CREEP, MAX_ELEMENTS

    from .family import parse_choice

    elements = parse_choice("elements", ns.elements, MAX_ELEMENTS)
    asymmetry = parse_choice("asymmetry", ns.asymmetry, 0, ("none", "quadratic"))
    creep = parse_choice("creep", ns.creep, MAX_CREEP)
    spring = parse_choice("spring", ns.spring, 0, ("linear", "quadratic"))
    if (elements, asymmetry, creep, spring) == (1, "none", 0, "linear"):
        return None
    if model != "slave":
        raise ParameterError("--elements / --asymmetry / --spring / --creep choose a slave model family member: they "
                             "need slave records (--model slave)")
    for flag, bad in (("--starts", ns.starts > 1), ("--rescale", bool(ns.rescale)), ("--passive", ns.passive)):
        if bad:
            raise ParameterError(f"{flag} applies to the paper's slave fit only: leave it out with "
                                 "--elements / --asymmetry / --spring / --creep")
    return elements, asymmetry, creep, spring


def _fit_member(exps, init, member, stream, kw, max_iter):
    """The family fit (telemicro_id.family): the paper's slave, then the member (or ``auto``)."""
    from telemicro_contract.parameters import SlaveStructure

    from .estimation import fit
    from .family import check_size, fit_member, format_selection, select

    elements, asymmetry, creep, spring = member

    def base_fit(records):
        return fit(records, "slave", init, stream=stream, **kw)

    largest = SlaveStructure(2 if elements == "auto" else elements, "quadratic" if asymmetry == "auto" else asymmetry,
                             2 if creep == "auto" else creep, "quadratic" if spring == "auto" else spring)
    check_size(largest, exps, 8)
    if "auto" in (asymmetry, creep, elements, spring):
        st, res, rows = select(exps, base_fit, asymmetry, creep, elements, spring, max_iter=max_iter,
                               stream=stream)
        print(f"member chosen ({len(rows)} candidates fitted on the first 80 % of each record, scored on the "
              "last 20 %; the lowest BIC within 1 % of the best held-back NRMSE, then refitted on the whole "
              "records):")
        print(format_selection(rows))
        return res
    return fit_member(base_fit(exps), SlaveStructure(elements, asymmetry, creep, spring), max_iter=max_iter,
                      stream=stream)


def _model_of(exps) -> str:
    """The model the experiment files belong to (their sidecars' kinds), for ``fit`` without --model."""
    models = sorted({e.model for e in exps})
    if len(models) > 1:
        first = {m: next(e for e in exps if e.model == m) for m in models}
        raise ExperimentError("the files belong to different models (" + ", ".join(
            f"{first[m].path}: {first[m].kind} -> {m}" for m in models) + "): fit one model's files at a time")
    return models[0]


def _cmd_validate(ns) -> int:
    from .api import validate  # the file's parameters and its delay, as from Python

    offset = {"auto": "auto", "yes": True, "no": False}[ns.offset]
    rows = validate(ns.params, _load(ns), offset, score=_window(ns.score, "--score"))
    if ns.json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            if "diverged" in r:
                fine = r["diverged"].get("nrmse_substeps")
                print(f"{r['file']}: no NRMSE: {r['diverged']['text']}"
                      + ("" if fine is None else f" (NRMSE {100 * fine:.4f} % with the sub-steps)"), file=sys.stderr)
                continue
            off = "" if r["offset"] is None else f", offset {r['offset']:.4g}"
            print(f"{r['file']}: NRMSE {100 * r['nrmse']:.4f} % (fit {r['fit_percent']:.2f} %{off})")
    return 1 if any("diverged" in r for r in rows) else 0


def _cmd_compare(ns) -> int:
    from .compare import compare, format_compare, plot_compare
    from .delay import file_delay
    from .figures import save_figure

    models = [f for f in ns.files if Path(f).suffix in (".json", ".toml")]
    ns.files = [f for f in ns.files if Path(f).suffix not in (".json", ".toml")]
    if not models or not ns.files:
        raise ParameterError("compare needs parameter files (.json/.toml) and experiment files (.csv/.mat), e.g. "
                             "telemicro-id compare P1.json P2.json data/piezo-dbo/piezo_dbo_model.csv --score 20:40")
    if ns.plot:
        _figure_format(ns.plot)
    outputs = Outputs([ns.plot], force=ns.force) if ns.plot else None
    params = [load_parameters(f) for f in models]
    exps = _load(ns)
    score = _window(ns.score, "--score")
    rows = compare(models, exps, score)
    if ns.json:
        print(json.dumps(rows, indent=2))
    else:
        print(format_compare(rows, exps, score))
    if ns.plot:
        with outputs:
            save_figure(plot_compare(params, [Path(f).stem for f in models], exps[0], score,
                                     [file_delay(f) for f in models]), outputs.path(ns.plot))
        print(f"wrote {ns.plot}")
    return 0


DESCRIPTION = """\
Logged experiments and the models behind them: read a logger's or MATLAB's files, fit the master
(eqs. (2)-(4)) or the LuGre slave (eqs. (5)-(6)) with IPOPT, validate a fit on other records,
export the model to MATLAB.

commands:
  show FILE...               what each file holds, as understood in SI (columns, units, ranges)
  fit FILE... --out P.json   identify the parameters (the model from the files' kind)
  validate P.json FILE...    open-loop NRMSE of a parameter file on other records
  compare P1.json P2.json... FILE...   models side by side: NRMSE, fit %, AIC/BIC, harmonic floors
  export P.json --out M.mat  the linearised model (A, B, C, D) and the parameters for MATLAB
  synth KIND --out DIR       synthetic experiments from a parameter set (the rig simulator)
  import-dbo SRC --out DIR   convert the measured piezo-dbo data set

Exit status: 0 on success, 2 on bad input (one line naming the file or field and the fix),
1 when a computation on valid input fails (a fit that does not converge; its best point goes to
OUT.failed.json). Run "telemicro-id COMMAND --help" for a command's options.
"""

UNIT_HELP = "; ".join(f"{q} {'/'.join(u for u in us if u.isascii())}" for q, us in UNITS.items())


def _common(quiet_help: str = "only warnings and errors on stderr (no progress lines)") -> argparse.ArgumentParser:
    c = argparse.ArgumentParser(add_help=False)
    c.add_argument("--quiet", "-q", action="store_true", help=quiet_help)
    return c


def _loader() -> argparse.ArgumentParser:
    lo = argparse.ArgumentParser(add_help=False)
    g = lo.add_argument_group("reading the files (as the sidecar's \"columns\", \"units\", \"kind\")")
    g.add_argument("--column", action="append", metavar="NAME=COLUMN",
                   help=f"read our column NAME ({', '.join(COLUMN_QUANTITY)}) from the file's COLUMN, "
                        "e.g. --column position=x_um (repeatable)")
    g.add_argument("--unit", action="append", metavar="NAME=UNIT",
                   help=f"the unit a column is logged in, converted to SI on reading ({UNIT_HELP}), "
                        "e.g. --unit position=um --unit time=ms (repeatable)")
    g.add_argument("--kind", choices=sorted(KINDS),
                   help="the experiment kind, for a file whose sidecar does not say (e.g. an iddata-style .mat)")
    return lo


def _cmd_export(ns) -> int:
    from scipy.io import savemat

    from .linearization import model_mat

    out = Path(ns.out)
    if out.suffix != ".mat":
        raise ParameterError(f"--out {out}: export writes MATLAB data, name the file NAME.mat")
    params = load_parameters(ns.params)
    report = json.loads(Path(ns.params).read_text()) if Path(ns.params).suffix == ".json" else None
    variables = model_mat(params, ns.regime, report)
    outputs = Outputs([out], force=ns.force)
    with outputs:
        savemat(outputs.path(out), variables)
    print(f"wrote {out}: A {variables['A'].shape[0]}x{variables['A'].shape[1]}, inputs "
          f"{', '.join(variables['InputName'])}, output {variables['OutputName'][0]} ({params.model}, "
          f"{variables['regime']}); parameters with units, std and 95 % intervals")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``telemicro-id`` (every option has its help).

    Returns
    -------
    argparse.ArgumentParser
    """
    ap = argparse.ArgumentParser(prog="telemicro-id", description=DESCRIPTION,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    common, loader = _common(), _loader()

    s = sub.add_parser("synth", parents=[common], help="write synthetic experiments (rig simulator)",
                       description="Write synthetic experiments from a parameter set: the rig simulator, "
                                   "with the sensors' quantisation and noise.")
    s.add_argument("kind", choices=["master_step", "slave_step", "slave_sine", "paper-set"],
                   help="experiment to make; 'paper-set' writes all of the paper's (section 3) plus validation sines")
    s.add_argument("--master", help="master parameter file (.toml/.json) or 'paper' (Table I)")
    s.add_argument("--slave", help="slave parameter file (.toml/.json) or 'paper' (Tables II-III)")
    s.add_argument("--amplitude", type=float, help="step voltage / sine amplitude [V]")
    s.add_argument("--frequency", type=float, default=1.0, help="sine frequency [Hz] (default 1)")
    s.add_argument("--duration", type=float, help="record length [s]")
    s.add_argument("--sample-time", type=float, default=1e-4, help="Ts [s] (default 1e-4)")
    s.add_argument("--noise", type=float, default=_synth.SLAVE_NOISE, help="slave sensor noise [m rms]")
    s.add_argument("--lowpass", type=float, help="slave sensor low-pass cut-off [Hz] (default none)")
    s.add_argument("--delay", default=0, metavar="N",
                   help="the output measured N samples after the input was applied (a DAQ's delay; default 0)")
    s.add_argument("--seed", type=int, default=0, help="random seed of the sensor noise (default 0)")
    s.add_argument("--out", required=True, help="output file NAME.csv or directory")
    s.add_argument("--force", action="store_true", help="replace existing experiment files")
    s.set_defaults(func=_cmd_synth)

    d = sub.add_parser("import-dbo", parents=[common], help="convert the measured piezo-dbo data set",
                       description="Convert the measured piezo-dbo data set (Aye & Ang 2018) into experiment files.")
    d.add_argument("src", help="directory with Model_Vi_Do.dat and Test_Vi_Do_Di.dat")
    d.add_argument("--out", required=True, help="output directory")
    d.set_defaults(func=_cmd_import_dbo)

    w = sub.add_parser("show", parents=[common, loader], help="what experiment files hold, in SI",
                       description="Validate experiment files and print what was understood: each of our columns "
                                   "with the file's column and unit it is read from, the ranges in SI, and "
                                   "warnings where a record looks like a unit mistake.")
    w.add_argument("files", nargs="+", metavar="FILE", help="experiment files (.csv with .json, or .mat)")
    w.add_argument("--json", action="store_true", help="print JSON")
    w.set_defaults(func=_cmd_show)

    f = sub.add_parser("fit", parents=[common, loader],
                       help="identify parameters from experiment files (IPOPT output-error fit)",
                       description="Fit the master or slave model to one or several experiments jointly (the "
                                   "model from the files' kind unless --model). Progress goes to stderr, then a "
                                   "parameter table; writes the JSON parameter file. Exit 1 when the solver does "
                                   "not converge; exit 2 when a record looks like a unit mistake (see "
                                   "telemicro-id show) unless --accept-implausible.")
    f.add_argument("files", nargs="+", metavar="FILE", help="experiment files (.csv with .json, or .mat)")
    f.add_argument("--model", choices=["master", "slave"],
                   help="the model to fit (default: the one the files' kinds belong to)")
    f.add_argument("--fix", action="append", metavar="NAME=VALUE", help="hold a parameter (repeatable)")
    f.add_argument("--bound", action="append", metavar="NAME=LO:HI", help="bound a parameter (repeatable)")
    f.add_argument("--init", help="start values: parameter file (.toml/.json, only 'value' needed) or "
                                  "'paper' (Tables I-III, default)")
    f.add_argument("--passive", action="store_true",
                   help="constrain to passive LuGre parameters, sigma2 >= sigma1*(Fs-Fc)/Fc (eq. (10))")
    f.add_argument("--offset", choices=["auto", "yes", "no"], default="auto",
                   help="estimate an output offset per file (auto: when a record does not start near zero)")
    f.add_argument("--bias", action="store_true",
                   help="estimate a constant actuator bias [V] per file (an amplifier or DAQ offset; on the slave "
                        "also a constant force K'*bias), like the output offset: what drives a friction-driven "
                        "stage (K2 = 0) or the master's motor to drift")
    f.add_argument("--prior", action="append", metavar="NAME=MEAN:STD",
                   help="a datasheet value with its uncertainty, e.g. --prior M2=2.17:0.4 (repeatable); "
                        "reflected in the reported intervals")
    f.add_argument("--stribeck", choices=["auto", "free", "flat"], default="auto",
                   help="slave: the records decide whether Fc/Fs and v_st are fitted (auto: an F-test against "
                        "a flat curve Fc = Fs); free: always fitted; flat: held at Fc = Fs")
    f.add_argument("--structure", choices=["auto", "full"], default="auto",
                   help="slave: auto: the records decide (F-tests) whether the Stribeck curve and M2 are "
                        "fitted; full: every parameter the records excite is fitted")
    f.add_argument("--accept-poor", action="store_true",
                   help="write a fit whose residual is far above the noise (it is reported with the next "
                        "thing to try; without this option it goes to OUT.poor.json and the exit is 1)")
    f.add_argument("--hessian", choices=["auto", "gauss-newton", "exact"], default="auto",
                   help="Lagrangian Hessian given to IPOPT (auto: exact on the decimated stages, "
                        "Gauss-Newton at full rate)")
    f.add_argument("--segment", metavar="START:STOP", help="fit only this time window of each file [s]")
    f.add_argument("--max-iter", type=int, default=300, help="IPOPT iterations per stage (default 300)")
    f.add_argument("--start", choices=["auto", "init", "equation-error"], default="auto",
                   help="slave start: the equation-error estimate from the data when it simulates the "
                        "records better than --init (auto, default), --init as given (init), or always the "
                        "data-based one (equation-error)")
    f.add_argument("--starts", type=int, default=1,
                   help="multi-start (slave): fit from N start values (the given one, then sigma0, Fs, "
                        "sigma1, B2+sigma2 -- and v_st, Fc with --stribeck free -- spread log-uniformly), "
                        "keep the lowest cost on the fitted data; one progress line per start")
    f.add_argument("--start-timeout", type=float, default=30.0,
                   help="seconds allowed to one start of --starts (a stalled solve is stopped; default 30)")
    f.add_argument("--rescale", metavar="NAME=VALUE",
                   help="slave: after the fit, scale every force-scale parameter (M2, B2, K2, K_prime, "
                        "sigma0, sigma1, sigma2, Fc, Fs) by one factor so that NAME = VALUE; the output is "
                        "unchanged (e.g. --rescale K2=3e5 after a fit that held M2 and let K2 float)")
    f.add_argument("--elements", default="1", metavar="N|auto",
                   help="slave: bristle elements (docs/model_family.md); 1 (default) is the paper's LuGre; "
                        "N >= 2 on a fixed ladder of presliding lengths (2x the stroke down by 10), stiffnesses "
                        "fitted (exit 1 when it does not converge; measured on piezo-dbo: N = 2 ... 4 converge, "
                        "no better on unseen data); auto: 1 or 2")
    f.add_argument("--asymmetry", default="none", metavar="none|quadratic|auto",
                   help="slave: the actuator force K'v (none, default) or K'v + K_quad v^2 (quadratic); auto: "
                        "chosen by a held-back window and BIC (the table is printed)")
    f.add_argument("--spring", default="linear", metavar="linear|quadratic|auto",
                   help="slave: the spring force K2 q (linear, default: the paper's) or K2 q + K_pos q^2 "
                        "(quadratic: a stiffness K2 + 2 K_pos q changing over the stroke); auto: chosen by a "
                        "held-back window and BIC (the table is printed)")
    f.add_argument("--creep", default="none", metavar="none|M|auto",
                   help="slave: M creep (Maxwell) elements k_cr_j, tau_cr_j (tau from a 0.3 ... 10 s grid); "
                        "auto: 0 ... 2 chosen by a held-back window and BIC")
    f.add_argument("--delay", default="auto", metavar="auto|N",
                   help="samples between the applied input and the measured output (a sensor/DAQ delay): the "
                        "records are shifted by it before the fit and the parameter file carries it; auto "
                        "(default): decided by an F-test of the equation error over 0 ... 1 ms; 0: none")
    f.add_argument("--out", required=True, help="parameter file to write (NAME.json)")
    f.add_argument("--plot", help="figure of measured vs fitted output, loop and residuals (PNG)")
    f.add_argument("--force", action="store_true", help="replace an existing --out / --plot")
    f.add_argument("--accept-implausible", action="store_true",
                   help="fit a record even though it looks like a unit mistake (telemicro-id show lists why)")
    f.add_argument("--json", action="store_true", help="print the JSON report instead of the table")
    f.set_defaults(func=_cmd_fit)

    v = sub.add_parser("validate", parents=[common, loader],
                       help="open-loop simulation NRMSE of a parameter file on experiments",
                       description="Simulate a parameter file open loop on each record's logged voltage and "
                                   "print the NRMSE. Exit 1 when the simulation of a record diverges (it says "
                                   "where, and whether the model or its one-step-per-sample discretisation "
                                   "diverged); exit 2 when a record looks like a unit mistake unless "
                                   "--accept-implausible.")
    v.add_argument("params", help="parameter file (.json from fit, or .toml); only 'value' is needed")
    v.add_argument("files", nargs="+", metavar="FILE", help="experiment files (.csv with .json, or .mat)")
    v.add_argument("--offset", choices=["auto", "yes", "no"], default="auto",
                   help="estimate an output offset (auto: when a record does not start near zero)")
    v.add_argument("--score", metavar="START:STOP",
                   help="simulate the whole file, score the NRMSE only in this time window [s]")
    v.add_argument("--accept-implausible", action="store_true",
                   help="validate on a record even though it looks like a unit mistake")
    v.add_argument("--json", action="store_true", help="print JSON")
    v.set_defaults(func=_cmd_validate)

    c = sub.add_parser("compare", parents=[common, loader],
                       help="models side by side on records: NRMSE, fit %%, AIC/BIC, harmonic floors",
                       description="Simulate each parameter file open loop on each record (as validate) and print "
                                   "NRMSE, fit %% = 100 (1 - NRMSE), the parameters a fit estimated (k), AIC and BIC "
                                   "on the scored window, and each sine record's harmonic floors (any linear model, "
                                   "any paper slave, any periodic model), as MATLAB's compare.")
    c.add_argument("files", nargs="+", metavar="FILE",
                   help="parameter files (.json/.toml), then experiment files (.csv with .json, or .mat)")
    c.add_argument("--score", metavar="START:STOP",
                   help="simulate the whole file, score only this time window [s]")
    c.add_argument("--plot", help="figure: measured vs each model over the scored window, and the residuals (PNG)")
    c.add_argument("--force", action="store_true", help="replace an existing --plot")
    c.add_argument("--accept-implausible", action="store_true",
                   help="compare on a record even though it looks like a unit mistake")
    c.add_argument("--json", action="store_true", help="print JSON")
    c.set_defaults(func=_cmd_compare)

    x = sub.add_parser("export", parents=[common], help="the identified model for MATLAB (.mat)",
                       description="Write a parameter file's model as MATLAB data: the linearised state space "
                                   "A, B, C, D (telemicro_id.linearize) and each parameter with its unit, "
                                   "standard deviation and 95 % interval where the fit estimated one.")
    x.add_argument("params", help="parameter file (.json from fit, or .toml)")
    x.add_argument("--out", required=True, help="MATLAB file to write (NAME.mat)")
    x.add_argument("--regime", choices=["presliding", "sliding"], default="presliding",
                   help="slave linearisation: presliding (bristles stiff, sigma0 in parallel with K2; default) "
                        "or sliding (Coulomb level removed, sigma2 kept); ignored for the master")
    x.add_argument("--force", action="store_true", help="replace an existing --out")
    x.set_defaults(func=_cmd_export)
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
    with cli_logging("telemicro-id", ns.command, ns.quiet):
        return run_command("telemicro-id", ns.command, ns.func, ns)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
