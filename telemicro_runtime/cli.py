"""``telemicro-runtime``: generate, build and run the controller's C code.

::

    telemicro-runtime generate DESIGN.toml --out DIR [--force] [--json]
    telemicro-runtime build DIR [--json]
    telemicro-runtime run DIR --rig sim --duration S --log FILE.csv [--summary FILE.json] [--json]

``generate`` refuses a design that fails ``telemicro-design check`` (exit 1) unless ``--force``
is given, which every later run records (``"forced": true``); a slave whose asymmetric actuator
term K' v + K_quad v^2 turns over inside the voltage range is bad input even with ``--force``
(docs/model_family.md).  ``run`` exits with the C
program's status: 0 completed or stopped by a signal, 3 safe state latched by a fault.
Bad input exits 2.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from telemicro_contract import __version__
from telemicro_contract.cli import run_command
from telemicro_contract.logs import cli_logging

from .build import BuildError, build
from .codegen import DesignRejected, generate
from .rigconfig import port_number
from .run import RunError, parse_settings, run

__all__ = ["main", "build_parser"]


def _print_json(obj) -> None:
    print(json.dumps(obj, indent=2, default=str))


def _cmd_generate(ns) -> int:
    try:
        res = generate(ns.design, ns.out, force=ns.force, plant=not ns.no_plant)
    except DesignRejected as exc:
        print(f"telemicro-runtime generate: {exc}", file=sys.stderr)
        return 1
    m = res.manifest
    if ns.json:
        _print_json({"out": str(res.out), "files": [str(f.relative_to(res.out)) for f in res.files], **m})
    else:
        gate = "PASSED" if m["gate"]["passed"] else f"FAILED ({', '.join(m['gate']['failed'])}), forced"
        print(f"[generate] {ns.design}: gate {gate}")
        print(f"[generate] wrote {len(res.files)} files to {res.out}: controller_step.c "
              f"({m['controller_instructions']} instructions, state {m['sizes']['state']}, par {m['sizes']['par']})"
              + (", plant_step.c (sim rig)" if m["plant"] else ""))
        print(f"[generate] next: telemicro-runtime build {res.out}   (or: make -C {res.out})")
    return 0


def _cmd_build(ns) -> int:
    try:
        exe = build(ns.dir)  # an IntegrityError (a changed generated file) is bad input: exit 2
    except BuildError as exc:
        print(f"telemicro-runtime build: {exc}", file=sys.stderr)
        return 1
    if ns.json:
        _print_json({"binary": str(exe)})
    else:
        print(f"[build] {exe}")
    return 0


def _cmd_run(ns) -> int:
    try:
        limits = parse_settings(ns.set)
    except ValueError as exc:
        print(f"telemicro-runtime run: {exc}", file=sys.stderr)
        return 2
    opts = list(ns.rig_opt or []) + [f"inject={s}" for s in ns.inject or []]
    extra = []
    if ns.telemetry_port:
        extra += ["--telemetry-port", str(ns.telemetry_port), "--telemetry-decimation", str(ns.telemetry_decimation)]
    if ns.tune_port:
        if not ns.tune_key_file:
            print("telemicro-runtime run: --tune-port needs --tune-key-file (the design's shared key)", file=sys.stderr)
            return 2
        extra += ["--tune-port", str(ns.tune_port), "--tune-key-file", ns.tune_key_file]
        extra += ["--tune-bind", ns.tune_bind] if ns.tune_bind else []
        extra += ["--tune-allow-remote"] if ns.tune_allow_remote else []
    try:
        if ns.rig in ("udp", "comedi"):
            # the backend's settings come from the design's [runtime]; --rig-opt values given later win
            from telemicro_design.design import load_design

            from .rigconfig import rig_options
            from .seal import verify_directory
            design_file = (verify_directory(ns.dir).get("inputs") or {}).get("design")
            if design_file is not None:  # a directory generated without a design file takes --rig-opt only
                opts = rig_options(load_design(design_file["path"]), ns.rig) + opts
        s = run(ns.dir, rig=ns.rig, duration=ns.duration, log=ns.log, summary=ns.summary, clock=ns.clock,
                realtime=not ns.no_rt, cpu=ns.cpu, priority=ns.priority, rig_options=opts, limits=limits,
                ring=ns.ring, log_diag=not ns.no_log_diag, overwrite_log=ns.overwrite_log, extra=extra)
    except (RunError, ValueError, OSError) as exc:  # IntegrityError is a ValueError
        print(f"telemicro-runtime run: {exc}", file=sys.stderr)
        return 2
    code = s.pop("exit_code")
    err = s.pop("stderr")
    if ns.json:
        _print_json(s)
    else:
        lat, comp = s["latency_us"], s["compute_us"]
        rt = s["realtime"]
        print(f"[run] {s['cycles']} cycles at {1 / s['sample_time']:.0f} Hz on the {s['rig']} rig "
              f"({s['clock']} clock), missed deadlines {s['missed_deadlines']}, log dropped {s['log_dropped']}")
        if lat:
            print(f"[run] latency us p50 {lat['p50']} p99 {lat['p99']} p99.9 {lat['p999']} max {lat['max']:.1f}; "
                  f"compute us p50 {comp['p50']} p99 {comp['p99']} max {comp['max']:.1f}")
        print(f"[run] realtime: {rt['sched_policy']} {rt['sched_priority']}, memory locked {rt['memory_locked']}, "
              f"cpu {rt['cpu_affinity']}, kernel {rt['preempt']}")
        if s["safe_state"]:
            st = s["safe_state"]
            print(f"[run] SAFE STATE at cycle {st['cycle']} (t = {st['time']:.4f} s): {st['reason']}")
        if s["forced"]:
            print(f"[run] this build was FORCED past a failing design check ({s.get('gate_failed')})")
        if s.get("log"):
            print(f"[run] log: {s['log']} ({s['log_rows']} rows)")
        if err.strip() and not s["safe_state"]:
            print(err.strip(), file=sys.stderr)
    return code


DESCRIPTION = """\
Generate, build and run the controller's C code (10 kHz loop against a simulated, UDP or Comedi rig).

