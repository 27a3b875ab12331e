"""The one validator of single numbers: every bound in a file, a design or an option goes through
:func:`check_number`.

Bounds
------
``"positive"``     a finite number > 0
``"nonnegative"``  a finite number >= 0
``"finite"``       any finite number
``"count"``        an integer 1 ... 2**31 - 1 (a count of samples, cycles, sub-steps; it becomes a C int)
"""
from __future__ import annotations

import math

from .errors import InputError

__all__ = ["BOUNDS", "COUNT_MAX", "check_number"]

BOUNDS = ("positive", "nonnegative", "finite", "count")
#: Largest ``"count"``: it becomes a C ``int`` in the generated runtime.
COUNT_MAX = 2**31 - 1


def check_number(value, bound: str, where: str, meaning: str = "", unit: str = "",
                 error: type = InputError) -> float:
    """``value`` as a float (an int for ``"count"``), or ``error`` naming ``where`` and the bound.

    Parameters
    ----------
    value : object
        The value as read (a TOML/JSON number; booleans and strings are refused).
    bound : {"positive", "nonnegative", "finite", "count"}
        What the value must satisfy (see the module docstring).
    where : str
        Who the value is, e.g. ``"d.toml: [controller] key 'Kv'"`` or ``"parameter 'K2' in f.json"``.
    meaning : str, optional
        What it is (with the paper's equation), quoted when the bound fails.
    unit : str, optional
        Its unit, quoted when it is not a number or not finite.
    error : type, optional
        The :class:`InputError` subclass to raise (default InputError).

    Returns
    -------
    float or int
        The checked value.

    Raises
    ------
    InputError
        (``error``) when the value is not a number, not finite or outside the bound.
    """
    if bound not in BOUNDS:
        raise ValueError(f"check_number: unknown bound {bound!r}, expected one of {BOUNDS}")
    units = f" [{unit}]" if unit else ""
    if isinstance(value, (bool, str, bytes)) or value is None:
        raise error(f"{where} must be a number{units}, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise error(f"{where} must be a number{units}, got {value!r}") from None
    if not math.isfinite(v):
        raise error(f"{where} must be finite, got {v}" + (f": give a finite value in {unit}" if unit else ""))
    about = f" ({meaning})" if meaning else ""
    if bound == "positive" and v <= 0.0:
        raise error(f"{where} must be > 0{about}, got {v}")
    if bound == "nonnegative" and v < 0.0:
        raise error(f"{where} must be >= 0{about}, got {v}")
    if bound == "count":
        if v != int(v) or not 1 <= v <= COUNT_MAX:
            raise error(f"{where} must be an integer in [1, {COUNT_MAX}]{about}, got {value!r}")
        return int(v)
    return v
