"""Parameter sets of the master (eqs 2-4, 7-8) and of the LuGre slave (eqs 5-6).

A :class:`ParameterSet` is an ordered mapping ``name -> value`` for one model, validated
against the specification :data:`MASTER_SPEC` / :data:`SLAVE_SPEC` (unit, physical bound,
meaning).  It loads from and saves to TOML or JSON; the JSON shape is the one the
identification writes (``{"model": ..., "parameters": {NAME: {"value": ...}}}``), and a
plain ``{NAME: value}`` table is accepted too.

The paper's Tables I-III are the preset :func:`paper_parameters`.
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Mapping

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

import tomli_w

__all__ = [
    "ParameterSpec",
    "ParameterError",
    "ParameterSet",
    "MASTER_SPEC",
    "SLAVE_SPEC",
    "SPECS",
    "paper_parameters",
    "position_scale",
    "master_physical",
    "load_parameters",
    "save_parameters",
]


class ParameterError(ValueError):
    """A parameter value or parameter file is not acceptable; the message names it."""


@dataclass(frozen=True)
class ParameterSpec:
    """Specification of one model parameter.

    Parameters
    ----------
    name : str
        The parameter's name in files and APIs (DESIGN.md).
    unit : str
        SI unit.
    bound : str
        ``"positive"`` (> 0) or ``"nonnegative"`` (>= 0).
    description : str
        What it is, with the paper's equation.
    """

    name: str
    unit: str
    bound: str
    description: str

    def check(self, value: float, where: str = "") -> float:
        """Return ``value`` as float or raise :class:`ParameterError` naming it."""
        place = f" in {where}" if where else ""
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParameterError(
                f"parameter '{self.name}'{place} must be a number [{self.unit}], got {value!r}"
            ) from None
        if not math.isfinite(v):
            raise ParameterError(
                f"parameter '{self.name}'{place} must be finite, got {v}: give a finite value in {self.unit}"
            )
        if self.bound == "positive" and v <= 0.0:
            raise ParameterError(
                f"parameter '{self.name}'{place} must be > 0 ({self.description}), got {v}"
            )
        if self.bound == "nonnegative" and v < 0.0:
            raise ParameterError(
                f"parameter '{self.name}'{place} must be >= 0 ({self.description}), got {v}"
            )
        return v


def _spec(*rows: tuple[str, str, str, str]) -> dict[str, ParameterSpec]:
    return {r[0]: ParameterSpec(*r) for r in rows}


#: Master DC motor, first-order velocity model (2)-(3) and Newton's law (4).
MASTER_SPEC: dict[str, ParameterSpec] = _spec(
    ("a", "1/s", "positive", "pole of the velocity model k/(s+a), eq. (2)"),
    ("k", "rad/(V*s^2)", "positive", "voltage gain of the velocity model, eq. (2)"),
    ("J", "kg*m^2", "positive", "rotor inertia J_theta (datasheet), eq. (4)"),
    ("L_eff", "m", "positive", "effective arm of the operator's force F1, eq. (4)"),
)

#: Slave piezo stage: linear part (5) and LuGre hysteresis (6).
SLAVE_SPEC: dict[str, ParameterSpec] = _spec(
    ("M2", "kg", "positive", "slave inertia, eq. (5)"),
    ("B2", "N*s/m", "nonnegative", "slave viscous damping, eq. (5)"),
    ("K2", "N/m", "positive", "slave stiffness, eq. (5)"),
    ("K_prime", "N/V", "positive", "voltage-to-force factor K', eq. (5)"),
    ("sigma0", "N/m", "positive", "LuGre bristle stiffness, eq. (6)"),
    ("sigma1", "N*s/m", "nonnegative", "LuGre bristle damping, eq. (6)"),
    ("sigma2", "N*s/m", "nonnegative", "LuGre viscous term, eq. (6)"),
    ("Fc", "N", "positive", "LuGre Coulomb level F_C, eq. (6)"),
    ("Fs", "N", "positive", "LuGre static level F_S, eq. (6)"),
    ("v_st", "m/s", "positive", "LuGre Stribeck velocity v_St, eq. (6)"),
)

SPECS: dict[str, dict[str, ParameterSpec]] = {"master": MASTER_SPEC, "slave": SLAVE_SPEC}


class ParameterSet(Mapping[str, float]):
    """Validated, ordered parameter values of one model.

    Parameters
    ----------
    model : {"master", "slave"}
        Which model the values belong to.
    values : mapping
        ``name -> value``; every name of the model's specification is required and no
        other name is allowed.
    source : str, optional
        Where the values came from (file name, preset), used in error messages.
    """

    def __init__(self, model: str, values: Mapping[str, float], source: str = "") -> None:
        if model not in SPECS:
            raise ParameterError(
                f"unknown model {model!r}{_in(source)}: expected one of {sorted(SPECS)}"
            )
        spec = SPECS[model]
        unknown = [n for n in values if n not in spec]
        if unknown:
            raise ParameterError(
                f"unknown {model} parameter(s) {unknown}{_in(source)}: expected names {list(spec)}"
            )
        missing = [n for n in spec if n not in values]
        if missing:
            raise ParameterError(
                f"missing {model} parameter(s) {missing}{_in(source)}: every one of {list(spec)} is needed"
            )
        self.model = model
        self.source = source
        self._values = {n: spec[n].check(values[n], source) for n in spec}

    # Mapping interface -------------------------------------------------------------
    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __repr__(self) -> str:
        body = ", ".join(f"{n}={v:.6g}" for n, v in self._values.items())
        return f"ParameterSet({self.model!r}, {body})"

    @property
    def names(self) -> list[str]:
        """Parameter names in the model's canonical order."""
        return list(self._values)

    def vector(self) -> list[float]:
        """Values in canonical order (the order of the CasADi parameter vector)."""
        return list(self._values.values())

    def replace(self, **changes: float) -> "ParameterSet":
        """Return a copy with some values changed (validated again)."""
        new = dict(self._values)
        new.update(changes)
        return ParameterSet(self.model, new)

    def scaled(self, factor: float, names: list[str] | None = None) -> "ParameterSet":
        """Return a copy with the given (default: all) values multiplied by ``factor``."""
        names = self.names if names is None else names
        return self.replace(**{n: self._values[n] * factor for n in names})

    def units(self) -> dict[str, str]:
        """Unit of each parameter."""
        return {n: SPECS[self.model][n].unit for n in self._values}

    def to_dict(self) -> dict:
        """The JSON/TOML shape: ``{"model", "parameters": {NAME: {"value", "unit"}}}``."""
        spec = SPECS[self.model]
        return {
            "model": self.model,
            "parameters": {
                n: {"value": v, "unit": spec[n].unit} for n, v in self._values.items()
            },
        }


