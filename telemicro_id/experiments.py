"""Logged experiments: ``NAME.csv`` + ``NAME.json`` (or ``NAME.mat``), loaded, mapped to SI and
validated.

File format (:mod:`telemicro_contract.formats`, docs/identification.md, docs/your_data.md):

* ``NAME.csv`` with a header row; columns ``time`` [s], ``voltage`` [V] (the actuator voltage
  actually applied) and the measurement, ``angle`` [rad] (master) or ``position`` [m]
  (slave); optional ``reference``, ``force`` and any further named columns (kept in
  :attr:`Experiment.extra`, as logged).  The C loop's log is such a file.
* ``NAME.json`` beside it: ``{"kind": ..., "sample_time": 1e-4, ...}`` plus free-form
  metadata; a logger's own names and units are given by ``"columns"`` (our name -> the file's)
  and ``"units"`` (column -> unit), or by the same arguments of :func:`load_experiment`
  (``--column``, ``--unit`` on the command line).
* ``NAME.mat`` (MATLAB, v4-v7.3): the same names as variables or as the fields of one struct,
  or iddata-style ``y``, ``u``, ``Ts`` (:mod:`telemicro_id.readers`); a ``NAME.json`` beside it
  is merged in when present.

Every problem found is raised as :class:`ExperimentError` naming the file, the column or row
and what was expected.  A record that loads but looks like a unit mistake (a stroke beyond any
piezo stage, a sample time too slow for the dynamics ...) carries the findings in
:attr:`Experiment.implausible` and issues a :class:`PlausibilityWarning` for each.
"""
from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

import numpy as np

from telemicro_contract.errors import InputError, TelemicroWarning
from telemicro_contract.formats import (ANGLE, COLUMN_QUANTITY, FORCE, KINDS, LOG_SOURCE, PLAUSIBLE, POSITION,
                                        REFERENCE, SI_UNITS, SIDECAR_COLUMNS, SIDECAR_UNITS, TIME, TIME_TOLERANCE,
                                        UNITS, VOLTAGE, ColumnSource, KindSpec, resolve_columns, unit_in_name)
from telemicro_contract.io import Outputs, atomic_write, read_text

from .readers import read_csv, read_mat

__all__ = [
    "ExperimentError",
    "PlausibilityWarning",
    "JitterWarning",
    "JITTER_SLOT",
    "quantum",
    "Experiment",
    "KINDS",
    "KindSpec",
    "load_experiment",
    "save_experiment",
    "validate_experiment",
    "plausibility",
    "si_format",
]


class ExperimentError(InputError):
    """A logged experiment file is unusable; the message names the file and the problem."""


class PlausibilityWarning(TelemicroWarning):
    """A record loads but looks like a unit mistake; the message names the column and the fix."""


class JitterWarning(TelemicroWarning):
    """A time column that jitters around a regular sample clock, read as that clock (:data:`JITTER_SLOT`)."""


#: A time column whose steps are off ``sample_time`` (beyond :data:`TIME_TOLERANCE`) but whose every sample
#: lies within this fraction of a sample time of its slot t0 + k*Ts is a regular clock logged with
#: jittering timestamps (a PC's clock read beside a hardware-clocked DAQ, timestamps rounded in the log):
#: each sample belongs to one slot, so the record is read on that clock.  A missed or doubled sample
#: moves every later slot by a whole sample time, and a wrong ``sample_time`` drifts across the record:
#: both stay refused.
JITTER_SLOT = 0.25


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
    sources : mapping
        How each of our columns was read (:class:`~telemicro_contract.formats.ColumnSource`:
        file column, unit, factor to SI); empty for a record made in memory (SI).
    extra_units : mapping
        Units the sidecar gives for the further columns (kept as logged, not converted).
    implausible : tuple of str
        Findings that look like a unit mistake (:func:`plausibility`).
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
    sources: Mapping = field(default_factory=dict)
    extra_units: Mapping = field(default_factory=dict)
    implausible: tuple = ()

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
            dict(self.metadata), self.path, self.sources, self.extra_units, self.implausible,
        )


def _err(path, msg: str) -> ExperimentError:
    return ExperimentError(f"{path}: {msg}")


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
    cols, meta = read_mat(path, ExperimentError)
    sidecar = path.with_suffix(".json")
    if sidecar.is_file():
        meta = {**_read_json(sidecar), **meta}
    if meta.pop("iddata_kind", None) and "kind" not in meta:
        meta["kind"] = _iddata_kind(cols, meta)
    return cols, meta


