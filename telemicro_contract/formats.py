"""File formats that cross stages: logged experiments and the C loop's cycle log.

Experiments (``telemicro_id.experiments``, docs/identification.md): ``NAME.csv`` with a header row
-- :data:`TIME` [s], :data:`VOLTAGE` [V] (the actuator voltage actually applied) and the
measurement, :data:`ANGLE` [rad] (master) or :data:`POSITION` [m] (slave); optional
:data:`REFERENCE` and :data:`FORCE` and any further named columns -- plus ``NAME.json`` with
``kind`` (:data:`KINDS`) and ``sample_time``.

The C loop's log (``telemicro_runtime/c/tm_main.c``, docs/runtime.md) is such an experiment, of
kind :data:`LOG_KIND`: its first columns are :data:`LOG_COLUMNS` (the slave's voltage, position
and force under the experiment names, so ``telemicro-id`` reads it as a slave record), then
``cmd_<name>`` for each extra command, ``state_<name>`` and ``diag_<name>`` of the controller.

A logger's own file (docs/your_data.md): the sidecar's :data:`SIDECAR_COLUMNS` maps our column
names to the file's (``{"position": "x_um"}``) and :data:`SIDECAR_UNITS` gives the unit of a
column (``{"position": "um"}``) from :data:`UNITS`; :func:`resolve_columns` checks both (and the
same given as command-line options) and says how each of our columns is read and scaled to SI.
:data:`PLAUSIBLE` holds the bounds beyond which a record is more likely a unit mistake than a
measurement of this kind of rig.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping

__all__ = [
    "TIME", "VOLTAGE", "ANGLE", "POSITION", "REFERENCE", "FORCE",
    "KindSpec", "KINDS", "TIME_TOLERANCE",
    "LogColumn", "LOG_COLUMNS", "LOG_KIND", "LOG_SOURCE", "LOG_PREFIXES", "log_units",
    "UNITS", "SI_UNITS", "COLUMN_QUANTITY", "SIDECAR_COLUMNS", "SIDECAR_UNITS", "ColumnSource",
    "resolve_columns", "unit_factor", "unit_in_name", "PLAUSIBLE",
]

TIME, VOLTAGE, ANGLE, POSITION, REFERENCE, FORCE = "time", "voltage", "angle", "position", "reference", "force"


@dataclass(frozen=True)
class KindSpec:
    """What an experiment kind contains.

    Parameters
    ----------
    model : {"master", "slave"}
        The model it identifies.
    measurement : str
        Its measured column (:data:`ANGLE` or :data:`POSITION`).
    needs_excitation : bool
        Whether the voltage must vary (an identification experiment needs excitation).
    description : str
        What it is, with the paper's section.
    """

    model: str
    measurement: str
    needs_excitation: bool
    description: str


#: The experiment kinds telemicro knows (paper section 3 plus free-form responses and rig logs).
KINDS: Mapping[str, KindSpec] = MappingProxyType({
    "master_step": KindSpec("master", ANGLE, True, "master voltage step (paper section 3.2: 24 V)"),
    "master_response": KindSpec("master", ANGLE, True, "master response to any voltage"),
    "slave_step": KindSpec("slave", POSITION, True,
                           "slave step, possibly in a P loop (paper section 3.4.1: P = 1.031, 52 V)"),
    "slave_sine": KindSpec("slave", POSITION, True, "slave sine, hysteresis loop (paper section 3.4.2)"),
    "slave_response": KindSpec("slave", POSITION, True, "slave response to any voltage"),
    "slave_rest": KindSpec("slave", POSITION, False, "slave at rest (noise record)"),
})

#: Relative tolerance on the spacing of the time column against ``sample_time``.
TIME_TOLERANCE = 1e-3


@dataclass(frozen=True)
class LogColumn:
    """One fixed column of the C loop's log.

    Parameters
    ----------
    name : str
        CSV header.
    c_id : str
        Its index constant in the generated ``tm_contract.h``.
    unit : str
        Unit (empty for a flag).
    meaning : str
        What is logged.
    """

    name: str
    c_id: str
    unit: str
    meaning: str


#: The log's fixed columns, in order (the generated C enum follows it).
LOG_COLUMNS = (
    LogColumn(TIME, "COL_TIME", "s", "controller time of the cycle"),
    LogColumn("period", "COL_PERIOD", "", "deadline (period) index; skips the periods a late cycle missed"),
    LogColumn("theta", "COL_THETA", "rad", "master angle as read"),
    LogColumn(POSITION, "COL_POSITION", "m", "slave position q2 as read"),
    LogColumn("F1", "COL_F1", "N", "operator force as read"),
    LogColumn(FORCE, "COL_FORCE", "N", "environment force F2 as read"),
    LogColumn("T1", "COL_T1", "N", "master command after (49) and saturation"),
    LogColumn("T2", "COL_T2", "N", "slave command after saturation"),
    LogColumn("cmd_master_voltage", "COL_CMD_VM", "V", "master voltage the controller asked for"),
    LogColumn("cmd_slave_voltage", "COL_CMD_VS", "V", "slave voltage the controller asked for"),
    LogColumn("master_voltage", "COL_VM", "V", "master voltage written to the rig"),
    LogColumn(VOLTAGE, "COL_VOLTAGE", "V", "slave voltage written to the rig"),
    LogColumn("saturated", "COL_SATURATED", "", "1 when the runtime clamped a voltage"),
    LogColumn("latency_us", "COL_LATENCY", "us", "wake-up latency of the cycle"),
    LogColumn("compute_us", "COL_COMPUTE", "us", "compute time of the cycle"),
)
#: The experiment kind of a log (a closed-loop slave record).
LOG_KIND = "slave_response"
#: The sidecar's ``source`` of a log: its writer ends every row, so a last row without an end of line
#: was cut by a crash, however many fields it has (a value cut inside its ``%.17g`` digits is still a
#: number, but a wrong one).
LOG_SOURCE = "telemicro_rt"
#: Prefixes of the columns after the fixed ones: extra commands, controller state, diagnostics.
LOG_PREFIXES = ("cmd_", "state_", "diag_")


def log_units() -> dict:
    """``{column: unit}`` of the log's fixed columns that have a unit (the sidecar's ``units``).

    Returns
    -------
    dict
    """
    return {c.name: c.unit for c in LOG_COLUMNS if c.unit and c.name != "period"}


#: Units a sidecar's ``"units"`` (or ``--unit``) may give, per quantity: unit -> factor to SI.
#: The micro prefix may be written ``u``, ``µ`` (micro sign) or ``μ`` (Greek mu).
UNITS: Mapping[str, Mapping[str, float]] = MappingProxyType({
    "time": MappingProxyType({"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "μs": 1e-6}),
    "position": MappingProxyType({"m": 1.0, "mm": 1e-3, "um": 1e-6, "µm": 1e-6, "μm": 1e-6, "nm": 1e-9}),
    "angle": MappingProxyType({"rad": 1.0, "deg": math.pi / 180.0}),
    "voltage": MappingProxyType({"V": 1.0, "mV": 1e-3}),
    "force": MappingProxyType({"N": 1.0, "mN": 1e-3}),
})
#: The SI unit of each quantity (what an :class:`~telemicro_id.experiments.Experiment` holds).
SI_UNITS: Mapping[str, str] = MappingProxyType(
    {q: next(u for u, f in units.items() if f == 1.0) for q, units in UNITS.items()})
#: Our columns and their quantity (``None``: the reference is whatever its unit says; SI when none).
COLUMN_QUANTITY: Mapping[str, str | None] = MappingProxyType({
    TIME: "time", VOLTAGE: "voltage", ANGLE: "angle", POSITION: "position", FORCE: "force", REFERENCE: None})
#: Sidecar keys: our column name -> the file's column name, and column -> unit.
SIDECAR_COLUMNS, SIDECAR_UNITS = "columns", "units"


@dataclass(frozen=True)
class ColumnSource:
    """How one of our columns is read from a file.

    Parameters
    ----------
    name : str
        Our column name (:data:`COLUMN_QUANTITY`).
    column : str
        The file's column it is read from.
    unit : str
        The unit it is logged in (the SI unit when none was given).
    factor : float
        Multiplier to SI.
    given : str
        Where the unit came from (``"sidecar"``, ``"option"``, ``"file"``) or ``""`` (assumed SI).
    """

    name: str
    column: str
    unit: str
    factor: float
    given: str


def _allowed(quantity: str | None) -> str:
    qs = [quantity] if quantity else [q for q in UNITS if q != "time"]
    return ", ".join(f"{q}: {'/'.join(UNITS[q])}" for q in qs)


def unit_factor(unit: object, quantity: str | None, where: str, error: type) -> tuple[str, float]:
    """``(quantity, factor to SI)`` of ``unit``, or ``error`` naming ``where`` and the allowed units.

    Parameters
    ----------
    unit : object
        The unit as given (a string from :data:`UNITS`).
    quantity : str or None
        The quantity it must be (``None``: any but time).
    where : str
        Who gives it, e.g. ``"f.json: units key 'position'"``.
    error : type
        The :class:`~telemicro_contract.errors.InputError` subclass to raise.

    Returns
    -------
    tuple of (str, float)
    """
    for q in ([quantity] if quantity else [q for q in UNITS if q != "time"]):
        if isinstance(unit, str) and unit.strip() in UNITS[q]:
            return q, UNITS[q][unit.strip()]
    other = [q for q, us in UNITS.items() if isinstance(unit, str) and unit.strip() in us]
    why = f"'{unit}' is a unit of {other[0]}, not of {quantity}" if other else f"unknown unit {unit!r}"
    raise error(f"{where}: {why}; allowed {_allowed(quantity)}")


_NAME_UNIT = re.compile(r"(?:[_ \-]|\(|\[)(?P<u>[a-zA-Zµμ]+)[\)\]]?$")


def unit_in_name(column: str, quantity: str | None) -> str | None:
    """The unit a file's column name announces (``x_um``, ``t [ms]``, ``U(mV)``), else None.

    Parameters
    ----------
    column : str
        The file's column name.
    quantity : str or None
        Look only for units of this quantity (None: any).

    Returns
    -------
    str or None
    """
    m = _NAME_UNIT.search(column)
    if not m:
        return None
    u = m.group("u")
    for q in ([quantity] if quantity else list(UNITS)):
        if u in UNITS[q]:
            return u
    return None


def _pairs(mapping, what: str, where: str, error: type) -> dict:
    if mapping is None:
        return {}
    if not isinstance(mapping, Mapping) or not all(isinstance(k, str) and isinstance(v, str)
                                                    for k, v in mapping.items()):
        raise error(f"{where}: '{what}' must map names to strings, e.g. "
                    + ('{"position": "x_um"}' if what == SIDECAR_COLUMNS else '{"position": "um"}')
                    + f", got {mapping!r}")
    return {k.strip(): v.strip() for k, v in mapping.items()}


def resolve_columns(file_columns, sidecar: Mapping, options: Mapping | None = None,
                    where: str = "", error: type = ValueError, option_where: str = "") -> dict:
    """Which file column and unit each of our columns is read from, checked.

    Parameters
    ----------
    file_columns : sequence of str
        The file's column names.
    sidecar : mapping
        The sidecar's metadata; its :data:`SIDECAR_COLUMNS` and :data:`SIDECAR_UNITS` are used.
    options : mapping, optional
        The same given on the command line: ``{"columns": {...}, "units": {...}}``.
    where : str
        The sidecar (for the messages), e.g. ``"f.json"``.
    error : type
        The :class:`~telemicro_contract.errors.InputError` subclass to raise.
    option_where : str, optional
        How the options are named in messages (default ``--column`` / ``--unit``).

    Returns
    -------
    dict
        ``{our name: ColumnSource}`` for every one of our columns found, and ``{file column:
        unit}`` of further columns under the key ``"extra_units"``.

    Raises
    ------
    InputError
        (``error``) for a mapping to a column the file does not have, a mapping of a name we do
        not know, a column mapped twice, an unknown unit or one of the wrong quantity, and the same
        column given two different units or sources (sidecar against option, or under two names).
    """
    options = options or {}
    files = list(file_columns)
    col_s = _pairs(sidecar.get(SIDECAR_COLUMNS), SIDECAR_COLUMNS, where, error)
    unit_s = _pairs(sidecar.get(SIDECAR_UNITS), SIDECAR_UNITS, where, error)
    col_o = _pairs(options.get(SIDECAR_COLUMNS), SIDECAR_COLUMNS, option_where or "--column", error)
    unit_o = _pairs(options.get(SIDECAR_UNITS), SIDECAR_UNITS, option_where or "--unit", error)
    ours = list(COLUMN_QUANTITY)
    mapping: dict[str, tuple[str, str]] = {}
    for src, label in ((col_s, f"{where}: columns key"), (col_o, "--column")):
        for name, col in src.items():
            if name not in COLUMN_QUANTITY:
                raise error(f"{label} '{name}': not one of our columns; map one of {ours} to a column of the file")
            if col not in files:
                raise error(f"{label} '{name}': the file has no column '{col}'; its columns are {files}")
            if name in mapping and mapping[name][0] != col:
                raise error(f"conflicting columns for '{name}': {mapping[name][1]} says '{mapping[name][0]}', "
                            f"{label} '{name}' says '{col}': give one")
            mapping[name] = (col, f"{label} '{name}'")
    taken: dict[str, str] = {}
    for name, (col, _) in mapping.items():
        if col in taken:
            raise error(f"column '{col}' is mapped to both '{taken[col]}' and '{name}': map each column once")
        taken[col] = name
    for name in ours:
        if name not in mapping and name in files and name not in taken:
            mapping[name] = (name, "")
    by_file = {col: name for name, (col, _) in mapping.items()}
    units: dict[str, tuple[str, str]] = {}
    extra_units: dict[str, str] = {}
    for src, label, given in ((unit_s, f"{where}: units key", "sidecar"), (unit_o, "--unit", "option")):
        for key, unit in src.items():
            name = key if key in mapping else by_file.get(key)
            if name is None:
                if key in files:  # a further column: its unit is recorded, not converted
                    extra_units[key] = unit
                    continue
                if key in COLUMN_QUANTITY:
                    continue  # a unit for a column this file does not have (e.g. optional force)
                raise error(f"{label} '{key}': neither one of our columns {ours} nor a column of the file {files}")
            if name in units and units[name][0] != unit:
                raise error(f"conflicting units for '{name}': {units[name][1]} says '{units[name][0]}', "
                            f"{label} '{key}' says '{unit}': give one")
            units[name] = (unit, f"{label} '{key}'", given)
    out: dict = {}
    for name, (col, _) in sorted(mapping.items(), key=lambda kv: ours.index(kv[0])):
        quantity = COLUMN_QUANTITY[name]
        if name in units:
            unit, label, given = units[name]
            _, factor = unit_factor(unit, quantity, label, error)
        else:
            unit, factor, given = (SI_UNITS[quantity] if quantity else ""), 1.0, ""
        out[name] = ColumnSource(name, col, unit, factor, given)
    out["extra_units"] = extra_units
    return out


#: Plausibility bounds of a record of this kind of rig (SI): beyond them a unit mistake is more
#: likely than a measurement.  ``position_span``: the paper's stage (PI P-611.1S) travels 100 um,
#: piezo micromanipulator stages well under 1 mm (a sidecar's ``"stroke"`` [m] sets the actual
#: stage's); ``position_step``: the stage's smallest step (0.1 nm) -- a record that moves less
#: is not excited; ``angle_span``: 1000 rad, 160 turns of the master motor (the 24 V step turns
#: 40 rad in 0.2 s); ``voltage_abs``: piezo amplifiers give at most about 1 kV; ``sample_time``:
#: slower than 100 Hz cannot show the stage's dynamics (the loop runs at 10 kHz, the measured
#: piezo-dbo data at 200 Hz); ``duration``: an hour.
PLAUSIBLE: Mapping[str, float] = MappingProxyType({
    "position_span": 1e-3, "position_step": 1e-10, "angle_span": 1000.0, "voltage_abs": 1000.0,
    "sample_time": 1e-2, "duration": 3600.0,
})


def _validate() -> None:
    for q, units in UNITS.items():
        assert list(units.values()).count(1.0) == 1, q
    assert set(COLUMN_QUANTITY) == {TIME, VOLTAGE, ANGLE, POSITION, FORCE, REFERENCE}
    names = [c.name for c in LOG_COLUMNS]
    assert len(set(names)) == len(names) and len({c.c_id for c in LOG_COLUMNS}) == len(names)
    spec = KINDS[LOG_KIND]
    assert spec.model == "slave" and {TIME, VOLTAGE, spec.measurement, FORCE} <= set(names)


_validate()
