"""Which parameters a fit moves, and how: the free columns in log scale.

``theta = log(p) = theta_ref + T s``: each decision variable ``s_j`` (a *column*) moves one or
several parameters by a common factor.  A column with several parameters is an identifiable
combination (``B2 + sigma2``, which multiply the same q2dot in eqs. (5)-(6)).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np

from .parameters import SPECS, ParameterError, ParameterSet

__all__ = ["SLAVE_FORCE_SCALE", "DEFAULT_SPAN", "ParameterLayout", "make_layout"]

#: Slave parameters that scale together with the forces: with none of them fixed, (5)-(6)
#: give the same v -> q2 for p and c*p (c > 0), so only ratios are identifiable.
SLAVE_FORCE_SCALE = ("M2", "B2", "K2", "K_prime", "sigma0", "sigma1", "sigma2", "Fc", "Fs")

#: Default log-bounds of a free parameter around its starting value: a factor of 1e4 either way.
DEFAULT_SPAN = 1e4


@dataclass(frozen=True)
class ParameterLayout:
    """Which parameters the fit moves, and how: ``theta = log(p) = theta_ref + T s``.

    Parameters
    ----------
    model : {"master", "slave"}
    reference : ParameterSet
        The starting values (free parameters) and the fixed values.
    columns : tuple of tuple of str
        One entry per decision variable ``s_j``; a column with several names moves them by
        the same factor (their ratio stays as in ``reference``).
    lower, upper : numpy.ndarray
        Bounds on ``s`` (log of the factor relative to ``reference``).
    """

    model: str
    reference: ParameterSet
    columns: tuple[tuple[str, ...], ...]
    lower: np.ndarray
    upper: np.ndarray

    @property
    def names(self) -> list[str]:
        return self.reference.names

    @property
    def nf(self) -> int:
        return len(self.columns)

    @property
    def free(self) -> list[str]:
        return [n for c in self.columns for n in c]

    @property
    def fixed(self) -> list[str]:
        free = set(self.free)
        return [n for n in self.names if n not in free]

    @property
    def column_names(self) -> list[str]:
        return ["+".join(c) for c in self.columns]

    @property
    def T(self) -> np.ndarray:
        """0/1 matrix (n_theta x n_free): column j marks the parameters moved by ``s_j``."""
        T = np.zeros((len(self.names), self.nf))
        for j, col in enumerate(self.columns):
            for n in col:
                T[self.names.index(n), j] = 1.0
        return T

    @property
    def theta_ref(self) -> np.ndarray:
        # a parameter may be 0 (B2, sigma1, sigma2 >= 0): keep the log finite
        return np.log(np.maximum(np.asarray(self.reference.vector()), 1e-300))

    def theta(self, s) -> np.ndarray:
        return self.theta_ref + self.T @ np.asarray(s, float)

    def values(self, s) -> ParameterSet:
        v = np.exp(self.theta(s))
        ref = self.reference
        # fixed parameters keep their exact value (0 stays 0)
        vals = {n: (ref[n] if n in self.fixed else float(v[i])) for i, n in enumerate(self.names)}
        return ParameterSet(self.model, vals, "fit")

    def column_value(self, params: Mapping[str, float], j: int) -> float:
        """The identifiable combination of column ``j``: the sum of its parameters."""
        return float(sum(params[n] for n in self.columns[j]))

    def s_of(self, params: Mapping[str, float]) -> np.ndarray:
        """Log-factors ``s`` that reproduce ``params`` (for a column: its sum)."""
        return np.array([math.log(self.column_value(params, j) / self.column_value(self.reference, j))
                         for j in range(self.nf)])

    def restrict(self, hold: Iterable[str]) -> "ParameterLayout":
        """The same layout with the parameters ``hold`` fixed at their reference value."""
        hold = set(hold)
        keep = [j for j, c in enumerate(self.columns) if not (set(c) & hold)]
        return ParameterLayout(self.model, self.reference, tuple(self.columns[j] for j in keep),
                               self.lower[keep], self.upper[keep])

    def rebase(self, params: ParameterSet) -> "ParameterLayout":
        """The same free set with ``params`` as the new reference (bounds move along)."""
        s = self.s_of(params)
        return ParameterLayout(self.model, params, self.columns, self.lower - s, self.upper - s)


def make_layout(init: ParameterSet, fix: Mapping[str, float] | None = None,
                tie: Sequence[Sequence[str]] = (), bounds: Mapping[str, tuple] | None = None,
                free: Sequence[str] | None = None, span: float = DEFAULT_SPAN) -> ParameterLayout:
    """Build the :class:`ParameterLayout` of a fit.

    Parameters
    ----------
    init : ParameterSet
        Starting values.
    fix : mapping, optional
        ``name -> value`` held fixed.
    tie : sequence of sequences of str
        Groups of parameters moved by one common factor.
    bounds : mapping, optional
        ``name -> (lower, upper)`` in the parameter's unit (None for no bound).
    free : sequence of str, optional
        Parameters to fit (default: every parameter that is not fixed).
    span : float
        Default bounds: ``init / span`` ... ``init * span``.
    """
    fix = dict(fix or {})
    spec = SPECS[init.model]
    for n in list(fix) + [m for g in tie for m in g] + list(bounds or {}) + list(free or []):
        if n not in spec:
            raise ParameterError(f"unknown {init.model} parameter {n!r}: expected one of {list(spec)}")
    ref = init.replace(**fix) if fix else init
    free = [n for n in (free if free is not None else ref.names) if n not in fix]
    columns, used = [], set()
    for group in tie:
        g = tuple(n for n in group if n in free)
        if len(g) == len(group) and not (set(g) & used):
            columns.append(g)
            used |= set(g)
    columns += [(n,) for n in ref.names if n in free and n not in used]
    columns.sort(key=lambda c: ref.names.index(c[0]))
    for c in columns:
        if sum(ref[n] for n in c) <= 0.0:
            raise ParameterError(
                f"parameter {'+'.join(c)} starts at 0: a log-scale fit cannot move it; "
                f"give a positive starting value (--init) or fix it (--fix {c[0]}=0)")
    lo = np.full(len(columns), -math.log(span))
    hi = np.full(len(columns), math.log(span))
    for j, c in enumerate(columns):
        for n in c:
            if bounds and n in bounds:
                b_lo, b_hi = bounds[n]
                if b_lo is not None:
                    lo[j] = max(lo[j], math.log(max(b_lo, 1e-300) / ref[n]))
                if b_hi is not None:
                    hi[j] = min(hi[j], math.log(b_hi / ref[n]))
        if lo[j] > 0.0 or hi[j] < 0.0:
            raise ParameterError(f"starting value of {'+'.join(c)} lies outside its bounds: "
                                 f"move the start (--init) or widen the bounds")
    return ParameterLayout(init.model, ref, tuple(columns), lo, hi)