def _iddata_kind(cols, meta) -> str:
    unit = (meta.get(SIDECAR_UNITS) or {}).get("y", "")
    return "slave_response" if unit in UNITS["position"] else "master_response"


def _kind_spec(path: Path, meta: Mapping, cols: Mapping) -> tuple[str, KindSpec]:
    kind = meta.get("kind")
    if kind not in KINDS:
        if kind is None and meta.get("iddata"):
            raise _err(path, "an iddata-style file (y, u, Ts) does not say which model it is: give its kind "
                             f"(one of {sorted(KINDS)}) as a variable 'kind' in the file, in a sidecar "
                             f"{path.with_suffix('.json').name}, or with --kind; or set OutputUnit "
                             "(um: slave, rad: master)")
        if kind is None:
            raise _err(path, f"no 'kind' in the metadata: give one of {sorted(KINDS)} (sidecar or --kind)")
        raise _err(path, f"unknown kind {kind!r} in the metadata: expected one of {sorted(KINDS)}")
    return kind, KINDS[kind]


def _sidecar_name(path: Path) -> str:
    return str(path.with_suffix(".json")) if path.suffix != ".json" else str(path)


def _map_columns(cols: Mapping[str, np.ndarray], meta: Mapping, path: Path, spec: KindSpec,
                 options: Mapping | None) -> tuple[dict, dict, dict]:
    """Our columns in SI from the file's (sidecar / option ``columns`` and ``units``), the
    further columns as logged, and how each of ours was read."""
    if meta.get("iddata") and "y" in cols:  # iddata's output is the kind's measurement
        meta = {**meta, SIDECAR_COLUMNS: {spec.measurement: "y", **(meta.get(SIDECAR_COLUMNS) or {})},
                SIDECAR_UNITS: {(spec.measurement if k == "y" else k): v
                                for k, v in (meta.get(SIDECAR_UNITS) or {}).items()}}
    where = path if path.suffix == ".mat" else _sidecar_name(path)
    sources = resolve_columns(list(cols), meta, options, where=str(where), error=ExperimentError)
    extra_units = sources.pop("extra_units")
    ours = {name: np.asarray(cols[src.column], float) * src.factor if src.factor != 1.0
            else np.asarray(cols[src.column], float) for name, src in sources.items()}
    used = {src.column for src in sources.values()}
    extra = {k: np.asarray(c, float) for k, c in cols.items() if k not in used}
    return ours, extra, {"sources": sources, "extra_units": extra_units}


