"""Model parameters: names, units, physical bounds, meanings and identifiable combinations.

The master (eqs. (2)-(4)) and the LuGre slave (eqs. (5)-(6)); names, units and the paper's
inconsistencies are in docs/model_notes.md.  :data:`SPECS` is the one list every stage uses: the
identification fits and writes these names, design files hold them, the controller believes them
(``[uncertainty]``), and the gate checks them.

Identifiable combinations of the slave (docs/model_notes.md, "What a fit can identify"):

* ``B2+sigma2`` (:data:`SLAVE_SUM`) -- B2 and sigma2 multiply the same q2' in (5)-(6): only their
  sum acts, from any data;
* the common force scale (:data:`SLAVE_FORCE_SCALE`) -- (5)-(6) give the same v -> q2 for p and c*p
  (c > 0) over M2, B2, K2, K_prime, sigma0, sigma1, sigma2, Fc, Fs: only ratios are identifiable
  unless one of them is held (e.g. the datasheet K2).
"""
from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping

from .errors import InputError
from .values import BOUNDS, check_number

__all__ = [
    "ParameterError",
    "ParameterSpec",
    "Combination",
    "MASTER_SPEC",
    "SLAVE_SPEC",
    "SPECS",
    "SLAVE_SUM",
    "SLAVE_FORCE_SCALE",
    "SLAVE_COMBINATIONS",
]


class ParameterError(InputError):
    """A parameter value or parameter file is not acceptable; the message names it."""


@dataclass(frozen=True)
class ParameterSpec:
    """Specification of one model parameter.

    Parameters
    ----------
    name : str
        The parameter's name in files and APIs (docs/model_notes.md).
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

    def __post_init__(self) -> None:
        if not self.name.isidentifier() or self.bound not in BOUNDS[:2] or not self.unit:
            raise ValueError(f"bad parameter specification {self!r}")

    def check(self, value, where: str = "") -> float:
        """``value`` as a float, or :class:`ParameterError` naming the parameter and the file.

        Parameters
        ----------
        value : float
            The value as read, in :attr:`unit`.
        where : str, optional
            The file or preset it came from.

        Returns
        -------
        float
        """
        place = f" in {where}" if where else ""
        return check_number(value, self.bound, f"parameter '{self.name}'{place}", self.description,
                            self.unit, ParameterError)


@dataclass(frozen=True)
class Combination:
    """A combination of parameters that the data determine while its parts are not.

    Parameters
    ----------
    name : str
        How fits and reports name it, e.g. ``"B2+sigma2"``.
    parameters : tuple of str
        Its parts.
    kind : {"sum", "scale"}
        ``"sum"``: only the sum acts; ``"scale"``: only ratios act (a common factor is free).
    description : str
        Why, with the paper's equations.
    """

    name: str
    parameters: tuple
    kind: str
    description: str


def _spec(*rows: tuple[str, str, str, str]) -> Mapping[str, ParameterSpec]:
    return MappingProxyType({r[0]: ParameterSpec(*r) for r in rows})


#: Master DC motor, first-order velocity model (2)-(3) and Newton's law (4).
MASTER_SPEC: Mapping[str, ParameterSpec] = _spec(
    ("a", "1/s", "positive", "pole of the velocity model k/(s+a), eq. (2)"),
    ("k", "rad/(V*s^2)", "positive", "voltage gain of the velocity model, eq. (2)"),
    ("J", "kg*m^2", "positive", "rotor inertia J_theta (datasheet), eq. (4)"),
    ("L_eff", "m", "positive", "effective arm of the operator's force F1, eq. (4)"),
)

#: Slave piezo stage: linear part (5) and LuGre hysteresis (6).  K2 = 0 is a stage without a
#: spring (friction-driven), so K2 is only nonnegative.
SLAVE_SPEC: Mapping[str, ParameterSpec] = _spec(
    ("M2", "kg", "positive", "slave inertia, eq. (5)"),
    ("B2", "N*s/m", "nonnegative", "slave viscous damping, eq. (5)"),
    ("K2", "N/m", "nonnegative", "slave stiffness, eq. (5)"),
    ("K_prime", "N/V", "positive", "voltage-to-force factor K', eq. (5)"),
    ("sigma0", "N/m", "positive", "LuGre bristle stiffness, eq. (6)"),
    ("sigma1", "N*s/m", "nonnegative", "LuGre bristle damping, eq. (6)"),
    ("sigma2", "N*s/m", "nonnegative", "LuGre viscous term, eq. (6)"),
    ("Fc", "N", "positive", "LuGre Coulomb level F_C, eq. (6)"),
    ("Fs", "N", "positive", "LuGre static level F_S, eq. (6)"),
    ("v_st", "m/s", "positive", "LuGre Stribeck velocity v_St, eq. (6)"),
)

SPECS: Mapping[str, Mapping[str, ParameterSpec]] = MappingProxyType({"master": MASTER_SPEC, "slave": SLAVE_SPEC})

#: B2 and sigma2 multiply the same q2' in (5)-(6): only B2 + sigma2 is identifiable.
SLAVE_SUM = ("B2", "sigma2")
#: Slave parameters that scale together with the forces: with none of them fixed, (5)-(6) give the
#: same v -> q2 for p and c*p (c > 0), so only ratios are identifiable.
SLAVE_FORCE_SCALE = ("M2", "B2", "K2", "K_prime", "sigma0", "sigma1", "sigma2", "Fc", "Fs")

SLAVE_COMBINATIONS: tuple = (
    Combination("+".join(SLAVE_SUM), SLAVE_SUM, "sum",
                "B2 and sigma2 multiply the same q2' in eqs. (5)-(6): only their sum acts, from any data"),
    Combination("force scale", SLAVE_FORCE_SCALE, "scale",
                "eqs. (5)-(6) give the same v -> q2 for p and c*p: only ratios are identifiable unless one "
                "of them is held (e.g. the datasheet K2)"),
)


def _validate() -> None:
    for model, spec in SPECS.items():
        for name, s in spec.items():
            assert s.name == name, (model, name)
    for c in SLAVE_COMBINATIONS:
        assert set(c.parameters) <= set(SLAVE_SPEC) and c.kind in ("sum", "scale"), c


_validate()
