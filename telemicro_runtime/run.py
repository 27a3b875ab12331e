"""Run a built runtime: ``telemicro-runtime run DIR --rig sim --duration S --log FILE``.

The C program ``DIR/telemicro_rt`` runs on its own (``./telemicro_rt --help``); this launcher
passes the options through, waits for it, and returns its JSON summary (cyclictest-like:
cycles, missed_deadlines, latency_us, compute_us, log_dropped, realtime, safe_state, forced).
Signals sent to the launcher (Ctrl-C) are forwarded, so the loop stops at a cycle boundary with
its outputs at 0 V and its log flushed.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import tempfile
from pathlib import Path
from typing import Sequence

from telemicro_contract.errors import InputError

from .build import binary
from .seal import IntegrityError, verify_directory

__all__ = ["RunError", "IntegrityError", "run", "run_command", "parse_settings", "EXIT_SAFE_STATE"]

#: Exit status of telemicro_rt when a fault latched the safe state.
EXIT_SAFE_STATE = 3


class RunError(InputError):
    """The runtime could not start or did not write its summary."""


def _no_constant(path):
    def refuse(name):
        raise RunError(f"{path}: the summary holds {name}, which is not JSON (a bug of telemicro_rt)")
    return refuse


def parse_settings(items, option: str = "--set") -> dict:
    """``["KEY=NUMBER", ...]`` (repeated command-line options) as ``{KEY: float}``.

    Parameters
    ----------
    items : sequence of str
        ``KEY=NUMBER`` items.
    option : str, optional
        The option they came from, for the message.

    Raises
    ------
    ValueError
        Naming the option and the item that is not ``KEY=NUMBER``.
    """
    out = {}
    for kv in items or []:
        key, sep, val = kv.partition("=")
        try:
            out[key] = float(val)
        except ValueError:
            sep = ""
        if not sep or not key:
            raise ValueError(f"{option} {kv}: expected KEY=NUMBER")
    return out


def run_command(directory: str | Path, *, rig: str = "sim", duration: float | None = None,
                log: str | Path | None = None, summary: str | Path | None = None, clock: str = "realtime",
                realtime: bool = True, cpu: int | None = None, priority: int | None = None,
                rig_options: Sequence[str] = (), limits: dict | None = None,
                ring: int | None = None, log_diag: bool = True, overwrite_log: bool = False,
                extra: Sequence[str] = ()) -> list[str]:
    """The ``telemicro_rt`` command line for these options (see :func:`run`), after checking the
    directory against its manifest (:func:`telemicro_runtime.seal.verify_directory`): the
    binary is told the manifest's ``tables_sha256`` and this process's id (it stops, outputs at
    0 V, when this process is gone).

    Parameters
    ----------
    directory : str or Path
        A built directory.
    rig : str, optional
        Rig backend.
    duration : float, optional
        Run time [s].
    log : str or Path, optional
        Cycle log file.
    summary : str or Path, optional
        Summary file.
    clock : {'realtime', 'free'}, optional
        Waiting for the deadlines or not.
    realtime : bool, optional
        Ask for real-time scheduling.
    cpu : int, optional
        Loop CPU.
    priority : int, optional
        SCHED_FIFO priority.
    rig_options : sequence of str, optional
        ``KEY=VALUE`` backend options.
    limits : dict, optional
        Safety limit overrides (units of ``[runtime]``).
    ring : int, optional
        Log ring capacity [cycles].
    log_diag : bool, optional
        Log the diagnostic signals.
    overwrite_log : bool, optional
        Replace an existing log (refused otherwise).
    extra : sequence of str, optional
        Further options.
    """
    man = verify_directory(directory)
    exe = binary(directory)
    if not exe.is_file():
        raise RunError(f"{exe}: not built; run `telemicro-runtime build {directory}` first")
    cmd = [str(exe), "--rig", rig, "--clock", clock, "--expect-tables", man["tables_sha256"],
           "--parent-pid", str(os.getpid())]
    if duration is not None:
        if not duration > 0:
            raise RunError(f"--duration {duration}: expected a positive number of seconds")
        cmd += ["--duration", repr(float(duration))]
    if log is not None:
        cmd += ["--log", str(log)] + (["--overwrite-log"] if overwrite_log else [])
    if summary is not None:
        cmd += ["--summary", str(summary)]
    if not realtime:
        cmd.append("--no-rt")
    if cpu is not None:
        cmd += ["--cpu", str(cpu)]
    if priority is not None:
        cmd += ["--priority", str(priority)]
    if ring is not None:
        cmd += ["--ring", str(ring)]
    if not log_diag:
        cmd.append("--no-log-diag")
    for opt in rig_options:
        cmd += ["--rig-opt", opt]
    for key, val in (limits or {}).items():
        val = float(val)
        cmd += ["--set", f"{key}={int(val) if val.is_integer() and abs(val) < 2 ** 53 else repr(val)}"]
    return cmd + [str(a) for a in extra]


def run(directory: str | Path, *, rig: str = "sim", duration: float | None = None,
        log: str | Path | None = None, summary: str | Path | None = None, clock: str = "realtime",
        realtime: bool = True, cpu: int | None = None, priority: int | None = None,
        rig_options: Sequence[str] = (), limits: dict | None = None, ring: int | None = None,
        log_diag: bool = True, overwrite_log: bool = False, timeout: float | None = None,
        extra: Sequence[str] = ()) -> dict:
    """Run ``DIR/telemicro_rt`` and return its summary.

    Parameters
    ----------
    directory : str or Path
        A directory built by ``telemicro-runtime build``.
    rig : str
        Rig backend (``sim``; ``udp`` and ``comedi`` when compiled in).
    duration : float, optional
        Run time [s]; default the design's scenario duration.
    log : str or Path, optional
        Cycle log ``FILE.csv`` (+ ``FILE.json``, written at start and at the end), an experiment
        ``telemicro-id`` reads, also after a crash (complete rows reach the file every 2 ms).
    overwrite_log : bool
        Replace an existing log (refused otherwise).
    summary : str or Path, optional
        Where the JSON summary goes (default: a temporary file, returned only).
    clock : {"realtime", "free"}
        ``free`` runs the same loop without waiting (an offline simulation in C).
    realtime : bool
        Ask for SCHED_FIFO, mlockall, CPU affinity and /dev/cpu_dma_latency.
    cpu, priority : int, optional
        Loop CPU and SCHED_FIFO priority.
    rig_options : sequence of str
        ``KEY=VALUE`` backend options (sim: ``inject=nan@CYCLE:CHANNEL``, ...).
    limits : dict, optional
        Safety limit overrides (``slave_voltage_max``, ``q2_max``, ``stale_cycles``, ...).
    ring : int, optional
        Log ring capacity [cycles].
    log_diag : bool
        Log the controller's diagnostic signals too (default).
    timeout : float, optional
        Kill the program after this many seconds [s] (it is first sent SIGTERM).
    extra : sequence of str
        Further ``telemicro_rt`` options, e.g. ``--telemetry-port 47010`` or
        ``--tune-port 47020 --tune-key-file KEY`` (docs/rig_protocol.md).

    Returns
    -------
    dict
        The summary, plus ``exit_code`` and ``stderr``.

    Raises
    ------
    RunError
        If the program rejects its options or exits without a summary.
    IntegrityError
        If the directory, its design files or its binary are not what ``generate`` sealed.
    """
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(summary) if summary is not None else Path(tmp) / "summary.json"
        cmd = run_command(directory, rig=rig, duration=duration, log=log, summary=path, clock=clock,
                          realtime=realtime, cpu=cpu, priority=priority, rig_options=rig_options,
                          limits=limits, ring=ring, log_diag=log_diag, overwrite_log=overwrite_log, extra=extra)
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            for s in old:
                signal.signal(s, lambda sig, _frame: proc.send_signal(sig))
        except ValueError:  # not the main thread: no forwarding
            old = {}
        try:
            try:
                out, err = proc.communicate(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.terminate()
                out, err = proc.communicate()
        finally:
            for s, h in old.items():
                signal.signal(s, h)
        if proc.returncode == 2 and "telemicro_rt: integrity: " in err:
            raise IntegrityError(f"{cmd[0]}: {err.strip().removeprefix('telemicro_rt: integrity: ')}")
        if proc.returncode == 2 or not path.is_file():
            raise RunError(f"{cmd[0]} exited with {proc.returncode} without a summary: {err.strip() or out.strip()}")
        result = json.loads(path.read_text(), parse_constant=_no_constant(path))
    result["exit_code"] = proc.returncode
    result["stderr"] = err
    return result
