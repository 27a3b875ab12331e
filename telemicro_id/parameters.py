"""Parameter sets of the master (eqs. (2)-(4), (7)-(8)) and of the LuGre slave (eqs. (5)-(6)).

A :class:`ParameterSet` is an ordered mapping ``name -> value`` for one model, validated once
against the specification :data:`MASTER_SPEC` / :data:`SLAVE_SPEC` of
:mod:`telemicro_contract.parameters` (unit, physical bound, meaning).  It loads from and saves to
TOML or JSON; the JSON shape is the one the identification writes
(``{"model": ..., "parameters": {NAME: {"value", "unit", "status", ...}}, "identifiability":
{"combinations": [...]}}``), and a plain ``{NAME: value}`` table is accepted too.  A file's units
are checked against the specification, and what the fit said about each parameter (its
``status``, and which combinations alone are identifiable, e.g. ``B2+sigma2``) travels with
the values into the design and the gate.

The paper's Tables I-III are the preset :func:`paper_parameters`.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Iterator, Mapping

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

import tomli_w

from telemicro_contract.io import atomic_write, read_text
from telemicro_contract.parameters import (MASTER_SPEC, SLAVE_COMBINATIONS, SLAVE_SPEC, SPECS, ParameterError,
                                           MAX_CREEP, MAX_ELEMENTS, ParameterSpec, SlaveStructure, structure_of)

__all__ = [
    "ParameterSpec",
    "ParameterError",
    "ParameterSet",
    "MASTER_SPEC",
    "SLAVE_SPEC",
    "SPECS",
    "SlaveStructure",
    "spec_of",
    "paper_parameters",
    "position_scale",
    "master_physical",
    "load_parameters",
    "save_parameters",
]


class ParameterSet(Mapping[str, float]):
    """Validated, ordered parameter values of one model.

    Parameters
    ----------
    model : {"master", "slave"}
        Which model the values belong to.
    values : mapping
        ``name -> value`` in the units of the specification; every name of the model's
        specification is required and no other name is allowed.
    source : str, optional
        Where the values came from (file name, preset), used in error messages.
    status : mapping, optional
        ``name -> status`` as a fit reported it (``"identifiable"``, ``"fixed"``,
        ``"only B2+sigma2 is identifiable (...)"`` ...); kept, not interpreted.
    combinations : sequence of str, optional
        Combinations that alone are identifiable from the data the values were fitted on, e.g.
        ``("B2+sigma2",)`` (names of parameters joined by ``+``).
    """

    def __init__(self, model: str, values: Mapping[str, float], source: str = "",
                 status: Mapping[str, str] | None = None, combinations=()) -> None:
        if model not in SPECS:
            raise ParameterError(
                f"unknown model {model!r}{_in(source)}: expected one of {sorted(SPECS)}"
            )
        spec = spec_of(model, values, source)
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
        #: The slave family member these values describe (None for the master).
        self.structure = structure_of(spec) if model == "slave" else None
        self.source = source
        self._values = {n: spec[n].check(values[n], source) for n in spec}
        self.status = {n: str(v) for n, v in (status or {}).items() if n in spec}
        combos = tuple(str(c) for c in combinations)
        for c in combos:
            parts = c.split("+")
            if len(parts) < 2 or not set(parts) <= set(spec):
                raise ParameterError(f"combination {c!r}{_in(source)}: expected {model} parameter names "
                                     f"joined by '+', e.g. {SLAVE_COMBINATIONS[0].name!r}")
        self.combinations = combos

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

    @property
    def spec(self) -> Mapping[str, ParameterSpec]:
        """The specification these values are checked against (the slave's: its family member's).

        Computed, not stored: a ParameterSet crosses process boundaries (multi-start, sweeps) by
        pickle, and the contract's specifications are read-only mapping proxies."""
        return SPECS[self.model] if self.structure is None else self.structure.spec

    def signs(self) -> tuple:
        """Per parameter +1.0, or -1.0 for a signed coefficient (bound ``"finite"``, e.g. K_quad)
        below zero: a log-scale fit moves |p| and keeps this sign."""
        return tuple(-1.0 if (self.spec[n].bound == "finite" and v < 0) else 1.0 for n, v in self._values.items())

    def replace(self, **changes: float) -> "ParameterSet":
        """A copy with some values changed (validated again).

        Parameters
        ----------
        **changes : float
            ``NAME=value``; the fit's status of a changed parameter is dropped, its
            identifiable combinations are kept (they are a property of the data).

        Returns
        -------
        ParameterSet
        """
        new = dict(self._values)
        new.update(changes)
        status = {n: v for n, v in self.status.items() if n not in changes}
        return ParameterSet(self.model, new, status=status, combinations=self.combinations)

    def extended(self, structure: SlaveStructure, values: Mapping[str, float],
                 source: str = "") -> "ParameterSet":
        """These slave values as another family member: the names of ``structure`` that are not here
        taken from ``values``, names it does not have dropped.

        Parameters
        ----------
        structure : SlaveStructure
            The family member wanted.
        values : mapping
            Values of its names that this set lacks (extra names are ignored).
        source : str, optional
            For messages.

        Returns
        -------
        ParameterSet
        """
        spec = structure.spec
        new = {n: (self._values[n] if n in self._values else values[n]) for n in spec}
        return ParameterSet(self.model, new, source or self.source,
                            {n: v for n, v in self.status.items() if n in spec},
                            [c for c in self.combinations if set(c.split("+")) <= set(spec)])

    def scaled(self, factor: float, names: list[str] | None = None) -> "ParameterSet":
        """A copy with the given (default: all) values multiplied by ``factor``.

        Parameters
        ----------
        factor : float
            The common factor.
        names : list of str, optional
            Which parameters (default all).

        Returns
        -------
        ParameterSet
        """
        names = self.names if names is None else names
        return self.replace(**{n: self._values[n] * factor for n in names})

    def units(self) -> dict[str, str]:
        """Unit of each parameter."""
        return {n: self.spec[n].unit for n in self._values}

    def only_combined(self, name: str) -> bool:
        """Whether the data determined ``name`` only within a combination (e.g. B2 in B2+sigma2).

        Parameters
        ----------
        name : str
            A parameter of the model.

        Returns
        -------
        bool
        """
        return any(name in c.split("+") for c in self.combinations)

    def to_dict(self) -> dict:
        """The JSON/TOML shape: ``{"model", "parameters": {NAME: {"value", "unit"[, "status"]}}}``
        plus ``"identifiability": {"combinations": [{"name"}]}`` when combinations are known."""
        spec = self.spec
        out = {
            "model": self.model,
            "parameters": {
                n: {"value": v, "unit": spec[n].unit, **({"status": self.status[n]} if n in self.status else {})}
                for n, v in self._values.items()
            },
        }
        if self.combinations:
            out["identifiability"] = {"combinations": [{"name": c} for c in self.combinations]}
        return out