commands:
  generate DESIGN.toml --out DIR   C code of the controller, the design's numbers and a Makefile;
                                   refuses a design that fails telemicro-design check (exit 1)
                                   unless --force, which every later run records; a slave
                                   actuator term the controller cannot invert exits 2
  build DIR                        compile it (make)
  run DIR --rig sim|udp|comedi     run the real-time loop; the log is a telemicro-id experiment
  rig-sim, watch, tune             the UDP rig simulator, live telemetry, signed online tuning

Exit status: run exits with the C program's status (0 completed or stopped by a signal, 3 safe
state latched by a fault); 2 on bad input. Run "telemicro-runtime COMMAND --help" for options.
"""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``telemicro-runtime``.

    Returns
    -------
    argparse.ArgumentParser
    """
    ap = argparse.ArgumentParser(prog="telemicro-runtime", description=DESCRIPTION,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    ap.add_argument("--quiet", "-q", action="store_true", help="only warnings and errors on stderr")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    g = sub.add_parser("generate", help="write the controller's C code, the design's numbers and a Makefile")
    g.add_argument("design", help="design file (TOML)")
    g.add_argument("--out", required=True, help="output directory")
    g.add_argument("--force", action="store_true",
                   help="generate even if the design fails `telemicro-design check` (recorded as forced)")
    g.add_argument("--no-plant", action="store_true", help="do not export the sim rig's plant")
    g.add_argument("--json", action="store_true", help="print the manifest as JSON")
    g.set_defaults(func=_cmd_generate)

    b = sub.add_parser("build", help="build a generated directory (make)")
    b.add_argument("dir", help="directory written by telemicro-runtime generate")
    b.add_argument("--json", action="store_true", help="print the build result as JSON")
    b.set_defaults(func=_cmd_build)

    r = sub.add_parser("run", help="run the real-time loop")
    r.add_argument("dir", help="directory written by generate and build")
    r.add_argument("--rig", default="sim", help="rig backend: sim, udp (telemicro-runtime rig-sim or a remote I/O unit), comedi")
    r.add_argument("--duration", type=float, default=None, help="seconds (default: the design's scenario)")
    r.add_argument("--log", default=None, help="cycle log FILE.csv (+ FILE.json), readable by telemicro-id")
    r.add_argument("--overwrite-log", action="store_true", help="replace an existing log (refused otherwise)")
    r.add_argument("--summary", default=None, help="also write the JSON summary here")
    r.add_argument("--clock", choices=["realtime", "free"], default="realtime",
                   help="free: no waiting (offline simulation in C)")
    r.add_argument("--no-rt", action="store_true", help="do not request SCHED_FIFO/mlockall/affinity")
    r.add_argument("--cpu", type=int, default=None, help="pin the loop to this CPU (default: the last one)")
    r.add_argument("--priority", type=int, default=None, help="SCHED_FIFO priority (default: the C loop's)")
    r.add_argument("--ring", type=int, default=None, help="log ring capacity [cycles]")
    r.add_argument("--no-log-diag", action="store_true", help="leave the diagnostic signals out of the log")
    r.add_argument("--rig-opt", action="append", metavar="KEY=VALUE", help="backend option")
    r.add_argument("--inject", action="append", metavar="KIND@CYCLE[:CHANNEL]",
                   help="sim rig fault injection: nan, range or stale (e.g. nan@1000:F1)")
    r.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a safety limit")
    r.add_argument("--telemetry-port", type=port_number, default=0,
                   help="stream telemetry to this loopback UDP port (telemicro-runtime watch)")
    r.add_argument("--telemetry-decimation", type=int, default=100, help="send every N-th cycle (default 100)")
    r.add_argument("--tune-port", type=port_number, default=0,
                   help="accept signed gain updates on this loopback port (telemicro-runtime tune)")
    r.add_argument("--tune-key-file", default=None, help="shared HMAC key file for --tune-port (chmod 600)")
    r.add_argument("--tune-bind", default=None, help="address of the tuning port (default 127.0.0.1)")
    r.add_argument("--tune-allow-remote", action="store_true", help="accept a non-loopback --tune-bind")
    r.add_argument("--json", action="store_true", help="print the summary as JSON")
    r.set_defaults(func=_cmd_run)

    # issue 7: these have parsers of their own
    for name, text in (("rig-sim", "play the rig on the far end of --rig udp (docs/rig_protocol.md)"),
                       ("watch", "live plots and status line of a running loop's telemetry"),
                       ("tune", "gate, sign and send a gain update to the running loop")):
        d = sub.add_parser(name, help=text, add_help=False, prefix_chars="\0")
        d.add_argument("args", nargs=argparse.REMAINDER, help=f"the options of {name} (telemicro-runtime {name} --help)")
        d.set_defaults(func=_delegate)
    return ap


def _delegate(ns) -> int:
    """rig-sim, watch and tune keep their own argument parsers (issue 7)."""
    from . import rigsim, tuning, watch

    return {"rig-sim": rigsim.main, "watch": watch.main, "tune": tuning.main}[ns.command](ns.args)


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
    with cli_logging("telemicro-runtime", ns.command, ns.quiet):
        return run_command("telemicro-runtime", ns.command, ns.func, ns)


if __name__ == "__main__":
    raise SystemExit(main())
