"""Typed settings with a default, a unit and a bound: the keys of a design file's optional sections.

A :class:`Setting` knows how to check a value read from a file (:meth:`Setting.check`); a
section is an ordered tuple of settings, and :func:`defaults` turns it into the plain dict a
design holds.  The sections themselves are defined in :mod:`telemicro_contract.sections` and
:mod:`telemicro_contract.runtime`.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Callable, Mapping

from .errors import InputError
from .values import check_number

__all__ = ["Setting", "section", "defaults"]


@dataclass(frozen=True)
class Setting:
    """One key of a design section.

    Parameters
    ----------
    name : str
        The key.
    default : bool, int, float, str, tuple
        Used when the file omits the key; its type is the key's type (a tuple is a TOML array).
    unit : str, optional
        Unit of a number.
    bound : str, optional
        For numbers, a bound of :func:`telemicro_contract.values.check_number`; ints are
        ``"count"`` unless told otherwise.
    meaning : str, optional
        What it is.
    rows : callable, optional
        Further check of an array value: ``rows(value, where, error)``.
    """

    name: str
    default: Any
    unit: str = ""
    bound: str = ""
    meaning: str = ""
    rows: Callable | None = None

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"setting name {self.name!r} is not an identifier")
        if isinstance(self.default, float) and not self.bound:
            object.__setattr__(self, "bound", "finite")
        if isinstance(self.default, int) and not isinstance(self.default, bool) and not self.bound:
            object.__setattr__(self, "bound", "count")
        if isinstance(self.default, (int, float)) and not isinstance(self.default, bool):
            check_number(self.default, self.bound, f"default of {self.name}", error=ValueError)

    def check(self, value, where: str, error: type = InputError):
        """``value`` checked against the type and bound of this setting.

        Parameters
        ----------
        value : object
            As read from the file.
        where : str
            The file, section and key, for the message.
        error : type, optional
            The :class:`InputError` subclass to raise.

        Returns
        -------
        object
            The value (floats as float, arrays as lists).
        """
        d = self.default
        about = f" ({self.meaning})" if self.meaning else ""
        if isinstance(d, bool):
            if not isinstance(value, bool):
                raise error(f"{where} must be true or false{about}, got {value!r}")
            return value
        if isinstance(d, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise error(f"{where} must be an integer, got {value!r}")
            return int(check_number(value, self.bound, where, self.meaning, self.unit, error))
        if isinstance(d, float):
            return check_number(value, self.bound, where, self.meaning, self.unit, error)
        if isinstance(d, tuple):
            if not isinstance(value, (list, tuple)):
                raise error(f"{where} must be an array, got {value!r}")
            value = _thaw(value)
            if self.rows is not None:
                self.rows(value, where, error)
            return value
        if isinstance(d, str):
            if not isinstance(value, str):
                raise error(f"{where} must be a string, got {value!r}")
            return value
        raise TypeError(f"setting {self.name}: unsupported default {d!r}")  # pragma: no cover


def _thaw(v):
    """Tuples (frozen defaults) as lists (what a design holds and TOML writes)."""
    if isinstance(v, (list, tuple)):
        return [_thaw(x) for x in v]
    return v


def section(*settings: Setting) -> Mapping[str, Setting]:
    """An ordered, read-only ``{name: Setting}``.

    Parameters
    ----------
    *settings : Setting
        The section's keys, in file order.

    Returns
    -------
    mapping
    """
    names = [s.name for s in settings]
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate setting names in {names}")
    return MappingProxyType({s.name: s for s in settings})


def defaults(settings: Mapping[str, Setting]) -> dict:
    """A fresh, mutable ``{name: default}`` of a section (arrays as lists).

    Parameters
    ----------
    settings : mapping
        A :func:`section`.

    Returns
    -------
    dict
    """
    return {n: copy.deepcopy(_thaw(s.default)) for n, s in settings.items()}
