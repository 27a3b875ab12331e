"""Logged experiments: ``NAME.csv`` + ``NAME.json`` (or ``NAME.mat``), loaded and validated.

File format (:mod:`telemicro_contract.formats`, docs/identification.md):

* ``NAME.csv`` with a header row; columns ``time`` [s], ``voltage`` [V] (the actuator voltage
  actually applied) and the measurement, ``angle`` [rad] (master) or ``position`` [m]
  (slave); optional ``reference``, ``force`` and any further named columns (kept in
  :attr:`Experiment.extra`).  The C loop's log is such a file.
* ``NAME.json`` beside it: ``{"kind": ..., "sample_time": 1e-4, ...}`` plus free-form
  metadata.
* ``NAME.mat`` (MATLAB) holding the same field names as variables (``kind`` and
  ``sample_time`` included; a ``NAME.json`` beside it is merged in when present).

Every problem found is raised as :class:`ExperimentError` naming the file, the column or row
and what was expected.
"""
from __future__ import annotations

import csv
import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from telemicro_contract.errors import InputError
from telemicro_contract.formats import KINDS, TIME_TOLERANCE, KindSpec
from telemicro_contract.io import Outputs, atomic_write, read_text

__all__ = [
    "ExperimentError",
    "Experiment",
    "KINDS",
    "KindSpec",
    "load_experiment",
    "save_experiment",
    "validate_experiment",
]


class ExperimentError(InputError):
    """A logged experiment file is unusable; the message names the file and the problem."""


@dataclass(frozen=True, eq=False)
class Experiment:
    """One validated logged experiment.

    Attributes
    ----------
    name : str
        File stem.
    kind : str
        One of :data:`KINDS`.
    time, voltage, measurement : numpy.ndarray
        Samples; ``measurement`` is the angle [rad] or position [m].
    sample_time : float
        Ts [s].
    reference, force : numpy.ndarray or None
        Optional columns.
    extra : dict
        Further named columns.
    metadata : dict
        The JSON sidecar (``kind`` and ``sample_time`` included).
    path : Path or None
        Where it was loaded from.
    """

    name: str
    kind: str
    time: np.ndarray
    voltage: np.ndarray
    measurement: np.ndarray
    sample_time: float
    reference: np.ndarray | None = None
    force: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    path: Path | None = None

    @property
    def model(self) -> str:
        """``"master"`` or ``"slave"``."""
        return KINDS[self.kind].model

    @property
    def measurement_name(self) -> str:
        """``"angle"`` or ``"position"``."""
        return KINDS[self.kind].measurement

    def __len__(self) -> int:
        return self.time.shape[0]

    @property
    def duration(self) -> float:
        return float(self.time[-1] - self.time[0]) + self.sample_time

    def columns(self) -> dict[str, np.ndarray]:
        """All columns by name, in file order."""
        cols = {"time": self.time, "voltage": self.voltage, self.measurement_name: self.measurement}
        if self.reference is not None:
            cols["reference"] = self.reference
        if self.force is not None:
            cols["force"] = self.force
        cols.update(self.extra)
        return cols

    def segment(self, start: float, stop: float, name: str | None = None) -> "Experiment":
        """The samples with ``start <= time < stop`` (e.g. to fit on part of a record).

        Parameters
        ----------
        start, stop : float
            Time window [s], ``start <= time < stop``.
        name : str, optional
            Name of the segment (default ``NAME[start:stop]``).
        """
        keep = (self.time >= start) & (self.time < stop)
        cut = lambda a: None if a is None else a[keep]  # noqa: E731
        return Experiment(
            name or f"{self.name}[{start:g}:{stop:g}]", self.kind, self.time[keep],
            self.voltage[keep], self.measurement[keep], self.sample_time,
            cut(self.reference), cut(self.force), {k: v[keep] for k, v in self.extra.items()},
            dict(self.metadata), self.path,
        )


def _err(path, msg: str) -> ExperimentError:
    return ExperimentError(f"{path}: {msg}")


