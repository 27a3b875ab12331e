"""Members of the slave model family next to a fitted one (docs/model_family.md).

The family (:class:`telemicro_contract.parameters.SlaveStructure`): N parallel LuGre bristle
elements (generalized Maxwell-slip), an optional quadratic actuator term K_quad v^2 and m creep
(Maxwell) elements, all in the one symbolic source :func:`telemicro_id.models.slave_model`.

What is here (tested): the parsing of ``--elements`` / ``--asymmetry`` / ``--creep`` values
(:func:`parse_choice`), the refusal of a member too large for the records (:func:`check_size`),
and the nested start of a larger member from a smaller member's fit (:func:`nested_start`).

Not here yet (issue 15 item 2, measured in docs/model_family.md): a fit of N >= 2 on the measured
piezo-dbo record.  The output-error NLP of :mod:`telemicro_id.shooting` from the nested start,
with the smaller fit's columns plus the new ones, diverged (IPOPT Diverging_Iterates_Stopped) for
N = 2, 3, 4 with the exact and the Gauss-Newton Hessian, from the simulated and from the
measured-path state guess; an equation-error start over a dictionary of presliding lengths (git
history, commit "WIP family fit") gave starts that simulate at 100 % NRMSE.
"""
from __future__ import annotations

from typing import Sequence

from telemicro_contract.parameters import ParameterError, SlaveStructure

from .experiments import Experiment
from .parameters import ParameterSet

__all__ = ["CREEP_TAUS", "LENGTH_STEPS", "NEW_SHARE", "parse_choice", "check_size", "nested_start"]

#: Start time constants of creep elements 1, 2, 3 ... [s] (the issue's 0.1 ... 10 s range).
CREEP_TAUS = (2.0, 0.5, 10.0, 0.2)
#: Presliding length of new bristle elements 2, 3, 4 ... relative to element 1's.
LENGTH_STEPS = (0.25, 4.0, 1.0 / 16.0, 16.0)
#: Size of a new element (levels, creep stiffness) relative to element 1 / K2.
NEW_SHARE = 0.01


def parse_choice(what: str, value, limit: int, allowed=()) -> object:
    """``--elements`` / ``--creep`` / ``--asymmetry`` as given: "auto", or its value, checked.

    Parameters
    ----------
    what : str
        The option's name, for the message.
    value : str or int
        As given.
    limit : int
        Largest count (0 for a non-count option).
    allowed : sequence of str, optional
        The words of a non-count option.
    """
    v = str(value).strip()
    if v == "auto":
        return "auto"
    if allowed:
        if v not in allowed:
            raise ParameterError(f"--{what} {value!r}: expected auto or one of {list(allowed)}")
        return v
    if v == "none":
        v = "0"
    try:
        n = int(v)
    except ValueError:
        raise ParameterError(f"--{what} {value!r}: expected auto or an integer") from None
    lo = 1 if what == "elements" else 0
    if not lo <= n <= limit:
        raise ParameterError(f"--{what} {n}: must be {lo} ... {limit}"
                             + (" (1 is the paper's LuGre slave)" if what == "elements" else ""))
    return n


def check_size(structure: SlaveStructure, experiments: Sequence[Experiment], n_base: int) -> None:
    """Refuse a member with more free parameters than the records can carry (one per 10 samples).

    Parameters
    ----------
    structure : SlaveStructure
        The member asked for.
    experiments : sequence of Experiment
        The records it would be fitted to.
    n_base : int
        Free columns of the paper's slave on these records; each further element adds 3
        (sigma0_i, Fc_i, Fs_i), the asymmetric term 1, each creep element 2.

    Raises
    ------
    ParameterError
        With the count and what to do.
    """
    n = sum(len(e) for e in experiments)
    k = n_base + 3 * (structure.elements - 1) + (structure.asymmetry != "none") + 2 * structure.creep
    if k > n / 10:
        raise ParameterError(f"{structure.label}: {k} free parameters for {n} samples -- too many for these "
                             f"records (at most one per 10 samples): give fewer --elements / --creep or "
                             "longer records")


def nested_start(p: ParameterSet, structure: SlaveStructure, share: float = NEW_SHARE) -> ParameterSet:
    """A start for ``structure`` next to the fit ``p`` of a smaller member: ``p`` kept, each new
    bristle element with ``share`` of element 1's levels and damping at a presliding length
    :data:`LENGTH_STEPS` times element 1's (shorter and longer in turn), K_quad = 0+ and creep
    elements of ``share`` K2 at :data:`CREEP_TAUS`.

    New elements carry no bristle damping (sigma1_i = 0: their need in (10) is 0).  The start
    simulates close to ``p`` (measured on piezo-dbo from the N = 1 fit: unseen 20-40 s NRMSE 2.21 %
    for N = 2, 2.24 % for N = 3, 2.97 % for N = 4 against 2.02 %; with 10 % shares 10.2 % for N = 2).

    Parameters
    ----------
    p : ParameterSet
        The smaller member's fit (its names are kept).
    structure : SlaveStructure
        The member wanted (a superset of ``p``'s structure).
    share : float, optional
        Size of a new element relative to element 1.
    """
    vals = dict(p)
    L1 = p["Fs"] / p["sigma0"]
    for i, (s0, s1, fc, fs) in enumerate(structure.element_names):
        if s0 in vals:
            continue
        f = LENGTH_STEPS[(i - 1) % len(LENGTH_STEPS)]
        vals[fs], vals[fc], vals[s1] = share * p["Fs"], share * p["Fc"], 0.0
        vals[s0] = vals[fs] / (f * L1)
    if structure.asymmetry == "quadratic" and "K_quad" not in vals:
        vals["K_quad"] = 1e-4 * p["K_prime"]
    for j, (k, t) in enumerate(structure.creep_names):
        if k not in vals:
            vals[k], vals[t] = share * p["K2"], CREEP_TAUS[j % len(CREEP_TAUS)]
    return ParameterSet("slave", {n: vals[n] for n in structure.spec}, "family start")
