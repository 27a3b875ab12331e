"""Running a study: every point's gate checks and scenario metrics, one table, resumable.

Each point (:func:`evaluate_point`, a task of :mod:`telemicro_contract.executors`) runs every
check of the gate's table (:func:`telemicro_design.passivity.all_checks`, identified and believed
parameters) and, when the study simulates, the design's ``[scenario]``
(:func:`telemicro_design.closed_loop.simulate`, compiled to C) summarised by
:func:`telemicro_design.energy.summarize`.  The table has one row per point and the columns of
:func:`columns` (docs/studies.md).

Files of ``--out DIR``:

``points.jsonl``     one JSON line per finished point, appended and synced as it finishes: the
                     durable record a rerun resumes from (points already there are not run again)
``results.csv``      the table (floats as the shortest repr that reads back to the same bits)
``results.parquet``  the same table with the provenance in its metadata (``telemicro.provenance``)
``study.json``       the provenance and a log of the runs (executor, workers, times)
``*.png``            figures (:mod:`telemicro_design.studies.figures`)

The table does not depend on the executor: the same study gives the same CSV and Parquet bytes
on a single process, the local pool and a Dask cluster (``tests/test_studies.py``).
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from telemicro_contract.errors import OutputError, SolverError
from telemicro_contract.io import atomic_write

from ..closed_loop import simulate as run_scenario
from ..energy import summarize
from ..passivity import all_checks
from .study import Study, StudyError

__all__ = ["METRICS", "FLYWHEEL_METRICS", "SWEEP_FILES", "evaluate_point", "columns", "SweepResult",
           "run_sweep", "read_points"]

#: Scalar metrics of :func:`telemicro_design.energy.summarize` kept per point.
METRICS = ("position_error_rms", "position_error_max", "position_error_rms_contact", "force_error_rms",
           "force_error_rms_free", "contact_force_max", "contact_seconds", "operator_force_max",
           "controller_energy_max", "controller_energy_internal_max", "energy_bound",
           "flywheel_ledger_max_abs", "P1_on_fraction", "P2_on_fraction", "saturated_fraction",
           "G_L_max", "F_E_hat_abs_max", "A_abs_max")
#: Per-flywheel metrics (columns ``NAME.L1`` ...).
FLYWHEEL_METRICS = ("flywheel_on_fraction", "flywheel_min_speed")
_FLYWHEELS = ("L1", "L2", "E1", "E2")
SWEEP_FILES = ("points.jsonl", "results.csv", "results.parquet", "study.json")


def _relative(c) -> float:
    if not math.isfinite(c.margin):
        return -math.inf
    return c.margin / max(abs(c.lhs), abs(c.rhs), 1e-300)


def evaluate_point(task: tuple) -> dict:
    """The gate and the scenario of one design: a row of the study's table (without the axes).

    Parameters
    ----------
    task : tuple
        ``(design, simulate)``: the point's :class:`~telemicro_design.design.Design` and whether to
        run its scenario.

    Returns
    -------
    dict
        ``gate_passed``, ``gate_failed`` (``id/parameters;...``), ``tightest_check``,
        ``tightest_relative_margin`` (margin / max(|lhs|, |rhs|) of the tightest check),
        ``margin.PARAMS.ID`` and ``passed.PARAMS.ID`` for every check, ``status`` (``ok``,
        ``unstable``: the loop diverged, ``not simulated``), the :data:`METRICS`,
        ``flywheel_*.NAME``, ``energy_audit_passed`` and ``assumptions_broken``.
    """
    design, simulate = task
    checks = all_checks(design)
    row: dict = {"gate_passed": all(c.passed for c in checks),
                 "gate_failed": ";".join(f"{c.id}/{c.parameters}" for c in checks if not c.passed)}
    tight = min(checks, key=_relative)
    row["tightest_check"] = f"{tight.id}/{tight.parameters}"
    row["tightest_relative_margin"] = _relative(tight)
    for c in checks:
        row[f"margin.{c.parameters}.{c.id}"] = float(c.margin)
        row[f"passed.{c.parameters}.{c.id}"] = bool(c.passed)
    if not simulate:
        row["status"] = "not simulated"
        return row
    try:
        summary = summarize(run_scenario(design, jit=True))
    except RuntimeError as exc:
        if "non-finite" not in str(exc):
            raise
        row["status"] = "unstable"
        return row
    row["status"] = "ok"
    for k in METRICS:
        row[k] = summary[k]
    for k in FLYWHEEL_METRICS:
        for n in _FLYWHEELS:
            row[f"{k}.{n}"] = summary[k][n]
    row["energy_audit_passed"] = bool(summary["controller_energy_max"] <= summary["energy_bound"])
    row["assumptions_broken"] = ";".join(v["assumption"] for v in summary["assumption_violations"])
    return row


def columns(study: Study) -> list:
    """``[(name, kind)]`` of the study's table, kind in ``int float bool str``, in column order.

    Parameters
    ----------
    study : Study
    """
    cols = [("point", "int")]
    for a in study.axes:
        cols.append((a.key, "bool" if isinstance(study.points[0][a.key], bool) else "float"))
    cols += [("gate_passed", "bool"), ("gate_failed", "str"), ("tightest_check", "str"),
             ("tightest_relative_margin", "float")]
    checks = all_checks(study.design)
    cols += [(f"margin.{c.parameters}.{c.id}", "float") for c in checks]
    cols += [(f"passed.{c.parameters}.{c.id}", "bool") for c in checks]
    cols.append(("status", "str"))
    if study.simulate:
        cols += [(k, "float") for k in METRICS]
        cols += [(f"{k}.{n}", "float") for k in FLYWHEEL_METRICS for n in _FLYWHEELS]
        cols += [("energy_audit_passed", "bool"), ("assumptions_broken", "str")]
    return cols


# ----------------------------------------------------------------------------------------------
# the output directory

def _git_commit() -> str | None:
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def _sha256(path) -> str | None:
    import hashlib

    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def provenance(study: Study) -> dict:
    """What made the table: study and design files with their sha256, method, axes, checks, versions.

    Deterministic for a given study and code (no times, no executor): it goes into the Parquet
    metadata, so the table's bytes do not depend on where it was computed.

    Parameters
    ----------
    study : Study
    """
    import casadi
    import numpy

    from ..passivity import CHECK_IDS

    return {
        "study_file": str(study.path) if study.path else None,
        "study_sha256": _sha256(study.path) if study.path else None,
        "fingerprint": study.fingerprint(),
        "design_file": str(study.design_path) if study.design_path else None,
        "design_sha256": _sha256(study.design_path) if study.design_path else None,
        "method": study.method, "samples": study.samples, "seed": study.seed, "points": len(study.points),
        "axes": [{k: v for k, v in a.__dict__.items() if v is not None} for a in study.axes],
        "set": study.fixed, "simulate": study.simulate, "checks": list(CHECK_IDS),
        "git_commit": _git_commit(),
        "versions": {"python": platform.python_version(), "casadi": casadi.__version__,
                     "numpy": numpy.__version__},
    }


def read_points(path: Path) -> tuple[dict, bool]:
    """The finished points of ``points.jsonl``: ``({point: record}, whether a cut line was dropped)``.

    A line cut by a crash (only the last can be) is dropped; every whole line is kept.

    Parameters
    ----------
    path : Path
        The ``points.jsonl`` file.
    """
    done, cut = {}, False
    if not path.exists():
        return done, cut
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
            done[int(rec["point"])] = rec
        except (ValueError, KeyError, TypeError):
            cut = True
    return done, cut


def _prepare(study: Study, out: Path, force: bool) -> dict:
    """The output directory for this study: new, resumed, or (``force``) started over."""
    meta_path = out / "study.json"
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} is a file: give a directory")
    if meta_path.exists():
        try:
            meta = json.loads(meta_path.read_text())
        except ValueError:
            meta = {}
        if meta.get("provenance", {}).get("fingerprint") == study.fingerprint() and not force:
            return meta
        if not force:
            raise OutputError(f"{out} holds the results of another study (or of this one with a changed "
                              "design, axes or code of the gate): pass --force to replace them, or choose "
                              "another --out")
    elif out.exists() and any(out.iterdir()) and not force:
        raise OutputError(f"{out} exists and is not a sweep directory (no study.json): choose another --out, "
                          "or pass --force to write into it")
    if force:
        from .figures import FIGURES

        for name in (*SWEEP_FILES, *(f"{f}.png" for f in FIGURES)):
            (out / name).unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    return {"provenance": provenance(study), "runs": []}


def _cell(value, kind: str) -> str:
    if value is None:
        return ""
    if kind == "float":
        return repr(float(value))
    if kind == "bool":
        return "true" if value else "false"
    return str(value)


def _tables(rows: list, cols: list, prov: dict, out: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([c for c, _ in cols])
    for r in rows:
        w.writerow([_cell(r.get(c), k) for c, k in cols])
    types = {"int": pa.int64(), "float": pa.float64(), "bool": pa.bool_(), "str": pa.string()}

    def col(name, kind):
        vals = [r.get(name) for r in rows]
        if kind == "float":
            vals = [math.nan if v is None else float(v) for v in vals]
        return pa.array(vals, type=types[kind])

    table = pa.table({c: col(c, k) for c, k in cols})
    table = table.replace_schema_metadata({"telemicro.provenance": json.dumps(prov, sort_keys=True)})
    atomic_write(out / "results.csv", buf.getvalue())
    atomic_write(out / "results.parquet", lambda p: pq.write_table(table, p))


@dataclass
class SweepResult:
    """What a sweep did.

    Attributes
    ----------
    rows : list of dict
        Every finished point's row, in point order (the table).
    ran : int
        Points computed by this run (the others were resumed from ``points.jsonl``).
    failed : list of TaskResult
        Points whose task raised or timed out (not in the table; a rerun retries them).
    files : list of Path
        The files written.
    """

    rows: list
    ran: int
    failed: list
    files: list


def run_sweep(study: Study, out, executor, force: bool = False, progress: bool = False,
              figures: bool = True) -> SweepResult:
    """Run every point of ``study`` not yet in ``out/points.jsonl`` on ``executor``; write the table.

    Parameters
    ----------
    study : Study
    out : str or Path
        The output directory (created; resumed when it holds this study).
    executor : telemicro_contract.executors.Executor
        Where the points run.
    force : bool, optional
        Replace the results of another study in ``out``.
    progress : bool, optional
        Show a progress bar with an ETA on stderr (tqdm).
    figures : bool, optional
        Also draw the figures.

    Returns
    -------
    SweepResult

    Raises
    ------
    OutputError
        When ``out`` holds something else (without ``force``).
    """
    from tqdm import tqdm

    out = Path(out)
    meta = _prepare(study, out, force)
    jsonl = out / "points.jsonl"
    done, cut = read_points(jsonl)
    for i, rec in done.items():
        if i >= len(study.points) or rec.get("values") != study.points[i]:
            raise StudyError(f"{jsonl}: point {i} does not belong to this study: pass --force to start over")
    if cut:  # a crash cut the last line: keep the whole ones
        atomic_write(jsonl, "".join(json.dumps(done[i]) + "\n" for i in sorted(done)))
    todo = [i for i in range(len(study.points)) if i not in done]
    run = {"started": datetime.now(timezone.utc).isoformat(timespec="seconds"), **executor.describe(),
           "resumed_points": len(done), "points_to_run": len(todo)}
    meta["runs"].append(run)
    atomic_write(out / "study.json", json.dumps(meta, indent=2) + "\n")
    failed = []
    t0 = time.perf_counter()
    bar = tqdm(total=len(study.points), initial=len(done), unit="point", file=sys.stderr,
               disable=not progress, smoothing=0.1)
    try:
        with open(jsonl, "a") as log:
            tasks = [(study.designs[i], study.simulate) for i in todo]
            for res in executor.imap(evaluate_point, tasks, timeout=study.timeout):
                i = todo[res.index]
                if not res.ok:
                    failed.append(res)
                    bar.set_postfix_str(f"{len(failed)} failed", refresh=False)
                else:
                    rec = {"point": i, "values": study.points[i], "row": res.value}
                    log.write(json.dumps(rec) + "\n")
                    log.flush()
                    os.fsync(log.fileno())
                    done[i] = rec
                bar.update(1)
    finally:
        bar.close()
        rows = [{"point": i, **done[i]["values"], **done[i]["row"]} for i in sorted(done)]
        cols = columns(study)
        files = [jsonl]
        if rows:
            _tables(rows, cols, meta["provenance"], out)
            files += [out / "results.csv", out / "results.parquet"]
        run.update(finished=datetime.now(timezone.utc).isoformat(timespec="seconds"),
                   seconds=round(time.perf_counter() - t0, 3), points_run=len(done) - run["resumed_points"],
                   failed=[{"point": todo[r.index], "status": r.status, "error": r.error} for r in failed])
        atomic_write(out / "study.json", json.dumps(meta, indent=2) + "\n")
        files.append(out / "study.json")
    if figures and rows:
        from .figures import plot_sweep

        files += plot_sweep(rows, study, out)
    return SweepResult(rows=rows, ran=run["points_run"], failed=failed, files=files)


def check_sweep(result: SweepResult) -> None:
    """Raise :class:`SolverError` when some points failed (they stay out of the table).

    Parameters
    ----------
    result : SweepResult
    """
    if result.failed:
        first = result.failed[0]
        raise SolverError(f"{len(result.failed)} point(s) failed (first: {first.status}: {first.error}); "
                          "the others are in the table: rerun the same command to retry them")
