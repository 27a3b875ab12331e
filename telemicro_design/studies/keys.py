"""Design keys by dotted name (``controller.Kp``, ``flywheels.L1.x0``, ``uncertainty.M2`` ...):
what a study's axes and ``optimize --vary`` name, read and change.

A changed value goes through :meth:`telemicro_design.design.Design.replace`, i.e. through the very
validator of the design loader (:func:`telemicro_design.design.design_from_dict`): a study cannot
set what a design file could not hold.
"""
from __future__ import annotations

from typing import Mapping

from telemicro_contract.parameters import MASTER_SPEC, MAX_CREEP, MAX_ELEMENTS, SLAVE_SPEC, SlaveStructure
from telemicro_contract.sections import (BELIEVED_KEYS, BOUND_KEYS, CONTROLLER_KEYS, FLYWHEEL_KEYS, FLYWHEELS,
                                         OPTIONAL_BOUND_KEYS, OPTIONS, SCENARIO)

from telemicro_contract.signals import family_believed_names

from ..design import Design, DesignError

#: The names a slave family member adds (docs/model_family.md), for the largest member: a key
#: names one when the study's design holds that member (else key_value names what is missing).
_FAMILY_NAMES = family_believed_names(SlaveStructure(MAX_ELEMENTS, "quadratic", MAX_CREEP, "quadratic"))

__all__ = ["DESIGN_KEYS", "resolve_key", "key_value", "with_values"]


def _all_keys() -> tuple:
    keys = ["sample_time", "scaling.k_p", "scaling.k_f"]
    keys += [f"controller.{k}" for k in CONTROLLER_KEYS]
    keys += [f"flywheels.{n}.{k}" for n in FLYWHEELS for k in FLYWHEEL_KEYS]
    keys += [f"bounds.{k}" for k in (*BOUND_KEYS, *OPTIONAL_BOUND_KEYS)]
    keys += [f"uncertainty.{k}" for k in BELIEVED_KEYS]
    keys += [f"uncertainty.{k}" for k in _FAMILY_NAMES]
    keys += [f"master.{k}" for k in MASTER_SPEC] + [f"slave.{k}" for k in (*SLAVE_SPEC, *_FAMILY_NAMES)]
    keys += [f"scenario.{k}" for k, s in SCENARIO.items() if not isinstance(s.default, tuple)]
    keys += [f"options.{k}" for k in OPTIONS]
    return tuple(keys)


#: Every design key a study or an optimisation may set (single numbers and switches; the
#: scenario's target table and the ``[runtime]`` section are not study keys).
DESIGN_KEYS = _all_keys()


def resolve_key(name: str, where: str, error: type = DesignError) -> str:
    """The dotted design key ``name`` stands for: itself, or a unique last part (``Kp``).

    Parameters
    ----------
    name : str
        ``controller.Kp`` or ``Kp``.
    where : str
        Who names it (file and field, or the option), for the message.
    error : type, optional
        The :class:`~telemicro_contract.errors.InputError` subclass to raise.

    Returns
    -------
    str
        One of :data:`DESIGN_KEYS`.
    """
    if name in DESIGN_KEYS:
        return name
    matches = [k for k in DESIGN_KEYS if k.split(".")[-1] == name]
    if len(matches) == 1:
        return matches[0]
    if matches:
        raise error(f"{where}: key {name!r} is ambiguous: write one of {matches}")
    sections = sorted({k.split(".")[0] for k in DESIGN_KEYS})
    raise error(f"{where}: unknown design key {name!r}: give SECTION.KEY with SECTION one of {sections} "
                "(e.g. controller.Kp, flywheels.L1.x0, uncertainty.M2)")


def key_value(design: Design, key: str):
    """The value of the dotted design ``key`` in ``design``.

    Parameters
    ----------
    design : Design
    key : str
        One of :data:`DESIGN_KEYS`.
    """
    parts = key.split(".")
    if key == "sample_time":
        return design.sample_time
    sec = parts[0]
    if sec == "scaling":
        return getattr(design, parts[1])
    if sec == "flywheels":
        return design.flywheels[parts[1]][parts[2]]
    holder = {"controller": design.controller, "bounds": design.bounds, "uncertainty": design.believed,
              "master": design.master, "slave": design.slave, "scenario": design.scenario,
              "options": design.options}[sec]
    if parts[1] not in holder:
        if parts[1] in _FAMILY_NAMES:
            raise DesignError(f"{design.name}: [{sec}] has no {parts[1]!r}: the design's slave "
                              f"({design.structure.label}) is not a family member with it; give the "
                              "base design a slave parameter file of that member (docs/model_family.md)")
        raise DesignError(f"{design.name}: [{sec}] has no {parts[1]!r} (optional key not given)")
    return holder[parts[1]]


def with_values(design: Design, values: Mapping[str, object]) -> Design:
    """``design`` with the dotted keys of ``values`` changed, validated as a design file would be.

    Parameters
    ----------
    design : Design
    values : mapping
        ``{dotted key: value}`` with keys from :data:`DESIGN_KEYS`.

    Returns
    -------
    Design

    Raises
    ------
    DesignError
        From the design loader's validator, naming the section and key (e.g. ``[controller] key
        'Kp' must be > 0``).
    """
    changes: dict = {}
    for key, value in values.items():
        parts = key.split(".")
        if key not in DESIGN_KEYS:
            raise DesignError(f"unknown design key {key!r}")
        if key == "sample_time":
            changes["sample_time"] = value
        elif parts[0] == "scaling":
            changes[parts[1]] = value
        elif parts[0] == "flywheels":
            changes.setdefault("flywheels", {}).setdefault(parts[1], {})[parts[2]] = value
        elif parts[0] == "uncertainty":
            changes.setdefault("believed", {})[parts[1]] = value
        elif parts[0] in ("master", "slave"):
            changes.setdefault(parts[0], dict(getattr(design, parts[0])))[parts[1]] = value
        else:
            changes.setdefault(parts[0], {})[parts[1]] = value
    return design.replace(**changes) if changes else design