def _complete(row: list, width: int) -> bool:
    """A row with every field, each a number (a row cut by a crash is not)."""
    try:
        [float(c) for c in row]
    except ValueError:
        return False
    return len(row) == width


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    text = read_text(path, ExperimentError, "CSV file")
    if not text.strip():
        raise _err(path, "file is empty: expected a header row 'time,voltage,...' and samples")
    reader = csv.reader(text.splitlines())
    try:
        rows = list(reader)
    except csv.Error as exc:  # e.g. a field over csv.field_size_limit() (128 kB): not a number
        raise _err(path, f"row {reader.line_num}: not CSV the loader reads ({exc}): expected numbers "
                         "separated by commas") from None
    header = [h.strip() for h in rows[0]]
    if len(set(header)) != len(header):
        raise _err(path, f"duplicate column names in header {header}")
    body = [r for r in rows[1:] if any(c.strip() for c in r)]
    if body and not text.endswith("\n") and not _complete(body[-1], len(header)):
        # a writer stopped mid-row (telemicro_rt killed): the rows before it are the experiment
        warnings.warn(f"{path}: the last row ({len(body) + 1}) is cut ({len(body[-1])} of {len(header)} fields, "
                      "no end of line): dropped", stacklevel=3)
        body = body[:-1]
    if not body:
        raise _err(path, f"no samples after the header row {header}")
    data = np.empty((len(body), len(header)))
    for i, row in enumerate(body):
        line = i + 2
        if len(row) != len(header):
            raise _err(path, f"row {line} has {len(row)} fields, the header has {len(header)}")
        for j, cell in enumerate(row):
            try:
                data[i, j] = float(cell)
            except ValueError:
                raise _err(path, f"row {line}, column '{header[j]}': {cell!r} is not a number") from None
    return {h: data[:, j] for j, h in enumerate(header)}


def _read_json(path: Path) -> dict:
    if not path.is_file():
        raise _err(path, "missing metadata file: write {\"kind\": ..., \"sample_time\": ...} beside the data")
    try:
        meta = json.loads(read_text(path, ExperimentError, "JSON file"))
    except json.JSONDecodeError as exc:
        raise _err(path, f"not valid JSON: {exc}") from None
    if not isinstance(meta, dict):
        raise _err(path, "expected a JSON object {\"kind\": ..., \"sample_time\": ...}")
    return meta


