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

The model family (docs/model_family.md): :class:`SlaveStructure` names a slave with N parallel
bristle elements (the generalized Maxwell-slip form of LuGre; element 1 is the paper's, element
i >= 2 adds ``sigma0_i, sigma1_i, Fc_i, Fs_i``, one Stribeck velocity ``v_st`` for all), an
optional quadratic actuator term ``K_quad`` (force K' v + K_quad v^2), an optional
position-quadratic spring ``K_pos`` (spring force K2 q + K_pos q^2) and m creep (Maxwell)
elements ``k_cr_j, tau_cr_j``.  :func:`slave_spec` is its parameter specification and
:func:`structure_of` reads the structure back from the names of a parameter file, so N = 1 with
no extra term is exactly :data:`SLAVE_SPEC` and every existing file keeps its meaning.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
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
    "ASYMMETRIES",
    "SPRINGS",
    "MAX_ELEMENTS",
    "MAX_CREEP",
    "SlaveStructure",
    "slave_spec",
    "structure_of",
    "slave_combinations",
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
        ``"positive"`` (> 0), ``"nonnegative"`` (>= 0) or ``"finite"`` (a signed coefficient).
    description : str
        What it is, with the paper's equation.
    """

    name: str
    unit: str
    bound: str
    description: str

    def __post_init__(self) -> None:
        if not self.name.isidentifier() or self.bound not in BOUNDS[:3] or not self.unit:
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
    kind : {"sum", "scale", "total"}
        ``"sum"``: only the sum acts; ``"scale"``: only ratios act (a common factor is free);
        ``"total"``: the parts act separately, but the data determine their total far better than
        the split (the bristle elements of a multi-element slave: the total stiffness and
        break-away force are what a loop shows first).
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


#: Forms of the asymmetric (even) actuator term: none, or force K' v + K_quad v^2 (a voltage-
#: dependent piezo gain; K_quad signed, the controller inverts it on the voltage range).
ASYMMETRIES = ("none", "quadratic")
#: Forms of the slave's spring: linear K2 q (the paper's (5)), or K2 q + K_pos q^2 (a stage whose
#: stiffness K2 + 2 K_pos q changes over the stroke; K_pos signed, the gate checks the stiffness
#: stays positive on the stroke, docs/model_family.md).
SPRINGS = ("linear", "quadratic")
#: Largest number of bristle elements and of creep elements a structure may name.
MAX_ELEMENTS = 8
MAX_CREEP = 4

#: Parameters of bristle element i >= 2 (element 1 is the paper's sigma0, sigma1, Fc, Fs).
ELEMENT_PARAMETERS = ("sigma0", "sigma1", "Fc", "Fs")


def _element_rows(i: int) -> tuple:
    return (
        (f"sigma0_{i}", "N/m", "positive", f"bristle stiffness of LuGre element {i}, eq. (6) per element"),
        (f"sigma1_{i}", "N*s/m", "nonnegative", f"bristle damping of LuGre element {i}, eq. (6) per element"),
        (f"Fc_{i}", "N", "positive", f"Coulomb level of LuGre element {i}, eq. (6) per element"),
        (f"Fs_{i}", "N", "positive", f"static level of LuGre element {i}, eq. (6) per element"),
    )


@dataclass(frozen=True)
class SlaveStructure:
    """Which member of the slave model family: bristle elements, asymmetric term, creep elements.

    Parameters
    ----------
    elements : int
        N parallel LuGre bristle elements (generalized Maxwell-slip); 1 is eqs. (5)-(6).
    asymmetry : {"none", "quadratic"}
        The actuator force: K' v, or K' v + K_quad v^2.
    creep : int
        m Maxwell creep elements (spring k_cr_j in series with a damper of time constant
        tau_cr_j) between the stage and the frame.
    spring : {"linear", "quadratic"}
        The spring force: K2 q (the paper's), or K2 q + K_pos q^2.
    """

    elements: int = 1
    asymmetry: str = "none"
    creep: int = 0
    spring: str = "linear"

    def __post_init__(self) -> None:
        if isinstance(self.elements, bool) or not isinstance(self.elements, int) \
                or not 1 <= self.elements <= MAX_ELEMENTS:
            raise ParameterError(f"number of bristle elements {self.elements!r} must be an integer "
                                 f"1 ... {MAX_ELEMENTS} (1 is the paper's LuGre slave)")
        if self.asymmetry not in ASYMMETRIES:
            raise ParameterError(f"asymmetry {self.asymmetry!r}: expected one of {list(ASYMMETRIES)}")
        if isinstance(self.creep, bool) or not isinstance(self.creep, int) or not 0 <= self.creep <= MAX_CREEP:
            raise ParameterError(f"number of creep elements {self.creep!r} must be an integer 0 ... {MAX_CREEP}")
        if self.spring not in SPRINGS:
            raise ParameterError(f"spring {self.spring!r}: expected one of {list(SPRINGS)}")

    @property
    def is_paper(self) -> bool:
        """Whether this is the paper's slave (5)-(6): one element, no extra term."""
        return self == SlaveStructure()

    @property
    def label(self) -> str:
        """Short name for tables, e.g. ``"N=3 quadratic spring=quadratic creep=2"``."""
        return (f"N={self.elements}" + (f" {self.asymmetry}" if self.asymmetry != "none" else "")
                + (f" spring={self.spring}" if self.spring != "linear" else "")
                + (f" creep={self.creep}" if self.creep else ""))

    @property
    def element_names(self) -> tuple:
        """Per element, its ``(sigma0, sigma1, Fc, Fs)`` names (element 1 the paper's)."""
        return tuple(tuple(n if i == 1 else f"{n}_{i}" for n in ELEMENT_PARAMETERS)
                     for i in range(1, self.elements + 1))

    @property
    def creep_names(self) -> tuple:
        """Per creep element, its ``(k_cr_j, tau_cr_j)`` names."""
        return tuple((f"k_cr_{j}", f"tau_cr_{j}") for j in range(1, self.creep + 1))

    @property
    def states(self) -> tuple:
        """State names: q2, q2dot, one bristle state per element, one creep state per element."""
        return (("q2", "q2dot", "z") + tuple(f"z_{i}" for i in range(2, self.elements + 1))
                + tuple(f"w_cr_{j}" for j in range(1, self.creep + 1)))

    @property
    def spec(self) -> Mapping[str, "ParameterSpec"]:
        """The parameter specification (:func:`slave_spec`)."""
        return slave_spec(self)


def slave_spec(structure: SlaveStructure = SlaveStructure()) -> Mapping[str, ParameterSpec]:
    """The slave's parameter specification for a family member; N = 1, no term: :data:`SLAVE_SPEC`.

    Order: the paper's ten, then element 2 ... N, then ``K_quad``, then ``K_pos``, then the creep
    elements (a member without ``K_pos`` keeps the order it always had).

    Parameters
    ----------
    structure : SlaveStructure
        The family member.
    """
    return _slave_spec(structure.elements, structure.asymmetry, structure.creep, structure.spring)


@lru_cache(maxsize=None)
def _slave_spec(elements: int, asymmetry: str, creep: int, spring: str = "linear") -> Mapping[str, ParameterSpec]:
    if (elements, asymmetry, creep, spring) == (1, "none", 0, "linear"):
        return SLAVE_SPEC
    rows = [tuple(getattr(s, f) for f in ("name", "unit", "bound", "description")) for s in SLAVE_SPEC.values()]
    for i in range(2, elements + 1):
        rows += _element_rows(i)
    if asymmetry == "quadratic":
        rows.append(("K_quad", "N/V^2", "finite",
                     "quadratic actuator coefficient: force K' v + K_quad v^2 (the even part of a piezo loop)"))
    if spring == "quadratic":
        rows.append(("K_pos", "N/m^2", "finite",
                     "position-quadratic spring coefficient: spring force K2 q + K_pos q^2 (stiffness K2 + 2 K_pos q)"))
    for j in range(1, creep + 1):
        rows += [(f"k_cr_{j}", "N/m", "nonnegative", f"stiffness of creep (Maxwell) element {j}"),
                 (f"tau_cr_{j}", "s", "positive", f"time constant of creep (Maxwell) element {j}")]
    return _spec(*rows)


def structure_of(names, where: str = "") -> SlaveStructure:
    """The family member whose parameters are ``names`` (a slave parameter file's names).

    Parameters
    ----------
    names : iterable of str
        Parameter names as read.
    where : str, optional
        The file they came from, for the message.

    Raises
    ------
    ParameterError
        When an element or creep element is incomplete, or elements are not numbered 2, 3, ...
    """
    names = set(names)
    place = f" in {where}" if where else ""
    n = 1
    while any(f"{p}_{n + 1}" in names for p in ELEMENT_PARAMETERS):
        n += 1
    m = 0
    while f"k_cr_{m + 1}" in names or f"tau_cr_{m + 1}" in names:
        m += 1
    if n > MAX_ELEMENTS or m > MAX_CREEP:
        raise ParameterError(f"slave parameters{place} name {n} bristle elements and {m} creep elements: "
                             f"at most {MAX_ELEMENTS} and {MAX_CREEP}")
    s = SlaveStructure(n, "quadratic" if "K_quad" in names else "none", m,
                       "quadratic" if "K_pos" in names else "linear")
    missing = [k for k in s.spec if k not in names]
    if missing:
        raise ParameterError(f"missing slave parameter(s) {missing}{place}: a structure with {s.label} needs "
                             f"every one of {list(s.spec)} (elements numbered 2, 3, ... without gaps)")
    return s


def slave_combinations(structure: SlaveStructure = SlaveStructure()) -> tuple:
    """The identifiable combinations of a family member (the paper's two for N = 1).

    ``B2+sigma2`` stays the one sum of which only the total acts; the force scale extends to every
    force coefficient; with N >= 2 the totals of sigma0, sigma1, Fc and Fs over the elements are
    declared (``kind = "total"``): the loop shows the total presliding stiffness and break-away
    force first, the split only through the shape of the branches.

    Parameters
    ----------
    structure : SlaveStructure
        The family member.
    """
    if structure.is_paper:
        return SLAVE_COMBINATIONS
    spec = structure.spec
    scale = tuple(n for n in spec if spec[n].unit in ("kg", "N*s/m", "N/m", "N/V", "N", "N/V^2", "N/m^2"))
    out = [SLAVE_COMBINATIONS[0],
           Combination("force scale", scale, "scale", SLAVE_COMBINATIONS[1].description
                       + "; every element's and creep element's force coefficient scales along")]
    if structure.elements > 1:
        for k, what in enumerate(("bristle stiffness", "bristle damping", "Coulomb level", "static level")):
            parts = tuple(e[k] for e in structure.element_names)
            out.append(Combination("+".join(parts), parts, "total",
                                   f"total {what} over the {structure.elements} elements: what the loop "
                                   "determines first; the split follows the elements' presliding lengths"))
    return tuple(out)


def _validate() -> None:
    for model, spec in SPECS.items():
        for name, s in spec.items():
            assert s.name == name, (model, name)
    for c in SLAVE_COMBINATIONS:
        assert set(c.parameters) <= set(SLAVE_SPEC) and c.kind in ("sum", "scale"), c
    assert slave_spec(SlaveStructure()) is SLAVE_SPEC


_validate()