def validate_experiment(cols: Mapping[str, np.ndarray], meta: Mapping, path,
                        options: Mapping | None = None) -> Experiment:
    """Check the columns and metadata of one experiment and build the :class:`Experiment`.

    Parameters
    ----------
    cols : mapping
        Column name -> samples, in the file's names and units.
    meta : mapping
        The sidecar's metadata (``kind``, ``sample_time`` [s], optional ``columns`` and
        ``units``, ...).
    path : str or Path
        Where it came from, for the messages.
    options : mapping, optional
        ``{"columns": {...}, "units": {...}, "kind": ...}`` given on the command line (the
        same as the sidecar's; a disagreement with it is refused).

    Raises
    ------
    ExperimentError
        Naming ``path`` and the problem: unknown kind, missing column, a mapping to a missing
        column, an unknown or conflicting unit, NaN/inf, empty, non-increasing or irregular
        time (with the factor when the time column is in another unit than ``sample_time``),
        constant voltage where the kind needs excitation.
    """
    path = Path(path)
    options = dict(options or {})
    kind_opt = options.pop("kind", None)
    meta = dict(meta)
    if kind_opt is not None:
        if meta.get("kind") not in (None, kind_opt):
            raise _err(path, f"conflicting kinds: the metadata says {meta['kind']!r}, --kind says {kind_opt!r}: "
                             "give one")
        meta["kind"] = kind_opt
    kind, spec = _kind_spec(path, meta, cols)
    ours, extra, how = _map_columns(cols, meta, path, spec, options)
    needed = [TIME, VOLTAGE, spec.measurement]
    missing = [c for c in needed if c not in ours]
    if missing:
        raise _err(path, f"missing column(s) {missing} for kind '{kind}': "
                         f"expected columns {needed} (+ optional 'reference', 'force'); found {list(cols)}; "
                         "map a column of the file with \"columns\" in the sidecar or --column NAME=COLUMN")
    n = len(ours[TIME])
    if n < 2:
        raise _err(path, f"only {n} sample(s): an experiment needs at least 2")
    for name, col in {**ours, **extra}.items():
        if len(col) != n:
            raise _err(path, f"column '{name}' has {len(col)} samples, 'time' has {n}")
        bad = np.flatnonzero(~np.isfinite(col))
        if bad.size:
            raise _err(path, f"column '{name}' is not finite (NaN or inf) at row {bad[0] + 2} "
                             f"(time index {bad[0]}); {bad.size} such value(s): remove or repair them")
    t = ours[TIME]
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
    _time_unit_mistake(path, float(np.median(dt)), Ts, how["sources"][TIME])
    off = np.flatnonzero(np.abs(dt - Ts) > TIME_TOLERANCE * Ts)
    if off.size:
        k = np.arange(n) * Ts
        clock = float(np.median(t - k)) + k  # the clock's phase from all samples, not from the first alone
        slip = float(np.max(np.abs(t - clock)))
        i = off[0]
        if slip > JITTER_SLOT * Ts:
            raise _err(path, f"irregular time at row {i + 3}: step {dt[i]:.6g} s where sample_time is {Ts:.6g} s "
                             f"({off.size} irregular step(s); a sample {slip / Ts:.3g} sample times from the regular "
                             f"clock t0 + k*sample_time); resample the record or fix 'sample_time'")
        warnings.warn(f"{path}: the time column jitters ({off.size} steps off sample_time {Ts:.6g} s, every sample "
                      f"within {slip / Ts:.3g} sample times of t0 + k*sample_time): read on that regular clock",
                      JitterWarning, stacklevel=3)
        t = clock
    v = ours[VOLTAGE]
    if spec.needs_excitation and np.ptp(v) == 0.0:
        raise _err(path, f"voltage is constant ({v[0]:g} V) but kind '{kind}' needs excitation: "
                         "log the voltage actually applied")
    meta["sample_time"] = Ts
    sources = how["sources"]
    exp = Experiment(
        path.stem, kind, t, v, ours[spec.measurement], Ts, ours.get(REFERENCE), ours.get(FORCE),
        extra, meta, path, sources=MappingProxyType(sources), extra_units=MappingProxyType(how["extra_units"]),
    )
    return replace(exp, implausible=tuple(plausibility(exp)))


def _time_unit_mistake(path: Path, step: float, Ts: float, src: ColumnSource) -> None:
    """Refuse a time column whose step is ``sample_time`` times a power of 1000 (a unit mistake)."""
    ratio = step / Ts
    if not 0.5 < ratio < 2.0:
        k = round(math.log10(ratio) / 3.0)
        if k != 0 and abs(math.log10(ratio) - 3 * k) < 0.05:
            unit = {1: "ms", 2: "us"}.get(k, "") if src.unit == "s" else ""
            hint = (f"is the time column in {unit}? give \"units\": {{\"time\": \"{unit}\"}} or --unit time={unit}"
                    if unit else "check the time column's unit (\"units\": {\"time\": ...}) and 'sample_time' [s]")
            raise _err(path, f"the time column '{src.column}' steps by {step:.6g} s (read in {src.unit}) but "
                             f"sample_time is {Ts:.6g} s, a factor {ratio:.4g}: {hint}")


def quantum(y: np.ndarray) -> float:
    """A record's quantum: the smallest nonzero step between its samples (a quantised sensor's resolution;
    0 for a constant record).

    Parameters
    ----------
    y : numpy.ndarray
        The record's samples.
    """
    steps = np.abs(np.diff(np.asarray(y, float)))
    return float(steps[steps > 0].min()) if np.any(steps > 0) else 0.0


#: A run of at least this many identical samples at the measured output's largest or smallest value, in a
#: record whose noise exceeds its quantum, is a clipped sensor or ADC (:func:`_clipped`).
CLIP_RUN = 20