def _in(source: str) -> str:
    return f" in {source}" if source else ""


def spec_of(model: str, names, source: str = "") -> Mapping[str, ParameterSpec]:
    """The specification that parameter ``names`` of ``model`` are checked against.

    The master has one; the slave's depends on the family member its names describe
    (:func:`telemicro_contract.parameters.structure_of`: the paper's ten names are the paper's
    slave, ``sigma0_2 ...`` add bristle elements, ``K_quad`` the asymmetric term, ``k_cr_1 ...``
    creep elements).

    Parameters
    ----------
    model : {"master", "slave"}
    names : iterable of str
        The names as read.
    source : str, optional
        For messages.
    """
    if model != "slave":
        return SPECS[model]
    names = list(names)
    unknown = [n for n in names if n not in SlaveStructure(MAX_ELEMENTS, "quadratic", MAX_CREEP, "quadratic").spec]
    if unknown:
        raise ParameterError(f"unknown slave parameter(s) {unknown}{_in(source)}: expected names "
                             f"{list(SLAVE_SPEC)} (plus sigma0_i, sigma1_i, Fc_i, Fs_i for element i >= 2, "
                             "K_quad, K_pos, k_cr_j and tau_cr_j: docs/model_family.md)")
    return structure_of(names, source).spec


def position_scale(L_eff: float, stroke: float = 100e-6, master_range: float = math.pi) -> float:
    """Position scaling k_p of section 8: ``master_range`` radians of the master map onto the

    slave's ``stroke`` metres, Q1 = k_p * L_eff * theta  (Table IV: k_p = 1e-4/(L_eff*pi)).

    Parameters
    ----------
    L_eff : float
        Effective arm of the master [m].
    stroke : float, optional
        Slave stroke [m] (100 um).
    master_range : float, optional
        Master angle mapped onto it [rad] (pi).
    """
    return stroke / (L_eff * master_range)


def master_physical(p: Mapping[str, float], k_p: float | None = None) -> dict[str, float]:
    """Physical and scaled master parameters from ``a, k, J, L_eff``.

    B = a*J and K = k*J (comparison of (3) and (4)); M1 = J/(k_p*L_eff^2) and
    B1 = B/(k_p*L_eff^2) (eq. (8)).  ``k_p`` defaults to :func:`position_scale`.

    Parameters
    ----------
    p : mapping
        ``a`` [1/s], ``k`` [rad/(V*s^2)], ``J`` [kg*m^2], ``L_eff`` [m].
    k_p : float, optional
        Position scale [1/rad] (default :func:`position_scale`).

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
    """The paper's identified values: Table I (master) or Tables II-III (slave).

    Parameters
    ----------
    model : {'master', 'slave'}
        Which table.
    """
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
    spec = SPECS.get(file_model, {})
    if file_model == "slave" and isinstance(table, Mapping):
        try:
            spec = spec_of("slave", table, source)
        except ParameterError:
            pass  # ParameterSet names what is wrong
    values, status = {}, {}
    for name, entry in table.items():
        if isinstance(entry, Mapping):
            if "value" not in entry:
                raise ParameterError(f"{source}: parameter '{name}' has no 'value'")
            values[name] = entry["value"]
            unit = entry.get("unit")
            if unit is not None and name in spec and unit != spec[name].unit:
                raise ParameterError(f"{source}: parameter '{name}' is given in {unit!r}, expected "
                                     f"{spec[name].unit!r} (docs/model_notes.md): convert the value")
            if entry.get("status") is not None:
                status[name] = entry["status"]
        else:
            values[name] = entry
    ident = data.get("identifiability", {})
    combos = ident.get("combinations", []) if isinstance(ident, Mapping) else []
    if not isinstance(combos, list) or not all(isinstance(c, Mapping) and "name" in c for c in combos):
        raise ParameterError(f"{source}: 'identifiability.combinations' must be a list of {{\"name\": ...}}")
    return ParameterSet(file_model, values, source, status, [c["name"] for c in combos])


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
    text = read_text(path, ParameterError, "parameter file")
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

    Parameters
    ----------
    params : ParameterSet
        The values (with their status and combinations, when known).
    path : str or Path
        ``NAME.toml`` or ``NAME.json``.
    extra : mapping, optional
        Further top-level entries.

    Returns
    -------
    Path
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
    return atomic_write(path, text)