def _in(source: str) -> str:
    return f" in {source}" if source else ""


def position_scale(L_eff: float, stroke: float = 100e-6, master_range: float = math.pi) -> float:
    """Position scaling k_p of section 8: ``master_range`` radians of the master map onto the
    slave's ``stroke`` metres, Q1 = k_p * L_eff * theta  (Table IV: k_p = 1e-4/(L_eff*pi))."""
    return stroke / (L_eff * master_range)


def master_physical(p: Mapping[str, float], k_p: float | None = None) -> dict[str, float]:
    """Physical and scaled master parameters from ``a, k, J, L_eff``.

    B = a*J and K = k*J (comparison of (3) and (4)); M1 = J/(k_p*L_eff^2) and
    B1 = B/(k_p*L_eff^2) (eq. 8).  ``k_p`` defaults to :func:`position_scale`.

    Returns
    -------
    dict
        ``{"B", "K", "k_p", "M1", "B1"}``.
    """
    kp = position_scale(p["L_eff"]) if k_p is None else float(k_p)
    B = p["a"] * p["J"]
    K = p["k"] * p["J"]
    denom = kp * p["L_eff"] ** 2
    return {"B": B, "K": K, "k_p": kp, "M1": p["J"] / denom, "B1": B / denom}


_PRESET_DIR = Path(__file__).with_name("presets")


def paper_parameters(model: str) -> ParameterSet:
    """The paper's identified values: Table I (master) or Tables II-III (slave)."""
    return load_parameters(_PRESET_DIR / f"paper_{model}.toml")


def _parse(data: Mapping, source: str, model: str | None) -> ParameterSet:
    if not isinstance(data, Mapping):
        raise ParameterError(f"{source}: expected a table/object at top level")
    file_model = data.get("model", model)
    if file_model is None:
        raise ParameterError(f"{source}: missing key 'model' (\"master\" or \"slave\")")
    if model is not None and file_model != model:
        raise ParameterError(f"{source}: holds a {file_model!r} parameter set, expected {model!r}")
    table = data.get("parameters")
    if not isinstance(table, Mapping):
        raise ParameterError(f"{source}: missing table 'parameters' with NAME = value entries")
    values = {}
    for name, entry in table.items():
        if isinstance(entry, Mapping):
            if "value" not in entry:
                raise ParameterError(f"{source}: parameter '{name}' has no 'value'")
            values[name] = entry["value"]
        else:
            values[name] = entry
    return ParameterSet(file_model, values, source)


def load_parameters(path: str | Path, model: str | None = None) -> ParameterSet:
    """Load a parameter set from a ``.toml`` or ``.json`` file.

    Parameters
    ----------
    path : str or Path
        File written by :func:`save_parameters` or ``telemicro-id fit``.
    model : {"master", "slave"}, optional
        Refuse a file of the other model.
    """
    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"parameter file {path} does not exist")
    text = path.read_text()
    try:
        if path.suffix == ".toml":
            data = tomllib.loads(text)
        elif path.suffix == ".json":
            data = json.loads(text)
        else:
            raise ParameterError(f"{path}: unknown parameter file type, use .toml or .json")
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ParameterError(f"{path}: not valid {path.suffix[1:].upper()}: {exc}") from None
    return _parse(data, str(path), model)


def save_parameters(params: ParameterSet, path: str | Path, extra: Mapping | None = None) -> Path:
    """Write ``params`` (plus optional top-level ``extra`` entries) to TOML or JSON.

    The file is written to a temporary name and renamed, so an existing good file is never
    left half-written.
    """
    path = Path(path)
    data = params.to_dict()
    if extra:
        data.update(extra)
    if path.suffix == ".toml":
        text = tomli_w.dumps(data)
    elif path.suffix == ".json":
        text = json.dumps(data, indent=2) + "\n"
    else:
        raise ParameterError(f"{path}: unknown parameter file type, use .toml or .json")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return path