def _clipped(y: np.ndarray, name: str) -> list[str]:
    """The ends of the output where it was clipped: a run of :data:`CLIP_RUN` identical samples at its
    largest or smallest value (the leading run, a rest before the excitation, left out).  Only in a record
    whose noise (second differences, rms/sqrt(6)) exceeds its quantum (the smallest nonzero step): white
    noise of rms s >= q repeats a value 20 times in a row with probability below 0.4^19 ~ 3e-8, a clipped
    sensor does it at every sample beyond its range.  A quantised record quieter than its quantum (an
    encoder) repeats values anyway and is not judged."""
    y = np.asarray(y, float)
    if len(y) < 3 * CLIP_RUN:
        return []
    if not float(np.sqrt(np.mean(np.diff(y, 2) ** 2) / 6.0)) > quantum(y):
        return []
    lead = int(np.argmax(y != y[0])) if np.any(y != y[0]) else len(y)
    body = y[lead:]
    out = []
    for end, v in (("largest", float(np.max(body))), ("smallest", float(np.min(body)))):
        at = np.concatenate([[0], (body == v).astype(np.int8), [0]])
        edges = np.flatnonzero(np.diff(at))
        runs = edges[1::2] - edges[::2]
        if runs.size and runs.max() >= CLIP_RUN:
            out.append(f"{name} sits at its {end} value {v:.6g} for {int(runs.max())} samples in a row "
                       f"({int((body == v).sum())} in all) in a record noisier than its quantum: a clipped "
                       "(saturated) or stuck sensor or ADC? fit a --segment without it, or record within the sensor's range")
    return out


def plausibility(exp: Experiment) -> list[str]:
    """Findings that make a unit mistake more likely than a measurement (:data:`PLAUSIBLE`), or a clipped
    output (:func:`_clipped`).

    Parameters
    ----------
    exp : Experiment
        The record (SI).

    Returns
    -------
    list of str
        One message per finding, naming the column, what was read and the likely fix; empty
        when the record is plausible.
    """
    found = []
    src = exp.sources

    def read_as(name):
        s = src.get(name)
        if s is None:
            return ""
        how = f"'{s.column}' read in {s.unit}" + (f" ({s.given} units)" if s.given else " (no unit given: SI assumed)")
        return how

    for name, s in src.items():
        announced = unit_in_name(s.column, COLUMN_QUANTITY.get(name))
        if announced and announced != s.unit and _factor(announced) != s.factor:
            found.append(f"column {read_as(name)}, but its name says {announced}: give \"units\": "
                         f"{{\"{name}\": \"{announced}\"}} or --unit {name}={announced}")
    y = exp.measurement
    span = float(np.ptp(y))
    if exp.measurement_name == POSITION:
        stroke = exp.metadata.get("stroke", PLAUSIBLE["position_span"])
        stroke = float(stroke) if isinstance(stroke, (int, float)) and stroke > 0 else PLAUSIBLE["position_span"]
        if span > stroke:
            found.append(f"position spans {si_format(span, 'm')} peak to peak, beyond a piezo stage's stroke "
                         f"({si_format(stroke, 'm')}; set \"stroke\" [m] in the sidecar for yours): column "
                         f"{read_as(POSITION)}; is the unit right?")
        elif KINDS[exp.kind].needs_excitation and span < PLAUSIBLE["position_step"]:
            found.append(f"position spans only {si_format(span, 'm')}, below the stage's smallest step "
                         f"({si_format(PLAUSIBLE['position_step'], 'm')}): column {read_as(POSITION)}; is the unit right?")
    elif span > PLAUSIBLE["angle_span"]:
        found.append(f"angle spans {span:.4g} rad ({span / (2 * math.pi):.3g} turns): column {read_as(ANGLE)}; "
                     "degrees? give \"units\": {\"angle\": \"deg\"}")
    vmax = float(np.max(np.abs(exp.voltage)))
    if vmax > PLAUSIBLE["voltage_abs"]:
        found.append(f"voltage reaches {vmax:.4g} V, beyond any piezo or motor amplifier "
                     f"({PLAUSIBLE['voltage_abs']:g} V): column {read_as(VOLTAGE)}; millivolts? give "
                     "\"units\": {\"voltage\": \"mV\"}")
    if exp.sample_time > PLAUSIBLE["sample_time"]:
        found.append(f"sample time {si_format(exp.sample_time, 's')} ({1 / exp.sample_time:.3g} Hz) is too slow "
                     f"to show the stage's dynamics (>= {1 / PLAUSIBLE['sample_time']:g} Hz expected): column "
                     f"{read_as(TIME)}; milliseconds? give \"units\": {{\"time\": \"ms\"}}")
    if exp.duration > PLAUSIBLE["duration"]:
        found.append(f"the record lasts {exp.duration:.4g} s ({exp.duration / 3600:.3g} h): column "
                     f"{read_as(TIME)}; milliseconds? give \"units\": {{\"time\": \"ms\"}}")
    return found + _clipped(y, exp.measurement_name)