def _read_mat(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    from scipy.io import loadmat

    try:
        raw = loadmat(path, squeeze_me=True)
    except Exception as exc:  # scipy raises several types for corrupt files
        raise _err(path, f"cannot read as a MATLAB .mat file: {exc}") from None
    cols, meta = {}, {}
    for key, val in raw.items():
        if key.startswith("__"):
            continue
        if isinstance(val, str) or (isinstance(val, np.ndarray) and val.dtype.kind in "US"):
            meta[key] = str(val)
        elif np.ndim(val) == 0:
            meta[key] = float(val)
        else:
            cols[key] = np.asarray(val, dtype=float).ravel()
    sidecar = path.with_suffix(".json")
    if sidecar.is_file():
        meta = {**_read_json(sidecar), **meta}
    if not cols:
        raise _err(path, "file is empty: no sample vectors 'time', 'voltage', ... found")
    return cols, meta


def validate_experiment(cols: Mapping[str, np.ndarray], meta: Mapping, path) -> Experiment:
    """Check the columns and metadata of one experiment and build the :class:`Experiment`.

    Parameters
    ----------
    cols : mapping
        Column name -> samples.
    meta : mapping
        The sidecar's metadata (``kind``, ``sample_time`` [s], ...).
    path : str or Path
        Where it came from, for the messages.

    Raises
    ------
    ExperimentError
        Naming ``path`` and the problem: unknown kind, missing column, NaN/inf, empty,
        non-increasing or irregular time, constant voltage where the kind needs excitation.
    """
    path = Path(path)
    kind = meta.get("kind")
    if kind not in KINDS:
        raise _err(path, f"unknown kind {kind!r} in the metadata: expected one of {sorted(KINDS)}")
    spec = KINDS[kind]
    needed = ["time", "voltage", spec.measurement]
    missing = [c for c in needed if c not in cols]
    if missing:
        raise _err(path, f"missing column(s) {missing} for kind '{kind}': "
                         f"expected columns {needed} (+ optional 'reference', 'force'); found {list(cols)}")
    n = len(cols["time"])
    if n < 2:
        raise _err(path, f"only {n} sample(s): an experiment needs at least 2")
    for name, col in cols.items():
        if len(col) != n:
            raise _err(path, f"column '{name}' has {len(col)} samples, 'time' has {n}")
        bad = np.flatnonzero(~np.isfinite(col))
        if bad.size:
            raise _err(path, f"column '{name}' is not finite (NaN or inf) at row {bad[0] + 2} "
                             f"(time index {bad[0]}); {bad.size} such value(s): remove or repair them")
    t = cols["time"]
    dt = np.diff(t)
    back = np.flatnonzero(dt <= 0)
    if back.size:
        i = back[0]
        raise _err(path, f"time is not increasing at row {i + 3}: {t[i + 1]!r} after {t[i]!r}")
    Ts = meta.get("sample_time")
    if Ts is None:
        Ts = float(np.median(dt))
    try:
        Ts = float(Ts)
    except (TypeError, ValueError):
        raise _err(path, f"sample_time {Ts!r} is not a number (seconds)") from None
    if not (math.isfinite(Ts) and Ts > 0):
        raise _err(path, f"sample_time must be a positive number of seconds, got {Ts}")
    off = np.flatnonzero(np.abs(dt - Ts) > TIME_TOLERANCE * Ts)
    if off.size:
        i = off[0]
        raise _err(path, f"irregular time at row {i + 3}: step {dt[i]:.6g} s where sample_time is {Ts:.6g} s "
                         f"({off.size} irregular step(s)); resample the record or fix 'sample_time'")
    v = cols["voltage"]
    if spec.needs_excitation and np.ptp(v) == 0.0:
        raise _err(path, f"voltage is constant ({v[0]:g} V) but kind '{kind}' needs excitation: "
                         "log the voltage actually applied")
    extra = {k: np.asarray(c, float) for k, c in cols.items()
             if k not in ("time", "voltage", spec.measurement, "reference", "force")}
    meta = dict(meta)
    meta["sample_time"] = Ts
    return Experiment(
        path.stem, kind, np.asarray(t, float), np.asarray(v, float),
        np.asarray(cols[spec.measurement], float), Ts,
        None if "reference" not in cols else np.asarray(cols["reference"], float),
        None if "force" not in cols else np.asarray(cols["force"], float),
        extra, meta, path,
    )


def load_experiment(path: str | Path) -> Experiment:
    """Load and validate ``NAME.csv`` (+ ``NAME.json``) or ``NAME.mat``.

    Parameters
    ----------
    path : str or Path
        The ``.csv`` or ``.mat`` file (or the ``.json`` sidecar of a ``.csv``).
    """
    path = Path(path)
    if path.suffix == ".json":
        path = path.with_suffix(".csv")
    if not path.is_file():
        raise ExperimentError(f"{path}: no such experiment file")
    if path.suffix == ".csv":
        cols = _read_csv(path)
        meta = _read_json(path.with_suffix(".json"))
    elif path.suffix == ".mat":
        cols, meta = _read_mat(path)
    else:
        raise _err(path, "unknown experiment file type: use NAME.csv (+ NAME.json) or NAME.mat")
    return validate_experiment(cols, meta, path)


def save_experiment(exp: Experiment, path: str | Path, fmt: str | None = None) -> Path:
    """Write ``exp`` as ``NAME.csv`` + ``NAME.json`` or as ``NAME.mat``.

    Files are written under temporary names and renamed, so a good file is never replaced
    by a half-written one.

    Parameters
    ----------
    exp : Experiment
        The record.
    path : str or Path
        ``NAME.csv`` (+ ``NAME.json`` beside it) or ``NAME.mat``.
    fmt : {'csv', 'mat'}, optional
        Format (default from the suffix, else csv).
    """
    path = Path(path)
    fmt = fmt or path.suffix.lstrip(".") or "csv"
    cols = exp.columns()
    meta = dict(exp.metadata)
    meta.update(kind=exp.kind, sample_time=exp.sample_time)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "mat":
        from scipy.io import savemat

        target = path.with_suffix(".mat")
        flat = {k: v for k, v in meta.items() if isinstance(v, (str, int, float))}
        return atomic_write(target, lambda tmp: savemat(tmp, {**cols, **flat}))
    if fmt != "csv":
        raise ExperimentError(f"{path}: unknown format {fmt!r}, use 'csv' or 'mat'")
    target = path.with_suffix(".csv")
    names = list(cols)
    data = np.column_stack([cols[n] for n in names])
    sidecar = target.with_suffix(".json")
    text = json.dumps(meta, indent=2, default=_jsonable) + "\n"
    outs = Outputs([target, sidecar], force=True)
    with outs:
        np.savetxt(outs.path(target), data, delimiter=",", header=",".join(names), comments="", fmt="%.10g")
        outs.path(sidecar).write_text(text)
    return target


def _jsonable(obj):
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot write {type(obj).__name__} into experiment metadata")