def _factor(unit: str) -> float:
    """The SI factor of a unit of any quantity (:data:`UNITS`)."""
    return next(us[unit] for us in UNITS.values() if unit in us)


def si_format(value: float, unit: str, digits: int = 4) -> str:
    """``value`` with an SI prefix: ``si_format(2e-5, "m") == "20 µm"``.

    Parameters
    ----------
    value : float
        In ``unit``.
    unit : str
        SI unit.
    digits : int, optional
        Significant digits.

    Returns
    -------
    str
    """
    if value == 0 or not math.isfinite(value):
        return f"{value:g} {unit}"
    value = float(f"{value:.{digits}g}")  # 999.99999 Hz is 1 kHz
    e = int(math.floor(math.log10(abs(value)) / 3.0)) * 3
    e = max(-9, min(3 if unit != "m" else 0, e))
    prefix = {-9: "n", -6: "µ", -3: "m", 0: "", 3: "k"}[e]
    return f"{value / 10.0 ** e:.{digits}g} {prefix}{unit}"


def load_experiment(path: str | Path, *, columns: Mapping[str, str] | None = None,
                    units: Mapping[str, str] | None = None, kind: str | None = None) -> Experiment:
    """Load and validate ``NAME.csv`` (+ ``NAME.json``) or ``NAME.mat``, in SI.

    Parameters
    ----------
    path : str or Path
        The ``.csv`` or ``.mat`` file (or the ``.json`` sidecar of a ``.csv``).
    columns : mapping, optional
        Our column name -> the file's (``{"position": "x_um"}``), as the sidecar's ``"columns"``.
    units : mapping, optional
        Column -> unit (``{"position": "um", "time": "ms"}``, :data:`UNITS`), as the sidecar's
        ``"units"``.
    kind : str, optional
        The experiment kind, as the sidecar's ``"kind"`` (for a file without sidecar).

    Returns
    -------
    Experiment
        Its :attr:`Experiment.implausible` lists findings that look like a unit mistake (each
        also issued as a :class:`PlausibilityWarning`).
    """
    path = Path(path)
    if path.suffix == ".json":
        path = path.with_suffix(".csv")
    if not path.is_file():
        raise ExperimentError(f"{path}: no such experiment file")
    if path.suffix == ".csv":
        sidecar = path.with_suffix(".json")
        meta = _read_json(sidecar) if sidecar.is_file() or kind is None else {}
        cols = read_csv(path, ExperimentError, rows_ended=meta.get("source") == LOG_SOURCE)
    elif path.suffix == ".mat":
        cols, meta = _read_mat(path)
    else:
        raise _err(path, "unknown experiment file type: use NAME.csv (+ NAME.json) or NAME.mat")
    options = {k: v for k, v in ((SIDECAR_COLUMNS, columns), (SIDECAR_UNITS, units), ("kind", kind)) if v}
    exp = validate_experiment(cols, meta, path, options)
    for msg in exp.implausible:
        warnings.warn(f"{path}: {msg}", PlausibilityWarning, stacklevel=2)
    return exp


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
    meta = {k: v for k, v in exp.metadata.items() if k not in (SIDECAR_COLUMNS, SIDECAR_UNITS, "iddata")}
    meta.update(kind=exp.kind, sample_time=exp.sample_time)
    units = {n: SI_UNITS[COLUMN_QUANTITY[n]] for n in cols if COLUMN_QUANTITY.get(n)}
    ref = exp.sources.get(REFERENCE)
    if ref is not None and ref.unit:
        units[REFERENCE] = next(SI_UNITS[q] for q, us in UNITS.items() if ref.unit in us)
    units.update({n: u for n, u in exp.extra_units.items() if n in cols})
    if exp.sources or exp.metadata.get(SIDECAR_UNITS):
        meta[SIDECAR_UNITS] = units  # what was read is written in SI, under our names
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
